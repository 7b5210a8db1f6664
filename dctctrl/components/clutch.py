"""Wet clutches: locked (rigid) or open with oil-shear drag."""

from __future__ import annotations

import casadi as ca

from dctctrl.components.base import RigidCoupling, TwoFlange


class LockedClutch(RigidCoupling):
    """A closed clutch: drum ``a`` and hub ``b`` turn as one (``theta_a = theta_b``)."""

    def __init__(self, name: str, a: str, b: str):
        super().__init__(name, a, b, 1.0)


class OpenWetClutch(TwoFlange):
    """An open wet clutch between drum ``a`` and hub ``b``: drag from oil shear.

    Slip ``w = omega_a - omega_b`` [rad/s]; drag torque [N m]::

        T = c*w + T_drag*tanh(w / w_ref)

    acts ``+T`` on the hub ``b`` and ``-T`` on the drum ``a``. ``c`` [N m s/rad] is
    the viscous drag (paper's C2) and ``T_drag`` [N m] the drag torque (paper's
    T_C2), which the measured drag curves of open wet clutches show building up
    over a slip of a few ``w_ref`` rather than jumping at zero slip. The clutch is
    open and slipping throughout, so this is a drag curve, not a stick/slip model.
    """

    def __init__(self, name, a, b, c, drag_torque, slip_ref, group=None):
        super().__init__(name, a, b, group)
        self.c, self.drag_torque, self.slip_ref = c, drag_torque, slip_ref

    def _torque(self, s):
        w = s.omega[self.a] - s.omega[self.b]
        return self.c * w + self.drag_torque * ca.tanh(w / self.slip_ref), w

    def loads(self, s):
        T = self._torque(s)[0]
        return {self.a: -T, self.b: T}

    def dissipation(self, s):
        T, w = self._torque(s)
        return T * w
