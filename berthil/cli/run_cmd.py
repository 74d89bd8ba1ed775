"""``berthil run``: the adaptive compliance controller on the arm — the main job.

With no arguments: the default experiment (``controller.trajectory``: the Fig. 4
circle) against the in-process emulator in lock-step, for ``controller.duration_s``.
It loads the calibration result files (``berthil calibrate``, ``berthil identify``) —
against the emulator, when there are none for this emulated arm (its seed and plant,
:func:`~berthil.calibration.results.emulated_plant_id`), it runs both first and says so —
checks the reference path against the joint limits before enabling anything, runs the
loop (:class:`~berthil.loop.controller.ControllerLoop`) with a live status, records the
session (telemetry and MCAP log, :mod:`berthil.telemetry`), stops cleanly (hold, then
disable) at the end, on Ctrl-C or SIGTERM, and prints a summary and the log's path.

Exit status: 0 when the run finished or was stopped by the operator; 1 when the safety
layer stopped it (the summary says why); 2 for a refused config, path or calibration.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from types import FrameType
from typing import TYPE_CHECKING, Any

from berthil.cli.common import add_config_options, load_config_from_args

if TYPE_CHECKING:
    from berthil.loop.controller import ControllerLoop, LoopState
    from berthil.loop.safety import StopReason
    from berthil.loop.summary import RunStatistics

STATUS_PERIOD_S = 0.25
"""Live status refresh (wall-clock) [s]."""
PLAIN_STATUS_EVERY_S = 5.0
"""Without a terminal: one status line per this much run time [s]."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "run",
        help="run the adaptive compliance controller (default: the Fig. 4 experiment"
        " against the in-process emulator, lock-step)",
    )
    add_config_options(p)
    p.add_argument(
        "--duration-s",
        type=float,
        default=None,
        metavar="S",
        help="how long the law runs (default controller.duration_s), then a clean stop",
    )
    p.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep: master and emulator in one thread, deterministic, faster than real"
        " time; realtime: paced by the clock (the emulator in a thread, or the drives on"
        " the configured bus with --emulator external)",
    )
    p.add_argument(
        "--emulator",
        choices=("thread", "external"),
        default="thread",
        help="realtime only: the emulated arm in this process (thread) or the drives on the"
        " bus (external: another process or the robot, e.g. -c config/hardware/....yaml)",
    )
    p.add_argument("--no-status", action="store_true", help="no live status, only the summary")
    p.set_defaults(func=run)


class _LiveStatus:
    """The live status: a rich panel on a terminal, a line every few seconds otherwise."""

    def __init__(self, stats: RunStatistics, enabled: bool) -> None:
        from rich.console import Console

        self.stats = stats
        self.console = Console()
        self.enabled = enabled
        self.live: Any = None
        self._next_s = 0.0
        self._next_plain_s = PLAIN_STATUS_EVERY_S
        if enabled and self.console.is_terminal:
            from rich.live import Live

            self.live = Live(console=self.console, auto_refresh=False, transient=False)

    def __enter__(self) -> _LiveStatus:
        if self.live is not None:
            self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self._render()
            self.live.__exit__(None, None, None)

    def _table(self) -> Any:
        from rich.table import Table

        s = self.stats.last
        table = Table(title="berthil run", show_header=False)
        if s is None:
            table.add_row("state", "starting")
            return table
        table.add_row("time", f"{s.t_s:8.2f} s")
        table.add_row("state", s.state)
        table.add_row("|X - X_r|", f"{s.error_m * 1e3:8.2f} mm")
        table.add_row("|F_ext|", f"{s.f_ext_n:8.2f} N")
        table.add_row("c (anti-windup)", f"{s.c:8.3f}")
        table.add_row("largest |current|", f"{s.current_fraction * 100:7.1f} % of its limit")
        table.add_row("late cycles", f"{s.late_cycles:8d}")
        return table

    def _render(self) -> None:
        self.live.update(self._table(), refresh=True)

    def on_cycle(self, loop: ControllerLoop, fb: object, current_ma: object) -> None:
        if not self.enabled:
            return
        if self.live is not None:
            now = time.perf_counter()
            if now >= self._next_s:
                self._next_s = now + STATUS_PERIOD_S
                self._render()
            return
        s = self.stats.last
        if s is not None and s.t_s >= self._next_plain_s:
            self._next_plain_s += PLAIN_STATUS_EVERY_S
            print(
                f"t = {s.t_s:6.1f} s  {s.state:8s}  |X - X_r| = {s.error_m * 1e3:6.2f} mm"
                f"  |F_ext| = {s.f_ext_n:5.2f} N  c = {s.c:.3f}"
                f"  |I|max = {s.current_fraction * 100:5.1f} %  late = {s.late_cycles}",
                flush=True,
            )

    def on_state(self, loop: ControllerLoop, state: LoopState, reason: StopReason | None) -> None:
        if self.enabled and self.live is None:
            why = f" ({reason})" if reason is not None else ""
            print(f"t = {loop.t_run_s:6.1f} s  state {state.value}{why}", flush=True)


def run(args: argparse.Namespace) -> int:
    from berthil.calibration import load_calibration
    from berthil.calibration.errors import CalibrationFileError
    from berthil.calibration.results import ResultPaths, emulated_plant_id
    from berthil.errors import ConfigError
    from berthil.loop.controller import ControllerLoop, LoopState
    from berthil.loop.safety import StopCause
    from berthil.loop.summary import RunStatistics
    from berthil.loop.telemetry import TelemetryObserver
    from berthil.model import ArmModel
    from berthil.paths import resolve
    from berthil.session import LockstepSession, RealtimeSession
    from berthil.telemetry.facade import Telemetry

    cfg = load_config_from_args(args)
    duration = cfg.controller.duration_s if args.duration_s is None else args.duration_s
    if not duration > 0.0:
        raise ConfigError("--duration-s", "duration_s", f"must be > 0, got {duration}")
    model = ArmModel.from_mjcf(resolve(cfg.model.mjcf_path))
    emulated = args.mode == "lockstep" or args.emulator == "thread"
    plant = emulated_plant_id(cfg.emulator) if emulated else None
    try:
        calibration = load_calibration(
            cfg.calibration,
            robot=model.robot_name,
            joint_names=model.joint_names,
            emulated_plant=plant,
        )
    except CalibrationFileError as exc:
        if plant is None:  # the robot: a person hangs the weights (berthil calibrate)
            raise
        print(
            f"no calibration results for this emulated arm ({exc.path.name}: {exc.reason}):"
            " running `berthil calibrate` and `berthil identify` first",
            flush=True,
        )
        code = _calibrate_and_identify(args)
        if code != 0:
            return code
        calibration = load_calibration(
            cfg.calibration,
            robot=model.robot_name,
            joint_names=model.joint_names,
            emulated_plant=plant,
        )
    session: LockstepSession | RealtimeSession
    if args.mode == "lockstep":
        session = LockstepSession.from_config(cfg)
    else:
        session = RealtimeSession.from_config(cfg, emulator=args.emulator)
    print(
        f"berthil run: {cfg.controller.trajectory.kind} for {duration:g} s, {args.mode}"
        f" at {cfg.bus.control_rate_hz:g} Hz on {cfg.bus.interface}:{cfg.bus.channel};"
        f" calibration {calibration.bridge.calibration_id[:12]},"
        f" gravity parameters {calibration.gravity.identification_id[:12]}",
        flush=True,
    )
    if emulated:  # the emulated world's scripted pushes: would one take a joint to its limit?
        from berthil.control.path import check_experiment_pushes
        from berthil.emulator.world import World

        pushes = World(cfg.emulator.world).scripted_force_on_hand_n
        predicted = check_experiment_pushes(cfg, model, pushes, duration)
        if predicted is not None:
            print(f"warning: the scripted pushes (predicted): {predicted}", file=sys.stderr)
    results = ResultPaths.from_config(cfg.calibration)
    with session:
        tel = Telemetry.from_config(
            cfg,
            clock=session.clock,
            joint_names=model.joint_names,
            seed=cfg.emulator.seed,
            calibration={
                "calibration_id": calibration.bridge.calibration_id,
                "identification_id": calibration.gravity.identification_id,
                "bridge_calibration": _yaml_file(results.bridge_calibration),
                "gravity_parameters": _yaml_file(results.gravity_parameters),
            },
            attachments=[
                ("bridge_calibration.yaml", results.bridge_calibration),
                ("gravity_parameters.yaml", results.gravity_parameters),
            ],
            metadata={
                "robot_model": model.robot_name,
                "mode": args.mode if args.mode == "lockstep" else f"realtime/{args.emulator}",
                "experiment": cfg.controller.trajectory.kind,
                "config_files": " ".join(str(p) for p in args.config),
                "overrides": " ".join(args.overrides),
                "duration_s": f"{duration:g}",
            },
        )
        try:
            session.add_frame_tap(tel.frame_tap)
            if tel.path is not None:
                print(f"session log: {tel.path}", flush=True)
            limits = session.drives.current_limit_ma.tolist()
            stats = RunStatistics(limits)
            status = _LiveStatus(stats, enabled=not args.no_status)
            loop = ControllerLoop(
                session,
                model,
                cfg,
                calibration.estimator,
                observers=[stats, TelemetryObserver.for_session(tel, session), status],
            )
            previous = _install_stop_handlers(loop)
            try:
                with status:
                    result = loop.run(duration)
            finally:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)
                session.close()  # before the log: its shutdown frames are logged too
        finally:
            tel_stats = tel.close()
    _print_summary(result, stats, tel, tel_stats)
    ok = result.state is LoopState.IDLE and result.stop_reason.cause in (
        StopCause.FINISHED,
        StopCause.OPERATOR,
    )
    return 0 if ok else 1


def _calibrate_and_identify(args: argparse.Namespace) -> int:
    """``berthil calibrate`` then ``berthil identify`` on the in-process emulator in
    lock-step, with this run's config layers (same seed, same plant)."""
    from berthil.cli import calibrate_cmd, identify_cmd

    common = {"config": args.config, "overrides": args.overrides, "mode": "lockstep"}
    code = calibrate_cmd.run(argparse.Namespace(**common, external=False, yes=True))
    if code != 0:
        return code
    return identify_cmd.run(argparse.Namespace(**common, external=False))


def _yaml_file(path: Any) -> Any:
    """A result file's content (for the ``…/config`` queryable)."""
    import yaml

    with open(path) as f:
        return yaml.safe_load(f)


def _install_stop_handlers(loop: ControllerLoop) -> dict[int, Any]:
    """Ctrl-C and SIGTERM ask for a clean stop (hold, then disable); a second one too."""

    def handler(signum: int, frame: FrameType | None) -> None:
        loop.request_stop(signal.Signals(signum).name)

    previous: dict[int, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.getsignal(sig)
        signal.signal(sig, handler)
    return previous


def _print_summary(result: Any, stats: RunStatistics, tel: Any, tel_stats: Any) -> None:
    reason = result.stop_reason
    # the run's own time (a real-time session's clock counts from the machine's boot)
    lines = [
        f"stopped: {reason.cause.value} ({reason.category.value} stop) at"
        f" {result.run_time_s:.3f} s of run time (cycle {reason.cycle}): {reason.message}",
        f"state {result.state.value} after {result.run_time_s:.2f} s of run time,"
        f" {result.cycles} cycles",
        f"tracking |X - X_r| (measured X): RMS {stats.rms_error_m * 1e3:.2f} mm after the"
        f" first 5 s, max {stats.max_error_m * 1e3:.2f} mm",
        f"|F_ext| max {stats.max_f_ext_n:.2f} N; c = 1 in {stats.c_one_fraction * 100:.1f} %"
        f" of the running cycles (min c {stats.min_c:.3f});"
        f" largest |current| {stats.max_current_fraction * 100:.1f} % of its limit,"
        f" {stats.saturated_cycles} saturated cycles; late cycles {stats.late_cycles}",
    ]
    for err in result.stop_errors:
        lines.append(f"while stopping: {err}")
    if tel.path is not None:
        waited = (
            f", waited {tel_stats.waited_s:.2f} s for the telemetry process"
            if tel_stats.waits
            else ""
        )
        lines.append(
            f"session log: {tel.path} ({tel_stats.dropped_records} records dropped{waited})"
        )
    print("\n".join(lines), file=sys.stdout, flush=True)
