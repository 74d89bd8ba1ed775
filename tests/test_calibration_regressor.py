"""W(q) of eq. (19): exact for the model, derived two independent ways, fast form = array form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from calibration_helpers import perturbed_model
from hypothesis import given, settings
from hypothesis import strategies as st

from berthil.calibration import AXIAL, GENERAL, MONOMIAL, CalibrationError, regressor_by_name
from berthil.calibration.derivation import (
    base_gravity_regressor,
    best_subset,
    gravity_products,
    random_poses,
    span_rank,
)
from berthil.calibration.regressor import monomial_name, parse_monomial
from berthil.model import ArmModel

EXACT_TOL_N_M = 1e-9


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


def _fit_then_check(model: ArmModel, w_of, seed: int) -> float:
    """Fit φ on one set of poses (in ±π), return the worst error on another set [N·m]."""
    q_fit = random_poses(model, 200, seed, within_limits=False)
    q_check = random_poses(model, 200, seed + 1, within_limits=False)
    g_fit = np.stack([model.gravity(q) for q in q_fit])
    phi_t, *_ = np.linalg.lstsq(w_of(q_fit), g_fit, rcond=None)
    g_check = np.stack([model.gravity(q) for q in q_check])
    return float(np.max(np.abs(w_of(q_check) @ phi_t - g_check)))


def test_axial_w_reproduces_the_model_gravity_exactly(arm: ArmModel) -> None:
    assert AXIAL.n_terms == 7
    assert _fit_then_check(arm, AXIAL.evaluate_many, seed=3) < EXACT_TOL_N_M


def test_axial_w_stays_exact_for_other_masses_and_centres_of_mass_on_the_axes() -> None:
    plant = perturbed_model({3: 1.3, 4: 0.8}, {3: 0.02, 4: -0.03})
    assert _fit_then_check(plant, AXIAL.evaluate_many, seed=5) < EXACT_TOL_N_M


def test_axial_w_is_not_exact_for_a_centre_of_mass_off_the_axis_but_general_is() -> None:
    model = perturbed_model({})
    theta = model.inertial_parameters
    theta[10 * 3 + 1] += 1.6 * 0.01  # forearm+hand centre of mass 1 cm off the axis (x)

    def gravity(q: np.ndarray) -> np.ndarray:
        return model.gravity_regressor(q) @ theta

    q = random_poses(model, 300, 9, within_limits=False)
    g = np.stack([gravity(x) for x in q])
    for regressor, exact in ((AXIAL, False), (GENERAL, True)):
        w = regressor.evaluate_many(q)
        phi_t, *_ = np.linalg.lstsq(w, g, rcond=None)
        err = float(np.max(np.abs(w @ phi_t - g)))
        assert (err < EXACT_TOL_N_M) is exact, (regressor.name, err)


def test_route_one_the_distinct_products_of_the_model_gravity(arm: ArmModel) -> None:
    products = gravity_products(arm)
    assert products == set(MONOMIAL.monomials)
    assert len(products) == 12
    # the axial terms use exactly these products
    assert set(AXIAL.monomials) == products


def test_route_two_pinocchio_regressor_reduced_to_base_parameters(arm: ArmModel) -> None:
    report = base_gravity_regressor(arm, "model")
    assert report.base_rank == 2  # the two lumped first moments A and B
    assert report.function_dimension == 6
    axial = AXIAL.evaluate_many(report.poses)[:, :-1]
    rank_axial, rank_base, rank_both = span_rank(axial, report.base_functions)
    assert (rank_axial, rank_base, rank_both) == (6, 6, 6)  # the same six-dimensional span
    assert report.products == frozenset(MONOMIAL.monomials)


def test_general_basis_is_every_product_of_the_full_base_regressor(arm: ArmModel) -> None:
    report = base_gravity_regressor(arm, "all")
    assert report.n_parameters == 40
    assert report.base_rank == 8
    assert report.products == frozenset(GENERAL.monomials)
    assert GENERAL.n_terms == 37
    # every base-regressor entry lies in the span of the general basis
    w = GENERAL.evaluate_many(report.poses)
    r_w, _, r_both = span_rank(w, report.base_functions)
    assert r_w == r_both == GENERAL.n_terms


def test_a_six_term_monomial_w_costs_accuracy_the_axial_six_do_not(arm: ArmModel) -> None:
    best6 = best_subset(arm, MONOMIAL, 6, n_poses=300)
    assert best6.worst > 0.05  # best six products: > 5 % of the largest gravity torque
    no_constant = best_subset(arm, AXIAL, 6, n_poses=300)
    assert no_constant.worst < 1e-12
    assert "constant" not in no_constant.term_names


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-4.0, 4.0), min_size=4, max_size=4))
def test_scalar_evaluation_equals_the_array_form(q: list[float]) -> None:
    for regressor in (AXIAL, MONOMIAL, GENERAL):
        many = regressor.evaluate_many(np.array([q]))[0]
        assert np.allclose(regressor.evaluate_list(q), many, rtol=0.0, atol=1e-14)
        assert np.array_equal(regressor.evaluate(np.array(q)), regressor.evaluate_list(q))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-4.0, 4.0), min_size=4, max_size=4), st.integers(0, 2**32 - 1))
def test_phi_folded_onto_the_products_equals_phi_times_w(q: list[float], seed: int) -> None:
    rng = np.random.default_rng(seed)
    for regressor in (AXIAL, MONOMIAL, GENERAL):
        phi = rng.normal(0.0, 3.0, (4, regressor.n_terms))
        rows, constant = regressor.fold(phi)
        folded = np.array(constant) + np.array(rows) @ regressor.monomials_list(q)
        assert np.allclose(folded, phi @ regressor.evaluate(np.array(q)), rtol=0.0, atol=1e-12)
        # the compiled form: the same floats, summed left to right, bit for bit
        expected = []
        for row, k in zip(rows, constant, strict=True):
            acc = 0.0
            for r, m in zip(row, regressor.monomials_list(q), strict=True):
                acc += r * m
            expected.append(k + acc)
        assert regressor.folded_function(phi)(*q) == expected
    phi = np.zeros((4, AXIAL.n_terms))
    phi[1, 0], phi[2, -1] = math.nan, -math.inf  # a broken φ file: the same non-finite values
    g = AXIAL.folded_function(phi)(*q)
    assert math.isnan(g[1]) and g[2] == -math.inf and g[0] == g[3] == 0.0
    with pytest.raises(CalibrationError, match="7 columns"):
        AXIAL.fold(np.zeros((4, 6)))


def test_constant_term_is_last_and_one(arm: ArmModel) -> None:
    for regressor in (AXIAL, MONOMIAL, GENERAL):
        assert regressor.term_names[-1] == "constant"
        assert regressor.evaluate_list([0.3, -0.2, 0.5, 0.1])[-1] == 1.0


def test_product_names_round_trip_and_bad_names_are_refused() -> None:
    for mono in GENERAL.monomials:
        assert parse_monomial(monomial_name(mono)) == mono
    assert parse_monomial("1") == (0, 0, 0, 0)
    for bad in ("s1s1", "x2", "s5", "", "c1 s2"):
        with pytest.raises(CalibrationError):
            parse_monomial(bad)
    with pytest.raises(CalibrationError, match="unknown gravity regressor 'cubic'"):
        regressor_by_name("cubic")
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        AXIAL.evaluate(np.zeros(3))


def test_model_gravity_regressor_api(arm: ArmModel) -> None:
    assert arm.robot_name == "bert2_left_arm"
    assert np.allclose(arm.gravity_in_base_m_per_s2, [0.0, 0.0, -9.81])
    theta = arm.inertial_parameters
    assert theta.shape == (40,)
    assert theta[10 * 2] == pytest.approx(2.0)  # upper arm mass [kg]
    assert theta[10 * 3] == pytest.approx(1.2 + 0.4)  # forearm + merged hand [kg]
    for q in random_poses(arm, 20, 4, within_limits=False):
        y = arm.gravity_regressor(q)
        assert y.shape == (4, 40)
        assert np.allclose(y @ theta, arm.gravity(q), atol=1e-12)


def test_axial_terms_are_the_gradients_of_the_two_lumped_potentials(arm: ArmModel) -> None:
    """W1..W6 = −∂u_A/∂q (shoulder joints) and −∂u_B/∂q (all joints), by central differences."""

    def u_a(q: np.ndarray) -> float:
        return float(np.cos(q[0]) * np.cos(q[1]))

    def u_b(q: np.ndarray) -> float:
        s, c = np.sin(q), np.cos(q)
        return float(s[0] * c[2] * s[3] + c[0] * s[1] * s[2] * s[3] + c[0] * c[1] * c[3])

    h = 1e-6
    for q in random_poses(arm, 10, 6, within_limits=False):
        w = AXIAL.evaluate(q)
        grad_a = np.array([(u_a(q + h * e) - u_a(q - h * e)) / (2 * h) for e in np.eye(4)])
        grad_b = np.array([(u_b(q + h * e) - u_b(q - h * e)) / (2 * h) for e in np.eye(4)])
        assert np.allclose(-grad_a, [w[0], w[1], 0.0, 0.0], atol=1e-8)
        assert np.allclose(-grad_b, w[2:6], atol=1e-8)
        # and the model's lumped moments: G = g·A·∇(−u_A) + g·B·∇(−u_B)
        height_hand = arm.position_ee_in_base(q)[2]
        assert height_hand == pytest.approx(-0.27325 * u_a(q) - (0.2308 + 0.14) * u_b(q))
