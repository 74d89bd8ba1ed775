"""Ground truth on a channel of its own: rate-limited, pluggable, never read by the controller.

The bus runner calls :meth:`TruthPublisher.after_period` once per physics period; when
a sink is subscribed and the rate limit allows, it takes one
:meth:`~berthil.emulator.simulation.ArmSimulation.truth` snapshot (~24 µs) and hands it to
every sink. Without sinks nothing is computed.

A sink is anything with ``publish(truth)`` (:class:`TruthSink`); it runs in the
emulator's thread, so it must be quick and must not block: :class:`TruthQueue` keeps
the latest snapshots for another thread, a callable can forward them (the telemetry
issue will put them on Zenoh). A sink that raises is removed and its error kept in
:attr:`TruthPublisher.errors` (nothing is swallowed silently).

Pure: stdlib only (the snapshot itself comes from the emulator).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from berthil.emulator.errors import EmulatorError

if TYPE_CHECKING:
    from berthil.emulator.truth import GroundTruth


_log = logging.getLogger(__name__)


class TruthSink(Protocol):
    """Receives ground-truth snapshots (in the emulator's thread: be quick)."""

    def publish(self, truth: GroundTruth) -> None: ...


class TruthQueue:
    """A sink keeping the latest ``maxlen`` snapshots; thread-safe, never blocks the emulator."""

    def __init__(self, maxlen: int = 1000) -> None:
        if maxlen < 1:
            raise EmulatorError(f"TruthQueue maxlen must be >= 1, got {maxlen}")
        self._items: deque[GroundTruth] = deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self.received = 0
        """Snapshots published to this sink (also those pushed out by newer ones)."""

    def publish(self, truth: GroundTruth) -> None:
        with self._cond:
            self._items.append(truth)
            self.received += 1
            self._cond.notify_all()

    def drain(self) -> list[GroundTruth]:
        """Every snapshot kept so far, oldest first; the queue is empty afterwards."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def latest(self) -> GroundTruth | None:
        with self._cond:
            return self._items[-1] if self._items else None

    def wait(self, count: int = 1, timeout_s: float = 1.0) -> bool:
        """Block (real time) until at least ``count`` snapshots were received in total."""
        with self._cond:
            return self._cond.wait_for(lambda: self.received >= count, timeout_s)


class _CallbackSink:
    def __init__(self, callback: Callable[[GroundTruth], None]) -> None:
        self.callback = callback

    def publish(self, truth: GroundTruth) -> None:
        self.callback(truth)


class TruthPublisher:
    """Rate-limited fan-out of ground-truth snapshots.

    Args:
        rate_hz: most snapshots per second of emulator time (``emulator.truth.rate_hz``).
    """

    def __init__(self, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise EmulatorError(f"truth rate_hz must be > 0, got {rate_hz!r}")
        self.period_s = 1.0 / rate_hz
        self._sinks: list[TruthSink] = []
        self.has_sinks = False
        """A sink is subscribed (a plain attribute: the runner reads it every period)."""
        self._lock = threading.Lock()
        self._next_s = -math.inf
        self.published = 0
        self.errors: list[tuple[TruthSink, BaseException]] = []
        """Sinks that raised (and were removed), with their error."""

    def subscribe(self, sink: TruthSink | Callable[[GroundTruth], None]) -> TruthSink:
        """Add a sink (an object with ``publish`` or a callable); returns the sink."""
        s: TruthSink = sink if hasattr(sink, "publish") else _CallbackSink(sink)
        with self._lock:
            self._sinks.append(s)
            self.has_sinks = True
        return s

    def unsubscribe(self, sink: TruthSink) -> None:
        with self._lock:
            if sink in self._sinks:
                self._sinks.remove(sink)
            self.has_sinks = bool(self._sinks)

    def due(self, time_s: float) -> bool:
        """A snapshot at ``time_s`` would be published (a sink exists, rate allows)."""
        return bool(self._sinks) and time_s >= self._next_s - 1e-9

    def publish(self, time_s: float, truth: GroundTruth) -> None:
        """Hand ``truth`` (taken at emulator time ``time_s``) to every sink."""
        next_s = self._next_s + self.period_s
        self._next_s = next_s if next_s > time_s else time_s + self.period_s
        with self._lock:
            sinks = list(self._sinks)
        self.published += 1
        for sink in sinks:
            try:
                sink.publish(truth)
            except Exception as exc:  # noqa: BLE001  (kept in .errors, sink removed)
                self.errors.append((sink, exc))
                self.unsubscribe(sink)
                _log.warning("ground-truth sink %r failed and was removed: %r", sink, exc)

    def after_period(self, time_s: float, snapshot: Callable[[], GroundTruth]) -> None:
        """Once per period: take and publish a snapshot if :meth:`due`."""
        if self._sinks and time_s >= self._next_s - 1e-9:
            self.publish(time_s, snapshot())


__all__ = ["TruthPublisher", "TruthQueue", "TruthSink"]
