"""``berthil record``: write a running controller's telemetry, received over Zenoh, to MCAP.

The file has the same channels, schemas and payloads as the one the controller writes
itself: ``…/can`` batches are split into one ``berthil.CanFrame`` message per frame,
``foxglove.JointStates`` are derived from ``…/control``, and the log times use the
controller's session epoch (from its ``…/config`` answer). Zenoh callbacks only queue
what arrives; one thread writes the file.
"""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import yaml
import zenoh

from berthil.log.writer import SessionWriter
from berthil.telemetry.keys import KeySpace
from berthil.telemetry.schemas import CanFrameBatch, encode
from berthil.telemetry.zsession import TelemetryError

if TYPE_CHECKING:
    from berthil.config.schema import BerthilConfig


class _Stamp(msgspec.Struct):
    t_s: float


_stamp = msgspec.json.Decoder(_Stamp)
_batch = msgspec.json.Decoder(CanFrameBatch)
_STOP = ("", b"")


def query_session(
    session: zenoh.Session, keys: KeySpace, timeout_s: float
) -> dict[str, Any] | None:
    """The controller's ``…/config`` answer (config, calibration, session), or None."""
    for reply in session.get(keys.config, timeout=timeout_s):
        if reply.ok is not None:
            answer: dict[str, Any] = json.loads(bytes(reply.ok.payload))
            return answer
    return None


def controller_alive(session: zenoh.Session, keys: KeySpace, timeout_s: float) -> bool:
    """A controller's liveliness token ``…/alive`` exists."""
    return any(r.ok is not None for r in session.liveliness().get(keys.alive, timeout=timeout_s))


def wait_for_controller(
    session: zenoh.Session, keys: KeySpace, wait_s: float, poll_s: float = 0.2
) -> bool:
    """Poll the liveliness token for up to ``wait_s`` (real time); True once it exists."""
    deadline = time.monotonic() + wait_s
    while True:
        if controller_alive(session, keys, min(poll_s, 1.0)):
            return True
        if time.monotonic() >= deadline:
            return False


@dataclass(slots=True)
class RecordStats:
    path: Path
    messages: int = 0
    frames: int = 0
    controller_left: bool = False


class ZenohRecorder:
    """Subscribes ``berthil/<robot>/**`` and writes one MCAP file (see the module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        cfg: BerthilConfig,
        keys: KeySpace,
        path: Path,
        answer: dict[str, Any],
    ) -> None:
        info = answer.get("session", {})
        self.keys = keys
        self.stats = RecordStats(path=path)
        self._queue: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        channel = str(answer.get("config", {}).get("bus", {}).get("channel", ""))
        self.writer = SessionWriter(
            path,
            keys,
            cfg.log,
            epoch_ns=int(info.get("epoch_ns", 0)),
            t0_s=float(info.get("t0_s", 0.0)),
            channel=channel,
            joint_names=list(info.get("joint_names", [])),
        )
        self.writer.add_metadata(
            "session", {k: "" if v is None else str(v) for k, v in info.items()}
        )
        self.writer.add_metadata("recorder", {"tool": "berthil record"})
        if answer.get("config") is not None:
            self.writer.add_attachment(
                "config.yaml", "application/yaml", yaml.safe_dump(answer["config"]).encode()
            )
        if answer.get("calibration") is not None:
            self.writer.add_attachment(
                "calibration.json", "application/json", json.dumps(answer["calibration"]).encode()
            )
        self._logged = {keys.control, keys.drives, keys.truth, keys.events}
        self._sub = session.declare_subscriber(keys.all, self._on_sample)
        self._alive_sub = session.liveliness().declare_subscriber(keys.alive, self._on_alive)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put((str(sample.key_expr), bytes(sample.payload)))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._queue.put(_STOP)

    def run(self, until: Callable[[], bool]) -> RecordStats:
        """Write until ``until()`` is true or the controller's token goes away."""
        try:
            while not until():
                try:
                    key, payload = self._queue.get(timeout=0.05)
                except queue.Empty:
                    self.writer.maybe_flush()
                    continue
                if (key, payload) == _STOP:
                    self.stats.controller_left = True
                    self._drain()
                    break
                self._write(key, payload)
                self.writer.maybe_flush()
        finally:
            self._sub.undeclare()
            self._alive_sub.undeclare()
            self._drain()
            self.writer.close()
        return self.stats

    def _drain(self) -> None:
        while True:
            try:
                key, payload = self._queue.get_nowait()
            except queue.Empty:
                return
            if (key, payload) != _STOP:
                self._write(key, payload)

    def _write(self, key: str, payload: bytes) -> None:
        if key in self._logged:
            self.writer.write(key, _stamp.decode(payload).t_s, payload)
            self.stats.messages += 1
        elif key == self.keys.can:
            for frame in _batch.decode(payload).frames:
                self.writer.write_frame_payload(frame.t_s, encode(frame))
                self.stats.frames += 1


def default_record_path(cfg: BerthilConfig, robot: str) -> Path:
    from berthil.paths import resolve
    from berthil.telemetry.facade import claim_session_path

    return claim_session_path(resolve(cfg.log.folder), robot, datetime.now(timezone.utc), "_record")


def no_controller_message(keys: KeySpace, endpoints: list[str]) -> str:
    where = ", ".join(endpoints) if endpoints else "the configured zenoh endpoints"
    return (
        f"no controller is running for robot {keys.robot!r}: no liveliness token"
        f" {keys.alive} at {where} (start one with `berthil run`, or pass --connect /"
        " --zenoh-config / --set telemetry.robot=...)"
    )


__all__ = [
    "RecordStats",
    "TelemetryError",
    "ZenohRecorder",
    "controller_alive",
    "default_record_path",
    "no_controller_message",
    "query_session",
    "wait_for_controller",
]
