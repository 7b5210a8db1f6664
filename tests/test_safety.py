"""Safe outputs and inputs: results folders, experiment names, closed pipes, matplotlib's backend."""

import json
import os
import subprocess
import sys

import pytest

from dctctrl import outdir, resources, sweep
from dctctrl.cli import main

# every command, with the cheapest arguments; each refuses a foreign folder before any work
COMMANDS = {
    "modes": ["modes"],
    "bode": ["bode"],
    "simulate": ["simulate"],
    "calibrate": ["calibrate"],
    "sweep": ["sweep", "--pressure", "2MPa", "--chamfer", "+", "--variant", "no-backlash", "--workers", "1"],
    "bench": ["bench", "--quick"],
    "run": ["run", "table1", "--quick"],
}


def _one_error_line(capsys, *needles):
    err = capsys.readouterr()
    lines = err.err.strip().splitlines()
    assert len(lines) == 1, err.err
    assert "Traceback" not in err.err and all(n in lines[0] for n in needles), lines[0]
    return lines[0]


def _entries(folder):
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.parametrize("command", COMMANDS)
def test_a_foreign_folder_is_refused_and_kept(tmp_path, capsys, command):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes\n")
    assert main([*COMMANDS[command], "--out", str(mine)]) == 2
    _one_error_line(capsys, str(mine), outdir.MARKER)
    assert _entries(mine) == ["notes.txt"] and (mine / "notes.txt").read_text() == "my notes\n"
    assert _entries(tmp_path) == ["mine"]  # no temporary sibling left either


def test_a_foreign_default_results_folder_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    target = tmp_path / "results" / "modes" / "reference-no-backlash"
    target.mkdir(parents=True)
    (target / "notes.txt").write_text("x")
    assert main(["modes"]) == 2
    _one_error_line(capsys, "reference-no-backlash")
    assert _entries(target) == ["notes.txt"]


def test_a_file_in_place_of_the_folder_is_refused(tmp_path, capsys):
    f = tmp_path / "out"
    f.write_text("keep me")
    assert main(["modes", "--out", str(f)]) == 2
    _one_error_line(capsys, str(f), "not a folder")
    assert f.read_text() == "keep me"


def test_a_symlink_in_place_of_the_folder_is_refused(tmp_path, capsys):
    real = tmp_path / "real"
    real.mkdir()
    outdir.mark(real)
    (tmp_path / "link").symlink_to(real)
    assert main(["modes", "--out", str(tmp_path / "link")]) == 2
    _one_error_line(capsys, "link", "not a folder")
    assert _entries(real) == [outdir.MARKER]


def test_an_empty_folder_is_used_and_a_dctctrl_folder_is_replaced(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    assert main(["modes", "--out", str(out)]) == 0
    assert outdir.is_results_folder(out) and (out / "modes.csv").is_file()
    (out / "stale.csv").write_text("from an older run\n")
    assert main(["modes", "--out", str(out)]) == 0
    assert outdir.is_results_folder(out) and (out / "modes.csv").is_file() and not (out / "stale.csv").exists()
    assert _entries(tmp_path) == ["out"]


def test_a_folder_filled_during_the_run_is_not_replaced(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(outdir.InputError, match="not written by dctctrl"):
        with outdir.results_folder(out) as tmp:
            (tmp / "a.csv").write_text("1\n")
            out.mkdir()
            (out / "notes.txt").write_text("written meanwhile")
    assert _entries(out) == ["notes.txt"] and _entries(tmp_path) == ["out"]


def test_sweep_marks_its_folder_and_resumes_from_it(tmp_path):
    out = tmp_path / "sw"
    grid = sweep.make_grid(pressure="10MPa", chamfer="+", variant="no-backlash", rtol=1e-6, atol=1e-8)
    first = sweep.run_sweep(grid, out, workers=1, progress=False)
    assert first["counts"]["computed"] == 1 and outdir.is_results_folder(out)
    again = sweep.run_sweep(grid, out, workers=1, progress=False)
    assert again["counts"]["resumed"] == 1 and again["counts"]["computed"] == 0
    (out / outdir.MARKER).unlink()  # now it is someone else's folder
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(outdir.InputError, match="not written by dctctrl"):
        sweep.run_sweep(grid, out, workers=1, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# ----------------------------------------------------------------------------- dctctrl run NAME


def test_experiment_names_are_the_shipped_modules():
    names = resources.experiment_names()
    assert {"table1", "frequency_response", "fig2_fig4", "fig3_fig5", "chamfer_alignment", "mesh_nonlinearity",
            "convergence", "benchmark", "paper_speedup", "optimizer_benchmark", "robustness", "backlash_search",
            "spread_study", "spread_cost", "robust_solve", "member_oracle", "shift_to_shift"} == set(names)
    assert all(resources.EXPERIMENT_NAME.match(n) for n in names)


@pytest.fixture
def evil(tmp_path):
    """An experiment-shaped file outside the package that leaves a sentinel if it is ever executed."""
    sentinel = tmp_path / "EXECUTED"
    (tmp_path / "evil.py").write_text(
        f"open({str(sentinel)!r}, 'w').write('imported')\n"
        "def run(out, quick=False):\n    return {}\n")
    (tmp_path / "sub").mkdir()
    return tmp_path / "evil", sentinel


@pytest.mark.parametrize("form", ["absolute", "absolute.py", "relative", "dotdot", "name", "table1/../evil"])
def test_run_executes_only_shipped_experiments(evil, tmp_path, monkeypatch, capsys, form):
    path, sentinel = evil
    monkeypatch.chdir(tmp_path / "sub")
    arg = {"absolute": str(path), "absolute.py": f"{path}.py", "relative": "../evil", "dotdot": "../../evil",
           "name": "evil", "table1/../evil": "table1/../evil"}[form]
    if form == "name":
        monkeypatch.chdir(tmp_path)
    assert main(["run", arg, "--out", str(tmp_path / "out")]) == 2
    _one_error_line(capsys, "unknown experiment", "table1")
    assert not sentinel.exists()
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- stdout closed early


def _entry_point():
    return os.path.join(os.path.dirname(sys.executable), "dctctrl")


def test_closed_stdout_leaves_no_traceback(tmp_path):
    """``dctctrl simulate --json`` into a pipe whose reader is gone before anything is written."""
    r, w = os.pipe()
    os.close(r)  # the reader has gone: the first write gets EPIPE
    try:
        proc = subprocess.run([_entry_point(), "simulate", "--json", "--rtol", "1e-6", "--atol", "1e-8",
                               "--out", str(tmp_path / "sim")], stdout=w, stderr=subprocess.PIPE, text=True,
                              cwd=tmp_path)
    finally:
        os.close(w)
    assert proc.stderr == "" and proc.returncode == 141, proc.stderr
    assert json.loads((tmp_path / "sim" / "summary.json").read_text())["engagement_time_s"] > 0


def test_head_c_10_leaves_no_traceback(tmp_path):
    proc = subprocess.run(["bash", "-c", f"'{_entry_point()}' modes --json --out m 2>err.txt | head -c 10"],
                          capture_output=True, cwd=tmp_path)
    assert proc.stdout == b'{"model": '
    assert "Traceback" not in (tmp_path / "err.txt").read_text()


# ----------------------------------------------------------------------------- matplotlib backend


def _python(code, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip().splitlines()[-1]


def test_importing_the_library_keeps_the_callers_backend(tmp_path):
    code = ("import matplotlib; matplotlib.use('svg')\n"
            "import dctctrl.report, dctctrl.studies, dctctrl.sweep, dctctrl.cli\n"
            "import dctctrl.experiments.table1\n"
            "print(matplotlib.get_backend())")
    assert _python(code, tmp_path) == "svg"


def test_the_command_line_draws_with_agg(tmp_path):
    code = ("import matplotlib; matplotlib.use('svg')\n"
            "from dctctrl.cli import main\n"
            "assert main(['modes', '--out', 'm']) == 0\n"
            "print(matplotlib.get_backend())")
    assert _python(code, tmp_path).lower() == "agg"


def test_a_results_folder_under_a_file_is_bad_input(tmp_path, capsys):
    (tmp_path / "afile").write_text("keep me")
    assert main(["modes", "--out", str(tmp_path / "afile" / "sub")]) == 2
    _one_error_line(capsys, "afile", "not a folder")
    assert (tmp_path / "afile").read_text() == "keep me"
