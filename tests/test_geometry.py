"""Exact zero-order-hold steps on SE(2) and SE(3)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from biosteer.geometry import (
    exact_step,
    frames_from_headings,
    frames_from_tangents,
    orthonormality_error,
    random_frames,
)


def frenet_rhs(d, nu, u, v):
    def rhs(_t, s):
        _r, f = s[:d], s[d:].reshape(d, d)
        x = f[0]
        dr = nu * x
        df = np.zeros_like(f)
        df[0] = nu * u * f[1] + (nu * v * f[2] if d == 3 else 0.0)
        df[1] = -nu * u * x
        if d == 3:
            df[2] = -nu * v * x
        return np.concatenate([dr, df.ravel()])

    return rhs


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("curv", [0.0, 1e-9, 0.7, 25.0])
def test_exact_step_matches_the_ode(d, curv, rng):
    frame = random_frames(1, d, rng)
    pos = rng.normal(size=(1, d))
    u, v = curv, (-0.6 * curv if d == 3 else 0.0)
    curvature = np.array([[u, v][: d - 1]])
    nu, dt = 0.3, 0.7
    p1, f1 = exact_step(pos, frame, np.array([nu]), curvature, dt)
    sol = solve_ivp(frenet_rhs(d, nu, u, v), (0, dt), np.concatenate([pos[0], frame[0].ravel()]),
                    rtol=1e-12, atol=1e-13, method="DOP853")
    np.testing.assert_allclose(p1[0], sol.y[:d, -1], atol=1e-10)
    np.testing.assert_allclose(f1[0], sol.y[d:, -1].reshape(d, d), atol=1e-10)


def test_quarter_circle_and_straight_line_are_exact():
    f = frames_from_headings(np.array([0.0, 0.0]))
    p, f2 = exact_step(np.zeros((2, 2)), f, np.array([1.0, 2.0]),
                       np.array([[np.pi / 2], [0.0]]), 1.0)
    radius = 2 / np.pi
    np.testing.assert_allclose(p[0], [radius, radius], atol=1e-15)
    np.testing.assert_allclose(f2[0, 0], [0.0, 1.0], atol=1e-15)
    np.testing.assert_array_equal(p[1], [2.0, 0.0])


@pytest.mark.parametrize("d", [2, 3])
def test_frames_stay_orthonormal_for_1e5_steps_without_renormalisation(d, rng):
    n = 16
    pos = np.zeros((n, d))
    frame = random_frames(n, d, rng)
    speed = rng.uniform(0.05, 2.0, n)
    for _ in range(100_000 // 100):
        curv = rng.normal(scale=3.0, size=(100, n, d - 1))
        for c in curv:
            pos, frame = exact_step(pos, frame, speed, c, 0.04)
    assert orthonormality_error(frame) < 1e-12


def test_frames_from_tangents_are_right_handed(rng):
    t = rng.normal(size=(50, 3))
    t[0] = [0, 0, 5.0]  # parallel to the default up vector
    f = frames_from_tangents(t)
    assert orthonormality_error(f) < 1e-14
    np.testing.assert_allclose(f[:, 0], t / np.linalg.norm(t, axis=1, keepdims=True))


def test_zero_tangent_is_an_error():
    with pytest.raises(ValueError, match="tangent"):
        frames_from_tangents(np.zeros((1, 3)))
