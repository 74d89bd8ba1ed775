"""Sessions: the drive client wired to the drives and paced, the one way to run the arm.

* :class:`LockstepSession` (``lockstep.py``): master and emulator in one thread,
  deterministic, as fast as the machine allows.
* :class:`RealtimeSession` (``realtime.py``): a control thread paced by a monotonic
  deadline; the emulator in a thread, in another process, or the robot.
* :class:`Session` (``base.py``): what both offer (``start``, ``step``, ``stop``,
  ``close``, ``health``, ``add_frame_tap``).
"""

from __future__ import annotations

from berthil.session.base import EmulatorDeadError, Session, SessionError
from berthil.session.deadline import DeadlineMonitor, DeadlineStats
from berthil.session.lockstep import LockstepSession
from berthil.session.realtime import RealtimeSession

__all__ = [
    "DeadlineMonitor",
    "DeadlineStats",
    "EmulatorDeadError",
    "LockstepSession",
    "RealtimeSession",
    "Session",
    "SessionError",
]
