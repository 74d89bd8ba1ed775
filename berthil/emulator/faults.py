"""Fault injection for the emulated bus: frame faults, drive and sensor faults, a babbler.

Pure (stdlib and :mod:`berthil.protocol` only) and seeded: with the same traffic the
same frames are hit and the same bits flip. The bus runner asks the injector, frame by
frame and period by period, what to do; the injector never touches a bus itself.

Frame faults (:class:`FrameFaultRule`) select frames by kind
(:class:`~berthil.protocol.ids.FrameKind`) and node id and hit each one with
probability ``rate``, from ``start_s`` for ``duration_s`` and at most ``max_frames``
times:

* ``drop``: the frame is lost;
* ``delay``: it is held back by ``delay_cycles`` SYNCs or ``delay_s`` seconds;
* ``duplicate``: it goes out (is handled) twice in a row;
* ``corrupt``: ``flip_bits`` random data bits flip; with ``keep_crc`` the E2E CRC-8 is
  recomputed (a frame with wrong content that passes the CRC check), without it the
  CRC is guaranteed to fail.

Frames the drives send (TPDO1, TPDO2, EMCY, heartbeat, SDO response) are faulted on
their way out, frames they receive (NMT, SYNC, RPDO1, SDO request) on their way in.
Rules are tried in the order they were added; the first one that fires decides.

Timed events (:meth:`FaultInjector.poll` hands them to the runner when due): a bridge
fault (stuck or saturated, silent), a drive fault (EMCY + fault bit), a drive that resets
by itself (power cycle), a heartbeat loss;
and a babbling node (:meth:`FaultInjector.babble_frames`) flooding one identifier at a
rate, bounded in time and count. Its frames go out when the runner services its timers:
at every SYNC in lock-step (one burst per cycle, the rate held over simulated time),
every control period in real time. A ``virtual`` bus has no arbitration, so the flood
costs the receivers CPU and queue space but delays no other frame; on a real or vcan
bus low identifiers win arbitration.

Times are the runner's emulator time [s] (lock-step: simulated time; real time: clock
time since start); ``start_s=None`` in the API means "now". The API is thread-safe.
"""

from __future__ import annotations

import math
import random
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

from berthil.emulator.errors import EmulatorError
from berthil.protocol.crc import e2e_crc8
from berthil.protocol.ids import COB_ID_MAX, NODE_ID_MAX, NODE_ID_MIN, FrameKind, classify

if TYPE_CHECKING:
    from berthil.config.emulator_schema import FaultsConfig

FrameAction = Literal["drop", "delay", "duplicate", "corrupt"]
Direction = Literal["tx", "rx"]
RawFrame = tuple[int, bytes]

TX_KINDS: frozenset[FrameKind] = frozenset(
    {
        FrameKind.FEEDBACK_FAST,
        FrameKind.FEEDBACK_SLOW,
        FrameKind.EMCY,
        FrameKind.HEARTBEAT,
        FrameKind.SDO_RESPONSE,
    }
)
"""Kinds the drives send (faulted on the way out)."""
RX_KINDS: frozenset[FrameKind] = frozenset(
    {FrameKind.NMT, FrameKind.SYNC, FrameKind.COMMAND, FrameKind.SDO_REQUEST}
)
"""Kinds the drives receive (faulted on the way in)."""
E2E_KINDS: frozenset[FrameKind] = frozenset(
    {FrameKind.FEEDBACK_FAST, FrameKind.FEEDBACK_SLOW, FrameKind.COMMAND}
)
"""Kinds whose last byte is the E2E CRC-8."""
BRIDGE_MODES: tuple[str, ...] = ("stuck", "saturated_high", "saturated_low", "none")
_EPS_S = 1e-9


def parse_kinds(kinds: Iterable[str | FrameKind]) -> frozenset[FrameKind]:
    """Frame kinds by :class:`FrameKind` or value (``"tpdo1"``, ``"rpdo1"``, ...).

    Raises:
        EmulatorError: an unknown name, ``unknown`` itself, or no kind at all.
    """
    out: set[FrameKind] = set()
    allowed = sorted(k.value for k in (TX_KINDS | RX_KINDS))
    for kind in kinds:
        try:
            parsed = kind if isinstance(kind, FrameKind) else FrameKind(kind)
        except ValueError:
            parsed = FrameKind.UNKNOWN
        if parsed is FrameKind.UNKNOWN:
            raise EmulatorError(f"unknown frame kind {kind!r}; allowed: {', '.join(allowed)}")
        out.add(parsed)
    if not out:
        raise EmulatorError(f"a frame fault needs at least one frame kind; allowed: {allowed}")
    return frozenset(out)


def _check_node_ids(node_ids: Iterable[int]) -> frozenset[int]:
    ids = frozenset(node_ids)
    for n in ids:
        if type(n) is not int or not NODE_ID_MIN <= n <= NODE_ID_MAX:
            raise EmulatorError(f"node id must be an int in 1..127, got {n!r}")
    return ids


def _end(start_s: float, duration_s: float | None) -> float:
    if duration_s is None:
        return math.inf
    if not duration_s > 0.0:
        raise EmulatorError(f"duration_s must be > 0 (or None: forever), got {duration_s!r}")
    return start_s + duration_s


@dataclass(eq=False)
class FrameFaultRule:
    """One frame fault; ``hits`` counts the frames it changed (mutable, read it freely).

    Attributes:
        action: drop, delay, duplicate or corrupt.
        kinds: frame kinds it applies to.
        node_ids: nodes it applies to (empty: all; NMT and SYNC only match when empty).
        rate: probability per matching frame [0..1].
        start_s, end_s: active on [start_s, end_s) of emulator time [s].
        max_frames: at most this many hits (None: no limit).
        delay_cycles, delay_s: the delay (exactly one set) for ``delay``.
        flip_bits, keep_crc: the corruption for ``corrupt``.
    """

    action: FrameAction
    kinds: frozenset[FrameKind]
    node_ids: frozenset[int]
    rate: float
    start_s: float
    end_s: float
    max_frames: int | None
    delay_cycles: int | None = None
    delay_s: float | None = None
    flip_bits: int = 1
    keep_crc: bool = False
    hits: int = 0

    def exhausted(self) -> bool:
        return self.max_frames is not None and self.hits >= self.max_frames

    def matches(self, kind: FrameKind, node_id: int | None, now_s: float) -> bool:
        if kind not in self.kinds or self.exhausted():
            return False
        if not self.start_s - _EPS_S <= now_s < self.end_s:
            return False
        return not self.node_ids or node_id in self.node_ids


class BridgeFaultAction(NamedTuple):
    """Due event: set the bridge of ``node_id`` to ``mode`` (``"none"``: healthy again)."""

    node_id: int
    mode: str


class DriveFaultAction(NamedTuple):
    """Due event: latch a fault in ``node_id`` with EMCY ``error_code``."""

    node_id: int
    error_code: int


class PowerCycleAction(NamedTuple):
    """Due event: ``node_id`` resets by itself (as at power-on)."""

    node_id: int


class HeartbeatAction(NamedTuple):
    """Due event: mute (or unmute) the heartbeat producer of ``node_id``."""

    node_id: int
    muted: bool


FaultAction = BridgeFaultAction | DriveFaultAction | HeartbeatAction | PowerCycleAction


@dataclass(eq=False)
class Babbler:
    """A node flooding ``cob_id`` at ``rate_hz`` on [start_s, end_s), at most ``max_frames``."""

    cob_id: int
    rate_hz: float
    start_s: float
    end_s: float
    max_frames: int
    data: bytes
    sent: int = 0

    def due(self, now_s: float) -> int:
        """Frames to send now so that ``rate_hz`` holds since the start (bounded)."""
        if now_s < self.start_s - _EPS_S or self.sent >= self.max_frames:
            return 0
        elapsed = min(now_s, self.end_s) - self.start_s
        target = min(self.max_frames, math.floor(elapsed * self.rate_hz + 1e-6) + 1)
        return max(0, target - self.sent)

    @property
    def finished(self) -> bool:
        return self.sent >= self.max_frames


@dataclass
class FaultStats:
    """What the injector did, per frame action and event."""

    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    corrupted: int = 0
    released: int = 0
    """Delayed frames that went out (were handled) later."""
    events: int = 0
    babbled: int = 0


class _Delayed(NamedTuple):
    due_cycle: int | None
    due_s: float | None
    direction: Direction
    cob_id: int
    data: bytes


class FaultInjector:
    """Seeded frame faults and timed fault events (see the module docstring).

    Args:
        seed: seed of the random stream (which frames a rate hits, which bits flip).
        now: the runner's emulator time [s], used when ``start_s`` is None.
        node_ids: the drives on the bus (a fault naming another node is refused);
            None: any node id 1..127.
    """

    def __init__(
        self,
        seed: int = 0,
        now: Callable[[], float] = lambda: 0.0,
        node_ids: Iterable[int] | None = None,
    ) -> None:
        self._rng = random.Random(seed)
        self._now = now
        self._known = None if node_ids is None else frozenset(node_ids)
        self._lock = threading.Lock()
        self._rules: list[FrameFaultRule] = []
        self._delayed: list[_Delayed] = []
        self._events: list[tuple[float, int, FaultAction]] = []  # (due_s, order, action)
        self._order = 0
        self._babblers: list[Babbler] = []
        self.stats = FaultStats()
        self.frame_faults_active = False
        """Fast-path flag for the runner: any frame rule or delayed frame exists."""
        self.timed_pending = False
        """Fast-path flag for the runner's timers: a timed event, a delayed frame or a
        babbler exists (:attr:`events_pending`, :attr:`pending_delayed`, :attr:`babbling`):
        one attribute read per SYNC instead of three property calls."""

    @classmethod
    def from_config(
        cls,
        cfg: FaultsConfig,
        now: Callable[[], float],
        node_ids: Iterable[int] | None = None,
    ) -> FaultInjector:
        """An injector with every scripted fault of ``emulator.faults``."""
        inj = cls(cfg.seed, now, node_ids)
        for d in cfg.drop:
            inj.drop(d.kinds, d.rate, d.node_ids, d.start_s, d.duration_s, d.max_frames)
        for y in cfg.delay:
            inj.delay(
                y.kinds,
                y.rate,
                y.node_ids,
                y.start_s,
                y.duration_s,
                y.max_frames,
                cycles=y.delay_cycles,
                seconds=y.delay_s,
            )
        for u in cfg.duplicate:
            inj.duplicate(u.kinds, u.rate, u.node_ids, u.start_s, u.duration_s, u.max_frames)
        for c in cfg.corrupt:
            inj.corrupt(
                c.kinds,
                c.rate,
                c.node_ids,
                c.start_s,
                c.duration_s,
                c.max_frames,
                flip_bits=c.flip_bits,
                keep_crc=c.keep_crc,
            )
        for b in cfg.bridges:
            inj.bridge_fault(b.node_id, b.mode, start_s=b.start_s, duration_s=b.duration_s)
        for f in cfg.drive_faults:
            inj.drive_fault(f.node_id, f.error_code, start_s=f.start_s)
        for r in cfg.power_cycles:
            inj.power_cycle(r.node_id, start_s=r.start_s)
        for h in cfg.heartbeat_loss:
            inj.heartbeat_loss(h.node_id, start_s=h.start_s, duration_s=h.duration_s)
        for z in cfg.babble:
            inj.babble(
                z.cob_id,
                z.rate_hz,
                start_s=z.start_s,
                duration_s=z.duration_s,
                max_frames=z.max_frames,
            )
        return inj

    def _nodes(self, node_ids: Iterable[int]) -> frozenset[int]:
        ids = _check_node_ids(node_ids)
        if self._known is not None:
            unknown = sorted(ids - self._known)
            if unknown:
                raise EmulatorError(
                    f"no emulated drive with node id {', '.join(map(str, unknown))};"
                    f" node ids: {sorted(self._known)}"
                )
        return ids

    # ------------------------------------------------------------------ frame rules (API)

    def _add(
        self,
        action: FrameAction,
        kinds: Iterable[str | FrameKind],
        rate: float,
        node_ids: Iterable[int],
        start_s: float | None,
        duration_s: float | None,
        max_frames: int | None,
        **extra: object,
    ) -> FrameFaultRule:
        if not (isinstance(rate, (int, float)) and 0.0 <= rate <= 1.0):
            raise EmulatorError(f"{action}: rate must be in 0..1, got {rate!r}")
        if max_frames is not None and (type(max_frames) is not int or max_frames < 1):
            raise EmulatorError(f"{action}: max_frames must be an int >= 1, got {max_frames!r}")
        start = self._now() if start_s is None else float(start_s)
        rule = FrameFaultRule(
            action=action,
            kinds=parse_kinds(kinds),
            node_ids=self._nodes(node_ids),
            rate=float(rate),
            start_s=start,
            end_s=_end(start, duration_s),
            max_frames=max_frames,
            **extra,  # type: ignore[arg-type]
        )
        with self._lock:
            self._rules.append(rule)
            self.frame_faults_active = True
        return rule

    def drop(
        self,
        kinds: Iterable[str | FrameKind],
        rate: float = 1.0,
        node_ids: Iterable[int] = (),
        start_s: float | None = None,
        duration_s: float | None = None,
        max_frames: int | None = None,
    ) -> FrameFaultRule:
        """Lose matching frames with probability ``rate``."""
        return self._add("drop", kinds, rate, node_ids, start_s, duration_s, max_frames)

    def delay(
        self,
        kinds: Iterable[str | FrameKind],
        rate: float = 1.0,
        node_ids: Iterable[int] = (),
        start_s: float | None = None,
        duration_s: float | None = None,
        max_frames: int | None = None,
        *,
        cycles: int | None = None,
        seconds: float | None = None,
    ) -> FrameFaultRule:
        """Hold matching frames back by ``cycles`` SYNCs or ``seconds`` (exactly one)."""
        if (cycles is None) == (seconds is None):
            raise EmulatorError("delay: give exactly one of cycles and seconds")
        if cycles is not None and (type(cycles) is not int or cycles < 1):
            raise EmulatorError(f"delay: cycles must be an int >= 1, got {cycles!r}")
        if seconds is not None and not seconds > 0.0:
            raise EmulatorError(f"delay: seconds must be > 0, got {seconds!r}")
        return self._add(
            "delay",
            kinds,
            rate,
            node_ids,
            start_s,
            duration_s,
            max_frames,
            delay_cycles=cycles,
            delay_s=seconds,
        )

    def duplicate(
        self,
        kinds: Iterable[str | FrameKind],
        rate: float = 1.0,
        node_ids: Iterable[int] = (),
        start_s: float | None = None,
        duration_s: float | None = None,
        max_frames: int | None = None,
    ) -> FrameFaultRule:
        """Send (handle) matching frames twice in a row."""
        return self._add("duplicate", kinds, rate, node_ids, start_s, duration_s, max_frames)

    def corrupt(
        self,
        kinds: Iterable[str | FrameKind],
        rate: float = 1.0,
        node_ids: Iterable[int] = (),
        start_s: float | None = None,
        duration_s: float | None = None,
        max_frames: int | None = None,
        *,
        flip_bits: int = 1,
        keep_crc: bool = False,
    ) -> FrameFaultRule:
        """Flip ``flip_bits`` random data bits; ``keep_crc`` recomputes the E2E CRC-8."""
        if type(flip_bits) is not int or flip_bits < 1:
            raise EmulatorError(f"corrupt: flip_bits must be an int >= 1, got {flip_bits!r}")
        return self._add(
            "corrupt",
            kinds,
            rate,
            node_ids,
            start_s,
            duration_s,
            max_frames,
            flip_bits=flip_bits,
            keep_crc=bool(keep_crc),
        )

    def remove(self, rule: FrameFaultRule) -> None:
        """Stop a frame rule (frames it delayed still come out when due)."""
        with self._lock:
            if rule in self._rules:
                self._rules.remove(rule)
            self.frame_faults_active = bool(self._rules or self._delayed)

    def clear(self) -> None:
        """Remove every frame rule, pending event and babbler; delayed frames still come out."""
        with self._lock:
            self._rules.clear()
            self._events.clear()
            self._babblers.clear()
            self.frame_faults_active = bool(self._delayed)
            self._update_timed()

    @property
    def rules(self) -> tuple[FrameFaultRule, ...]:
        with self._lock:
            return tuple(self._rules)

    # ------------------------------------------------------------------ timed events (API)

    def _schedule(self, due_s: float, action: FaultAction) -> None:
        with self._lock:
            self._order += 1
            self._events.append((due_s, self._order, action))
            self._events.sort(key=lambda e: (e[0], e[1]))
            self.timed_pending = True

    def bridge_fault(
        self,
        node_id: int,
        mode: str,
        *,
        start_s: float | None = None,
        duration_s: float | None = None,
    ) -> None:
        """Break the bridge of ``node_id`` (``stuck``, ``saturated_high``, ``saturated_low``;
        ``none`` repairs it) from ``start_s`` for ``duration_s`` (None: for good)."""
        if mode not in BRIDGE_MODES:
            raise EmulatorError(f"unknown bridge fault {mode!r}; allowed: {BRIDGE_MODES}")
        (node,) = self._nodes((node_id,))
        start = self._now() if start_s is None else float(start_s)
        end = _end(start, duration_s)
        self._schedule(start, BridgeFaultAction(node, mode))
        if math.isfinite(end) and mode != "none":
            self._schedule(end, BridgeFaultAction(node, "none"))

    def drive_fault(
        self, node_id: int, error_code: int = 0x5000, *, start_s: float | None = None
    ) -> None:
        """Latch a fault in ``node_id`` with EMCY ``error_code`` (default 0x5000 hardware)."""
        (node,) = self._nodes((node_id,))
        if type(error_code) is not int or not 0x0001 <= error_code <= 0xFFFF:
            raise EmulatorError(f"EMCY error code must be 0x0001..0xFFFF, got {error_code!r}")
        start = self._now() if start_s is None else float(start_s)
        self._schedule(start, DriveFaultAction(node, error_code))

    def power_cycle(self, node_id: int, *, start_s: float | None = None) -> None:
        """``node_id`` resets by itself at ``start_s`` (boot-up heartbeat, EDS defaults back,
        switch on disabled), as after a brown-out; combine with a heartbeat ``drop`` to lose
        its boot-up frame."""
        (node,) = self._nodes((node_id,))
        start = self._now() if start_s is None else float(start_s)
        self._schedule(start, PowerCycleAction(node))

    def heartbeat_loss(
        self, node_id: int, *, start_s: float | None = None, duration_s: float | None = None
    ) -> None:
        """Stop the heartbeat of ``node_id`` from ``start_s`` for ``duration_s`` (None: good)."""
        (node,) = self._nodes((node_id,))
        start = self._now() if start_s is None else float(start_s)
        end = _end(start, duration_s)
        self._schedule(start, HeartbeatAction(node, True))
        if math.isfinite(end):
            self._schedule(end, HeartbeatAction(node, False))

    def babble(
        self,
        cob_id: int = 0x001,
        rate_hz: float = 10_000.0,
        *,
        duration_s: float,
        max_frames: int,
        start_s: float | None = None,
        data: bytes = b"\x55\xaa\x55\xaa\x55\xaa\x55\xaa",
    ) -> Babbler:
        """Flood ``cob_id`` (low: high priority) at ``rate_hz`` for ``duration_s``, at most
        ``max_frames`` frames; both bounds are required."""
        if type(cob_id) is not int or not 0 <= cob_id <= COB_ID_MAX:
            raise EmulatorError(f"babble: cob_id must be an int in 0..0x7FF, got {cob_id!r}")
        if not rate_hz > 0.0:
            raise EmulatorError(f"babble: rate_hz must be > 0, got {rate_hz!r}")
        if type(max_frames) is not int or max_frames < 1:
            raise EmulatorError(f"babble: max_frames must be an int >= 1, got {max_frames!r}")
        if len(data) > 8:
            raise EmulatorError(f"babble: at most 8 data bytes, got {len(data)}")
        start = self._now() if start_s is None else float(start_s)
        babbler = Babbler(
            cob_id, float(rate_hz), start, _end(start, duration_s), max_frames, bytes(data)
        )
        with self._lock:
            self._babblers.append(babbler)
            self.timed_pending = True
        return babbler

    # ------------------------------------------------------------------ runner side

    def poll(self, now_s: float) -> list[FaultAction]:
        """Timed events due at ``now_s``, in time order (each returned once)."""
        if not self._events:
            return []
        with self._lock:
            due = [e for e in self._events if e[0] <= now_s + _EPS_S]
            if not due:
                return []
            self._events = self._events[len(due) :]
            self.stats.events += len(due)
            self._update_timed()
        return [action for _, _, action in due]

    def babble_frames(self, now_s: float) -> list[RawFrame]:
        """The babblers' frames due at ``now_s``."""
        if not self._babblers:
            return []
        out: list[RawFrame] = []
        with self._lock:
            for b in self._babblers:
                n = b.due(now_s)
                out.extend((b.cob_id, b.data) for _ in range(n))
                b.sent += n
            self._babblers = [b for b in self._babblers if not b.finished and now_s < b.end_s]
            self.stats.babbled += len(out)
            self._update_timed()
        return out

    def filter(
        self, direction: Direction, cob_id: int, data: bytes, now_s: float, cycle: int
    ) -> list[RawFrame]:
        """What becomes of one frame: [] (dropped or delayed), [it], [it, it] or [corrupted].

        Args:
            direction: "tx" for a frame a drive sends, "rx" for one it receives.
            cycle: SYNCs seen so far (the unit of ``delay_cycles``).
        """
        frame_class = classify(cob_id)
        kind = frame_class.kind
        with self._lock:
            for rule in self._rules:
                if not rule.matches(kind, frame_class.node_id, now_s):
                    continue
                if rule.rate < 1.0 and not self._rng.random() < rule.rate:
                    continue
                rule.hits += 1
                return self._apply(rule, direction, kind, cob_id, data, now_s, cycle)
        return [(cob_id, data)]

    def _apply(
        self,
        rule: FrameFaultRule,
        direction: Direction,
        kind: FrameKind,
        cob_id: int,
        data: bytes,
        now_s: float,
        cycle: int,
    ) -> list[RawFrame]:
        stats = self.stats
        if rule.action == "drop":
            stats.dropped += 1
            return []
        if rule.action == "duplicate":
            stats.duplicated += 1
            return [(cob_id, data), (cob_id, data)]
        if rule.action == "delay":
            stats.delayed += 1
            self._delayed.append(
                _Delayed(
                    None if rule.delay_cycles is None else cycle + rule.delay_cycles,
                    None if rule.delay_s is None else now_s + rule.delay_s,
                    direction,
                    cob_id,
                    data,
                )
            )
            self.timed_pending = True
            return []
        stats.corrupted += 1
        bad = corrupt_frame(kind, cob_id, data, rule.flip_bits, rule.keep_crc, self._rng)
        return [(cob_id, bad)]

    def release(self, now_s: float, cycle: int) -> list[tuple[Direction, int, bytes]]:
        """Delayed frames due at ``now_s`` / ``cycle``, oldest first."""
        if not self._delayed:
            return []
        with self._lock:
            due: list[tuple[Direction, int, bytes]] = []
            keep: list[_Delayed] = []
            for d in self._delayed:
                if (d.due_cycle is not None and cycle >= d.due_cycle) or (
                    d.due_s is not None and now_s >= d.due_s - _EPS_S
                ):
                    due.append((d.direction, d.cob_id, d.data))
                else:
                    keep.append(d)
            self._delayed = keep
            self.stats.released += len(due)
            self.frame_faults_active = bool(self._rules or self._delayed)
            self._update_timed()
        return due

    def _update_timed(self) -> None:
        """:attr:`timed_pending` after something was taken out (under the lock)."""
        self.timed_pending = bool(self._events or self._delayed or self._babblers)

    @property
    def pending_delayed(self) -> int:
        """Frames held back and not yet released."""
        return len(self._delayed)

    @property
    def events_pending(self) -> bool:
        """Timed events are scheduled (:meth:`poll` has something to look at)."""
        return bool(self._events)

    @property
    def babbling(self) -> bool:
        """A babbler is active (:meth:`babble_frames` has something to look at)."""
        return bool(self._babblers)


def corrupt_frame(
    kind: FrameKind,
    cob_id: int,
    data: bytes,
    flip_bits: int,
    keep_crc: bool,
    rng: random.Random,
) -> bytes:
    """Flip ``flip_bits`` distinct random data bits (never the CRC byte of an E2E frame).

    With ``keep_crc`` an E2E frame gets a freshly computed CRC-8 (it passes the check);
    without, its CRC is guaranteed wrong. Frames without CRC just get the flips.
    """
    buf = bytearray(data)
    has_crc = kind in E2E_KINDS and len(buf) >= 2
    n_bits = 8 * (len(buf) - 1 if has_crc else len(buf))
    if n_bits == 0:
        return bytes(buf)
    for bit in rng.sample(range(n_bits), min(flip_bits, n_bits)):
        buf[bit // 8] ^= 1 << (bit % 8)
    if has_crc:
        good = e2e_crc8(cob_id, buf[:-1])
        if keep_crc:
            buf[-1] = good
        elif buf[-1] == good:  # the flips happened to collide: break it for sure
            buf[-1] ^= 0x01
    return bytes(buf)


__all__ = [
    "BRIDGE_MODES",
    "E2E_KINDS",
    "RX_KINDS",
    "TX_KINDS",
    "Babbler",
    "BridgeFaultAction",
    "DriveFaultAction",
    "FaultAction",
    "FaultInjector",
    "FaultStats",
    "FrameFaultRule",
    "HeartbeatAction",
    "corrupt_frame",
    "parse_kinds",
]
