"""Reduced MMC dynamics: Poisson form, conservation by the discrete gradient, orders,
agreement with the full two-agent simulation, and the edges of the domain."""

import itertools
import math

import numpy as np
import pytest

from biosteer.analysis.mmc_reduced import (
    METHODS,
    ReducedDynamicsError,
    dg_step_scaled,
    integrate_reduced,
    poisson_factor,
    reduced_rhs,
    scaled_energy,
)
from biosteer.geometry import AgentState, frames_from_headings
from biosteer.laws.mmc import MMCParams, energy, make_mmc
from biosteer.simulate import simulate

# the paper's parameters: mu = 0.001 /mm, nu_1 = nu_2 = 200 mm/s (delta <= 0.4 m/s), 25 Hz
MU, DELTA, DT = 1.0, 0.4, 0.04
RHO0, GAMMA0 = 1.5, 0.1  # a representative orbit: rho between ~0.6 and ~1.6 m


def test_vector_field_is_c_times_j_grad_e(rng):
    rho = rng.uniform(0.1, 4.0, 100)
    gamma = rng.uniform(-DELTA, DELTA, 100)
    e = energy(rho, gamma, DELTA, MU)
    de_drho = (2.0 / rho - 2.0 * MU) * e
    de_dgamma = -2.0 * gamma * rho**2 * np.exp(-2.0 * MU * rho)
    c = poisson_factor(rho, MU)
    rho_dot, gamma_dot = reduced_rhs(rho, gamma, DELTA, MU)
    np.testing.assert_allclose(rho_dot, -c * de_dgamma, rtol=1e-12)  # J = [[0, -1], [1, 0]]
    np.testing.assert_allclose(gamma_dot, c * de_drho, rtol=1e-12, atol=1e-15)


def test_one_discrete_gradient_step_conserves_e_even_for_huge_steps(rng):
    for _ in range(200):
        x, y = rng.uniform(0.2, 3.0), rng.uniform(-0.95, 0.95)
        h = rng.choice([1e-4, 0.016, 0.1, 0.3])  # the paper's step is h = 0.016
        x1, y1, iterations = dg_step_scaled(x, y, h)
        assert iterations >= 1
        assert float(scaled_energy(x1, y1)) == pytest.approx(float(scaled_energy(x, y)),
                                                             rel=2e-15)


def test_discrete_gradient_drift_below_1e_12_after_1e5_steps_with_paper_parameters():
    tr = integrate_reduced(RHO0, GAMMA0, DELTA, MU, DT, 100_000)
    print(f"DG: max |E - E0| / E0 over 1e5 steps = {tr.max_relative_drift:.3e}, "
          f"mean iterations {tr.iterations.mean():.2f}, {tr.wall_time:.2f} s")
    assert tr.max_relative_drift <= 1e-12
    assert np.all(tr.iterations < 60)
    # the orbit is genuinely traversed (about 250 periods), not frozen
    assert tr.rho.min() < 0.7 < 1.5 < tr.rho.max()


def test_classical_methods_drift_far_more_than_the_discrete_gradient():
    steps = 20_000
    drift = {m: integrate_reduced(RHO0, GAMMA0, DELTA, MU, DT, steps, m).max_relative_drift
             for m in METHODS}
    print("max relative E drift after 2e4 steps:", drift)
    assert drift["discrete-gradient"] < 1e-13
    assert drift["rk4"] > 100 * drift["discrete-gradient"]
    assert drift["rk45"] > 100 * drift["discrete-gradient"]


@pytest.mark.parametrize("method", METHODS)
def test_every_method_has_one_signature_and_keeps_the_equilibrium(method):
    tr = integrate_reduced(1.0 / MU, 0.0, DELTA, MU, DT, 500, method)
    assert tr.time.shape == tr.rho.shape == tr.gamma.shape == tr.energy.shape == (501,)
    assert tr.method == method
    assert tr.evaluations > 0
    np.testing.assert_allclose(tr.rho, 1.0 / MU, rtol=1e-12)
    np.testing.assert_allclose(tr.gamma, 0.0, atol=1e-12)
    np.testing.assert_allclose(tr.energy, DELTA**2 * math.exp(-2.0) / MU**2, rtol=1e-12)


def test_methods_agree_and_converge_at_their_orders():
    horizon = 20.0
    reference = integrate_reduced(RHO0, GAMMA0, DELTA, MU, 0.01, 2000, "rk45", rtol=1e-12,
                                  atol=1e-14)

    def error(method, dt):
        tr = integrate_reduced(RHO0, GAMMA0, DELTA, MU, dt, round(horizon / dt), method)
        return abs(tr.rho[-1] - reference.rho[-1]) + abs(tr.gamma[-1] - reference.gamma[-1])

    dts = [0.2, 0.1, 0.05]
    for method, order in (("discrete-gradient", 2), ("rk4", 4)):
        errors = [error(method, dt) for dt in dts]
        observed = [math.log2(a / b) for a, b in itertools.pairwise(errors)]
        print(method, "errors", errors, "observed orders", observed)
        assert all(order - 0.35 < p < order + 0.35 for p in observed)
    assert error("discrete-gradient", DT) < 1e-4


def test_orbit_turns_at_the_level_set_extremes():
    # on gamma = 0, A(mu rho) = E / (delta / mu)^2: the DG orbit stays between those roots
    tr = integrate_reduced(RHO0, 0.0, DELTA, MU, DT, 5000)
    from scipy.optimize import brentq

    level = float(scaled_energy(MU * RHO0, 0.0))

    def a_minus_level(x):
        return x * x * math.exp(-2.0 * x) - level

    inner = brentq(a_minus_level, 1e-6, 1.0) / MU
    assert tr.rho.max() == pytest.approx(RHO0, abs=1e-12)
    assert tr.rho.min() == pytest.approx(inner, abs=1e-5)


def full_vs_reduced_error(dt, horizon=20.0):
    heading = np.radians([105.0, -90.0])
    s = AgentState(np.array([[0.75, 0.0], [-0.75, 0.0]]), frames_from_headings(heading),
                   np.array([0.2, 0.2]))
    steps = round(horizon / dt)
    ds = simulate(make_mmc(MMCParams(mu=MU)), s, dt=dt, steps=steps)
    tr = integrate_reduced(float(ds["rho"][0]), float(ds["gamma"][0]), float(ds["delta"][0]),
                           MU, dt / 4, 4 * steps)
    rho_err = np.max(np.abs(ds["rho"].values - tr.rho[::4]))
    gamma_err = np.max(np.abs(ds["gamma"].values - tr.gamma[::4]))
    return rho_err, gamma_err


def test_full_simulation_and_reduced_dynamics_agree_converging_with_dt():
    dts = [0.04, 0.02, 0.01]
    errors = [full_vs_reduced_error(dt) for dt in dts]
    print("dt:", dts, "max |rho_full - rho_reduced|, |gamma ...|:", errors)
    for (r1, g1), (r2, g2) in itertools.pairwise(errors):
        # zero-order hold of u: first order in dt
        assert 1.7 < r1 / r2 < 2.3
        assert 1.7 < g1 / g2 < 2.3
    assert errors[0][0] < 2e-3  # metres: 2 mm over 20 s at the paper's 25 Hz


# --- edges of the domain ----------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_gamma_plus_delta_is_a_straight_line_separation(method):
    tr = integrate_reduced(1.0, DELTA, DELTA, MU, DT, 300, method)
    np.testing.assert_allclose(tr.gamma, DELTA, rtol=1e-14)
    np.testing.assert_allclose(tr.rho, 1.0 + DELTA * tr.time, rtol=1e-6)
    assert np.all(tr.energy == 0.0)
    assert np.all(tr.relative_drift == 0.0)


@pytest.mark.parametrize("method", METHODS)
def test_gamma_minus_delta_collides_with_a_clear_error(method):
    with pytest.raises(ReducedDynamicsError, match="collide"):
        integrate_reduced(1.0, -DELTA, DELTA, MU, DT, 300, method)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"rho0": 0.0}, "rho0: must be > 0"),
    ({"rho0": -1.0}, "rho0: must be > 0"),
    ({"gamma0": 0.5}, r"gamma0: must satisfy \|gamma0\| <= delta"),
    ({"mu": 0.0}, "mu: must be"),
    ({"dt": 0.0}, "dt: must be"),
    ({"steps": 0}, "steps: must be"),
    ({"method": "euler"}, "method: must be one of discrete-gradient, rk4, rk45"),
])
def test_invalid_inputs_are_refused(kwargs, match):
    args = {"rho0": 1.0, "gamma0": 0.1, "delta": DELTA, "mu": MU, "dt": DT, "steps": 10,
            "method": "discrete-gradient"}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        integrate_reduced(**args)


def test_zero_delta_is_a_rigid_translation():
    tr = integrate_reduced(1.2, 0.0, 0.0, MU, DT, 50)
    np.testing.assert_array_equal(tr.rho, 1.2)
    np.testing.assert_array_equal(tr.gamma, 0.0)


def test_unconverged_solve_is_an_error_not_a_silent_result():
    with pytest.raises(ReducedDynamicsError, match="did not converge"):
        dg_step_scaled(1.3, 0.2, 0.016, tol=0.0, max_iter=2)
    with pytest.raises(ReducedDynamicsError, match="reduce dt"):
        dg_step_scaled(0.5, -0.55, 1.0)  # a scaled step of 1: far too coarse
