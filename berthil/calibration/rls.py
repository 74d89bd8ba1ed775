"""Least squares for φ of eq. (19), ``T_G = φ · W(q)``: recursive (RLS) and batch.

All four joints share the regressor W (shape (p,)), so one covariance ``P`` (p × p)
serves every row of φ (4 × p): the multi-output RLS update for a sample ``(w, y)``,
``y = T_meas`` (4,), with forgetting factor ``λ ∈ (0, 1]`` is::

    e = y − φ w                    (a-priori residual, (4,))
    k = P w / (λ + wᵀ P w)         (gain, (p,))
    φ ← φ + e kᵀ
    P ← (P − k wᵀ P) / λ

which minimises ``Σ_t λ^(N−t) ‖y_t − φ w_t‖²`` (+ the prior ``‖φ − φ₀‖²_{P₀⁻¹}``), the
paper's ``Σ_i ‖T_Gi − T̂_Gi‖²`` for λ = 1 (section IV.A). With λ = 1 and a large
``P₀`` it converges to the batch solution :func:`batch_least_squares`, the reference
the tests hold it to.

Each update returns its convergence measures: the a-priori residual and the size of
the parameter change. :func:`regressor_conditioning` gives the rank and condition
number of a stacked regressor (``numpy.linalg.svd``; offline, not per cycle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import CalibrationError, RankDeficientError

FloatArray = npt.NDArray[np.float64]

#: Relative singular-value threshold of the numerical rank.
RANK_RTOL = 1e-9


class RlsStep(NamedTuple):
    """Convergence measures of one RLS update.

    Attributes:
        residual_n_m: a-priori residual ``y − φ_old w`` [N·m], shape (m,).
        parameter_change: Frobenius norm of ``φ_new − φ_old`` [N·m].
        n_updates: updates so far (this one included).
    """

    residual_n_m: FloatArray
    parameter_change: float
    n_updates: int


class RecursiveLeastSquares:
    """Multi-output recursive least squares with one shared covariance.

    Args:
        n_terms: p, the length of the regressor w.
        n_outputs: m, the length of y (4 joints).
        forgetting_factor: λ in (0, 1]; 1 = no forgetting (the identification of an
            initial test period, after which φ stays constant, as in the paper).
        initial_covariance: P₀ = this × I (large: little trust in φ₀).
        initial_parameters: φ₀, shape (m, p); default zeros.
    """

    def __init__(
        self,
        n_terms: int,
        n_outputs: int,
        *,
        forgetting_factor: float = 1.0,
        initial_covariance: float = 1e6,
        initial_parameters: npt.ArrayLike | None = None,
    ) -> None:
        if n_terms < 1 or n_outputs < 1:
            raise CalibrationError(f"need n_terms, n_outputs >= 1, got {n_terms}, {n_outputs}")
        if not 0.0 < forgetting_factor <= 1.0:
            raise CalibrationError(f"forgetting factor must be in (0, 1], got {forgetting_factor}")
        if not (initial_covariance > 0.0 and math.isfinite(initial_covariance)):
            raise CalibrationError(f"initial covariance must be > 0, got {initial_covariance}")
        self.n_terms = n_terms
        self.n_outputs = n_outputs
        self.forgetting_factor = float(forgetting_factor)
        self._p = np.eye(n_terms) * float(initial_covariance)
        if initial_parameters is None:
            self._phi = np.zeros((n_outputs, n_terms))
        else:
            phi0 = np.array(initial_parameters, dtype=np.float64)
            if phi0.shape != (n_outputs, n_terms):
                raise CalibrationError(
                    f"initial parameters must have shape {(n_outputs, n_terms)}, got {phi0.shape}"
                )
            self._phi = phi0
        self._n = 0

    @property
    def parameters(self) -> FloatArray:
        """φ, shape (m, p) (a copy)."""
        return np.array(self._phi)

    @property
    def covariance(self) -> FloatArray:
        """P, shape (p, p) (a copy); ``σ² · P`` is the parameter covariance of each row."""
        return np.array(self._p)

    @property
    def n_updates(self) -> int:
        """Samples taken so far."""
        return self._n

    def update(self, w: npt.ArrayLike, y: npt.ArrayLike) -> RlsStep:
        """Take one sample: regressor ``w`` (p,), measurement ``y`` (m,) [N·m].

        Raises:
            CalibrationError: shapes are wrong or values are not finite.
        """
        wa = np.asarray(w, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        if wa.shape != (self.n_terms,) or ya.shape != (self.n_outputs,):
            raise CalibrationError(
                f"w must have shape ({self.n_terms},) and y ({self.n_outputs},), "
                f"got {wa.shape} and {ya.shape}"
            )
        if not (np.all(np.isfinite(wa)) and np.all(np.isfinite(ya))):
            raise CalibrationError("RLS sample is not finite")
        lam = self.forgetting_factor
        pw = self._p @ wa
        gain = pw / (lam + float(wa @ pw))
        residual = ya - self._phi @ wa
        delta = np.outer(residual, gain)
        self._phi += delta
        p = (self._p - np.outer(gain, pw)) / lam
        self._p = 0.5 * (p + p.T)  # keep P symmetric against round-off
        self._n += 1
        return RlsStep(
            residual_n_m=residual,
            parameter_change=float(np.sqrt(np.sum(delta * delta))),
            n_updates=self._n,
        )


@dataclass(frozen=True, slots=True)
class Conditioning:
    """Rank and condition of a stacked regressor (rows = samples, columns = terms).

    Attributes:
        rank: numerical rank (singular values above ``RANK_RTOL`` × the largest).
        condition_number: largest / smallest singular value (inf if rank-deficient).
        singular_values: descending, shape (p,).
    """

    rank: int
    condition_number: float
    singular_values: FloatArray

    @property
    def full_rank(self) -> bool:
        """Every column of the regressor is excited."""
        return bool(self.rank == self.singular_values.shape[0])


def regressor_conditioning(w_stack: npt.ArrayLike) -> Conditioning:
    """Rank and condition number of the stacked regressor ``w_stack`` (n, p)."""
    w = np.asarray(w_stack, dtype=np.float64)
    if w.ndim != 2 or w.shape[0] == 0:
        raise CalibrationError(f"stacked regressor must have shape (n >= 1, p), got {w.shape}")
    s = np.asarray(np.linalg.svd(w, compute_uv=False), dtype=np.float64)
    if s.shape[0] < w.shape[1]:
        s = np.concatenate([s, np.zeros(w.shape[1] - s.shape[0])])
    rank = int(np.sum(s > RANK_RTOL * s[0])) if s[0] > 0.0 else 0
    cond = float(s[0] / s[-1]) if s[-1] > RANK_RTOL * s[0] else math.inf
    return Conditioning(rank=rank, condition_number=cond, singular_values=s)


@dataclass(frozen=True, slots=True)
class BatchFit:
    """Ordinary least squares of ``Y ≈ W φᵀ``.

    Attributes:
        parameters: φ, shape (m, p).
        standard_errors: per entry of φ, shape (m, p) (residual variance × diag((WᵀW)⁻¹)).
        residual_rms_n_m: per output, RMS of the residuals [N·m], shape (m,).
        conditioning: of the stacked regressor.
    """

    parameters: FloatArray
    standard_errors: FloatArray
    residual_rms_n_m: FloatArray
    conditioning: Conditioning


def batch_least_squares(w_stack: npt.ArrayLike, y_stack: npt.ArrayLike) -> BatchFit:
    """φ minimising ``Σ_k ‖y_k − φ w_k‖²`` over all samples at once.

    Args:
        w_stack: regressors, shape (n, p).
        y_stack: measurements [N·m], shape (n, m).

    Raises:
        RankDeficientError: the stacked regressor lacks full column rank (a term of W
            was never excited); nothing is fitted.
    """
    w = np.asarray(w_stack, dtype=np.float64)
    y = np.asarray(y_stack, dtype=np.float64)
    if y.ndim != 2 or y.shape[0] != w.shape[0]:
        raise CalibrationError(f"y_stack must have shape ({w.shape[0]}, m), got {y.shape}")
    cond = regressor_conditioning(w)
    if not cond.full_rank:
        raise RankDeficientError(
            f"stacked regressor has rank {cond.rank} < {w.shape[1]} terms: the excitation "
            "does not determine every term of W",
            rank=cond.rank,
            n_terms=w.shape[1],
        )
    phi_t, *_ = np.linalg.lstsq(w, y, rcond=None)
    res = y - w @ phi_t
    n, p = w.shape
    dof = max(n - p, 1)
    sigma2 = np.sum(res * res, axis=0) / dof  # (m,)
    diag = np.diag(np.linalg.inv(w.T @ w))  # (p,)
    se = np.sqrt(np.outer(sigma2, diag))
    return BatchFit(
        parameters=phi_t.T,
        standard_errors=se,
        residual_rms_n_m=np.sqrt(np.mean(res * res, axis=0)),
        conditioning=cond,
    )
