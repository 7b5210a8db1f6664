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
    Chamber,
    ChamferContact,
    ConeClutch,
    Detent,
    EndStop,
    Piston,
    RigidCoupling,
    SolenoidValve,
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
#: Stages of a synchronizer-2 engagement, in order (BRIEF section 3). The cone may
#: break loose again after locking: it slides in "blocking" (ring on its lugs) or in
#: "unblocking_slip" (ring turned by the chamfer); see :mod:`dctctrl.stages`.
STAGES = ("free_fly_1", "cone_wiping", "blocking", "cone_lock", "ring_unblocking", "unblocking_slip", "free_fly_2",
          "dog_indexing", "engaged")
#: Synchronizer-2 states for linear analysis (no actuator), then the engagement stages.
SYNC_STATES = ("engaged", "open") + tuple(f"stage:{s}" for s in STAGES)

#: Values a simulation sets at each stage transition (positions at which couplings
#: closed, sides of the chamfer faces); they enter the model as parameters so that
#: one assembled model serves every run.
STAGE_PARAMETERS = {
    "stage.ring_offset": 0.0,  # rad, ring - hub angle while the ring sits on its lugs
    "stage.cone_offset": 0.0,  # rad, ring - gear angle while the cone is locked
    "stage.gear_offset": 0.0,  # rad, gear - hub angle when the sleeve trapped the gear
    "stage.ring_anchor": 0.0,  # rad, ring - hub angle where the sleeve met the ring chamfer
    "stage.dog_anchor": 0.0,  # rad, gear - hub angle where the sleeve met the dog chamfer
    "stage.cone_sign": 1.0,  # -, sign of the cone slip while the cone slides
    "stage.ring_side": 1.0,  # -, which way the ring chamfer face leans
    "stage.dog_side": 1.0,  # -, which way the dog chamfer face leans (chamfer alignment)
}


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
    stage = sync2.removeprefix("stage:") if sync2.startswith("stage:") else None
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
        Inertia("FD2", P["final_drive.J_pinion_2"]),
        RigidGearPair("final_drive_2", "FD2", "FD3", P["final_drive.ratio_2"]),
        LossToGround("final_drive_2_loss", "FD2", P["final_drive.loss_c_2"]),
        shaft("output_shaft_2", "S2", "FD2"),
    )
    if stage is None:
        g.add(synchronizer("sync2", "P2", "S2", sync2))
        if sync2 == "engaged":
            g.add(TorqueSource("sync_excitation", "S2", "T_sync", "torque applied to the synchronizer-2 hub"))
    else:
        g.add(*synchronizer2_engagement(params, P, stage, backlash))

    # propeller shaft: uniform elements between FD3 and the differential
    elements = propshaft_bodies(params)
    ends = ["FD3", *elements, "DIFF"]
    g.add(*(Inertia(b, P["propshaft.J_element"]) for b in elements))
    g.add(Inertia("DIFF", P["differential.J"]), LossToGround("differential_loss", "DIFF", P["differential.loss_c"]))
    g.add(*(
        shaft(f"propshaft_{i + 1}", a, b, P["propshaft.k_element"], P["propshaft.c_element"], group="propshaft")
        for i, (a, b) in enumerate(zip(ends, ends[1:]))
    ))

    # two driven wheels lumped into one: half-shafts and tyres in parallel. The hub H carries
    # hub, brake disc, rim and the tyre's beads and sidewalls; the tyre belts roll with the
    # road, so they add to the vehicle's equivalent inertia beyond the sidewall springs.
    g.add(
        Inertia("H", 2 * P["hub.J"]),
        shaft("half_shaft", "DIFF", "H", scale=2.0, group="half_shafts"),
        Inertia("T", P["vehicle.mass"] * P["vehicle.wheel_radius"] ** 2 + 2 * P["tyre.J_belt"]),
        shaft("tyre", "H", "T", scale=2.0, group="tyres"),
        VehicleLoad("road_load", "T", P["vehicle.mass"], P["vehicle.wheel_radius"], P["vehicle.frontal_area"],
                    P["vehicle.drag_coefficient"], P["vehicle.rolling_coefficient"], P["vehicle.grade"],
                    P["vehicle.air_density"], P["vehicle.rolling_speed_ref"]),
    )
    return g


def synchronizer2_engagement(params: PowertrainParams, P: dict, stage: str, backlash: bool) -> list:
    """Actuator, sleeve, blocker ring and the stage's couplings of synchronizer 2.

    Bodies: sleeve (axial, with piston and fork), blocker ring ``R2``; the gear
    ``P2`` and hub ``S2`` come from the powertrain. Each stage swaps couplings:

    ================  ==================  ====================  ======================
    stage             ring - hub          ring - gear (cone)    sleeve contact
    ================  ==================  ====================  ======================
    free_fly_1        on its lugs         open: oil drag        --
    cone_wiping       on its lugs         squeeze-film drag     ring chamfer
    blocking          on its lugs         dry friction          ring chamfer
    cone_lock         on its lugs         locked (static)       ring chamfer
    ring_unblocking   turned by chamfer   locked (static)       ring chamfer
    unblocking_slip   turned by chamfer   dry friction          ring chamfer
    free_fly_2        on its lugs         open: oil drag        --
    dog_indexing      on its lugs         open: oil drag        dog chamfer
    engaged           on its lugs         open (gear = hub)     -- (gear trapped)
    ================  ==================  ====================  ======================
    """
    sy, ac = "synchronizer", "actuator"
    a = {k: P[f"{ac}.{k}"] for k in ("piston_area_apply", "piston_area_release", "dead_volume_apply",
                                      "dead_volume_release", "bulk_modulus", "oil_density", "discharge_coefficient",
                                      "valve_area", "laminar_pressure")}
    orifice = dict(beta=a["bulk_modulus"], rho=a["oil_density"], cd=a["discharge_coefficient"],
                   orifice_area=a["valve_area"], p_laminar=a["laminar_pressure"])
    comps = [
        Mass("sleeve", P[f"{ac}.moving_mass"]),
        SolenoidValve("valve_apply", P[f"{ac}.valve_time_constant"]),
        Chamber("chamber_A", "sleeve", a["piston_area_apply"], a["dead_volume_apply"], +1, 0.0, "line",
                "valve_apply.opening", **orifice),
        Chamber("chamber_B", "sleeve", a["piston_area_release"], a["dead_volume_release"], -1, P[f"{sy}.travel"],
                "tank", None, **orifice),
        Piston("piston", "sleeve", "chamber_A.pressure", "chamber_B.pressure", a["piston_area_apply"],
               a["piston_area_release"], P[f"{ac}.seal_friction"], P[f"{ac}.seal_damping"], P[f"{ac}.seal_speed_ref"]),
        Detent("detent", "sleeve", P[f"{ac}.detent_k"], P[f"{ac}.detent_travel"]),
        EndStop("end_stop", "sleeve", P[f"{sy}.travel"], P[f"{ac}.stop_k"], P[f"{ac}.stop_c"]),
        Inertia("R2", P[f"{sy}.ring_J"]),
    ]

    def chamfer(name, part, x_face, anchor, side):
        return ChamferContact(name, "sleeve", part, "S2", P[f"{sy}.index_radius"], P[f"{sy}.chamfer_angle"],
                              P[f"{sy}.mu_chamfer"], P[f"{sy}.chamfer_k"], P[f"{sy}.chamfer_c"],
                              P[f"{sy}.sliding_speed_ref"], x_face, P[anchor], P[side])

    def cone(mode, axial=None):
        return ConeClutch("cone", "R2", "P2", mode, P[f"{sy}.cone_radius"], P[f"{sy}.cone_angle"],
                          P[f"{sy}.cone_width"], P[f"{sy}.mu_dynamic"], P[f"{sy}.oil_viscosity"], P[f"{sy}.film_free"],
                          axial_force=axial, slip_sign=P["stage.cone_sign"])

    ring_on_lugs = RigidCoupling("ring_lugs", "R2", "S2", 1.0, P["stage.ring_offset"])
    ring_chamfer = chamfer("ring_chamfer", "R2", P[f"{sy}.ring_gap"], "stage.ring_anchor", "stage.ring_side")
    if stage in ("free_fly_1", "free_fly_2"):
        comps += [ring_on_lugs, cone("open")]
    elif stage in ("cone_wiping", "blocking"):
        comps += [ring_on_lugs, ring_chamfer, cone("wiping" if stage == "cone_wiping" else "dry",
                                                    ring_chamfer.axial_force)]
    elif stage == "cone_lock":
        comps += [ring_on_lugs, ring_chamfer, RigidCoupling("cone_lock", "R2", "P2", 1.0, P["stage.cone_offset"])]
    elif stage == "ring_unblocking":
        comps += [ring_chamfer, RigidCoupling("cone_lock", "R2", "P2", 1.0, P["stage.cone_offset"])]
    elif stage == "unblocking_slip":
        comps += [ring_chamfer, cone("dry", ring_chamfer.axial_force)]
    elif stage == "dog_indexing":
        comps += [ring_on_lugs, cone("open"),
                  chamfer("dog_chamfer", "P2", P[f"{sy}.gear_gap"], "stage.dog_anchor", "stage.dog_side")]
    elif stage == "engaged":
        comps += [ring_on_lugs, cone("open")]
        if backlash:
            comps.append(LashedSynchronizer("sync2", "P2", "S2", P["sync2.spline_k"], P["sync2.spline_c"],
                                            P["sync2.lash"], group="sync2_teeth", offset=P["stage.gear_offset"]))
        else:
            comps.append(RigidCoupling("sync2", "P2", "S2", 1.0, P["stage.gear_offset"]))
    else:
        raise InputError(f"unknown engagement stage {stage!r}")
    return comps


def build(params: PowertrainParams, variant: str = "no-backlash", sync2: str = "engaged") -> Model:
    """Assemble the reference DCT powertrain into a :class:`~dctctrl.assembly.Model`.

    ``sync2`` is ``"engaged"`` or ``"open"`` for linear analysis, or
    ``"stage:<name>"`` for one stage of an engagement (with the actuator).
    """
    values = flat(params)
    if sync2.startswith("stage:"):
        values = {**values, **STAGE_PARAMETERS}
    p_sym, P = parameter_symbols(values)
    graph = topology(params, P, variant, sync2)
    return Model(graph, p_sym, list(values), list(values.values()), variant)
