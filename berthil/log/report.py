"""``berthil report SESSION.mcap``: the paper's Figs. 4–7 from a session log, and metrics.

Plots (PNG):

* ``tracking.png`` — X, X_r and X_d per axis (Fig. 4 / Fig. 5 upper rows);
* ``forces.png`` — the sensed F_ext per axis, and the true F_ext where the log has it;
* ``saturation.png`` — the anti-windup factor c and the two joint currents that came
  closest to their limits, against ±limit (Figs. 6–7).

Metrics (``metrics.json``): tracking RMS of X − X_r per axis; against the truth (where
logged) the RMS of the hand position and of F_ext; per push the apparent stiffness,
damping and mass from a fit of the second-order response
``M ẍ + C ẋ + K (X − X_d) = F_ext`` (the reference model of eq. (8)); time in
saturation; statistics of c; late cycles.

The fit integrates the model twice from the start of each push window (no numerical
derivatives of a noisy signal)::

    M (x − x0 − v0 t) + C (∫x − x0 t) + K ∬x = ∬F

which is linear in (M, C, K, M·v0), solved by least squares over the window from the
push's start to the next push (the release is part of the response).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from berthil.log.read import iter_messages
from berthil.log.recover import LogError

FloatArray = npt.NDArray[np.float64]
AXES = "xyz"
PUSH_THRESHOLD_FRACTION = 0.2
"""A push is where |F| on an axis exceeds this fraction of the log's largest |F| ..."""
PUSH_THRESHOLD_MIN_N = 0.5
"""... and at least this force [N]."""
MIN_PUSH_S = 0.2
"""Shorter force episodes are not fitted [s]."""


@dataclass(frozen=True, slots=True)
class Series:
    """The control and truth signals of a log, as arrays over samples."""

    t_s: FloatArray
    x_m: FloatArray
    x_r_m: FloatArray
    x_d_m: FloatArray
    f_ext_n: FloatArray
    c: FloatArray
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
    for channel, message in iter_messages(path):
        topic = channel.topic
        if robot is not None and not topic.startswith(f"berthil/{robot}/"):
            continue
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
        x_m=arr(control, "x_m"),
        x_r_m=arr(control, "x_r_m"),
        x_d_m=arr(control, "x_d_m"),
        f_ext_n=arr(control, "f_ext_n"),
        c=arr(control, "c"),
        current_ma=arr(control, "current_ma"),
        current_limit_ma=arr(control, "current_limit_ma"),
        saturated=np.asarray([r["saturated"] for r in control], dtype=bool),
        lateness_s=arr(control, "lateness_s"),
        truth_t_s=arr(truth, "t_s"),
        truth_hand_m=arr(truth, "hand_position_m", 3),
        truth_f_ext_n=arr(truth, "external_force_n", 3),
        config=_config_attachment(path),
        events=events,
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
class PushFit:
    axis: str
    start_s: float
    end_s: float
    window_end_s: float
    peak_force_n: float
    stiffness_n_per_m: float
    damping_n_s_per_m: float
    mass_kg: float
    r_squared: float


def _cumtrapz(y: FloatArray, t: FloatArray) -> FloatArray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def fit_second_order(
    t_s: FloatArray, x: FloatArray, f: FloatArray
) -> tuple[float, float, float, float]:
    """Fit ``M ẍ + C ẋ + K x = f`` over one window; returns (K, C, M, R²).

    Args:
        t_s: times [s], shape (k,), increasing.
        x: displacement from the equilibrium (X − X_d) [m], shape (k,).
        f: force along the same axis [N], shape (k,).
    """
    t = t_s - t_s[0]
    x0 = x[0]
    ix = _cumtrapz(x, t)
    iix = _cumtrapz(ix, t)
    iif = _cumtrapz(_cumtrapz(f, t), t)
    a = np.column_stack([x - x0, ix - x0 * t, iix, -t])
    sol, *_ = np.linalg.lstsq(a, iif, rcond=None)
    m, c, k = (float(v) for v in sol[:3])
    resid = iif - a @ sol
    ss = float(np.sum((iif - iif.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss if ss > 0 else 0.0
    return k, c, m, r2


def find_pushes(t_s: FloatArray, f_n: FloatArray) -> list[tuple[int, int, int]]:
    """Force episodes: ``(axis, first index, last index)``, in time order."""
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


def fit_pushes(s: Series, use_truth_force: bool) -> list[PushFit]:
    """Fit every push of the log (force from the truth where asked and logged)."""
    if use_truth_force and s.truth_t_s.size >= 2:
        force = np.column_stack(
            [np.interp(s.t_s, s.truth_t_s, s.truth_f_ext_n[:, k]) for k in range(3)]
        )
    else:
        force = s.f_ext_n
    pushes = find_pushes(s.t_s, force)
    fits = []
    for i, (axis, start, end) in enumerate(pushes):
        # from a little before the push (at rest) to the next push or the end of the log
        first = max(0, start - 1)
        stop = pushes[i + 1][1] - 1 if i + 1 < len(pushes) else len(s.t_s) - 1
        sl = slice(first, stop + 1)
        x = s.x_m[sl, axis] - s.x_d_m[sl, axis]
        k, c, m, r2 = fit_second_order(s.t_s[sl], x, force[sl, axis])
        fits.append(
            PushFit(
                axis=AXES[axis],
                start_s=float(s.t_s[start]),
                end_s=float(s.t_s[end]),
                window_end_s=float(s.t_s[stop]),
                peak_force_n=float(
                    force[start : end + 1, axis][np.argmax(np.abs(force[start : end + 1, axis]))]
                ),
                stiffness_n_per_m=k,
                damping_n_s_per_m=c,
                mass_kg=m,
                r_squared=r2,
            )
        )
    return fits


# --------------------------------------------------------------------------- metrics


def _rms(a: FloatArray) -> list[float]:
    return [float(v) for v in np.sqrt(np.mean(a**2, axis=0))] if a.size else []


def metrics(s: Series) -> dict[str, Any]:
    """Everything ``metrics.json`` holds (see the module docstring)."""
    dt = np.diff(s.t_s)
    period = float(np.median(dt)) if dt.size else 0.0
    err = s.x_m - s.x_r_m
    sat_any = s.saturated.any(axis=1) | (np.abs(s.current_ma) >= s.current_limit_ma).any(axis=1)
    out: dict[str, Any] = {
        "samples": len(s.t_s),
        "duration_s": float(s.t_s[-1] - s.t_s[0]),
        "period_s": period,
        "tracking_rms_m": dict(zip(AXES, _rms(err), strict=True)),
        "tracking_rms_norm_m": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "reference_offset_rms_m": dict(zip(AXES, _rms(s.x_r_m - s.x_d_m), strict=True)),
        "saturation": {
            "cycles": int(sat_any.sum()),
            "fraction": float(sat_any.mean()),
            "time_s": float(sat_any.sum() * period),
        },
        "c": {
            "min": float(s.c.min()),
            "mean": float(s.c.mean()),
            "median": float(np.median(s.c)),
            "max": float(s.c.max()),
            "fraction_below_1": float(np.mean(s.c < 1.0)),
        },
        "late_cycles": {
            "count": int(np.sum(s.lateness_s > 0.0)),
            "max_lateness_s": float(s.lateness_s.max()),
        },
        "events": [f"{e['t_s']:.3f} {e['kind']} {e['name']}" for e in s.events],
    }
    has_truth = s.truth_t_s.size >= 2
    if has_truth:
        hand = np.column_stack([np.interp(s.truth_t_s, s.t_s, s.x_m[:, k]) for k in range(3)])
        f_log = np.column_stack([np.interp(s.truth_t_s, s.t_s, s.f_ext_n[:, k]) for k in range(3)])
        out["truth"] = {
            "samples": len(s.truth_t_s),
            "hand_position_rms_m": dict(zip(AXES, _rms(hand - s.truth_hand_m), strict=True)),
            "f_ext_rms_n": dict(zip(AXES, _rms(f_log - s.truth_f_ext_n), strict=True)),
        }
    configured = _configured_reference(s.config)
    pushes = []
    for fit in fit_pushes(s, use_truth_force=False):
        entry: dict[str, Any] = {
            "axis": fit.axis,
            "start_s": fit.start_s,
            "end_s": fit.end_s,
            "window_end_s": fit.window_end_s,
            "peak_force_n": fit.peak_force_n,
            "stiffness_n_per_m": fit.stiffness_n_per_m,
            "damping_n_s_per_m": fit.damping_n_s_per_m,
            "mass_kg": fit.mass_kg,
            "r_squared": fit.r_squared,
        }
        if configured is not None:
            k_cfg, c_cfg, m_cfg = (v[AXES.index(fit.axis)] for v in configured)
            entry["configured"] = {
                "stiffness_n_per_m": k_cfg,
                "damping_n_s_per_m": c_cfg,
                "mass_kg": m_cfg,
            }
            if k_cfg > 0:
                entry["stiffness_relative_error"] = fit.stiffness_n_per_m / k_cfg - 1.0
            if c_cfg > 0:
                entry["damping_relative_error"] = fit.damping_n_s_per_m / c_cfg - 1.0
        pushes.append(entry)
    out["pushes"] = pushes
    if has_truth:
        out["pushes_truth_force"] = [
            {
                "axis": f.axis,
                "start_s": f.start_s,
                "stiffness_n_per_m": f.stiffness_n_per_m,
                "damping_n_s_per_m": f.damping_n_s_per_m,
                "mass_kg": f.mass_kg,
            }
            for f in fit_pushes(s, use_truth_force=True)
        ]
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

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    for k, ax in enumerate(axes):
        ax.plot(t, s.x_m[:, k] * 1e3, label="X (measured)")
        ax.plot(t, s.x_r_m[:, k] * 1e3, "--", label="X_r (reference model)")
        ax.plot(t, s.x_d_m[:, k] * 1e3, ":", label="X_d (desired)")
        if tt.size:
            ax.plot(tt, s.truth_hand_m[:, k] * 1e3, lw=0.8, alpha=0.6, label="hand (truth)")
        ax.set_ylabel(f"{AXES[k]} [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Hand position: X, X_r, X_d per axis")
    paths.append(_save(fig, out_dir / "tracking.png"))

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    for k, ax in enumerate(axes):
        ax.plot(t, s.f_ext_n[:, k], label="F_ext (sensed)")
        if tt.size:
            ax.plot(tt, s.truth_f_ext_n[:, k], "--", label="F_ext (truth)")
        ax.set_ylabel(f"F_{AXES[k]} [N]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("External force (applied by the environment)")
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
    "Series",
    "find_pushes",
    "fit_second_order",
    "load_series",
    "metrics",
    "report",
]
