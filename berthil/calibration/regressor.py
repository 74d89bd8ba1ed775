"""The gravity regressor W(q) of eq. (19), ``T_G = φ · W(q)``, for the BERT II arm.

Derivation (this arm's kinematics, ``models/bert2_arm.xml``; base frame x forward,
y left, z up; joint order flexion q1, abduction q2, humeral rotation q3, elbow q4;
``s_i = sin q_i``, ``c_i = cos q_i``). The upper arm hangs along −z at q = 0; the
shoulder joints turn it by ``R = R_y(−q1) R_x(q2)``, whose bottom row is
``(s1, c1·s2, c1·c2)``; humeral rotation turns about the upper-arm axis and the
elbow about the rotated y axis. A point at distance ``a`` along the upper arm is at
height ``−a·c1·c2``; a point at distance ``d`` along the forearm beyond the elbow is at
height ``−L·c1·c2 − d·u_B`` with::

    u_B = s1·c3·s4 + c1·s2·s3·s4 + c1·c2·c4     (L = upper-arm length)

So when every link's centre of mass lies on its link axis (as in the model file, and
for any change of mass, inertia, or a payload at the hand, which sits on the forearm
axis), the potential energy is ``U = −g (A·c1·c2 + B·u_B)`` with two lumped first
moments ``A`` (everything about the shoulder, along the upper arm) and ``B``
(forearm + hand about the elbow). ``G = ∂U/∂q`` gives::

    G = g·A·(s1·c2, c1·s2, 0, 0) + g·B·(−∂u_B/∂q)

and ``W`` (the ``axial`` basis, :data:`AXIAL`) is those six functions plus a constant::

    W1 = s1·c2                               (A, shoulder flexion)
    W2 = c1·s2                               (A, shoulder abduction)
    W3 = s1·s2·s3·s4 + s1·c2·c4 − c1·c3·s4   (B, shoulder flexion)
    W4 = c1·s2·c4 − c1·c2·s3·s4              (B, shoulder abduction)
    W5 = s1·s3·s4 − c1·s2·c3·s4              (B, humeral rotation)
    W6 = c1·c2·s4 − s1·c3·c4 − c1·s2·s3·c4   (B, elbow flexion)
    W7 = 1                                   (constant: bridge offset errors)

with φ = [[gA, 0, gB, 0, 0, 0, δ1], [0, gA, 0, gB, 0, 0, δ2], [0, 0, 0, 0, gB, 0, δ3],
[0, 0, 0, 0, 0, gB, δ4]] for the model (gA ≈ 6.97 N·m, gB ≈ 2.81 N·m) times each
joint's residual sensor-scale factor. Seven terms, φ ∈ ℝ⁴ˣ⁷; without the constant it
is exactly the paper's φ ∈ ℝ⁴ˣ⁶.

Two checks of this derivation against independent routes (``tests/test_calibration_regressor.py``):

* the distinct sin/cos products of the model's gravity torque (a least-squares fit of
  ``G`` on all 81 products ``Π_j {1, s_j, c_j}``): twelve products (:data:`MONOMIAL`),
  whose span contains the six functions above;
* pinocchio's joint-torque regressor at zero velocity and acceleration
  (:meth:`~berthil.model.ArmModel.gravity_regressor`), restricted to the inertial
  parameters the model has non-zero and reduced to base parameters by its SVD rank:
  two base parameters, whose regressor entries span the same six-dimensional space.
  Over *all* 40 inertial parameters (centres of mass anywhere) the base rank is 8 and
  the entries use 36 distinct products: :data:`GENERAL`, the basis for an arm whose
  centres of mass may lie off the link axes.

Bases are data: a term is a sum of ``coefficient × product``, a product names, per
joint, 1, sin or cos. :meth:`GravityRegressor.evaluate_list` evaluates W in scalar
Python (no numpy call: a few µs); :meth:`GravityRegressor.folded_function` compiles a
given φ · W(q) into one straight-line function (the control loop's T_G, ~1 µs);
:meth:`GravityRegressor.evaluate_many` evaluates W on many poses with numpy.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import CalibrationError

FloatArray = npt.NDArray[np.float64]

#: A product of per-joint factors: entry j is 0 (factor 1), 1 (sin q_j) or 2 (cos q_j).
Monomial = tuple[int, int, int, int]
N_JOINTS = 4
CONSTANT_TERM = "constant"
_ONE: Monomial = (0, 0, 0, 0)
_PRODUCT_RE = re.compile(r"([sc])([1-4])")

FoldedGravity = Callable[[float, float, float, float], list[float]]
"""φ · W(q) at q0..q3 [rad]: one float per row of φ (:meth:`GravityRegressor.folded_function`)."""


def parse_monomial(text: str) -> Monomial:
    """``"s1c2c4"`` → (1, 2, 0, 2): sin q1 · cos q2 · cos q4 (``"1"`` is the constant)."""
    if text == "1":
        return _ONE
    exps = [0] * N_JOINTS
    pos = 0
    for m in _PRODUCT_RE.finditer(text):
        if m.start() != pos:
            break
        j = int(m.group(2)) - 1
        if exps[j] != 0:
            raise CalibrationError(f"product {text!r} names joint {j + 1} twice")
        exps[j] = 1 if m.group(1) == "s" else 2
        pos = m.end()
    if pos != len(text) or pos == 0:
        raise CalibrationError(f"cannot read product {text!r}: expected e.g. 's1c2c4' or '1'")
    return (exps[0], exps[1], exps[2], exps[3])


def monomial_name(mono: Monomial) -> str:
    """(1, 2, 0, 2) → ``"s1c2c4"``; the constant is ``"1"``."""
    parts = [f"{'sc'[k - 1]}{j + 1}" for j, k in enumerate(mono) if k]
    return "".join(parts) or "1"


@dataclass(frozen=True, slots=True)
class RegressorTerm:
    """One entry of W: ``Σ coefficient · product`` over its products.

    Attributes:
        name: the term's name (unique in its basis).
        products: ``(coefficient, monomial)`` pairs.
    """

    name: str
    products: tuple[tuple[float, Monomial], ...]


def _term(name: str, *products: tuple[float, str]) -> RegressorTerm:
    return RegressorTerm(name, tuple((float(c), parse_monomial(m)) for c, m in products))


class GravityRegressor:
    """W(q) of eq. (19): a fixed list of trigonometric terms, the last one the constant.

    Args:
        name: the basis's name (recorded in the φ file; a φ is only valid for its basis).
        terms: the non-constant terms; a constant term is appended.

    ``evaluate_list(q)`` and ``evaluate(q)`` give W at one pose, shape (p,);
    ``evaluate_many(Q)`` at many, shape (n, p). The object is immutable and thread-safe.
    """

    __slots__ = ("_compiled", "_monomials", "_name", "_offsets", "_terms")

    def __init__(self, name: str, terms: Sequence[RegressorTerm]) -> None:
        names = [t.name for t in terms]
        if len(set(names)) != len(names) or CONSTANT_TERM in names:
            raise CalibrationError(f"regressor {name!r}: term names must be unique, got {names}")
        self._name = name
        self._terms: tuple[RegressorTerm, ...] = (*terms, RegressorTerm(CONSTANT_TERM, ()))
        monos: list[Monomial] = []
        for t in terms:
            for _, m in t.products:
                if m not in monos:
                    monos.append(m)
        self._monomials: tuple[Monomial, ...] = tuple(monos)
        # indices into the 12 factors (1, s_j, c_j per joint j) of evaluate_list
        self._offsets = tuple((a, 3 + b, 6 + c, 9 + d) for a, b, c, d in monos)
        index = {m: i for i, m in enumerate(monos)}
        # Per non-constant term: (coefficient, index into the product values).
        self._compiled: tuple[tuple[tuple[float, int], ...], ...] = tuple(
            tuple((c, index[m]) for c, m in t.products) for t in terms
        )

    @property
    def name(self) -> str:
        """The basis's name (``axial``, ``monomial``, ``general``)."""
        return self._name

    @property
    def term_names(self) -> tuple[str, ...]:
        """Names of the p terms, the constant last."""
        return tuple(t.name for t in self._terms)

    @property
    def terms(self) -> tuple[RegressorTerm, ...]:
        """The p terms, the constant last (with no products)."""
        return self._terms

    @property
    def n_terms(self) -> int:
        """p, the length of W (constant included)."""
        return len(self._terms)

    @property
    def monomials(self) -> tuple[Monomial, ...]:
        """The distinct products the terms use (constant excluded)."""
        return self._monomials

    def monomials_list(self, q: Sequence[float]) -> list[float]:
        """The distinct products (:attr:`monomials`) at q, as Python floats (scalar math).

        Args:
            q: joint angles [rad], 4 numbers (a sequence or a shape-(4,) array).
        """
        q0, q1, q2, q3 = q
        f = (
            1.0, math.sin(q0), math.cos(q0),
            1.0, math.sin(q1), math.cos(q1),
            1.0, math.sin(q2), math.cos(q2),
            1.0, math.sin(q3), math.cos(q3),
        )  # fmt: skip
        return [f[a] * f[b] * f[c] * f[d] for a, b, c, d in self._offsets]

    def evaluate_list(self, q: Sequence[float]) -> list[float]:
        """W(q) as a Python list of p floats, in scalar math (the control-loop form).

        Args:
            q: joint angles [rad], 4 numbers (a sequence or a shape-(4,) array).
        """
        values = self.monomials_list(q)
        out = []
        for term in self._compiled:
            acc = 0.0
            for coef, i in term:
                acc += coef * values[i]
            out.append(acc)
        out.append(1.0)
        return out

    def fold(self, phi: npt.ArrayLike) -> tuple[list[list[float]], list[float]]:
        """φ folded onto the products: ``φ · W(q) = constant + rows · monomials_list(q)``.

        Args:
            phi: φ, shape (n, p) (rows: joints; columns: this basis's terms).

        Returns:
            (rows, constant): n rows of one coefficient per product (:attr:`monomials`),
            and φ's constant column (n floats).

        Raises:
            CalibrationError: φ has not p columns.
        """
        phi_a = np.asarray(phi, dtype=np.float64)
        if phi_a.ndim != 2 or phi_a.shape[1] != self.n_terms:
            raise CalibrationError(
                f"φ must have {self.n_terms} columns for regressor {self._name!r},"
                f" got shape {phi_a.shape}"
            )
        rows = [[0.0] * len(self._monomials) for _ in range(phi_a.shape[0])]
        for t, term in enumerate(self._compiled):
            for coef, i in term:
                for j, row in enumerate(rows):
                    row[i] += float(phi_a[j, t]) * coef
        return rows, phi_a[:, -1].tolist()

    def folded_function(self, phi: npt.ArrayLike) -> FoldedGravity:
        """φ · W(q) as one straight-line Python function of q0..q3 (the control-loop form).

        The same arithmetic as ``constant + rows · monomials_list(q)`` of :meth:`fold`, in
        the same order (so bit for bit the same floats): the sines and cosines once, each
        product of :attr:`monomials` left to right over its joints, each row's sum left to
        right, the constant added last. Written out as source and compiled once here,
        because a loop over the products costs ~3x the arithmetic in the interpreter (each
        coefficient becomes a literal); the source is the function's docstring.

        Args:
            phi: φ, shape (n, p) (rows: joints; columns: this basis's terms).

        Raises:
            CalibrationError: φ has not p columns.
        """
        rows, constant = self.fold(phi)
        lines = ["def folded(q0, q1, q2, q3):"]
        lines += [f"    s{j} = sin(q{j}); c{j} = cos(q{j})" for j in range(N_JOINTS)]
        for i, mono in enumerate(self._monomials):
            factors = [f"{'sc'[k - 1]}{j}" for j, k in enumerate(mono) if k]
            lines.append(f"    m{i} = {' * '.join(factors) or '1.0'}")
        out = []
        for row, k in zip(rows, constant, strict=True):
            terms = " + ".join(f"{c!r} * m{i}" for i, c in enumerate(row)) or "0"
            out.append(f"{k!r} + (0.0 + {terms})")
        lines.append(f"    return [{', '.join(out)}]")
        source = "\n".join(lines) + "\n"
        # (a φ read from a file may hold nan or inf: their reprs are names here)
        namespace: dict[str, Any] = {
            "sin": math.sin,
            "cos": math.cos,
            "nan": math.nan,
            "inf": math.inf,
        }
        exec(compile(source, f"<φ·W(q), regressor {self._name}>", "exec"), namespace)
        fn: FoldedGravity = namespace["folded"]
        fn.__doc__ = source
        return fn

    def evaluate(self, q: npt.ArrayLike) -> FloatArray:
        """W(q), shape (p,).

        Args:
            q: joint angles [rad], shape (4,).
        """
        qa = np.asarray(q, dtype=np.float64)
        if qa.shape != (N_JOINTS,):
            raise ValueError(f"q must have shape (4,), got {qa.shape}")
        return np.array(self.evaluate_list(qa.tolist()), dtype=np.float64)

    def evaluate_many(self, q: npt.ArrayLike) -> FloatArray:
        """W at many poses, shape (n, p) (row k is W(q[k])).

        Args:
            q: joint angles [rad], shape (n, 4).
        """
        qa = np.asarray(q, dtype=np.float64)
        if qa.ndim != 2 or qa.shape[1] != N_JOINTS:
            raise ValueError(f"q must have shape (n, 4), got {qa.shape}")
        values = monomial_values(qa, self._monomials)
        out = np.ones((qa.shape[0], self.n_terms), dtype=np.float64)
        for k, term in enumerate(self._compiled):
            col = np.zeros(qa.shape[0])
            for coef, i in term:
                col += coef * values[:, i]
            out[:, k] = col
        return out


def monomial_values(q: FloatArray, monomials: Sequence[Monomial]) -> FloatArray:
    """Each product at each pose, shape (n, len(monomials)); ``q`` shape (n, 4) [rad]."""
    s, c = np.sin(q), np.cos(q)
    ones = np.ones(q.shape[0])
    factors = [(ones, s[:, j], c[:, j]) for j in range(N_JOINTS)]
    out = np.empty((q.shape[0], len(monomials)), dtype=np.float64)
    for k, mono in enumerate(monomials):
        col = ones
        for j, e in enumerate(mono):
            if e:
                col = col * factors[j][e]
        out[:, k] = col
    return out


def all_monomials() -> tuple[Monomial, ...]:
    """The 81 products Π_j {1, s_j, c_j}: every multilinear trigonometric function of q."""
    return tuple((a, b, c, d) for a, b, c, d in itertools.product(range(3), repeat=N_JOINTS))


# --------------------------------------------------------------------------- the bases

#: The exact, smallest basis for an arm whose centres of mass lie on the link axes
#: (derivation in the module docstring): 6 terms + constant.
AXIAL = GravityRegressor(
    "axial",
    (
        _term("upper_arm.shoulder_flexion", (1.0, "s1c2")),
        _term("upper_arm.shoulder_abduction", (1.0, "c1s2")),
        _term("forearm.shoulder_flexion", (1.0, "s1s2s3s4"), (1.0, "s1c2c4"), (-1.0, "c1c3s4")),
        _term("forearm.shoulder_abduction", (1.0, "c1s2c4"), (-1.0, "c1c2s3s4")),
        _term("forearm.humeral_rotation", (1.0, "s1s3s4"), (-1.0, "c1s2c3s4")),
        _term("forearm.elbow_flexion", (1.0, "c1c2s4"), (-1.0, "s1c3c4"), (-1.0, "c1s2s3c4")),
    ),
)

_MODEL_PRODUCTS = (
    "s1c2", "c1s2", "s1s2s3s4", "s1c2c4", "c1c3s4", "c1s2c4",
    "c1c2s3s4", "s1s3s4", "c1s2c3s4", "c1c2s4", "s1c3c4", "c1s2s3c4",
)  # fmt: skip

#: The distinct sin/cos products of the model's gravity torque, each its own term:
#: 12 terms + constant.
MONOMIAL = GravityRegressor("monomial", tuple(_term(m, (1.0, m)) for m in _MODEL_PRODUCTS))

_GENERAL_PRODUCTS = (
    "c1", "s1", "c1c2", "s1c2", "c1s2", "s1s2",
    "c1c3", "c1s3", "s1c3", "s1s3",
    "c1c2c3", "c1c2s3", "c1s2c3", "c1s2s3", "s1s2c3", "s1s2s3",
    "c1c2c4", "c1c2s4", "c1s2c4", "c1s2s4", "s1c2c4", "s1c2s4",
    "c1c3c4", "c1c3s4", "s1c3c4", "s1c3s4", "s1s3c4", "s1s3s4",
    "c1c2s3c4", "c1c2s3s4", "c1s2c3c4", "c1s2c3s4", "c1s2s3c4", "c1s2s3s4",
    "s1s2s3c4", "s1s2s3s4",
)  # fmt: skip

#: Every product pinocchio's base gravity regressor of this chain uses (centres of mass
#: anywhere): 36 terms + constant.
GENERAL = GravityRegressor("general", tuple(_term(m, (1.0, m)) for m in _GENERAL_PRODUCTS))

BASES: dict[str, GravityRegressor] = {b.name: b for b in (AXIAL, MONOMIAL, GENERAL)}


def regressor_by_name(name: str) -> GravityRegressor:
    """The basis called ``name`` (``axial``, ``monomial`` or ``general``)."""
    try:
        return BASES[name]
    except KeyError:
        raise CalibrationError(
            f"unknown gravity regressor {name!r}; known: {', '.join(sorted(BASES))}"
        ) from None
