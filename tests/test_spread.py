"""The production spread: distribution files, seeded samples, refused members, and ``dctctrl spread``."""

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from dctctrl import params, spread
from dctctrl.errors import InputError

ENTRY = """
[[entry]]
name = "cone friction"
fields = ["synchronizer.mu_static", "synchronizer.mu_dynamic"]
mode = "scale"
distribution = "uniform"
low = 0.9
high = 1.1
source = "[plausible] test"
"""


def write(tmp_path, text, name="dist.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_shipped_distribution_holds_the_required_entries(ref):
    d = spread.load(spread.DEFAULT_SPREAD, ref)
    moved = {f for e in d.entries for f in e.fields}
    for f in ("synchronizer.mu_static", "synchronizer.mu_dynamic", "synchronizer.oil_viscosity", "chamfer",
              "actuator.regulator_gain", "actuator.regulator_offset", "actuator.command_delay", "gear2.lash",
              "sync2.lash", "gear2.mesh_c"):
        assert f in moved, f
    assert all(e.source.startswith("[") for e in d.entries)
    oil = next(e for e in d.entries if e.transform == "vogel")
    assert oil.factor(80.0) == 1.0 and oil.factor(60.0) > 1.0 > oil.factor(110.0)  # thinner when hot
    # the fit reproduces the data-sheet points it was made from (33 and 6.9 cSt against 10.5 at 80 degC)
    assert oil.factor(40.0) == pytest.approx(33 / 10.5, rel=0.01)
    assert oil.factor(100.0) == pytest.approx(6.9 / 10.5, rel=0.01)


def test_the_same_seed_gives_the_same_sample_and_a_prefix_of_a_larger_one(ref):
    d = spread.load(spread.DEFAULT_SPREAD, ref)
    a, b = d.sample(16, seed=7), d.sample(16, seed=7)
    assert a == b
    assert d.sample(4, seed=7) == a[:4]
    assert d.sample(4, seed=7, first=12) == a[12:]
    assert d.sample(16, seed=8) != a
    gains = np.array([m.draws["regulator gain"] for m in d.sample(400, seed=3)])
    assert gains.min() >= 0.95 and gains.max() <= 1.05 and abs(gains.mean() - 1.0) < 0.005
    chamfers = {m.chamfer for m in a}
    assert chamfers == {1, -1}


def test_members_apply_their_draws_to_the_nominal_values(ref):
    d = spread.load(spread.DEFAULT_SPREAD, ref)
    m = d.sample(1, seed=2)[0]
    q = d.member_params(ref, m)
    f = m.draws["cone friction"]
    assert q.synchronizer.mu_dynamic == pytest.approx(ref.synchronizer.mu_dynamic * f, rel=1e-15)
    assert q.synchronizer.mu_static == pytest.approx(ref.synchronizer.mu_static * f, rel=1e-15)
    assert q.actuator.command_delay == m.draws["command timing"]
    assert q.gear1.lash == q.gear2.lash == pytest.approx(ref.gear2.lash * m.draws["gear-mesh lash"])



def test_a_gearboxs_shifts_fix_every_entry_but_the_varied_ones(ref):
    d = spread.load(spread.DEFAULT_SPREAD, ref)
    m = d.sample(1, seed=2, first=5)[0]
    shifts = d.given(m, {"dog tooth landing": None, "oil temperature": 5.0, "chamfer alignment": None})
    drawn = shifts.sample(200, seed=9)
    gearbox = d.overrides(ref, m)
    for s in drawn:
        over = shifts.overrides(ref, s)
        # what the gearbox is (its lash, damping, regulator, friction, timing) is the member's, exactly
        for f in ("gear2.lash", "sync2.lash", "gear2.mesh_c", "actuator.regulator_gain", "synchronizer.mu_dynamic",
                  "actuator.command_delay"):
            assert over[f] == gearbox[f], f
        assert 0.2 <= s.draws["dog tooth landing"] <= 0.8
        t = m.draws["oil temperature"]
        assert max(60.0, t - 5) <= s.draws["oil temperature"] <= min(110.0, t + 5)
    assert {s.chamfer for s in drawn} == {1, -1}
    assert np.ptp([s.draws["dog tooth landing"] for s in drawn]) > 0.5
    # a distribution of one gearbox fixed everywhere reproduces that gearbox
    same = d.given(m, {}).sample(1, seed=3)[0]
    assert d.given(m, {}).overrides(ref, same) == gearbox and same.chamfer == m.chamfer
    with pytest.raises(InputError, match="no entry named 'oil temp'"):
        d.given(m, {"oil temp": 5.0})
    with pytest.raises(InputError, match="half-width of 'cone friction' must be positive"):
        d.given(m, {"cone friction": 0.0})

def test_a_drawn_set_outside_a_fields_range_is_refused_not_clipped(tmp_path, ref):
    """Each end of the range is a valid model, but friction scaled apart crosses mu_static >= mu_dynamic."""
    text = ENTRY.replace('["synchronizer.mu_static", "synchronizer.mu_dynamic"]', '["synchronizer.mu_dynamic"]') \
        .replace("low = 0.9", "low = 0.5").replace("high = 1.1", "high = 1.19")
    d = spread.load(write(tmp_path, text), ref)
    members = d.sample(200, seed=1)
    above = [m for m in members if ref.synchronizer.mu_dynamic * m.draws["cone friction"] > ref.synchronizer.mu_static]
    assert not above  # 1.19 keeps mu_dynamic below mu_static = 0.12: every member is valid
    text = text.replace("high = 1.19", "high = 1.3")
    with pytest.raises(InputError, match=r"dist\.toml: entry\[0\] 'cone friction': the range reaches 1\.3 - "
                                         r"\(synchronizer\.mu_dynamic = 0\.13\).*mu_static = 0\.12 is below "
                                         r"mu_dynamic = 0\.13"):
        spread.load(write(tmp_path, text), ref)
    # a truncated normal is checked at its ends too; a member drawn past a rule between entries is refused
    # each entry alone keeps mu_static >= mu_dynamic at its ends (0.115 < 0.12, 0.108 > 0.1); together they may not
    two = ENTRY.replace('["synchronizer.mu_static", "synchronizer.mu_dynamic"]', '["synchronizer.mu_dynamic"]') \
        .replace("high = 1.1", "high = 1.15") \
        + ENTRY.replace("cone friction", "static friction").replace(
            '["synchronizer.mu_static", "synchronizer.mu_dynamic"]', '["synchronizer.mu_static"]')
    d = spread.load(write(tmp_path, two), ref)
    bad = next(m for m in d.sample(200, seed=1)
               if ref.synchronizer.mu_static * m.draws["static friction"]
               < ref.synchronizer.mu_dynamic * m.draws["cone friction"])
    with pytest.raises(InputError, match=rf"member {bad.index} of the sample is refused: .*mu_static = .* is below "
                                         r"mu_dynamic"):
        d.member_params(ref, bad)


@pytest.mark.parametrize("change, message", [
    (('"synchronizer.mu_dynamic"]', '"synchronizer.mu_dynamic", "synchronizer.mu_sliding"]'),
     r"unknown field 'synchronizer\.mu_sliding'"),
    (('source = "[plausible] test"\n', ""), r"missing 'source'"),
    (("low = 0.9", "low = 0.1"), r"the range reaches 0\.1 .*synchronizer\.mu_dynamic = 0\.01 is below its lower bound"),
    (('distribution = "uniform"', 'distribution = "lognormal"'), r"distribution = 'lognormal' is not one of"),
    (('distribution = "uniform"', 'distribution = "normal"'), r"a normal distribution needs 'mean'"),
    (("low = 0.9", "low = 1.2"), r"low = 1\.2 must be below high = 1\.1"),
    (('mode = "scale"', 'mode = "scale"\nspan = 2'), r"unknown key 'span'"),
])
def test_bad_distribution_files_are_one_line_errors_naming_the_entry(tmp_path, ref, change, message):
    path = write(tmp_path, ENTRY.replace(*change))
    with pytest.raises(InputError, match=r"dist\.toml: entry\[0\]( 'cone friction')?: " + message):
        spread.load(path, ref)


def test_a_field_moved_by_two_entries_is_refused(tmp_path, ref):
    with pytest.raises(InputError, match="field 'synchronizer.mu_static' is moved by two entries"):
        spread.load(write(tmp_path, ENTRY + ENTRY.replace("cone friction", "again")), ref)


def test_statistics_pair_members_with_the_baseline(ref):
    d = spread.load(spread.DEFAULT_SPREAD, ref)
    plan = spread.Plan(ref, d, (spread.Item("a", None, "b"), spread.Item("b", None)), ("no-backlash",),
                       tuple(d.sample(4, 1)), 1)
    clonk = {"a": [1.0, 2.0, 3.0, 9.0], "b": [2.0, 1.0, 4.0, 5.0]}
    rows = [{"label": n, "evaluation": "no-backlash", "member": str(k), "status": "ok", "clonk_max_rad_s": str(c),
             "engagement_time_s": str(0.03 + 0.001 * k)} for n, cs in clonk.items() for k, c in enumerate(cs)]
    rows[3]["status"] = "solver error: x"  # member 3 of a failed: paired over members 0..2
    a, b = spread.statistics(plan, rows)
    assert a["ok"] == 3 and a["failed"] == [3] and a["paired"] == 3
    assert a["beats_baseline_share"] == pytest.approx(2 / 3)
    assert a["clonk_ratio_to_baseline"] == pytest.approx(2.0 / (7 / 3))
    c = b["clonk_max_rad_s"]
    assert (c["mean"], c["median"], c["p90"]) == (3.0, 3.0, pytest.approx(np.percentile([2, 1, 4, 5], 90)))
    assert c["sem"] == pytest.approx(np.std([2, 1, 4, 5], ddof=1) / 2)
    assert b["baseline"] is None and b["beats_baseline_share"] is None


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "dctctrl.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_spread_command_writes_every_run_and_resumes(tmp_path):
    """Two profiles, the constant of equal time as baseline, three members without backlash; then a resume."""
    out = tmp_path / "s"
    args = ("spread", "3MPa", "two_level", "--model-variant", "no-backlash", "--n", "3", "--seed", "5", "--out",
            str(out), "--json")
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    names = [p["name"] for p in s["profiles"]]
    assert names[:2] == ["constant_3MPa", "two_level"] and len(names) == 3  # + the equal-time constant
    two = next(p for p in s["profiles"] if p["name"] == "two_level")
    base = next(p for p in s["profiles"] if p["name"] == two["baseline"])
    assert base["kind"] == "constant"
    assert base["nominal_engagement_time_s"] == pytest.approx(two["nominal_engagement_time_s"], rel=0.01)
    assert s["counts"] == {"total": 9, "ok": 9, "failed": 0, "resumed": 0, "computed": 9}
    st = next(x for x in s["statistics"] if x["profile"] == "two_level")
    assert st["ok"] == 3 and st["paired"] == 3 and st["beats_baseline_share"] in (0.0, 1 / 3, 2 / 3, 1.0)
    c = st["clonk_max_rad_s"]
    assert c["min"] <= c["median"] <= c["p90"] <= c["max"] and c["n"] == 3
    with open(out / "spread.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9 and {r["member"] for r in rows} == {"0", "1", "2"}
    mine = [float(r["clonk_max_rad_s"]) for r in rows if r["label"] == "two_level"]
    assert math.isclose(np.mean(mine), c["mean"], rel_tol=1e-12)
    assert "actuator.regulator_gain" in rows[0] and "synchronizer.mu_dynamic" in rows[0]
    with open(out / "members.csv") as fh:
        members = list(csv.DictReader(fh))
    assert [m["member"] for m in members] == ["0", "1", "2"]
    for name in ("summary.json", "spread.png", "report.md"):
        assert (out / name).stat().st_size > 0
    again = run_cli(*args, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["counts"]["computed"] == 0


@pytest.mark.parametrize("args, message", [
    (("spread", "3MPa", "--n", "1"), "--n: '1': a spread needs at least 2 runs"),
    (("spread", "3MPa", "--model-variant", "rigid"), "--model-variant 'rigid' is not one of"),
    (("spread", "nowhere"), "PROFILE 'nowhere': not a pressure, a profile in controllers/ or a file"),
    (("spread", "30MPa"), "exceeds the line-pressure limit"),
    (("spread", "3MPa", "--spread", "missing.toml"), "missing.toml: cannot read distribution file"),
    (("spread", "two_level", "--baseline", "fast"), "--baseline: cannot read pressure 'fast'"),
    (("spread", "two_level", "--baseline", "30MPa"), "--baseline 30MPa (actuator.p_max of"),
    (("compare", "--spread", "1"), "--spread: '1': a spread needs at least 2 members (0: none)"),
    (("compare", "--spread", "2", "--spread-file", "missing.toml"), "missing.toml: cannot read distribution file"),
])
def test_spread_bad_input_is_exit_2_with_one_line(tmp_path, args, message):
    r = run_cli(*args, "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o").exists()


def test_a_bad_distribution_file_is_exit_2_naming_file_and_entry(tmp_path):
    path = write(tmp_path, ENTRY.replace('"synchronizer.mu_dynamic"]', '"synchronizer.nothing"]'))
    r = run_cli("spread", "3MPa", "--spread", str(path), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (f"error: {path}: entry[0] 'cone friction': unknown field 'synchronizer.nothing' "
                                f"(not a scalar parameter of {params.REFERENCE_MODEL})")


def test_a_profile_given_twice_runs_once_and_reports_under_both_names(ref):
    from dctctrl import profiles

    d = spread.load(spread.DEFAULT_SPREAD, ref)
    same = profiles.constant(4e6)
    plan = spread.make_plan(ref, [("a", same), ("b", profiles.constant(4e6, source="another file"))], d, n=2,
                            evaluations=("no-backlash",), baseline="none")
    assert [it.same_as for it in plan.items] == ["", "a"]
    assert plan.runs == 2 and len(plan.cases()) == 2
    rows = [{"label": "a", "evaluation": "no-backlash", "member": str(k), "status": "ok", "clonk_max_rad_s": "1.5",
             "engagement_time_s": "0.04"} for k in range(2)]
    a, b = spread.statistics(plan, rows)
    assert a["clonk_max_rad_s"] == b["clonk_max_rad_s"] and b["ok"] == 2


def test_the_python_call_is_the_command(tmp_path):
    """``dctctrl.spread(...)`` (the module is callable): the study's summary, columns and figure."""
    import dctctrl

    st = dctctrl.spread("reference", ["4MPa"], n=2, evaluations=("no-backlash",), baseline="none",
                        out=tmp_path / "s", workers=1, progress=False)
    s = st.summary()
    assert s["counts"]["ok"] == 2 and s["n"] == 2
    cols = st.columns()
    assert list(cols["profile"]) == ["constant_4MPa"] and cols["clonk_max_mean_rad_s"][0] == pytest.approx(
        s["statistics"][0]["clonk_max_rad_s"]["mean"])
    assert len(st.rows) == 2 and st.plot() is not None
