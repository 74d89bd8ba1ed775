"""``berthil report SESSION.mcap``: the paper's Figs. 4–7 from a session log, and metrics.

Plots (PNG):

* ``tracking.png`` — X, X_r and X_d per axis (Fig. 4 / Fig. 5 upper rows);
* ``forces.png`` — the sensed F_ext per axis, and the true F_ext where the log has it
  (the paper's sign: −the force the environment applies to the hand);
* ``saturation.png`` — the anti-windup factor c and the two joint currents that came
  closest to their limits, against ±limit (Figs. 6–7).

Metrics (``metrics.json``): ``missing_samples``, the control samples absent between the
first and the last (records the telemetry dropped, with the events of the same batches:
a push or clamp in such a gap is not scored), and the largest gap;
tracking RMS of X − X_r per axis (``running`` cycles; under
a push this is the compliance itself), and of X − X_d (the inner loop's error); against
the truth (where logged) the RMS of the hand position and of F_ext; per push the
apparent stiffness, damping and mass; time in saturation; statistics of c; late cycles;
and where the log has clamps (Fig. 7), ``anti_windup``: c outside the clamps, the largest
current, how far ‖f̂‖ and ‖K̂‖ grew, the error after each release and its recovery time
(:func:`clamp_metrics`).

**Issue 10's figures against the truth** (where the log has it): ``truth`` holds the RMS
of the *true* hand's |X − X_r| after the first :data:`TRACKING_SKIP_S` (Fig. 4), and
``step_responses`` per push (Figs. 5–6, :func:`step_responses`) the steady displacement
of X_d, of X and of the true hand from X_r against F/K_s — F the true step force on the
hand, K_s the configured stiffness — and X_d's response against eq. (8)'s step response
(RMS as a fraction of its peak). The fits below use the *sensed* force, so they measure
the compliance the controller realises for what it senses, and hide what the sensing
loses (a dead zone, a calibration error): a hand that yields 6 % short of F/K_s because
F_ext reads 6 % low still fits K = K_s.

**Apparent stiffness.** The compliance the paper prescribes is eq. (8) for the deviation
ε = X_d − X_r, ``M_s ε̈ + C_s ε̇ + K_s ε = −F_ext``, with F_ext the paper's sensed force
(= −the force the environment applies to the hand: the sign ``ControlSample.f_ext_n``
carries). What someone pushing the hand feels is the same law for the *hand*: ε = X − X_r
against the push u = −F_ext. Per push the report fits ``M ε̈ + C ε̇ + K ε = u`` three
ways: the hand X against the sensed force (``stiffness_n_per_m``, the apparent
compliance), the demand X_d against the sensed force (``demand``: eq. (8) itself), and,
where the log has the truth, the true hand against the true force
(``pushes_truth_force``: what the environment really felt). Each fit also gives the
static stiffness mean(u)/mean(ε) over the settled end of the push (NaN when the push
ended before the hand settled).

ε and u are taken relative to their rest values before the push (the mean over the
:data:`BASELINE_S` before it: the hand's small static tracking error and a force
offset are not part of the response). The fit integrates the model twice from the start
of each push window (no numerical derivatives of a noisy signal)::

    M (ε − ε0 − v0 t) + C (∫ε − ε0 t) + K ∬ε = ∬u

linear in (M, C, K, M·v0), solved by least squares over the window from the push's
start to the next push (the release is part of the response), ``running`` cycles only.
Push windows come from the log's ``phase`` events where the emulator scripted the world
(``force_step#1 start`` ...: only scripted forces are pushes, a clamp is not), else
(a log without phases, e.g. of the robot) from where the sensed force exceeds a threshold.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from berthil.log.read import channel_topics, iter_messages
from berthil.log.recover import LogError
from berthil.telemetry.keys import KeySpace
from berthil.telemetry.monitor import late_threshold_s

FloatArray = npt.NDArray[np.float64]
AXES = "xyz"
PUSH_THRESHOLD_FRACTION = 0.2
"""Without phase events, a push is where |F| on an axis exceeds this fraction of the
log's largest |F| ..."""
PUSH_THRESHOLD_MIN_N = 0.1
"""... and at least this force [N]."""
MIN_PUSH_S = 0.2
"""Shorter force episodes are not fitted [s]."""
TRACKING_SKIP_S = 5.0
"""``tracking_rms_norm_after_skip_m`` leaves out the first this long of the run (the
approach; as ``berthil run``'s summary and the Fig. 4 acceptance) [s]."""
SETTLED_FRACTION = 0.25
"""The static stiffness is taken over this last fraction of a push ..."""
SETTLED_DRIFT = 0.05
"""... if ε moved by less than this fraction of its mean over it (else: not settled)."""
BASELINE_S = 0.5
"""Rest values of ε and u: their mean over this long before a push [s]."""
STEADY_S = 0.5
"""``step_responses``: the steady displacement is the mean over the last this long of a
push [s]."""
_PHASE = re.compile(r"^(?P<label>\w+#\d+) (?P<edge>start|end)$")


@dataclass(frozen=True, slots=True)
class Series:
    """The control and truth signals of a log, as arrays over samples."""

    t_s: FloatArray
    running: npt.NDArray[np.bool_]
    """The cycle's state is ``running`` (the law ran)."""
    x_m: FloatArray
    x_r_m: FloatArray
    x_d_m: FloatArray
    f_ext_n: FloatArray
    c: FloatArray
    f_hat_norm: FloatArray
    """‖f̂‖ per sample [N]; ``k_hat_norm`` ‖K̂‖ [N·s/m]."""
    k_hat_norm: FloatArray
    current_ma: FloatArray
    current_limit_ma: FloatArray
    saturated: npt.NDArray[np.bool_]
    lateness_s: FloatArray
    truth_t_s: FloatArray
    truth_hand_m: FloatArray
    truth_f_ext_n: FloatArray
    config: dict[str, Any] | None
    events: list[dict[str, Any]]


def load_series(path: Path, robot: str | None = None) -> Series:
    """Read ``…/control``, ``…/truth``, ``…/events`` and the config attachment."""
    control: list[dict[str, Any]] = []
    truth: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    suffixes = ("/control", "/truth", "/events")
    if robot is not None:
        keys = KeySpace(robot)
        topics: list[str] | None = [keys.control, keys.truth, keys.events]
    else:
        topics = channel_topics(path)  # every robot's (None: a truncated file, read all)
        if topics is not None:
            topics = [t for t in topics if t.endswith(suffixes)]
    for channel, message in iter_messages(path, topics):
        topic = channel.topic
        if topic.endswith("/control"):
            control.append(json.loads(message.data))
        elif topic.endswith("/truth"):
            truth.append(json.loads(message.data))
        elif topic.endswith("/events"):
            events.append(json.loads(message.data))
    if not control:
        raise LogError(f"{path}: no …/control messages to report on")
    control.sort(key=lambda s: s["t_s"])
    truth.sort(key=lambda s: s["t_s"])

    def arr(rows: Sequence[dict[str, Any]], key: str, width: int | None = None) -> FloatArray:
        if not rows:
            return np.zeros((0, width)) if width else np.zeros(0)
        return np.asarray([r[key] for r in rows], dtype=float)

    return Series(
        t_s=arr(control, "t_s"),
        running=np.asarray([r["state"] == "running" for r in control], dtype=bool),
        x_m=arr(control, "x_m"),
        x_r_m=arr(control, "x_r_m"),
        x_d_m=arr(control, "x_d_m"),
        f_ext_n=arr(control, "f_ext_n"),
        c=arr(control, "c"),
        f_hat_norm=arr(control, "f_hat_norm"),
        k_hat_norm=arr(control, "k_hat_norm"),
        current_ma=arr(control, "current_ma"),
        current_limit_ma=arr(control, "current_limit_ma"),
        saturated=np.asarray([r["saturated"] for r in control], dtype=bool),
        lateness_s=arr(control, "lateness_s"),
        truth_t_s=arr(truth, "t_s"),
        truth_hand_m=arr(truth, "hand_position_m", 3),
        truth_f_ext_n=arr(truth, "external_force_n", 3),
        config=_config_attachment(path),
        events=sorted(events, key=lambda e: e["t_s"]),
    )


def _config_attachment(path: Path) -> dict[str, Any] | None:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        try:
            for att in make_reader(f).iter_attachments():
                if att.name == "config.yaml":
                    data: dict[str, Any] = yaml.safe_load(att.data)
                    return data
        except Exception:  # noqa: BLE001  (a truncated file may have no index: no config)
            return None
    return None


# --------------------------------------------------------------------------- fitting


@dataclass(frozen=True, slots=True)
class SecondOrderFit:
    """``M ε̈ + C ε̇ + K ε = u`` fitted over one window, and the static ratio."""

    stiffness_n_per_m: float
    damping_n_s_per_m: float
    mass_kg: float
    r_squared: float
    static_stiffness_n_per_m: float = math.nan
    """mean(u) / mean(ε) over the settled end of the push (its last
    :data:`SETTLED_FRACTION`): what a static push measures, whatever the dynamics."""


@dataclass(frozen=True, slots=True)
class PushFit:
    """One push and its fits (see the module docstring)."""

    axis: str
    start_s: float
    end_s: float
    window_end_s: float
    peak_force_n: float
    """The largest push on the hand along ``axis`` (u = −F_ext) [N]."""
    settled_force_n: float
    """The mean push over the settled end of the push [N]."""
    hand: SecondOrderFit
    """X − X_r against the sensed push: the apparent compliance."""
    demand: SecondOrderFit
    """X_d − X_r against the sensed push: eq. (8) itself."""


def _cumtrapz(y: FloatArray, t: FloatArray) -> FloatArray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def fit_second_order(t_s: FloatArray, eps: FloatArray, u: FloatArray) -> SecondOrderFit:
    """Fit ``M ε̈ + C ε̇ + K ε = u`` over one window (ε = 0 is the rest position).

    Args:
        t_s: times [s], shape (k,), increasing.
        eps: displacement ε from the rest position (X − X_r, less its rest value) [m],
            shape (k,).
        u: the push on the hand along the same axis, −F_ext less its rest value [N],
            shape (k,).
    """
    t = t_s - t_s[0]
    e0 = eps[0]
    ie = _cumtrapz(eps, t)
    iie = _cumtrapz(ie, t)
    iiu = _cumtrapz(_cumtrapz(u, t), t)
    a = np.column_stack([eps - e0, ie - e0 * t, iie, -t])
    sol, *_ = np.linalg.lstsq(a, iiu, rcond=None)
    m, c, k = (float(v) for v in sol[:3])
    resid = iiu - a @ sol
    ss = float(np.sum((iiu - iiu.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss if ss > 0 else 0.0
    return SecondOrderFit(stiffness_n_per_m=k, damping_n_s_per_m=c, mass_kg=m, r_squared=r2)


def find_pushes(t_s: FloatArray, f_n: FloatArray) -> list[tuple[int, int, int]]:
    """Force episodes ``(axis, first index, last index)`` in time order, where |F| on an
    axis exceeds the threshold (:data:`PUSH_THRESHOLD_FRACTION`, :data:`PUSH_THRESHOLD_MIN_N`)."""
    peak = float(np.max(np.abs(f_n))) if f_n.size else 0.0
    threshold = max(PUSH_THRESHOLD_MIN_N, PUSH_THRESHOLD_FRACTION * peak)
    found = []
    for axis in range(3):
        on = np.abs(f_n[:, axis]) > threshold
        edges = np.flatnonzero(np.diff(on.astype(int)))
        starts = list(edges[on[edges + 1]] + 1) if edges.size else []
        ends = list(edges[~on[edges + 1]]) if edges.size else []
        if on[0]:
            starts.insert(0, 0)
        if on[-1]:
            ends.append(len(on) - 1)
        for s, e in zip(starts, ends, strict=False):
            if t_s[e] - t_s[s] >= MIN_PUSH_S:
                found.append((axis, int(s), int(e)))
    return sorted(found, key=lambda p: p[1])


def phase_windows(events: Sequence[dict[str, Any]]) -> list[tuple[str, float, float]]:
    """``(label, start_s, end_s)`` of every world event the log's ``phase`` events name
    (``<label> start`` / ``<label> end``; end inf if it never ended), by start."""
    starts: dict[str, float] = {}
    windows = []
    for e in events:
        m = _PHASE.match(e["name"]) if e["kind"] == "phase" else None
        if m is None:
            continue
        if m["edge"] == "start":
            starts[m["label"]] = e["t_s"]
        elif m["label"] in starts:
            windows.append((m["label"], starts.pop(m["label"]), e["t_s"]))
    windows += [(label, t0, math.inf) for label, t0 in starts.items()]
    return sorted(windows, key=lambda w: w[1])


def phase_pushes(s: Series, force: FloatArray) -> list[tuple[int, int, int]]:
    """Pushes from the log's ``phase`` events of scripted forces (``force_*#n``): the
    window of each, the axis along which the force is largest in it."""
    out = []
    for label, t0, t1 in phase_windows(s.events):
        if not label.startswith("force_"):
            continue
        idx = np.flatnonzero((s.t_s >= t0) & (s.t_s < t1) & s.running)
        if idx.size < 2 or s.t_s[idx[-1]] - s.t_s[idx[0]] < MIN_PUSH_S:
            continue
        axis = int(np.argmax(np.max(np.abs(force[idx]), axis=0)))
        out.append((axis, int(idx[0]), int(idx[-1])))
    return out


def _from_rest(
    x: FloatArray,
    x_r: FloatArray,
    axis: int,
    idx: npt.NDArray[np.intp],
    rest: npt.NDArray[np.bool_],
) -> FloatArray:
    """ε = x − X_r along ``axis`` on the samples ``idx``, less its mean over ``rest``."""
    e = x[:, axis] - x_r[:, axis]
    out: FloatArray = e[idx] - (float(np.mean(e[rest])) if rest.any() else 0.0)
    return out


def _push_fit(
    t: FloatArray, eps: FloatArray, u: FloatArray, settled: npt.NDArray[np.bool_]
) -> SecondOrderFit:
    fit = fit_second_order(t, eps, u)
    e = eps[settled]
    mean = float(np.mean(e)) if e.size else 0.0
    if e.size < 2 or mean == 0.0 or abs(float(e[-1] - e[0])) > SETTLED_DRIFT * abs(mean):
        return fit  # still moving (or no settled part): no static value
    return dataclasses.replace(fit, static_stiffness_n_per_m=float(np.mean(u[settled])) / mean)


def _pushes(s: Series, force: FloatArray) -> list[tuple[int, int, int]]:
    """The pushes of the log: the scripted ones where the emulator scripted the world
    (phase events, nothing else), else where ``force`` is large."""
    if phase_windows(s.events):
        return phase_pushes(s, force)
    return find_pushes(s.t_s, np.where(s.running[:, None], force, 0.0))


def _truth_on_control(s: Series, values: FloatArray) -> FloatArray:
    """A truth signal (shape (k, 3)) interpolated onto the control samples' times."""
    return np.column_stack([np.interp(s.t_s, s.truth_t_s, values[:, k]) for k in range(3)])


def fit_pushes(s: Series, use_truth: bool) -> list[PushFit]:
    """Fit every push of the log; with ``use_truth`` the hand and the force are the truth's
    (where logged)."""
    if use_truth:
        if s.truth_t_s.size < 2:
            return []
        force = _truth_on_control(s, s.truth_f_ext_n)
        hand = _truth_on_control(s, s.truth_hand_m)
    else:
        force, hand = s.f_ext_n, s.x_m
    pushes = _pushes(s, force)
    fits = []
    for i, (axis, start, end) in enumerate(pushes):
        # from a little before the push (at rest) to the next push or the end of the run
        first = max(0, start - 1)
        stop = pushes[i + 1][1] - 1 if i + 1 < len(pushes) else len(s.t_s) - 1
        idx = np.arange(first, stop + 1)
        idx = idx[s.running[idx]]
        t = s.t_s[idx]
        t0, t1 = float(s.t_s[start]), float(s.t_s[end])
        rest = s.running & (s.t_s >= t0 - BASELINE_S) & (s.t_s < t0)
        u = -force[:, axis]  # eq. (8): the push on the hand is −F_ext
        u_rest = float(np.mean(u[rest])) if rest.any() else 0.0
        u = u[idx] - u_rest
        in_push = t <= t1
        peak = u[in_push][np.argmax(np.abs(u[in_push]))]
        settled = (t >= t1 - SETTLED_FRACTION * (t1 - t0)) & in_push

        fits.append(
            PushFit(
                axis=AXES[axis],
                start_s=t0,
                end_s=t1,
                window_end_s=float(t[-1]),
                peak_force_n=float(peak),
                settled_force_n=float(np.mean(u[settled])),
                hand=_push_fit(t, _from_rest(hand, s.x_r_m, axis, idx, rest), u, settled),
                demand=_push_fit(t, _from_rest(s.x_d_m, s.x_r_m, axis, idx, rest), u, settled),
            )
        )
    return fits


def second_order_step(m: float, c: float, k: float, t_s: FloatArray) -> FloatArray:
    """ε(t) of ``m ε̈ + c ε̇ + k ε = 1`` from rest (eq. (8) per axis, a unit step force)
    [m/N]; multiply by the step force. ``m, c, k > 0``."""
    disc = complex(c * c - 4.0 * m * k)
    if abs(disc) <= 1e-12 * c * c:  # critically damped
        wn = math.sqrt(k / m)
        out: FloatArray = (1.0 - np.exp(-wn * t_s) * (1.0 + wn * t_s)) / k
        return out
    s1 = (-c + disc**0.5) / (2.0 * m)
    s2 = (-c - disc**0.5) / (2.0 * m)
    e = 1.0 + (s2 * np.exp(s1 * t_s) - s1 * np.exp(s2 * t_s)) / (s1 - s2)
    real: FloatArray = np.real(e) / k
    return real


def _ran_to_end(s: Series, start: int, end: int) -> bool:
    """Whether the law ran until the push of samples ``start..end`` ended: it still ran in
    the sample after the push (the force went, or its scripted window closed, while it
    ran), or the push's scripted window (``phase`` events) closed by its last sample."""
    if end + 1 < len(s.t_s) and s.running[end + 1]:
        return True
    t0, t1 = float(s.t_s[start]), float(s.t_s[end])
    period = float(np.median(np.diff(s.t_s))) if s.t_s.size > 1 else 0.0
    return any(
        label.startswith("force_") and w0 <= t0 + period and t0 < w1 <= t1 + 1.5 * period
        for label, w0, w1 in phase_windows(s.events)
    )


def step_responses(s: Series) -> list[dict[str, Any]]:
    """Figs. 5–6 as issue 10 states them, per push, against the truth (empty without the
    truth in the log or the configured reference model).

    F is the true step force on the hand along the push's axis (−the truth's F_ext), its
    mean over the last :data:`STEADY_S` of the push; the displacements are X_d − X_r,
    X − X_r and true hand − X_r, their mean over the same window (not taken from a rest
    value: the issue's "displacement from X_r"); ``*_relative_error`` is each over F/K_s,
    minus 1. ``demand_model_rms_fraction``: RMS over the push of X_d − X_r against eq. (8)'s
    response to the step F at the push's start (configured M_s, C_s, K_s), divided by that
    response's peak.

    ``ran_to_end``: the law ran until the push ended (:func:`_ran_to_end`). A push that a
    stop cut short (a joint limit, the run's end) has no steady state: its displacements
    and relative errors are None, ``cut_at_s`` is its last running cycle."""
    configured = _configured_reference(s.config)
    if configured is None or s.truth_t_s.size < 2:
        return []
    force = _truth_on_control(s, s.truth_f_ext_n)
    hand = _truth_on_control(s, s.truth_hand_m)
    out = []
    for axis, start, end in _pushes(s, force):
        k_s, c_s, m_s = (v[axis] for v in configured)
        t0, t1 = float(s.t_s[start]), float(s.t_s[end])
        push = s.running & (s.t_s >= t0) & (s.t_s <= t1)
        steady = push & (s.t_s >= t1 - STEADY_S)
        if not steady.any() or k_s <= 0.0 or c_s <= 0.0 or m_s <= 0.0:
            continue
        f_n = float(np.mean(-force[steady, axis]))
        expected = f_n / k_s
        demand = s.x_d_m[:, axis] - s.x_r_m[:, axis]
        complete = _ran_to_end(s, start, end)
        shift: dict[str, float | None] = {
            "demand": float(np.mean(demand[steady])) if complete else None,
            "hand": float(np.mean(s.x_m[steady, axis] - s.x_r_m[steady, axis]))
            if complete
            else None,
            "truth_hand": float(np.mean(hand[steady, axis] - s.x_r_m[steady, axis]))
            if complete
            else None,
        }
        model = f_n * second_order_step(m_s, c_s, k_s, s.t_s[push] - t0)
        peak = float(np.max(np.abs(model)))
        rms = float(np.sqrt(np.mean((demand[push] - model) ** 2)))
        entry: dict[str, Any] = {
            "axis": AXES[axis],
            "start_s": t0,
            "end_s": t1,
            "steady_s": STEADY_S,
            "ran_to_end": complete,
            "cut_at_s": None if complete else t1,
            "force_n": f_n,
            "expected_displacement_m": expected,
            **{f"{name}_displacement_m": v for name, v in shift.items()},
            **{
                f"{name}_relative_error": (v / expected - 1.0)
                if v is not None and expected != 0.0
                else None
                for name, v in shift.items()
            },
            "demand_model_rms_fraction": rms / peak if peak > 0.0 else None,
        }
        out.append(entry)
    return out


# --------------------------------------------------------------------------- metrics


def _rms(a: FloatArray) -> list[float]:
    return [float(v) for v in np.sqrt(np.mean(a**2, axis=0))] if a.size else []


def _rms_norm(err: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1)))) if err.size else None


def _fit_dict(fit: SecondOrderFit) -> dict[str, float | None]:
    static = fit.static_stiffness_n_per_m
    return {
        "stiffness_n_per_m": fit.stiffness_n_per_m,
        "damping_n_s_per_m": fit.damping_n_s_per_m,
        "mass_kg": fit.mass_kg,
        "r_squared": fit.r_squared,
        "static_stiffness_n_per_m": static if math.isfinite(static) else None,  # JSON: null
    }


RECOVERED_ERROR_M = 0.005
"""After a clamp's release the tracking error counts as recovered once it stays under
this (Fig. 7's acceptance: under 5 mm within 2 s of the release) [m]."""
RECOVERY_CHECK_S = 2.0
"""``error_after_release_m``: the largest |X − X_r| from this long after the release on [s]."""


def clamp_metrics(s: Series) -> dict[str, Any] | None:
    """Fig. 7: the anti-windup around each clamp of the log's ``phase`` events, or None.

    ``c_one_fraction_outside``: running cycles outside every clamp with c = 1; per clamp:
    the largest |current| against the limit, ‖f̂‖ and ‖K̂‖ at the clamp's start and their
    peaks until the next clamp (or the end), the largest |X − X_r| from
    ``RECOVERY_CHECK_S`` after the release until then, and ``recovery_s``: how long after
    the release |X − X_r| falls under ``RECOVERED_ERROR_M`` for good (None: never).
    """
    windows = [(lab, t0, t1) for lab, t0, t1 in phase_windows(s.events) if lab.startswith("clamp")]
    if not windows:
        return None
    t, run = s.t_s, s.running
    err = np.linalg.norm(s.x_m - s.x_r_m, axis=1)
    inside = np.zeros(len(t), dtype=bool)
    for _, t0, t1 in windows:
        inside |= (t >= t0) & (t < t1)
    outside = run & ~inside
    clamps = []
    for k, (label, t0, t1) in enumerate(windows):
        until = windows[k + 1][1] if k + 1 < len(windows) else math.inf
        span = run & (t >= t0) & (t < until)
        after = run & (t >= t1) & (t < until)
        held = run & (t >= t0) & (t < t1)
        start = int(np.argmax(t >= t0))
        recovery: float | None = None
        if after.any():
            above = np.flatnonzero(after & (err >= RECOVERED_ERROR_M))
            if not above.size:
                recovery = 0.0
            elif above[-1] < np.flatnonzero(after)[-1]:
                recovery = float(t[above[-1] + 1] - t1)
        late = after & (t >= t1 + RECOVERY_CHECK_S)
        clamps.append(
            {
                "label": label,
                "start_s": t0,
                "end_s": t1 if math.isfinite(t1) else None,  # None: not released in the log
                "max_abs_current_ma": float(np.abs(s.current_ma[span]).max())
                if span.any()
                else None,
                "current_limit_ma": float(s.current_limit_ma[span].max()) if span.any() else None,
                "f_hat_norm_at_start_n": float(s.f_hat_norm[start]),
                "f_hat_norm_peak_n": float(s.f_hat_norm[span].max()) if span.any() else None,
                "f_hat_norm_peak_in_clamp_n": float(s.f_hat_norm[held].max())
                if held.any()
                else None,
                "k_hat_norm_peak_in_clamp": float(s.k_hat_norm[held].max()) if held.any() else None,
                "k_hat_norm_at_start": float(s.k_hat_norm[start]),
                "k_hat_norm_peak": float(s.k_hat_norm[span].max()) if span.any() else None,
                "error_after_release_m": float(err[late].max()) if late.any() else None,
                "recovery_s": recovery,
            }
        )
    return {
        "c_one_fraction_outside": float(np.mean(s.c[outside] >= 1.0)) if outside.any() else None,
        # Fig. 7 asks for |current| <= the limit in every cycle, not only around the clamps
        "max_abs_current_ma": float(np.abs(s.current_ma[run]).max()) if run.any() else None,
        "recovered_error_m": RECOVERED_ERROR_M,
        "recovery_check_s": RECOVERY_CHECK_S,
        "clamps": clamps,
    }


def metrics(s: Series) -> dict[str, Any]:
    """Everything ``metrics.json`` holds (see the module docstring)."""
    dt = np.diff(s.t_s)
    period = float(np.median(dt)) if dt.size else 0.0
    run = s.running if s.running.any() else np.ones_like(s.running)
    err = (s.x_m - s.x_r_m)[run]
    sat_any = s.saturated.any(axis=1) | (np.abs(s.current_ma) >= s.current_limit_ma).any(axis=1)
    c = s.c[run]
    late = late_threshold_s(s.config)  # as the session's deadline monitor counts
    # control samples missing between the first and the last (records the telemetry
    # dropped: the events of the same batches are gone too, so pushes or clamps in a gap
    # may be missing from the figures below)
    missing = int(np.sum(np.maximum(np.rint(dt / period) - 1.0, 0.0))) if period > 0 else 0
    out: dict[str, Any] = {
        "samples": len(s.t_s),
        "running_samples": int(s.running.sum()),
        "duration_s": float(s.t_s[-1] - s.t_s[0]),
        "period_s": period,
        "missing_samples": missing,
        "largest_gap_s": float(dt.max()) if dt.size else 0.0,
        "tracking_rms_m": dict(zip(AXES, _rms(err), strict=True)),
        "tracking_rms_norm_m": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "tracking_rms_norm_after_skip_m": _rms_norm(
            (s.x_m - s.x_r_m)[run & (s.t_s - s.t_s[0] > TRACKING_SKIP_S)]
        ),
        "tracking_skip_s": TRACKING_SKIP_S,
        "demand_tracking_rms_m": dict(zip(AXES, _rms((s.x_m - s.x_d_m)[run]), strict=True)),
        "reference_offset_rms_m": dict(zip(AXES, _rms((s.x_d_m - s.x_r_m)[run]), strict=True)),
        "saturation": {
            "cycles": int(sat_any.sum()),
            "fraction": float(sat_any.mean()),
            "time_s": float(sat_any.sum() * period),
        },
        "c": {
            "min": float(c.min()),
            "mean": float(c.mean()),
            "median": float(np.median(c)),
            "max": float(c.max()),
            "fraction_below_1": float(np.mean(c < 1.0)),
        },
        "late_cycles": {
            "count": int(np.sum(s.lateness_s > late)),
            "threshold_s": late,
            "max_lateness_s": float(s.lateness_s.max()),
            "lateness_p99_s": float(np.percentile(s.lateness_s, 99)),
        },
        "events": [f"{e['t_s']:.3f} {e['kind']} {e['name']}" for e in s.events],
    }
    windup = clamp_metrics(s)
    if windup is not None:
        out["anti_windup"] = windup
    has_truth = s.truth_t_s.size >= 2
    if has_truth:
        hand = np.column_stack([np.interp(s.truth_t_s, s.t_s, s.x_m[:, k]) for k in range(3)])
        f_log = np.column_stack([np.interp(s.truth_t_s, s.t_s, s.f_ext_n[:, k]) for k in range(3)])
        x_r = np.column_stack([np.interp(s.truth_t_s, s.t_s, s.x_r_m[:, k]) for k in range(3)])
        nearest = np.clip(np.searchsorted(s.t_s, s.truth_t_s), 0, len(s.t_s) - 1)
        late_truth = run[nearest] & (s.truth_t_s - s.t_s[0] > TRACKING_SKIP_S)
        out["truth"] = {
            "samples": len(s.truth_t_s),
            # Fig. 4 against the truth: the true hand's |X - X_r| after the skip
            "tracking_rms_norm_after_skip_m": _rms_norm((s.truth_hand_m - x_r)[late_truth]),
            "hand_position_rms_m": dict(zip(AXES, _rms(hand - s.truth_hand_m), strict=True)),
            "f_ext_rms_n": dict(zip(AXES, _rms(f_log - s.truth_f_ext_n), strict=True)),
        }
    configured = _configured_reference(s.config)
    pushes = []
    for fit in fit_pushes(s, use_truth=False):
        entry: dict[str, Any] = {
            "axis": fit.axis,
            "start_s": fit.start_s,
            "end_s": fit.end_s,
            "window_end_s": fit.window_end_s,
            "peak_force_n": fit.peak_force_n,
            "settled_force_n": fit.settled_force_n,
            **_fit_dict(fit.hand),
            "demand": _fit_dict(fit.demand),
        }
        if configured is not None:
            k_cfg, c_cfg, m_cfg = (v[AXES.index(fit.axis)] for v in configured)
            entry["configured"] = {
                "stiffness_n_per_m": k_cfg,
                "damping_n_s_per_m": c_cfg,
                "mass_kg": m_cfg,
            }
            if k_cfg > 0:
                entry["stiffness_relative_error"] = fit.hand.stiffness_n_per_m / k_cfg - 1.0
            if c_cfg > 0:
                entry["damping_relative_error"] = fit.hand.damping_n_s_per_m / c_cfg - 1.0
        pushes.append(entry)
    out["pushes"] = pushes
    out["step_responses"] = step_responses(s)
    if has_truth:
        out["pushes_truth_force"] = [
            {"axis": f.axis, "start_s": f.start_s, "settled_force_n": f.settled_force_n,
             **_fit_dict(f.hand)}
            for f in fit_pushes(s, use_truth=True)
        ]  # fmt: skip
    return out


def _configured_reference(
    config: dict[str, Any] | None,
) -> tuple[list[float], list[float], list[float]] | None:
    try:
        ref = config["controller"]["reference"]  # type: ignore[index]
        return (
            [float(v) for v in ref["stiffness_n_per_m"]],
            [float(v) for v in ref["damping_n_s_per_m"]],
            [float(v) for v in ref["mass_kg"]],
        )
    except (KeyError, TypeError):
        return None


# --------------------------------------------------------------------------- plots


def plot(s: Series, out_dir: Path) -> list[Path]:
    """Write the three figures into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = s.t_s - s.t_s[0]
    tt = s.truth_t_s - s.t_s[0]
    paths = []
    end = float(t[-1])
    phases = [(label, t0 - s.t_s[0], min(t1 - s.t_s[0], end))
              for label, t0, t1 in phase_windows(s.events)]  # fmt: skip

    def shade(axes: Any) -> None:
        for ax in axes:
            for i, (_, t0, t1) in enumerate(phases):
                ax.axvspan(t0, t1, color=f"C{i % 10}", alpha=0.08, lw=0)
        for label, t0, _ in phases:
            axes[0].annotate(label, (t0, 1.0), xycoords=("data", "axes fraction"),
                             fontsize=7, va="bottom")  # fmt: skip

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    for k, ax in enumerate(axes):
        ax.plot(t, s.x_m[:, k] * 1e3, label="X (measured)")
        ax.plot(t, s.x_r_m[:, k] * 1e3, "--", label="X_r (reference model)")
        ax.plot(t, s.x_d_m[:, k] * 1e3, ":", label="X_d (desired)")
        if tt.size:
            ax.plot(tt, s.truth_hand_m[:, k] * 1e3, lw=0.8, alpha=0.6, label="hand (truth)")
        ax.set_ylabel(f"{AXES[k]} [mm]")
        ax.grid(True, alpha=0.3)
    shade(axes)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Hand position: X, X_r, X_d per axis")
    paths.append(_save(fig, out_dir / "tracking.png"))

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    for k, ax in enumerate(axes):
        ax.plot(t, s.f_ext_n[:, k], label="F_ext (sensed, low-passed)")
        if tt.size:
            ax.plot(tt, s.truth_f_ext_n[:, k], "--", label="F_ext (truth)")
        ax.set_ylabel(f"F_{AXES[k]} [N]")
        ax.grid(True, alpha=0.3)
    shade(axes)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("External force F_ext (paper's sign: −the force applied to the hand)")
    paths.append(_save(fig, out_dir / "forces.png"))

    fig, (ax_c, ax_i) = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
    ax_c.plot(t, s.c)
    ax_c.set_ylabel("c")
    ax_c.set_ylim(-0.05, 1.05)
    ax_c.grid(True, alpha=0.3)
    usage = np.max(np.abs(s.current_ma) / np.maximum(s.current_limit_ma, 1e-9), axis=0)
    for j in np.argsort(usage)[::-1][:2]:
        ax_i.plot(t, s.current_ma[:, j], label=f"joint {j} current")
    limit = float(np.max(s.current_limit_ma))
    for sign in (1, -1):
        ax_i.axhline(sign * limit, color="r", ls="--", lw=1)
    ax_i.set_ylabel("current [mA]")
    ax_i.set_xlabel("time [s]")
    ax_i.legend(loc="upper right", fontsize=8)
    ax_i.grid(True, alpha=0.3)
    shade([ax_c, ax_i])
    fig.suptitle(f"Anti-windup factor c and the two largest joint currents (limit ±{limit:.0f} mA)")
    paths.append(_save(fig, out_dir / "saturation.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(path: Path, out_dir: Path, robot: str | None = None) -> tuple[list[Path], Path]:
    """Plots and ``metrics.json`` of the session log ``path`` into ``out_dir``."""
    s = load_series(Path(path), robot)
    pngs = plot(s, out_dir)
    m = metrics(s)
    m["source"] = str(path)
    metrics_path = out_dir / "metrics.json"
    metrics_path.write_text(json.dumps(m, indent=2) + "\n")
    return pngs, metrics_path


__all__ = [
    "PushFit",
    "SecondOrderFit",
    "Series",
    "find_pushes",
    "fit_second_order",
    "load_series",
    "metrics",
    "phase_windows",
    "report",
    "second_order_step",
    "step_responses",
]
