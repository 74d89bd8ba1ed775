"""The reference model of eq. (8): exact discrete step responses, and the hand yields."""

from __future__ import annotations

import math

import numpy as np
import pytest

from berthil.control.reference_model import ReferenceModel, discretise_axis, expm


def analytic_step(
    m: float, c: float, k: float, force_on_hand_n: float, t: float
) -> tuple[float, float]:
    """ε(t), ε̇(t) of m ε̈ + c ε̇ + k ε = F from rest (textbook closed forms)."""
    if k == 0.0:
        a = c / m
        return (
            force_on_hand_n / c * (t - (1.0 - math.exp(-a * t)) / a),
            force_on_hand_n / c * (1.0 - math.exp(-a * t)),
        )
    wn = math.sqrt(k / m)
    zeta = c / (2.0 * math.sqrt(k * m))
    ess = force_on_hand_n / k
    if zeta < 1.0:
        wd = wn * math.sqrt(1.0 - zeta * zeta)
        decay = math.exp(-zeta * wn * t)
        eps = ess * (1.0 - decay * (math.cos(wd * t) + zeta * wn / wd * math.sin(wd * t)))
        rate = ess * decay * (wn * wn / wd) * math.sin(wd * t)
        return eps, rate
    if zeta == 1.0:
        decay = math.exp(-wn * t)
        return ess * (1.0 - decay * (1.0 + wn * t)), ess * wn * wn * t * decay
    root = math.sqrt(zeta * zeta - 1.0)
    s1, s2 = -wn * (zeta - root), -wn * (zeta + root)
    eps = ess * (1.0 + (s2 * math.exp(s1 * t) - s1 * math.exp(s2 * t)) / (s1 - s2))
    rate = ess * s1 * s2 * (math.exp(s1 * t) - math.exp(s2 * t)) / (s1 - s2)
    return eps, rate


AXES = [  # (M_s, C_s, K_s): Fig. 5 x-z and y, Fig. 6 x-z and y, under- and critically damped
    (2.0, 20.0, 10.0),
    (2.0, 40.0, 20.0),
    (2.0, 30.0, 50.0),
    (2.0, 100.0, 30.0),
    (2.0, 2.0, 50.0),
    (2.0, 20.0, 50.0),
    (2.0, 20.0, 0.0),
]


@pytest.mark.parametrize("period_s", [0.002, 0.001])
@pytest.mark.parametrize(("m", "c", "k"), AXES)
def test_step_response_is_the_analytic_one_at_every_sample(
    period_s: float, m: float, c: float, k: float
) -> None:
    force_on_hand = 3.0
    model = ReferenceModel((m, m, m), (c, c, c), (k, k, k), period_s)
    zero = [0.0, 0.0, 0.0]
    f_ext = [0.0, -force_on_hand, 0.0]  # the paper's F_ext = −(force on the hand)
    scale = force_on_hand / k if k > 0.0 else force_on_hand / c * 3.0
    for n in range(round(3.0 / period_s) + 1):
        x_d, xd_d, xdd_d = model.advance(zero, zero, zero, f_ext)
        eps, rate = analytic_step(m, c, k, force_on_hand, n * period_s)
        assert x_d[1] == pytest.approx(eps, abs=1e-9 * scale)
        assert xd_d[1] == pytest.approx(rate, abs=1e-8 * scale)
        # eq. (8) holds at the sample: M ε̈ + C ε̇ + K ε = −F_ext
        assert m * xdd_d[1] + c * xd_d[1] + k * x_d[1] == pytest.approx(force_on_hand, abs=1e-9)
        assert x_d[0] == 0.0 and x_d[2] == 0.0  # the axes are independent


def test_the_hand_yields_where_it_is_pushed() -> None:
    """A push on the hand along +x moves the demand along +x, settling at F/K_s."""
    model = ReferenceModel((2.0, 2.0, 2.0), (20.0, 40.0, 20.0), (10.0, 20.0, 10.0), 0.002)
    x_r = [0.3, 0.4, -0.3]
    zero = [0.0, 0.0, 0.0]
    push_on_hand = np.array([0.5, -0.4, 0.8])
    for _ in range(int(30.0 / 0.002)):
        x_d, _, _ = model.advance(x_r, zero, zero, (-push_on_hand).tolist())
    np.testing.assert_allclose(
        np.array(x_d) - x_r, push_on_hand / np.array([10.0, 20.0, 10.0]), atol=1e-6
    )


def test_demand_follows_the_reference_and_its_derivatives_without_force() -> None:
    model = ReferenceModel((2.0, 2.0, 2.0), (20.0, 20.0, 20.0), (10.0, 10.0, 10.0), 0.002)
    x_d, xd_d, xdd_d = model.advance([1.0, 2.0, 3.0], [0.1, 0.2, 0.3], [4.0, 5.0, 6.0], [0.0] * 3)
    assert (x_d, xd_d, xdd_d) == ([1.0, 2.0, 3.0], [0.1, 0.2, 0.3], [4.0, 5.0, 6.0])


def test_discretisation_is_stable_for_stiff_axes_and_long_periods() -> None:
    """Exact discretisation: |eigenvalues of Φ| < 1 even where explicit Euler would blow up."""
    p00, p01, p10, p11, *_ = discretise_axis(0.1, 500.0, 1e5, 0.01)
    eig = np.linalg.eigvals(np.array([[p00, p01], [p10, p11]]))
    assert np.all(np.abs(eig) < 1.0)


def test_expm_matches_the_exponential_of_a_diagonalisable_matrix() -> None:
    rng = np.random.default_rng(3)
    vecs = rng.normal(size=(3, 3))
    vals = np.array([-30.0, -0.5, 2.0])
    a = vecs @ np.diag(vals) @ np.linalg.inv(vecs)
    expected = vecs @ np.diag(np.exp(vals)) @ np.linalg.inv(vecs)
    np.testing.assert_allclose(expm(a), expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(
    "args", [(0.0, 1.0, 1.0, 0.002), (1.0, -1.0, 1.0, 0.002), (1.0, 1.0, 1.0, 0.0)]
)
def test_bad_axis_parameters_are_refused(args: tuple[float, float, float, float]) -> None:
    with pytest.raises(ValueError, match="reference model axis"):
        discretise_axis(*args)
