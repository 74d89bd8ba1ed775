"""Fuzzing a lock-step session: random and forged frames into both ends of a running bus.

:func:`fuzz_lockstep` runs a :class:`~berthil.session.LockstepSession` and, between its
cycles and while the emulator answers them, puts frames on the same ``virtual`` channel
from a third bus (an intruder), in two streams:

* **to the emulator**: every identifier the drives listen to (NMT, SYNC, RPDO1, SDO
  request, heartbeats) and uniformly random ones, data length 0..8, random bytes;
* **to the master**: every identifier the master listens to (EMCY, TPDO1, TPDO2, SDO
  response, heartbeat) and uniformly random ones, the same way.

With ``protocol_aware`` half of the master's frames are *forged*: the right length and a
valid E2E CRC-8 with a wrong alive counter, the right counter with other values, byte
copies of genuine frames replayed later, stray SDO responses; half of the emulator's are
valid commands with wrong counters, valid SDO uploads and short or long SDO requests.

Each frame reaches whichever end listens to its identifier (the buses' filters), as on a
real bus. Whatever the frames do to the drives (an RPDO1 of the wrong length makes a
drive send EMCY 0x8210, a random NMT frame may stop one), the run goes on: a latched
fault is cleared with :meth:`LockstepSession.reenable` and counted. Checked all along:

* nothing raises (every exception is the run's failure, reported);
* every TPDO1 value the master calls fresh is one the emulated drive really sent in that
  cycle (``forged_fresh`` counts the others: must stay 0);
* at the end the emulator still answers SYNC (a clean cycle, every drive fresh) and SDO
  (an identity read).

Used by the CI test (10^4 frames each way) and ``tools/fuzz_bus.py`` (10^6, RELIABILITY.md).
"""

from __future__ import annotations

import dataclasses
import random
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from berthil.bus.virtual import FastVirtualBus
from berthil.config import load_config
from berthil.driver.errors import BusError, DriveFault, DriverError
from berthil.driver.types import DriverState
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    decode_feedback_fast,
    encode_command,
    encode_feedback_fast,
    encode_feedback_slow,
)
from berthil.protocol.ids import (
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_NMT,
    COB_ID_RPDO1_BASE,
    COB_ID_SDO_REQUEST_BASE,
    COB_ID_SDO_RESPONSE_BASE,
    COB_ID_SYNC,
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
)
from berthil.session.lockstep import LockstepSession

if TYPE_CHECKING:
    from berthil.config.schema import BerthilConfig
    from berthil.driver.types import FeedbackSet

COB_ID_COUNT = 0x800
REENABLE_LIMIT_PER_CYCLE = 1


@dataclass
class FuzzReport:
    """What one fuzz run did and found (counters; the run is good when the last three
    lines are 0, True, True and ``errors`` is empty)."""

    seed: int
    protocol_aware: bool
    cycles: int = 0
    frames_to_emulator: int = 0
    frames_to_master: int = 0
    forged_to_master: int = 0
    forged_to_emulator: int = 0
    fresh_checked: int = 0
    """Fresh TPDO1 values of the master compared with what the drives sent."""
    master_rejected: dict[str, int] = field(default_factory=dict)
    """Frames the master refused, per reason (all drives)."""
    master_late: int = 0
    master_unknown: int = 0
    emulator_rejected_commands: dict[str, int] = field(default_factory=dict)
    emulator_malformed: int = 0
    emulator_unknown: int = 0
    faults: dict[str, int] = field(default_factory=dict)
    """Faults the master latched (per reason) and cleared by re-enabling."""
    reenables: int = 0
    degraded_cycles: int = 0
    wall_s: float = 0.0
    forged_fresh: int = 0
    """Fresh master values no genuine frame of that cycle carried: must be 0."""
    syncs_answered_after: bool = False
    sdo_answered_after: bool = False
    errors: list[str] = field(default_factory=list)
    """Exceptions that escaped (each a failure of the run)."""

    @property
    def ok(self) -> bool:
        return (
            not self.errors
            and self.forged_fresh == 0
            and self.syncs_answered_after
            and self.sdo_answered_after
        )


class _Streams:
    """The two frame streams (seeded)."""

    def __init__(self, node_ids: tuple[int, ...], seed: int, protocol_aware: bool) -> None:
        self.rng = random.Random(seed)
        self.node_ids = node_ids
        self.protocol_aware = protocol_aware
        self.to_emulator = [COB_ID_NMT, COB_ID_SYNC]
        self.to_master: list[int] = []
        for n in node_ids:
            self.to_emulator += [COB_ID_RPDO1_BASE + n, COB_ID_SDO_REQUEST_BASE + n]
            self.to_master += [
                COB_ID_EMCY_BASE + n,
                COB_ID_TPDO1_BASE + n,
                COB_ID_TPDO2_BASE + n,
                COB_ID_SDO_RESPONSE_BASE + n,
                COB_ID_HEARTBEAT_BASE + n,
            ]
        self.to_emulator += [COB_ID_HEARTBEAT_BASE + n for n in range(1, 128)]
        self.recorded: list[tuple[int, bytes]] = []
        """Genuine TPDO frames seen, for replays."""

    def _random(self, ids: list[int]) -> tuple[int, bytes]:
        rng = self.rng
        cob_id = ids[rng.randrange(len(ids))] if rng.random() < 0.5 else rng.randrange(COB_ID_COUNT)
        return cob_id, rng.randbytes(rng.randrange(9))

    def emulator_frame(self) -> tuple[int, bytes, bool]:
        rng = self.rng
        if not (self.protocol_aware and rng.random() < 0.5):
            return (*self._random(self.to_emulator), False)
        node = self.node_ids[rng.randrange(len(self.node_ids))]
        kind = rng.randrange(3)
        if kind == 0:  # a valid command with a random counter
            current = rng.randrange(-3000, 3001)
            data = encode_command(node, current, CONTROL_ENABLE_OPERATION, rng.randrange(16))
            return COB_ID_RPDO1_BASE + node, data, True
        if kind == 1:  # a valid SDO upload of a random object
            data = bytes([0x40, rng.randrange(256), rng.choice((0x10, 0x18, 0x20, 0x21, 0x60))])
            return COB_ID_SDO_REQUEST_BASE + node, data + bytes(5), True
        length = rng.choice((0, 1, 7, 8))  # SDO requests of every length, random content
        return COB_ID_SDO_REQUEST_BASE + node, rng.randbytes(length), True

    def master_frame(self, last_fast: dict[int, bytes]) -> tuple[int, bytes, bool]:
        rng = self.rng
        if not (self.protocol_aware and rng.random() < 0.5):
            return (*self._random(self.to_master), False)
        node = self.node_ids[rng.randrange(len(self.node_ids))]
        kind = rng.randrange(5)
        genuine = last_fast.get(node)
        if kind <= 1 and genuine is not None:
            fb = decode_feedback_fast(node, genuine)
            if kind == 0:  # valid CRC, a counter that is not the one due next
                alive = (fb.alive + 2 + rng.randrange(14)) % 16
                pos, bridge = fb.position_counts, fb.bridge_counts
            else:  # valid CRC, the counter due next, other values
                alive = (fb.alive + 1) % 16
                pos = fb.position_counts + rng.randrange(-2000, 2001)
                bridge = rng.randrange(-32768, 32768)
            data = encode_feedback_fast(
                node, pos, fb.velocity_mrad_s, bridge, fb.status, alive, saturate=True
            )
            return COB_ID_TPDO1_BASE + node, data, True
        if kind == 2 and self.recorded:  # a genuine frame replayed later
            cob_id, data = self.recorded[rng.randrange(len(self.recorded))]
            return cob_id, data, True
        if kind == 3:  # a valid TPDO2 with any counter and values
            data = encode_feedback_slow(
                node, rng.randrange(-3000, 3001), rng.randrange(0x10000), rng.randrange(16)
            )
            return COB_ID_TPDO2_BASE + node, data, True
        return COB_ID_SDO_RESPONSE_BASE + node, rng.randbytes(8), True  # stray SDO responses


def fuzz_lockstep(
    cfg: BerthilConfig | None = None,
    *,
    frames_to_emulator: int = 10_000,
    frames_to_master: int = 10_000,
    cycles: int = 500,
    seed: int = 1,
    protocol_aware: bool = False,
) -> FuzzReport:
    """Run ``cycles`` lock-step cycles with the frames spread evenly over them (see the
    module docstring); the report says what happened. Never raises for what the frames do.
    """
    if cfg is None:
        cfg = load_config()
    cfg = dataclasses.replace(
        cfg, bus=dataclasses.replace(cfg.bus, channel=f"fuzz{uuid.uuid4().hex[:12]}")
    )
    report = FuzzReport(seed=seed, protocol_aware=protocol_aware)
    streams = _Streams(tuple(cfg.bus.node_ids), seed, protocol_aware)
    started = time.perf_counter()
    with (
        FastVirtualBus(channel=cfg.bus.channel) as intruder,
        LockstepSession.from_config(cfg) as session,
    ):
        sent_now: dict[int, list[bytes]] = {n: [] for n in cfg.bus.node_ids}
        last_fast: dict[int, bytes] = {}
        raw = session.arm.node._raw_send  # every frame the emulated drives send

        def drives_send(cob_id: int, data: bytes) -> None:
            raw(cob_id, data)
            node = cob_id - COB_ID_TPDO1_BASE
            if node in sent_now:
                sent_now[node].append(bytes(data))
                last_fast[node] = bytes(data)
            if len(streams.recorded) < 4096 and (node in sent_now or cob_id in streams.to_master):
                streams.recorded.append((cob_id, bytes(data)))

        session.arm.node._raw_send = drives_send

        put = intruder.send_frame

        try:
            fb = session.start()
            identity = session.sdo_read(cfg.bus.node_ids[0], 0x1018, 1)
            period = max(1, cycles)
            for k in range(cycles):
                n_emu = frames_to_emulator * (k + 1) // period - frames_to_emulator * k // period
                n_master = frames_to_master * (k + 1) // period - frames_to_master * k // period
                half = n_master // 2  # half between the cycles, half while the drives answer
                for _ in range(n_emu):
                    cob_id, data, forged = streams.emulator_frame()
                    report.forged_to_emulator += forged
                    put(cob_id, data)
                for _ in range(half):
                    cob_id, data, forged = streams.master_frame(last_fast)
                    report.forged_to_master += forged
                    put(cob_id, data)
                mid = [streams.master_frame(last_fast) for _ in range(n_master - half)]
                report.forged_to_master += sum(f for _, _, f in mid)
                hook = _after_sync(session, [(c, d) for c, d, _ in mid], put)
                for frames in sent_now.values():
                    frames.clear()
                try:
                    fb = session.step(np.zeros(len(cfg.bus.node_ids)))
                finally:
                    hook()
                report.frames_to_emulator += n_emu
                report.frames_to_master += n_master
                report.cycles += 1
                _check_fresh(session, fb, sent_now, report)
                if fb.state is DriverState.FAULT:
                    _reenable(session, fb, report)
            _after(session, report, identity)
        except Exception as exc:  # noqa: BLE001  (the report is the verdict: nothing may escape)
            report.errors.append(f"{type(exc).__name__}: {exc}")
        health = session.health()
        report.master_rejected = dict(
            Counter({r: n for d in health.drives for r, n in d.rejected.items()})
        )
        report.master_late = health.late_frames
        report.master_unknown = health.unknown_id
        report.degraded_cycles = health.degraded_cycles
        stats = session.arm.stats()
        report.emulator_malformed = stats.malformed_frames
        report.emulator_unknown = stats.unknown_frames
        rejected: Counter[str] = Counter()
        for node_id in cfg.bus.node_ids:
            for reason, n in session.arm.node.drive(node_id).stats.commands_rejected.items():
                rejected[reason.value] += n
        report.emulator_rejected_commands = dict(rejected)
    report.wall_s = time.perf_counter() - started
    return report


def _after_sync(
    session: LockstepSession, frames: list[tuple[int, bytes]], put: Callable[[int, bytes], None]
) -> Callable[[], None]:
    """Put ``frames`` on the bus right after the emulator's first TPDO1 of the next cycle
    (inside the master's collect); returns the undo."""
    raw = session.arm.node._raw_send
    pending = list(frames)

    def send(cob_id: int, data: bytes) -> None:
        raw(cob_id, data)
        if pending and COB_ID_TPDO1_BASE < cob_id < COB_ID_TPDO2_BASE:
            for c, d in pending:
                put(c, d)
            pending.clear()

    session.arm.node._raw_send = send

    def undo() -> None:
        session.arm.node._raw_send = raw

    return undo


def _check_fresh(
    session: LockstepSession,
    fb: FeedbackSet,
    sent_now: dict[int, list[bytes]],
    report: FuzzReport,
) -> None:
    counts = session.drives.rad_to_counts(fb.q_rad)
    for i, node_id in enumerate(session.client.node_ids):
        if not fb.fresh[i]:
            continue
        report.fresh_checked += 1
        got = (
            int(counts[i]),
            round(float(fb.v_rad_s[i]) * 1000.0),
            int(fb.bridge_counts[i]),
            int(fb.status[i]),
        )
        genuine = {
            (f.position_counts, f.velocity_mrad_s, f.bridge_counts, f.status)
            for f in (decode_feedback_fast(node_id, d) for d in sent_now[node_id])
        }
        if got not in genuine:
            report.forged_fresh += 1


def _reenable(session: LockstepSession, fb: FeedbackSet, report: FuzzReport) -> None:
    for fault in fb.faults:
        reason = fault.reason.value if isinstance(fault, DriveFault) else "bus_error"
        report.faults[reason] = report.faults.get(reason, 0) + 1
    for _ in range(REENABLE_LIMIT_PER_CYCLE):
        try:
            session.reenable()
            report.reenables += 1
            return
        except (DriverError, BusError) as exc:  # a frame in flight faulted it again
            name = exc.reason.value if isinstance(exc, DriveFault) else type(exc).__name__
            report.faults[name] = report.faults.get(name, 0) + 1


def _after(session: LockstepSession, report: FuzzReport, identity: int) -> None:
    """The emulator still answers: a clean cycle with every drive fresh, and an SDO read of
    the vendor id it gave before the fuzz."""
    if session.client.state is not DriverState.ENABLED:
        session.reenable()
    fb = session.step(np.zeros(len(session.client.node_ids)))
    fb = session.step(np.zeros(len(session.client.node_ids)))
    report.syncs_answered_after = bool(fb.fresh.all()) and fb.state is DriverState.ENABLED
    node_id = session.client.node_ids[0]
    report.sdo_answered_after = session.sdo_read(node_id, 0x1018, 1) == identity


__all__ = ["FuzzReport", "fuzz_lockstep"]
