"""The line-pressure OCP: exact event sensitivities, a known optimum, bounds, and verification from the TOML."""

import json

import numpy as np
import pytest

from dctctrl import cli, ocp, params, profiles
from dctctrl.errors import InputError
from dctctrl.simulate import Simulator

REF = params.reference()


@pytest.fixture(scope="module")
def small():
    """A coarse OCP (6 knots over 1.15 x 32 ms)."""
    return ocp.EngagementOCP(REF, 0.032, ocp.HybridShooting(knots=6))


def test_shooting_sensitivities_match_central_differences(small):
    """d(lock-up time)/dP and d(clonk^2)/dP through every event against central differences (same sequence)."""
    P0 = np.array([0.8, 0.8, 0.7, 0.5, 0.4, 0.4])
    shot = small.shoot(P0, derivatives=True)
    assert len(shot.sequence) >= 7  # several stages and events are crossed
    for j in (0, 2, 3):
        h = 1e-3
        d = np.zeros(small.n)
        d[j] = h
        up, down = small.shoot(P0 + d, False), small.shoot(P0 - d, False)
        assert up.sequence == down.sequence == shot.sequence
        fd_t = (up.t_lock - down.t_lock) / (2 * h)
        fd_c = (up.clonk_sq - down.clonk_sq) / (2 * h)
        assert shot.d_t_lock[j] == pytest.approx(fd_t, rel=0.02, abs=1e-6)
        scale = np.max(np.abs(fd_c))
        assert np.max(np.abs(shot.d_clonk_sq[:, j] - fd_c)) < 0.03 * scale, (shot.d_clonk_sq[:, j], fd_c)


def test_shooting_reproduces_the_simulator_and_the_gramian_the_runs_clonk(small):
    P0 = np.full(small.n, 0.5)
    shot = small.shoot(P0, derivatives=False)
    res = Simulator(REF, small.profile(P0)).run(+1)
    assert shot.t_lock == res.engagement_time_s
    assert np.sqrt(shot.clonk_sq.max()) == pytest.approx(res.clonk().max_rad_s, rel=0.10)


@pytest.mark.slow
def test_minimum_time_is_p_max_throughout():
    """Known answer: the fastest engagement holds p_max from the command on (the rate limit is then idle)."""
    prob = ocp.EngagementOCP(REF, 0.02, ocp.HybridShooting(knots=5))
    sol = prob.solve(ocp.Objective("time", max_clonk_rad_s=100.0), np.full(5, 0.6), max_iter=40)
    times, knots = np.asarray(sol.profile.times), np.asarray(sol.profile.pressures)
    acting = times < sol.engagement_time_s + (times[1] - times[0])  # the knots that shape p_L before lock-up
    assert np.min(knots[acting]) > 0.99 * REF.actuator.p_max
    assert sol.engagement_time_s == pytest.approx(ocp.minimum_time(REF), rel=2e-3)


def test_objective_needs_its_bound():
    with pytest.raises(InputError, match="max_time_s"):
        ocp.Objective("clonk")
    with pytest.raises(InputError, match="kind"):
        ocp.Objective("fast")
    with pytest.raises(InputError, match="max_second_bump"):
        ocp.Objective("clonk", max_time_s=0.03, max_second_bump=-1.0)


def test_sleeve_force_peaks_and_their_sensitivities_match_central_differences():
    """The peak sleeve force in blocking, in dog indexing and up to lock-up (the second bump's numerator and
    denominator) and their derivatives: inside a phase (the sample moves with the phase start, or stays
    fixed after a knot) and at an event, against central differences of the simulated peaks."""
    prob = ocp.EngagementOCP(REF, 0.03177)
    P0 = np.full(prob.n, 0.5)
    P0[3:8], P0[10:] = 0.8, 0.2
    shot = prob.shoot(P0, forces=True)
    res = shot.result
    assert set(shot.forces) == {"blocking", "dog_indexing", "engagement"}
    ratio = shot.forces["dog_indexing"].value_n / shot.forces["blocking"].value_n
    assert ratio == pytest.approx(res.second_bump_ratio(), rel=1e-12)
    assert shot.forces["engagement"].value_n >= max(shot.forces["blocking"].value_n,
                                                     shot.forces["dog_indexing"].value_n)
    h = 1e-4
    for j in (1, 2, 6, 12):
        d = np.zeros(prob.n)
        d[j] = h
        up, down = prob.shoot(P0 + d, False).forces, prob.shoot(P0 - d, False).forces
        for name, g in shot.d_forces.items():
            fd = (up[name].value_n - down[name].value_n) / (2 * h)
            assert g[j] == pytest.approx(fd, rel=0.1, abs=5.0), (name, j, g[j], fd)


def test_bound_below_the_fastest_engagement_is_exit_2_and_one_line(capsys, tmp_path):
    code = cli.main(["optimize", "--max-time", "10ms", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "fastest engagement" in err[0] and f"{1e3 * ocp.minimum_time(REF):.4g} ms" in err[0]
    assert not (tmp_path / "o").exists()


def test_constant_of_time_inverts_the_engagement_time():
    p = ocp.constant_of_time(REF, 0.040, rtol=1e-3)
    t = ocp.constant_run(REF, p).engagement_time_s
    assert t == pytest.approx(0.040, rel=1e-3)


@pytest.mark.slow
def test_optimum_verified_and_reproduced_from_its_toml(tmp_path, capsys):
    """``dctctrl optimize --json``: the saved TOML re-simulates to the reported numbers, within the rate limit,
    and quieter than constant 5 MPa at its engagement time."""
    out = tmp_path / "opt"
    t5 = np.floor(1e5 * ocp.constant_run(REF, 5e6).engagement_time_s) / 1e5  # constant 5 MPa's time, 10 us below
    code = cli.main(["optimize", "--max-time", f"{1e3 * t5:.2f}ms", "--max-iter", "6", "--out", str(out),
                     "--json", "--no-progress"])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    pt = data["front"][0]
    assert set(pt) >= {"max_time_s", "engagement_time_s", "clonk_max_rad_s", "predicted", "verified", "profile"}
    prof = profiles.load_profile(pt["profile"])
    res = Simulator(REF, prof).run(+1)
    assert res.engagement_time_s == pt["engagement_time_s"]
    assert res.clonk().max_rad_s == pytest.approx(pt["clonk_max_rad_s"], rel=1e-12)
    assert res.engagement_time_s <= t5 * (1 + 1e-4)
    slopes = np.diff(prof.pressures) / np.diff(prof.times)
    assert np.max(np.abs(slopes)) <= REF.actuator.p_rate_max * (1 + 1e-6)
    assert pt["verified"] == (abs(pt["engagement_time_s"] / pt["predicted"]["engagement_time_s"] - 1) <= 0.02
                              and abs(pt["clonk_max_rad_s"] / pt["predicted"]["clonk_max_rad_s"] - 1) <= 0.10)
    five = next(b for b in data["baselines"] if b["pressure_pa"] == 5e6)
    assert pt["clonk_max_rad_s"] < 0.5 * five["clonk_max_rad_s"]
    for name in ("front.csv", "front.json", "front.png", "profiles.png", "report.md"):
        assert (out / name).is_file()


def test_shipped_front_is_of_the_reference_model_and_reproduces():
    """controllers/optimal/reference/: computed for the reference parameter values (digest), and every optimum
    re-simulated from its TOML engages when the front says (to 3e-5); the verified flags follow the 2%/10% rule."""
    from dctctrl import optimize
    from dctctrl.resources import package_dir

    folder = package_dir("dctctrl.controllers") / "optimal" / "reference"
    data = json.loads((folder / "front.json").read_text())
    assert data["model_sha256"] == optimize.model_digest(REF)
    assert len(data["front"]) >= 6
    for pt in data["front"]:
        prof = profiles.load_profile(folder / pt["profile"])
        res = Simulator(REF, prof).run(+1)
        # not to the bit: where the integration restarts (profile knots, chunk ends) and which components
        # enter CVODES's error norm move lock-up by what the default tolerances allow. Against converged
        # (rtol 1e-11) at the defaults: T31.77ms 3.8e-6; T65.86ms -1.8e-5 (-1.1e-5
        # with the energy quadratures as CVODES quadratures; as shipped -9.6e-6). Far inside verification's 2%.
        assert res.engagement_time_s == pytest.approx(pt["engagement_time_s"], rel=3e-5, abs=0)
        assert res.engagement_time_s <= pt["max_time_s"] * (1 + 1e-4)
        pred = pt["predicted"]
        ok = (abs(pt["engagement_time_s"] / pred["engagement_time_s"] - 1) <= ocp.TIME_TOL
              and abs(pt["clonk_max_rad_s"] / pred["clonk_max_rad_s"] - 1) <= ocp.CLONK_TOL)
        assert pt["verified"] == ok


@pytest.mark.parametrize("argv, needle", [
    (["--max-time", "abc"], "--max-time"),
    (["--max-time", "-5ms"], "--max-time"),
    (["--max-time", "40ms", "--front", "3"], "either --max-time or --front"),
    (["--knots", "0"], "--knots"),
    (["--max-iter", "x"], "--max-iter"),
    (["--workers", "0"], "--workers"),
    (["--max-second-bump", "0"], "--max-second-bump"),
    (["--max-sleeve-force", "nan"], "--max-sleeve-force"),
])
def test_bad_optimize_options_are_exit_2_and_one_line(capsys, tmp_path, argv, needle):
    code = cli.main(["optimize", *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "o").exists()


def test_gauss_newton_model_is_the_shooting_to_first_order():
    """The trust region's model of a knot step (the linearised lock-up state in the Gramian's quadratic form, the
    linearised lock-up time) equals the shooting at zero step, and its slope is the shooting's exact gradient."""
    prob = ocp.EngagementOCP(REF, 0.03164, ocp.HybridShooting(knots=6))
    shot = prob.shoot(np.full(6, 0.5))
    clonk_sq, slope, t_lock = prob.model(shot, np.zeros(6))
    assert np.allclose(clonk_sq, shot.clonk_sq, rtol=1e-10) and t_lock == shot.t_lock
    assert np.allclose(slope, shot.d_clonk_sq, rtol=1e-10, atol=1e-14)
