"""Predictability after lock-up: the backlash rattle is chaotic; with damped contacts it converges.

The convergence target (10x tighter tolerances move the clonk < 5 %) holds for one
trajectory only where the post-lockup dynamics does not amplify small differences.
These tests pin down both sides with the real simulator: runs 1e-9 apart in line
pressure separate exponentially in the reference backlash model (so no tolerance can
fix its clonk to 5 %), stay together without backlash, and the backlash model with
damped contacts converges under tightening like the no-backlash one.
"""

import pytest

from dctctrl import params, profiles
from dctctrl import studies as E
from dctctrl.simulate import Options, Simulator

DEFAULT = Options()


def run(p, pressure, variant, options=DEFAULT):
    return Simulator(p, profiles.constant(pressure), variant, options).run(+1)


@pytest.fixture(scope="module")
def ref():
    return params.reference()


def shared_run(simulator, pressure, variant):
    """``run`` of the reference model on a shared simulator (the same result, one build)."""
    return simulator(variant, DEFAULT).run(+1, profile=profiles.constant(pressure))


def test_backlash_rattle_separates_neighbouring_runs_exponentially(simulator):
    a = shared_run(simulator, 10e6, "backlash")
    b = shared_run(simulator, 10e6 * (1 + E.PREDICTABILITY_STEP), "backlash")
    div = E.predictability(a, b)
    # the separation reaches 5 % of the clonk within the clonk window, growing at > 100 1/s
    assert div.horizon_s < 0.1 and div.lyapunov_1_s > 100, (div.horizon_s, div.lyapunov_1_s)


def test_without_backlash_neighbouring_runs_stay_together(simulator):
    a = shared_run(simulator, 10e6, "no-backlash")
    b = shared_run(simulator, 10e6 * (1 + E.PREDICTABILITY_STEP), "no-backlash")
    div = E.predictability(a, b)
    assert div.horizon_s == float("inf")
    # measured 1.1e-3 of the clonk at the end of the window (a slow growth at about 27 1/s, the
    # Lyapunov fit): far below the 5 % that defines the horizon, and far below the backlash case
    assert div.distance.max() < 1e-2 * a.clonk().max_rad_s
    assert abs(b.clonk().max_rad_s / a.clonk().max_rad_s - 1) < 1e-3


def test_backlash_with_damped_contacts_converges_under_tenfold_tightening(ref):
    p = params.replace(ref, E.DAMPED_CONTACTS)
    base = run(p, 10e6, "backlash", Options(rtol=1e-7, atol=1e-9))
    tight = run(p, 10e6, "backlash")
    assert abs(base.engagement_time_s / tight.engagement_time_s - 1) < 0.005
    c0, c1 = base.clonk(), tight.clonk()
    assert abs(c0.max_rad_s / c1.max_rad_s - 1) < 0.05
    assert all(abs(a / b - 1) < 0.05 for a, b in zip(c0.elements_rad_s, c1.elements_rad_s))
