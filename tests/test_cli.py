"""Command-line contract: JSON on stdout, result folders, exit code 2 with one line."""

import json
import subprocess
import sys


import pytest

from dctctrl import params
from dctctrl.cli import main

REF_TEXT = params.REFERENCE_MODEL.read_text()


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "dctctrl.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_modes_json_contract(tmp_path):
    out = tmp_path / "m"
    r = run_cli("modes", "--json", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)  # the whole stdout is one JSON object
    assert data["model"] == "reference" and data["variant"] == "no-backlash"
    assert data["rigid_body_modes"] == 1
    f = [m["frequency_hz"] for m in data["modes"]]
    assert len(f) == 13 and f == sorted(f)
    assert all(0 < m["damping_ratio"] < 0.1 and isinstance(m["dominant"], str) for m in data["modes"])
    for name in ("summary.json", "modes.csv", "mode_shapes.png", "report.md"):
        assert (out / name).stat().st_size > 0


def test_modes_backlash_reports_every_mode(tmp_path, capsys):
    assert main(["modes", "--backlash", "--json", "--out", str(tmp_path / "b")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["variant"] == "backlash" and data["rigid_body_modes"] == 1
    assert len(data["modes"]) == 21


def test_bode_writes_png_and_csv(tmp_path, capsys):
    out = tmp_path / "bode"
    assert main(["bode", "--csv", "--points", "60", "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["inputs"] == ["T_e", "T_sync"] and len(data["outputs"]) == 4
    lines = (out / "frequency_response.csv").read_text().splitlines()
    assert len(lines) == 61 and lines[0].startswith("f_hz,mag_omega_SH1_per_T_e")
    assert (out / "bode.png").stat().st_size > 0


def test_bode_line_pressure_input(tmp_path, capsys, ref):
    """``--input p_L``: the blocking stage's response; torques and pressure together in one call."""
    from dctctrl.pressure_linear import static_cone_torque_gain

    out = tmp_path / "bode_p"
    assert main(["bode", "--input", "T_e,p_L", "--csv", "--points", "50", "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["inputs"] == ["T_e", "p_L"] and len(data["outputs"]) == 4
    op = data["operating_point_p_L"]
    t0, t1 = op["blocking_window_s"]
    assert op["stage"] == "blocking" and op["pressure_pa"] == 2e6 and t0 < op["t_s"] < t1
    k_t = static_cone_torque_gain(ref)
    assert op["static_cone_torque_gain_nm_per_pa"] == pytest.approx(k_t)
    assert op["cone_torque_nm"] == pytest.approx(k_t * 2e6) and op["slip_rad_s"] > 0
    peak = data["clonk_band_peaks"]["omega_SH1/p_L"]
    assert peak["unit"] == "(rad/s)/Pa" and 300 <= peak["peak_in_clonk_band_hz"] <= 5000
    assert data["clonk_band_peaks"]["omega_SH1/T_e"]["unit"] == "(rad/s)/(N m)"
    header = (out / "frequency_response.csv").read_text().splitlines()[0].split(",")
    assert "mag_omega_SH1_per_T_e [(rad/s)/(N m)]" in header and "mag_omega_SH4_per_p_L [(rad/s)/Pa]" in header
    assert len(header) == 1 + 2 * 2 * 4
    assert (out / "bode.png").stat().st_size > 0 and "blocking stage" in (out / "report.md").read_text()


def test_calibrate_writes_a_valid_model(tmp_path, capsys):
    dest = tmp_path / "cal.toml"
    assert main(["calibrate", "--fit", "crank.k,damper.k", "--max-nfev", "20", "--out", str(tmp_path / "c"),
                 "--save-model", str(dest), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["fit"]) == {"crank.k", "damper.k"}
    p = params.load(dest)
    assert p.crank.k == pytest.approx(data["fit"]["crank.k"]["final"], rel=1e-5)
    # the prior weight is chosen by the stated criterion and reported with every weight tried
    from dctctrl.calibrate import PRIOR_GRID
    scan = data["prior_weight_scan"]
    assert [s["prior_weight"] for s in scan] == list(PRIOR_GRID[:len(scan)])
    assert data["prior_weight"] == scan[-1]["prior_weight"] and "0.1%" in data["prior_weight_criterion"]
    assert all(s["accepted"] == (s["max_abs_deviation"] <= 1e-3) for s in scan)
    # the fit searched inside the source ranges the reference states for both fields
    for n in ("crank.k", "damper.k"):
        lo, hi = data["fit"][n]["source_range"]
        assert data["fit"][n]["search_bounds"] == [pytest.approx(max(lo, params.bounds(p)[n][0])),
                                                   pytest.approx(min(hi, params.bounds(p)[n][1]))]


def _bad_profile(tmp_path):
    f = tmp_path / "bad_profile.toml"
    f.write_text('[profile]\nkind = "piecewise_linear"\ntimes = [0.0, 0.01, 0.01]\npressures = [1e6, 2e6, 3e6]\n')
    return str(f)


def _bad_model(tmp_path, old, new):
    assert old in REF_TEXT
    f = tmp_path / "bad.toml"
    f.write_text(REF_TEXT.replace(old, new, 1))
    return str(f)


@pytest.mark.parametrize("make_args, needle", [
    (lambda t: ["modes", "--frobnicate"], "unrecognized arguments"),
    (lambda t: ["nosuchcommand"], "invalid choice"),
    (lambda t: ["modes", str(t / "missing.toml")], "missing.toml"),
    (lambda t: ["modes", _bad_model(t, "[crank]", "[crankk]")], "crankk"),
    (lambda t: ["modes", _bad_model(t, "mass = 1600.0", "mass = -1600.0")], "vehicle.mass"),
    (lambda t: ["modes", _bad_model(t, "mass = 1600.0", "mass = nan")], "vehicle.mass"),
    (lambda t: ["modes", _bad_model(t, "mass = 1600.0", 'mass = "heavy"')], "vehicle.mass"),
    (lambda t: ["bode", "--fmin", "100", "--fmax", "10"], "--fmin"),
    (lambda t: ["bode", "--points", "-3"], "--points"),
    (lambda t: ["bode", "--fmax", "inf"], "--fmax"),
    (lambda t: ["calibrate", "--fit", "crank.kk"], "crank.kk"),
    (lambda t: ["calibrate", "--targets", str(t / "none.csv")], "none.csv"),
    (lambda t: ["run", "nosuchexperiment"], "nosuchexperiment"),
    (lambda t: ["simulate", "--pressure", "-1MPa"], "--pressure"),
    (lambda t: ["simulate", "--pressure", "20MPa"], "p_max"),
    (lambda t: ["simulate", "--pressure", "two"], "--pressure"),
    (lambda t: ["simulate", "--pressure", "nan"], "--pressure"),
    (lambda t: ["simulate", "--pressure", ""], "--pressure: cannot read pressure ''"),  # not the 2 MPa default
    (lambda t: ["simulate", "--profile", ""], "--profile: empty"),
    (lambda t: ["simulate", "--profile", _bad_profile(t)], "profile.times[2]"),
    (lambda t: ["simulate", "--profile", str(t / "nope.toml")], "nope.toml"),
    (lambda t: ["simulate", "--pressure", "2MPa", "--profile", "step"], "--profile"),
    (lambda t: ["simulate", "--chamfer", "x"], "--chamfer"),
    (lambda t: ["simulate", "--rtol", "-1"], "--rtol"),
    (lambda t: ["simulate", "--format", "xlsx"], "--format"),
    (lambda t: ["simulate", "--integrator", "rk4"], "--integrator"),
    (lambda t: ["compare", "--integrator", "exact-c"], "--integrator"),
    (lambda t: ["simulate", "--neighbours", "1"], "--neighbours"),
    (lambda t: ["simulate", _bad_model(t, "p_max = 1.2e7", "p_max = 1.2e9")], "actuator.p_max"),
    (lambda t: ["bode", "--input", "p_X"], "--input: unknown input 'p_X'"),
    (lambda t: ["bode", "--input", "T_e,,p_L"], "--input: unknown input ''"),
    (lambda t: ["bode", "--input", "p_L,p_L"], "--input"),
    (lambda t: ["bode", "--input", "p_L", "--pressure", "20MPa"], "p_max"),
    (lambda t: ["bode", "--input", "p_L", "--pressure", "0"], "--pressure"),
    (lambda t: ["bode", "--pressure", "3MPa"], "--pressure"),
    (lambda t: ["bode", _bad_model(t, "p_rate_max = 5.0e8", "p_rate_max = 5.0e12")], "actuator.p_rate_max"),
])
def test_bad_input_exits_2_with_one_line_and_no_results(tmp_path, capsys, make_args, needle):
    out = tmp_path / "results_here"
    args = make_args(tmp_path)
    args = args + ["--out", str(out)] if args[0] != "nosuchcommand" and "--frobnicate" not in args else args
    assert main(args) == 2
    err = capsys.readouterr()
    assert err.out == ""
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err.err
    assert not out.exists()


def test_bad_input_has_no_traceback_from_entry_point(tmp_path):
    r = run_cli("modes", _bad_model(tmp_path, "ratio = 1.3 ", "ratio = 30.0 "), cwd=tmp_path)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "gear1.ratio" in r.stderr and "bad.toml" in r.stderr
    assert r.stdout == ""


def test_failed_run_leaves_no_half_written_folder(tmp_path):
    from dctctrl import report
    target = tmp_path / "res"
    with pytest.raises(RuntimeError):
        with report.results_folder(target) as tmp:
            (tmp / "partial.csv").write_text("x\n")
            raise RuntimeError("solver died")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("experiment", ["table1", "frequency_response"])
def test_experiments_quick_mode(tmp_path, capsys, experiment):
    out = tmp_path / experiment
    assert main(["run", experiment, "--quick", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (out / "summary.json").exists()
    assert any(p.suffix == ".png" for p in out.iterdir()) and any(p.suffix == ".md" for p in out.iterdir())
    if experiment == "table1":
        assert summary["no-backlash"]["within_2pct"] == 13


def test_simulate_json_contract(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--pressure", "100bar", "--rtol", "1e-6", "--atol", "1e-8", "--format", "csv",
                 "--format", "mat", "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("model", "variant", "pressure_pa", "engagement_time_s", "stages", "lockup_impulse_nms",
                "second_bump_ratio", "clonk", "results_dir"):
        assert key in data, key
    assert data["pressure_pa"] == pytest.approx(10e6)
    assert len(data["clonk"]["elements_rad_s"]) == 4
    assert data["clonk"]["max_rad_s"] == pytest.approx(max(data["clonk"]["elements_rad_s"]))
    assert [s["name"] for s in data["stages"]][-1] == "engaged"
    assert data["engagement_time_s"] == pytest.approx(data["stages"][-1]["start_s"])
    for name in ("trajectories.npz", "trajectories.csv", "trajectories.mat", "engagement.png", "spectra.png",
                 "summary.json", "report.md"):
        assert (out / name).stat().st_size > 0
    import scipy.io
    mat = scipy.io.loadmat(out / "trajectories.mat")
    assert "omega_SH1" in mat and "t" in mat


def test_simulate_runs_a_profile_file_written_by_to_toml(tmp_path, capsys):
    """What an optimiser writes (Profile.to_toml) is what `dctctrl simulate --profile FILE` runs."""
    from dctctrl import profiles

    prof = profiles.piecewise_linear([0.0, 0.004, 0.012, 0.03], [9.5e6, 9.5e6, 5.25e6, 5.25e6])
    path = tmp_path / "optimum.toml"
    path.write_text(prof.to_toml())
    out = tmp_path / "sim"
    assert main(["simulate", "--profile", str(path), "--rtol", "1e-6", "--atol", "1e-8", "--out", str(out),
                 "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["profile"] == prof.to_dict() and data["pressure_pa"] == 9.5e6
    assert 0.01 < data["engagement_time_s"] < 0.05 and (out / "summary.json").exists()


def test_simulate_neighbours_reports_the_clonk_spread(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--pressure", "10MPa", "--rtol", "1e-8", "--atol", "1e-10", "--neighbours", "2",
                 "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    nb = data["neighbours"]
    assert nb["n"] == 2 and nb["pressure_step_rel"] == 1e-5
    assert nb["clonk_max_members_rad_s"][0] == data["clonk"]["max_rad_s"]
    # without backlash, runs 1e-5 apart in pressure stay together through the clonk window
    assert nb["horizon_ms"] is None
    assert nb["clonk_max_rad_s"]["std"] < 1e-3 * nb["clonk_max_rad_s"]["mean"]
    assert json.loads((out / "summary.json").read_text())["neighbours"] == nb
