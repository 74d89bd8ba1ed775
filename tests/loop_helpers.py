"""Shared by the loop tests: a stand-in calibration from the emulator's ground truth, and an
observer that records each cycle with the emulator's truth for scoring.

The stand-in takes the place of ``berthil calibrate`` + ``berthil identify`` (their
procedures run on the session; their result files are what ``berthil run`` loads): the
bridges' true scale and offset, and φ of eq. (19) fitted by least squares to the
*plant's* gravity torques (model error and payload included), as an identification on
the emulator would find it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt

from berthil.calibration import AXIAL, ExternalForceEstimator
from berthil.config import load_config
from berthil.config.schema import BerthilConfig
from berthil.control.trajectory import Trajectory
from berthil.driver.types import FeedbackSet
from berthil.emulator.truth import GroundTruth
from berthil.loop.controller import ControllerLoop, LoopState, RunResult
from berthil.loop.safety import StopReason
from berthil.model import ArmModel
from berthil.paths import CONFIG_DIR
from berthil.protocol.codec import decode_command
from berthil.protocol.ids import cob_id_command
from berthil.session import LockstepSession

FloatArray = npt.NDArray[np.float64]


def truth_estimator(
    cfg: BerthilConfig, session: LockstepSession, model: ArmModel, n_poses: int = 200
) -> ExternalForceEstimator:
    """The external-force estimator a perfect calibration and identification would give."""
    em = session.arm.simulation
    plant = em.plant
    data = mujoco.MjData(plant.mj_model)
    rng = np.random.default_rng(1)
    qs = rng.uniform(model.lower_limits_rad, model.upper_limits_rad, size=(n_poses, 4))
    torques = []
    for q in qs:
        data.qpos[:] = q
        data.qvel[:] = 0.0
        mujoco.mj_forward(plant.mj_model, data)
        torques.append(np.array(data.qfrc_bias))
    w = AXIAL.evaluate_many(qs)
    phi = np.linalg.lstsq(w, np.array(torques), rcond=None)[0].T
    cal = em.calibration
    ext = cfg.calibration.external_force
    return ExternalForceEstimator(
        scale_counts_per_n_m=cal.scale_counts_per_n_m.tolist(),
        offset_counts=cal.offset_counts.tolist(),
        phi=phi,
        regressor=AXIAL,
        dead_zone_n_m=list(ext.dead_zone_n_m),
        min_singular_value_m_per_rad=ext.min_singular_value_m_per_rad,
    )


class TruthRecorder:
    """Per cycle, with the emulator's truth: ``t`` (run time), ``x`` (true hand position),
    ``x_r``, ``x_d``, ``f_ext`` (the loop's estimate) and ``f_true`` (paper sign), ``c``,
    ``current`` (commanded), ``applied`` (truth), ``f_hat``/``k_hat`` norms, ``effort``
    (U_p at the true pose), ``q``, ``v`` (truth), ``cycle``; arrays via :meth:`col`."""

    def __init__(self, session: LockstepSession, model: ArmModel) -> None:
        self.session = session
        self.model = model
        self.cols: dict[str, list[object]] = {}
        self.states: list[tuple[int, LoopState, StopReason | None]] = []
        self.loop_states: list[str] = []
        self.n = 0
        self.final_truth: GroundTruth | None = None
        """The truth after the run (the stop's cycles included), before the session closed."""

    def _add(self, **values: object) -> None:
        for k, v in values.items():
            self.cols.setdefault(k, []).append(v)

    def on_cycle(self, loop: ControllerLoop, fb: FeedbackSet, current_ma: Sequence[float]) -> None:
        truth = self.session.truth()
        ctl = loop.controller
        km = np.array(loop.cfg.controller.posture.activation_n_m)
        self.loop_states.append(loop.state.value)
        self._add(
            t=loop.t_run_s,
            x=truth.position_ee_in_base,
            x_r=list(loop.x_r_m),
            x_d=list(ctl.x_d_m),
            f_ext=list(loop.estimator.f_ext_n),
            f_true=truth.f_ext_paper_n,
            c=ctl.c,
            current=list(current_ma),
            applied=truth.applied_current_ma,
            f_hat=float(np.linalg.norm(ctl.f_hat)),
            k_hat=float(np.linalg.norm(ctl.k_hat)),
            effort=float(np.sum(self.model.gravity(truth.q_rad) ** 2 / km)),
            q=truth.q_rad,
            v=truth.v_rad_per_s,
            cycle=fb.cycle,
        )
        self.n += 1

    def on_state(self, loop: ControllerLoop, state: LoopState, reason: StopReason | None) -> None:
        self.states.append((self.n, state, reason))

    def col(self, name: str) -> FloatArray:
        return np.array(self.cols[name], dtype=np.float64)

    def running(self) -> npt.NDArray[np.bool_]:
        """Cycles in the running state."""
        return np.array(self.loop_states) == "running"


class WireCommands:
    """A frame tap: every RPDO1 current command the master put on the wire, decoded:
    ``(t_s, node_id, current_ma, enable_operation)``."""

    def __init__(self, node_ids: Sequence[int]) -> None:
        self.by_cob = {cob_id_command(n): n for n in node_ids}
        self.commands: list[tuple[float, int, int, bool]] = []

    def __call__(self, t_s: float, cob_id: int, data: bytes, is_rx: bool) -> None:
        node = self.by_cob.get(cob_id)
        if node is not None and not is_rx:
            cmd = decode_command(node, data)
            self.commands.append((t_s, node, cmd.current_ma, cmd.enable_operation))

    def all_zero_from(self, after_s: float) -> float:
        """The first time at or after ``after_s`` from which every command to every drive
        is 0 mA or has the enable bit off [s] (inf: never)."""
        last_bad = after_s
        seen = False
        for t, _, current, enable in self.commands:
            if t < after_s:
                continue
            seen = True
            if current != 0 and enable:
                last_bad = t
        if not seen:
            return math.inf
        later = [t for t, *_ in self.commands if t > last_bad]
        return later[0] if later else math.inf


def run_loop(
    layers: Sequence[str] = (),
    overrides: Sequence[str] = (),
    duration_s: float | None = None,
    *,
    prepare: Callable[[LockstepSession], None] | None = None,
    trajectory: Trajectory | None = None,
    force: Callable[[BerthilConfig, LockstepSession, ArmModel], ExternalForceEstimator]
    | None = None,
    observers: Sequence[object] = (),
) -> tuple[RunResult, TruthRecorder, ControllerLoop]:
    """One lock-step run of the controller loop on the emulator (config layers from
    ``config/experiments``), recorded with the truth."""
    cfg = load_config([CONFIG_DIR / "experiments" / f for f in layers], list(overrides))
    model = ArmModel.from_mjcf()
    with LockstepSession.from_config(cfg) as session:
        if prepare is not None:
            prepare(session)
        rec = TruthRecorder(session, model)
        estimator = (force or truth_estimator)(cfg, session, model)
        loop = ControllerLoop(
            session, model, cfg, estimator, observers=[rec, *observers], trajectory=trajectory
        )
        result = loop.run(cfg.controller.duration_s if duration_s is None else duration_s)
        rec.final_truth = session.truth()
    return result, rec, loop


def write_truth_results(cfg: BerthilConfig, directory: Path) -> None:
    """Result files as ``berthil calibrate`` and ``berthil identify`` would write them for a
    perfect calibration of this config's emulator (the stand-in of :func:`truth_estimator`,
    through the files ``berthil run`` loads)."""
    from datetime import datetime, timezone

    from berthil.calibration import BridgeFit, JointBridgeFit
    from berthil.calibration.results import (
        GravityFitSummary,
        ResultPaths,
        bridge_record_from_fit,
        emulated_plant_id,
        gravity_record,
        write_bridge_calibration,
        write_gravity_parameters,
    )

    model = ArmModel.from_mjcf()
    with LockstepSession.from_config(cfg) as session:
        est = truth_estimator(cfg, session, model)
        cal = session.arm.simulation.calibration
    joints = {
        name: JointBridgeFit(
            scale_counts_per_n_m=float(s),
            scale_standard_error_counts_per_n_m=0.0,
            offset_counts=float(o),
            offset_standard_error_counts=0.0,
            scale_residual_rms_counts=0.0,
            offset_residual_rms_counts=0.0,
            torque_change_max_n_m=1.0,
            torque_range_n_m=1.0,
            n_differences=1,
        )
        for name, s, o in zip(
            model.joint_names, cal.scale_counts_per_n_m, cal.offset_counts, strict=True
        )
    }
    fit = BridgeFit(
        joints=joints,
        warnings=(),
        pose_index=np.zeros(1, dtype=np.int64),
        payload_mass_kg=np.zeros(1),
        predicted_torque_n_m=np.zeros((1, 4)),
        measured_torque_n_m=np.zeros((1, 4)),
        residual_counts=np.zeros((1, 4)),
        n_poses=1,
    )
    now = datetime.now(timezone.utc)
    bridge = bridge_record_from_fit(
        fit, robot=model.robot_name, created_utc=now, emulator_seed=cfg.emulator.seed,
        weights_kg=cfg.calibration.weights_kg, emulator_plant_id=emulated_plant_id(cfg.emulator),
    )  # fmt: skip
    phi = np.array(est._phi)
    gravity = gravity_record(
        phi=phi,
        phi_standard_error=np.zeros_like(phi),
        regressor=AXIAL,
        calibration=bridge,
        created_utc=now,
        emulator_seed=cfg.emulator.seed,
        emulator_plant_id=emulated_plant_id(cfg.emulator),
        fit=GravityFitSummary(
            n_samples=200, rank=AXIAL.n_terms, condition_number=1.0, forgetting_factor=1.0,
            residual_rms_n_m=(0.0,) * 4, n_validation_poses=0, validation_rms_n_m=(0.0,) * 4,
            validation_relative_rms=(0.0,) * 4,
        ),
    )  # fmt: skip
    paths = ResultPaths(directory)
    directory.mkdir(parents=True, exist_ok=True)
    write_bridge_calibration(paths.bridge_calibration, bridge)
    write_gravity_parameters(paths.gravity_parameters, gravity)
