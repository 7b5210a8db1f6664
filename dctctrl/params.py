"""Powertrain parameter sets: TOML in SI units, loaded into frozen dataclasses.

A parameter file has one table per component (``[crank]``, ``[gear1]``, ...). Every
field is declared below with its unit and a physically plausible range; loading
rejects unknown, missing, mistyped, non-finite and out-of-range values with an
:class:`~dctctrl.errors.InputError` whose one-line message names the file and the
field (``models/x.toml: gear1.ratio = 30 is above its upper bound 10 [-]``).

Scalar float fields are the *model parameters*: :func:`flat` lists them as
``"section.field"`` names, and the assembly turns each into a CasADi symbol so
that calibration can differentiate with respect to it.
"""

from __future__ import annotations

import math
import tomllib
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from dctctrl.errors import InputError
from dctctrl.resources import package_dir

#: Directory of the parameter sets shipped with the package (``models/`` in a checkout).
MODELS_DIR = package_dir("dctctrl.models")
#: The built-in reference model.
REFERENCE_MODEL = MODELS_DIR / "reference.toml"


def spec(unit: str, lo: float, hi: float, doc: str, positive: bool = False, default: float | None = None):
    """Field metadata: SI unit, plausible range [lo, hi], description.

    ``positive=True`` makes the lower bound exclusive of zero (inertias,
    stiffnesses), even when ``lo`` is 0. A field with a ``default`` may be left
    out of a parameter file: it then takes that value (the fields that describe an
    ideal device by default, such as a pressure regulator without error).
    """
    return field(metadata=dict(unit=unit, lo=lo, hi=hi, doc=doc, positive=positive, default=default))


@dataclass(frozen=True)
class InertiaParams:
    J: float = spec("kg m^2", 1e-6, 10.0, "polar moment of inertia", positive=True)


@dataclass(frozen=True)
class ShaftParams:
    k: float = spec("N m/rad", 1.0, 1e8, "torsional stiffness", positive=True)
    c: float = spec("N m s/rad", 0.0, 1e3, "viscous damping in parallel with the spring")


@dataclass(frozen=True)
class TyreParams:
    """Tyre of one driven wheel, as a rigid ring: sidewall spring and damper between rim and belt.

    The rim turns with the hub (its inertia is part of ``hub.J``); the belt and tread
    roll on the road without slip, so ``J_belt`` turns with the vehicle and is
    added to the vehicle's equivalent inertia at the wheel.
    """

    k: float = spec("N m/rad", 1.0, 1e8, "torsional (wind-up) stiffness of the sidewall, rim to belt", positive=True)
    c: float = spec("N m s/rad", 0.0, 1e3, "viscous damping in parallel with the spring")
    J_belt: float = spec("kg m^2", 0.0, 5.0, "polar inertia of the belt and tread (outboard of the sidewall)")


@dataclass(frozen=True)
class EngineParams:
    J: float = spec("kg m^2", 0.01, 2.0, "engine inertia (crank, pistons, rods)", positive=True)
    speed_grid_rad_s: tuple = spec("rad/s", 0.0, 1500.0, "engine map speed breakpoints")
    throttle_grid: tuple = spec("-", 0.0, 1.0, "engine map throttle breakpoints")
    torque_nm: tuple = spec("N m", -500.0, 2000.0, "engine map torque, one row per speed")


@dataclass(frozen=True)
class ClutchParams:
    J: float = spec("kg m^2", 1e-4, 1.0, "clutch hub and plate inertia", positive=True)
    drag_c: float = spec("N m s/rad", 0.0, 10.0, "viscous drag coefficient of the open clutch")
    drag_torque: float = spec("N m", 0.0, 50.0, "drag torque at large slip")
    drag_slip_ref: float = spec(
        "rad/s", 0.01, 100.0, "slip speed over which the drag torque builds up", positive=True
    )


@dataclass(frozen=True)
class GearPairParams:
    J_gear: float = spec("kg m^2", 1e-5, 0.1, "inertia of the gear on the input shaft", positive=True)
    J_pinion: float = spec("kg m^2", 1e-5, 0.1, "inertia of the gear on the output shaft", positive=True)
    ratio: float = spec("-", 0.2, 10.0, "speed ratio gear/pinion, = r_pinion/r_gear", positive=True)
    r_gear: float = spec("m", 0.005, 0.3, "base radius of the input-shaft gear", positive=True)
    mesh_k: float = spec("N/m", 1e6, 1e10, "mesh stiffness along the line of action", positive=True)
    mesh_c: float = spec("N s/m", 0.0, 1e5, "mesh damping along the line of action (in contact)")
    lash: float = spec("m", 0.0, 1e-3, "total backlash along the line of action")
    bearing_mass_gear: float = spec("kg", 0.01, 50.0, "translating mass at the gear bearing", positive=True)
    bearing_mass_pinion: float = spec("kg", 0.01, 50.0, "translating mass at the pinion bearing", positive=True)
    bearing_k: float = spec("N/m", 1e5, 1e10, "bearing radial stiffness", positive=True)
    bearing_c: float = spec("N s/m", 0.0, 1e5, "bearing radial damping")
    loss_c: float = spec("N m s/rad", 0.0, 1.0, "churning/bearing loss to ground at the gear")


@dataclass(frozen=True)
class SynchronizerParams:
    J_hub: float = spec("kg m^2", 1e-5, 0.1, "hub and sleeve inertia", positive=True)
    spline_k: float = spec("N m/rad", 1e3, 1e8, "dog-tooth/spline torsional stiffness", positive=True)
    spline_c: float = spec("N m s/rad", 0.0, 100.0, "dog-tooth/spline damping (in contact)")
    lash: float = spec("rad", 0.0, 0.1, "total angular lash of the engaged dog teeth")


@dataclass(frozen=True)
class FinalDriveParams:
    J_pinion_1: float = spec("kg m^2", 1e-5, 0.1, "final-drive pinion FD1 inertia", positive=True)
    J_pinion_2: float = spec("kg m^2", 1e-5, 0.1, "final-drive pinion FD2 inertia", positive=True)
    J_gear: float = spec("kg m^2", 1e-4, 1.0, "final-drive gear FD3 inertia", positive=True)
    ratio_1: float = spec("-", 1.0, 10.0, "speed ratio FD1/FD3", positive=True)
    ratio_2: float = spec("-", 1.0, 10.0, "speed ratio FD2/FD3", positive=True)
    loss_c_1: float = spec("N m s/rad", 0.0, 1.0, "loss to ground at FD1")
    loss_c_2: float = spec("N m s/rad", 0.0, 1.0, "loss to ground at FD2")


@dataclass(frozen=True)
class PropshaftParams:
    elements: int = spec("-", 1, 64, "number of lumped elements (inertias)", positive=True)
    J_element: float = spec("kg m^2", 1e-5, 0.1, "inertia of one element", positive=True)
    k_element: float = spec("N m/rad", 1e3, 1e8, "stiffness of one of the elements+1 springs", positive=True)
    c_element: float = spec("N m s/rad", 0.0, 100.0, "damping of one spring (material damping)")


@dataclass(frozen=True)
class DifferentialParams:
    J: float = spec("kg m^2", 1e-3, 1.0, "differential case and crown wheel inertia", positive=True)
    loss_c: float = spec("N m s/rad", 0.0, 1.0, "loss to ground at the differential")


@dataclass(frozen=True)
class VehicleParams:
    mass: float = spec("kg", 100.0, 60000.0, "vehicle mass", positive=True)
    wheel_radius: float = spec("m", 0.15, 0.8, "rolling radius", positive=True)
    frontal_area: float = spec("m^2", 0.5, 15.0, "frontal area", positive=True)
    drag_coefficient: float = spec("-", 0.1, 1.5, "aerodynamic drag coefficient", positive=True)
    rolling_coefficient: float = spec("-", 0.0, 0.05, "rolling resistance coefficient")
    grade: float = spec("rad", -0.3, 0.3, "road incline, positive uphill")
    air_density: float = spec("kg/m^3", 0.9, 1.4, "air density", positive=True)
    rolling_speed_ref: float = spec(
        "m/s", 1e-3, 1.0, "speed over which rolling resistance builds up from standstill", positive=True
    )


@dataclass(frozen=True)
class OperatingPointParams:
    engine_speed: float = spec("rad/s", 10.0, 1000.0, "engine speed", positive=True)
    vehicle_speed: float = spec("rad/s", 0.1, 300.0, "wheel (vehicle) angular speed", positive=True)
    throttle: float = spec("-", 0.0, 1.0, "throttle position")


@dataclass(frozen=True)
class SynchronizerMechanismParams:
    """Geometry and friction of synchronizer 2 (the one engaged in a shift)."""

    ring_J: float = spec("kg m^2", 1e-5, 0.01, "blocker ring inertia", positive=True)
    cone_radius: float = spec("m", 0.01, 0.1, "mean friction radius of the cone", positive=True)
    cone_angle: float = spec("rad", 0.03, 0.3, "cone half angle", positive=True)
    cone_width: float = spec("m", 0.002, 0.03, "axial width of the cone friction surface", positive=True)
    mu_dynamic: float = spec("-", 0.02, 0.3, "cone sliding friction coefficient", positive=True)
    mu_static: float = spec("-", 0.02, 0.4, "cone static friction coefficient", positive=True)
    oil_viscosity: float = spec("Pa s", 1e-4, 0.2, "dynamic viscosity of the oil in the cone", positive=True)
    film_free: float = spec("m", 1e-5, 2e-3, "oil gap of the open cone (first and second free fly)", positive=True)
    film_contact: float = spec("m", 1e-6, 5e-4, "oil film thickness when the ring first touches the cone",
                               positive=True)
    film_dry: float = spec("m", 1e-7, 5e-5, "film thickness at which asperities carry the load (dry)",
                           positive=True)
    index_radius: float = spec("m", 0.01, 0.1, "pitch radius of the chamfered teeth", positive=True)
    chamfer_angle: float = spec("rad", 0.5, 1.4, "chamfer angle beta of ring and dog teeth", positive=True)
    mu_chamfer: float = spec("-", 0.0, 0.3, "friction coefficient on the chamfers")
    ring_gap: float = spec("m", 1e-4, 0.01, "sleeve travel from neutral to the ring chamfers", positive=True)
    ring_chamfer_length: float = spec("m", 1e-4, 5e-3, "axial length of the ring chamfers", positive=True)
    gear_gap: float = spec("m", 1e-3, 0.02, "sleeve travel from neutral to the gear dog chamfers", positive=True)
    dog_chamfer_length: float = spec("m", 1e-4, 5e-3, "axial length of the dog chamfers", positive=True)
    dog_hit_fraction: float = spec("-", 0.05, 0.95, "where along the dog chamfer the sleeve tooth lands",
                                   positive=True)
    travel: float = spec("m", 2e-3, 0.03, "sleeve travel at the end stop", positive=True)
    chamfer_k: float = spec("N/m", 1e5, 1e10, "chamfer contact normal stiffness", positive=True)
    chamfer_c: float = spec("N s/m", 0.0, 1e5, "chamfer contact normal damping")
    sliding_speed_ref: float = spec("m/s", 1e-6, 0.1, "speed over which chamfer friction builds up",
                                    positive=True)


@dataclass(frozen=True)
class ActuatorParams:
    """Hydraulic actuation of synchronizer 2: on/off solenoid valves and a double-acting piston."""

    p_max: float = spec("Pa", 1e5, 5e7, "highest line pressure the actuator accepts", positive=True)
    # Bounds: 1e6 Pa/s is 10 MPa in 10 s, slower than any shift valve; 1e11 Pa/s is 10 MPa in 0.1 ms,
    # faster than the spool of any proportional valve can move.
    p_rate_max: float = spec("Pa/s", 1e6, 1e11, "largest rate of change of the line-pressure command that the "
                             "line-pressure regulator follows", positive=True)
    piston_area_apply: float = spec("m^2", 1e-5, 0.01, "piston area of the apply chamber A", positive=True)
    piston_area_release: float = spec("m^2", 1e-5, 0.01, "piston area of the release chamber B", positive=True)
    dead_volume_apply: float = spec("m^3", 1e-8, 1e-3, "volume of chamber A at neutral", positive=True)
    dead_volume_release: float = spec("m^3", 1e-8, 1e-3, "volume of chamber B at full travel", positive=True)
    bulk_modulus: float = spec("Pa", 1e8, 2e9, "effective bulk modulus of oil and lines", positive=True)
    oil_density: float = spec("kg/m^3", 700.0, 1000.0, "oil density", positive=True)
    discharge_coefficient: float = spec("-", 0.3, 1.0, "orifice discharge coefficient", positive=True)
    valve_area: float = spec("m^2", 1e-8, 1e-4, "flow area of a fully open solenoid valve", positive=True)
    valve_time_constant: float = spec("s", 1e-4, 0.05, "solenoid valve opening lag", positive=True)
    laminar_pressure: float = spec("Pa", 1e2, 1e6, "pressure drop below which orifice flow turns laminar",
                                   positive=True)
    moving_mass: float = spec("kg", 0.01, 5.0, "sleeve, fork and piston mass", positive=True)
    seal_friction: float = spec("N", 0.0, 500.0, "Coulomb friction of the piston seals")
    seal_damping: float = spec("N s/m", 0.0, 1e4, "viscous friction of seals, fork and sleeve")
    seal_speed_ref: float = spec("m/s", 1e-5, 0.1, "speed over which seal friction builds up", positive=True)
    detent_k: float = spec("N/m", 0.0, 1e6, "detent spring rate at neutral")
    detent_travel: float = spec("m", 1e-4, 5e-3, "travel after which the detent ball has dropped out",
                                positive=True)
    stop_k: float = spec("N/m", 1e5, 1e10, "end-stop contact stiffness", positive=True)
    stop_c: float = spec("N s/m", 0.0, 1e5, "end-stop contact damping")
    # The regulator and the command's timing: ideal by default; a parameter spread (dctctrl.spread) varies them.
    regulator_gain: float = spec("-", 0.5, 1.5, "line pressure delivered per unit of commanded pressure",
                                 positive=True, default=1.0)
    regulator_offset: float = spec("Pa", -1e6, 1e6, "line pressure delivered at zero command (added to "
                                   "gain x command; the line pressure never falls below 0 Pa)", default=0.0)
    command_delay: float = spec("s", 0.0, 0.05, "lag of the executed command behind its schedule (the "
                                "controller's timing error); the command's clock reads t - command_delay",
                                default=0.0)


@dataclass(frozen=True)
class PowertrainParams:
    """A whole powertrain parameter set, one attribute per component table."""

    engine: EngineParams
    flywheel: InertiaParams
    crank: ShaftParams
    damper: ShaftParams
    drum: InertiaParams
    clutch1: InertiaParams
    input_shaft_1: ShaftParams
    gear1: GearPairParams
    sync1: SynchronizerParams
    output_shaft_1: ShaftParams
    clutch2: ClutchParams
    input_shaft_2: ShaftParams
    gear2: GearPairParams
    sync2: SynchronizerParams
    output_shaft_2: ShaftParams
    final_drive: FinalDriveParams
    propshaft: PropshaftParams
    differential: DifferentialParams
    half_shaft: ShaftParams
    hub: InertiaParams
    tyre: TyreParams
    vehicle: VehicleParams
    operating_point: OperatingPointParams
    synchronizer: SynchronizerMechanismParams
    actuator: ActuatorParams
    name: str = "model"
    source: str = "<memory>"


#: Plausible ranges of particular components, narrower than their type's range.
#: Calibration searches only inside these.
COMPONENT_BOUNDS = {
    "flywheel.J": (0.02, 0.5),
    "drum.J": (0.005, 0.15),
    "clutch1.J": (0.005, 0.15),
    "hub.J": (0.05, 1.5),
    "crank.k": (5e4, 2e6),
    "damper.k": (300.0, 1e4),
    "input_shaft_1.k": (1e4, 1e6),
    "output_shaft_1.k": (1e4, 1e6),
    "input_shaft_2.k": (1e4, 1e6),
    "output_shaft_2.k": (1e4, 1e6),
    "half_shaft.k": (3e3, 6e4),
    "tyre.k": (1e4, 3e5),
    "clutch2.J": (0.005, 0.1),
    "final_drive.J_gear": (0.002, 0.2),
    "differential.J": (0.005, 0.3),
    "propshaft.J_element": (2e-5, 0.02),  # down to a 1/32 share of a shaft (refinement)
    "propshaft.k_element": (1e4, 2e7),  # down to a 60 x 1.5 mm tube in 2 elements (refinement)
}

#: Table name -> section dataclass, in file order.
SECTIONS = {
    name: cls for name, cls in typing.get_type_hints(PowertrainParams).items() if name not in ("name", "source")
}


#: ``"section.field"`` of every scalar float field (the model parameters; :func:`flat` gives their values).
SCALAR_NAMES = frozenset(f"{s}.{f.name}" for s, cls in SECTIONS.items() for f in fields(cls) if f.type in ("float", float))


def _check_number(value: Any, where: str, meta: dict, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where} must be a number, got {type(value).__name__} {value!r}")
    if integer and not float(value).is_integer():
        raise InputError(f"{where} = {value!r} must be an integer")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{where} = {value} is not finite")
    if meta["positive"] and value <= 0.0:
        raise InputError(f"{where} = {value:g} must be positive [{meta['unit']}]")
    if value < meta["lo"]:
        raise InputError(f"{where} = {value:g} is below its lower bound {meta['lo']:g} [{meta['unit']}]")
    if value > meta["hi"]:
        raise InputError(f"{where} = {value:g} is above its upper bound {meta['hi']:g} [{meta['unit']}]")
    return int(value) if integer else value


def _check_array(value: Any, where: str, meta: dict, depth: int) -> tuple:
    if not isinstance(value, list) or not value:
        raise InputError(f"{where} must be a non-empty {'table of rows' if depth == 2 else 'list'}")
    if depth == 2:
        return tuple(_check_array(row, f"{where}[{i}]", meta, 1) for i, row in enumerate(value))
    return tuple(_check_number(v, f"{where}[{i}]", meta) for i, v in enumerate(value))


def _build_section(cls, table: Any, section: str, source: str):
    if not isinstance(table, dict):
        raise InputError(f"{source}: [{section}] must be a table")
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if key not in known:
            raise InputError(f"{source}: unknown parameter '{section}.{key}' (known: {', '.join(known)})")
    values = {}
    for name, f in known.items():
        where = f"{source}: {section}.{name}"
        if name not in table and f.metadata.get("default") is not None:
            values[name] = f.metadata["default"]
            continue
        if name not in table:
            raise InputError(f"{source}: missing parameter '{section}.{name}' [{f.metadata['unit']}]")
        if f.type in ("tuple", tuple):
            depth = 2 if name == "torque_nm" else 1
            values[name] = _check_array(table[name], where, f.metadata, depth)
        else:
            meta = dict(f.metadata)
            meta["lo"], meta["hi"] = COMPONENT_BOUNDS.get(f"{section}.{name}", (meta["lo"], meta["hi"]))
            values[name] = _check_number(table[name], where, meta, integer=f.type in ("int", int))
    return cls(**values)


def _check_consistency(p: PowertrainParams) -> None:
    """Rules that involve more than one field."""
    src, e = p.source, p.engine
    for grid_name in ("speed_grid_rad_s", "throttle_grid"):
        grid = getattr(e, grid_name)
        if len(grid) < 2 or any(b <= a for a, b in zip(grid, grid[1:])):
            raise InputError(f"{src}: engine.{grid_name} must hold at least 2 strictly increasing values")
    if len(e.torque_nm) != len(e.speed_grid_rad_s) or any(len(r) != len(e.throttle_grid) for r in e.torque_nm):
        raise InputError(
            f"{src}: engine.torque_nm must have {len(e.speed_grid_rad_s)} rows (speeds) of "
            f"{len(e.throttle_grid)} values (throttles)"
        )
    sy = p.synchronizer
    trap = sy.gear_gap + (1 - sy.dog_hit_fraction) * sy.dog_chamfer_length
    order = [("synchronizer.ring_gap + ring_chamfer_length", sy.ring_gap + sy.ring_chamfer_length),
             ("synchronizer.gear_gap", sy.gear_gap), ("the trap position gear_gap + (1-dog_hit_fraction)*"
                                                      "dog_chamfer_length", trap),
             ("synchronizer.travel", sy.travel)]
    for (na, a), (nb, b) in zip(order, order[1:]):
        if not a < b:
            raise InputError(f"{src}: sleeve positions out of order: {na} = {a:g} m must be below {nb} = {b:g} m")
    if sy.mu_static < sy.mu_dynamic:
        raise InputError(f"{src}: synchronizer.mu_static = {sy.mu_static:g} is below mu_dynamic = {sy.mu_dynamic:g}")
    if not sy.film_dry < sy.film_contact <= sy.film_free:
        raise InputError(f"{src}: synchronizer films must satisfy film_dry < film_contact <= film_free")
    op = p.operating_point
    kinematic = op.vehicle_speed * p.gear1.ratio * p.final_drive.ratio_1
    if abs(kinematic - op.engine_speed) > 0.02 * op.engine_speed:
        raise InputError(
            f"{src}: operating_point.engine_speed = {op.engine_speed:g} rad/s disagrees with "
            f"vehicle_speed x gear1.ratio x final_drive.ratio_1 = {kinematic:g} rad/s by more than 2%"
        )


def load(path: str | Path) -> PowertrainParams:
    """Load and validate a powertrain parameter file.

    Parameters
    ----------
    path : str or Path
        TOML file in SI units; see ``models/reference.toml``.

    Raises
    ------
    InputError
        One line naming the file and the offending field.
    """
    path = Path(path)
    return from_dict(read_toml(path, "parameter file"), name=path.stem, source=str(path))


def read_toml(path: Path, what: str) -> dict:
    """Read a TOML file; any failure is one :class:`InputError` line naming the file."""
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{source}: cannot read {what} ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{source}: not a UTF-8 text file (byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source}: invalid TOML: {' '.join(str(exc).split())}") from None


def from_dict(data: dict, name: str = "model", source: str = "<memory>") -> PowertrainParams:
    """Validate a nested dict (as read from TOML) into :class:`PowertrainParams`."""
    for key in data:
        if key not in SECTIONS:
            raise InputError(f"{source}: unknown table [{key}] (known: {', '.join(SECTIONS)})")
    sections = {}
    for section in SECTIONS:
        if section not in data:
            raise InputError(f"{source}: missing table [{section}]")
        sections[section] = _build_section(SECTIONS[section], data[section], section, source)
    p = PowertrainParams(**sections, name=name, source=source)
    _check_consistency(p)
    return p


def to_dict(p: PowertrainParams) -> dict:
    """The nested dict that :func:`from_dict` accepts (tuples become lists)."""

    def plain(v):
        return [plain(x) for x in v] if isinstance(v, tuple) else v

    return {
        s: {f.name: plain(getattr(getattr(p, s), f.name)) for f in fields(getattr(p, s))} for s in SECTIONS
    }


def scalar_fields(p: PowertrainParams):
    """Yield ``(name, value, metadata)`` for every scalar float parameter."""
    for s in SECTIONS:
        sec = getattr(p, s)
        for f in fields(sec):
            if f.type in ("float", float):
                yield f"{s}.{f.name}", getattr(sec, f.name), f.metadata


def flat(p: PowertrainParams) -> dict[str, float]:
    """All scalar float parameters as ``{"section.field": value}``, in file order."""
    return {name: value for name, value, _ in scalar_fields(p)}


def defining(p: PowertrainParams) -> dict[str, float]:
    """:func:`flat` without the fields that sit at their ``default`` (an ideal device): the values
    that tell two models apart, so that a file written before such a field existed has the same ones."""
    return {name: value for name, value, m in scalar_fields(p) if m.get("default") is None or value != m["default"]}


def bounds(p: PowertrainParams) -> dict[str, tuple[float, float, str]]:
    """``{"section.field": (lo, hi, unit)}`` for every scalar float parameter."""
    return {name: (*COMPONENT_BOUNDS.get(name, (m["lo"], m["hi"])), m["unit"]) for name, _, m in scalar_fields(p)}


def replace(p: PowertrainParams, values: dict[str, float]) -> PowertrainParams:
    """A copy of ``p`` with some ``"section.field"`` values changed, re-validated."""
    data = to_dict(p)
    for name, value in values.items():
        section, _, key = name.partition(".")
        if section not in data or key not in data[section]:
            raise InputError(f"{p.source}: unknown parameter '{name}'")
        data[section][key] = value
    return from_dict(data, name=p.name, source=p.source)


def reference() -> PowertrainParams:
    """The built-in reference parameter set (``models/reference.toml``)."""
    return load(REFERENCE_MODEL)


def resolve_named(arg: str | Path, folder: Path) -> Path:
    """Map an argument that is a path, or the stem of a TOML file in ``folder``, to a file."""
    path = Path(arg)
    if path.suffix != ".toml" and not path.exists():
        candidate = folder / f"{arg}.toml"
        if candidate.exists():
            return candidate
    return path


def resolve_model(model: str | Path | None) -> Path:
    """Map a model argument (None, a name in ``models/`` or a path) to a file."""
    return REFERENCE_MODEL if model is None else resolve_named(model, MODELS_DIR)

