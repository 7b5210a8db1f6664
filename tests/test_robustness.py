"""Tests of the robustness experiment (``dctctrl run robustness``).

The domination predicate, the bisection and the front selection are checked on
hand-made numbers; the experiment itself in quick mode (about 10 s on two cores:
two parameter sets, each engagement 0.1-0.5 s).
"""

from __future__ import annotations

import csv
import importlib
import json

import pytest

from dctctrl import ocp, params
from dctctrl.errors import InputError

R = importlib.import_module("dctctrl.experiments.robustness")


@pytest.mark.parametrize("a, b, expected", [
    ((0.020, 0.2), (0.020, 0.3), True),    # as fast, quieter
    ((0.019, 0.3), (0.020, 0.3), True),    # faster, as loud
    ((0.019, 0.2), (0.020, 0.3), True),    # better in both
    ((0.020, 0.3), (0.020, 0.3), False),   # identical: neither is better
    ((0.021, 0.2), (0.020, 0.3), False),   # quieter but slower: a trade, not domination
    ((0.019, 0.4), (0.020, 0.3), False),   # faster but louder
    ((0.021, 0.4), (0.020, 0.3), False),   # worse in both
    ((float("nan"), 0.2), (0.020, 0.3), False),
])
def test_dominates(a, b, expected):
    assert ocp.dominates(*a, *b) is expected


def _model_time(p_pa):
    """The brief's fit of the constant-pressure engagement time: 9 ms + 111 ms MPa / p [s]."""
    return 9e-3 + 111e-3 * 1e6 / p_pa


def test_bisection_meets_the_tolerance_on_a_continuous_curve():
    target = _model_time(7.3e6)
    b = ocp.bisect_pressure(_model_time, target, 1e6, 12e6)
    assert b.converged
    assert abs(b.best[1] - target) <= ocp.TIME_RTOL * target
    assert b.best[0] == pytest.approx(7.3e6, rel=5e-3)
    assert b.trials[:2] == [(1e6, _model_time(1e6)), (12e6, _model_time(12e6))]


def test_bisection_closes_on_a_jump_across_the_target():
    # the engagement time drops by 2.5% at 7.7 MPa: no pressure has the target time
    def jumpy(p_pa):
        return _model_time(p_pa) - (0.6e-3 if p_pa >= 7.7e6 else 0.0)

    target = _model_time(7.7e6) - 0.3e-3
    b = ocp.bisect_pressure(jumpy, target, 1e6, 12e6)
    assert not b.converged
    assert b.low[1] > target > b.high[1]
    assert b.low[0] < 7.7e6 <= b.high[0]
    assert b.high[0] - b.low[0] <= ocp.BRACKET_RTOL * 12e6


def test_bisection_rejects_a_target_outside_the_bracket():
    with pytest.raises(InputError, match="no constant pressure in 1..12 MPa"):
        ocp.bisect_pressure(_model_time, 5e-3, 1e6, 12e6)


def _front(tmp_path, points, **top):
    data = {"model": "reference", "variant": "no-backlash", "front": points, **top}
    path = tmp_path / "front.json"
    path.write_text(json.dumps(data))
    return path


def _point(t_s, verified=True, name="a.toml"):
    return {"max_time_s": t_s, "engagement_time_s": t_s, "clonk_max_rad_s": 0.2, "verified": verified,
            "profile": name}


def test_front_optimum_picks_the_verified_point_closest_in_time(tmp_path):
    p = params.reference()
    path = _front(tmp_path, [_point(0.030, False, "unverified.toml"), _point(0.025, True, "near.toml"),
                             _point(0.040, True, "far.toml")])
    toml, point = R.front_optimum(p, path, 0.0316)
    assert toml == tmp_path / "near.toml" and point["engagement_time_s"] == 0.025


@pytest.mark.parametrize("points, top, match", [
    ([_point(0.03, False)], {}, "no verified point"),
    ([_point(0.03)], {"model": "other"}, "model = 'other'"),
    ([_point(0.03)], {"variant": "backlash"}, "variant = 'backlash'"),
    ([{"verified": True, "profile": "a.toml"}], {}, r"front\[0\].engagement_time_s"),
])
def test_front_optimum_errors(tmp_path, points, top, match):
    with pytest.raises(InputError, match=match):
        R.front_optimum(params.reference(), _front(tmp_path, points, **top), 0.03)


def test_front_optimum_missing_file(tmp_path):
    with pytest.raises(InputError, match="run dctctrl optimize first"):
        R.front_optimum(params.reference(), tmp_path / "front.json", 0.03)


def test_perturbations_scale_the_named_fields():
    p = params.reference()
    q = R.PERTURBATIONS[2].apply(p)  # friction +20%
    assert q.synchronizer.mu_dynamic == pytest.approx(1.2 * p.synchronizer.mu_dynamic)
    assert q.synchronizer.mu_static == pytest.approx(1.2 * p.synchronizer.mu_static)
    v = R.PERTURBATIONS[4].apply(p)  # viscosity -30%
    assert v.synchronizer.oil_viscosity == pytest.approx(0.7 * p.synchronizer.oil_viscosity)
    assert v.clutch2.drag_c == pytest.approx(0.7 * p.clutch2.drag_c)
    assert v.clutch2.drag_torque == p.clutch2.drag_torque
    assert [x.name for x in R.QUICK_PERTURBATIONS] == ["nominal", "friction+20%"]


def test_quick_run(tmp_path):
    s = R.run(tmp_path, quick=True)
    json.dumps(s)  # JSON-able, as cmd_run writes it
    for name in ("robustness.csv", "robustness.md", "robustness.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    names = list(s["constants"])
    assert names in (["constant"], ["constant-below", "constant-above"])
    with open(tmp_path / "robustness.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["perturbation"], r["constant"]) for r in rows] == [
        (pert, n) for pert in ("nominal", "friction+20%") for n in names]
    assert "engagement_time [ms]" in ",".join(rows[0]) and "clonk_max [rad/s]" in ",".join(rows[0])
    # the bisection: the constant matches the optimum's nominal engagement time within 0.1%, or,
    # where no constant pressure has that time, it has closed on the jump that straddles it
    target = s["optimum"]["engagement_time_s"]
    b = s["bisection"]
    if b["converged"]:
        assert abs(s["constants"]["constant"]["engagement_time_s"] - target) <= 1e-3 * target
    else:
        assert b["low"]["engagement_time_s"] > target > b["high"]["engagement_time_s"]
        assert b["high"]["pressure_pa"] - b["low"]["pressure_pa"] <= ocp.BRACKET_RTOL * 12e6
        assert "No constant pressure engages within 0.1%" in (tmp_path / "robustness.md").read_text()
    for r in s["rows"]:
        assert r["optimum_dominates"] == ocp.dominates(
            r["optimum"]["engagement_time_s"], r["optimum"]["clonk_max_rad_s"],
            r["constant"]["engagement_time_s"], r["constant"]["clonk_max_rad_s"])
    nominal = [r for r in s["rows"] if r["perturbation"] == "nominal"]
    assert all(r["optimum"]["engagement_time_change_rel"] == 0 for r in nominal)
    assert s["verdict"] in (tmp_path / "robustness.md").read_text()
