"""The reference model's modal table against the paper and a committed regression."""

import csv
from pathlib import Path

import numpy as np
import pytest

from dctctrl import linear, params
from dctctrl.calibrate import read_targets

DATA = Path(__file__).parent / "data"


def _regression(variant):
    lines = [ln for ln in (DATA / f"modes_reference_{variant.replace('-', '_')}.csv").read_text().splitlines()
             if not ln.startswith("#")]
    return list(csv.DictReader(lines))


@pytest.mark.parametrize("variant", ["no-backlash", "backlash"])
def test_modes_match_committed_regression(ref, variant):
    _, _, ma = linear.analyse(ref, variant)
    rows = _regression(variant)
    assert len(ma.modes) == len(rows)
    for m, row in zip(ma.modes, rows):
        assert m.frequency_hz == pytest.approx(float(row["frequency_hz"]), rel=float(row["frequency_rtol"]))
        assert m.damping_ratio == pytest.approx(float(row["damping_ratio"]), abs=float(row["damping_atol"]))
        assert m.dominant == row["dominant"]


def test_no_backlash_reproduces_table1_within_2_percent(ref):
    _, _, ma = linear.analyse(ref, "no-backlash")
    targets = read_targets(params.MODELS_DIR / "table1_no_backlash.csv")
    assert ma.rigid_body_modes == 1
    assert len(ma.modes) == 13
    freq = np.array([m.frequency_hz for m in ma.modes])
    paper = np.array([t.frequency_hz for t in targets])
    assert np.all(np.abs(freq / paper - 1) < 0.02), freq / paper - 1
    assert all(0 < m.damping_ratio < 0.10 for m in ma.modes)


def test_mode_ownership_follows_the_intended_assignment(ref):
    """Which component owns which mode (BRIEF section 2's assignment)."""
    _, _, ma = linear.analyse(ref, "no-backlash")
    owner = [m.dominant for m in ma.modes]
    assert owner[1] == "damper"          # 34.2 Hz torsional damper
    assert owner[5] == "crank"           # 325.4 Hz flywheel on the crank
    assert ma.modes[2].dominant_inertia == "H"  # 97.7 Hz hub on the tyre
    # 225.2 and 231 Hz lie 2.6% apart and veer: each is a mixture of the clutch-2
    # branch and the differential; together they are owned by C2 and DIFF
    assert {ma.modes[3].dominant_inertia, ma.modes[4].dominant_inertia} == {"C2", "DIFF"}
    assert owner[8] == owner[10] == owner[11] == owner[12] == "propshaft"


def test_propshaft_modes_follow_uniform_chain_signature(ref):
    """Four equal elements between heavy ends: frequencies ~ sin(k pi / 10)."""
    _, _, ma = linear.analyse(ref, "no-backlash")
    f = np.array([m.frequency_hz for m in ma.modes if m.dominant == "propshaft" and m.frequency_hz > 1000])
    ratios = f / np.sin(np.arange(1, 5) * np.pi / 10)
    assert np.ptp(ratios) / ratios.mean() < 0.02
