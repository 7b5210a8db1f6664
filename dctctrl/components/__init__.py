"""Powertrain components, each one physical law, joined at named bodies (flanges).

Sign convention (stated once, used everywhere)
----------------------------------------------
* Every rotating body has an angle ``theta`` [rad] and speed ``omega`` [rad/s],
  positive in the drive direction *of its own shaft*. Gear meshes therefore map
  angles with a positive ratio (``theta_gear = ratio * theta_pinion``): the
  direction reversal of an external mesh is absorbed into the convention.
* Every translating body (bearing DOF) has a displacement ``x`` [m] positive
  along the mesh line of action, in the direction in which a positive gear
  rotation moves the gear's contact point.
* A component returns the torque (or force) it *exerts on* each body it touches.
  A shaft from ``a`` to ``b`` with twist ``theta_b - theta_a`` exerts
  ``+tau`` on ``a`` and ``-tau`` on ``b``, where ``tau = k*twist + c*d(twist)/dt``.
* Energy flows: ``d(kinetic + potential)/dt = input_power - dissipation``. Each
  component reports its own potential energy, dissipated power (never negative)
  and the power its external sources deliver.
"""

from dctctrl.components.base import Body, Component, Constraint, RigidCoupling, Signal, State
from dctctrl.components.clutch import LockedClutch, OpenWetClutch
from dctctrl.components.gears import CompliantGearPair, RigidGearPair
from dctctrl.components.loads import Engine, TorqueSource, VehicleLoad
from dctctrl.components.rotational import Inertia, LossToGround, Shaft
from dctctrl.components.hydraulics import Chamber, Piston, SolenoidValve
from dctctrl.components.synchronizer import (ChamferContact, ConeClutch, LashedSynchronizer, LockedSynchronizer,
                                             OpenSynchronizer)
from dctctrl.components.translational import Bearing, Detent, EndStop, Mass

__all__ = [
    "Bearing",
    "Chamber",
    "ChamferContact",
    "ConeClutch",
    "Detent",
    "EndStop",
    "Piston",
    "SolenoidValve",
    "Body",
    "CompliantGearPair",
    "Component",
    "Constraint",
    "Engine",
    "Inertia",
    "LashedSynchronizer",
    "LockedClutch",
    "LockedSynchronizer",
    "LossToGround",
    "Mass",
    "OpenSynchronizer",
    "OpenWetClutch",
    "RigidCoupling",
    "RigidGearPair",
    "Shaft",
    "Signal",
    "State",
    "TorqueSource",
    "VehicleLoad",
]
