"""The PNGs of ``berthil calibrate`` and ``berthil identify``: measured against predicted
torque per joint, and the residuals.

matplotlib (Agg backend, no display) is imported when a plot is drawn, so the rest of
:mod:`berthil.calibration` stays numpy and the arm model only.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from berthil.calibration.bridge import BridgeFit
    from berthil.calibration.identify import IdentificationRun

#: Small files: the PNGs are committed under docs/ and shown in the README. (Fixed
#: margins instead of ``tight_layout``, which costs about a second per figure.)
_DPI = 80


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_bridge_fit(
    fit: BridgeFit, joint_names: Sequence[str], path: Path, *, title: str = ""
) -> Path:
    """Per joint: measured torque ``(c − o)/s`` against the model torque at every reading
    (colour: the weight hung), and the residuals ``c − o − s·τ_model`` [counts].

    Returns:
        ``path`` (written, parent folders created).
    """
    plt = _pyplot()
    n = len(joint_names)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 5.6), squeeze=False)
    masses = np.unique(fit.payload_mass_kg)
    cmap = plt.get_cmap("viridis")
    for i, name in enumerate(joint_names):
        top, bottom = axes[0][i], axes[1][i]
        pred = fit.predicted_torque_n_m[:, i]
        meas = fit.measured_torque_n_m[:, i]
        lo, hi = float(min(pred.min(), meas.min())), float(max(pred.max(), meas.max()))
        top.plot([lo, hi], [lo, hi], color="0.6", lw=0.8, zorder=0)
        for k, m in enumerate(masses):
            sel = fit.payload_mass_kg == m
            colour = cmap(k / max(len(masses) - 1, 1))
            top.scatter(pred[sel], meas[sel], s=14, color=colour, label=f"{m:g} kg")
            bottom.scatter(pred[sel], fit.residual_counts[sel, i], s=14, color=colour)
        bottom.axhline(0.0, color="0.6", lw=0.8, zorder=0)
        top.set_title(name, fontsize=9)
        top.set_xlabel("model torque [N·m]", fontsize=8)
        bottom.set_xlabel("model torque [N·m]", fontsize=8)
        if i == 0:
            top.set_ylabel("measured (c − o)/s [N·m]", fontsize=8)
            bottom.set_ylabel("residual [counts]", fontsize=8)
            top.legend(fontsize=7, loc="upper left")
        for ax in (top, bottom):
            ax.tick_params(labelsize=7)
    fig.suptitle(title or "bridge calibration: measured vs model torque, residuals", fontsize=10)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.09, top=0.9, wspace=0.3, hspace=0.35)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def plot_identification(
    run: IdentificationRun, joint_names: Sequence[str], path: Path, *, title: str = ""
) -> Path:
    """Per joint: the measured torque along the excitation trajectory and ``φ·W(q)``
    (the held-out validation poses marked), the residuals; last row: RLS convergence.

    Returns:
        ``path`` (written, parent folders created).
    """
    plt = _pyplot()
    n = len(joint_names)
    fig, axes = plt.subplots(3, n, figsize=(3.2 * n, 7.6), squeeze=False)
    pred = run.fit_predicted_torque_n_m
    meas = run.samples_torque_n_m
    k = np.arange(meas.shape[0])
    val = run.validation
    for i, name in enumerate(joint_names):
        top, mid = axes[0][i], axes[1][i]
        top.plot(k, meas[:, i], color="tab:blue", lw=0.9, label="measured")
        top.plot(k, pred[:, i], color="tab:orange", lw=0.9, ls="--", label="φ·W(q)")
        top.set_title(name, fontsize=9)
        top.set_xlabel("sample", fontsize=8)
        mid.plot(k, meas[:, i] - pred[:, i], color="tab:blue", lw=0.6, label="fit samples")
        err = val.measured_torque_n_m[:, i] - val.predicted_torque_n_m[:, i]
        xv = np.linspace(0, max(k[-1], 1), err.shape[0]) if err.size else err
        mid.scatter(xv, err, color="tab:red", s=14, zorder=3, label="held-out poses")
        mid.axhline(0.0, color="0.6", lw=0.8, zorder=0)
        mid.set_xlabel("sample (held-out: spread evenly)", fontsize=8)
        if i == 0:
            top.set_ylabel("torque [N·m]", fontsize=8)
            mid.set_ylabel("measured − φ·W [N·m]", fontsize=8)
            top.legend(fontsize=7, loc="best")
            mid.legend(fontsize=7, loc="best")
        for ax in (top, mid):
            ax.tick_params(labelsize=7)
    conv = axes[2][0]
    conv.semilogy(k, np.maximum(run.rls_parameter_change, 1e-16), color="tab:green", lw=0.8)
    conv.set_title("RLS: ‖Δφ‖ per update", fontsize=9)
    conv.set_xlabel("sample", fontsize=8)
    res = axes[2][1] if n > 1 else conv
    rms = np.sqrt(np.mean(run.rls_residual_n_m**2, axis=1))
    res.semilogy(k, np.maximum(rms, 1e-16), color="tab:purple", lw=0.6)
    res.set_title("RLS: a-priori residual RMS [N·m]", fontsize=9)
    res.set_xlabel("sample", fontsize=8)
    for ax in axes[2][2:]:
        ax.axis("off")
    if n > 2:
        axes[2][2].text(
            0.0,
            0.9,
            "\n".join(
                [
                    f"W: {run.regressor.name}, {run.regressor.n_terms} terms",
                    f"rank {run.conditioning.rank}, condition"
                    f" {run.conditioning.condition_number:.1f}",
                    "held-out RMS [% of max |G|]: "
                    + ", ".join(f"{100 * x:.2f}" for x in val.relative_rms),
                ]
            ),
            fontsize=8,
            va="top",
            transform=axes[2][2].transAxes,
        )
    for ax in (conv, res):
        ax.tick_params(labelsize=7)
    fig.suptitle(title or "φ identification: measured vs φ·W(q), residuals", fontsize=10)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.07, top=0.93, wspace=0.35, hspace=0.5)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path
