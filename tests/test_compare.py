"""``dctctrl compare``: the JSON contract, the report files, numbers against direct runs, bad input."""

import csv
import io
import json
import shutil
from contextlib import redirect_stdout

import numpy as np
import pytest

from dctctrl import compare, params, profiles, studies
from dctctrl.cli import main
from dctctrl.outdir import MARKER
from dctctrl.simulate import Simulator

PWL = profiles.CONTROLLERS_DIR / "piecewise_linear.toml"


def _front(cwd, entries, model="reference"):
    """A saved front where ``dctctrl optimize`` writes it, as ``_optimal_profiles`` reads it."""
    folder = cwd / "results" / "optimize" / f"{model}-no-backlash"
    folder.mkdir(parents=True)
    (folder / "front.json").write_text(json.dumps({"model": model, "variant": "no-backlash", "front": entries}))
    return folder


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One ``dctctrl compare --quick --json`` with a hand-written piecewise-linear profile posing as an optimum.

    About 30 s on two idle cores (36 engagements), so the tests that use it are ``slow``;
    :func:`test_small_plan_end_to_end` covers the same path in the quick subset.
    """
    cwd = tmp_path_factory.mktemp("compare")
    folder = _front(cwd, [])
    shutil.copy(PWL, folder / "T40ms.toml")
    (folder / "front.json").write_text(json.dumps({"model": "reference", "variant": "no-backlash", "front": [
        {"max_time_s": 0.04, "engagement_time_s": 0.035, "clonk_max_rad_s": 0.3,
         "predicted": {"engagement_time_s": 0.035, "clonk_max_rad_s": 0.3}, "verified": False,
         "profile": "T40ms.toml"}]}))
    mp = pytest.MonkeyPatch()
    mp.chdir(cwd)
    try:
        buf = io.StringIO()
        with redirect_stdout(buf):
            code = main(["compare", "--quick", "--json"])
    finally:
        mp.undo()
    assert code == 0
    data = json.loads(buf.getvalue())  # the whole stdout is one JSON object
    return cwd, cwd / "results" / "compare" / "reference", data


def _row(data, name, variant):
    (row,) = [r for r in data["profiles"] if r["name"] == name and r["variant"] == variant]
    return row


@pytest.mark.slow
def test_json_contract(quick):
    cwd, out, data = quick
    assert data["model"] == "reference"
    names = ["constant_2MPa", "constant_5MPa", "two_level", "optimal_T40ms"]
    assert [r["name"] for r in data["profiles"]] == [n for n in names for _ in compare.QUICK_VARIANTS]
    keys = {"name", "kind", "variant", "pressure_pa", "verified", "engagement_time_s", "clonk_max_rad_s",
            "clonk_sem_rad_s", "second_bump_ratio", "profile"}
    for r in data["profiles"]:
        assert keys <= set(r) and r["status"] == "ok"
        assert r["kind"] in ("constant", "step", "ramp", "two-level", "table", "optimal")
        assert r["variant"] in compare.VARIANTS
        assert (r["pressure_pa"] is not None) == (r["kind"] == "constant")
        assert (r["verified"] is not None) == (r["kind"] == "optimal")
        assert (r["clonk_sem_rad_s"] is not None) == (r["variant"] != "no-backlash")
        assert 0 < r["engagement_time_s"] < 0.2 and r["clonk_max_rad_s"] > 0
        # every row reruns from its own file in the results folder
        assert profiles.load_profile(cwd / r["profile"]).max_pressure() > 0
    assert _row(data, "two_level", "backlash")["kind"] == "two-level"
    assert _row(data, "constant_5MPa", "no-backlash")["pressure_pa"] == 5e6
    assert (out / MARKER).is_file() and json.loads((out / "summary.json").read_text()) == data


@pytest.mark.slow
def test_report_files(quick):
    _, out, data = quick
    for name in ("report.md", "plane.png", "pressures.png", "speeds.png", "compare.csv"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "compare.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(data["profiles"])
    assert {"engagement_time [s]", "clonk_max [rad/s]", "clonk_sem [rad/s]", "lockup_impulse [N m s]",
            "second_bump_ratio [-]"} <= set(rows[0])
    r = next(r for r in rows if r["name"] == "constant_2MPa" and r["variant"] == "no-backlash")
    assert float(r["clonk_max [rad/s]"]) == _row(data, "constant_2MPa", "no-backlash")["clonk_max_rad_s"]
    text = (out / "report.md").read_text()
    assert "lock-up impulse" in text and "second bump" in text and "optimal_T40ms" in text


@pytest.mark.slow
def test_constant_no_backlash_equals_a_direct_run(quick, simulator):
    _, _, data = quick
    for p_pa in compare.QUICK_PRESSURES_PA:
        row = _row(data, compare.constant_name(p_pa), "no-backlash")
        m = simulator("no-backlash").run(+1, profile=profiles.constant(p_pa)).measures()
        assert row["engagement_time_s"] == pytest.approx(m.engagement_time_s, rel=1e-12, abs=0)
        assert row["clonk_max_rad_s"] == pytest.approx(m.clonk_max_rad_s, rel=1e-12, abs=0)
        assert row["second_bump_ratio"] == pytest.approx(m.second_bump_ratio, rel=1e-12, abs=0)
        assert row["lockup_impulse_nms"] == pytest.approx(m.lockup_impulse_nms, rel=1e-12, abs=0)


@pytest.mark.slow
def test_ensemble_mean_and_sem(quick, simulator):
    _, _, data = quick
    row = _row(data, "constant_5MPa", "backlash")
    members = np.array(row["clonk_members_rad_s"])
    assert members.size == compare.QUICK_NEIGHBOURS == row["runs"]
    assert row["clonk_max_rad_s"] == pytest.approx(members.mean(), rel=1e-14)
    assert row["clonk_sem_rad_s"] == pytest.approx(members.std(ddof=1) / np.sqrt(members.size), rel=1e-12)
    # the members are the neighbours of dctctrl simulate --neighbours: the pressure scaled by 1 + k * 1e-5
    sim = simulator("backlash")
    for k in (0, 1):
        res = sim.run(+1, profile=profiles.constant(5e6).scaled(1 + k * studies.ENSEMBLE_STEP))
        assert members[k] == pytest.approx(res.clonk().max_rad_s, rel=1e-12)


@pytest.mark.slow
def test_optimal_profile_is_evaluated_as_optimal(quick):
    cwd, _, data = quick
    rows = [r for r in data["profiles"] if r["name"] == "optimal_T40ms"]
    assert [r["kind"] for r in rows] == ["optimal"] * len(compare.QUICK_VARIANTS)
    assert all(r["verified"] is False for r in rows)
    nb = _row(data, "optimal_T40ms", "no-backlash")
    assert profiles.load_profile(cwd / nb["profile"]) == profiles.load_profile(PWL)
    res = Simulator(params.reference(), profiles.load_profile(PWL), "no-backlash").run(+1)
    assert nb["clonk_max_rad_s"] == pytest.approx(res.clonk().max_rad_s, rel=1e-12)


def test_small_plan_end_to_end(ref, tmp_path, simulator):
    """Two profiles, no backlash and a 2-member backlash ensemble: rows, files, numbers against direct runs."""
    base = compare.make_plan(ref, [compare.OptimalProfile("opt", PWL, True)], quick=True, neighbours=2)
    keep = ("constant_5MPa", "opt")
    plan = compare.Plan(ref, tuple(e for e in base.entries if e.name in keep), 2, base.options, base.variants,
                        model_toml=base.model_toml)
    cmp = compare.run(plan, workers=2, progress=False)
    out = tmp_path / "out"
    s = compare.write_report(cmp, tmp_path, out)
    assert [(r["name"], r["variant"]) for r in s["profiles"]] == [(n, v) for n in keep for v in compare.QUICK_VARIANTS]
    assert all(r["status"] == "ok" for r in s["profiles"])
    c5, c5b, opt, _ = s["profiles"]
    assert c5["kind"] == "constant" and c5["pressure_pa"] == 5e6 and c5["verified"] is None
    assert opt["kind"] == "optimal" and opt["verified"] is True and opt["pressure_pa"] is None
    assert c5["clonk_sem_rad_s"] is None and c5b["clonk_sem_rad_s"] > 0
    assert opt["profile"] == str(out / "profiles" / "opt.toml")
    assert profiles.load_profile(tmp_path / "profiles" / "opt.toml") == profiles.load_profile(PWL)
    m = simulator("no-backlash").run(+1, profile=profiles.constant(5e6)).measures()
    assert c5["engagement_time_s"] == pytest.approx(m.engagement_time_s, rel=1e-12, abs=0)
    assert c5["clonk_max_rad_s"] == pytest.approx(m.clonk_max_rad_s, rel=1e-12, abs=0)
    members = np.array(c5b["clonk_members_rad_s"])
    assert c5b["clonk_sem_rad_s"] == pytest.approx(members.std(ddof=1) / np.sqrt(2), rel=1e-12)
    for name in ("report.md", "plane.png", "pressures.png", "speeds.png", "compare.csv", "summary.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "constant_5MPa against opt" in (tmp_path / "report.md").read_text()


def test_damped_evaluation_runs_the_damped_contacts(ref):
    plan = compare.make_plan(ref)
    jobs = [j for j in plan.jobs() if j.variant == "backlash-damped"]
    assert len(jobs) == len(plan.entries) * compare.DEFAULT_NEIGHBOURS
    assert all(j.case.variant == "backlash" and dict(j.case.overrides) == studies.DAMPED_CONTACTS for j in jobs)
    job = next(j for j in jobs if j.entry == "constant_10MPa" and j.member == 0)
    row = compare.run_job(job)
    res = Simulator(params.replace(ref, studies.DAMPED_CONTACTS), profiles.constant(10e6), "backlash").run(+1)
    assert row["status"] == "ok"
    assert row["clonk_max_rad_s"] == pytest.approx(res.clonk().max_rad_s, rel=1e-12)


def test_a_failed_run_is_a_failed_row(ref, tmp_path):
    base = compare.make_plan(ref, quick=True)
    entries = (base.entries[0],
               compare.Entry("too_low", "optimal", profiles.piecewise_linear([0.0, 0.01], [2e4, 2e4]), "test", True))
    plan = compare.Plan(ref, entries, 2, base.options, ("no-backlash",), model_toml=base.model_toml)
    cmp = compare.run(plan, workers=2, progress=False)
    ok, bad = cmp.rows
    assert ok["status"] == "ok" and ok["clonk_max_rad_s"] > 0
    assert bad["status"].startswith("solver error: no full engagement") and bad["clonk_max_rad_s"] is None
    s = compare.write_report(cmp, tmp_path, tmp_path)
    assert s["counts"] == {"rows": 2, "ok": 1, "failed": 1}
    assert "1 row(s) failed" in (tmp_path / "report.md").read_text()
    assert "no speeds figure" in (tmp_path / "report.md").read_text().lower()


def test_aggregate_keeps_the_members_that_ran():
    entry = compare.Entry("x", "constant", profiles.constant(2e6), "<memory>")
    runs = [{"member": k, "status": "ok", "engagement_time_s": 0.03, "clonk_max_rad_s": c, "second_bump_ratio": None,
             "lockup_impulse_nms": 1.0} for k, c in enumerate([1.0, 2.0, 4.0])]
    runs.append({"member": 3, "status": "solver error: boom"})
    row = compare.aggregate(entry, "backlash", runs)
    assert row["status"] == "1 of 4 runs failed: solver error: boom" and row["runs"] == 3
    assert row["clonk_max_rad_s"] == pytest.approx(7 / 3)
    assert row["clonk_sem_rad_s"] == pytest.approx(np.std([1, 2, 4], ddof=1) / np.sqrt(3))
    assert row["second_bump_ratio"] is None and row["pressure_pa"] == 2e6


@pytest.mark.parametrize("front, field", [
    ([{"verified": True, "profile": "bad.toml"}], "profile.kind"),
    ([{"verified": True}], "front[0].profile"),
    ([{"profile": "T.toml"}], "front[0].verified"),
    ("not a list", "'front'"),
])
def test_bad_optimal_input_is_exit_2_and_one_line(tmp_path, monkeypatch, capsys, front, field):
    folder = _front(tmp_path, [])
    (folder / "bad.toml").write_text('[profile]\nkind = "spline"\n')
    shutil.copy(PWL, folder / "T.toml")
    (folder / "front.json").write_text(json.dumps({"model": "reference", "front": front}))
    monkeypatch.chdir(tmp_path)
    assert main(["compare", "--quick", "--json"]) == 2
    err = capsys.readouterr()
    assert err.out == "" and len(err.err.strip().splitlines()) == 1 and field in err.err
    assert "Traceback" not in err.err
    assert not (tmp_path / "results" / "compare").exists()  # nothing half-written


@pytest.mark.parametrize("argv, needle", [
    (["compare", "no_such_model"], "no_such_model"),
    (["compare", "--neighbours", "1"], "--neighbours"),
    (["compare", "--workers", "0"], "--workers"),
    (["compare", "--bogus"], "--bogus"),
])
def test_bad_options_are_exit_2(tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and needle in err
    assert not (tmp_path / "results").exists()


def test_a_model_whose_p_max_is_below_a_default_pressure_is_exit_2(tmp_path, monkeypatch, capsys):
    model = tmp_path / "weak.toml"
    text = params.REFERENCE_MODEL.read_text()
    assert text.count("p_max = 1.2e7") == 1
    model.write_text(text.replace("p_max = 1.2e7", "p_max = 8e6"))
    monkeypatch.chdir(tmp_path)
    assert main(["compare", str(model)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "10 MPa" in err and "p_max" in err and str(model) in err
    assert not (tmp_path / "results").exists()


def test_neighbours_of_a_profile_at_the_pressure_limit_step_down():
    """Ensemble members scale the pressure up by 1e-5 per member, except where that would pass p_max."""
    p_max = params.reference().actuator.p_max
    at_limit, below = profiles.constant(p_max), profiles.constant(5e6)
    up = [studies.neighbour_factor(below, k, 16, p_max) for k in range(16)]
    down = [studies.neighbour_factor(at_limit, k, 16, p_max) for k in range(16)]
    assert up[0] == down[0] == 1.0 and all(f > 1 for f in up[1:]) and all(f < 1 for f in down[1:])
    assert max(at_limit.scaled(f).max_pressure() for f in down) <= p_max


def _check_row(name, kind, variant, t_s, clonk, sem):
    return {"name": name, "kind": kind, "variant": variant, "status": "ok", "engagement_time_s": t_s,
            "clonk_max_rad_s": clonk, "clonk_sem_rad_s": sem}


def test_backlash_checks_compare_with_the_constants_that_engage_no_faster():
    """Margins in combined standard errors against every constant of equal or longer no-backlash time."""
    rows = [_check_row("opt", "optimal", "no-backlash", 0.020, 0.2, None),
            _check_row("opt", "optimal", "backlash", 0.021, 2.0, 0.3),
            _check_row("fast", "constant", "no-backlash", 0.018, 1.5, None),  # faster: not compared
            _check_row("fast", "constant", "backlash", 0.019, 9.0, 0.4),
            _check_row("mid", "constant", "no-backlash", 0.030, 0.8, None),
            _check_row("mid", "constant", "backlash", 0.031, 4.0, 0.4),
            _check_row("slow", "constant", "no-backlash", 0.020, 0.3, None),  # equal time: compared
            _check_row("slow", "constant", "backlash", 0.021, 2.5, 0.4)]
    (check,) = compare.backlash_checks(rows)
    assert check["name"] == "opt" and check["variant"] == "backlash"
    assert check["nearest"]["name"] == "slow" and check["quietest"]["name"] == "slow"
    assert check["nearest"]["margin_se"] == pytest.approx(0.5 / 0.5)
    assert not check["beats_nearest"] and not check["beats_all"]
    rows[-1]["clonk_max_rad_s"] = 3.2  # 2.4 SE above the optimum: now both constants are beaten
    (check,) = compare.backlash_checks(rows)
    assert check["beats_nearest"] and check["beats_all"] and check["quietest"]["name"] == "slow"
    assert check["quietest"]["margin_se"] == pytest.approx(1.2 / 0.5)
    assert compare.backlash_checks(rows[:2])[0]["nearest"] is None  # no constant: nothing to beat


@pytest.mark.slow
def test_the_api_gives_the_command_lines_rows(quick, monkeypatch):
    """``dctctrl.compare(quick=True)`` on the saved front of ``dctctrl compare --quick``: the same rows."""
    from dctctrl import api

    cwd, _, data = quick
    monkeypatch.chdir(cwd)
    cmp = api.compare("reference", quick=True, variants=("no-backlash",), progress=False)
    assert [e.name for e in cmp.plan.entries] == ["constant_2MPa", "constant_5MPa", "two_level", "optimal_T40ms"]
    for row in cmp.rows:
        cli = _row(data, row["name"], "no-backlash")
        for key in ("kind", "verified", "engagement_time_s", "clonk_max_rad_s", "second_bump_ratio",
                    "lockup_impulse_nms"):
            assert row[key] == cli[key], (row["name"], key)
    cols = cmp.columns()
    assert cols["clonk_max [rad/s]"] == [r["clonk_max_rad_s"] for r in cmp.rows]
    assert len(cmp.plot().axes) == 1 and len(cmp.plot("pressures").axes) >= 4


def test_spread_figures_pair_each_row_with_the_nearest_slower_constant():
    """``--spread``: a row's figures over the sample, set member by member against the constant that engages
    no faster and is nearest in nominal time (not the faster 5 MPa, not the slower 2 MPa)."""
    def row(name, kind, t):
        return {"name": name, "kind": kind, "variant": "no-backlash", "status": "ok", "clonk_max_rad_s": 1.0,
                "engagement_time_s": t}

    rows = [row("constant_2MPa", "constant", 0.066), row("constant_3MPa", "constant", 0.045),
            row("constant_5MPa", "constant", 0.032), row("shaped", "table", 0.040)]
    clonk = {"shaped": [0.5, 0.9, 0.6], "constant_3MPa": [0.8, 0.7, 0.9], "constant_5MPa": [0.1, 0.1, 0.1],
             "constant_2MPa": [0.2, 0.2, 0.2]}
    runs = [{"entry": n, "variant": "no-backlash", "member": k, "status": "ok", "clonk_max_rad_s": c,
             "engagement_time_s": 0.04} for n, cs in clonk.items() for k, c in enumerate(cs)]
    runs.append({"entry": "shaped", "variant": "no-backlash", "member": 3, "status": "solver error: x"})
    compare.spread_figures(rows, runs, 4)
    fig = rows[3]["spread"]
    assert fig["baseline"] == "constant_3MPa" and fig["ok"] == 3 and fig["members"] == 4
    assert fig["paired"] == 3 and fig["beats_baseline_share"] == pytest.approx(2 / 3)
    assert fig["clonk_ratio_to_baseline"] == pytest.approx(2.0 / 2.4)
    assert fig["clonk_max_rad_s"]["mean"] == pytest.approx(2.0 / 3) and fig["clonk_max_rad_s"]["p90"] == \
        pytest.approx(np.percentile([0.5, 0.9, 0.6], 90))
    assert rows[0]["spread"]["baseline"] is None and rows[0]["spread"]["beats_baseline_share"] is None
