"""Sweeps: grid specification, profile axis and case ids, local pool vs Dask LocalCluster, resume, Ctrl-C
and a killed worker."""

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import OrderedDict
from pathlib import Path

import pytest

from dctctrl import params, profiles, sweep
from dctctrl.cli import main
from dctctrl.errors import InputError
from dctctrl.simulate import Options, Simulator

SMALL = dict(pressure="8MPa,10MPa", chamfer="+,-", variant="no-backlash", rtol=1e-6, atol=1e-8)
SMALL_ARGS = ["--pressure", "8MPa,10MPa", "--chamfer", "+,-", "--variant", "no-backlash", "--rtol", "1e-6",
              "--atol", "1e-8"]
TIMING = ("wall_s", "cpu_s", "worker")


def rows(folder):
    return sweep.read_rows(Path(folder) / sweep.SWEEP_CSV)[1]


def results(folder):
    """``{case_id: row without timing columns}``."""
    return {r["case_id"]: {k: v for k, v in r.items() if k not in TIMING} for r in rows(folder)}


# ----------------------------------------------------------------------------- grid


def test_pressure_ranges_lists_and_units():
    assert sweep.parse_pressures("1MPa:10MPa:10") == [k * 1e6 for k in range(1, 11)]
    assert sweep.parse_pressures("1MPa,2.5MPa") == [1e6, 2.5e6]
    assert sweep.parse_pressures("10bar:40bar:4") == [1e6, 2e6, 3e6, 4e6]
    # one grid point, one id, however it is spelled
    assert sweep.parse_pressures("1MPa:4MPa:3")[1] == sweep.parse_pressures("2500kPa")[0]
    assert sweep.parse_chamfers("+,-") == ["+", "-"]
    assert sweep.parse_variants("no-backlash,backlash") == ["no-backlash", "backlash"]


def test_default_grid_is_the_40_run_sweep_with_stable_ids():
    g = sweep.make_grid()
    cases = g.cases()
    assert len(cases) == 40 and len({c.case_id for c in cases}) == 40
    assert {c.variant for c in cases} == {"no-backlash", "backlash"} and {c.chamfer for c in cases} == {"+", "-"}
    assert [c.case_id for c in sweep.make_grid().cases()] == [c.case_id for c in cases]
    assert g.header()[:5] == ["case_id", "model", "variant", "pressure_pa", "chamfer"]
    assert [h for h in g.header() if h.startswith("clonk_")] == [
        "clonk_SH1_rad_s", "clonk_SH2_rad_s", "clonk_SH3_rad_s", "clonk_SH4_rad_s", "clonk_max_rad_s"]
    c = sweep.Case("m", "m.toml", "0123456789abcdef", "backlash", 2e6, "-", (("synchronizer.mu_static", 0.12),),
                   1e-8, 1e-10, engaged="cvodes")
    assert c.case_id == "backlash-2MPa-998581a04b"  # the hash scheme is part of the resume contract
    # the default engaged stage is another method, so its runs are other cases
    default = sweep.Case("m", "m.toml", "0123456789abcdef", "backlash", 2e6, "-",
                         (("synchronizer.mu_static", 0.12),), 1e-8, 1e-10)
    assert default.engaged == Options().engaged and default.case_id.startswith("backlash-2MPa-")
    assert default.case_id != c.case_id


def test_param_sweep_is_validated_against_the_parameter_file():
    g = sweep.make_grid(pressure="2MPa", chamfer="+", variant="no-backlash",
                        param=["synchronizer.mu_static=0.1,0.12", "synchronizer.mu_chamfer=0.05:0.15:3"])
    cases = g.cases()
    assert len(cases) == 6
    assert {dict(c.overrides)["synchronizer.mu_chamfer"] for c in cases} == {0.05, 0.1, 0.15}
    assert "synchronizer.mu_static" in g.header() and "synchronizer.mu_chamfer" in g.header()
    with pytest.raises(InputError, match=r"--param synchronizer\.mu_static=5: .*upper bound"):
        sweep.make_grid(param=["synchronizer.mu_static=0.1,5"])
    with pytest.raises(InputError, match=r"unknown parameter 'synchronizer\.mu_foo'"):
        sweep.make_grid(param=["synchronizer.mu_foo=1"])


@pytest.mark.parametrize("args, needle", [
    (["--pressure", "1MPa:10MPa"], "--pressure: cannot read range"),
    (["--pressure", "1MPa:10MPa:1"], "at least 2 points"),
    (["--pressure", "2MPa,2MPa"], "repeated value"),
    (["--pressure", "0Pa"], "must be positive"),
    (["--pressure", "3furlongs"], "--pressure: unknown pressure unit"),
    (["--pressure", "2MPa,,3MPa"], "--pressure: empty item"),
    (["--pressure", "60MPa"], "exceeds actuator.p_max = 12 MPa"),
    (["--pressure", ""], "--pressure: empty"),
    (["--pressure", "  "], "--pressure: empty"),
    (["--profile", ""], "--profile: empty"),
    (["--profile", "two_level,,ramp"], "--profile: empty item"),
    (["--profile", "two_level,two_level"], "--profile: repeated value"),
    (["--profile", "two_level,controllers/two_level.toml"], "is the same profile as 'two_level'"),
    (["--profile", "nosuchprofile"], "nosuchprofile: cannot read profile file"),
    (["--profile", "constant_2mpa", "--pressure", "2MPa"], "already in --pressure"),
    (["--chamfer", "+,x"], "--chamfer: chamfer alignment must be + or -"),
    (["--variant", "stiff"], "--variant: unknown variant 'stiff'"),
    (["--backlash", "--variant", "backlash"], "either --backlash or --variant"),
    (["--param", "synchronizer.mu_foo=1"], "--param synchronizer.mu_foo: unknown parameter"),
    (["--param", "synchronizer.mu_static=0.1,abc"], "'abc' is not a number"),
    (["--param", "synchronizer.mu_static=9"], "--param synchronizer.mu_static=9"),
    (["--param", "synchronizer.mu_static"], "write section.field=v1,v2"),
    (["--workers", "0"], "--workers"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], "--workers sets the local pool"),
    (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(args, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT_S", 1.0)
    out = tmp_path / "sweep"
    assert main(["sweep", *args, "--out", str(out)]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], cap.err
    assert not out.exists()


@pytest.mark.parametrize("text, needle", [
    ('kind = "piecewise_linear"\ntimes = [0.0, 0.01]\npressures = [6e6]\n', "profile.pressures"),
    ('kind = "piecewise_constant"\ntimes = [0.0, 0.01]\npressures = [6e6, 13e6]\n',
     "profile.pressures[1] = 13 MPa at t = 10 ms exceeds the line-pressure limit p_max = 12 MPa"),
    ('kind = "piecewise_constant"\ntimes = [0.0, 0.01]\npressures = [0, 0]\n', "never rises above 0 Pa"),
    ('kind = "two_level"\np_high = 8e6\nt_high = 0.01\n', "profile.p_low"),
])
def test_bad_profile_files_exit_2_naming_the_file_and_field(tmp_path, capsys, text, needle):
    bad = tmp_path / "bad_profile.toml"
    bad.write_text("[profile]\n" + text)
    out = tmp_path / "sweep"
    assert main(["sweep", "--profile", f"two_level,{bad}", "--out", str(out)]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert cap.out == "" and len(lines) == 1 and str(bad) in lines[0] and needle in lines[0], cap.err
    assert not out.exists()


def test_profile_axis_alone_or_with_pressures():
    g = sweep.make_grid(profile="two_level,ramp", chamfer="+,-", variant="no-backlash")
    assert g.pressures == [] and [n for n, _ in g.profiles] == ["two_level", "ramp"]  # no default pressures
    cases = g.cases()
    assert [(c.profile_name, c.chamfer) for c in cases] == [("two_level", "+"), ("two_level", "-"), ("ramp", "+"),
                                                           ("ramp", "-")]
    assert all(c.pressure_pa == c.profile.max_pressure() for c in cases)
    assert g.header()[:7] == ["case_id", "model", "variant", "pressure_pa", "profile", "profile_sha", "chamfer"]
    assert [p["name"] for p in g.describe()["profiles"]] == ["two_level", "ramp"]
    both = sweep.make_grid(pressure="2MPa,4MPa", profile="piecewise_linear,ramp")
    assert both.pressures == [2e6, 4e6] and len(both.cases()) == 4 * 2 * 2  # profiles x chamfers x variants
    # a constant profile file is a constant pressure: the same case as --pressure
    const = sweep.make_grid(profile="constant_2mpa", chamfer="+", variant="backlash")
    plain = sweep.make_grid(pressure="2MPa", chamfer="+", variant="backlash")
    assert const.profiles == [] and [c.case_id for c in const.cases()] == [c.case_id for c in plain.cases()]
    assert len(sweep.make_grid().cases()) == 40 and sweep.make_grid().profiles == []  # neither: the default


def test_case_ids_are_versioned_by_profile_and_old_ids_stay(tmp_path):
    """Constant pressures keep the original id (resume contract); other profiles hash their canonical dict."""
    base = dict(model="m", source="m.toml", model_sha="0123456789abcdef", variant="backlash", chamfer="-",
                overrides=(("synchronizer.mu_static", 0.12),), rtol=1e-8, atol=1e-10, engaged="cvodes")
    assert sweep.Case(**base, pressure_pa=2e6).case_id == "backlash-2MPa-998581a04b"  # unchanged by the profile axis
    prof = profiles.piecewise_constant([0.0, 0.01, 0.02], [8e6, 2e6, 2e6], source="a/opt.toml")
    case = sweep.Case(**base, pressure_pa=8e6, profile=prof, profile_name="opt")
    canonical = ('{"kind":"piecewise_constant","pressures":[8000000.0,2000000.0,2000000.0],'
                 '"times":[0.0,0.01,0.02]}')
    assert sweep.profile_key(prof) == canonical
    key = json.dumps(["v2", "0123456789abcdef", "backlash", canonical, "-", [["synchronizer.mu_static", "0.12"]],
                      "1e-08", "1e-10"])
    assert case.case_id == f"backlash-piecewise_constant-v2-{hashlib.sha256(key.encode()).hexdigest()[:10]}"
    # the content decides, not the file name, the source or the displayed pressure
    same = profiles.load_profile(_write(case.profile, tmp_path / "same.toml"))
    assert sweep.Case(**base, pressure_pa=1.0, profile=same, profile_name="other").case_id == case.case_id
    other = profiles.piecewise_constant([0.0, 0.01, 0.02], [8e6, 2e6, 2.000001e6])
    assert sweep.Case(**base, pressure_pa=8e6, profile=other).case_id != case.case_id
    as_table = profiles.table(prof.times, prof.pressures)  # the same pressures, another kind (another shape)
    assert sweep.Case(**base, pressure_pa=8e6, profile=as_table).case_id != case.case_id
    assert case.build_key[-1] == 3 and sweep.Case(**base, pressure_pa=2e6).build_key[-1] == 1


def _write(prof, path):
    path.write_text(prof.to_toml())
    return path


def test_profile_cases_reuse_a_simulator_only_of_their_shape(tmp_path, monkeypatch):
    """Same-shape profiles share one build (and give what a fresh simulator gives); another shape builds anew."""
    monkeypatch.setattr(sweep, "_SIMULATORS", OrderedDict())
    other = _write(profiles.piecewise_constant([0.0, 0.004, 0.008, 0.012], [9e6, 6e6, 6e6, 6e6]), tmp_path / "b.toml")
    g = sweep.make_grid(pressure="10MPa", profile=f"piecewise_constant,{other},two_level", chamfer="+",
                        variant="no-backlash", rtol=1e-6, atol=1e-8)
    a, b, two, const = sorted(g.cases(), key=lambda c: [str(other), "two_level", ""].index(c.profile_name)
                              if c.profile_name != "piecewise_constant" else -1)
    assert (a.profile.n_segments, b.profile.n_segments, two.profile.n_segments) == (4, 4, 2) and const.profile is None
    rows = {}
    for c in (a, b, two, const):
        rows[c.case_id] = sweep.run_case(c)
        assert rows[c.case_id]["status"] == "ok", rows[c.case_id]["status"]
    built = list(sweep._SIMULATORS.values())
    assert len(built) == 3 and all(s.accepts(c.run_profile) for s, c in zip(built, (b, two, const)))
    assert [s.profile.n_segments for s in built] == [4, 2, 1]
    fresh = Simulator(params.reference(), b.profile, "no-backlash", Options(rtol=1e-6, atol=1e-8)).run(+1)
    assert rows[b.case_id]["engagement_time_s"] == fresh.engagement_time_s
    assert rows[b.case_id]["clonk_max_rad_s"] == fresh.clonk().max_rad_s
    assert rows[b.case_id]["engagement_time_s"] != rows[a.case_id]["engagement_time_s"]  # it ran b, not a
    assert rows[b.case_id]["profile"] == str(other) and rows[b.case_id]["profile_sha"] == sweep.profile_sha(b.profile)


def test_no_second_bump_is_an_empty_cell_not_a_failed_row(tmp_path):
    """Regression: a run whose second-bump ratio is None (blocking took no time) was written as a failed row
    (float(None)). A real Result, with its blocking stage shrunk to zero length."""
    res = Simulator(params.reference(), profiles.constant(10e6), "no-backlash", Options(rtol=1e-6, atol=1e-8)).run(+1)
    full = sweep.result_columns(res)
    assert full["second_bump_ratio"] == res.second_bump_ratio() > 0
    stages = [dict(s, end_s=s["start_s"]) if s["name"] == "blocking" else s for s in res.stages]
    none = dataclasses.replace(res, stages=stages)
    assert none.second_bump_ratio() is None
    cols = sweep.result_columns(none)
    assert cols["second_bump_ratio"] is None
    assert {k: v for k, v in cols.items() if k != "second_bump_ratio"} == {
        k: v for k, v in full.items() if k != "second_bump_ratio"}
    # in the table: an empty cell in a row that is ok
    grid = sweep.make_grid(pressure="10MPa", chamfer="+", variant="no-backlash")
    case = grid.cases()[0]
    table = sweep._Table(tmp_path / sweep.SWEEP_CSV, grid.header(), {case.case_id})
    table.append({**case.fields(), **cols, "status": "ok"})
    table.close()
    (row,) = rows(tmp_path)
    assert row["status"] == "ok" and row["second_bump_ratio"] == "" and float(row["engagement_time_s"]) > 0
    assert "nan" not in sweep._report(grid, _summary(), [row])


def _summary():
    return {"counts": {"total": 1, "ok": 1, "failed": 0, "resumed": 0, "computed": 1}, "wall_s": 1.0,
            "runs_per_second": None, "workers": 1, "engine": "local", "worker_stats": []}


def test_missing_dask_is_a_clear_input_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    g = sweep.make_grid(**SMALL)
    with pytest.raises(InputError, match=r"pip install 'dctctrl\[dask\]'"):
        sweep.run_sweep(g, tmp_path / "s", scheduler="tcp://127.0.0.1:9")
    assert not (tmp_path / "s").exists()


def test_a_failing_case_is_a_row_not_an_exception():
    case = sweep.make_grid(**SMALL).cases()[0]
    bad = sweep.Case(case.model, case.source, case.model_sha, "stiff", case.pressure_pa, case.chamfer, (),
                     case.rtol, case.atol, case.model_toml)
    row = sweep.run_case(bad)
    assert row["status"].startswith("input error: variant must be one of") and row["case_id"] == bad.case_id
    assert "engagement_time_s" not in row and row["wall_s"] >= 0


# ----------------------------------------------------------------------------- execution


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "sweep"
    summary = sweep.run_sweep(sweep.make_grid(**SMALL), out, workers=2, progress=False)
    return out, summary


def test_local_pool_runs_the_grid_and_writes_the_results_folder(local_sweep):
    out, s = local_sweep
    assert s["counts"] == {"total": 4, "ok": 4, "failed": 0, "resumed": 0, "computed": 4}
    assert s["engine"] == "local" and s["workers"] == 2 and s["runs_per_second"] > 0
    assert sum(w["runs"] for w in s["worker_stats"]) == 4
    for name in ("sweep.csv", "summary.json", "sweep.png", "report.md"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["counts"]["ok"] == 4
    r = rows(out)
    assert len(r) == 4 and all(x["status"] == "ok" for x in r)
    t = {(x["pressure_pa"], x["chamfer"]): float(x["engagement_time_s"]) for x in r}
    assert 0.015 < t[("10000000.0", "+")] < t[("8000000.0", "+")] < 0.03  # higher pressure engages faster
    assert all(float(x["clonk_max_rad_s"]) == max(float(x[f"clonk_SH{k}_rad_s"]) for k in range(1, 5)) for x in r)


@pytest.mark.slow
def test_dask_local_cluster_gives_identical_results(local_sweep, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    out_local, _ = local_sweep
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR) as cluster:
        s = sweep.run_sweep(sweep.make_grid(**SMALL), tmp_path / "dask", scheduler=cluster.scheduler_address,
                            progress=False)
    assert s["engine"] == "dask" and s["workers"] == 2 and s["counts"]["ok"] == 4
    assert results(tmp_path / "dask") == results(out_local)  # every number, to the last digit


@pytest.mark.slow
def test_compiled_sweep_gives_identical_results(local_sweep, tmp_path):
    """Compiled stage functions on CasADi's CVODES are how, not what: the same case ids, every number to the last
    digit. Where they select the SUNDIALS loop (``integrators.stage_loop``) the ids say so, and the engagement
    times agree to the solver's tolerance (rtol 1e-6 here: 2.2e-4 measured)."""
    from dctctrl.integrators import stage_loop

    out_local, _ = local_sweep
    s = sweep.run_sweep(sweep.make_grid(**SMALL, compiled=True), tmp_path / "compiled", workers=1, progress=False)
    assert s["counts"]["ok"] == 4
    mine, theirs = results(tmp_path / "compiled"), results(out_local)
    if stage_loop(True) == "casadi":
        assert mine == theirs
        return
    assert not set(mine) & set(theirs)
    key = ("pressure_pa", "chamfer")
    by_case = {tuple(r[k] for k in key): r for r in theirs.values()}
    for r in mine.values():
        other = by_case[tuple(r[k] for k in key)]
        assert abs(float(r["engagement_time_s"]) / float(other["engagement_time_s"]) - 1) < 1e-3


def test_resume_recomputes_only_missing_failed_and_torn_rows(local_sweep, tmp_path):
    src, _ = local_sweep
    out = tmp_path / "resume"
    shutil.copytree(src, out)
    lines = (out / "sweep.csv").read_text().splitlines(keepends=True)
    header, data = lines[0], lines[1:]
    failed = data[1].rsplit(",", 1)[0] + ",solver error: pretend\n"
    torn = data[2][: len(data[2]) // 2]  # a crash in the middle of a write
    (out / "sweep.csv").write_text(header + data[0] + failed + torn)
    s = sweep.run_sweep(sweep.make_grid(**SMALL), out, workers=2, progress=False)
    assert s["counts"] == {"total": 4, "ok": 4, "failed": 0, "resumed": 1, "computed": 3}
    assert results(out) == results(src)
    assert (out / "sweep.csv").read_text().count("\n") == 5
    again = sweep.run_sweep(sweep.make_grid(**SMALL), out, progress=False)  # nothing left to do
    assert again["counts"]["computed"] == 0 and again["counts"]["resumed"] == 4 and again["engine"] is None


def test_profiles_added_to_an_old_pressure_sweep_resume_its_rows(local_sweep, tmp_path):
    """Old constant-pressure rows keep their ids: adding a --profile axis computes only the profile cases."""
    src, _ = local_sweep
    out = tmp_path / "mixed"
    shutil.copytree(src, out)
    s = sweep.run_sweep(sweep.make_grid(**SMALL, profile="two_level"), out, workers=1, progress=False)
    assert s["counts"] == {"total": 6, "ok": 6, "failed": 0, "resumed": 4, "computed": 2}
    old, new = results(src), results(out)
    assert all(new[k] == {**v, "profile": "", "profile_sha": ""} for k, v in old.items())
    shaped = [r for k, r in new.items() if k not in old]
    assert [r["profile"] for r in shaped] == ["two_level", "two_level"] and all("-v2-" in r["case_id"] for r in shaped)
    assert {r["chamfer"] for r in shaped} == {"+", "-"} and all(float(r["engagement_time_s"]) > 0 for r in shaped)
    header = sweep.read_rows(out / sweep.SWEEP_CSV)[0]
    assert header[3:6] == ["pressure_pa", "profile", "profile_sha"]
    assert "two_level" in (out / "report.md").read_text()


# ----------------------------------------------------------------------------- interruption

# the stop tests need runs still pending when the first row lands: 8 runs on 2 workers
STOP_N = 8
STOP_ARGS = ["--pressure", "7MPa,8MPa,9MPa,10MPa", *SMALL_ARGS[2:], "--workers", "2"]


def _start(out, cwd):
    # a runner that starts us in the background may have SIGINT ignored, and Python keeps an ignored
    # SIGINT ignored: give the child the default disposition, as a terminal would
    proc = subprocess.Popen([sys.executable, "-m", "dctctrl.cli", "sweep", *STOP_ARGS, "--out", str(out)],
                            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 90
    while not (out / "sweep.csv").exists() or len(rows(out)) < 1:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no run finished in 90 s"
        time.sleep(0.05)
    return proc


def _children(pid):
    """``{child pid: command line}`` of ``pid``, from /proc."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            found[int(entry.name)] = cmd
    return found


def _start_with_two_workers(out, cwd):
    proc = _start(out, cwd)
    workers = _pool_workers(proc.pid)
    assert len(workers) == 2, workers
    return proc, workers


def _pool_workers(pid):
    """The pool's worker processes: children of the multiprocessing fork server that ``pid`` started."""
    servers = [c for c, cmd in _children(pid).items() if "multiprocessing.forkserver" in cmd]
    return [w for s in servers for w in _children(s)]


def _running(pid):
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _check_stopped(proc, out, code, needle):
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "run the same command again to resume" in lines[0], stderr
    kept = rows(out)
    assert 1 <= len(kept) < STOP_N and all(r["status"] == "ok" for r in kept)
    assert f"{len(kept)} of {STOP_N} runs are kept" in lines[0]
    text = (out / "sweep.csv").read_text()
    assert text.endswith("\n") and text.count("\n") == len(kept) + 1  # whole rows only
    assert not (out / "summary.json").exists()
    return {r["case_id"]: r for r in kept}


def _resume_completes(out, kept, capsys):
    assert main(["sweep", *STOP_ARGS, "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["counts"] == {"total": STOP_N, "ok": STOP_N, "failed": 0, "resumed": len(kept),
                           "computed": STOP_N - len(kept)}
    final = {r["case_id"]: r for r in rows(out)}
    assert len(final) == STOP_N and all(final[k] == v for k, v in kept.items())  # finished rows untouched


@pytest.mark.slow
def test_ctrl_c_keeps_finished_runs_and_resume_completes(tmp_path, capsys):
    out = tmp_path / "sigint"
    proc = _start(out, tmp_path)
    proc.send_signal(signal.SIGINT)
    kept = _check_stopped(proc, out, 130, "interrupted: ")
    _resume_completes(out, kept, capsys)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the pool's workers")
@pytest.mark.slow
def test_sigterm_takes_ctrl_cs_path_and_stops_the_workers(tmp_path, capsys):
    out = tmp_path / "sigterm"
    proc, workers = _start_with_two_workers(out, tmp_path)
    proc.send_signal(signal.SIGTERM)
    kept = _check_stopped(proc, out, 130, "interrupted: ")
    deadline = time.monotonic() + 10
    while any(_running(w) for w in workers):
        assert time.monotonic() < deadline, "a worker outlived its stopped sweep"
        time.sleep(0.05)
    _resume_completes(out, kept, capsys)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the pool's workers")
@pytest.mark.slow
def test_killed_worker_keeps_finished_runs_and_resume_completes(tmp_path, capsys):
    out = tmp_path / "sigkill"
    proc, workers = _start_with_two_workers(out, tmp_path)
    os.kill(workers[0], signal.SIGKILL)
    kept = _check_stopped(proc, out, 3, "a worker process died")
    _resume_completes(out, kept, capsys)
