"""Real-time scheduling of a thread: Linux ``SCHED_FIFO``, as robot control loops take it.

A control thread under the default scheduler (``SCHED_OTHER``) shares its core
fairly with whatever else runs: on a loaded machine its wake-up at a deadline waits
for other processes' time slices (measured here with another process compiling and
testing: 3.5 % of 500 Hz cycles more than 0.5 ms late, p99 2 ms; with ``SCHED_FIFO``
0.05 %, p99 35–145 µs, ``tools/bench_realtime.py``). A ``SCHED_FIFO`` thread runs as
soon as it is runnable, ahead of every ordinary one. As ros2_control's controller
manager does, berthil's real-time threads (the control thread of a
:class:`~berthil.session.realtime.RealtimeSession`, the emulator's drive thread, the
TCP bus hub of ``berthil emulate``) ask for ``SCHED_FIFO`` at
``session.realtime_priority`` (50 by default) and go on with a warning where that is
not allowed.

Permission: root, ``CAP_SYS_NICE``, or an ``rtprio`` limit for the user, e.g. in
``/etc/security/limits.conf``::

    @realtime  -  rtprio   99
    @realtime  -  memlock  unlimited

(``ulimit -r`` shows the limit of the shell). The kernel keeps real-time threads
from taking a core forever: since Linux 6.12 a deadline "fair server" runs starved
ordinary tasks for up to 50 ms per second per CPU, ahead of ``SCHED_FIFO`` threads
(before that, ``/proc/sys/kernel/sched_rt_runtime_us``: 95 %). So on a machine busy
with other work a real-time thread can still wait several milliseconds at a time
(traced here, with other processes using both cores: the emulator thread runnable but
not running for 8–12 ms, the master then faulting with ``feedback_lost``). A
controller host keeps its cores for the controller: no other CPU load, or the control
process on cores of its own (``isolcpus=`` / a cpuset), or a smaller fair-server runtime
(``/sys/kernel/debug/sched/fair_server/cpuN/runtime``). The policy is set with
``SCHED_RESET_ON_FORK``: threads and processes the thread starts afterwards (the
telemetry process, helper threads) are ordinary ones.
"""

from __future__ import annotations

import gc
import logging
import os
import sys
from dataclasses import dataclass

log = logging.getLogger(__name__)

PRIORITY_MIN = 1
PRIORITY_MAX = 99

_warned: set[str] = set()


@dataclass(frozen=True, slots=True)
class ThreadScheduling:
    """A thread's scheduling policy (``os.SCHED_*``, without ``SCHED_RESET_ON_FORK``) and
    static priority (0 for ``SCHED_OTHER``)."""

    policy: int
    priority: int

    @property
    def realtime(self) -> bool:
        return self.policy in (_FIFO, _RR)


_FIFO = getattr(os, "SCHED_FIFO", -1)
_RR = getattr(os, "SCHED_RR", -1)
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)


def supported() -> bool:
    """This platform has ``sched_setscheduler`` (Linux and some other POSIX systems)."""
    return hasattr(os, "sched_setscheduler") and _FIFO >= 0


def thread_scheduling(thread_id: int = 0) -> ThreadScheduling | None:
    """The scheduling of a thread (its native id, ``threading.Thread.native_id``; 0: the
    calling thread), or ``None`` where the platform cannot tell."""
    if not supported():
        return None
    policy = os.sched_getscheduler(thread_id) & ~_RESET_ON_FORK
    return ThreadScheduling(policy, os.sched_getparam(thread_id).sched_priority)


def set_realtime(priority: int | None, *, what: str) -> ThreadScheduling | None:
    """Run the calling thread under ``SCHED_FIFO`` at ``priority`` (1–99).

    Args:
        priority: the static priority; ``None`` leaves the thread as it is.
        what: the thread, for the warning (e.g. ``"control thread"``).

    Returns:
        The thread's scheduling before (for :func:`restore`), or ``None`` when nothing
        was changed: ``priority`` is ``None``, the platform has no ``SCHED_FIFO``, or the
        process may not use it (a warning, once per process and reason, says so and how
        to allow it; the thread goes on under its current policy).

    Raises:
        ValueError: ``priority`` outside 1–99.
    """
    if priority is None:
        return None
    if not PRIORITY_MIN <= priority <= PRIORITY_MAX:
        raise ValueError(
            f"real-time priority must be {PRIORITY_MIN}..{PRIORITY_MAX}, got {priority}"
        )
    if not supported():
        _warn_once("unsupported", f"{what}: SCHED_FIFO is not available on this platform;"
                   " running under the default scheduler")  # fmt: skip
        return None
    before = thread_scheduling()
    try:
        os.sched_setscheduler(0, _FIFO | _RESET_ON_FORK, os.sched_param(priority))
    except PermissionError:
        _warn_once(
            "permission",
            f"{what}: not allowed to use SCHED_FIFO priority {priority} (needs root,"
            " CAP_SYS_NICE or an rtprio limit: see 'ulimit -r' and"
            " /etc/security/limits.conf); running under the default scheduler, expect"
            " late cycles on a loaded machine (session.realtime_priority: null silences"
            " this)",
        )
        return None
    except OSError as exc:
        _warn_once(
            f"oserror{exc.errno}",
            f"{what}: SCHED_FIFO priority {priority} refused ({exc}); running under the"
            " default scheduler",
        )
        return None
    return before


def emulator_priority(control_priority: int | None) -> int | None:
    """The real-time priority of emulated drives' threads next to a control thread at
    ``control_priority``: one above it (at most 99), so a drive answers as soon as its
    frame is in, as real drives do, and a control thread that runs behind cannot keep
    the emulator off the CPU (two ``SCHED_FIFO`` threads of the same priority do not
    preempt each other)."""
    if control_priority is None:
        return None
    return min(control_priority + 1, PRIORITY_MAX)


def restore(before: ThreadScheduling | None) -> None:
    """Put the calling thread back to ``before`` (from :func:`set_realtime`; ``None``:
    nothing to do)."""
    if before is None:
        return
    os.sched_setscheduler(0, before.policy, os.sched_param(before.priority))


def freeze_heap() -> None:
    """Collect now, then move every object alive into the garbage collector's permanent
    generation (:func:`gc.freeze`), before a real-time phase starts.

    A full collection of a berthil process walks every object once: 19 ms in a
    lock-step session's process here, more with the controller loaded; at 1 kHz that
    is 19 missed cycles, and a drive's 20 ms command watchdog trips. After the freeze
    a collection walks only what was made since (modules, model, config are frozen),
    well under a millisecond. Objects are still freed by reference counting; only
    reference cycles among the frozen ones wait for :func:`thaw_heap`.
    """
    gc.collect()
    gc.freeze()


def thaw_heap() -> None:
    """Give the frozen objects back to the collector (:func:`gc.unfreeze`) when the
    real-time phase is over."""
    gc.unfreeze()


class RealtimePhase:
    """What a process does while its real-time threads run, and undoes afterwards: the
    GIL switch interval (``sys.setswitchinterval``), ``SCHED_FIFO`` for the calling thread
    (:func:`set_realtime`), the frozen heap (:func:`freeze_heap`).

    Args:
        priority: the calling thread's ``SCHED_FIFO`` priority; ``None``: left as it is.
        gil_switch_interval_s: the switch interval while it runs [s]; ``None``: left.
        what: the thread, for the warning of :func:`set_realtime`.

    :meth:`enter` once, :meth:`exit` any number of times (also after a failed enter);
    or ``with RealtimePhase(...):``.
    """

    def __init__(
        self, *, priority: int | None, gil_switch_interval_s: float | None, what: str
    ) -> None:
        self.priority = priority
        self.gil_switch_interval_s = gil_switch_interval_s
        self.what = what
        self._switch_interval_s: float | None = None
        self._scheduling_before: ThreadScheduling | None = None
        self._frozen = False

    def enter(self) -> None:
        if self.gil_switch_interval_s is not None:
            self._switch_interval_s = sys.getswitchinterval()
            sys.setswitchinterval(self.gil_switch_interval_s)
        self._scheduling_before = set_realtime(self.priority, what=self.what)
        freeze_heap()  # no full garbage collection walks the whole heap mid-run
        self._frozen = True

    def exit(self) -> None:
        if self._switch_interval_s is not None:
            sys.setswitchinterval(self._switch_interval_s)
            self._switch_interval_s = None
        restore(self._scheduling_before)
        self._scheduling_before = None
        if self._frozen:
            thaw_heap()
            self._frozen = False

    def __enter__(self) -> RealtimePhase:
        self.enter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.exit()


def _warn_once(key: str, message: str) -> None:
    if key in _warned:
        return
    _warned.add(key)
    log.warning(message)


__all__ = [
    "PRIORITY_MAX",
    "PRIORITY_MIN",
    "RealtimePhase",
    "ThreadScheduling",
    "emulator_priority",
    "freeze_heap",
    "restore",
    "set_realtime",
    "supported",
    "thaw_heap",
    "thread_scheduling",
]
