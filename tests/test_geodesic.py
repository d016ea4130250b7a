"""Geodesic acceleration of the refinement's steps (shm.engine.likelihood._accelerated) on
Rosenbrock's valley r(z) = (10(z₁ − z₀²), 1 − z₀), whose second directional derivative along v,
r'' = (−20v₀², 0), a probe of a quadratic residual gives exactly."""

import numpy as np

from shm.engine import likelihood as lk
from shm.engine.normal import Normal


class Valley:
    """Just what _accelerated asks of a Likelihood: its residual and modes to restore."""

    class Modes:
        def copy(self):
            return self

    def __init__(self):
        self.modes, self.probes = self.Modes(), 0

    def evaluate(self, x, jacobian=True, near=0.0):
        self.probes += 1
        return np.array([10 * (x[1] - x[0] ** 2), 1 - x[0]]), None


def _at(z):
    r = np.array([10 * (z[1] - z[0] ** 2), 1 - z[0]])
    J = np.array([[-20 * z[0], 10.0], [-1.0, 0.0]])
    return r, Normal(J, r, (np.zeros(0), np.zeros((0, 2))))


SPACE = lk._Space(np.zeros(2), np.eye(2), np.full(2, -np.inf), 0.1, np.zeros(2))


def test_the_accelerated_step_follows_the_valley_where_the_gauss_newton_step_leaves_it():
    z = np.array([-0.5, 0.25])  # on the valley's floor z₁ = z₀², far from the minimum (1, 1)
    r, normal = _at(z)
    damping = 0.05
    v, _ = normal.step(damping)
    lik = Valley()
    step = lk._accelerated(lik, SPACE, z, r, normal, v, damping)
    assert lik.probes == 1
    a = normal.damped(np.array([-20 * v[0] ** 2, 0.0]), damping)
    J = normal.J
    want = -np.linalg.solve(J.T @ J + damping * normal.s2.max() * np.diag(normal.scale**2),
                            J.T @ np.array([-20 * v[0] ** 2, 0.0]))
    assert np.allclose(a, want, rtol=1e-10)
    assert 2 * np.linalg.norm(a) <= lk.GEODESIC_RATIO * np.linalg.norm(v)
    assert np.allclose(step, v + a / 2, rtol=1e-8)

    def T(x):
        return float(np.sum(_at(x)[0] ** 2))

    assert T(z + step) < T(z + v) < T(z)


def test_a_step_the_valley_bends_too_much_for_is_left_as_it_is():
    z = np.array([-0.5, 0.25])
    r, normal = _at(z)
    v, _ = normal.step(0.0)  # the full Gauss–Newton step: to z₀ = 1, across the bend
    a = normal.damped(np.array([-20 * v[0] ** 2, 0.0]), 0.0)
    assert 2 * np.linalg.norm(a) > lk.GEODESIC_RATIO * np.linalg.norm(v)
    assert np.array_equal(lk._accelerated(Valley(), SPACE, z, r, normal, v, 0.0), v)
