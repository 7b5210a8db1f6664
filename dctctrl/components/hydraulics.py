"""Hydraulic actuation of the synchronizer sleeve: solenoid valve, chambers, piston.

The apply chamber A fills from the line pressure ``p_L`` (the control input) through
a high-flow on/off solenoid valve; the release chamber B vents to the tank
(gauge pressure 0). Pressures follow oil compressibility::

    dp/dt = beta / V(x) * (Q - dV/dt),   V_A = V_A0 + A_A*x,   V_B = V_B0 + A_B*(travel - x)

and the piston pushes the sleeve with ``p_A*A_A - p_B*A_B`` less seal friction.
"""

from __future__ import annotations

import casadi as ca

from dctctrl.components.base import Component, InternalState, Signal


def orifice_flow(dp, area, cd, rho, p_laminar):
    """Flow [m^3/s] through an orifice of ``area`` [m^2] under pressure drop ``dp`` [Pa].

    Turbulent ``Q = cd*area*sqrt(2|dp|/rho)*sign(dp)`` far from zero, turning
    laminar (linear in ``dp``) below ``p_laminar`` so that the flow stays
    differentiable at zero pressure drop.
    """
    return cd * area * ca.sqrt(2 / rho) * dp / (dp**2 + p_laminar**2) ** 0.25


class SolenoidValve(Component):
    """On/off solenoid valve: opening ``s`` in [0, 1] follows the command with lag ``tau`` [s].

    The valve is commanded open at the pressure command (t = 0): ``ds/dt = (1 - s)/tau``.
    """

    def __init__(self, name: str, tau):
        super().__init__(name)
        self.tau = tau
        self.state_name = f"{name}.opening"

    def states(self):
        return [InternalState(self.state_name, "-", "valve opening, 0 closed .. 1 open")]

    def rates(self, s):
        return {self.state_name: (1 - s.z[self.state_name]) / self.tau}


class Chamber(Component):
    """A piston chamber of variable volume with compressible oil, fed through an orifice.

    Parameters
    ----------
    sleeve : str
        Translating body that carries the piston (position x [m]).
    area : m^2;  dead_volume : m^3 (volume at ``x = x_zero``);  direction : +1 if the
        volume grows with x, -1 if it shrinks;  x_zero : m.
    source : "line" or "tank"
        Supply: the line pressure input ``p_L`` through ``valve`` or the tank (0 Pa).
    valve : str or None
        Name of the :class:`SolenoidValve` state that scales the orifice area.
    beta : Pa;  rho : kg/m^3;  cd : -;  orifice_area : m^2;  p_laminar : Pa.
    """

    def __init__(self, name, sleeve, area, dead_volume, direction, x_zero, source, valve, beta, rho, cd,
                 orifice_area, p_laminar):
        super().__init__(name)
        self.sleeve, self.area, self.V0, self.direction, self.x_zero = sleeve, area, dead_volume, direction, x_zero
        self.source, self.valve = source, valve
        self.beta, self.rho, self.cd, self.orifice_area, self.p_laminar = beta, rho, cd, orifice_area, p_laminar
        self.state_name = f"{name}.pressure"

    def states(self):
        return [InternalState(self.state_name, "Pa", f"pressure in {self.name}")]

    def inputs(self):
        return [Signal("p_L", "Pa", "line pressure (control)")] if self.source == "line" else []

    def _flow(self, s):
        p = s.z[self.state_name]
        p_src = s.u["p_L"] if self.source == "line" else 0.0
        opening = s.z[self.valve] if self.valve else 1.0
        q = orifice_flow(p_src - p, opening * self.orifice_area, self.cd, self.rho, self.p_laminar)
        return p, p_src, q

    def volume(self, s):
        return self.V0 + self.direction * self.area * (s.theta[self.sleeve] - self.x_zero)

    def rates(self, s):
        p, _, q = self._flow(s)
        dV = self.direction * self.area * s.omega[self.sleeve]
        return {self.state_name: self.beta / self.volume(s) * (q - dV)}

    def dissipation(self, s):
        p, p_src, q = self._flow(s)
        return (p_src - p) * q

    def input_power(self, s):
        _, p_src, q = self._flow(s)
        return p_src * q

    def stored_power(self, s):
        p = s.z[self.state_name]
        return p * self.volume(s) * self.rates(s)[self.state_name] / self.beta


class Piston(Component):
    """Double-acting piston on the sleeve: ``F = p_A*A_A - p_B*A_B - F_seal`` [N].

    Seal friction ``F_seal = F_c*tanh(v/v_ref) + c*v``: Coulomb friction of the
    seals built up over ``v_ref`` [m/s], plus viscous friction of seals, fork and sleeve.
    """

    def __init__(self, name, sleeve, apply_state, release_state, area_apply, area_release, seal_friction,
                 seal_damping, seal_speed_ref):
        super().__init__(name)
        self.sleeve, self.pa, self.pb = sleeve, apply_state, release_state
        self.Aa, self.Ab = area_apply, area_release
        self.Fc, self.c, self.v_ref = seal_friction, seal_damping, seal_speed_ref

    def flanges(self):
        return [self.sleeve]

    def _seal(self, s):
        v = s.omega[self.sleeve]
        return self.Fc * ca.tanh(v / self.v_ref) + self.c * v

    def pressure_force(self, s):
        return s.z[self.pa] * self.Aa - s.z[self.pb] * self.Ab

    def loads(self, s):
        return {self.sleeve: self.pressure_force(s) - self._seal(s)}

    def dissipation(self, s):
        return self._seal(s) * s.omega[self.sleeve]


def regulated_line_pressure(command, gain, offset):
    """The line pressure [Pa] the pressure regulator delivers for a ``command`` [Pa].

    ``gain * command + offset``, never below the tank's 0 Pa: a regulator's static
    error (``gain`` [-], ``offset`` [Pa]; 1 and 0 for an ideal one). With the ideal
    values it returns ``command`` bit for bit.
    """
    return ca.fmax(gain * command + offset, 0.0)
