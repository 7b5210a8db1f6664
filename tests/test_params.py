"""Loading and validating powertrain parameter files (``dctctrl.params``).

Every class of bad input must raise :class:`dctctrl.errors.InputError` with a
one-line message that names the offending field and the file. Bad files are made
by copying ``models/reference.toml`` into ``tmp_path`` and editing one
``key = value`` line, so the tests follow the reference file as it is recalibrated;
no reference value is hard-coded here. Bounds are read from the field specs.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import dctctrl
from dctctrl import params as P
from dctctrl.errors import InputError
from dctctrl.params import PropshaftParams, from_dict, load, to_dict

REFERENCE_TOML = P.REFERENCE_MODEL
REF_TEXT = REFERENCE_TOML.read_text()


@pytest.fixture(scope="module")
def params():
    return load(REFERENCE_TOML)


@pytest.fixture(scope="module")
def models(params):
    return {v: dctctrl.build(params, v) for v in ("no-backlash", "backlash")}

# ----------------------------------------------------------------------------- helpers
_HEADER = re.compile(r"^\[([A-Za-z_][\w-]*)\]\s*(#.*)?$")


def _key_re(key: str) -> re.Pattern:
    return re.compile(rf"^(\s*{re.escape(key)}\s*=\s*)(.*?)(\s*#.*)?$")


def _value_end(lines: list[str], i: int) -> int:
    """Index of the last line of the (possibly multi-line array) value starting on line ``i``."""
    depth, j = 0, i
    while True:
        code = lines[j].split("#", 1)[0]
        if j == i:
            code = code.split("=", 1)[1]
        depth += code.count("[") - code.count("]")
        if depth <= 0:
            return j
        j += 1


def _find(lines: list[str], section: str, key: str) -> int:
    current = None
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if m:
            current = m.group(1)
        elif current == section and _key_re(key).match(line):
            return i
    raise LookupError(f"no line '{key} = ...' in [{section}] of the reference file")


def set_value(text: str, section: str, key: str, value: str) -> str:
    """Replace the value of ``key`` in ``[section]`` by the TOML text ``value``."""
    lines = text.splitlines()
    i = _find(lines, section, key)
    j = _value_end(lines, i)
    head, _, tail = _key_re(key).match(lines[i]).groups()
    lines[i : j + 1] = [f"{head}{value}{tail or ''}"]
    return "\n".join(lines) + "\n"


def delete_key(text: str, section: str, key: str) -> str:
    lines = text.splitlines()
    i = _find(lines, section, key)
    del lines[i : _value_end(lines, i) + 1]
    return "\n".join(lines) + "\n"


def add_key(text: str, section: str, line: str) -> str:
    lines = text.splitlines()
    i = next(k for k, s in enumerate(lines) if (m := _HEADER.match(s)) and m.group(1) == section)
    lines.insert(i + 1, line)
    return "\n".join(lines) + "\n"


def delete_table(text: str, section: str) -> str:
    lines = text.splitlines()
    start = next(k for k, s in enumerate(lines) if (m := _HEADER.match(s)) and m.group(1) == section)
    end = next((k for k in range(start + 1, len(lines)) if _HEADER.match(lines[k])), len(lines))
    del lines[start:end]
    return "\n".join(lines) + "\n"


def toml_list(values) -> str:
    if isinstance(values, (list, tuple)):
        return "[" + ", ".join(toml_list(v) for v in values) + "]"
    return repr(float(values))


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def load_error(path: Path) -> str:
    """Load ``path``, expect an InputError, check the message form and return it."""
    with pytest.raises(InputError) as info:
        load(path)
    msg = str(info.value)
    assert "\n" not in msg.strip(), f"message is not one line: {msg!r}"
    assert str(path) in msg, f"message does not name the file {path}: {msg!r}"
    return msg


def assert_names(msg: str, *fragments: str) -> None:
    for fragment in fragments:
        assert fragment in msg, f"message does not name {fragment!r}: {msg!r}"


def sweep(tmp_path: Path, cases) -> None:
    """Load each ``(field, text)`` of ``cases``; every one must fail naming its field.

    One test per class of bad input, looping over the whole field catalogue (the
    catalogue grows with the model; a test per field would cost more in pytest
    overhead than in loading). All offenders are reported together.
    """
    failures, count = [], 0
    for i, (field_name, text) in enumerate(cases):
        count += 1
        path = write(tmp_path, text, f"case{i}.toml")
        try:
            load(path)
        except InputError as exc:
            msg = str(exc)
            if "\n" in msg.strip() or str(path) not in msg or field_name not in msg:
                failures.append(f"{field_name}: message {msg!r}")
        except Exception as exc:  # noqa: BLE001 - anything but InputError is the failure
            failures.append(f"{field_name}: {type(exc).__name__}: {exc}")
        else:
            failures.append(f"{field_name}: accepted")
    assert count > 0
    assert not failures, f"{len(failures)} of {count} bad files not rejected properly:\n" + "\n".join(failures)


# ------------------------------------------------------------------ the field catalogue
def _fields():
    for section, cls in P.SECTIONS.items():
        for f in dataclasses.fields(cls):
            yield section, f


_REF_BOUNDS = P.bounds(load(REFERENCE_TOML))  # effective bounds, incl. component-specific ones


def _meta(section, f) -> dict:
    """Field metadata with the bounds that loading actually applies to this field."""
    meta = dict(f.metadata)
    meta["lo"], meta["hi"] = _REF_BOUNDS.get(f"{section}.{f.name}", (meta["lo"], meta["hi"]))[:2]
    return meta


SCALARS = [(s, f.name, _meta(s, f), f.type in ("int", int)) for s, f in _fields() if f.type not in ("tuple", tuple)]
ARRAYS = [(s, f.name) for s, f in _fields() if f.type in ("tuple", tuple)]
ALL_FIELDS = [(s, f.name) for s, f in _fields()]
#: Fields a file may leave out: they describe an ideal device by default.
DEFAULTED = [(s, f.name, f.metadata["default"]) for s, f in _fields() if f.metadata.get("default") is not None]
POSITIVE = [(s, k, m, i) for s, k, m, i in SCALARS if m["positive"]]
#: Fields that enter the operating-point consistency rule (a change may trip it instead).
COUPLED = {"gear1.ratio", "final_drive.ratio_1", "operating_point.engine_speed", "operating_point.vehicle_speed",
           # cross-field rules: sleeve positions in order, mu_static >= mu_dynamic, film thicknesses in order
           *(f"synchronizer.{k}" for k in ("ring_gap", "ring_chamfer_length", "gear_gap", "dog_chamfer_length",
                                           "dog_hit_fraction", "travel", "mu_static", "mu_dynamic", "film_free",
                                           "film_contact", "film_dry"))}


def test_catalogue_is_not_empty():
    assert len(SCALARS) > 50 and ARRAYS and POSITIVE


# --------------------------------------------------------------------------- good files
def test_reference_file_loads(params):
    p = load(REFERENCE_TOML)
    assert isinstance(p, P.PowertrainParams)
    assert p.name == "reference" and p.source == str(REFERENCE_TOML)
    assert p == params == dctctrl.reference()
    for section in P.SECTIONS:
        assert isinstance(getattr(p, section), P.SECTIONS[section])


def test_verbatim_copy_loads_and_helpers_are_faithful(tmp_path, params):
    path = write(tmp_path, REF_TEXT, "copy.toml")
    p = load(path)
    assert dataclasses.replace(p, name=params.name, source=params.source) == params
    # rewriting a value with itself (incl. the multi-line engine map) changes nothing
    text = set_value(REF_TEXT, "gear1", "ratio", repr(params.gear1.ratio))
    text = set_value(text, "engine", "torque_nm", toml_list(params.engine.torque_nm))
    q = load(write(tmp_path, text, "same.toml"))
    assert q.gear1 == params.gear1 and q.engine == params.engine


def test_from_dict_round_trip(params):
    again = from_dict(to_dict(params), name=params.name, source=params.source)
    assert again == params


def test_parameters_are_frozen(params):
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.gear1.ratio = 2.0  # type: ignore[misc]


def test_in_range_values_load(tmp_path):
    """Validation does not over-reject: a value inside the bounds of any field loads."""
    for section, key, meta, integer in SCALARS:
        if f"{section}.{key}" in COUPLED:
            continue
        lo, hi = meta["lo"], meta["hi"]
        value = math.sqrt(lo * hi) if lo > 0 else 0.5 * hi
        value = round(value) if integer else value
        p = load(write(tmp_path, set_value(REF_TEXT, section, key, repr(value)), f"{section}.{key}.toml"))
        assert getattr(getattr(p, section), key) == pytest.approx(value), f"{section}.{key}"


# ------------------------------------------------------------------ unknown and missing
@pytest.mark.parametrize("section,key", [("gear1", "ratioo"), ("vehicle", "mass_kg"), ("engine", "idle_speed")])
def test_unknown_key(tmp_path, section, key):
    msg = load_error(write(tmp_path, add_key(REF_TEXT, section, f"{key} = 1.0  # [plausible] typo")))
    assert_names(msg, f"{section}.{key}")


def test_unknown_table(tmp_path):
    msg = load_error(write(tmp_path, REF_TEXT + "\n[gearbox]\nratio = 1.0  # [plausible]\n"))
    assert_names(msg, "gearbox")


def test_missing_key(tmp_path):
    optional = {(s, k) for s, k, _ in DEFAULTED}
    sweep(tmp_path, ((f"{s}.{k}", delete_key(REF_TEXT, s, k)) for s, k in ALL_FIELDS if (s, k) not in optional))


def test_a_left_out_optional_field_takes_its_default(tmp_path):
    """A file without the regulator and timing fields is the ideal device: same values, same digest."""
    from dctctrl.optimize import model_digest

    assert {(s, k) for s, k, _ in DEFAULTED} == {("actuator", "regulator_gain"), ("actuator", "regulator_offset"),
                                                 ("actuator", "command_delay")}
    text = REF_TEXT
    for s, k, _ in DEFAULTED:
        text = delete_key(text, s, k)
    p = P.load(write(tmp_path, text))
    for s, k, default in DEFAULTED:
        assert getattr(getattr(p, s), k) == default
    assert P.flat(p) == P.flat(P.reference())
    assert model_digest(p) == model_digest(P.reference())
    changed = P.replace(p, {"actuator.regulator_gain": 1.02})
    assert model_digest(changed) != model_digest(p)


def test_missing_table(tmp_path):
    sweep(tmp_path, ((s, delete_table(REF_TEXT, s)) for s in P.SECTIONS))


# ------------------------------------------------------------------------- wrong types
@pytest.mark.parametrize("value", ['"1.0"', "true", "false"], ids=["string", "true", "false"])
def test_wrong_type_instead_of_number(tmp_path, value):
    sweep(tmp_path, ((f"{s}.{k}", set_value(REF_TEXT, s, k, value)) for s, k, _, _ in SCALARS))


@pytest.mark.parametrize("value", ["[1.0]", "{ x = 1.0 }", "1979-05-27"])
def test_other_non_numbers(tmp_path, value):
    msg = load_error(write(tmp_path, set_value(REF_TEXT, "gear1", "ratio", value)))
    assert_names(msg, "gear1.ratio")


def test_non_integer_element_count(tmp_path):
    msg = load_error(write(tmp_path, set_value(REF_TEXT, "propshaft", "elements", "4.5")))
    assert_names(msg, "propshaft.elements")


def test_scalar_instead_of_array(tmp_path):
    sweep(tmp_path, ((f"{s}.{k}", set_value(REF_TEXT, s, k, "1.0")) for s, k in ARRAYS))


def test_string_inside_array(tmp_path, params):
    grid = [repr(v) for v in params.engine.throttle_grid]
    grid[1] = '"half"'
    msg = load_error(write(tmp_path, set_value(REF_TEXT, "engine", "throttle_grid", "[" + ", ".join(grid) + "]")))
    assert_names(msg, "engine.throttle_grid")


def test_table_given_as_a_value():
    data = to_dict(dctctrl.reference())
    data["gear1"] = 3.0
    with pytest.raises(InputError) as info:
        from_dict(data, source="mem.toml")
    assert_names(str(info.value), "gear1", "mem.toml")


# --------------------------------------------------------------------------- non-finite
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite(tmp_path, value):
    sweep(tmp_path, ((f"{s}.{k}", set_value(REF_TEXT, s, k, value)) for s, k, _, _ in SCALARS))


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_non_finite_in_engine_map(tmp_path, params, value):
    table = [[repr(v) for v in row] for row in params.engine.torque_nm]
    table[1][2] = value
    text = set_value(REF_TEXT, "engine", "torque_nm", "[" + ", ".join("[" + ", ".join(r) + "]" for r in table) + "]")
    msg = load_error(write(tmp_path, text))
    assert_names(msg, "engine.torque_nm")


# ------------------------------------------------------------------ non-positive, ranges
@pytest.mark.parametrize("sign", [0.0, -1.0], ids=["zero", "negative"])
def test_non_positive(tmp_path, params, sign):
    def case(s, k, integer):
        value = sign * abs(getattr(getattr(params, s), k))
        return f"{s}.{k}", set_value(REF_TEXT, s, k, repr(int(value) if integer else value))
    sweep(tmp_path, (case(s, k, i) for s, k, _, i in POSITIVE))


@pytest.mark.parametrize("section,key", [("flywheel", "J"), ("engine", "J"), ("gear1", "J_pinion"), ("crank", "k"),
                                         ("tyre", "k"), ("propshaft", "J_element"), ("propshaft", "k_element"),
                                         ("gear2", "mesh_k"), ("sync2", "spline_k")])
def test_zero_inertia_or_stiffness(tmp_path, section, key):
    """The named physical cases of the catalogue above, spelled out."""
    for value in ("0.0", "-1e-3"):
        msg = load_error(write(tmp_path, set_value(REF_TEXT, section, key, value)))
        assert_names(msg, f"{section}.{key}")


def test_above_upper_bound(tmp_path):
    def case(s, k, meta, integer):
        value = 10 * meta["hi"] if meta["hi"] > 0 else meta["hi"] + 1.0
        return f"{s}.{k}", set_value(REF_TEXT, s, k, repr(int(value) if integer else value))
    sweep(tmp_path, (case(*c) for c in SCALARS))


def test_below_lower_bound(tmp_path):
    def case(s, k, meta, integer):
        lo = meta["lo"]
        value = lo / 10 if lo > 0 else lo - max(1.0, abs(lo))
        return f"{s}.{k}", set_value(REF_TEXT, s, k, repr(math.floor(value) if integer else value))
    sweep(tmp_path, (case(*c) for c in SCALARS))


def test_engine_map_value_out_of_range(tmp_path, params):
    hi = {f.name: f for f in dataclasses.fields(P.EngineParams)}["torque_nm"].metadata["hi"]
    table = [list(row) for row in params.engine.torque_nm]
    table[-1][-1] = 10 * hi
    msg = load_error(write(tmp_path, set_value(REF_TEXT, "engine", "torque_nm", toml_list(table))))
    assert_names(msg, "engine.torque_nm")


# -------------------------------------------------------------------------- TOML syntax
@pytest.mark.parametrize("edit", [
    lambda t: set_value(t, "gear1", "ratio", ""),                 # missing value
    lambda t: set_value(t, "gear1", "ratio", "1.3.0"),            # malformed number
    lambda t: set_value(t, "gear1", "ratio", '"1.3'),             # unterminated string
    lambda t: t.replace("[gear1]", "[gear1", 1),                  # broken table header
    lambda t: add_key(t, "gear1", "ratio = 2.0"),                 # duplicate key
    lambda t: t + "\n[gear1]\n",                                  # duplicate table
    lambda t: set_value(t, "engine", "speed_grid_rad_s", "[0.0, 100.0"),  # unclosed array
], ids=["no-value", "bad-number", "open-string", "bad-header", "dup-key", "dup-table", "open-array"])
def test_invalid_toml(tmp_path, edit):
    load_error(write(tmp_path, edit(REF_TEXT)))


def test_missing_file(tmp_path):
    load_error(tmp_path / "does-not-exist.toml")


def test_directory_instead_of_file(tmp_path):
    path = tmp_path / "model.toml"
    path.mkdir()
    load_error(path)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root can read a mode-000 file")
def test_unreadable_file(tmp_path):
    path = write(tmp_path, REF_TEXT)
    path.chmod(0)
    try:
        load_error(path)
    finally:
        path.chmod(0o600)


def test_non_utf8_file(tmp_path):
    """Regression: a file that is not UTF-8 used to escape as a bare UnicodeDecodeError."""
    path = tmp_path / "latin1.toml"
    path.write_bytes((REF_TEXT + "# edited in a latin-1 editor: caf\xe9\n").encode("latin-1"))
    load_error(path)


# --------------------------------------------------------------------------- engine map
def _engine(text, key, value):
    return set_value(text, "engine", key, toml_list(value) if not isinstance(value, str) else value)


def test_engine_map_missing_row(tmp_path, params):
    table = [list(r) for r in params.engine.torque_nm][:-1]
    msg = load_error(write(tmp_path, _engine(REF_TEXT, "torque_nm", table)))
    assert_names(msg, "engine.torque_nm")


def test_engine_map_short_row(tmp_path, params):
    table = [list(r) for r in params.engine.torque_nm]
    table[2] = table[2][:-1]
    msg = load_error(write(tmp_path, _engine(REF_TEXT, "torque_nm", table)))
    assert_names(msg, "engine.torque_nm")


def test_engine_map_transposed(tmp_path, params):
    table = np.asarray(params.engine.torque_nm).T.tolist()
    assert len(table) != len(table[0]), "reference map is square; transposing proves nothing"
    msg = load_error(write(tmp_path, _engine(REF_TEXT, "torque_nm", table)))
    assert_names(msg, "engine.torque_nm")


def test_engine_map_flat_list(tmp_path, params):
    flat_map = [v for row in params.engine.torque_nm for v in row]
    msg = load_error(write(tmp_path, _engine(REF_TEXT, "torque_nm", flat_map)))
    assert_names(msg, "engine.torque_nm")


def test_engine_map_empty(tmp_path):
    msg = load_error(write(tmp_path, _engine(REF_TEXT, "torque_nm", "[]")))
    assert_names(msg, "engine.torque_nm")


@pytest.mark.parametrize("grid", ["speed_grid_rad_s", "throttle_grid"])
@pytest.mark.parametrize("how", ["swapped", "repeated", "reversed"])
def test_engine_grid_not_increasing(tmp_path, params, grid, how):
    values = list(getattr(params.engine, grid))
    if how == "swapped":
        values[1], values[2] = values[2], values[1]
    elif how == "repeated":
        values[2] = values[1]
    else:
        values = values[::-1]
    msg = load_error(write(tmp_path, _engine(REF_TEXT, grid, values)))
    assert_names(msg, f"engine.{grid}")


def test_engine_grid_single_point(tmp_path, params):
    text = _engine(REF_TEXT, "throttle_grid", [params.engine.throttle_grid[0]])
    text = _engine(text, "torque_nm", [[row[0]] for row in params.engine.torque_nm])
    msg = load_error(write(tmp_path, text))
    assert_names(msg, "engine.throttle_grid")


# ---------------------------------------------------------------------- operating point
def _kinematic_engine_speed(p) -> float:
    return p.operating_point.vehicle_speed * p.gear1.ratio * p.final_drive.ratio_1


@pytest.mark.parametrize("factor", [0.95, 1.05, 2.0])
def test_operating_point_engine_speed_inconsistent(tmp_path, params, factor):
    value = factor * _kinematic_engine_speed(params)
    msg = load_error(write(tmp_path, set_value(REF_TEXT, "operating_point", "engine_speed", repr(value))))
    assert_names(msg, "operating_point.engine_speed")


@pytest.mark.parametrize("section,key", [("gear1", "ratio"), ("final_drive", "ratio_1"),
                                         ("operating_point", "vehicle_speed")])
def test_operating_point_inconsistent_with_gear_ratios(tmp_path, params, section, key):
    value = 1.1 * getattr(getattr(params, section), key)
    msg = load_error(write(tmp_path, set_value(REF_TEXT, section, key, repr(value))))
    assert_names(msg, "operating_point")


@pytest.mark.parametrize("factor", [0.99, 1.0, 1.01])
def test_operating_point_within_tolerance_loads(tmp_path, params, factor):
    value = factor * _kinematic_engine_speed(params)
    p = load(write(tmp_path, set_value(REF_TEXT, "operating_point", "engine_speed", repr(value))))
    assert p.operating_point.engine_speed == pytest.approx(value)


def test_gear2_ratio_is_free(tmp_path, params):
    """Only the engaged gear (1) ties the engine to the vehicle; gear 2 may be anything in range."""
    p = load(write(tmp_path, set_value(REF_TEXT, "gear2", "ratio", repr(1.5 * params.gear2.ratio))))
    assert p.gear2.ratio == pytest.approx(1.5 * params.gear2.ratio)


# ---------------------------------------------------------------------- from_dict, replace
def test_from_dict_errors_name_field_and_source(params):
    cases = []
    data = to_dict(params)
    data["gear1"]["ratio"] = "fast"
    cases.append((data, "gear1.ratio"))
    data = to_dict(params)
    del data["tyre"]["k"]
    cases.append((data, "tyre.k"))
    data = to_dict(params)
    data["hub"]["J"] = float("nan")
    cases.append((data, "hub.J"))
    data = to_dict(params)
    data["extra"] = {}
    cases.append((data, "extra"))
    data = to_dict(params)
    del data["vehicle"]
    cases.append((data, "vehicle"))
    for data, name in cases:
        with pytest.raises(InputError) as info:
            from_dict(data, source="user/model.toml")
        msg = str(info.value)
        assert "\n" not in msg and "user/model.toml" in msg and name in msg, msg


def test_replace_revalidates(params):
    q = P.replace(params, {"crank.k": 2 * params.crank.k})
    assert q.crank.k == 2 * params.crank.k and q.damper == params.damper
    with pytest.raises(InputError, match=r"crank\.k"):
        P.replace(params, {"crank.k": -1.0})
    with pytest.raises(InputError, match=r"crank\.stiffness"):
        P.replace(params, {"crank.stiffness": 1.0})


def test_flat_and_bounds_agree(params):
    flat = P.flat(params)
    bounds = P.bounds(params)
    assert list(flat) == list(bounds)
    for name, value in flat.items():
        lo, hi, _ = bounds[name]
        assert lo <= value <= hi, name


# --------------------------------------------------------------------- provenance notes
TAG = re.compile(r"\[(lit|geometry|plausible|Simscape|TDL|paper|calibrated)\]")
VALUE_LINE = re.compile(r"^\s*[A-Za-z_][\w-]*\s*=")


def test_every_value_has_a_provenance_note():
    lines = REF_TEXT.splitlines()
    missing = []
    for i, line in enumerate(lines):
        if not VALUE_LINE.match(line):
            continue
        code, _, comment = line.partition("#")
        if TAG.search(comment):
            continue
        # a multi-line array may carry its note in the comment block just above it
        if code.rstrip().endswith("["):
            j = i - 1
            while j >= 0 and lines[j].lstrip().startswith("#") and not TAG.search(lines[j]):
                j -= 1
            if j >= 0 and lines[j].lstrip().startswith("#"):
                continue
        missing.append(f"line {i + 1}: {line.strip()}")
    assert not missing, "values without a provenance tag:\n" + "\n".join(missing)


def test_provenance_scan_sees_every_field():
    """Every field of the file is on a value line the scan above looked at."""
    seen = set()
    current = None
    for line in REF_TEXT.splitlines():
        if m := _HEADER.match(line):
            current = m.group(1)
        elif VALUE_LINE.match(line):
            seen.add(f"{current}.{line.split('=')[0].strip()}")
    assert {f"{s}.{k}" for s, k in ALL_FIELDS} <= seen


# ---------------------------------------------------------- parameters -> model structure
def _dp(model, expr) -> dict[str, float]:
    """Nonzero entries of d(expr)/dp at the nominal parameters, by parameter name."""
    g = np.asarray(ca.Function("g", [model.p_sym], [ca.jacobian(expr, model.p_sym)])(model.p0)).ravel()
    return {model.p_names[i]: g[i] for i in np.flatnonzero(g)}


def test_propshaft_has_one_element_inertia_and_stiffness():
    units = [f.metadata["unit"] for f in dataclasses.fields(PropshaftParams)]
    assert units.count("kg m^2") == 1 and units.count("N m/rad") == 1


@pytest.mark.parametrize("elements", [None, 8])
@pytest.mark.parametrize("variant", ["no-backlash", "backlash"])
def test_propshaft_is_uniform_by_construction(params, variant, elements):
    if elements is not None:
        params = P.replace(params, {"propshaft.elements": elements})
    n = params.propshaft.elements
    model = dctctrl.build(params, variant)
    names = [f"SH{i + 1}" for i in range(n)]
    assert [b for b in model.body_names if b.startswith("SH")] == names
    J = model.body_inertia(model.p_sym)
    for b in names:
        # each element inertia IS the one parameter J_element, not a copy of its value
        assert _dp(model, J[model.body_names.index(b)]) == {"propshaft.J_element": 1.0}
    springs = [c for c in model.graph.components if c.group == "propshaft"]
    assert len(springs) == n + 1
    ends = ["FD3", *names, "DIFF"]
    assert [(s.a, s.b) for s in springs] == list(zip(ends, ends[1:]))
    for s in springs:
        assert _dp(model, s.k) == {"propshaft.k_element": 1.0}
        assert _dp(model, s.c) == {"propshaft.c_element": 1.0}


@pytest.mark.parametrize("variant", ["no-backlash", "backlash"])
def test_vehicle_inertia_is_mass_times_radius_squared_plus_the_tyre_belts(params, models, variant):
    """The belts roll with the road beyond the sidewall springs: both add to the vehicle's inertia."""
    model = models[variant]
    iT = model.body_names.index("T")
    J_T = float(model.body_inertia(model.p0)[iT])
    v = params.vehicle
    assert params.tyre.J_belt > 0
    assert J_T == pytest.approx(v.mass * v.wheel_radius**2 + 2 * params.tyre.J_belt, rel=1e-14)
    # and it follows the parameters, not a number frozen at build time
    p = model.p0.copy()
    p[model.p_names.index("vehicle.mass")] *= 2.0
    p[model.p_names.index("vehicle.wheel_radius")] *= 1.5
    p[model.p_names.index("tyre.J_belt")] *= 3.0
    expected = 2.0 * 1.5**2 * v.mass * v.wheel_radius**2 + 3.0 * 2 * params.tyre.J_belt
    assert float(model.body_inertia(p)[iT]) == pytest.approx(expected, rel=1e-14)
    # the vehicle is its own coordinate: its generalized mass is that inertia
    i, s = model.coordinate_of("T")
    assert s == 1.0 and float(model.mass(model.p0)[i]) == pytest.approx(J_T, rel=1e-14)


@pytest.mark.parametrize("variant", ["no-backlash", "backlash"])
def test_two_wheels_are_lumped_in_parallel(params, models, variant):
    model = models[variant]
    J = model.body_inertia(model.p0)
    assert float(J[model.body_names.index("H")]) == pytest.approx(2 * params.hub.J, rel=1e-14)
    comps = {c.name: c for c in model.graph.components}
    for name, sec in (("half_shaft", params.half_shaft), ("tyre", params.tyre)):
        k = float(ca.Function("k", [model.p_sym], [comps[name].k])(model.p0))
        c = float(ca.Function("c", [model.p_sym], [comps[name].c])(model.p0))
        assert k == pytest.approx(2 * sec.k, rel=1e-14) and c == pytest.approx(2 * sec.c, rel=1e-14)


@pytest.mark.parametrize("old, new, field", [
    ("gear_gap = 0.00612", "gear_gap = 0.0035", "synchronizer.gear_gap"),
    ("travel = 0.0085", "travel = 0.0063", "synchronizer.travel"),
    ("mu_static = 0.12", "mu_static = 0.08", "synchronizer.mu_static"),
    ("film_dry = 5.0e-6", "film_dry = 6.0e-5", "film_dry"),
])
def test_cross_field_rules(tmp_path, old, new, field):
    assert old in REF_TEXT
    msg = load_error(write(tmp_path, REF_TEXT.replace(old, new, 1)))
    assert field in msg and "\n" not in msg


# ------------------------------------------------------------- line-pressure rate limit
def test_p_rate_max_is_a_rate_a_regulator_can_follow(params):
    """The reference regulator needs 10..50 ms for its full pressure range: neither a step nor a crawl."""
    a = params.actuator
    assert a.p_rate_max == 5e8
    assert 0.01 <= a.p_max / a.p_rate_max <= 0.05  # [s] time to ramp 0 -> p_max


@pytest.mark.parametrize("value, words", [
    ("1.0e12", "above its upper bound 1e+11 [Pa/s]"),
    ("1.0e5", "below its lower bound 1e+06 [Pa/s]"),
    ("0.0", "must be positive [Pa/s]"),
    ("-5.0e8", "must be positive [Pa/s]"),
    ("nan", "is not finite"),
    ("inf", "is not finite"),
    ('"fast"', "must be a number"),
])
def test_p_rate_max_bad_values_name_field_and_file(tmp_path, value, words):
    path = write(tmp_path, set_value(REF_TEXT, "actuator", "p_rate_max", value))
    msg = load_error(path)
    assert msg.startswith(f"{path}: actuator.p_rate_max") and words in msg, msg


def test_p_rate_max_missing_names_field_unit_and_file(tmp_path):
    path = write(tmp_path, delete_key(REF_TEXT, "actuator", "p_rate_max"))
    assert load_error(path) == f"{path}: missing parameter 'actuator.p_rate_max' [Pa/s]"
