"""Sources and loads: engine map, vehicle road load, external torque inputs."""

from __future__ import annotations

import casadi as ca
import numpy as np

from dctctrl.components.base import Component, Signal

#: Standard gravity [m/s^2].
GRAVITY = 9.81


class Engine(Component):
    """Engine torque on ``body`` from a steady-state map plus an additive input.

    ``T = map(omega, throttle) + T_e`` [N m]: the map is a bilinear CasADi
    interpolant over speed [rad/s] x throttle [-] (clamped at its edges); ``T_e``
    is an external torque input (pulsation, disturbance, Bode input).

    Parameters
    ----------
    speeds : array, rad/s;  throttles : array, -;  torque : array (speeds x throttles), N m.
    """

    def __init__(self, name, body, speeds, throttles, torque):
        super().__init__(name)
        self.body = body
        speeds, throttles = np.asarray(speeds, float), np.asarray(throttles, float)
        table = np.asarray(torque, float)
        self.map = ca.interpolant(f"{name}_map", "linear", [speeds, throttles], table.ravel(order="F"))
        self._lo = np.array([speeds[0], throttles[0]])
        self._hi = np.array([speeds[-1], throttles[-1]])

    def inputs(self):
        return [
            Signal("throttle", "-", "engine throttle position, 0..1"),
            Signal("T_e", "N m", "additive engine torque"),
        ]

    def flanges(self):
        return [self.body]

    def torque(self, s):
        w = ca.fmin(ca.fmax(s.omega[self.body], self._lo[0]), self._hi[0])
        th = ca.fmin(ca.fmax(s.u["throttle"], self._lo[1]), self._hi[1])
        return self.map(ca.vertcat(w, th)) + s.u["T_e"]

    def loads(self, s):
        return {self.body: self.torque(s)}

    def input_power(self, s):
        return self.torque(s) * s.omega[self.body]


class VehicleLoad(Component):
    """Road load on the wheel body (paper eq. 33), opposing forward motion.

    Wheel speed ``omega`` [rad/s], vehicle speed ``V = omega*R`` [m/s]; torque on the
    wheel [N m]::

        T = -(M g sin(grade) + 0.5 rho A Cd V|V| + M g cos(grade) Cr tanh(V/v_ref)) * R

    Aerodynamic and rolling terms dissipate; the grade term is reported as input
    power (potential energy of the vehicle on the slope).
    """

    def __init__(self, name, body, mass, wheel_radius, frontal_area, drag_coefficient, rolling_coefficient,
                 grade, air_density, rolling_speed_ref):
        super().__init__(name)
        self.body = body
        self.M, self.R, self.A, self.Cd = mass, wheel_radius, frontal_area, drag_coefficient
        self.Cr, self.grade, self.rho, self.v_ref = rolling_coefficient, grade, air_density, rolling_speed_ref

    def flanges(self):
        return [self.body]

    def _parts(self, s):
        V = s.omega[self.body] * self.R
        grade = self.M * GRAVITY * ca.sin(self.grade) * self.R
        loss = (0.5 * self.rho * self.A * self.Cd * V * ca.fabs(V)
                + self.M * GRAVITY * ca.cos(self.grade) * self.Cr * ca.tanh(V / self.v_ref)) * self.R
        return grade, loss

    def loads(self, s):
        grade, loss = self._parts(s)
        return {self.body: -(grade + loss)}

    def dissipation(self, s):
        return self._parts(s)[1] * s.omega[self.body]

    def input_power(self, s):
        return -self._parts(s)[0] * s.omega[self.body]


class TorqueSource(Component):
    """An external torque input ``input_name`` [N m] applied to ``body``."""

    def __init__(self, name, body, input_name, description):
        super().__init__(name)
        self.body, self.input_name, self.description = body, input_name, description

    def inputs(self):
        return [Signal(self.input_name, "N m", self.description)]

    def flanges(self):
        return [self.body]

    def loads(self, s):
        return {self.body: s.u[self.input_name]}

    def input_power(self, s):
        return s.u[self.input_name] * s.omega[self.body]
