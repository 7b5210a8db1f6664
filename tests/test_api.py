"""The Python API (dctctrl.api): the same numbers as the command line, its arguments, its results' views."""

import io
import json
from contextlib import redirect_stdout

import matplotlib
import pytest

import dctctrl
from dctctrl import api, compare, params, profiles
from dctctrl.cli import main
from dctctrl.errors import InputError

matplotlib.use("Agg")

PWL = profiles.CONTROLLERS_DIR / "piecewise_linear.toml"
SHIPPED_FRONT = profiles.CONTROLLERS_DIR / "optimal" / "reference" / "front.json"


def _cli_json(argv) -> dict:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(argv) == 0
    return json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def five():
    """``dctctrl.simulate("reference", "5MPa")``, the call of the README."""
    return dctctrl.simulate("reference", "5MPa")


def test_simulate_equals_the_command_line(five, tmp_path):
    data = _cli_json(["simulate", "--pressure", "5MPa", "--json", "--out", str(tmp_path / "sim")])
    s = five.summary()
    assert data["engagement_time_s"] == s["engagement_time_s"]
    assert data["clonk"] == s["clonk"] and data["stages"] == s["stages"]
    assert data["lockup_impulse_nms"] == s["lockup_impulse_nms"]
    assert data == {**json.loads(json.dumps(s)), "results_dir": str(tmp_path / "sim")}


def test_simulate_options_equal_the_command_line(tmp_path):
    data = _cli_json(["simulate", "--profile", "two_level", "--chamfer", "-", "--rtol", "1e-7",
                      "--json", "--out", str(tmp_path / "sim")])
    s = dctctrl.simulate(None, "two_level", variant="no-backlash", chamfer="-", rtol=1e-7).summary()
    assert (s["variant"], s["chamfer"], s["solver"]["rtol"]) == ("no-backlash", "-", 1e-7)
    assert data["engagement_time_s"] == s["engagement_time_s"] and data["clonk"] == s["clonk"]


def test_workflow_modules_are_callable_and_keep_their_contents(five):
    from dctctrl.simulate import Simulator

    assert callable(dctctrl.simulate) and callable(dctctrl.optimize) and callable(dctctrl.compare)
    assert dctctrl.simulate.Simulator is Simulator and dctctrl.compare.make_plan is compare.make_plan
    assert isinstance(five, api.Engagement) and isinstance(five, dctctrl.simulate.Result)
    assert five.engagement_time_s == pytest.approx(0.0318, rel=0.02)  # about 9 ms + 111 ms MPa / 5 MPa


def test_profile_arguments(ref):
    assert api.load_profile("5MPa", ref) == profiles.constant(5e6)
    assert api.load_profile(5e6, ref) == profiles.constant(5e6)
    assert api.load_profile("two_level", ref) == profiles.load_profile(profiles.CONTROLLERS_DIR / "two_level.toml")
    assert api.load_profile(PWL, ref) == profiles.load_profile(PWL)
    prof = profiles.ramp(0.0, 4e6, 0.0, 0.02)
    assert api.load_profile(prof, ref) is prof
    assert api.load_model(ref) is ref and api.load_model("reference") == ref


@pytest.mark.parametrize("call, needle", [
    (lambda: dctctrl.simulate("reference", "5 MPax"), "profile"),
    (lambda: dctctrl.simulate("reference", "500MPa"), "p_max"),
    (lambda: dctctrl.simulate("reference", "two_levle"), "two_level"),
    (lambda: dctctrl.simulate("reference", " "), "empty"),
    (lambda: dctctrl.simulate("reference", "2MPa", chamfer="x"), "chamfer"),
    (lambda: dctctrl.simulate("reference", "2MPa", neighbours=1), "neighbours"),
    (lambda: dctctrl.simulate("reference", "2MPa", variant="lashy"), "variant"),
    (lambda: dctctrl.simulate("no_such_model", "2MPa"), "no_such_model"),
    (lambda: dctctrl.optimize("reference", 0.03, front=3), "--max-time or --front"),
    (lambda: dctctrl.compare("reference", ["no_such_profile"]), "no_such_profile"),
    (lambda: dctctrl.compare("reference", quick=True, variants=("wet",)), "variants"),
], ids=["pressure", "limit", "misspelt", "empty", "chamfer", "neighbours", "variant", "model", "optimize", "compare-profile",
        "compare-variant"])
def test_bad_input_raises_one_line(call, needle):
    with pytest.raises(InputError) as exc:
        call()
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_engagement_views(five, tmp_path):
    cols = five.columns()
    assert list(cols)[0] == "t" and set(five.signals) <= set(cols)
    assert {len(v) for v in cols.values()} == {len(five.t)}
    assert five.units["omega_S2"] == "rad/s"
    fig = five.plot()
    assert len(fig.axes) == 4 and fig.axes[0].get_ylabel() == "speed [rad/s]"
    assert len(five.plot("spectra").axes) == len(five.propshaft)
    with pytest.raises(InputError, match="kind"):
        five.plot("bode")
    files = five.write(tmp_path, formats=("npz", "csv"))
    for name in files:
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "summary.json").read_text())["clonk"] == five.summary()["clonk"]


def test_neighbours_give_the_clonk_spread():
    lines = []
    r = dctctrl.simulate("reference", "2MPa", variant="backlash", neighbours=2, progress=lines.append)
    nb = r.summary()["neighbours"]
    assert nb["n"] == 2 and len(lines) == 1 and lines[0].startswith("neighbour 1")
    assert nb["clonk_max_members_rad_s"][0] == r.clonk().max_rad_s


def test_saved_front_is_the_shipped_one(ref):
    front = dctctrl.saved_front("reference")
    data = json.loads(SHIPPED_FRONT.read_text())
    assert front.source.resolve() == SHIPPED_FRONT.resolve() and front.summary() == data
    cols = front.columns()
    assert list(cols["engagement_time_s"]) == [r["engagement_time_s"] for r in data["front"]]
    assert list(cols["predicted_clonk_max_rad_s"]) == [r["predicted"]["clonk_max_rad_s"] for r in data["front"]]
    assert cols["verified"].dtype == bool and len(front.baselines) == 6
    i = front.nearest(0.0318)
    assert front.rows[i]["max_time_s"] == pytest.approx(0.03177, abs=1e-4)
    assert front.profile(i) == profiles.load_profile(SHIPPED_FRONT.parent / data["front"][i]["profile"])
    fig = front.plot()
    assert fig.axes[0].get_xlabel() == "engagement time [ms]"
    with pytest.raises(InputError, match="already written"):
        front.write("x", "y")


def test_saved_front_of_other_parameters_is_refused(ref, tmp_path):
    other = params.replace(ref, {"propshaft.k_element": 1.01 * ref.propshaft.k_element})
    with pytest.raises(InputError, match="no optimal front saved"):
        api.saved_front(other, SHIPPED_FRONT)


def test_compare_profiles_join_the_default_set(ref):
    plan = compare.make_plan(ref, [], quick=True, extra=["ramp", str(PWL)])
    assert [e.name for e in plan.entries][-2:] == ["ramp", "piecewise_linear"]
    assert [e.kind for e in plan.entries][-2:] == ["ramp", "piecewise-linear"]
    with pytest.raises(InputError, match="used twice"):
        compare.make_plan(ref, [], quick=True, extra=["two_level"])
