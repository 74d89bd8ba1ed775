"""Where W(q) comes from: two independent numerical routes, and the cost of a smaller W.

Offline analysis (numpy.linalg is fine here), used by the tests that check
:mod:`berthil.calibration.regressor` and by ``tools/study_gravity_regressor.py``:

* :func:`gravity_products` — the distinct sin/cos products of the model's gravity torque,
  found by a least-squares fit of each ``G_i(q)`` on all 81 products ``Π_j {1, s_j, c_j}``
  (a gravity torque of a revolute chain is multilinear in the ``(sin q_j, cos q_j)``).
* :func:`base_gravity_regressor` — pinocchio's joint-torque regressor at zero velocity and
  acceleration, restricted to chosen inertial parameters and reduced to base parameters
  by its SVD rank; it reports the base rank, the dimension of the space its entries span
  and the products they use.
* :func:`span_rank` — whether one set of functions lies in the span of another.
* :func:`best_subset` — the best k-term W drawn from a basis's terms, with its error.

Poses are drawn uniformly from a box (by default the joint limits) with a seeded
generator, so every result is reproducible.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from berthil.calibration.regressor import (
    GravityRegressor,
    Monomial,
    all_monomials,
    monomial_values,
)
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]

#: Relative singular-value threshold for numerical ranks.
RANK_RTOL = 1e-10
#: A product belongs to a function when its least-squares coefficient exceeds this.
COEFFICIENT_TOL = 1e-9


def random_poses(model: ArmModel, n: int, seed: int, *, within_limits: bool = True) -> FloatArray:
    """``n`` poses [rad], shape (n, 4): uniform in the joint limits (or in ±π)."""
    rng = np.random.default_rng(seed)
    if within_limits:
        return rng.uniform(model.lower_limits_rad, model.upper_limits_rad, size=(n, model.nq))
    return rng.uniform(-np.pi, np.pi, size=(n, model.nq))


def numerical_rank(a: FloatArray, rtol: float = RANK_RTOL) -> int:
    """Number of singular values above ``rtol`` × the largest."""
    s = np.linalg.svd(a, compute_uv=False)
    return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0.0 else 0


def _products_of(values: FloatArray, basis: FloatArray, monos: Sequence[Monomial]) -> set[Monomial]:
    coef, *_ = np.linalg.lstsq(basis, values, rcond=None)
    coef = coef.reshape(len(monos), -1)
    return {monos[k] for k in range(len(monos)) if np.max(np.abs(coef[k])) > COEFFICIENT_TOL}


def gravity_products(model: ArmModel, n_poses: int = 300, seed: int = 0) -> set[Monomial]:
    """The distinct products used by the model's gravity torque G(q) (all joints).

    Fits each G_i on the 81 products at ``n_poses`` poses in ±π (where they are
    linearly independent) and keeps the products with a non-zero coefficient.
    """
    q = random_poses(model, n_poses, seed, within_limits=False)
    monos = all_monomials()
    basis = monomial_values(q, monos)
    g = np.stack([model.gravity(x) for x in q])
    return _products_of(g, basis, monos)


@dataclass(frozen=True, slots=True)
class BaseRegressorReport:
    """pinocchio's gravity regressor reduced to base parameters.

    Attributes:
        n_parameters: inertial parameters kept (columns of the regressor used).
        base_rank: number of base parameters (rank of the stacked regressor).
        function_dimension: dimension of the space of functions of q spanned by all
            entries of the base regressor (the smallest exact W without constant).
        products: the distinct products those entries use.
        base_functions: the base regressor at ``poses``, shape (n, 4 · base_rank):
            column ``4·k + i`` is entry (joint i, base parameter k).
        poses: the poses [rad], shape (n, 4).
    """

    n_parameters: int
    base_rank: int
    function_dimension: int
    products: frozenset[Monomial]
    base_functions: FloatArray
    poses: FloatArray


def base_gravity_regressor(
    model: ArmModel,
    parameters: Literal["model", "all"] = "model",
    n_poses: int = 300,
    seed: int = 1,
) -> BaseRegressorReport:
    """Reduce ``Y(q)`` (``ArmModel.gravity_regressor``) to base parameters.

    Args:
        model: the arm model.
        parameters: ``"model"`` keeps the inertial parameters the model has non-zero
            among masses and first moments (the model's sparsity pattern: any values,
            centres of mass where the model puts them); ``"all"`` keeps all 40.
        n_poses: poses (in ±π) the regressor is stacked over.
        seed: pose generator seed.
    """
    q = random_poses(model, n_poses, seed, within_limits=False)
    theta = model.inertial_parameters
    if parameters == "model":
        first_moments = np.zeros(theta.shape[0], dtype=bool)
        for body in range(model.nq):
            first_moments[10 * body : 10 * body + 4] = True
        cols = np.flatnonzero(first_moments & (np.abs(theta) > 0.0))
    else:
        cols = np.arange(theta.shape[0])
    y = np.stack([model.gravity_regressor(x)[:, cols] for x in q])  # (n, 4, k)
    _, s, vt = np.linalg.svd(y.reshape(-1, cols.size), full_matrices=False)
    rank = int(np.sum(s > RANK_RTOL * s[0]))
    base = y @ vt[:rank].T  # (n, 4, rank): the base regressor
    functions = base.transpose(0, 2, 1).reshape(q.shape[0], -1)
    monos = all_monomials()
    products = _products_of(functions, monomial_values(q, monos), monos)
    return BaseRegressorReport(
        n_parameters=int(cols.size),
        base_rank=rank,
        function_dimension=numerical_rank(functions),
        products=frozenset(products),
        base_functions=functions,
        poses=q,
    )


def span_rank(a: FloatArray, b: FloatArray) -> tuple[int, int, int]:
    """Ranks of the function sets sampled as columns of ``a`` and ``b`` and of both.

    ``rank(a) == rank([a, b])`` means every function of ``b`` lies in the span of ``a``.
    Both arrays have one row per pose.
    """
    return numerical_rank(a), numerical_rank(b), numerical_rank(np.hstack([a, b]))


@dataclass(frozen=True, slots=True)
class SubsetFit:
    """A W of fewer terms fitted to the model's gravity torque.

    Attributes:
        term_names: the terms kept.
        relative_rms: per joint, RMS error / largest |G_i| over the poses, shape (4,).
        largest_gravity_n_m: per joint, the largest |G_i| over the poses [N·m], (4,).
    """

    term_names: tuple[str, ...]
    relative_rms: FloatArray
    largest_gravity_n_m: FloatArray

    @property
    def worst(self) -> float:
        """The worst joint's relative RMS error."""
        return float(np.max(self.relative_rms))


def fit_error(model: ArmModel, w: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares fit of G on the columns of ``w`` (rows = poses ``q``).

    Returns the per-joint relative RMS error (RMS / largest |G_i|) and the largest |G_i|.
    """
    g = np.stack([model.gravity(x) for x in q])
    phi_t, *_ = np.linalg.lstsq(w, g, rcond=None)
    rms = np.sqrt(np.mean((w @ phi_t - g) ** 2, axis=0))
    gmax = np.max(np.abs(g), axis=0)
    return rms / gmax, gmax


def best_subset(
    model: ArmModel, regressor: GravityRegressor, size: int, n_poses: int = 600, seed: int = 2
) -> SubsetFit:
    """The ``size`` terms of ``regressor`` (constant included as a candidate) that fit the
    model's G best, by the worst joint's relative RMS error, at poses in the limits."""
    q = random_poses(model, n_poses, seed)
    w = regressor.evaluate_many(q)
    g = np.stack([model.gravity(x) for x in q])
    gmax = np.max(np.abs(g), axis=0)
    best: SubsetFit | None = None
    for subset in itertools.combinations(range(regressor.n_terms), size):
        ws = w[:, subset]
        phi_t, *_ = np.linalg.lstsq(ws, g, rcond=None)
        rel = np.sqrt(np.mean((ws @ phi_t - g) ** 2, axis=0)) / gmax
        if best is None or float(np.max(rel)) < best.worst:
            names = tuple(regressor.term_names[k] for k in subset)
            best = SubsetFit(term_names=names, relative_rms=rel, largest_gravity_n_m=gmax)
    if best is None:
        raise ValueError(f"size must be between 1 and {regressor.n_terms}, got {size}")
    return best
