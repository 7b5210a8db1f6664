"""Calibration: exact sensitivities, parameter recovery, targets input."""

import numpy as np
import pytest

from dctctrl import linear, params
from dctctrl.calibrate import (BACKLASH_FIT, DEFAULT_FIT, OUTSIDE_TAG, ModalSensitivity, Target, calibrate,
                               choose_prior_weight, fit_bounds, outside_source_notes, read_targets, rewrite_toml,
                               source_ranges)
from dctctrl.errors import InputError


def test_eigenvalue_sensitivities_match_finite_differences(ref):
    fit = ["crank.k", "propshaft.J_element", "tyre.c", "damper.k"]
    sens = ModalSensitivity(ref, fit)
    v0 = np.array([ref.crank.k, ref.propshaft.J_element, ref.tyre.c, ref.damper.k])
    f0, z0, df, dz = sens.evaluate(v0)
    for k in range(len(fit)):
        h = 1e-6 * v0[k]
        vp, vm = v0.copy(), v0.copy()
        vp[k] += h
        vm[k] -= h
        fp, zp, _, _ = sens.evaluate(vp)
        fm, zm, _, _ = sens.evaluate(vm)
        np.testing.assert_allclose(df[:, k], (fp - fm) / (2 * h), rtol=1e-4, atol=1e-9 * np.abs(f0).max() / h)
        np.testing.assert_allclose(dz[:, k], (zp - zm) / (2 * h), rtol=1e-3, atol=1e-6 / h * 1e-3)


def test_recovers_parameters_from_perturbed_start(ref):
    """Targets from the reference itself; a determinate subset perturbed by up to 25%."""
    _, _, ma = linear.analyse(ref, "no-backlash")
    targets = [Target(m.frequency_hz, m.damping_ratio) for m in ma.modes]
    fit = ["crank.k", "damper.k", "tyre.k", "half_shaft.k", "propshaft.k_element", "input_shaft_2.k"]
    truth = params.flat(ref)
    factors = [1.2, 0.8, 1.25, 0.85, 1.1, 0.9]
    start = params.replace(ref, {n: truth[n] * f for n, f in zip(fit, factors)})
    res = calibrate(start, targets, fit, prior_weight=0.0, damping_weight=0.0)
    for n in fit:
        assert res.final[n] == pytest.approx(truth[n], rel=1e-5), n
    assert max(abs(r["deviation"]) for r in res.table) < 1e-7


LIT = params.MODELS_DIR / "reference_literature.toml"
#: Fields of models/reference.toml that Table 1 forces outside their stated source range
#: ([fitted, outside source: ...] tags), as docs/parameters.md section 4 reports; at most 3.
OUTSIDE_SOURCE_FIELDS = 1


def _first_step():
    """Step 1 of models/README.md: the no-backlash column, source bounds, prior weight by the criterion."""
    lit = params.load(LIT)
    ranges = source_ranges(LIT.read_text())
    targets = read_targets(params.MODELS_DIR / "table1_no_backlash.csv")
    res, scan = choose_prior_weight(lit, targets, DEFAULT_FIT, accuracy=1e-3,
                                    bounds=fit_bounds(lit, DEFAULT_FIT, ranges), max_nfev=500)
    return res, scan, ranges


def test_reference_fit_is_recovered_from_the_literature_start(ref):
    """The documented first step reproduces the committed no-backlash fit from the literature values.

    The second step (backlash column) refits the gearbox fields of BACKLASH_FIT, so only the others
    are compared; the criterion must pick a weight that meets 0.1% on every Table 1 frequency.
    """
    res, scan, _ = _first_step()
    assert scan[-1]["accepted"] and all(not s["accepted"] for s in scan[:-1])
    assert all(abs(r["deviation"]) <= 1e-3 for r in res.table)
    ref_flat = params.flat(ref)
    for n in set(DEFAULT_FIT) - set(BACKLASH_FIT):
        assert res.final[n] == pytest.approx(ref_flat[n], rel=1e-3), n


def test_backlash_step_reproduces_the_committed_reference(ref, tmp_path):
    """Step 2 of models/README.md from step 1's file: the backlash column with the no-backlash column kept
    reproduces every committed value (a gear pair's two bearing masses up to their order), 16+ of the 20 modes
    within 5% and the no-backlash column within 0.1%.

    Step 1's file holds 6 significant digits, as ``--save-model`` writes it; the bearing masses of a gear
    pair are nearly interchangeable in the backlash modes, so the start must be that file, not the
    unrounded fit."""
    first, _, ranges = _first_step()
    step1 = tmp_path / "reference.toml"
    step1.write_text(rewrite_toml(LIT.read_text(), first.final, "fit", outside_source_notes(first, ranges)))
    first = type(first)(params.load(step1), *[getattr(first, f) for f in ("fit", "start", "final", "table",
                                                                          "success", "message", "evaluations")])
    targets = read_targets(params.MODELS_DIR / "table1_backlash.csv")
    keep = [("no-backlash", read_targets(params.MODELS_DIR / "table1_no_backlash.csv"), 2e-4)]
    res, scan = choose_prior_weight(first.params, targets, BACKLASH_FIT, "backlash", accuracy=0.05, required=16,
                                    bounds=fit_bounds(first.params, BACKLASH_FIT, ranges), max_nfev=500,
                                    loss="soft_l1", keep=keep)
    assert scan[-1]["accepted"]
    assert sum(abs(r["deviation"]) <= 0.05 for r in res.table) >= 16
    assert all(abs(r["deviation"]) <= 1e-3 for r in res.keep_table)
    ref_flat = params.flat(ref)
    for n in BACKLASH_FIT:
        if ".bearing_mass_" in n:
            continue
        assert res.final[n] == pytest.approx(ref_flat[n], rel=1e-3), n
    # a gear pair's two bearing masses are interchangeable in the modes: which one takes which value
    # depends on the rounding of the fit (scipy 1.17 lands gear 2 on the mirror of the committed pair)
    for g in {n.split(".")[0] for n in BACKLASH_FIT if ".bearing_mass_" in n}:
        pair = [f"{g}.bearing_mass_gear", f"{g}.bearing_mass_pinion"]
        assert sorted(res.final[n] for n in pair) == pytest.approx(sorted(ref_flat[n] for n in pair), rel=1e-3), g


def test_fitted_values_stay_within_bounds(ref):
    lit = params.load(LIT)
    ranges = source_ranges(LIT.read_text())
    b = fit_bounds(lit, DEFAULT_FIT, ranges)
    res = calibrate(lit, read_targets(params.MODELS_DIR / "table1_no_backlash.csv"), max_nfev=20, bounds=b)
    phys = params.bounds(lit)
    for n, v in res.final.items():
        assert phys[n][0] <= v <= phys[n][1]
        assert b[n][0] * (1 - 1e-9) <= v <= b[n][1] * (1 + 1e-9), n
        if n in ranges and not ranges[n].soft:
            assert ranges[n].contains(v), n


def _calibrated_lines(text):
    """``(name, value, comment)`` of every [calibrated] value line of a TOML text."""
    section, out = None, []
    for line in text.splitlines():
        if line.startswith("["):
            section = line[1:line.index("]")].strip()
            continue
        code, _, comment = line.partition("#")
        if "=" in code and "[calibrated]" in comment:
            key, _, value = code.partition("=")
            out.append((f"{section}.{key.strip()}", float(value), comment))
    return out


def test_every_calibrated_field_lies_in_its_source_range_or_is_tagged(ref):
    """models/reference.toml: each [calibrated] value states a source range and lies in it, or carries the
    outside-source tag with its reason; the number of tags is OUTSIDE_SOURCE_FIELDS (at most 3)."""
    text = params.REFERENCE_MODEL.read_text()
    ranges = source_ranges(text)
    lines = _calibrated_lines(text)
    assert {n for n, _, _ in lines} == set(DEFAULT_FIT) | set(BACKLASH_FIT)
    tagged = []
    for name, value, comment in lines:
        assert name in ranges, f"{name}: no [source range LO..HI] in its comment"
        if OUTSIDE_TAG in comment:
            tagged.append(name)
            assert not ranges[name].contains(value), f"{name} is tagged outside its source but lies inside it"
            assert ranges[name].soft, f"{name} left a source range the fit should have enforced"
            reason = comment.split(OUTSIDE_TAG, 1)[1].split("]", 1)[1].split(";")[0]
            assert "Table 1" in reason and "needs" in reason, f"{name}: no reason given"
        else:
            assert ranges[name].contains(value), f"{name} = {value:g} outside {ranges[name]} without the tag"
    assert len(tagged) == OUTSIDE_SOURCE_FIELDS <= 3, tagged


def test_outside_source_tag_is_given_exactly_to_values_outside_their_range():
    """A fit that must leave a soft range gets the tag; one inside a range does not."""
    lit = params.load(LIT)
    text = LIT.read_text()
    ranges = source_ranges(text)
    targets = read_targets(params.MODELS_DIR / "table1_no_backlash.csv")
    res = calibrate(lit, targets, ["tyre.c", "crank.k"], bounds=fit_bounds(lit, ["tyre.c", "crank.k"], ranges),
                    prior_weight=0.01)
    notes = outside_source_notes(res, ranges)
    assert set(notes) == {"tyre.c"} and notes["tyre.c"].startswith(OUTSIDE_TAG)
    line = next(x for x in rewrite_toml(text, res.final, "fit", notes).splitlines() if x.startswith("c = ")
                and "wind-up" in x)
    assert OUTSIDE_TAG in line and "97.7 Hz" in line


@pytest.mark.parametrize("comment", ["# x [source range 5..1]", "# x [source range -1..1]"])
def test_bad_source_range_is_rejected(comment):
    with pytest.raises(InputError, match="crank.k"):
        source_ranges(f"[crank]\nk = 1.0 {comment}\n", "f.toml")


@pytest.mark.parametrize("text, field", [
    ("freq\n1.0\n", "frequency_hz"),
    ("frequency_hz,damping_ratio\nabc,0.1\n", "frequency_hz"),
    ("frequency_hz,damping_ratio\n10,nan\n", "damping_ratio"),
    ("frequency_hz,damping_ratio\n-5,0.01\n", "frequency_hz"),
    ("frequency_hz,damping_ratio\n5,1.5\n", "damping_ratio"),
])
def test_bad_targets_are_rejected_naming_the_field(tmp_path, text, field):
    f = tmp_path / "t.csv"
    f.write_text(text)
    with pytest.raises(InputError) as err:
        read_targets(f)
    assert field in str(err.value) and str(f) in str(err.value)
    assert "\n" not in str(err.value)


def test_rewrite_keeps_comments_and_provenance():
    text = "[crank]  # K1\nk = 2.8e5                 # N m/rad [lit] crank stiffness\nc = 1.0  # N m s/rad [plausible]\n"
    out = rewrite_toml(text, {"crank.k": 3.1e5}, "fit")
    line = out.splitlines()[1]
    assert line.startswith("k = 310000.0")
    assert "# N m/rad [calibrated] fit, start 2.8e5; [lit] crank stiffness" in line
    again = rewrite_toml(out, {"crank.k": 3.2e5}, "fit2").splitlines()[1]
    assert again.endswith("start 310000.0; [lit] crank stiffness")
    assert out.splitlines()[2] == "c = 1.0  # N m s/rad [plausible]"


def test_reference_carries_every_uncalibrated_value_of_the_literature_file(ref):
    """``calibrate --save-model`` rewrites only fitted lines, so the committed reference must hold the
    literature file's value of every other field (e.g. ``actuator.p_rate_max``); a field added to one
    file and not the other, or edited in one only, breaks the documented reproduction."""
    lit = params.flat(params.load(params.MODELS_DIR / "reference_literature.toml"))
    ref_flat = params.flat(ref)
    assert list(lit) == list(ref_flat)
    fitted = set(DEFAULT_FIT) | set(BACKLASH_FIT)
    differ = [n for n in lit if n not in fitted and lit[n] != ref_flat[n]]
    assert not differ
    assert ref.actuator.p_rate_max == lit["actuator.p_rate_max"]
    # and the rewrite keeps the line itself, comment included
    text = (params.MODELS_DIR / "reference_literature.toml").read_text()
    line = next(x for x in text.splitlines() if x.startswith("p_rate_max"))
    assert line in rewrite_toml(text, {n: ref_flat[n] for n in DEFAULT_FIT}, "fit").splitlines()
    assert line in params.REFERENCE_MODEL.read_text().splitlines()
