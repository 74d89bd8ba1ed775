"""The loop's cycles and states on the telemetry channel and in the session log.

:class:`TelemetryObserver` maps each cycle of a :class:`~berthil.loop.controller.ControllerLoop`
onto :class:`~berthil.telemetry.facade.Telemetry`: a ``…/control`` sample per cycle, the
drives' status and (emulator sessions) the ground truth at their configured rates, and a
``state`` event (with the stop reason) at every state change. Sign of ``f_ext_n``: the
paper's F_ext (= −force on the hand), as the truth channel's ``external_force_n``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from berthil.driver.types import FeedbackSet
from berthil.emulator.truth import GroundTruth
from berthil.loop.controller import ControllerLoop, LoopState
from berthil.loop.safety import StopCategory, StopReason
from berthil.telemetry.facade import Telemetry
from berthil.telemetry.samples import control_sample


def _norm(rows: Sequence[Sequence[float]]) -> float:
    return math.sqrt(sum(x * x for row in rows for x in row))


class TelemetryObserver:
    """Publishes and logs the loop (a :class:`~berthil.loop.controller.LoopObserver`).

    Args:
        telemetry: the run's telemetry (publisher and recorder).
        current_limit_ma: each drive's limit [mA] (part of every control sample).
        truth: the emulator's ground truth (``LockstepSession.truth``), or None.
    """

    def __init__(
        self,
        telemetry: Telemetry,
        current_limit_ma: Sequence[float],
        truth: Callable[[], GroundTruth] | None = None,
    ) -> None:
        self.telemetry = telemetry
        self._limit = [float(x) for x in current_limit_ma]
        self._truth = truth

    def on_cycle(self, loop: ControllerLoop, fb: FeedbackSet, current_ma: Sequence[float]) -> None:
        tel = self.telemetry
        ctl = loop.controller
        est = loop.estimator
        tel.publish_drives(fb, loop.session.health)
        if self._truth is not None:
            tel.publish_truth(fb.cycle, fb.t_s, self._truth)
        tel.publish_control(
            control_sample(
                cycle=fb.cycle,
                t_s=fb.t_s,
                state=loop.state.value,
                q_rad=fb.q_rad,
                v_rad_s=fb.v_rad_s,
                x_m=ctl.x_m,
                x_r_m=loop.x_r_m,
                x_d_m=ctl.x_d_m,
                f_ext_n=est.f_ext_n,
                tau_measured_n_m=est.torque_measured_n_m,
                tau_gravity_n_m=est.torque_gravity_n_m,
                current_ma=current_ma,
                applied_current_ma=fb.applied_current_ma,
                current_limit_ma=self._limit,
                saturated=fb.current_limit_active,
                c=ctl.c,
                dz=ctl.dz_n,
                f_hat_norm=math.sqrt(sum(x * x for x in ctl.f_hat)),
                a_hat_norm=_norm(ctl.a_hat),
                b_hat_norm=_norm(ctl.b_hat),
                k_hat_norm=_norm(ctl.k_hat),
                lateness_s=0.0,
            )
        )

    def on_state(self, loop: ControllerLoop, state: LoopState, reason: StopReason | None) -> None:
        detail = "" if reason is None else str(reason)
        self.telemetry.event("state", state.value, detail)
        if reason is not None and reason.category is StopCategory.IMMEDIATE:
            self.telemetry.event("fault", reason.cause.value, reason.message)
