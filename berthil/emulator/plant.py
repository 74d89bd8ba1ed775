"""The emulated arm's physics: MuJoCo rigid bodies behind current-controlled drives.

Per drive, once per physics step (``emulator.timestep_s``, 1 ms or finer):

1. the commanded current [mA] is clamped to ±``current_limit_ma`` (flag
   ``current_limit_active``), then passes a first-order current loop
   (``current_loop_time_constant_s``; exact step ``i += (1 − e^(−dt/T)) (i_cmd − i)``;
   the torque over a step uses the current at the step's end; T = 0: none);
2. motor torque at the joint ``τ_m = i · k_t · gear`` (:class:`~berthil.drives.DriveSet`)
   goes into ``qfrc_applied`` (no MuJoCo actuators);
3. the world's force on the hand (:class:`~berthil.emulator.world.World`) is applied at
   the ``end_effector`` site with ``mj_applyFT``; a hung payload is a point mass at the
   site (an extra welded body, so MuJoCo includes its weight and inertia).

Drive (gear) side friction uses MuJoCo's own joint terms: viscous friction is
``dof_damping`` (model file × ``damping_scale``, integrated implicitly), Coulomb
friction is ``dof_frictionloss`` ((file + ``coulomb_friction_n_m``) × ``friction_scale``,
a solver constraint, so it also sticks; its time constant is set to 2 time steps so
the creep below the friction level is small). Rotor inertia is ``dof_armature``.

Holding brake (``drive.brake``): while a drive is disabled its joint's ``dof_frictionloss``
is raised to the brake's holding torque and its ``dof_damping`` to
:data:`BRAKE_DAMPING_N_M_S_PER_RAD` (MuJoCo's friction loss is a soft constraint that
creeps under load, ~10 mrad/s at 1.4 N·m; the damper, integrated implicitly, keeps the
creep below 1 mrad/s per 10 N·m). Both act on the drive side, so the torque sensor still
carries the link's load. Enabling the drive releases the brake. Nothing about the real
arm's brakes is published.

Joint torque sensor (strain gauge between gear and link). The drive side obeys
``I_a q̈ = τ_m + τ_friction + τ_stop − τ_sensor``, so::

    τ_sensor = τ_m + qfrc_passive + qfrc_constraint − armature ⊙ q̈

(qfrc_passive = damping, qfrc_constraint = frictionloss and joint-limit stops, q̈ the
forward-dynamics acceleration MuJoCo computed for the step). By the equations of
motion this equals the link side ``M_link q̈ + C q̇ + G − Jᵀ F_on_hand`` (M_link = M
without armature): at rest ``G(q) − Jᵀ F_on_hand``. Drive friction and rotor inertia
are not in it. The joint-limit stops act on the drive side (a stop in the gear): a link
pushed into its stop by the world loads the sensor, a motor pushing into it does not.
Contacts are disabled (the world's obstacle is a spring computed here), so no other
constraint force exists.

Timing: one :meth:`ArmPlant.step_period` runs ``substeps`` physics steps; ``q``, ``v``
and the end-effector position refer to the end of the period, forces and torques
(motor, sensor, world) to the last physics step ``[t_end − dt, t_end)``.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt

from berthil.config.emulator_schema import EmulatorConfig
from berthil.drives import DriveSet
from berthil.emulator.errors import ControlPeriodError, EmulatorError, PlantDivergedError
from berthil.emulator.world import World
from berthil.errors import ConfigError, ModelError
from berthil.paths import ARM_MODEL_PATH

FloatArray = npt.NDArray[np.float64]

BRAKE_DAMPING_N_M_S_PER_RAD = 1.0e4
"""Viscous damping of an engaged brake [N·m·s/rad]: creep = load / this."""
BoolArray = npt.NDArray[np.bool_]

END_EFFECTOR_SITE = "end_effector"
PAYLOAD_BODY = "berthil_payload"
_PERIOD_REL_TOL = 1e-9
_BAD_QPOS = int(mujoco.mjtWarning.mjWARN_BADQPOS)
_BAD_QVEL = int(mujoco.mjtWarning.mjWARN_BADQVEL)
_BAD_QACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


def substeps_per_period(control_period_s: float, timestep_s: float) -> int:
    """Number of physics steps in one control period.

    Raises:
        ControlPeriodError: the period is not a positive integer multiple of the step.
    """
    if not (math.isfinite(control_period_s) and control_period_s > 0.0 and timestep_s > 0.0):
        raise ControlPeriodError(control_period_s, timestep_s)
    ratio = control_period_s / timestep_s
    n = round(ratio)
    if n < 1 or abs(ratio - n) > _PERIOD_REL_TOL * max(1.0, ratio):
        raise ControlPeriodError(control_period_s, timestep_s)
    return int(n)


class ArmPlant:
    """MuJoCo physics of the emulated arm plus the drives' current path.

    Args:
        config: ``emulator`` section (time step, drive, model error).
        drives: the drives in the model's joint order.
        control_period_s: one control period [s], an integer multiple of the time step.
        world: the outside world (None: an empty one).
        mjcf_path: the arm model file (the controller's nominal model).

    Raises:
        ModelError: the file does not load or does not match the drives.
        ConfigError: ``model_error`` names a body the model does not have.
        ControlPeriodError: see :func:`substeps_per_period`.

    After each :meth:`step_period` the state arrays below hold the new values; they are
    owned by the plant and overwritten by the next step (copy what you keep):
    ``applied_current_ma``, ``motor_torque_n_m``, ``sensor_torque_n_m`` (all (n,)),
    ``current_limit_active`` (bool (n,)) and ``force_on_hand_in_base_n`` (3,).
    """

    def __init__(
        self,
        config: EmulatorConfig,
        drives: DriveSet,
        control_period_s: float,
        world: World | None = None,
        mjcf_path: str | Path = ARM_MODEL_PATH,
    ) -> None:
        self.config = config
        self.drives = drives
        self.world = world if world is not None else World()
        self.timestep_s = float(config.timestep_s)
        self.substeps = substeps_per_period(control_period_s, self.timestep_s)
        self.control_period_s = self.substeps * self.timestep_s
        self.source = str(mjcf_path)

        m = _load_model(Path(mjcf_path))
        self.joint_names = _check_joints(m, drives, self.source)
        self.n = len(self.joint_names)
        m.opt.timestep = self.timestep_s
        # Friction loss is a soft constraint: below the friction level the joint creeps at
        # a rate set by its time constant. MuJoCo's smallest safe one (2 steps) keeps the
        # creep at ~1 mrad/s under 80 % of the friction torque (0.02 s default: ~9 mrad/s).
        m.dof_solref[:, 0] = 2.0 * self.timestep_s
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self._site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, END_EFFECTOR_SITE)
        self._hand_body = int(m.site_bodyid[self._site_id])
        self._payload_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
        self.link_body_names: tuple[str, ...] = tuple(
            m.body(b).name for b in range(1, m.nbody) if b != self._payload_body
        )
        self.nominal_armature = np.array(m.dof_armature, dtype=np.float64)
        self.nominal_damping = np.array(m.dof_damping, dtype=np.float64)
        self.nominal_frictionloss = np.array(m.dof_frictionloss, dtype=np.float64)
        self._apply_model_error(m)
        self._friction_released = np.array(m.dof_frictionloss, dtype=np.float64)
        brake = config.drive.brake
        self._brake_on = brake.enabled
        self._friction_braked = np.maximum(
            self._friction_released, np.array(brake.holding_torque_n_m, dtype=np.float64)
        )
        self._damping_released = np.array(m.dof_damping, dtype=np.float64)
        self._damping_braked = np.maximum(self._damping_released, BRAKE_DAMPING_N_M_S_PER_RAD)
        self.brake_engaged = np.zeros(self.n, dtype=np.bool_)
        """Brakes engaged over the last period, bool (n,) (a disabled drive's joint)."""
        self.plant_payload_mass_kg = float(config.model_error.payload_mass_kg)
        m.body_mass[self._payload_body] = self.plant_payload_mass_kg
        self._payload_now_kg = self.plant_payload_mass_kg
        self.mj_model = m
        self.mj_data = mujoco.MjData(m)
        mujoco.mj_setConst(m, self.mj_data)

        # drive constants and state
        self._torque_per_ma = np.array(drives.torque_per_current_n_m_per_ma, dtype=np.float64)
        self._limit_ma = np.array(drives.current_limit_ma, dtype=np.float64)
        self._neg_limit_ma = -self._limit_ma
        tau = float(config.drive.current_loop_time_constant_s)
        self.current_loop_time_constant_s = tau
        self._lag_alpha = 1.0 if tau == 0.0 else 1.0 - math.exp(-self.timestep_s / tau)
        self._cmd_ma = np.zeros(self.n)
        self.applied_current_ma = np.zeros(self.n)
        self.current_limit_active = np.zeros(self.n, dtype=np.bool_)
        self.motor_torque_n_m = np.zeros(self.n)
        self.sensor_torque_n_m = np.zeros(self.n)
        self.force_on_hand_in_base_n = np.zeros(3)
        self._world_time_s = 0.0  # time of the last world evaluation
        self._qfrc_world = np.zeros(m.nv)
        self._vel6 = np.zeros(6)
        self._zero3 = np.zeros(3)
        self._steps = 0
        self.time_s = 0.0
        """Simulated time since reset [s] (steps × time step, no drift); read-only."""
        d = self.mj_data
        self._qpos = d.qpos
        self._qvel = d.qvel
        self._qacc = d.qacc
        self._qfrc_applied = d.qfrc_applied
        self._qfrc_passive = d.qfrc_passive
        self._qfrc_constraint = d.qfrc_constraint
        self._qfrc_actuator = d.qfrc_actuator
        self._site_xpos = d.site_xpos[self._site_id]
        self._warning_counts = d.warning.number  # live view; mj_resetData zeroes it
        self._armature = m.dof_armature
        self._has_actuators = m.nu > 0
        self.lower_limits_rad = np.array(m.jnt_range[:, 0], dtype=np.float64)
        self.upper_limits_rad = np.array(m.jnt_range[:, 1], dtype=np.float64)
        self.reset(np.zeros(self.n))

    # ------------------------------------------------------------------ set-up

    def _apply_model_error(self, m: mujoco.MjModel) -> None:
        me = self.config.model_error
        for key, scales in (
            ("link_mass_scale", me.link_mass_scale),
            ("link_inertia_scale", me.link_inertia_scale),
        ):
            for name, s in scales.items():
                if name not in self.link_body_names:
                    raise ConfigError(
                        "<emulator config>",
                        f"emulator.model_error.{key}.{name}",
                        f"no link body {name!r} in {self.source}; bodies: "
                        f"{', '.join(self.link_body_names)}",
                    )
                b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
                if key == "link_mass_scale":
                    m.body_mass[b] *= s
                else:
                    m.body_inertia[b] *= s
        m.dof_armature[:] = self.nominal_armature * np.array(me.armature_scale)
        m.dof_damping[:] = self.nominal_damping * np.array(me.damping_scale)
        m.dof_frictionloss[:] = (
            self.nominal_frictionloss + np.array(self.config.drive.coulomb_friction_n_m)
        ) * np.array(me.friction_scale)

    # ------------------------------------------------------------------ run time

    @property
    def qpos_view_rad(self) -> FloatArray:
        """Live view of MuJoCo's joint angles [rad], shape (n,): read it, do not keep it."""
        return self._qpos  # type: ignore[no-any-return]

    @property
    def q_rad(self) -> FloatArray:
        """Joint angles [rad], shape (n,), a copy."""
        return np.array(self._qpos)

    @property
    def v_rad_per_s(self) -> FloatArray:
        """Joint velocities [rad/s], shape (n,), a copy."""
        return np.array(self._qvel)

    @property
    def qacc_rad_per_s2(self) -> FloatArray:
        """Joint accelerations during the last physics step [rad/s²], shape (n,), a copy."""
        return np.array(self._qacc)

    @property
    def position_ee_in_base(self) -> FloatArray:
        """End-effector (site) position at the current state [m], shape (3,), a copy."""
        return np.array(self._site_xpos)

    @property
    def velocity_ee_in_base(self) -> FloatArray:
        """End-effector linear velocity at the current state [m/s], shape (3,)."""
        mujoco.mj_objectVelocity(
            self.mj_model, self.mj_data, mujoco.mjtObj.mjOBJ_SITE, self._site_id, self._vel6, 0
        )
        return np.array(self._vel6[3:])

    @property
    def active_event_labels(self) -> tuple[str, ...]:
        """Labels of the world events active over the last physics step."""
        if self.world.idle:
            return ()
        return self.world.active_labels(self._world_time_s)

    @property
    def payload_mass_kg(self) -> float:
        """Mass at the end effector now: model-error payload plus hung payloads [kg]."""
        return self._payload_now_kg

    @property
    def current_limit_ma(self) -> FloatArray:
        """The drives' current limits [mA], shape (n,), a copy."""
        return np.array(self._limit_ma)

    def set_current_limit_ma(self, limit_ma: npt.ArrayLike) -> None:
        """Change the drives' current limits (e.g. object 0x2202 written over SDO) [mA]."""
        lim = np.asarray(limit_ma, dtype=np.float64)
        if lim.shape != (self.n,) or not np.all(np.isfinite(lim)) or np.any(lim < 0.0):
            raise EmulatorError(f"current limits must be {self.n} values >= 0 mA, got {limit_ma!r}")
        self._limit_ma[:] = lim
        np.negative(lim, out=self._neg_limit_ma)

    def jacobian_position_ee(self) -> FloatArray:
        """Position Jacobian of the end_effector site at the current state [m/rad], (3, n)."""
        jac = np.zeros((3, self.mj_model.nv))
        mujoco.mj_jacSite(self.mj_model, self.mj_data, jac, None, self._site_id)
        return jac

    def reset(self, q_rad: npt.ArrayLike, v_rad_per_s: npt.ArrayLike | None = None) -> None:
        """Put the arm at ``q_rad`` [rad] with ``v_rad_per_s`` [rad/s] (default 0), time 0.

        The current loop is emptied (zero current), the world is reset to its scripted
        events and the sensor torque is evaluated at the new state with zero current.
        """
        q = self._vector(q_rad, "q_rad")
        v = np.zeros(self.n) if v_rad_per_s is None else self._vector(v_rad_per_s, "v_rad_per_s")
        m, d = self.mj_model, self.mj_data
        mujoco.mj_resetData(m, d)
        self._steps = 0
        self.time_s = 0.0
        self.world.reset()
        d.qpos[:] = q
        d.qvel[:] = v
        self._cmd_ma[:] = 0.0
        self.applied_current_ma[:] = 0.0
        self.current_limit_active[:] = False
        self.motor_torque_n_m[:] = 0.0
        self._set_payload(0.0)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        self._apply_world(0.0)
        mujoco.mj_forward(m, d)
        self._update_sensor_torque()

    def step_period(self, current_ma: npt.ArrayLike, enabled: npt.ArrayLike | None = None) -> None:
        """Apply current commands for one control period and advance the physics.

        Args:
            current_ma: commanded motor currents [mA], shape (n,) (the INT16 setpoints).
            enabled: power stage enabled per drive, bool shape (n,) (None: all enabled).
                A disabled drive applies no current and its current loop is emptied.

        Raises:
            EmulatorError: wrong shape or non-finite command.
            PlantDivergedError: MuJoCo found the state unstable.
        """
        cmd_in = np.asarray(current_ma, dtype=np.float64)
        if cmd_in.shape != (self.n,) or not all(map(math.isfinite, cmd_in.tolist())):
            raise EmulatorError(
                f"current_ma must be {self.n} finite values in joint order, got {current_ma!r}"
            )
        alpha = self._lag_alpha
        current = self.applied_current_ma
        # no lag: clamp straight into the applied current; with lag: into the setpoint
        cmd = current if alpha == 1.0 else self._cmd_ma
        np.minimum(cmd_in, self._limit_ma, out=cmd)
        np.maximum(cmd, self._neg_limit_ma, out=cmd)
        np.not_equal(cmd, cmd_in, out=self.current_limit_active)  # clamped <=> beyond limit
        if enabled is not None:
            on = enabled if type(enabled) is list else np.asarray(enabled, dtype=np.bool_).tolist()
            if len(on) != self.n:
                raise EmulatorError(f"enabled must be {self.n} flags in joint order, got {on!r}")
            if not all(on):  # a drive is off: no current through it, its brake engages
                off = ~np.asarray(on, dtype=np.bool_)
                cmd[off] = 0.0
                current[off] = 0.0
                if self._brake_on:
                    self._set_brakes(off)
            elif self._brake_on and self.brake_engaged.any():
                self._set_brakes(np.zeros(self.n, dtype=np.bool_))
        elif self._brake_on and self.brake_engaged.any():
            self._set_brakes(np.zeros(self.n, dtype=np.bool_))
        if alpha == 1.0:
            np.multiply(current, self._torque_per_ma, out=self.motor_torque_n_m)

        m, d = self.mj_model, self.mj_data
        world = self.world
        dt = self.timestep_s
        tau_m = self.motor_torque_n_m
        if not world.idle and self._set_payload(self._steps * dt):
            mujoco.mj_step1(m, d)  # a payload hung (or taken off) between periods
        last = self.substeps - 1
        for i in range(self.substeps):
            if alpha != 1.0:
                current += alpha * (cmd - current)
                np.multiply(current, self._torque_per_ma, out=tau_m)
            if world.idle:
                self._qfrc_applied[:] = tau_m
            else:
                self._apply_world(self._steps * dt)
            mujoco.mj_step2(m, d)
            self._steps += 1
            if not world.idle:
                self._set_payload(self._steps * dt)
            if i == last:
                self._update_sensor_torque()
            mujoco.mj_step1(m, d)
        self.time_s = world.now_s = self._steps * dt
        w = self._warning_counts
        if w[_BAD_QACC] or w[_BAD_QVEL] or w[_BAD_QPOS]:
            raise PlantDivergedError(self.time_s, _warnings(d))

    # ------------------------------------------------------------------ internals

    def _set_brakes(self, engaged: npt.NDArray[np.bool_]) -> None:
        """Engage the brakes of ``engaged`` joints, release the others (on a change only)."""
        if np.array_equal(engaged, self.brake_engaged):
            return
        self.brake_engaged[:] = engaged
        m = self.mj_model
        m.dof_frictionloss[:] = np.where(engaged, self._friction_braked, self._friction_released)
        m.dof_damping[:] = np.where(engaged, self._damping_braked, self._damping_released)

    def _apply_world(self, t_s: float) -> None:
        """World force at ``t_s`` from the current kinematics into qfrc_applied (+ τ_m)."""
        m, d = self.mj_model, self.mj_data
        world = self.world
        qfrc = self._qfrc_world
        qfrc[:] = 0.0
        if world.idle:
            self.force_on_hand_in_base_n[:] = 0.0
        else:
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._site_id, self._vel6, 0)
            p = self._site_xpos
            f = world.force_on_hand_n(t_s, p.tolist(), self._vel6[3:].tolist())
            force = self.force_on_hand_in_base_n
            force[:] = f
            if f[0] != 0.0 or f[1] != 0.0 or f[2] != 0.0:
                mujoco.mj_applyFT(m, d, force, self._zero3, p, self._hand_body, qfrc)
            self._world_time_s = t_s
        np.add(self.motor_torque_n_m, qfrc, out=self._qfrc_applied)

    def _set_payload(self, t_s: float) -> bool:
        """Put the payload mass due at ``t_s`` on the model; True if it changed."""
        mass = self.plant_payload_mass_kg + self.world.payload_mass_kg(t_s)
        if mass == self._payload_now_kg:
            return False
        self.mj_model.body_mass[self._payload_body] = mass
        self._payload_now_kg = mass
        return True

    def _update_sensor_torque(self) -> None:
        """τ_sensor = τ_m + qfrc_passive + qfrc_constraint (+ qfrc_actuator) − armature·q̈."""
        s = self.sensor_torque_n_m
        np.multiply(self._armature, self._qacc, out=s)
        np.subtract(self.motor_torque_n_m, s, out=s)
        s += self._qfrc_passive
        s += self._qfrc_constraint
        if self._has_actuators:
            s += self._qfrc_actuator

    def _vector(self, x: npt.ArrayLike, name: str) -> FloatArray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape != (self.n,) or not np.all(np.isfinite(a)):
            raise EmulatorError(f"{name} must be {self.n} finite values in joint order, got {x!r}")
        return np.array(a)


def _load_model(path: Path) -> mujoco.MjModel:
    """Load the MJCF and weld a massless payload body at the end_effector site."""
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:  # MuJoCo's parse errors, re-typed with the file name
        raise ModelError(f"{path}: MuJoCo cannot load the model: {exc}") from exc
    site = spec.site(END_EFFECTOR_SITE)
    if site is None:
        raise ModelError(f"{path}: no site {END_EFFECTOR_SITE!r} (the end effector)")
    parent = site.parent
    body = parent.add_body(name=PAYLOAD_BODY, pos=site.pos, quat=site.quat)
    body.explicitinertial = True
    body.mass = 0.0
    body.ipos = [0.0, 0.0, 0.0]
    body.inertia = [0.0, 0.0, 0.0]
    try:
        return spec.compile()
    except ValueError as exc:  # MuJoCo's compile errors, re-typed with the file name
        raise ModelError(f"{path}: MuJoCo cannot compile the model: {exc}") from exc


def _check_joints(m: mujoco.MjModel, drives: DriveSet, source: str) -> tuple[str, ...]:
    names = tuple(m.joint(j).name for j in range(m.njnt))
    hinge = int(mujoco.mjtJoint.mjJNT_HINGE)
    if m.nv != m.njnt or any(int(t) != hinge for t in m.jnt_type):
        raise ModelError(f"{source}: the emulator needs a chain of hinge joints, got {names}")
    if any(int(m.jnt_dofadr[j]) != j for j in range(m.njnt)):
        raise ModelError(f"{source}: joint i must own dof i")
    drives.check_joint_names(names, source)
    return names


def _warnings(d: mujoco.MjData) -> str:
    names = {_BAD_QPOS: "bad qpos", _BAD_QVEL: "bad qvel", _BAD_QACC: "bad qacc"}
    out = [
        f"{name} (dof {int(d.warning.lastinfo[i])})"
        for i, name in names.items()
        if d.warning.number[i]
    ]
    return "MuJoCo found " + ", ".join(out) + " and reset its state; call reset()"
