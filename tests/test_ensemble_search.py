"""Tests of the backlash ensemble search (:mod:`dctctrl.ensemble_search`) and its study.

The release family, the candidates' bounds, the member sets and the margin are
checked by hand; the study (``dctctrl run backlash_search``) in quick mode, about
a minute on two cores (short backlash runs at the quick tolerances and a two-iteration polish).
"""

from __future__ import annotations

import csv
import importlib

import numpy as np
import pytest

from dctctrl import ensemble_search as S
from dctctrl import params, profiles, studies
from dctctrl.errors import InputError
from dctctrl.simulate import Simulator

B = importlib.import_module("dctctrl.experiments.backlash_search")


def test_release_profile_holds_ramps_at_the_slope_and_holds():
    prof = S.release_profile(9e6, 0.006, 2e6, 4e8)
    t = np.array([0.0, 0.003, 0.006, 0.006 + 7e6 / 4e8 / 2, 0.006 + 7e6 / 4e8, 0.1])
    assert np.allclose(prof.value(t), [9e6, 9e6, 9e6, 5.5e6, 2e6, 2e6], rtol=1e-12)
    assert prof.n_segments == 3
    flat = S.release_profile(3e6, 0.006, 4e6, 4e8)  # an end above the hold holds the hold
    assert flat.max_pressure() == flat.min_pressure() == 3e6
    with pytest.raises(InputError, match="slope"):
        S.release_profile(9e6, 0.006, 2e6, 0.0)


def test_candidates_keep_to_the_family_bounds_and_engage_within_the_bound():
    p = params.reference()
    a, bound = p.actuator, 0.03
    cands = S.candidates(p, bound, 3, "no-backlash", studies.QUICK_OPTIONS, seed=3)
    assert len({name for name, _ in cands}) == 3
    sim = Simulator(p, cands[0][1], "no-backlash", studies.QUICK_OPTIONS)
    for _, prof in cands:
        assert S.P_HIGH_FRACTION[0] * a.p_max <= prof.max_pressure() <= S.P_HIGH_FRACTION[1] * a.p_max
        assert S.T_HIGH_FRACTION[0] * bound <= prof.times[1] <= S.T_HIGH_FRACTION[1] * bound
        slope = (prof.pressures[1] - prof.pressures[2]) / (prof.times[2] - prof.times[1])
        assert slope <= a.p_rate_max * (1 + 1e-9) and prof.final_pressure() >= S.P_END_PA[0]
        if prof.times[1] < S.T_HIGH_FRACTION[1] * bound:  # the fit found a hold short enough
            t = sim.run(+1, profile=prof).engagement_time_s
            assert t <= S.TARGET_FRACTION * bound
            shorter = S.release_profile(prof.max_pressure(), prof.times[1] - 0.02 * bound,
                                        prof.final_pressure(), slope)
            assert sim.run(+1, profile=shorter).engagement_time_s > t  # a shorter hold engages later


def test_the_screened_members_are_not_the_reported_ones():
    """``first`` shifts the members: the search selects on members the report never reuses."""
    p = params.reference()
    prof = profiles.constant(5e6)
    nominal = [studies.neighbour_factor(prof, k, 16, p.actuator.p_max) for k in range(16)]
    screen = [studies.neighbour_factor(prof, k, S.SCREEN_FIRST + 8, p.actuator.p_max)
              for k in range(S.SCREEN_FIRST, S.SCREEN_FIRST + 8)]
    confirm = [studies.neighbour_factor(prof, k, S.CONFIRM_FIRST + 16, p.actuator.p_max)
               for k in range(S.CONFIRM_FIRST, S.CONFIRM_FIRST + 16)]
    assert not set(nominal) & set(screen) and not set(screen) & set(confirm) and not set(nominal) & set(confirm)
    cases = studies.ensemble(p, prof, "no-backlash", studies.QUICK_OPTIONS, 2, first=S.SCREEN_FIRST,
                             log_members=False)
    assert [c.pressure_pa for c in cases] == pytest.approx([5e6 * f for f in screen[:2]], rel=1e-15)


def test_margin_in_combined_standard_errors():
    a = S.Evaluation("a", profiles.constant(1e6), 0, 2.0, 0.3, 0.02, 0.02)
    b = S.Evaluation("b", profiles.constant(2e6), 0, 3.0, 0.4, 0.03, 0.03)
    assert S.margin_se(a, b) == pytest.approx(1.0 / 0.5)
    assert S.margin_se(b, a) == pytest.approx(-2.0)


@pytest.mark.slow
def test_quick_study(tmp_path):
    s = B.run(tmp_path, quick=True)
    (entry,) = s["bounds"]
    assert entry["constant"] == "constant_5MPa" and entry["constant_eval"]["members"] == 2
    assert entry["bound_s"] == pytest.approx(entry["constant_eval"]["engagement_time_s"], rel=0.01)
    best = entry["search_best"]
    assert best is not None and best["first_member"] == 0 and best["engagement_time_s"] <= entry["bound_s"]
    assert best["margin_se"] == pytest.approx(
        (entry["constant_eval"]["clonk_max_rad_s"] - best["clonk_max_rad_s"])
        / np.hypot(entry["constant_eval"]["clonk_sem_rad_s"], best["clonk_sem_rad_s"]))
    polished = entry["polished"]  # the no-backlash optimum from the search's best, with both contact models
    assert polished["no_backlash"]["solver_status"] and polished["damped"]["members"] == 2
    assert profiles.load_profile(tmp_path / polished["profile"]).kind == "piecewise_linear"
    # the reported profile reruns from its file, and every evaluation is in the CSV
    prof = profiles.load_profile(tmp_path / entry["profile"])
    assert prof.n_segments >= 1
    with open(tmp_path / "backlash_search.csv", newline="") as fh:
        stages = [r["stage"] for r in csv.DictReader(fh)]
    assert stages.count("screen") >= 2 and "report" in stages and "polished" in stages and stages[0] == "constant"
    assert (tmp_path / "backlash_search.png").stat().st_size > 0
    assert "significantly" in (tmp_path / "backlash_search.md").read_text()
