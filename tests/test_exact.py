"""The exact engaged stage (dctctrl.exact) inside the simulator, against the CVODES engaged stage."""

from __future__ import annotations

import numpy as np
import pytest

from dctctrl import params, profiles
from dctctrl.errors import InputError
from dctctrl.simulate import Options, Simulator


def _runs(model, variant, pressure, **opts):
    p = params.load(params.MODELS_DIR / f"{model}.toml")
    return {m: Simulator(p, profiles.constant(pressure), variant, Options(engaged=m, **opts)).run(+1)
            for m in ("cvodes", "exact")}


@pytest.fixture(scope="module")
def no_backlash():
    return _runs("reference", "no-backlash", 2e6)


def test_engaged_method_is_checked():
    with pytest.raises(InputError, match="engaged-stage method"):
        Options(engaged="rk4")


def test_a_contact_without_lash_is_linear_and_matches_cvodes():
    """A mesh without lash is a plain spring-damper (``contact_force``): the exact stage keeps it in every
    mode's affine system. The other contacts still rattle; over the first 3 ms after lock-up (27 events) the
    propshaft speeds are within 1e-4 rad/s of CVODES's (measured 5e-6), and the energy audit closes."""
    p = params.replace(params.reference(), {"gear2.lash": 0.0})
    r = {m: Simulator(p, profiles.constant(10e6), "backlash", Options(post_lockup=0.003, engaged=m)).run(+1)
         for m in ("exact", "cvodes")}
    ex, cv = r["exact"], r["cvodes"]
    assert ex.engagement_time_s == cv.engagement_time_s and np.array_equal(ex.t, cv.t)
    assert ex.solver_stats["stages"]["engaged"]["events"] > 0
    after = ex.t > ex.engagement_time_s
    for name in ("omega_SH1", "omega_SH2", "omega_SH3", "omega_SH4"):
        assert np.max(np.abs(ex.signals[name][after] - cv.signals[name][after])) < 1e-4, name
    assert abs(ex.audit["residual_rel"]) < 1e-6


def test_no_backlash_run_matches_cvodes(no_backlash):
    """Same lock-up (the stages before it are the same code), same time base, same actuator, clonk within
    CVODES' own error at the default tolerances (7.7e-4 against rtol 1e-11), a closed energy audit."""
    cv, ex = no_backlash["cvodes"], no_backlash["exact"]
    assert ex.engagement_time_s == cv.engagement_time_s
    assert np.array_equal(ex.t, cv.t)
    assert abs(ex.clonk().max_rad_s / cv.clonk().max_rad_s - 1) < 2e-3
    for name in ("omega_T", "omega_e", "omega_SH4"):
        assert np.max(np.abs(ex.signals[name] - cv.signals[name])) < 1e-2
    assert np.max(np.abs(ex.signals["x_sleeve"] - cv.signals["x_sleeve"])) < 1e-9
    assert abs(ex.audit["residual_rel"]) < 1e-6
    stats = ex.solver_stats["stages"]["engaged"]
    assert stats["events"] == 0 and stats["modes"] == 1
    assert stats["loop_wall_s"] > 0 and stats["loop_cpu_s"] >= 0


@pytest.mark.slow
def test_no_backlash_engaged_stage_equals_converged_cvodes():
    """At rtol 1e-10 the exact engaged stage is within 1e-6 of CVODES at 1e-12 in clonk (CVODES at
    1e-10 itself is 3e-6 off at 10 MPa); the engagement time is the CVODES run's."""
    p = params.reference()
    ex = Simulator(p, profiles.constant(10e6), "no-backlash", Options(rtol=1e-10, atol=1e-12, engaged="exact")).run(+1)
    cv = Simulator(p, profiles.constant(10e6), "no-backlash",
                   Options(rtol=1e-12, atol=1e-14, engaged="cvodes")).run(+1)
    assert abs(ex.clonk().max_rad_s / cv.clonk().max_rad_s - 1) < 1e-6
    assert abs(ex.engagement_time_s / cv.engagement_time_s - 1) < 1e-6


@pytest.mark.slow
def test_backlash_rattle_matches_cvodes_before_it_decorrelates():
    """Damped contacts: the first 5 ms after lock-up (hundreds of contact events later the rattle is
    chaotic and single runs part) agree with CVODES to 1e-5 rad/s; the energy audit closes. At rtol 1e-11
    the largest difference is 1.2e-6 rad/s, on the gear P2; at 1e-10 CVODES' own error there is 0.7-1.1e-5."""
    r = _runs("reference_damped_contacts", "backlash", 2e6, rtol=1e-11, atol=1e-13, post_lockup=6e-3)
    cv, ex = r["cvodes"], r["exact"]
    assert np.array_equal(ex.t, cv.t)
    t_lock = cv.lockup["t_s"]
    early = (cv.t > t_lock) & (cv.t < t_lock + 5e-3)
    for name in ("omega_SH1", "omega_SH4", "omega_P2"):
        assert np.max(np.abs(ex.signals[name][early] - cv.signals[name][early])) < 1e-5
    stats = ex.solver_stats["stages"]["engaged"]
    assert stats["events"] > 10 and stats["modes"] > 1
    assert abs(ex.audit["residual_rel"]) < 1e-5


def test_pressure_step_after_lockup_splits_the_engaged_stage():
    """A line-pressure step 30 ms after lock-up (10 MPa: lock-up near 20 ms): the engaged stage runs in two
    chunks with the same setup; the time base, the actuator and the audit agree with CVODES."""
    p = params.reference()
    prof = profiles.step(10e6, 4e6, 0.05)
    r = {m: Simulator(p, prof, "no-backlash", Options(engaged=m)).run(+1) for m in ("cvodes", "exact")}
    cv, ex = r["cvodes"], r["exact"]
    assert cv.lockup["t_s"] < 0.05 < cv.t[-1]
    assert np.array_equal(ex.t, cv.t) and 0.05 in ex.t
    assert ex.engagement_time_s == cv.engagement_time_s
    assert np.max(np.abs(ex.signals["p_A"] - cv.signals["p_A"])) < 1e-3 * 1e7
    assert abs(ex.clonk().max_rad_s / cv.clonk().max_rad_s - 1) < 2e-3
    assert abs(ex.audit["residual_rel"]) < 1e-6
    assert ex.solver_stats["stages"]["engaged"]["modes"] == 1
