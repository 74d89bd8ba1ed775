"""Typed errors of the drive emulator (all derive from :class:`berthil.errors.BerthilError`)."""

from __future__ import annotations

from berthil.errors import BerthilError


class EmulatorError(BerthilError):
    """The emulator was asked for something it cannot do (bad argument, unstable physics)."""


class ControlPeriodError(EmulatorError):
    """The control period is not a positive integer multiple of the physics time step.

    Attributes:
        control_period_s: the period that was asked for [s].
        timestep_s: the physics time step [s].
    """

    def __init__(self, control_period_s: float, timestep_s: float) -> None:
        self.control_period_s = control_period_s
        self.timestep_s = timestep_s
        ratio = control_period_s / timestep_s if timestep_s > 0 else float("nan")
        super().__init__(
            f"control period {control_period_s!r} s is not a positive integer multiple of the"
            f" physics time step {timestep_s!r} s (ratio {ratio:.6g}); choose a control rate"
            f" whose period is k x {timestep_s!r} s, or change emulator.timestep_s"
        )


class PlantDivergedError(EmulatorError):
    """MuJoCo found the simulation unstable (bad accelerations) and would reset it.

    Attributes:
        time_s: simulated time at which it happened [s].
    """

    def __init__(self, time_s: float, detail: str) -> None:
        self.time_s = time_s
        super().__init__(f"the emulated plant diverged at t = {time_s:.6f} s: {detail}")


class EmulatorStoppedError(EmulatorError):
    """The emulator's thread died: every later call on the emulated arm raises this.

    The error that ended the thread is the ``__cause__`` (and :attr:`error`).
    """

    def __init__(self, error: BaseException) -> None:
        self.error = error
        super().__init__(f"the emulator thread stopped: {type(error).__name__}: {error}")
