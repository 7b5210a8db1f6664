"""The shipped data by package name; the wheel, built from the checkout, installed in a fresh venv and run
from a folder outside the checkout.

The wheel tests are slow (a wheel build, a venv with dctctrl's dependencies from the
package index, and a few commands): ``pytest -m "not slow"`` skips them.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import dctctrl
from dctctrl import params, profiles, resources

ROOT = Path(__file__).resolve().parent.parent  # the checkout holding pyproject.toml
SOURCES = ("pyproject.toml", "README.md", "dctctrl", "models", "controllers", "experiments")


def _run(cmd, **kw):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


def _shipped():
    """The data files and experiments of the checkout, as paths inside the wheel."""
    files = [*ROOT.glob("models/*.toml"), *ROOT.glob("models/*.csv"), *ROOT.glob("controllers/*.toml"),
             *ROOT.glob("experiments/*.py")]
    return {f"dctctrl/{f.parent.name}/{f.name}" for f in files}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if not (ROOT / "pyproject.toml").is_file():
        pytest.skip("not run from a checkout")
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"  # a clean copy: no build/ or egg-info of the checkout can leak into the wheel
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(ROOT / name, src / name)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", base / "dist", src])
    (wheel,) = (base / "dist").glob("dctctrl-*.whl")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "MPLBACKEND")}
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", venv], env=env)
    _run([venv / "bin" / "python", "-m", "pip", "install", "-q", wheel], env=env)
    work = base / "work"
    work.mkdir()
    return wheel, venv, work, env


def test_the_shipped_data_is_found_by_package_name():
    assert (params.MODELS_DIR / "reference.toml").is_file() and params.REFERENCE_MODEL.is_file()
    assert {"table1_no_backlash.csv", "table1_backlash.csv"} <= {f.name for f in params.MODELS_DIR.iterdir()}
    assert profiles.resolve_profile("two_level") == profiles.CONTROLLERS_DIR / "two_level.toml"
    assert profiles.resolve_profile("two_level").is_file()
    for name in resources.experiment_names():
        __import__(f"dctctrl.experiments.{name}")
    if Path(dctctrl.__file__).resolve().is_relative_to(ROOT):  # a checkout: the top-level folders themselves
        assert params.MODELS_DIR.resolve() == ROOT / "models"
        assert profiles.CONTROLLERS_DIR.resolve() == ROOT / "controllers"
        assert resources.package_dir("dctctrl.experiments").resolve() == ROOT / "experiments"


@pytest.mark.slow
def test_the_wheel_holds_every_model_controller_and_experiment(installed):
    wheel = installed[0]
    names = set(zipfile.ZipFile(wheel).namelist())
    assert _shipped() <= names, sorted(_shipped() - names)
    assert {"dctctrl/models/reference.toml", "dctctrl/models/table1_no_backlash.csv",
            "dctctrl/models/table1_backlash.csv", "dctctrl/controllers/two_level.toml",
            "dctctrl/experiments/table1.py"} <= names


@pytest.mark.slow
def test_the_installed_package_loads_its_own_files(installed):
    _, venv, work, env = installed
    r = _run([venv / "bin" / "python", "-c",
              "import dctctrl, dctctrl.params as p, dctctrl.profiles as q, dctctrl.resources as r\n"
              "print(dctctrl.__file__); print(p.MODELS_DIR); print(q.CONTROLLERS_DIR)\n"
              "print(','.join(r.experiment_names()))"], cwd=work, env=env)
    *paths, names = r.stdout.strip().splitlines()
    for path in paths:
        assert Path(path).resolve().is_relative_to(venv.resolve()), path
    assert names.split(",") == sorted(Path(f).stem for f in _shipped() if f.startswith("dctctrl/experiments/")
                                      and not Path(f).stem.startswith("_"))


@pytest.mark.slow
@pytest.mark.parametrize("args", [["modes", "--json"], ["simulate", "--json"],
                                  ["simulate", "--profile", "two_level", "--json"],
                                  ["run", "table1", "--quick", "--json"]], ids=" ".join)
def test_commands_run_from_the_wheel(installed, args):
    _, venv, work, env = installed
    r = _run([venv / "bin" / "dctctrl", *args], cwd=work, env=env)
    data = json.loads(r.stdout)
    results = Path(work, data["results_dir"])
    assert results.is_dir() and (results / "summary.json").is_file() and (results / ".dctctrl-results").is_file()
    assert not results.resolve().is_relative_to(ROOT)


@pytest.mark.slow
def test_the_api_runs_from_the_wheel(installed):
    """The README's Python call, from a folder outside the checkout: the checkout's numbers and the shipped front."""
    _, venv, work, env = installed
    r = _run([venv / "bin" / "python", "-c",
              "import dctctrl; r = dctctrl.simulate('reference', '5MPa'); print(r.summary()['engagement_time_s'])\n"
              "f = dctctrl.saved_front('reference'); print(f.source); print(len(f.rows))"], cwd=work, env=env)
    t, source, rows = r.stdout.strip().splitlines()
    assert float(t) == pytest.approx(dctctrl.simulate("reference", "5MPa").engagement_time_s, rel=1e-9)
    assert Path(source).resolve().is_relative_to(venv.resolve())
    assert int(rows) == len(json.loads((ROOT / "controllers" / "optimal" / "reference" / "front.json").read_text())["front"])
