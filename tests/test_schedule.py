"""Event-scheduled commands, the regulator's static error and the command's timing: physics of the input side.

* the detector sees each sensed event within one sample period of the true stage change it stands for;
* under a friction change, an event-scheduled command switches after the same physical event, while the
  time-scheduled command of the same nominal shape switches before it;
* the line pressure the actuator receives is ``gain * command + offset`` on the command's clock ``t - delay``;
* a simulator runs another parameter set of its structure exactly as a fresh build does.
"""

import numpy as np
import pytest

from dctctrl import params, profiles
from dctctrl.errors import InputError
from dctctrl.simulate import Simulator

TS = 1e-3  # the controller's sample period [s]


def scheduled(*segments, delay_samples=1, source="<test>"):
    return profiles.from_dict({"kind": "event_scheduled", "sample_period": TS, "delay_samples": delay_samples,
                               "segments": [{"times": [0.0], "pressures": ["5MPa"]}, *segments]}, source=source)


def event_time(res, name):
    return next(e["t_s"] for e in res.events if e["name"] == name)


@pytest.fixture(scope="module")
def sim4(ref):
    """One build for every four-segment event-scheduled command of this file (no backlash)."""
    prof = scheduled({"start": "fork_position", "above": 0.003, "times": [0.0], "pressures": ["4MPa"]},
                     {"start": "slip", "below": 1.0, "times": [0.0], "pressures": ["4MPa"]},
                     {"start": "fork_position", "above": 0.00612, "times": [0.0], "pressures": ["4MPa"]})
    return Simulator(ref, prof), prof


def test_detections_lie_within_one_sample_period_of_the_stage_changes(ref, sim4):
    """Fork at the ring gap = cone contact; sensed slip near zero = cone lock; fork at the gear gap = dog contact."""
    sim, prof = sim4
    res = sim.run(profile=prof)
    sy = ref.synchronizer
    assert (sy.ring_gap, sy.gear_gap) == (0.003, 0.00612)
    truth = [event_time(res, "cone contact"), event_time(res, "slip zero"), event_time(res, "dog contact")]
    assert [d["segment"] for d in res.schedule] == [1, 2, 3]
    for d, t_true in zip(res.schedule, truth):
        assert 0.0 <= d["t_detected_s"] - t_true <= TS, (d, t_true)
        k = d["t_detected_s"] / TS
        assert abs(k - round(k)) < 1e-9  # a sample instant of the controller
        assert d["t_start_s"] == pytest.approx(d["t_detected_s"] + TS, abs=1e-12)  # held back one period
    # the command is the first segment's until the first start, then each segment's own
    p_L = res.signals["p_L"]
    first = res.schedule[0]["t_start_s"]
    assert np.all(p_L[res.t < first - 1e-9] == 5e6) and np.all(p_L[res.t > first + 1e-9] == 4e6)


def _slip_at(res, t):
    return float(np.interp(t, res.t, np.abs(res.signals["slip"])))


def _first_below(res, signal, level):
    return float(res.t[np.argmax(res.signals[signal] <= level)])


def test_an_event_schedule_follows_the_physical_event_when_friction_moves_it(ref):
    """Cone friction -20% synchronizes later. The release keyed to the sensed slip (3 rad/s) comes when the gear
    is nearly synchronized at nominal and at low friction; the same release at its nominal time, scheduled on
    the clock, comes while the low-friction cone still slips at three times that."""
    level = 3.0
    prof = scheduled({"start": "slip", "below": level, "times": [0.0], "pressures": ["2MPa"]})
    sim = Simulator(ref, prof)
    nominal = sim.run(profile=prof)
    t_release = nominal.schedule[0]["t_start_s"]
    timed = profiles.step("5MPa", "2MPa", t_release)
    assert np.array_equal(timed.value(nominal.t), nominal.signals["p_L"])  # the same command at nominal
    low = params.replace(ref, {"synchronizer.mu_dynamic": 0.08, "synchronizer.mu_static": 0.096})
    event_low = sim.run(profile=prof, params=low)
    timed_low = Simulator(low, timed).run()
    for res in (nominal, event_low):  # the sensed crossing, seen at the next sample, acted on one later
        d = res.schedule[0]
        assert 0.0 <= d["t_detected_s"] - _first_below(res, "slip_sensed", level) <= TS
        assert _slip_at(res, d["t_start_s"]) < 2 * level
    assert event_low.schedule[0]["t_start_s"] > t_release + 2e-3  # friction moved the event, the command followed
    assert _slip_at(timed_low, t_release) > 2 * level


def test_a_threshold_never_crossed_names_the_segment_and_the_signal(ref):
    prof = scheduled({"start": "line_pressure", "above": "9MPa", "times": [0.0], "pressures": ["4MPa"]},
                     source="never.toml")
    with pytest.raises(InputError, match=r"never\.toml: profile\.segments\[1\] never started: line_pressure never "
                                         r"came above 9e\+06 Pa .*ranged 5e\+06 \.\. 5e\+06 Pa"):
        Simulator(ref, prof).run()


def test_regulator_error_and_command_delay_act_on_the_line_pressure(ref):
    """p_L = max(gain * command(t - delay) + offset, 0): a step seen through a regulator with error and lag."""
    step = profiles.step("6MPa", "2MPa", 0.010)
    sim = Simulator(ref, step)
    off = params.replace(ref, {"actuator.regulator_gain": 0.95, "actuator.regulator_offset": 4e4,
                               "actuator.command_delay": 7e-4})
    res = sim.run(params=off)
    t, p_L = res.t, res.signals["p_L"]
    expected = 0.95 * step.value(t - 7e-4) + 4e4
    np.testing.assert_allclose(p_L, expected, rtol=1e-15, atol=1e-9)
    assert np.any(np.isclose(t, 0.0107, rtol=0, atol=1e-12))  # the delayed jump is a breakpoint of the run
    ideal = sim.run()
    np.testing.assert_array_equal(ideal.signals["p_L"], step.value(ideal.t))  # the ideal regulator, bit for bit


def test_another_parameter_set_runs_on_one_build_as_on_its_own(ref):
    prof = profiles.constant(4e6)
    sim = Simulator(ref, prof)
    other = params.replace(ref, {"synchronizer.mu_dynamic": 0.09, "synchronizer.oil_viscosity": 0.015,
                                 "actuator.regulator_gain": 1.03})
    a, b = sim.run(params=other), Simulator(other, prof).run()
    assert a.engagement_time_s == b.engagement_time_s
    assert a.clonk().max_rad_s == b.clonk().max_rad_s
    assert a.engagement_time_s != sim.run().engagement_time_s
    with pytest.raises(InputError, match="gear2.ratio differs"):
        sim.run(params=params.replace(ref, {"gear2.ratio": 1.1}))


@pytest.mark.parametrize("segment, message", [
    ({"start": "ring_angle", "above": 0.1}, r"segments\[1\]\.start = 'ring_angle' must be"),
    ({"start": "slip", "above": 1.0, "below": 2.0}, r"segments\[1\]: give exactly one of 'above' or 'below'"),
    ({"start": "slip", "below": -1.0}, r"segments\[1\]\.below = -1 rad/s: the sensed slip is a magnitude"),
    ({"start": "fork_position", "above": "far"}, r"segments\[1\]\.above = 'far' must be a finite number \[m\]"),
    ({"start": "slip", "below": 1.0, "times": [0.001]}, r"segments\[1\]: profile\.times\[0\] = 0\.001 s must be 0"),
    ({"start": "slip", "below": 1.0, "when": 2}, r"segments\[1\]: unknown key 'when'"),
    ({"start": "slip", "below": 1.0, "rate": -1e8}, r"segments\[1\]\.rate = -100000000\.0 must be a positive"),
])
def test_bad_segments_are_one_line_errors_naming_the_field(segment, message):
    seg = {"times": [0.0], "pressures": ["4MPa"], **segment}
    with pytest.raises(InputError, match=r"bad\.toml: profile\." + message):
        scheduled(seg, source="bad.toml")


def test_the_first_segment_starts_at_the_command():
    with pytest.raises(InputError, match=r"segments\[0\]\.start = 'slip' must be 'command'"):
        profiles.from_dict({"kind": "event_scheduled", "sample_period": TS, "delay_samples": 1,
                            "segments": [{"start": "slip", "below": 1.0, "times": [0.0], "pressures": [1e6]}]})


def test_shipped_event_scheduled_profile_round_trips_and_scales():
    prof = profiles.load_profile(profiles.resolve_profile("event_scheduled"))
    assert prof.kind == "event_scheduled" and len(prof.segments) == 4
    assert profiles.from_dict(__import__("tomllib").loads(prof.to_toml())["profile"]) == prof
    half = prof.scaled(0.5)
    assert half.n_segments == prof.n_segments and half.max_pressure() == 0.5 * prof.max_pressure()
    # before any event the command is the first segment, held
    assert prof.value(0.2) == 8e6 and prof.breakpoints() == []


def test_the_optimiser_refuses_a_regulator_it_does_not_model(ref):
    from dctctrl import ocp

    with pytest.raises(InputError, match=r"actuator\.regulator_gain = 1.*dctctrl spread"):
        ocp.EngagementOCP(params.replace(ref, {"actuator.regulator_gain": 1.02}), 0.03)


def test_simulate_exits_2_naming_the_segment_whose_event_never_came(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "late.toml"
    path.write_text('[profile]\nkind = "event_scheduled"\nsample_period = 0.001\ndelay_samples = 1\n\n'
                    '[[profile.segments]]\ntimes = [0.0]\npressures = ["5 MPa"]\n\n'
                    '[[profile.segments]]\nstart = "fork_position"\nabove = 0.02\ntimes = [0.0]\n'
                    'pressures = ["2 MPa"]\n')
    r = subprocess.run([sys.executable, "-m", "dctctrl.cli", "simulate", "--profile", str(path), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"error: {path}: profile.segments[1] never started: fork_position never came above 0.02 m in the run "
        "(it ranged 0.000")
    assert lines[0].endswith(" .. 0.008525 m)")  # the sleeve at its end stop, travel + the stop's give
    assert not (tmp_path / "o").exists()
