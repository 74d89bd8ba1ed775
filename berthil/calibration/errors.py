"""Typed errors and warnings of the calibration and identification.

Every error derives from :class:`CalibrationError` (itself a
:class:`~berthil.errors.BerthilError`) and carries its context as attributes (the joint
name, the file, the command to run), repeated in the message. Warnings are values, not
prints: a fit returns them in its result and the command-line tool shows them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from berthil.errors import BerthilError


class CalibrationError(BerthilError):
    """Root of the errors of :mod:`berthil.calibration`."""


def _with_joint(reason: str, joint: str | None) -> str:
    return f"joint {joint}: {reason}" if joint is not None else reason


class DegenerateDataError(CalibrationError):
    """The data cannot determine what is asked of it: no fit is made.

    Attributes:
        joint: the joint concerned (model name), or ``None`` when it is about all of them.
        reason: what is wrong with the data.
    """

    def __init__(self, reason: str, joint: str | None = None) -> None:
        self.joint = joint
        self.reason = reason
        super().__init__(_with_joint(reason, joint))


class AllPosesAlikeError(DegenerateDataError):
    """Fewer distinct held poses than the fit needs (the poses differ too little)."""


class JointNeverLoadedError(DegenerateDataError):
    """The hung weights never changed this joint's torque: its scale is undetermined."""


class StuckBridgeError(DegenerateDataError):
    """The bridge reading did not change although the joint torque did (stuck sensor)."""


class BridgeSaturatedError(DegenerateDataError):
    """A bridge reading sits on the ADC rail: the torque is outside the measurable range."""


class RankDeficientError(DegenerateDataError):
    """The stacked regressor of eq. (19) does not have full column rank.

    Attributes:
        rank: the numerical rank found.
        n_terms: the number of columns (terms of W).
    """

    def __init__(self, reason: str, rank: int, n_terms: int) -> None:
        self.rank = rank
        self.n_terms = n_terms
        super().__init__(reason)


class ProcedureError(CalibrationError):
    """Running the arm for a calibration went wrong; the arm was held, then stopped.

    Attributes:
        joint: the joint concerned (model name), or ``None``.
        reason: what happened.
    """

    def __init__(self, reason: str, joint: str | None = None) -> None:
        self.joint = joint
        self.reason = reason
        super().__init__(_with_joint(reason, joint))


class TargetOutsideLimitsError(ProcedureError):
    """A target pose is not the configured margin inside a joint's limits (nothing moved)."""


class TrackingError(ProcedureError):
    """A joint fell further behind its target than allowed (blocked, overloaded)."""


class SettleTimeoutError(ProcedureError):
    """The arm did not come to rest within the allowed time."""


class NotAtRestError(ProcedureError):
    """The arm moved during every attempt at a reading window."""


class ArmFaultError(ProcedureError):
    """The drives left ENABLED during the procedure (drive fault, bus error, stopped).

    Attributes:
        cycle: the feedback's cycle index.
        faults: the client's latched faults, as text.
    """

    def __init__(self, reason: str, *, cycle: int, faults: tuple[str, ...]) -> None:
        self.cycle = cycle
        self.faults = faults
        super().__init__(reason)


class DegradedFeedbackError(ProcedureError):
    """Every attempt at a reading had a cycle whose feedback was held (not fresh).

    Attributes:
        attempts: how many windows were tried.
    """

    def __init__(self, reason: str, *, attempts: int) -> None:
        self.attempts = attempts
        super().__init__(reason)


class IllConditionedError(DegenerateDataError):
    """The stacked regressor of eq. (19) has full rank but a condition number above the
    configured limit: φ would amplify the measurement noise.

    Attributes:
        condition_number: the condition number found.
    """

    def __init__(self, reason: str, condition_number: float) -> None:
        self.condition_number = condition_number
        super().__init__(reason)


class CalibrationFileError(CalibrationError):
    """A result file is missing, malformed, or does not belong to this robot / calibration.

    Attributes:
        path: the file.
        reason: what is wrong.
        command: the command that writes a valid file (``berthil calibrate`` or
            ``berthil identify``).
    """

    def __init__(self, path: Path | str, reason: str, command: str) -> None:
        self.path = Path(path)
        self.reason = reason
        self.command = command
        super().__init__(f"{self.path}: {reason}; run `{command}`")


@dataclass(frozen=True, slots=True)
class PoorExcitationWarning:
    """A joint saw only a small torque change from the hung weights: its scale is uncertain.

    Attributes:
        joint: the joint (model name).
        torque_change_n_m: the largest torque change the weights caused at that joint [N·m].
        threshold_n_m: the configured level below which this warning is given [N·m].
        scale_relative_standard_error: standard error of the fitted scale / the scale.
    """

    joint: str
    torque_change_n_m: float
    threshold_n_m: float
    scale_relative_standard_error: float

    @property
    def message(self) -> str:
        """One line for a person."""
        return (
            f"joint {self.joint} poorly excited: the weights changed its torque by at most "
            f"{self.torque_change_n_m:.3f} N·m (warning below {self.threshold_n_m:.3f} N·m); "
            f"scale relative standard error {100.0 * self.scale_relative_standard_error:.3f} %"
        )

    def __str__(self) -> str:
        return self.message
