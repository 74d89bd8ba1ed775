"""Receive time stamps of python-can frames, for ages measured on a caller's clock.

python-can stamps a received frame (``can.Message.timestamp``) with wall-clock
time in seconds since the epoch: the virtual bus with ``time.time()`` at send,
SocketCAN with the kernel's receive time. A reader that looks at the bus once per
control cycle learns *when* a frame arrived from its stamp, not from when it read
it: :func:`frame_age_s` is the frame's age now, which a caller subtracts from its
own clock (:class:`~berthil.clock.Clock`) to place the arrival on that clock.
"""

from __future__ import annotations

import time

MAX_TRUSTED_AGE_S = 10.0
"""Ages outside [0, this] are not believed (a backend without stamps gives 0.0) [s]."""


def frame_age_s(timestamp_s: float, wall_now_s: float | None = None) -> float:
    """How long ago a frame stamped ``timestamp_s`` (epoch seconds) arrived [s].

    Returns 0.0 for a stamp in the future or implausibly old (a backend that does
    not stamp, a clock step): the frame is then taken as arriving now.
    """
    now = time.time() if wall_now_s is None else wall_now_s  # noqa: TID251  (python-can's base)
    age = now - timestamp_s
    if 0.0 <= age <= MAX_TRUSTED_AGE_S:
        return age
    return 0.0


__all__ = ["MAX_TRUSTED_AGE_S", "frame_age_s"]
