"""The stage loop in C on the system's SUNDIALS (dctctrl.sundials): analytic cases, and CasADi's CVODES."""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from dctctrl import params, profiles, sundials
from dctctrl.errors import SolverError
from dctctrl.integrators import StageODE
from dctctrl.simulate import Options, Simulator

pytestmark = pytest.mark.skipif(sundials.available() is not None,
                                reason=f"no SUNDIALS loop here: {sundials.available()}")

ZETA, OMEGA = 0.05, 2 * math.pi * 50.0  # damping ratio, rad/s


def oscillator() -> StageODE:
    """A damped oscillator ``x0'' + 2 zeta w x0' + w^2 x0 = 0`` (``w = p[0]``), a clock ``x2' = p[1] t``, and the
    quadrature of ``x0``."""
    x, t, p = ca.SX.sym("x", 3), ca.SX.sym("t"), ca.SX.sym("p", 2)
    w = p[0]
    ode = ca.vertcat(x[1], -2 * ZETA * w * x[1] - w ** 2 * x[0], p[1] * t)
    return StageODE("oscillator", x, p, t, ode, x[0])


def exact(t, x0=1.0):
    """State and quadrature of :func:`oscillator` from ``[x0, 0, 0]`` with ``p = [OMEGA, 1]``."""
    s, wd = ZETA * OMEGA, OMEGA * math.sqrt(1 - ZETA ** 2)
    e = np.exp(-s * t)
    pos = x0 * e * (np.cos(wd * t) + s / wd * np.sin(wd * t))
    vel = -x0 * e * (OMEGA ** 2 / wd) * np.sin(wd * t)
    quad = -(vel + 2 * ZETA * OMEGA * (pos - x0)) / OMEGA ** 2  # the ODE integrated once from rest
    return np.vstack([pos, vel, t ** 2 / 2]), quad


def test_the_loop_follows_the_analytic_solution_and_converges():
    dt, nb = 1e-4, 400
    t = dt * np.arange(1, nb + 1)
    x_ref, q_ref = exact(t)
    errors = []
    for rtol in (1e-6, 1e-8, 1e-10):
        stage = sundials.SundialsCvodes().build(oscillator(), dt, nb, rtol, rtol * 1e-2)
        X, Q = stage.grid(np.array([1.0, 0.0, 0.0]), np.array([OMEGA, 1.0]), nb)
        assert X.shape == (3, nb) and Q.shape == (1, nb)
        errors.append(max(np.max(np.abs(X[0] - x_ref[0])), np.max(np.abs(Q[0] - q_ref)) * OMEGA))
        # the time base: the clock state is t^2 / 2, which BDF integrates exactly
        assert np.max(np.abs(X[2] - x_ref[2])) < 1e-12
        assert stage.stats["calls"] == 1 and 0 < stage.stats["steps"] <= stage.stats["rhs_evals"]
        assert stage.stats["jac_evals"] > 0 and stage.stats["wall_s"] > 0
    assert errors[-1] < 1e-8
    # a hundredfold tighter tolerance: at least tenfold smaller errors
    assert errors[1] < errors[0] / 10 and errors[2] < errors[1] / 10


def test_advance_ends_where_the_grid_does():
    stage = sundials.SundialsCvodes().build(oscillator(), 1e-4, 50, 1e-10, 1e-12)
    x0, p = np.array([1.0, 0.0, 0.0]), np.array([OMEGA, 1.0])
    X, Q = stage.grid(x0, p, 50)
    x, q = stage.advance(x0, p, 50 * 1e-4)
    assert np.allclose(x, X[:, -1], rtol=1e-8, atol=1e-10) and np.allclose(q, Q[:, -1], rtol=1e-8, atol=1e-12)


def test_a_failed_integration_names_the_stage_and_the_time():
    stage = sundials.SundialsCvodes(max_num_steps=5).build(oscillator(), 1e-4, 400, 1e-10, 1e-12)
    with pytest.raises(SolverError, match=r"SUNDIALS CVODES failed in stage oscillator \(flag -1\) at"):
        stage.grid(np.array([1.0, 0.0, 0.0]), np.array([OMEGA, 1.0]), 400)


@pytest.mark.parametrize("rtol, clonk_tol, time_tol", [(1e-8, 2e-3, 2e-5), (1e-10, 1e-5, 1e-6)])
def test_an_engagement_agrees_with_casadi_cvodes(rtol, clonk_tol, time_tol):
    """Without backlash at 10 MPa: within CVODES' own error at the default tolerances (clonk 7.7e-4 against
    rtol 1e-11), and to 1e-5 / 1e-6 with both at rtol 1e-10; the energy audit closes as well as CasADi's
    (1.35e-6 of the input work at rtol 1e-8, 8.6e-9 at 1e-10)."""
    p = params.reference()
    o = Options(rtol=rtol, atol=rtol * 1e-2, engaged="cvodes")  # both phases of the engaged stage by CVODES too
    ref = Simulator(p, profiles.constant(10e6), "no-backlash", o).run(+1)
    res = Simulator(p, profiles.constant(10e6), "no-backlash", replace(o, integrator=sundials.SundialsCvodes())).run(+1)
    assert abs(res.clonk().max_rad_s / ref.clonk().max_rad_s - 1) < clonk_tol
    assert abs(res.engagement_time_s / ref.engagement_time_s - 1) < time_tol
    assert abs(res.audit["residual_rel"]) < 1.5 * abs(ref.audit["residual_rel"])
    assert res.solver_stats["total"]["steps"] > 0


def guarded_oscillator(*guards) -> StageODE:
    """:func:`oscillator` on the stage layer's parameters ``[w, t0]`` (``t0``: the chunk's start time, which the
    clock ``x2' = t0 + t`` reads), with the guards ``guards(x)``."""
    x, t, p = ca.SX.sym("x", 3), ca.SX.sym("t"), ca.SX.sym("p", 2)
    w = p[0]
    ode = ca.vertcat(x[1], -2 * ZETA * w * x[1] - w ** 2 * x[0], p[1] + t)
    return StageODE("oscillator", x, p, t, ode, x[0], ca.vertcat(*[g(x) for g in guards]))


def test_the_loop_stops_at_the_analytic_zero_of_a_guard():
    """Guards ``x0`` (decreasing through zero at the position's first zero) and ``x0 + 2`` (never zero)."""
    s, wd = ZETA * OMEGA, OMEGA * math.sqrt(1 - ZETA ** 2)
    t_zero = (math.pi - math.atan(wd / s)) / wd  # the first zero of exact()'s position
    dt = 1e-4
    stage = sundials.SundialsCvodes().build(guarded_oscillator(lambda x: x[0], lambda x: x[0] + 2), dt, 200,
                                            1e-10, 1e-12)
    assert stage.locates_events
    X, Q, event = stage.until_event(np.array([1.0, 0.0, 0.0]), np.array([OMEGA, 0.0]), dt * np.arange(1, 201))
    h, x_ev, q_ev, guard = event
    assert guard == 0 and abs(h - 1e-12 - t_zero) < 1e-10
    # the samples before the zero, and the state and quadrature just past it, are the exact solution's
    assert X.shape == (3, int(t_zero / dt)) and Q.shape == (1, X.shape[1])
    x_ref, q_ref = exact(np.append(dt * np.arange(1, X.shape[1] + 1), h))
    assert np.max(np.abs(X[0] - x_ref[0, :-1])) < 1e-8 and x_ev[0] <= 0
    assert abs(x_ev[0] - x_ref[0, -1]) < 1e-8 and abs(q_ev[0] - q_ref[-1]) < 1e-10


def test_a_chunk_goes_on_from_the_last_without_a_restart():
    """The second of two chunks goes on from the first's end: on the exact solution as a restarted one is, with
    fewer steps (CVODES restarts at order 1); after a chunk that ends at a profile breakpoint, the next starts anew
    and takes as many steps as a new stage."""
    dt, n = 1e-4, 60
    x0, times = np.array([1.0, 0.0, 0.0]), dt * np.arange(1, n + 1)
    x_ref, _ = exact(n * dt + times)

    def stage():
        return sundials.SundialsCvodes().build(guarded_oscillator(lambda x: x[0] + 2), dt, n, 1e-10, 1e-12)

    def on_exact(X):
        return np.max(np.abs(X[0] - x_ref[0])) < 1e-8 and np.max(np.abs(X[1] - x_ref[1])) < 1e-8 * OMEGA

    two = stage()
    X1, Q1, _ = two.until_event(x0, np.array([OMEGA, 0.0]), times)
    steps = two.stats["steps"]
    X2, Q2, _ = two.until_event(X1[:, -1], np.array([OMEGA, n * dt]), times)
    went_on = two.stats["steps"] - steps
    anew = stage()
    X3, _, _ = anew.until_event(X1[:, -1], np.array([OMEGA, n * dt]), times)
    assert on_exact(X2) and on_exact(X3) and went_on < anew.stats["steps"]
    X4, _, _ = two.until_event(X2[:, -1], np.array([OMEGA, 2 * n * dt]), times, at_break=True)
    before = two.stats["steps"]
    two.until_event(X4[:, -1], np.array([OMEGA, 3 * n * dt]), times)
    again = stage()
    again.until_event(X4[:, -1], np.array([OMEGA, 3 * n * dt]), times)
    assert two.stats["steps"] - before == again.stats["steps"]


@pytest.mark.parametrize("variant, model", [("no-backlash", "reference"), ("backlash", "reference_damped_contacts")])
def test_an_engagement_with_events_located_by_cvodes_agrees_with_the_re_integration(variant, model):
    """Every stage change of a compiled engagement, located by CVODES' root finding in the C loop, at the times
    CasADi's CVODES and Brent's method on a re-integration find (to 1e-7 s), through the same stages."""
    from dctctrl.integrators import Cvodes

    p = params.load(params.resolve_model(model))
    o = Options(rtol=1e-10, atol=1e-12, compiled=True, post_lockup=0.005)
    ref = Simulator(p, profiles.constant(5e6), variant, replace(o, integrator=Cvodes())).run(+1)
    res = Simulator(p, profiles.constant(5e6), variant, o).run(+1)
    assert [e["to"] for e in res.events] == [e["to"] for e in ref.events]
    assert max(abs(a["t_s"] - b["t_s"]) for a, b in zip(res.events, ref.events)) < 1e-7
    assert abs(res.audit["residual_rel"]) < 1e-6


def test_a_chunk_that_ends_at_a_pressure_jump_reads_no_pressure_past_it():
    """The event-scheduled profile's segments start with jumps at controller samples. A chunk that ends at one stops
    a rounding short of it, so no step reads the next segment (the breakpoint's own clock reading takes it, and at
    rtol 1e-10 the error test would fail down to steps of 1e-13 s). The same stages and engagement time as CasADi's
    CVODES (to 1e-7 relative)."""
    from dctctrl.integrators import Cvodes

    p, prof = params.reference(), profiles.load_profile(profiles.resolve_profile("event_scheduled"))
    o = Options(rtol=1e-10, atol=1e-12, compiled=True, post_lockup=0.01)  # its last segment starts after lock-up
    res = Simulator(p, prof, "no-backlash", o).run(+1)
    ref = Simulator(p, prof, "no-backlash", replace(o, integrator=Cvodes())).run(+1)
    assert [e["to"] for e in res.events] == [e["to"] for e in ref.events] and len(res.schedule) == 3
    assert abs(res.engagement_time_s / ref.engagement_time_s - 1) < 1e-7
