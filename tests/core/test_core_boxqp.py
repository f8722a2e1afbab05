"""The exact box-constrained quadratic minimiser the model tuner's step uses (`core.boxqp`).

Exact: the KKT conditions hold at every returned point (to 1e-9 of the gradient's scale); a variable
with lower == upper stays at it. Within a tolerance: the minimiser equals scipy's BVLS run to
convergence (1e-9), and is never worse in objective than BVLS at its default iteration limit (the
solver the tuner used before)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from rlks_ros.core.boxqp import box_qp


def box_least_squares(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The minimiser of ||a u - b||^2 over the box: `box_qp` with H = a^T a, q = -a^T b."""
    return box_qp(a.T @ a, -(a.T @ b), lo, hi)


def _problem(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A problem of the tuner's kind: 8 weighted errors, 12 actions, damping, a box around 0."""
    j = rng.normal(size=(8, 12)) * rng.uniform(0.1, 5.0)
    lam = rng.choice([0.3, 1.0, 4.0, 16.0])
    a = np.vstack([j, np.sqrt(lam) * np.eye(12)])
    b = np.concatenate([rng.normal(size=8) * rng.uniform(0.1, 10.0), np.zeros(12)])
    lo = np.clip(rng.uniform(-1.2, 0.2, 12), -1.0, 0.0)
    hi = np.clip(rng.uniform(-0.2, 1.2, 12), 0.0, 1.0)
    return a, b, np.minimum(lo, hi - 1e-9), hi  # BVLS wants room in every variable


def _objective(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> float:
    return float(np.sum((a @ u - b) ** 2))


def test_the_minimiser_meets_the_kkt_conditions_and_matches_converged_bvls() -> None:
    rng = np.random.default_rng(0)
    short_of_it = 0
    for _ in range(300):
        a, b, lo, hi = _problem(rng)
        u = box_least_squares(a, b, lo, hi)
        assert np.all(u >= lo) and np.all(u <= hi)
        grad = a.T @ (a @ u - b)
        tol = 1e-9 * (1.0 + np.abs(a.T @ b).max())
        inside = (u > lo) & (u < hi)
        assert np.all(np.abs(grad[inside]) <= tol)
        assert np.all(grad[(u == lo) & (lo < hi)] >= -tol)  # pushing out of the box at the lower bound
        assert np.all(grad[(u == hi) & (lo < hi)] <= tol)
        ref = lsq_linear(a, b, bounds=(lo, hi), method="bvls", max_iter=1000, tol=1e-14).x
        assert np.allclose(u, np.clip(ref, lo, hi), rtol=0, atol=1e-9)
        default = np.clip(lsq_linear(a, b, bounds=(lo, hi), method="bvls").x, lo, hi)
        assert _objective(a, b, u) <= _objective(a, b, default) + 1e-12 * (1 + _objective(a, b, default))
        short_of_it += _objective(a, b, u) < _objective(a, b, default) - 1e-9
    assert short_of_it > 0  # the default iteration limit does stop short on some of these


def test_an_unconstrained_minimum_inside_the_box_is_the_linear_solve() -> None:
    rng = np.random.default_rng(1)
    m = rng.normal(size=(12, 12))
    h = m @ m.T + np.eye(12)
    q = 0.01 * rng.normal(size=12)
    u = box_qp(h, q, -np.ones(12), np.ones(12))
    assert np.allclose(u, np.linalg.solve(h, -q), rtol=0, atol=1e-12)


def test_a_fixed_variable_stays_where_its_bounds_meet() -> None:
    h, q = np.eye(3) * 2.0, np.array([-10.0, 0.5, 0.0])
    lo, hi = np.array([-1.0, 0.25, -1.0]), np.array([1.0, 0.25, 1.0])
    u = box_qp(h, q, lo, hi)
    assert u.tolist() == [1.0, 0.25, 0.0]


@pytest.mark.parametrize("h, q, lo, hi, words", [
    (np.eye(2), [np.nan, 0.0], [-1, -1], [1, 1], "non-finite"),
    (np.eye(2), [0.0, 0.0], [-1, 1], [1, 0], "box is empty"),
    (np.diag([1.0, -1.0]), [0.0, 0.0], [-1, -1], [1, 1], "not positive definite"),
    (np.eye(3), [0.0, 0.0], [-1, -1], [1, 1], "expected h of (2, 2)"),
])
def test_a_bad_problem_is_refused_saying_why(h, q, lo, hi, words) -> None:
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        box_qp(np.asarray(h, dtype=float), np.asarray(q, dtype=float), np.asarray(lo, dtype=float),
               np.asarray(hi, dtype=float))
