"""The one place where the DCT powertrain of the paper's Fig. 1 is assembled.

Both model variants come from this single description; only component *types*
change:

============================  ==============================  ===============================
element                       ``variant="no-backlash"``       ``variant="backlash"``
============================  ==============================  ===============================
gear pairs 1 and 2            :class:`RigidGearPair`          :class:`CompliantGearPair` with
                                                              lash and bearing x/y masses
synchronizer 1, engaged 2     :class:`LockedSynchronizer`     :class:`LashedSynchronizer`
synchronizer 2 slipping       :class:`OpenSynchronizer`       :class:`OpenSynchronizer`
============================  ==============================  ===============================

With synchronizer 2 engaged the no-backlash model has 14 DOF and the backlash
model 22; with synchronizer 2 slipping the hub S2 adds one DOF to the first.
(The paper says 23 for the backlash model, but its own equations 1-23, with
eq. 4 missing from the print, define 22 coordinates; see docs/model.md.)
"""

from __future__ import annotations

from dctctrl.assembly import Graph, Model, parameter_symbols
from dctctrl.components import (
    Bearing,
    CompliantGearPair,
    Engine,
    Inertia,
    LashedSynchronizer,
    LockedClutch,
    LockedSynchronizer,
    LossToGround,
    Mass,
    OpenSynchronizer,
    OpenWetClutch,
    RigidGearPair,
    Shaft,
    TorqueSource,
    VehicleLoad,
)
from dctctrl.errors import InputError
from dctctrl.params import PowertrainParams, flat

VARIANTS = ("no-backlash", "backlash")
SYNC_STATES = ("engaged", "open")


def propshaft_bodies(params: PowertrainParams) -> list[str]:
    """Names of the propeller-shaft element inertias, FD3 side first."""
    return [f"SH{i + 1}" for i in range(params.propshaft.elements)]


def topology(params: PowertrainParams, P: dict, variant: str = "no-backlash", sync2: str = "engaged") -> Graph:
    """Describe the powertrain as a component graph.

    Parameters
    ----------
    params : PowertrainParams
        Validated parameter set (structural values such as the engine map and the
        number of propshaft elements are read from it directly).
    P : dict
        ``"section.field"`` -> CasADi symbol for every scalar parameter.
    variant : {"no-backlash", "backlash"}
    sync2 : {"engaged", "open"}
        State of synchronizer 2 (the one being engaged in a shift).
    """
    if variant not in VARIANTS:
        raise InputError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    if sync2 not in SYNC_STATES:
        raise InputError(f"sync2 state must be one of {', '.join(SYNC_STATES)}, got {sync2!r}")
    backlash = variant == "backlash"
    g = Graph(params.name)

    def shaft(name, a, b, k=None, c=None, scale=1.0, group=None):
        k = P[f"{name}.k"] if k is None else k
        c = P[f"{name}.c"] if c is None else c
        return Shaft(name, a, b, scale * k, scale * c, group=group)

    def gear_pair(sec, gear, pinion, idx):
        if not backlash:
            return [RigidGearPair(sec, gear, pinion, P[f"{sec}.ratio"])]
        x, y = f"x{idx}", f"y{idx}"
        return [
            Mass(x, P[f"{sec}.bearing_mass_gear"]),
            Mass(y, P[f"{sec}.bearing_mass_pinion"]),
            Bearing(f"{sec}_bearing_gear", x, P[f"{sec}.bearing_k"], P[f"{sec}.bearing_c"], group=f"{sec}_bearings"),
            Bearing(f"{sec}_bearing_pinion", y, P[f"{sec}.bearing_k"], P[f"{sec}.bearing_c"],
                    group=f"{sec}_bearings"),
            CompliantGearPair(sec, gear, pinion, P[f"{sec}.r_gear"], P[f"{sec}.ratio"], P[f"{sec}.mesh_k"],
                              P[f"{sec}.mesh_c"], P[f"{sec}.lash"], gear_bearing=x, pinion_bearing=y,
                              group=f"{sec}_mesh"),
        ]

    def synchronizer(sec, gear, hub, state):
        if state == "open":
            return OpenSynchronizer(sec, gear, hub, input_name="T_sync")
        if not backlash:
            return LockedSynchronizer(sec, gear, hub)
        return LashedSynchronizer(sec, gear, hub, P[f"{sec}.spline_k"], P[f"{sec}.spline_c"], P[f"{sec}.lash"],
                                  group=f"{sec}_teeth")

    e = params.engine
    # Declaration order sets each rigid group's root body (its state's name).
    g.add(
        Inertia("e", P["engine.J"]),
        Engine("engine", "e", e.speed_grid_rad_s, e.throttle_grid, e.torque_nm),
        Inertia("F", P["flywheel.J"]),
        shaft("crank", "e", "F"),
        Inertia("D", P["drum.J"]),
        shaft("damper", "F", "D"),
        Inertia("C1", P["clutch1.J"]),
        LockedClutch("clutch1", "D", "C1"),
        # branch 1: input shaft 1, gear 1, synchronizer 1 (engaged), output shaft 1
        Inertia("G1", P["gear1.J_gear"]),
        shaft("input_shaft_1", "C1", "G1"),
        LossToGround("gear1_loss", "G1", P["gear1.loss_c"]),
        Inertia("P1", P["gear1.J_pinion"]),
        *gear_pair("gear1", "G1", "P1", 1),
        Inertia("S1", P["sync1.J_hub"]),
        synchronizer("sync1", "P1", "S1", "engaged"),
        Inertia("FD3", P["final_drive.J_gear"]),
        Inertia("FD1", P["final_drive.J_pinion_1"]),
        RigidGearPair("final_drive_1", "FD1", "FD3", P["final_drive.ratio_1"]),
        LossToGround("final_drive_1_loss", "FD1", P["final_drive.loss_c_1"]),
        shaft("output_shaft_1", "S1", "FD1"),
        # branch 2: open clutch 2, input shaft 2, gear 2, synchronizer 2, output shaft 2
        Inertia("C2", P["clutch2.J"]),
        OpenWetClutch("clutch2", "D", "C2", P["clutch2.drag_c"], P["clutch2.drag_torque"],
                      P["clutch2.drag_slip_ref"]),
        Inertia("G2", P["gear2.J_gear"]),
        shaft("input_shaft_2", "C2", "G2"),
        LossToGround("gear2_loss", "G2", P["gear2.loss_c"]),
        Inertia("P2", P["gear2.J_pinion"]),
        *gear_pair("gear2", "G2", "P2", 2),
        Inertia("S2", P["sync2.J_hub"]),
        synchronizer("sync2", "P2", "S2", sync2),
        Inertia("FD2", P["final_drive.J_pinion_2"]),
        RigidGearPair("final_drive_2", "FD2", "FD3", P["final_drive.ratio_2"]),
        LossToGround("final_drive_2_loss", "FD2", P["final_drive.loss_c_2"]),
        shaft("output_shaft_2", "S2", "FD2"),
    )
    if sync2 == "engaged":
        g.add(TorqueSource("sync_excitation", "S2", "T_sync", "torque applied to the synchronizer-2 hub"))

    # propeller shaft: uniform elements between FD3 and the differential
    elements = propshaft_bodies(params)
    ends = ["FD3", *elements, "DIFF"]
    g.add(*(Inertia(b, P["propshaft.J_element"]) for b in elements))
    g.add(Inertia("DIFF", P["differential.J"]), LossToGround("differential_loss", "DIFF", P["differential.loss_c"]))
    g.add(*(
        shaft(f"propshaft_{i + 1}", a, b, P["propshaft.k_element"], P["propshaft.c_element"], group="propshaft")
        for i, (a, b) in enumerate(zip(ends, ends[1:]))
    ))

    # two driven wheels lumped into one: half-shafts and tyres in parallel
    g.add(
        Inertia("H", 2 * P["hub.J"]),
        shaft("half_shaft", "DIFF", "H", scale=2.0, group="half_shafts"),
        Inertia("T", P["vehicle.mass"] * P["vehicle.wheel_radius"] ** 2),
        shaft("tyre", "H", "T", scale=2.0, group="tyres"),
        VehicleLoad("road_load", "T", P["vehicle.mass"], P["vehicle.wheel_radius"], P["vehicle.frontal_area"],
                    P["vehicle.drag_coefficient"], P["vehicle.rolling_coefficient"], P["vehicle.grade"],
                    P["vehicle.air_density"], P["vehicle.rolling_speed_ref"]),
    )
    return g


def build(params: PowertrainParams, variant: str = "no-backlash", sync2: str = "engaged") -> Model:
    """Assemble the reference DCT powertrain into a :class:`~dctctrl.assembly.Model`."""
    values = flat(params)
    p_sym, P = parameter_symbols(values)
    graph = topology(params, P, variant, sync2)
    return Model(graph, p_sym, list(values), list(values.values()), variant)
