"""RLS for φ of eq. (19) against the batch reference; forgetting; rank and condition."""

from __future__ import annotations

import numpy as np
import pytest

from berthil.calibration import (
    AXIAL,
    CalibrationError,
    RankDeficientError,
    RecursiveLeastSquares,
    batch_least_squares,
    regressor_conditioning,
)
from berthil.calibration.derivation import random_poses
from berthil.model import ArmModel

NOISE_N_M = 0.003


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


def _samples(arm: ArmModel, n: int, seed: int, offset_n_m: float = 0.05) -> tuple:
    q = random_poses(arm, n, seed)
    w = AXIAL.evaluate_many(q)
    rng = np.random.default_rng(seed)
    y = np.stack([arm.gravity(x) for x in q]) + offset_n_m + NOISE_N_M * rng.standard_normal((n, 4))
    return w, y


def test_rls_converges_to_the_batch_solution(arm: ArmModel) -> None:
    w, y = _samples(arm, 400, seed=1)
    rls = RecursiveLeastSquares(AXIAL.n_terms, 4, initial_covariance=1e8)
    changes = []
    for wk, yk in zip(w, y, strict=True):
        step = rls.update(wk, yk)
        changes.append(step.parameter_change)
    batch = batch_least_squares(w, y)
    assert rls.n_updates == 400
    assert np.allclose(rls.parameters, batch.parameters, atol=1e-6)
    # convergence: the parameter changes die out, the a-priori residual reaches the noise
    assert np.mean(changes[-50:]) < 1e-2 * np.mean(changes[:20])
    assert np.sqrt(np.mean(step.residual_n_m**2)) < 5 * NOISE_N_M
    # the identified constant is the offset, the rest is the model's φ
    assert np.allclose(batch.parameters[:, -1], 0.05, atol=2e-3)
    assert np.all(np.abs(batch.parameters - rls.parameters) < 5 * batch.standard_errors + 1e-9)
    assert np.all(batch.residual_rms_n_m < 1.5 * NOISE_N_M)
    assert batch.conditioning.full_rank and batch.conditioning.condition_number < 20.0


def test_forgetting_factor_tracks_a_change_no_forgetting_averages_it(arm: ArmModel) -> None:
    w1, y1 = _samples(arm, 300, seed=2, offset_n_m=0.0)
    w2, y2 = _samples(arm, 300, seed=3, offset_n_m=0.3)  # a bridge offset drifts by 0.3 N·m
    forget = RecursiveLeastSquares(AXIAL.n_terms, 4, forgetting_factor=0.97)
    keep = RecursiveLeastSquares(AXIAL.n_terms, 4, forgetting_factor=1.0)
    for wk, yk in zip(np.vstack([w1, w2]), np.vstack([y1, y2]), strict=True):
        forget.update(wk, yk)
        keep.update(wk, yk)
    assert np.allclose(forget.parameters[:, -1], 0.3, atol=0.01)
    assert np.all(np.abs(keep.parameters[:, -1] - 0.15) < 0.05)


def test_rank_deficient_excitation_is_refused(arm: ArmModel) -> None:
    q = np.tile(arm.neutral_pose_rad, (50, 1))
    w = AXIAL.evaluate_many(q)
    y = np.stack([arm.gravity(x) for x in q])
    cond = regressor_conditioning(w)
    assert cond.rank == 1 and not cond.full_rank and cond.condition_number == np.inf
    with pytest.raises(RankDeficientError) as info:
        batch_least_squares(w, y)
    assert (info.value.rank, info.value.n_terms) == (1, AXIAL.n_terms)


def test_conditioning_of_a_known_matrix() -> None:
    cond = regressor_conditioning(np.diag([4.0, 2.0, 0.5]))
    assert cond.rank == 3 and cond.condition_number == pytest.approx(8.0)
    assert np.allclose(cond.singular_values, [4.0, 2.0, 0.5])
    short = regressor_conditioning(np.ones((1, 3)))  # fewer rows than columns
    assert short.rank == 1 and short.singular_values.shape == (3,)


def test_bad_rls_input_is_refused() -> None:
    with pytest.raises(CalibrationError, match="forgetting factor"):
        RecursiveLeastSquares(3, 2, forgetting_factor=1.5)
    with pytest.raises(CalibrationError, match="initial covariance"):
        RecursiveLeastSquares(3, 2, initial_covariance=0.0)
    with pytest.raises(CalibrationError, match="initial parameters"):
        RecursiveLeastSquares(3, 2, initial_parameters=np.zeros((3, 2)))
    rls = RecursiveLeastSquares(3, 2)
    with pytest.raises(CalibrationError, match="shape"):
        rls.update(np.ones(2), np.ones(2))
    with pytest.raises(CalibrationError, match="not finite"):
        rls.update(np.array([1.0, np.nan, 0.0]), np.ones(2))
    assert rls.n_updates == 0
