"""Synchronizer coupling between a free gear and its hub/sleeve.

Three coupling types, chosen by the model variant:

* :class:`LockedSynchronizer` -- engaged, no lash: gear and hub are one body.
* :class:`LashedSynchronizer` -- engaged, dog teeth with angular lash and contact
  stiffness (the paper's eq. 25, with a continuous dead-zone force).
* :class:`OpenSynchronizer` -- slipping: gear and hub are separate bodies joined
  only by the synchronizer torque, an external input for now.
"""

from __future__ import annotations

from dctctrl.components.base import RigidCoupling, Signal, TwoFlange, contact_force


class LockedSynchronizer(RigidCoupling):
    """Engaged synchronizer without lash: ``theta_gear = theta_hub``."""

    def __init__(self, name: str, gear: str, hub: str):
        super().__init__(name, gear, hub, 1.0)


class LashedSynchronizer(TwoFlange):
    """Engaged dog teeth with total angular lash ``lash`` [rad].

    Relative angle ``delta = theta_gear - theta_hub``; torque from the dead-zone
    contact law with stiffness ``k`` [N m/rad] and damping ``c`` [N m s/rad];
    ``-T`` on the gear, ``+T`` on the hub.
    """

    def __init__(self, name, gear, hub, k, c, lash, group=None):
        super().__init__(name, gear, hub, group)
        self.k, self.c, self.lash = k, c, lash

    def _contact(self, s):
        d = s.theta[self.a] - s.theta[self.b]
        dd = s.omega[self.a] - s.omega[self.b]
        return contact_force(d, dd, self.k, self.c, self.lash)

    def loads(self, s):
        T = self._contact(s)[0]
        return {self.a: -T, self.b: T}

    def potential(self, s):
        return self._contact(s)[1]

    def dissipation(self, s):
        return self._contact(s)[2]


class OpenSynchronizer(TwoFlange):
    """Slipping synchronizer: the input torque ``T_sync`` [N m] acts ``-T`` on the gear, ``+T`` on the hub."""

    def __init__(self, name, gear, hub, input_name="T_sync"):
        super().__init__(name, gear, hub)
        self.input_name = input_name

    def inputs(self):
        return [Signal(self.input_name, "N m", "synchronizer torque, gear to hub")]

    def loads(self, s):
        T = s.u[self.input_name]
        return {self.a: -T, self.b: T}

    def input_power(self, s):
        return s.u[self.input_name] * (s.omega[self.b] - s.omega[self.a])
