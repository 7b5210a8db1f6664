"""Smoke tests of the engagement experiments in quick mode.

Each experiment is imported from ``dctctrl.experiments`` by name, as ``dctctrl run``
does, and its ``run(tmp_path, quick=True)`` (on one worker process) is checked for
its files and a sensible summary. Every test simulates engagements (5-80 s each):
they are marked ``slow`` (``pytest -m "not slow"`` skips them).
"""

from __future__ import annotations

import csv
import importlib
import inspect
import json
import math

import pytest

slow = pytest.mark.slow


def _run(name, tmp_path):
    module = importlib.import_module(f"dctctrl.experiments.{name}")
    # one worker process where an experiment takes more: the suite's own workers already hold the cores,
    # and each further process would only build its own simulators again
    extra = {"workers": 1} if "workers" in inspect.signature(module.run).parameters else {}
    summary = module.run(tmp_path, quick=True, **extra)
    json.dumps(summary)  # JSON-able, as cmd_run writes it
    return summary


def _files(tmp_path, *names):
    for n in names:
        f = tmp_path / n
        assert f.exists() and f.stat().st_size > 0, n


def _sane_case(c, t_lo_ms, t_hi_ms):
    assert t_lo_ms < c["engagement_time_ms"] < t_hi_ms
    assert len(c["clonk_elements_rad_s"]) == 4
    assert all(math.isfinite(v) and v > 0 for v in c["clonk_elements_rad_s"])
    assert c["clonk_max_rad_s"] == pytest.approx(max(c["clonk_elements_rad_s"]))
    assert c["lockup_impulse_nms"] > 0
    assert all(v > 0 for v in c["band_energy_1_3khz"])
    assert abs(sum(c["stage_ms"].values()) - c["engagement_time_ms"]) < 1e-6 * c["engagement_time_ms"] + 1e-9
    assert abs(c["energy_residual_rel"]) < 1e-2


@slow
def test_fig2_fig4(tmp_path):
    s = _run("fig2_fig4", tmp_path)
    _files(tmp_path, "fig2_speeds.png", "fig4_spectra.png", "fig2_fig4.csv", "fig2_fig4.md")
    assert s["pressures_mpa"] == [2, 10]
    by_p = {c["pressure_mpa"]: c for c in s["cases"]}
    _sane_case(by_p[2], 40, 100)
    _sane_case(by_p[10], 10, 35)
    assert by_p[10]["engagement_time_ms"] < by_p[2]["engagement_time_ms"]
    assert by_p[10]["paper"]["paper_ms"] == 20.0
    assert len((tmp_path / "fig2_fig4.csv").read_text().strip().splitlines()) == 3
    assert "§4.1" in (tmp_path / "fig2_fig4.md").read_text()


@slow
def test_fig3_fig5(tmp_path):
    s = _run("fig3_fig5", tmp_path)
    _files(tmp_path, "fig3_speeds.png", "fig5_spectra.png", "variants_spectra.png", "band_energy.png",
           "fig3_fig5.csv", "band_energy_1_3khz.csv", "fig3_fig5.md")
    assert [c["pressure_mpa"] for c in s["backlash"]] == [10]
    _sane_case(s["backlash"][0], 10, 40)
    _sane_case(s["no_backlash"][0], 10, 40)
    (cmp,) = s["band_1_3khz"]
    assert cmp["pressure_mpa"] == 10 and len(cmp["ratio"]) == 4
    assert all(r > 0 for r in cmp["ratio"])
    assert isinstance(s["backlash_more_1_3khz_energy"], bool)


@slow
def test_chamfer_alignment(tmp_path):
    s = _run("chamfer_alignment", tmp_path)
    _files(tmp_path, "chamfer_alignment.csv", "chamfer_alignment.md", "chamfer_alignment.png", "chamfer_speeds.png")
    assert {(c["variant"], c["pressure_mpa"], c["chamfer"]) for c in s["cases"]} == {
        ("no-backlash", 10, "+"), ("no-backlash", 10, "-")}
    for c in s["cases"]:
        _sane_case(c, 10, 40)
    plus, minus = sorted(s["cases"], key=lambda c: c["chamfer"] != "+")
    # the two alignments index the gear in opposite directions
    assert plus["slip_at_lockup_rad_s"] * minus["slip_at_lockup_rad_s"] < 0
    assert len(s["differences"]) == 1


@slow
def test_mesh_nonlinearity(tmp_path):
    s = _run("mesh_nonlinearity", tmp_path)
    _files(tmp_path, "mesh_nonlinearity.csv", "mesh_nonlinearity.md", "mesh_nonlinearity.png")
    assert len(s["cases"]) == 3
    assert sum(c["reference"] for c in s["cases"]) == 1
    assert {c["mesh_c_factor"] for c in s["cases"]} == {0.0, 1.0}
    for c in s["cases"]:
        _sane_case(c, 10, 40)
        assert c["band_energy_1_3khz_sum"] == pytest.approx(sum(c["band_energy_1_3khz"]))


@slow
def test_convergence(tmp_path):
    s = _run("convergence", tmp_path)
    _files(tmp_path, "convergence.csv", "convergence.md", "convergence.png")
    assert [c["level"] for c in s["cases"]] == ["base", "10x", "100x"]
    for c in s["cases"]:
        assert 10 < c["engagement_time_ms"] < 35
        assert 0 <= c["rel_change_engagement"] < 0.05 and 0 <= c["rel_change_clonk_max"] < 0.5
    assert [st["step"] for st in s["steps"]] == ["base -> 10x", "10x -> 100x"]
    assert set(s["targets"]["holds_at_base"]) == {"engagement", "clonk_max", "clonk_every_element"}
    _files(tmp_path, "neighbours.csv", "predictability.png")
    # runs 1e-9 apart in pressure: without backlash they stay together
    (pr,) = s["predictability"]
    assert pr["level"] == "100x" and pr["horizon_ms"] is None and pr["rel_change_clonk_max"] < 1e-3
    assert [n["level"] for n in s["neighbours"]] == ["base", "10x", "100x"]
    for n in s["neighbours"]:
        assert n["n"] == 2 and n["clonk_max_std"] < 0.01 * n["clonk_max_mean"]
    assert [st["step"] for st in s["ensemble_steps"]] == ["base -> 10x", "10x -> 100x"]
    # the damped-contact backlash control converges like the no-backlash model
    damped = s["damped_contacts"]["steps"]
    assert [d["step"] for d in damped] == ["base -> 10x", "10x -> 100x"]
    assert damped[-1]["clonk_ok"] and damped[-1]["engagement_ok"]
    zeta = s["damped_contacts"]["max_modal_damping_ratio"]
    assert 0 < zeta["reference"] < zeta["damped_contacts"] < 1


@slow
def test_optimizer_benchmark_quick(tmp_path):
    s = _run("optimizer_benchmark", tmp_path)
    _files(tmp_path, "optimizer_benchmark.csv", "optimizer_benchmark.md")
    assert s["shoot_value_s"] > 0 and s["shoot_gradient_extra_s"] > 0
    assert len(s["solves"]) == 1 and s["median_solve_s"] > 0
    assert set(s["methods"]) == {"trust-region", "ipopt"}
    assert all(m["clonk_max_rad_s"] > 0 and m["solve_s"] > 0 for m in s["methods"].values())


@slow
def test_spread_study(tmp_path):
    s = _run("spread_study", tmp_path)
    _files(tmp_path, "spread_study.md", "damped/spread.csv", "damped/members.csv", "damped/spread.png",
           "damped/report.md")
    st = {x["profile"]: x for x in s["studies"]["damped"]["statistics"]}
    assert set(st) >= {"constant_5MPa", "event_scheduled"}
    ev = st["event_scheduled"]
    assert ev["ok"] == 2 and ev["baseline"] in st and ev["paired"] == 2
    assert 0.02 < ev["engagement_time_s"]["mean"] < 0.08 and ev["clonk_max_rad_s"]["mean"] > 0


@slow
def test_spread_cost(tmp_path):
    s = _run("spread_cost", tmp_path)
    _files(tmp_path, "spread_cost.md", "spread/spread.csv")
    assert s["runs"] == 2 and s["cpu_s"] > 0 and s["cpu_per_run_s"] > 0


@slow
def test_robust_solve(tmp_path):
    s = _run("robust_solve", tmp_path)
    _files(tmp_path, "robust_solve.md", "robust/front.json", "robust/verification/spread.csv")
    assert s["runs"] == 6 and 0 < s["simulation_share"] <= 1 and s["design_wall_s"] > 0


@slow
def test_member_oracle(tmp_path):
    """Each member's own design, started from the family's constant; checked at a tighter tolerance and on
    the other member."""
    s = _run("member_oracle", tmp_path)
    _files(tmp_path, "member_oracle.csv", "member_oracle_transfer.csv", "member_oracle.md")
    assert s["members"] == 2
    assert s["mean_ratio"] == pytest.approx(s["optimum_clonk_mean_rad_s"] / s["constant_clonk_mean_rad_s"])
    assert 0 < s["mean_ratio"] <= 1.0 + 0.15  # the start is the family's constant, within the event path's noise
    # the transfer's run of a design on its own member is the design's run again: the same figures
    assert s["own_rerun_max_rel_diff"] < 1e-9
    with open(tmp_path / "member_oracle_transfer.csv", newline="") as fh:
        matrix = list(csv.DictReader(fh))
    assert len(matrix) == 4 and {(int(r["design_member"]), int(r["run_member"])) for r in matrix} == {
        (64, 64), (64, 65), (65, 64), (65, 65)}
    assert 0 < s["transfer_mean_ratio"] and 0 < s["check_mean_ratio"] <= 1.0 + 0.15


@slow
def test_shift_to_shift(tmp_path):
    """Each member's optimum and its adapted command on the member's own shifts, against the constant there."""
    s = _run("shift_to_shift", tmp_path)
    _files(tmp_path, "shift_to_shift.csv", "shift_to_shift_runs.csv", "shift_to_shift.md")
    assert s["members"] == 1 and s["shifts_per_member"] == 2
    with open(tmp_path / "shift_to_shift_runs.csv", newline="") as fh:
        runs = list(csv.DictReader(fh))
    every = [r for r in runs if r["varied"] == "all"]
    const = [float(r["constant_clonk_rad_s"]) for r in every]
    adapted = [float(r["adapted_clonk_rad_s"]) for r in every]
    assert {(int(r["member"]), int(r["shift"])) for r in every} == {(64, 1000), (64, 1001)}
    # and the shifts that vary one entry alone, with the constant and the member's optimum
    alone = [r for r in runs if r["varied"] not in ("all", "all, task locked")]
    assert len(alone) == 2 * 5 and all(math.isnan(float(r["adapted_clonk_rad_s"])) for r in alone)
    assert all(float(r["own_optimum_clonk_rad_s"]) > 0 for r in alone)
    assert 0 < s["only_dog_tooth_landing_optimum_mean_ratio"] < 2
    # the task locked to the command: the same shifts but for the timing, which stays near the member's
    locked = {(r["member"], r["shift"]): r for r in runs if r["varied"] == "all, task locked"}
    assert len(locked) == 2 and all(r["chamfer"] == locked[(r["member"], r["shift"])]["chamfer"] for r in every)
    assert 0 < s["locked_adapted_mean_ratio"] < 2 and 0 <= s["locked_own_optimum_quieter_share"] <= 1
    assert s["shifts_adapted_mean_ratio"] == pytest.approx(sum(adapted) / sum(const))
    # the searches start from the constant: one generation of two commands keeps them near it
    assert 0 < s["shifts_adapted_mean_ratio"] <= 1.0 + 0.15 and 0 < s["shifts_optimum_mean_ratio"] <= 1.0 + 0.3
    assert s["adapted_within_time_share"] == 1.0


@slow
def test_paper_speedup(tmp_path):
    s = _run("paper_speedup", tmp_path)
    _files(tmp_path, "paper_speedup.md", "paper_speedup.csv")
    (case,) = s["cases"].values()
    assert case["paper_wall_s"] > 0 and case["tried"] and case["tried"][0]["rtol"] == 1e-8
    # the stand-in (LSODA at rtol 1e-6) is looser than our default tolerances: as accurate at the first level
    assert case["equal"] is case["tried"][0] or case["equal"] == case["tried"][0]
    assert case["speedup"] == pytest.approx(case["paper_wall_s"] / case["equal"]["wall_s"])
    assert all(case["equal"]["accuracy"][k] <= v for k, v in case["paper_accuracy"].items())
