"""The outside world of the emulated arm: pushes, hung weights, a clamp, obstacles.

Pure Python (no MuJoCo): the plant asks, once per physics step, for the force the
world applies ON the hand at the ``end_effector`` site, given the time and the site's
position and velocity in the base frame, and for the mass hung at the hand. The plant
applies the force at the site (``mj_applyFT``) and the mass as a point mass at the site.

Sign convention: every force here is the force applied ON the hand BY the world,
``force_on_hand_in_base`` [N]. The joint torque sensors then read
``τ_sensor = G(q) − Jᵀ F_on_hand`` at rest, i.e. a push F changes them by ``−Jᵀ F``;
the paper's sensed force (section IV.A, ``F_ext = J⁻ᵀ T_ext``) is ``F_ext = −F_on_hand``,
the force the hand exerts on the world.

Events come from ``emulator.world`` (times from reset) and from the run-time methods
(:meth:`World.push`, :meth:`World.hang_payload`, :meth:`World.clamp`,
:meth:`World.add_obstacle`; ``start_s=None`` means "now"). An event is active on
``[start_s, start_s + duration_s)``; ``duration_s=None`` means it never ends by itself
(:meth:`World.release` ends it now). Several events add up.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from berthil.config.emulator_schema import (
    MAX_WORLD_DAMPING_N_S_PER_M,
    MAX_WORLD_STIFFNESS_N_PER_M,
    WorldConfig,
)
from berthil.emulator.errors import EmulatorError

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
ForceProfile = Literal["step", "ramp", "pulse"]
_PROFILES: tuple[str, ...] = ("step", "ramp", "pulse")


def _vec3(value: npt.ArrayLike, name: str) -> Vec3:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise EmulatorError(f"{name} must be 3 finite numbers, got {value!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _finite_in(value: float, name: str, lo: float, hi: float, *, lo_open: bool = False) -> float:
    v = float(value)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        bound = ">" if lo_open else ">="
        raise EmulatorError(f"{name} must be {bound} {lo} and <= {hi}, got {value!r}")
    return v


class WorldEvent:
    """Base of the timed events: an id, a kind and the active window [start_s, end_s)."""

    kind: str = "event"

    def __init__(self, event_id: int, start_s: float, duration_s: float | None) -> None:
        self.event_id = event_id
        self.start_s = _finite_in(start_s, "start_s", 0.0, math.inf)
        if duration_s is None:
            self.end_s = math.inf
        else:
            self.end_s = self.start_s + _finite_in(
                duration_s, "duration_s", 0.0, math.inf, lo_open=True
            )

    @property
    def label(self) -> str:
        """Short unique name, e.g. ``"clamp#3"`` (published in the ground truth)."""
        return f"{self.kind}#{self.event_id}"

    def is_active(self, t_s: float) -> bool:
        """True on [start_s, end_s)."""
        return self.start_s <= t_s < self.end_s

    def __repr__(self) -> str:
        return f"<{self.label} [{self.start_s:g}, {self.end_s:g}) s>"


class ForceEvent(WorldEvent):
    """A scripted force on the hand: ``profile(t) · peak_force_n`` (base frame) [N].

    ``step``: 1 on the window. ``ramp``: (t − start)/duration, then 0 after the window.
    ``pulse``: sin(π (t − start)/duration), a half sine.
    """

    kind = "force"

    def __init__(
        self,
        event_id: int,
        start_s: float,
        duration_s: float | None,
        profile: str,
        peak_force_n: npt.ArrayLike,
    ) -> None:
        if profile not in _PROFILES:
            raise EmulatorError(f"force profile must be one of {_PROFILES}, got {profile!r}")
        if profile != "step" and duration_s is None:
            raise EmulatorError(f"a {profile} force needs a duration_s, got None")
        super().__init__(event_id, start_s, duration_s)
        self.profile = profile
        self.peak_force_n = _vec3(peak_force_n, "peak_force_n")
        self.kind = f"force_{profile}"
        self._duration_s = duration_s if duration_s is not None else math.inf

    def shape(self, t_s: float) -> float:
        """The profile's value at ``t_s`` (0 outside the window), dimensionless."""
        if not self.start_s <= t_s < self.end_s:
            return 0.0
        if self.profile == "step":
            return 1.0
        phase = (t_s - self.start_s) / self._duration_s
        if self.profile == "ramp":
            return phase
        return math.sin(math.pi * phase)

    def force_n(self, t_s: float) -> Vec3:
        """Force on the hand at ``t_s`` in the base frame [N]."""
        s = self.shape(t_s)
        f = self.peak_force_n
        return (s * f[0], s * f[1], s * f[2])


class PayloadEvent(WorldEvent):
    """A point mass hung at the end_effector site [kg]: weight m·g and its inertia."""

    kind = "payload"

    def __init__(
        self, event_id: int, start_s: float, duration_s: float | None, mass_kg: float
    ) -> None:
        super().__init__(event_id, start_s, duration_s)
        self.mass_kg = _finite_in(mass_kg, "mass_kg", 0.0, 10.0, lo_open=True)


class ClampEvent(WorldEvent):
    """The hand held by a spring-damper to the point where it was when the clamp began.

    Force on the hand: ``−k (p − anchor) − c ṗ`` [N] (base frame). The anchor is taken
    at the first physics step at or after ``start_s``.
    """

    kind = "clamp"

    def __init__(
        self,
        event_id: int,
        start_s: float,
        duration_s: float | None,
        stiffness_n_per_m: float,
        damping_n_s_per_m: float,
    ) -> None:
        super().__init__(event_id, start_s, duration_s)
        self.stiffness_n_per_m = _finite_in(
            stiffness_n_per_m, "stiffness_n_per_m", 0.0, MAX_WORLD_STIFFNESS_N_PER_M, lo_open=True
        )
        self.damping_n_s_per_m = _finite_in(
            damping_n_s_per_m, "damping_n_s_per_m", 0.0, MAX_WORLD_DAMPING_N_S_PER_M
        )
        self.anchor_in_base: Vec3 | None = None

    def force_n(
        self, position_ee_in_base: Sequence[float], velocity_ee_in_base: Sequence[float]
    ) -> Vec3:
        """Spring-damper force on the hand [N]; sets the anchor on the first call."""
        px, py, pz = position_ee_in_base
        if self.anchor_in_base is None:
            self.anchor_in_base = (px, py, pz)
        ax, ay, az = self.anchor_in_base
        vx, vy, vz = velocity_ee_in_base
        k = self.stiffness_n_per_m
        c = self.damping_n_s_per_m
        return (-k * (px - ax) - c * vx, -k * (py - ay) - c * vy, -k * (pz - az) - c * vz)


class ObstacleEvent(WorldEvent):
    """A half-space bounded by the plane through ``point_in_base_m`` with unit ``normal``.

    The normal points out of the obstacle. Penetration depth
    ``d = (point − p)·n``; while ``d > 0`` the force on the hand is
    ``max(0, k d − c (ṗ·n)) n`` [N] (a one-sided spring-damper: it never pulls).
    """

    kind = "obstacle"

    def __init__(
        self,
        event_id: int,
        start_s: float,
        duration_s: float | None,
        point_in_base_m: npt.ArrayLike,
        normal_in_base: npt.ArrayLike,
        stiffness_n_per_m: float,
        damping_n_s_per_m: float,
    ) -> None:
        super().__init__(event_id, start_s, duration_s)
        self.point_in_base_m = _vec3(point_in_base_m, "point_in_base_m")
        nx, ny, nz = _vec3(normal_in_base, "normal_in_base")
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        if norm < 1e-9:
            raise EmulatorError("normal_in_base must not be the zero vector")
        self.normal_in_base: Vec3 = (nx / norm, ny / norm, nz / norm)
        self.stiffness_n_per_m = _finite_in(
            stiffness_n_per_m, "stiffness_n_per_m", 0.0, MAX_WORLD_STIFFNESS_N_PER_M, lo_open=True
        )
        self.damping_n_s_per_m = _finite_in(
            damping_n_s_per_m, "damping_n_s_per_m", 0.0, MAX_WORLD_DAMPING_N_S_PER_M
        )

    def depth_m(self, position_ee_in_base: Sequence[float]) -> float:
        """Penetration depth of the hand [m] (negative: outside)."""
        n = self.normal_in_base
        p0 = self.point_in_base_m
        p = position_ee_in_base
        return (p0[0] - p[0]) * n[0] + (p0[1] - p[1]) * n[1] + (p0[2] - p[2]) * n[2]

    def force_n(
        self, position_ee_in_base: Sequence[float], velocity_ee_in_base: Sequence[float]
    ) -> Vec3:
        """Contact force on the hand [N]; zero outside the obstacle."""
        d = self.depth_m(position_ee_in_base)
        if d <= 0.0:
            return (0.0, 0.0, 0.0)
        n = self.normal_in_base
        v = velocity_ee_in_base
        vn = v[0] * n[0] + v[1] * n[1] + v[2] * n[2]
        f = max(0.0, self.stiffness_n_per_m * d - self.damping_n_s_per_m * vn)
        return (f * n[0], f * n[1], f * n[2])


class World:
    """The scenario around the arm: scripted from config, steerable at run time.

    Args:
        config: ``emulator.world`` (None: an empty world).

    The emulator keeps :attr:`now_s` at the simulated time; run-time methods called
    with ``start_s=None`` start their event then.
    """

    def __init__(self, config: WorldConfig | None = None) -> None:
        self._config = config
        self._next_id = 0
        self._force_events: list[ForceEvent | ClampEvent | ObstacleEvent] = []
        self._payload_events: list[PayloadEvent] = []
        self.now_s = 0.0
        self.reset()

    # ------------------------------------------------------------------ scenario

    def reset(self) -> None:
        """Remove every event, set the time to 0 and schedule the config's events again.

        Event ids (in the labels) start again from 1, so a run's labels are reproducible.
        """
        self._force_events = []
        self._payload_events = []
        self._next_id = 0
        self.now_s = 0.0
        cfg = self._config
        if cfg is None:
            return
        for f in cfg.forces:
            self.push(f.peak_force_n, profile=f.profile, start_s=f.start_s, duration_s=f.duration_s)
        for p in cfg.payloads:
            self.hang_payload(p.mass_kg, start_s=p.start_s, duration_s=p.duration_s)
        for c in cfg.clamps:
            self.clamp(
                c.stiffness_n_per_m, c.damping_n_s_per_m, start_s=c.start_s, duration_s=c.duration_s
            )
        for o in cfg.obstacles:
            self.add_obstacle(
                o.point_in_base_m,
                o.normal_in_base,
                o.stiffness_n_per_m,
                o.damping_n_s_per_m,
                start_s=o.start_s,
                duration_s=o.duration_s,
            )

    def _id(self) -> int:
        self._next_id += 1
        return self._next_id

    def _start(self, start_s: float | None) -> float:
        return self.now_s if start_s is None else start_s

    def push(
        self,
        peak_force_n: npt.ArrayLike,
        *,
        profile: ForceProfile = "step",
        duration_s: float | None = None,
        start_s: float | None = None,
    ) -> ForceEvent:
        """Push (or pull) the hand with a step, ramp or pulse of peak ``peak_force_n`` [N]."""
        ev = ForceEvent(self._id(), self._start(start_s), duration_s, profile, peak_force_n)
        self._force_events.append(ev)
        return ev

    def hang_payload(
        self, mass_kg: float, *, duration_s: float | None = None, start_s: float | None = None
    ) -> PayloadEvent:
        """Hang a point mass [kg] at the end effector (calibration by hanging weights)."""
        ev = PayloadEvent(self._id(), self._start(start_s), duration_s, mass_kg)
        self._payload_events.append(ev)
        return ev

    def clamp(
        self,
        stiffness_n_per_m: float,
        damping_n_s_per_m: float,
        *,
        duration_s: float | None = None,
        start_s: float | None = None,
    ) -> ClampEvent:
        """Hold the hand where it is (at ``start_s``) with a spring-damper."""
        ev = ClampEvent(
            self._id(), self._start(start_s), duration_s, stiffness_n_per_m, damping_n_s_per_m
        )
        self._force_events.append(ev)
        return ev

    def add_obstacle(
        self,
        point_in_base_m: npt.ArrayLike,
        normal_in_base: npt.ArrayLike,
        stiffness_n_per_m: float,
        damping_n_s_per_m: float,
        *,
        duration_s: float | None = None,
        start_s: float | None = None,
    ) -> ObstacleEvent:
        """Add a half-space obstacle (plane point, outward normal, contact spring-damper)."""
        ev = ObstacleEvent(
            self._id(),
            self._start(start_s),
            duration_s,
            point_in_base_m,
            normal_in_base,
            stiffness_n_per_m,
            damping_n_s_per_m,
        )
        self._force_events.append(ev)
        return ev

    def release(self, event: WorldEvent) -> None:
        """End an event now (a clamp lets go, a payload is taken off, a push stops)."""
        if event.end_s > self.now_s:
            event.end_s = max(self.now_s, event.start_s)

    def release_all(self, kind: str | None = None) -> None:
        """End every event now, or every event whose kind starts with ``kind``."""
        for ev in self.events:
            if kind is None or ev.kind.startswith(kind):
                self.release(ev)

    @property
    def events(self) -> tuple[WorldEvent, ...]:
        """Every event not yet over (scheduled or active)."""
        return (*self._force_events, *self._payload_events)

    @property
    def idle(self) -> bool:
        """No event left at all: the plant can skip the world entirely."""
        return not self._force_events and not self._payload_events

    def active_labels(self, t_s: float) -> tuple[str, ...]:
        """Labels of the events active at ``t_s``."""
        return tuple(ev.label for ev in self.events if ev.is_active(t_s))

    # ------------------------------------------------------------------ evaluation

    def force_on_hand_n(
        self,
        t_s: float,
        position_ee_in_base: Sequence[float],
        velocity_ee_in_base: Sequence[float],
    ) -> Vec3:
        """Sum of the world's forces on the hand at ``t_s`` (base frame) [N].

        Payload weights are not included (the plant applies them as mass).
        Events that are over are dropped.

        Args:
            t_s: simulated time [s].
            position_ee_in_base: end_effector site position [m], 3 floats.
            velocity_ee_in_base: its linear velocity [m/s], 3 floats.
        """
        fx = fy = fz = 0.0
        expired = False
        for ev in self._force_events:
            if t_s >= ev.end_s:
                expired = True
                continue
            if t_s < ev.start_s:
                continue
            if isinstance(ev, ForceEvent):
                f = ev.force_n(t_s)
            else:
                f = ev.force_n(position_ee_in_base, velocity_ee_in_base)
            fx += f[0]
            fy += f[1]
            fz += f[2]
        if expired:
            self._force_events = [ev for ev in self._force_events if t_s < ev.end_s]
        return (fx, fy, fz)

    def scripted_force_on_hand_n(self, t_s: float) -> Vec3:
        """Sum of the scheduled force profiles (pushes and pulls) at ``t_s`` [N], base frame.

        Only :class:`ForceEvent` s: what a script applies whatever the arm does (clamps and
        obstacles depend on the hand's motion, payloads are mass). Changes nothing, so a
        run can be predicted before it starts (``berthil.control.path.check_pushes``).
        """
        fx = fy = fz = 0.0
        for ev in self._force_events:
            if isinstance(ev, ForceEvent):
                f = ev.force_n(t_s)
                fx += f[0]
                fy += f[1]
                fz += f[2]
        return (fx, fy, fz)

    def payload_mass_kg(self, t_s: float) -> float:
        """Total mass hung at the hand at ``t_s`` [kg]; payloads that are over are dropped."""
        m = 0.0
        expired = False
        for ev in self._payload_events:
            if t_s >= ev.end_s:
                expired = True
            elif t_s >= ev.start_s:
                m += ev.mass_kg
        if expired:
            self._payload_events = [ev for ev in self._payload_events if t_s < ev.end_s]
        return m
