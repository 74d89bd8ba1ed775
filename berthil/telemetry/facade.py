"""What the controller loop calls: :class:`Telemetry`, publisher and recorder in one.

Each cycle's control values become one binary record (one ``struct.pack``, no JSON:
:mod:`berthil.telemetry.wire`): at once (:meth:`Telemetry.publish_control`), or, for the
controller loop, later from the references its cycle kept
(:meth:`Telemetry.publish_control_later`: the cycle pays ~1 µs, the records are packed
with warm caches in the cycles that do heavy work anyway, :data:`MAX_CAPTURES`); the
frame tap keeps each CAN frame as a tuple, packed with the others at the flush. Every
``BATCH_S`` (20 ms) the batch goes to the
telemetry process (:mod:`berthil.telemetry.agent`) through a non-blocking pipe: one
``os.writev``, not one write per cycle. JSON encoding, Zenoh, MCAP, compression and
disk I/O run in that process, so they cost the control loop neither GIL time nor a
delayed wake-up. When the pipe is full the batches wait in a bounded queue
(``telemetry.queue_bytes``). Beyond it, ``telemetry.when_full`` decides: ``drop`` whole
batches and count them (:attr:`TelemetryStats.dropped_records`; a real-time loop, whose
deadline must not wait for a log), or ``wait`` until the telemetry process has taken
enough (a lock-step run, which has no deadline and would otherwise outrun the process
and lose records, events among them); ``auto`` (the default) is ``wait`` for a session
without a deadline monitor and ``drop`` for one with (:attr:`Telemetry.wait_when_full`,
set by :meth:`berthil.loop.telemetry.TelemetryObserver.for_session`). The batches still
queued when the telemetry process dies are dropped and counted. A record is never cut.

Usage (``berthil run`` does this through :class:`berthil.loop.telemetry.TelemetryObserver`;
README, "Telemetry and session logs")::

    tel = Telemetry.from_config(cfg, clock=clock, joint_names=names, seed=seed)
    session.add_frame_tap(tel.frame_tap)
    print(f"session log: {tel.path}")
    tel.event("state", "running")
    while ...:
        fb = session.step(current_ma)
        ...
        tel.publish_drives(fb, session.health)       # rate-limited, health taken when due
        tel.publish_truth(fb.cycle, fb.t_s, session.truth)   # emulator only, rate-limited
        tel.publish_control(cycle=fb.cycle, t_s=fb.t_s, ...)  # last: sends the batch when due
    stats = tel.close()
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import itertools
import json
import os
import platform
import select
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np
import numpy.typing as npt

from berthil.clock import Clock, MonotonicClock
from berthil.paths import REPO_ROOT, resolve
from berthil.telemetry.schemas import Event, EventKind, encode
from berthil.telemetry.wire import (
    CONTROL_FLAGS,
    CONTROL_VECTORS,
    FRAME,
    HEADER,
    MAX_DLC,
    STATE_BYTES,
    ControlCodec,
    Kind,
    record,
)
from berthil.telemetry.zsession import TelemetryError

if TYPE_CHECKING:
    from berthil.config.schema import BerthilConfig
    from berthil.driver.client import FeedbackSet
    from berthil.driver.health import HealthSnapshot
    from berthil.emulator.truth import GroundTruth

Vector = Sequence[float] | npt.NDArray[Any]
"""A vector of a control sample: a list, a tuple or a numpy array."""
_F_SETPIPE_SZ = 1031
PIPE_SIZE_BYTES = 1 << 20
"""Requested pipe capacity (Linux; the default is 64 KiB)."""
BATCH_S = 0.02
"""The loop writes its buffer to the pipe at most this often (real time) [s]: a write
per cycle would put a syscall (~10-40 µs here) in every cycle; at 1 kHz this is one
write per 20 cycles, and a subscriber sees the samples ~20 ms late (a monitor refreshes
at ~10 Hz). Events, ``flush()`` and ``close()`` write at once."""
MAX_CAPTURES = 20
"""The captures of :meth:`Telemetry.publish_control_later` are packed in the cycles that
do heavy work anyway: before a drives, truth or event record is added (every 10th cycle
with the emulator's truth), at the flush (every ``BATCH_S``), and when this many wait.
Packing in other cycles would make more cycles heavy and so the loop's median cycle
slower; packing all of a batch in one cycle would add ~0.3 ms to it."""
WAIT_FOR_ROOM_S = 10.0
"""Longest a full queue waits for the telemetry process (``wait_when_full``) [s]."""
IOV_MAX_BATCHES = 64
"""At most this many queued batches per ``os.writev``."""
CLOSE_TIMEOUT_S = 30.0
"""Longest wait for the telemetry process to finish the log at close() [s]."""
DEPENDENCIES = (
    "numpy",
    "python-can",
    "canopen",
    "pin",
    "mujoco",
    "eclipse-zenoh",
    "mcap",
    "msgspec",
)


@dataclass(frozen=True, slots=True)
class ParameterRequest:
    """A parameter put that arrived over ``…/params/<key_path>`` (only when enabled)."""

    key_path: str
    value: Any


@dataclass(slots=True)
class TelemetryStats:
    """What the loop side handed over and what it had to drop."""

    records: int = 0
    """Samples and events written to the telemetry process."""
    frames: int = 0
    """CAN frames written to it."""
    bytes: int = 0
    """Bytes written to it."""
    dropped_records: int = 0
    """Samples and events dropped: the queue was full, or the telemetry process died
    (then also everything still queued for it)."""
    dropped_frames: int = 0
    """CAN frames dropped with them."""
    waits: int = 0
    """Flushes that waited for the telemetry process (queue full, ``wait_when_full``)."""
    waited_s: float = 0.0
    """Wall time the loop spent in those waits [s]."""
    agent: dict[str, Any] | None = None
    """The telemetry process's own figures at close (published, messages, frames, path)."""


def session_file_name(robot: str, when: datetime, kind: str = "") -> str:
    """``<UTC time>_<robot><kind>.mcap``, e.g. ``20261213T124200Z_bert2.mcap``."""
    return f"{when.strftime('%Y%m%dT%H%M%S')}Z_{robot}{kind}.mcap"


def claim_session_path(folder: Path, robot: str, when: datetime, kind: str = "") -> Path:
    """A new session file in ``folder``, created empty so that no other run takes it.

    Two runs started in the same second (in parallel, or from two processes) would
    otherwise write one file: the second gets ``…_2.mcap``, then ``…_3.mcap``, ...

    Raises:
        TelemetryError: ``folder`` cannot be created or written, naming it.
    """
    name = session_file_name(robot, when, kind)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for n in range(1, 10_000):
            path = folder / (name if n == 1 else name.replace(".mcap", f"_{n}.mcap"))
            try:
                path.open("xb").close()
            except FileExistsError:
                continue
            return path
    except OSError as exc:
        raise TelemetryError(f"session log folder {folder}: {exc}") from exc
    raise TelemetryError(f"session log folder {folder}: no free name for {name}")


def git_revision() -> str:
    """The repository's commit (``+dirty`` when it has changes), or ``unknown``."""
    try:
        rev = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return rev + ("+dirty" if dirty else "")


def versions() -> dict[str, str]:
    """berthil's, Python's and the dependencies' versions."""
    out = {"python": platform.python_version()}
    for name in ("berthil", *DEPENDENCIES):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


class Telemetry:
    """Publisher and session recorder of one controller run (see the module docstring).

    Build it with :meth:`from_config`. All ``publish_*`` methods, :meth:`event` and
    :meth:`frame_tap` return at once; :meth:`frame_tap` may be called from any thread.

    Args:
        cfg: the whole config (``telemetry``, ``log``, bus channel, paths).
        clock: the session clock: every ``t_s`` given to telemetry is on it.
        joint_names: joint order (drives sample, ``foxglove.JointStates``).
        seed: stored in the log's metadata.
        calibration: answered by ``…/config`` and attached to the log (JSON-able).
        attachments: extra files for the log, ``(name, path)``.
        metadata: extra entries of the log's ``session`` metadata (mode, experiment, ...).
        log_path: the session file (default ``<log.folder>/<UTC time>_<robot>.mcap``).
        now: wall-clock time of the start (default: now, UTC).
    """

    def __init__(
        self,
        cfg: BerthilConfig,
        *,
        clock: Clock | None = None,
        joint_names: Sequence[str] = (),
        seed: int | None = None,
        calibration: Mapping[str, Any] | None = None,
        attachments: Sequence[tuple[str, str | Path]] = (),
        metadata: Mapping[str, str] | None = None,
        log_path: str | Path | None = None,
        now: datetime | None = None,
    ) -> None:
        tcfg, lcfg = cfg.telemetry, cfg.log
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.robot = tcfg.robot
        self.stats = TelemetryStats()
        self._frames: list[tuple[float, int, bytes, bool]] = []
        self._records: list[Any] = []
        """Records of the current batch (joined at the flush): bytes, or the captures of
        :meth:`publish_control_later` (packed before the flush, MAX_CAPTURES)."""
        self._control_fields: Callable[[Any], Sequence[Any]] | None = None
        self._captures = 0
        """Captures of :meth:`publish_control_later` not yet packed."""
        self._first_capture = 0
        """Index in ``_records`` from which captures may be waiting."""
        self._buf_records = 0
        self._next_write_s = 0.0
        self._unsent: collections.deque[list[Any]] = collections.deque()
        """Batches not yet (fully) written: ``[memoryview of what is left, records, frames]``."""
        self._unsent_bytes = 0
        self._queue_bytes = tcfg.queue_bytes
        self.when_full = tcfg.when_full
        self.wait_when_full: bool = tcfg.when_full == "wait"
        """Queue full: wait for the telemetry process (True) or drop the batch (False).
        ``when_full: auto`` starts False; the loop's observer sets it for its session."""
        self._codec = ControlCodec(len(joint_names)) if joint_names else None
        self._pack_control: Callable[..., bytes] = (
            self._codec.record.pack if self._codec is not None else _no_joint_names
        )
        self._control_size = self._codec.struct.size if self._codec is not None else 0
        self._states: dict[str, bytes] = {}
        self._drives_every = self.drives_every_n_cycles = tcfg.drives_every_n_cycles
        self._truth_every = self.truth_every_n_cycles = tcfg.truth_every_n_cycles
        self._status_buf = b""
        self._params: list[ParameterRequest] = []
        self._closed = False
        self._proc: subprocess.Popen[bytes] | None = None
        self._dead = False
        """The pipe to the telemetry process is unusable (it died, or it was closed)."""
        self._status_eof = False
        self._fd = -1
        self._status_fd = -1
        self.zenoh_on = tcfg.enabled and tcfg.zenoh.enabled
        self.log_on = lcfg.enabled
        self.active = self.zenoh_on or self.log_on
        """False when both Zenoh and the log are off: every call is a no-op."""
        tap = _frame_tap(self._frames.append) if self.active else _ignore_frame
        self.frame_tap = tap  # type: ignore[method-assign,assignment]
        start_wall = now if now is not None else datetime.now(timezone.utc)
        self.path: Path | None = None
        if self.log_on:
            self.path = (
                Path(log_path)
                if log_path is not None
                else claim_session_path(resolve(lcfg.folder), self.robot, start_wall)
            )
        if not self.active:
            return
        t0_s = self.clock.now_s()
        epoch_ns = int(start_wall.timestamp() * 1e9)
        from berthil.config import to_plain

        plain_cfg = to_plain(cfg)
        session = {
            "robot": self.robot,
            "log_path": str(self.path) if self.path else None,
            "start_utc": start_wall.isoformat(),
            "epoch_ns": epoch_ns,
            "t0_s": t0_s,
            "seed": seed,
            "joint_names": list(joint_names),
        }
        self._session_info = {
            "config": plain_cfg,
            "calibration": dict(calibration) if calibration is not None else None,
            "session": session,
        }
        info = {
            "robot": self.robot,
            "channel": str(cfg.bus.channel),
            "joint_names": list(joint_names),
            "epoch_ns": epoch_ns,
            "t0_s": t0_s,
            "log_path": str(self.path) if self.path else None,
            "log": to_plain(lcfg) if self.log_on else None,
            "zenoh": to_plain(tcfg.zenoh) if self.zenoh_on else None,
            "nice": tcfg.process_nice,
            "params_enabled": self.zenoh_on and tcfg.params.enabled,
            "params_allowed": list(tcfg.params.allowed),
            "metadata": {
                "berthil": {**versions(), "git_revision": git_revision()},
                "session": {
                    "robot": self.robot,
                    "seed": "" if seed is None else str(seed),
                    "start_utc": start_wall.isoformat(),
                    "control_rate_hz": str(cfg.bus.control_rate_hz),
                    "bus": f"{cfg.bus.interface}:{cfg.bus.channel}",
                    "emulator_mode": cfg.emulator.mode,
                    **{str(k): str(v) for k, v in (metadata or {}).items()},
                },
            },
            "attachments": self._attachments(cfg, plain_cfg, calibration, attachments),
            "session": self._session_info,
        }
        try:
            self._start(msgspec.json.encode(info), tcfg.start_timeout_s)
        except BaseException:
            claimed = self.path if log_path is None else None
            if claimed is not None and claimed.exists() and not claimed.stat().st_size:
                claimed.unlink()  # the name claimed for a log that never started
            raise
        if self.zenoh_on and tcfg.zenoh.wait_for_subscriber_s > 0.0:
            self.wait_for_subscriber(tcfg.zenoh.wait_for_subscriber_s)

    @classmethod
    def from_config(cls, cfg: BerthilConfig, **kwargs: Any) -> Telemetry:
        """:class:`Telemetry` for ``cfg`` (keyword arguments as for the constructor)."""
        return cls(cfg, **kwargs)

    @staticmethod
    def _attachments(
        cfg: BerthilConfig,
        plain_cfg: Any,
        calibration: Mapping[str, Any] | None,
        extra: Sequence[tuple[str, str | Path]],
    ) -> list[dict[str, Any]]:
        import yaml

        def data(name: str, media_type: str, raw: bytes) -> dict[str, Any]:
            return {"name": name, "media_type": media_type, "data": raw}

        out = [data("config.yaml", "application/yaml", yaml.safe_dump(plain_cfg).encode())]
        if calibration is not None:
            out.append(
                data("calibration.json", "application/json", json.dumps(calibration).encode())
            )
        files = [
            ("model.xml", cfg.model.mjcf_path, "application/xml"),
            ("bert2.dbc", "drivers/bert2.dbc", "text/plain"),
            ("bert2_drive.eds", cfg.driver.eds_path, "text/plain"),
            ("drive_params.yaml", cfg.drives.params_path, "application/yaml"),
        ]
        for name, path in extra:
            files.append((name, str(path), "application/octet-stream"))
        for name, path, media_type in files:
            p = resolve(path)
            if p.is_file():
                out.append({"name": name, "media_type": media_type, "path": str(p)})
        return out

    # ------------------------------------------------------------------ process

    def _start(self, start_payload: bytes, timeout_s: float) -> None:
        r_in, w_in = os.pipe()
        r_out, w_out = os.pipe()
        with contextlib.suppress(OSError):
            fcntl.fcntl(w_in, _F_SETPIPE_SZ, PIPE_SIZE_BYTES)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "berthil.telemetry.agent", str(r_in), str(w_out)],
                pass_fds=(r_in, w_out),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                close_fds=True,
            )
        finally:
            os.close(r_in)
            os.close(w_out)
        self._fd = w_in
        self._status_fd = r_out
        os.write(w_in, record(Kind.START, start_payload))
        os.set_blocking(w_in, False)
        msg = self._wait_status(("ready", "error"), timeout_s)
        if msg is None or "error" in msg:
            reason = (
                msg["error"]
                if msg is not None
                else f"not ready within telemetry.start_timeout_s = {timeout_s} s"
            )
            self._kill()
            raise TelemetryError(f"telemetry process for robot {self.robot!r}: {reason}")

    def _kill(self) -> None:
        proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        self._close_fd("_fd")
        self._close_fd("_status_fd")
        self._dead = True

    def _close_fd(self, name: str) -> None:
        """Close the descriptor in attribute ``name`` once (-1 afterwards: the number may
        be reused by the next open)."""
        fd = getattr(self, name, -1)
        if fd >= 0:
            setattr(self, name, -1)
            with contextlib.suppress(OSError):
                os.close(fd)

    def _read_status(self, timeout_s: float) -> list[dict[str, Any]]:
        """Status lines available within ``timeout_s`` (0: only those already there)."""
        fd = self._status_fd
        ready, _, _ = select.select([fd], [], [], timeout_s)
        if not ready:
            return []
        data = os.read(fd, 65536)
        if not data:
            self._status_eof = True
            return []
        self._status_buf += data
        *lines, self._status_buf = self._status_buf.split(b"\n")
        out = []
        for line in lines:
            msg = json.loads(line)
            if "param" in msg:
                self._params.append(ParameterRequest(**msg["param"]))
            out.append(msg)
        return out

    def _wait_status(self, keys: Sequence[str], timeout_s: float) -> dict[str, Any] | None:
        deadline = time.monotonic() + timeout_s
        while not self._status_eof and self._status_fd >= 0:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            for msg in self._read_status(left):
                if any(k in msg for k in keys):
                    return msg
        return None

    # ------------------------------------------------------------------ loop side

    def frame_tap(self, timestamp_s: float, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        """Every CAN frame the master sends (``is_rx`` False) or receives; any thread.

        ``timestamp_s`` is on the session clock; ``data`` is immutable (bytes). The frame
        is packed and sent with the next flush (one tuple per frame here: this runs ~10
        times per cycle). Classic CAN: a frame with more than 8 data bytes is not logged
        but counted (the telemetry process's ``frames_too_long``). (Each instance replaces
        this method by an equivalent closure without attribute look-ups.)
        """
        self._frames.append((timestamp_s, arbitration_id, data, is_rx))

    def publish_control(
        self,
        *,
        cycle: int,
        t_s: float,
        state: str,
        q_rad: Vector,
        v_rad_s: Vector,
        x_m: Vector,
        x_r_m: Vector,
        x_d_m: Vector,
        f_ext_n: Vector,
        tau_measured_n_m: Vector,
        tau_gravity_n_m: Vector,
        current_ma: Vector,
        applied_current_ma: Vector,
        current_limit_ma: Vector,
        saturated: Vector,
        c: float,
        dz: float,
        f_hat_norm: float,
        a_hat_norm: float,
        b_hat_norm: float,
        k_hat_norm: float,
        lateness_s: float,
    ) -> None:
        """Publish and log one ``…/control`` sample (the fields of
        :class:`~berthil.telemetry.schemas.ControlSample`, units and shapes as there;
        vectors as lists, tuples or numpy arrays). Packed in binary here; the telemetry
        process builds the JSON. The buffer goes out every ``BATCH_S``.

        Raises:
            TelemetryError: a vector of the wrong length, a value of the wrong type, or a
                Telemetry built without joint names.
        """
        if not self.active:
            return
        self._records.append(
            self._control_record(
                cycle, t_s, state, q_rad, v_rad_s, x_m, x_r_m, x_d_m, f_ext_n,
                tau_measured_n_m, tau_gravity_n_m, current_ma, applied_current_ma,
                current_limit_ma, saturated, c, dz, f_hat_norm, a_hat_norm, b_hat_norm,
                k_hat_norm, lateness_s,
            )
        )  # fmt: skip
        self._buf_records += 1
        if time.perf_counter() >= self._next_write_s:
            self.flush()

    def set_control_source(self, fields: Callable[[Any], Sequence[Any]]) -> None:
        """Let :meth:`publish_control_later` take captures that ``fields`` turns into a
        control sample's values: ``fields(capture)`` returns the arguments of
        :meth:`publish_control` in its order (``cycle, t_s, state, q_rad, …,
        lateness_s``), as values or objects that still hold them at the next flush."""
        self._control_fields = fields

    def publish_control_later(self, capture: Any) -> None:
        """Publish and log one ``…/control`` sample from ``capture`` (not bytes), read
        later through the function given to :meth:`set_control_source`: at the latest at
        the next flush (:data:`MAX_CAPTURES` says when).

        The hot path of :class:`~berthil.loop.telemetry.TelemetryObserver`: the loop only
        keeps the references of its cycle (its objects are new every cycle and never
        changed afterwards), and the values are gathered and packed for several cycles at
        once. The sample keeps its place among the other records.

        Raises (when the captures are packed: here, or in the call that packs them):
            TelemetryError: as :meth:`publish_control`, or no control source was set; the
                records of the batch are then dropped (and counted).
        """
        if not self.active:
            return
        self._records.append(capture)
        self._buf_records += 1
        self._captures += 1
        if time.perf_counter() >= self._next_write_s:
            self.flush()
        elif self._captures >= MAX_CAPTURES:
            self._pack_captures()

    def _pack_captures(self) -> None:
        """Replace the captures of the current batch by their control records."""
        fields = self._control_fields
        records = self._records
        pack = self._control_record
        try:
            for i in range(self._first_capture, len(records)):
                r = records[i]
                if r.__class__ is not bytes:
                    if fields is None:
                        raise TelemetryError(
                            "publish_control_later needs set_control_source() first"
                        )
                    records[i] = pack(*fields(r))
        except TelemetryError:  # a batch that cannot be packed is not sent
            self.stats.dropped_records += self._buf_records
            records.clear()
            self._buf_records = self._captures = self._first_capture = 0
            raise
        self._first_capture = len(records)
        self._captures = 0

    def _control_record(
        self,
        cycle: int,
        t_s: float,
        state: str,
        q_rad: Vector,
        v_rad_s: Vector,
        x_m: Vector,
        x_r_m: Vector,
        x_d_m: Vector,
        f_ext_n: Vector,
        tau_measured_n_m: Vector,
        tau_gravity_n_m: Vector,
        current_ma: Vector,
        applied_current_ma: Vector,
        current_limit_ma: Vector,
        saturated: Vector,
        c: float,
        dz: float,
        f_hat_norm: float,
        a_hat_norm: float,
        b_hat_norm: float,
        k_hat_norm: float,
        lateness_s: float,
    ) -> bytes:
        """One binary control record (header included)."""
        nd = np.ndarray  # vectors: numpy arrays via tolist (their items are slow to pack)
        try:
            return self._pack_control(
                Kind.CONTROL, self._control_size, t_s, cycle, t_s,
                self._states.get(state) or self._state_code(state),
                *(q_rad.tolist() if isinstance(q_rad, nd) else q_rad),
                *(v_rad_s.tolist() if isinstance(v_rad_s, nd) else v_rad_s),
                *(x_m.tolist() if isinstance(x_m, nd) else x_m),
                *(x_r_m.tolist() if isinstance(x_r_m, nd) else x_r_m),
                *(x_d_m.tolist() if isinstance(x_d_m, nd) else x_d_m),
                *(f_ext_n.tolist() if isinstance(f_ext_n, nd) else f_ext_n),
                *(tau_measured_n_m.tolist() if isinstance(tau_measured_n_m, nd)
                  else tau_measured_n_m),
                *(tau_gravity_n_m.tolist() if isinstance(tau_gravity_n_m, nd)
                  else tau_gravity_n_m),
                *(current_ma.tolist() if isinstance(current_ma, nd) else current_ma),
                *(applied_current_ma.tolist() if isinstance(applied_current_ma, nd)
                  else applied_current_ma),
                *(current_limit_ma.tolist() if isinstance(current_limit_ma, nd)
                  else current_limit_ma),
                *(saturated.tolist() if isinstance(saturated, nd) else saturated),
                c, dz, f_hat_norm, a_hat_norm, b_hat_norm, k_hat_norm, lateness_s,
            )  # fmt: skip
        except (struct.error, TypeError) as exc:
            vectors = (q_rad, v_rad_s, x_m, x_r_m, x_d_m, f_ext_n, tau_measured_n_m,
                       tau_gravity_n_m, current_ma, applied_current_ma, current_limit_ma,
                       saturated)  # fmt: skip
            raise self._control_error(vectors, exc) from exc

    def _state_code(self, state: str) -> bytes:
        code = state.encode()
        if len(code) > STATE_BYTES:
            raise TelemetryError(
                f"controller state name {state!r} is longer than {STATE_BYTES} bytes"
            )
        self._states[state] = code
        return code

    def _control_error(self, vectors: Sequence[Any], exc: Exception) -> TelemetryError:
        codec = self._codec
        if codec is None:
            return TelemetryError("control samples need the joint names (joint_names=...)")
        wrong = {
            name: f"{len(v)} values, expected {size}"
            for (name, _), size, v in zip(CONTROL_VECTORS, codec.sizes, vectors, strict=False)
            if len(v) != size
        }
        if len(vectors[-1]) != codec.n_joints:
            wrong[CONTROL_FLAGS] = f"{len(vectors[-1])} values, expected {codec.n_joints}"
        what = wrong or "a value of the wrong type"
        return TelemetryError(f"control sample does not fit its record ({exc}): {what}")

    def publish_drives(
        self, fb: FeedbackSet, health: HealthSnapshot | Callable[[], HealthSnapshot]
    ) -> None:
        """``…/drives`` every ``telemetry.drives_every_n_cycles`` (by ``fb.cycle``).

        ``health`` may be a callable (``session.health``): it is called only when due.
        """
        if not self.active or fb.cycle % self._drives_every:
            return
        from berthil.telemetry.samples import drives_sample

        snapshot = health() if callable(health) else health
        self._add(Kind.DRIVES, encode(drives_sample(fb, snapshot, self._joint_names)), fb.t_s)

    def publish_truth(
        self, cycle: int, t_s: float, truth: GroundTruth | Callable[[], GroundTruth]
    ) -> None:
        """``…/truth`` every ``telemetry.truth_every_n_cycles``; ``truth`` may be a callable."""
        if not self.active or cycle % self._truth_every:
            return
        from berthil.telemetry.samples import truth_sample

        snapshot = truth() if callable(truth) else truth
        self._add(Kind.TRUTH, encode(truth_sample(cycle, t_s, snapshot)), t_s)

    def event(
        self,
        kind: EventKind,
        name: str,
        detail: str = "",
        *,
        t_s: float | None = None,
        cycle: int | None = None,
    ) -> None:
        """Publish and log an event (state change, fault, experiment phase); sent at once."""
        if not self.active:
            return
        t = self.clock.now_s() if t_s is None else t_s
        self._add(
            Kind.EVENT, encode(Event(t_s=t, cycle=cycle, kind=kind, name=name, detail=detail)), t
        )
        self.flush()

    def set_calibration(self, calibration: Mapping[str, Any]) -> None:
        """Answer ``…/config`` queries with this calibration from now on."""
        if not self.active:
            return
        self._session_info["calibration"] = dict(calibration)
        self._add(Kind.SESSION_INFO, json.dumps(self._session_info).encode(), 0.0)
        self.flush()

    @property
    def _joint_names(self) -> list[str]:
        return list(self._session_info["session"]["joint_names"])

    def _add(self, kind: Kind, payload: bytes, t_s: float) -> None:
        if self._captures:  # a heavy cycle anyway (see MAX_CAPTURES)
            self._pack_captures()
        self._records.append(HEADER.pack(kind, len(payload), t_s) + payload)
        self._buf_records += 1

    def _pack_classic(self, batch: list[tuple[float, int, bytes, bool]]) -> tuple[bytes, int]:
        """The frames payload of the classic CAN frames of ``batch`` (the others counted as
        dropped) and their number."""
        ok = [f for f in batch if len(f[2]) <= MAX_DLC]
        self.stats.dropped_frames += len(batch) - len(ok)
        pack = FRAME.pack
        return b"".join([pack(t, i, rx, len(d), d) for t, i, d, rx in ok]), len(ok)

    @property
    def queued_records(self) -> int:
        """Records handed over but not yet (fully) written to the telemetry process."""
        return sum(int(b[1]) for b in self._unsent) + self._buf_records

    def flush(self) -> None:
        """Send everything buffered (frames included) to the telemetry process; never blocks."""
        if not self.active:
            return
        self._next_write_s = time.perf_counter() + BATCH_S
        if self._captures:
            self._pack_captures()
        frames = self._frames
        n_frames = len(frames)
        if n_frames:
            batch = frames[:n_frames]
            del frames[:n_frames]  # frames tapped meanwhile (other threads) stay for the next flush
            pack = FRAME.pack
            try:  # a frame longer than 8 bytes keeps its dlc: the telemetry process drops it
                payload = b"".join([pack(t, i, rx, len(d), d) for t, i, d, rx in batch])
            except struct.error:  # longer than 255 bytes: not even its dlc fits
                payload, n_frames = self._pack_classic(batch)
            self._records.append(HEADER.pack(Kind.FRAMES, len(payload), 0.0))
            self._records.append(payload)  # counted as frames, not as a record
        if not self._records:
            return
        buf, records = b"".join(self._records), self._buf_records
        self._records.clear()
        self._buf_records = self._first_capture = 0
        if self._unsent_bytes > self._queue_bytes and self.wait_when_full and not self._dead:
            self._wait_for_room()
        if self._dead or self._unsent_bytes > self._queue_bytes:
            self.stats.dropped_records += records
            self.stats.dropped_frames += n_frames
            if self._unsent and not self._dead:
                self._send()
            return
        self._unsent.append([memoryview(buf), records, n_frames])
        self._unsent_bytes += len(buf)
        self._send()

    def _send(self) -> None:
        """Write as much of the queued batches as the pipe takes (non-blocking unless the
        descriptor was made blocking)."""
        unsent = self._unsent
        try:
            written = os.writev(self._fd, [b[0] for b in itertools.islice(unsent, IOV_MAX_BATCHES)])
        except BlockingIOError:
            return
        except OSError:  # the telemetry process is gone: what is queued is lost
            self._die()
            return
        self._unsent_bytes -= written
        self.stats.bytes += written
        stats = self.stats
        while written:
            batch = unsent[0]
            size = len(batch[0])
            if size > written:
                batch[0] = batch[0][written:]
                break
            written -= size
            unsent.popleft()
            stats.records += batch[1]
            stats.frames += batch[2]

    def _wait_for_room(self) -> None:
        """Write queued batches, waiting on the pipe, until the queue is within
        ``queue_bytes`` or :data:`WAIT_FOR_ROOM_S` passed (a stuck telemetry process: the
        batch is then dropped and counted as without waiting)."""
        start = time.perf_counter()
        deadline = start + WAIT_FOR_ROOM_S
        while self._unsent and self._unsent_bytes > self._queue_bytes and not self._dead:
            left = deadline - time.perf_counter()
            if left <= 0.0:
                break
            try:
                _, writable, _ = select.select([], [self._fd], [], left)
            except (OSError, ValueError):  # the descriptor is gone
                self._die()
                break
            if writable:
                self._send()
        self.stats.waits += 1
        self.stats.waited_s += time.perf_counter() - start

    def _die(self) -> None:
        self._dead = True
        for _, records, frames in self._unsent:
            self.stats.dropped_records += records
            self.stats.dropped_frames += frames
        self._unsent.clear()
        self._unsent_bytes = 0

    # ------------------------------------------------------------------ control

    @property
    def alive(self) -> bool:
        """The telemetry process is running."""
        return (
            self.active and not self._dead and self._proc is not None and self._proc.poll() is None
        )

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Block until a subscriber of ``…/control`` is connected (for tests and tools)."""
        if not self.zenoh_on or self._dead:
            return False
        self.flush()
        self._blocking_write(
            record(Kind.WAIT_SUBSCRIBER, json.dumps({"timeout_s": timeout_s}).encode())
        )
        msg = self._wait_status(("subscribed",), timeout_s + 5.0)
        return bool(msg and msg["subscribed"])

    def poll_parameters(self) -> list[ParameterRequest]:
        """Parameter requests received since the last call (empty unless the channel is on)."""
        if not self.active or self._dead:
            return []
        self._read_status(0.0)
        out, self._params = self._params, []
        return out

    def _blocking_write(self, data: bytes) -> None:
        """Write everything queued plus ``data`` (only outside the control loop)."""
        if self._dead:
            return
        os.set_blocking(self._fd, True)
        try:
            while self._unsent and not self._dead:
                self._send()
            if not self._dead:
                view = memoryview(data)
                while view:
                    view = view[os.write(self._fd, view) :]
        except OSError:
            self._die()
        finally:
            if not self._dead:
                os.set_blocking(self._fd, False)

    def close(self) -> TelemetryStats:
        """Send what is left, let the telemetry process finish the log; safe twice."""
        if self._closed or not self.active:
            self._closed = True
            return self.stats
        self._closed = True
        try:
            self.flush()
            if not self._dead:
                self._blocking_write(record(Kind.CLOSE, b""))
            if self._dead:  # the end of the pipe tells a live process to finish the log
                self._close_fd("_fd")
            msg = self._wait_status(("closed", "error"), CLOSE_TIMEOUT_S)
            if msg is not None:
                self.stats.agent = msg.get("closed") or {"error": msg.get("error")}
            if self._proc is not None:
                self._proc.wait(CLOSE_TIMEOUT_S)
        finally:
            self._kill()
        return self.stats

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _frame_tap(
    append: Callable[[tuple[float, int, bytes, bool]], None],
) -> Callable[[float, int, bytes, bool], None]:
    def frame_tap(timestamp_s: float, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        append((timestamp_s, arbitration_id, data, is_rx))

    return frame_tap


def _ignore_frame(timestamp_s: float, arbitration_id: int, data: bytes, is_rx: bool) -> None:
    """The frame tap of an inactive Telemetry (nothing would ever send the frames)."""


def _no_joint_names(*values: Any) -> bytes:
    raise TelemetryError("control samples need the joint names (Telemetry(joint_names=...))")


__all__ = ["ParameterRequest", "Telemetry", "TelemetryStats", "git_revision", "versions"]
