"""The MCAP session log: every telemetry key, every CAN frame, metadata and attachments.

One :class:`SessionWriter` per file. Channels are the keys of
:class:`~berthil.telemetry.keys.KeySpace` (topic = key), each with its named JSON Schema,
registered when the file is created, so even a truncated file starts with all of them;
metadata and attachments follow at once (MCAP writes them outside chunks).

Crash safety: a chunk is closed when it holds ``chunk_size_bytes`` (uncompressed) or
when ``flush_interval_s`` have passed since the last flush, and each flush hands the
bytes to the OS. A writer killed with SIGKILL therefore loses at most the open chunk
(about ``flush_interval_s``); ``berthil log recover`` rewrites what is left into a
valid file.

Log times: ``log_time = epoch_ns + (t_s − t0_s) · 1e9`` where ``t_s`` is the session
clock time carried in each message (the same clock as ``FeedbackSet.t_s``), ``t0_s``
that clock at the start and ``epoch_ns`` the wall clock (UTC) at the start.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import msgspec
from mcap.writer import CompressionType, Writer

from berthil.telemetry.keys import KeySpace
from berthil.telemetry.schemas import (
    SCHEMA_NAMES,
    FoxgloveJointState,
    FoxgloveJointStates,
    FoxgloveTime,
    can_frame_payload,
    encode,
    json_schema_bytes,
)

if TYPE_CHECKING:
    from berthil.config.telemetry_schema import LogConfig

PROFILE = ""
LIBRARY = "berthil"
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class _JointFields(msgspec.Struct):
    """The part of a ControlSample the joint states need (msgspec skips the rest)."""

    q_rad: list[float]
    v_rad_s: list[float]
    tau_measured_n_m: list[float]


_joint_decoder = msgspec.json.Decoder(_JointFields)


@dataclass(slots=True)
class WriterStats:
    messages: int = 0
    frames: int = 0
    chunks_flushed: int = 0


class SessionWriter:
    """Writes one MCAP session file (see the module docstring).

    Args:
        path: the file to create (its folder is created).
        keys: the robot's key space (channel topics).
        cfg: the ``log:`` config (chunk size, flush interval, compression, joint states).
        epoch_ns: wall-clock time at ``t0_s`` [ns since the Unix epoch].
        t0_s: session clock time at the start [s].
        channel: the CAN channel name stored in every frame message.
        joint_names: names for ``foxglove.JointStates`` (joint order).
    """

    def __init__(
        self,
        path: Path,
        keys: KeySpace,
        cfg: LogConfig,
        *,
        epoch_ns: int,
        t0_s: float,
        channel: str,
        joint_names: Sequence[str],
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream: BinaryIO = open(self.path, "wb")  # noqa: SIM115  (closed by close())
        self._writer = Writer(
            self._stream,
            chunk_size=cfg.chunk_size_bytes,
            compression=_COMPRESSION[cfg.compression],
        )
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self.keys = keys
        self.epoch_ns = int(epoch_ns)
        self.t0_s = float(t0_s)
        self.channel = channel
        self.joint_names = tuple(joint_names)
        self._flush_interval_s = cfg.flush_interval_s
        self._joint_every = cfg.joint_states_every_n_cycles
        self._controls = 0
        self._last_flush_s = time.monotonic()
        self.stats = WriterStats()
        self._channel_ids: dict[str, int] = {}
        self._control_topic = keys.control
        schema_ids: dict[str, int] = {}
        for topic, cls in keys.logged().items():
            name = SCHEMA_NAMES[cls]
            if name not in schema_ids:
                schema_ids[name] = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json_schema_bytes(cls)
                )
            self._channel_ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[name]
            )
        self._closed = False
        self.flush()

    # ------------------------------------------------------------------ time

    def log_time_ns(self, t_s: float) -> int:
        """MCAP log time of session clock time ``t_s`` [ns]."""
        return max(0, self.epoch_ns + round((t_s - self.t0_s) * 1e9))

    # ------------------------------------------------------------------ records

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self.flush()

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._writer.add_attachment(
            create_time=self.epoch_ns,
            log_time=self.epoch_ns,
            name=name,
            media_type=media_type,
            data=data,
        )
        self.flush()

    def write(self, topic: str, t_s: float, payload: bytes) -> None:
        """Write one encoded message on ``topic`` (a logged key) at session time ``t_s``."""
        log_time = self.log_time_ns(t_s)
        self._writer.add_message(
            channel_id=self._channel_ids[topic],
            log_time=log_time,
            data=payload,
            publish_time=log_time,
        )
        self.stats.messages += 1
        if topic == self._control_topic:
            self._controls += 1
            if self.joint_names and self._controls % self._joint_every == 1 % self._joint_every:
                self._write_joint_states(log_time, payload)

    def _write_joint_states(self, log_time: int, control_payload: bytes) -> None:
        j = _joint_decoder.decode(control_payload)
        msg = FoxgloveJointStates(
            timestamp=FoxgloveTime(log_time // 1_000_000_000, log_time % 1_000_000_000),
            joints=[
                FoxgloveJointState(name=n, position=q, velocity=v, effort=tau)
                for n, q, v, tau in zip(
                    self.joint_names, j.q_rad, j.v_rad_s, j.tau_measured_n_m, strict=False
                )
            ],
        )
        self._writer.add_message(
            channel_id=self._channel_ids[self.keys.joint_states],
            log_time=log_time,
            data=encode(msg),
            publish_time=log_time,
        )
        self.stats.messages += 1

    def frame_payload(self, t_s: float, arbitration_id: int, data: bytes, is_rx: bool) -> bytes:
        """The ``berthil.CanFrame`` bytes of one frame (also the elements of a CanFrameBatch)."""
        return can_frame_payload(t_s, arbitration_id, data, is_rx, self.channel)

    def write_frame_payload(self, t_s: float, payload: bytes) -> None:
        self.write(self.keys.can, t_s, payload)
        self.stats.frames += 1

    def write_frames(self, frames: Iterable[tuple[float, int, bytes, bool]]) -> list[bytes]:
        """Write CAN frames ``(t_s, arbitration_id, data, is_rx)`` as ``berthil.CanFrame``
        messages (as :meth:`frame_payload` + :meth:`write_frame_payload` each, in one loop:
        ~13 per control cycle) and return their payloads."""
        add = self._writer.add_message
        channel_id = self._channel_ids[self.keys.can]
        channel, epoch_ns, t0_s = self.channel, self.epoch_ns, self.t0_s
        out = []
        for t, fid, data, rx in frames:
            payload = can_frame_payload(t, fid, data, rx, channel)
            log_time = max(0, epoch_ns + round((t - t0_s) * 1e9))  # as log_time_ns
            add(channel_id=channel_id, log_time=log_time, data=payload, publish_time=log_time)
            out.append(payload)
        self.stats.messages += len(out)
        self.stats.frames += len(out)
        return out

    # ------------------------------------------------------------------ flushing

    def maybe_flush(self) -> None:
        """Flush if ``flush_interval_s`` have passed since the last flush."""
        if time.monotonic() - self._last_flush_s >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand every byte to the OS."""
        self._writer.flush()
        self._last_flush_s = time.monotonic()
        self.stats.chunks_flushed += 1

    def sync(self) -> None:
        """:meth:`flush`, then fsync (for the end of a session)."""
        self.flush()
        os.fsync(self._stream.fileno())

    def close(self) -> None:
        """Write the summary and close the file; safe twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()


__all__ = ["LIBRARY", "SessionWriter", "WriterStats"]
