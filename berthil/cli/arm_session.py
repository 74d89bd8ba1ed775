"""What ``berthil calibrate`` and ``berthil identify`` share: which session runs the arm,
who hangs the weights, the progress bar, and the stats lines of the summary.

Sessions (``--mode``, and the bus in the config):

* default: the in-process emulator in lock-step (:class:`~berthil.session.LockstepSession`
  on ``bus.channel``, python-can ``virtual``); weights through the emulator's world;
* ``--mode realtime``: the emulator in a thread, paced in real time
  (:class:`~berthil.session.RealtimeSession`, ``emulator="thread"``);
* ``--external`` or a bus that is not ``virtual`` (a hardware profile, e.g.
  ``-c config/hardware/socketcan_can0.yaml``): the drives are already on the bus — the
  robot, or ``berthil emulate`` in another process; real time, and a person hangs the
  weights, guided step by step (``--yes``: assume each step is done after
  ``calibration.procedure.operator_wait_s``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

from berthil.cli.common import add_config_options

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress as RichProgress
    from rich.progress import TaskID
    from rich.table import Table

    from berthil.calibration.procedure import ArmStats, HeldArm, Progress, WeightOperator
    from berthil.config import BerthilConfig
    from berthil.model import ArmModel
    from berthil.session.base import Session


def add_session_options(parser: argparse.ArgumentParser, *, operator: bool) -> None:
    """``-c``, ``--set``, ``--mode``, ``--external`` (and ``--yes`` for the operator)."""
    add_config_options(parser)
    parser.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep (default): the in-process emulator, deterministic, faster than real"
        " time; realtime: the emulator in a thread, paced by the clock",
    )
    parser.add_argument(
        "--external",
        action="store_true",
        help="the drives are already on the bus (the robot, or `berthil emulate` in another"
        " process): real time, no emulator here; implied by a bus other than virtual",
    )
    if operator:
        parser.add_argument(
            "-y",
            "--yes",
            action="store_true",
            help="external drives: do not wait for Enter, assume each weight change is done"
            " after calibration.procedure.operator_wait_s (for scripts)",
        )


@dataclass(frozen=True, slots=True)
class ArmSession:
    """The session a command runs, and what it knows about it.

    Attributes:
        session: the session (not started).
        kind: ``lockstep``, ``realtime`` (emulator thread) or ``external``.
        emulator_seed: the in-process emulator's seed; None for external drives.
        description: one line for the console.
        emulator_plant_id: the in-process emulator's
            :func:`~berthil.calibration.results.emulated_plant_id`; None for external drives.
    """

    session: Session
    kind: str
    emulator_seed: int | None
    description: str
    emulator_plant_id: str | None = None

    @property
    def simulated(self) -> bool:
        """The emulator runs in this process (weights through its world)."""
        return self.kind != "external"

    def operator(self, args: argparse.Namespace, cfg: BerthilConfig) -> WeightOperator:
        """Who hangs the weights: the emulator's world, or a person at this terminal."""
        from berthil.calibration.procedure import PromptOperator, WorldOperator

        s: Any = self.session
        if self.kind == "lockstep":
            return WorldOperator.of_world(s.world)
        if self.kind == "realtime":
            return WorldOperator(lambda: _locked_world(s.arm))
        return PromptOperator(
            wait_s=cfg.calibration.procedure.operator_wait_s,
            assume_done=bool(getattr(args, "yes", False)),
        )


@contextmanager
def _locked_world(arm: Any) -> Iterator[Any]:
    """The world of an emulator that runs in its own thread, under its lock."""
    with arm.locked() as emulator:
        yield emulator.world


def open_arm_session(args: argparse.Namespace, cfg: BerthilConfig) -> ArmSession:
    """The session ``--mode`` / ``--external`` / the bus ask for (module docstring).

    An in-process emulator runs without the config's scripted world events (pushes,
    payloads, clamps, obstacles of an experiment layer such as ``push_fig5.yaml``):
    calibrating against them would take their forces for gravity and bridge offset. The
    arm itself (seed, model error, drives, sensors) and the bus faults stay as
    configured; the description says what was left out.
    """
    from berthil.calibration.results import emulated_plant_id
    from berthil.session import LockstepSession, RealtimeSession

    bus = cfg.bus
    where = f"{bus.interface}:{bus.channel}"
    if args.external or bus.interface != "virtual":
        return ArmSession(
            RealtimeSession.from_config(cfg, emulator="external"),
            "external",
            None,
            f"drives on {where} (external), real time",
        )
    cfg, left_out = without_world_events(cfg)
    note = (
        f"; the config's {left_out} scripted world event{'s' if left_out > 1 else ''}"
        " (pushes, payloads, clamps, obstacles) left out"
        if left_out
        else ""
    )
    seed = cfg.emulator.seed
    if args.mode == "realtime":
        return ArmSession(
            RealtimeSession.from_config(cfg, emulator="thread"),
            "realtime",
            seed,
            f"emulated arm (seed {seed}) in a thread on {where}, real time{note}",
            emulated_plant_id(cfg.emulator),
        )
    return ArmSession(
        LockstepSession.from_config(cfg),
        "lockstep",
        seed,
        f"emulated arm (seed {seed}) in lock-step on {where}{note}",
        emulated_plant_id(cfg.emulator),
    )


def without_world_events(cfg: BerthilConfig) -> tuple[BerthilConfig, int]:
    """``cfg`` with an empty ``emulator.world``, and how many scripted events it had."""
    import dataclasses

    world = cfg.emulator.world
    count = len(world.forces) + len(world.payloads) + len(world.clamps) + len(world.obstacles)
    if not count:
        return cfg, 0
    empty = dataclasses.replace(world, forces=(), payloads=(), clamps=(), obstacles=())
    return dataclasses.replace(cfg, emulator=dataclasses.replace(cfg.emulator, world=empty)), count


@contextmanager
def ctrl_c_between_cycles() -> Iterator[Callable[[], bool]]:
    """While inside: Ctrl-C (SIGINT) only raises a flag, which ``HeldArm`` polls after
    each cycle (``stop_requested``) and turns into ``KeyboardInterrupt`` there, so the
    drive client is never left half-way through a cycle and the arm can be held on the
    way out. A second Ctrl-C raises at once."""
    import signal
    import threading

    requested = threading.Event()

    def handler(signum: int, frame: object) -> None:
        if requested.is_set():
            raise KeyboardInterrupt
        requested.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield requested.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def load_model(cfg: BerthilConfig) -> ArmModel:
    from berthil.model import ArmModel
    from berthil.paths import resolve

    return ArmModel.from_mjcf(resolve(cfg.model.mjcf_path))


def console() -> Console:
    import sys

    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=120)


class ProgressBar:
    """A rich progress bar fed by the procedures' :class:`Progress` reports (one bar per
    task, the description shows the latest report and its detail)."""

    def __init__(self, out: Console) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
        from rich.progress import Progress as RichProgress

        self._bar: RichProgress = RichProgress(
            TextColumn("{task.fields[task]:<9}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.description}"),
            TimeElapsedColumn(),
            console=out,
            transient=not out.is_terminal,
        )
        self._tasks: dict[str, TaskID] = {}

    def __enter__(self) -> ProgressBar:
        self._bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._bar.stop()

    def __call__(self, p: Progress) -> None:
        text = p.description
        d = p.detail
        if "parameter_change" in d:
            text += (
                f", RLS ‖Δφ‖ {d['parameter_change']:.1e}, residual {d['residual_rms_n_m']:.3f} N·m"
            )
        task = self._tasks.get(p.task)
        if task is None:
            task = self._bar.add_task(text, total=p.total, task=p.task)
            self._tasks[p.task] = task
        self._bar.update(task, completed=p.completed, total=p.total, description=text)


R = TypeVar("R")

INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT)."""


def run_held(
    arm_session: ArmSession,
    model: ArmModel,
    cfg: BerthilConfig,
    out: Console,
    procedure: Callable[[HeldArm, ProgressBar], R],
) -> tuple[R, float] | None:
    """Run ``procedure(arm, progress_bar)`` on the session, the arm held throughout.

    Ctrl-C is acted on between two cycles (:func:`ctrl_c_between_cycles`); leaving holds
    the arm, then disables it, and closes the session.

    Returns:
        the procedure's result and the wall time it took [s], or None after Ctrl-C
        (the message is printed).
    """
    from contextlib import closing

    from berthil.calibration.procedure import HeldArm
    from berthil.clock import MonotonicClock

    wall = MonotonicClock()
    t0 = wall.now_s()
    try:
        with (
            ctrl_c_between_cycles() as stop_requested,
            closing(arm_session.session) as session,
            HeldArm.start(session, model, cfg.calibration, stop_requested=stop_requested) as arm,
            ProgressBar(out) as bar,
        ):
            result = procedure(arm, bar)
    except KeyboardInterrupt:
        out.print("interrupted: the arm was held, then disabled; nothing written")
        return None
    return result, wall.now_s() - t0


def summary_table(title: str, columns: tuple[str, ...]) -> Table:
    """A rich table whose first column (the joint) is left-aligned, the others right."""
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=title)
    for k, col in enumerate(columns):
        table.add_column(escape(col), justify="left" if k == 0 else "right")
    return table


def stats_lines(stats: ArmStats, joint_names: tuple[str, ...], period_s: float) -> list[str]:
    """The arm's side of the summary: cycles, saturations, degraded cycles, retries."""
    import math

    sat = ", ".join(
        f"{n} {int(c)}" for n, c in zip(joint_names, stats.saturated_cycles, strict=True)
    )
    track = ", ".join(f"{math.degrees(x):.2f}" for x in stats.max_tracking_error_rad)
    return [
        f"cycles: {stats.cycles} ({stats.cycles * period_s:.1f} s of control time);"
        f" current saturated (cycles per joint): {sat}",
        f"feedback: {stats.degraded_cycles} degraded cycles, {stats.retries} readings"
        f" repeated; largest tracking error [deg]: {track}",
    ]
