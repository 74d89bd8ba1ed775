"""The telemetry process: reads the loop's records from a pipe, publishes them, logs them.

Started by :class:`~berthil.telemetry.facade.Telemetry` as
``python -m berthil.telemetry.agent FD_IN FD_OUT``; everything that costs time (Zenoh
puts, MCAP chunks, compression, file I/O) happens here, in its own process and its own
GIL, never in the control loop. It

* builds the JSON of each control record (binary from the loop,
  :class:`~berthil.telemetry.wire.ControlCodec`) and of each frame;
* publishes every sample on its key (reliable, blocking congestion control: on loopback
  none is lost) and every frames record as one ``…/can`` batch;
* writes the MCAP session log (:class:`~berthil.log.writer.SessionWriter`);
* holds the liveliness token ``…/alive`` while the controller runs and answers
  ``…/config`` queries (running config, calibration, session);
* forwards allowed ``…/params/<key.path>`` puts to the loop only when the parameter
  channel is enabled (otherwise no subscriber exists at all);
* ignores Ctrl-C (the controller's stop sequence is still logged) and finishes the log
  when the loop closes it or the pipe ends (the controller exited or was killed).

Status lines to the loop (JSON, one per line): ``ready``, ``error``, ``subscribed``,
``param``, ``closed``.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from berthil.config.telemetry_schema import LogConfig, ZenohConfig
from berthil.log.writer import SessionWriter
from berthil.telemetry.keys import KeySpace
from berthil.telemetry.schemas import (
    SCHEMA_NAMES,
    ControlSample,
    Event,
    can_frame_payload,
    encode,
)
from berthil.telemetry.wire import MAX_DLC, ControlCodec, Kind, RecordReader, unpack_frames
from berthil.telemetry.zsession import controller_config, open_session

READ_SIZE = 1 << 20
POLL_S = 0.005
"""The agent polls the pipe: it sleeps this long when the pipe is empty [s]. A reader
blocked in ``read``/``select`` would be woken by every cycle's write, which costs the
writing control loop a wake-up in the kernel and both processes a context switch per
cycle; polling takes a cycle's records in batches of about 5 ms instead."""


class Attachment(msgspec.Struct, frozen=True):
    name: str
    media_type: str
    path: str | None = None
    data: bytes | None = None


class StartInfo(msgspec.Struct, frozen=True, kw_only=True):
    """What the loop tells the agent in its first record."""

    robot: str
    channel: str
    joint_names: list[str]
    epoch_ns: int
    t0_s: float
    log_path: str | None
    log: LogConfig | None
    zenoh: ZenohConfig | None
    params_enabled: bool
    params_allowed: list[str]
    nice: int = 0
    """The process's nice value (with SCHED_BATCH): :func:`yield_to_the_loop`."""
    metadata: dict[str, dict[str, str]]
    attachments: list[Attachment]
    session: dict[str, Any]
    """The answer to ``…/config`` queries: config, calibration, session (paths, times)."""


_start_decoder = msgspec.json.Decoder(StartInfo)


class _Status:
    """Status lines to the loop; non-blocking, so a loop that stops reading cannot stall us."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._lock = threading.Lock()
        self.dropped = 0
        os.set_blocking(fd, False)

    def send(self, **msg: Any) -> None:
        line = json.dumps(msg).encode() + b"\n"
        with self._lock:
            try:
                os.write(self._fd, line)
            except BlockingIOError:
                self.dropped += 1
            except BrokenPipeError:
                self.dropped += 1


class Agent:
    """Zenoh and the MCAP writer for one session (see the module docstring)."""

    def __init__(self, start: StartInfo, status: _Status) -> None:
        self.start = start
        self.status = status
        self.keys = KeySpace(start.robot)
        self.writer: SessionWriter | None = None
        self.session: zenoh.Session | None = None
        self._pubs: dict[str, Any] = {}
        self._events: collections.deque[bytes] = collections.deque()
        self._session_answer = json.dumps(start.session).encode()
        self.published = 0
        self.last_t_s = start.t0_s
        """Session time of the latest sample (time stamp of the agent's own events) [s]."""
        self.params_forwarded = 0
        self.params_refused = 0
        self.frames_too_long = 0
        self._codec = ControlCodec(len(start.joint_names)) if start.joint_names else None
        self._can_key = self.keys.can
        self._topic = {
            Kind.CONTROL: self.keys.control,
            Kind.DRIVES: self.keys.drives,
            Kind.TRUTH: self.keys.truth,
            Kind.EVENT: self.keys.events,
        }
        if start.log is not None and start.log_path is not None:
            self.writer = SessionWriter(
                Path(start.log_path),
                self.keys,
                start.log,
                epoch_ns=start.epoch_ns,
                t0_s=start.t0_s,
                channel=start.channel,
                joint_names=start.joint_names,
            )
            for name, data in start.metadata.items():
                self.writer.add_metadata(name, data)
            for att in start.attachments:
                self.writer.add_attachment(att.name, att.media_type, _attachment_bytes(att))
        if start.zenoh is not None:
            self._open_zenoh(start.zenoh)

    def _open_zenoh(self, zcfg: ZenohConfig) -> None:
        s = open_session(controller_config(zcfg), f"robot {self.start.robot!r} telemetry")
        self.session = s
        for key, cls in self.keys.published().items():
            self._pubs[key] = s.declare_publisher(
                key,
                encoding=zenoh.Encoding.APPLICATION_JSON.with_schema(SCHEMA_NAMES[cls]),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
        self._queryable = s.declare_queryable(self.keys.config, self._on_query)
        self._token = s.liveliness().declare_token(self.keys.alive)
        self._params_sub = None
        if self.start.params_enabled:
            self._params_sub = s.declare_subscriber(f"{self.keys.params}/**", self._on_param)

    # ------------------------------------------------------------------ zenoh callbacks

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(self.keys.config, self._session_answer)

    def _on_param(self, sample: zenoh.Sample) -> None:
        key_path = str(sample.key_expr).removeprefix(self.keys.params + "/")
        try:
            value = json.loads(bytes(sample.payload))
        except ValueError as exc:
            self._param_event("warning", key_path, f"refused: payload is not JSON ({exc})")
            self.params_refused += 1
            return
        if key_path not in self.start.params_allowed:
            self._param_event("warning", key_path, "refused: not in telemetry.params.allowed")
            self.params_refused += 1
            return
        self.params_forwarded += 1
        self.status.send(param={"key_path": key_path, "value": value})
        self._param_event("info", key_path, f"forwarded to the controller: {value!r}")

    def _param_event(self, kind: str, key_path: str, detail: str) -> None:
        ev = Event(
            t_s=self.last_t_s,
            cycle=None,
            kind=kind,  # type: ignore[arg-type]
            name=f"param {key_path}",
            detail=detail,
        )
        self._events.append(encode(ev))

    # ------------------------------------------------------------------ records

    def handle(self, kind: Kind, t_s: float, payload: bytes) -> None:
        topic = self._topic.get(kind)
        if topic is not None:
            if kind is Kind.CONTROL:
                payload = self.control_json(payload)
            self.last_t_s = t_s
            self._publish(topic, payload)
            if self.writer is not None:
                self.writer.write(topic, t_s, payload)
        elif kind is Kind.FRAMES:
            self._frames(payload)
        elif kind is Kind.WAIT_SUBSCRIBER:
            timeout_s = float(json.loads(payload)["timeout_s"])
            self.status.send(subscribed=self.wait_for_subscriber(timeout_s))
        elif kind is Kind.SESSION_INFO:
            self._session_answer = payload

    def control_json(self, record: bytes) -> bytes:
        """The ``berthil.ControlSample`` JSON of one binary control record."""
        if self._codec is None:
            raise ValueError("a control record arrived but the session has no joint names")
        return encode(ControlSample(**self._codec.unpack(record)))  # type: ignore[arg-type]

    def _publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is not None:
            pub.put(payload)
            self.published += 1

    def _frames(self, payload: bytes) -> None:
        frames = list(unpack_frames(payload))
        if any(len(f[2]) > MAX_DLC for f in frames):  # cut to 8 bytes on the way: not logged
            for _, fid, data, _ in frames:
                if len(data) > MAX_DLC:
                    self._frame_too_long(fid, len(data))
            frames = [f for f in frames if len(f[2]) <= MAX_DLC]
        if self.writer is not None:
            parts = self.writer.write_frames(frames)
        else:
            channel = self.start.channel
            parts = [can_frame_payload(t, fid, data, rx, channel) for t, fid, data, rx in frames]
        if parts:
            self._publish(self._can_key, b'{"frames":[' + b",".join(parts) + b"]}")

    def _frame_too_long(self, fid: int, dlc: int) -> None:
        self.frames_too_long += 1
        if self.frames_too_long == 1:
            ev = Event(t_s=self.last_t_s, cycle=None, kind="warning", name="frame too long",
                       detail=f"id 0x{fid:03x} with {dlc} data bytes (classic CAN: 8) is not"
                       " logged; later ones are counted (frames_too_long)")  # fmt: skip
            self._events.append(encode(ev))

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Wait (real time) until ``…/control`` has a matching subscriber."""
        pub = self._pubs.get(self.keys.control)
        if pub is None:
            return False
        deadline = time.monotonic() + timeout_s
        while True:
            if pub.matching_status.matching:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def tick(self) -> None:
        while self._events:
            payload = self._events.popleft()
            self._publish(self.keys.events, payload)
            if self.writer is not None:
                self.writer.write(self.keys.events, self.last_t_s, payload)
        if self.writer is not None:
            self.writer.maybe_flush()

    def close(self) -> dict[str, Any]:
        self.tick()
        stats: dict[str, Any] = {
            "published": self.published,
            "params_forwarded": self.params_forwarded,
            "params_refused": self.params_refused,
            "frames_too_long": self.frames_too_long,
        }
        try:
            if self.writer is not None:
                self.writer.close()
                stats["messages"] = self.writer.stats.messages
                stats["frames"] = self.writer.stats.frames
                stats["path"] = str(self.writer.path)
        finally:
            if self.session is not None:
                self.session.close()
        return stats


def _attachment_bytes(att: Attachment) -> bytes:
    if att.data is not None:
        return att.data
    if att.path is None:
        return b""
    return Path(att.path).read_bytes()


def yield_to_the_loop(nice: int) -> None:
    """Let the control loop run first when the two compete for a core: SCHED_BATCH (this
    process never preempts another task on waking up: the loop's cycle is not cut by the
    agent's 5 ms polls) and ``nice`` (a smaller share of a busy core; at 5 still ~3x
    what the agent needs at 1 kHz against two busy tasks on two cores). Linux only
    (elsewhere nothing changes); called before Zenoh starts its threads, which inherit
    both."""
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_BATCH"):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    if nice > 0:
        os.nice(nice)


def run(fd_in: int, fd_out: int) -> int:
    """The agent's main loop; returns the exit code."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    status = _Status(fd_out)
    reader = RecordReader()
    agent: Agent | None = None
    backlog: list[tuple[Kind, float, bytes]] = []
    closing = False
    try:
        while agent is None:
            data = os.read(fd_in, READ_SIZE)
            if not data:
                return 1
            records = list(reader.feed(data))
            for i, (kind, _t, payload) in enumerate(records):
                if kind is Kind.START:
                    start = _start_decoder.decode(payload)
                    yield_to_the_loop(start.nice)
                    agent = Agent(start, status)
                    backlog = records[i + 1 :]
                    break
        status.send(ready={"pid": os.getpid(), "path": agent.start.log_path})
        for kind, t_s, payload in backlog:
            if kind is Kind.CLOSE:
                closing = True
                break
            agent.handle(kind, t_s, payload)
        os.set_blocking(fd_in, False)
        while not closing:
            try:
                data = os.read(fd_in, READ_SIZE)
            except BlockingIOError:
                agent.tick()
                time.sleep(POLL_S)
                continue
            if not data:
                break
            for kind, t_s, payload in reader.feed(data):
                if kind is Kind.CLOSE:
                    closing = True
                    break
                agent.handle(kind, t_s, payload)
            agent.tick()
    except Exception as exc:  # noqa: BLE001  (reported to the loop, then the exit code)
        status.send(error=f"{type(exc).__name__}: {exc}")
        if agent is not None:
            agent.close()
        return 1
    status.send(closed=agent.close())
    return 0


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    return run(int(args[0]), int(args[1]))


if __name__ == "__main__":
    sys.exit(main())
