"""The piecewise-affine propagation (dctctrl.pwa) on two masses with backlash, against analytic solutions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dctctrl.pwa import Contact, Propagator, taylor_check, taylor_terms

J1, J2 = 2e-3, 5e-3  # kg m^2
J_EQ = J1 * J2 / (J1 + J2)
K = 8e4  # N m/rad
HALF = 5e-3  # rad, half the lash
W0 = 3.0  # rad/s, initial relative speed
DT = 1e-5  # s


@pytest.fixture(params=["c", "python"])
def kernel(request):
    """Each test of the propagation runs on both grid loops."""
    return request.param


def two_masses(k=K, c=0.0, k0=0.0, kernel="python"):
    """Bodies 1 and 2, ``z = [theta1, theta2, omega1, omega2, 1]``, a lashed contact and a parallel spring ``k0``."""
    contact = Contact("c", np.array([1.0, -1.0, 0, 0, 0]), np.array([0, 0, 1.0, -1.0, 0]), k, c, HALF)

    def matrix(mode):
        M = np.zeros((5, 5))
        M[0, 2] = M[1, 3] = 1.0
        # relative torque per unit delta, delta', 1 (the contact's, in its mode, and k0's)
        kk, cc, off = k0, 0.0, 0.0
        if mode[0] != 0:
            kk, cc, off = k0 + k, c, -mode[0] * k * HALF
        row = np.array([kk, -kk, cc, -cc, off])  # torque T acting -T on body 1, +T on body 2
        M[2] = -row / J1
        M[3] = row / J2
        return M

    return Propagator(matrix, [contact], DT, kernel=kernel)


def start(w0=W0):
    """Relative deflection at the lash centre, relative speed ``w0``, total momentum zero."""
    return np.array([0.0, 0.0, w0 * J2 / (J1 + J2), -w0 * J1 / (J1 + J2), 1.0])


def run(prop, z, T):
    nb = int(round(T / DT))
    seg = prop.propagate(z, nb)
    return seg, DT * np.arange(1, nb + 1)


def test_taylor_terms_match_expm():
    prop = two_masses(c=0.5)
    for mode in ((1,), (0,), (-1,)):
        M = prop._get(mode).M
        for span in (DT, 0.3 * DT, 1e-3 * DT):
            assert taylor_check(M, start(), span, DT) < 1e-13
    assert len(taylor_terms(prop._get((1,)).M, DT)) < 40


def test_undamped_contact_times_and_speeds_are_analytic(kernel):
    """Free flight across the lash, a half period of the contact spring, elastic rebound, repeated."""
    prop = two_masses(kernel=kernel)
    seg, t = run(prop, start(), 0.02)
    omega = math.sqrt(K / J_EQ)
    fly, touch = HALF / W0, math.pi / omega
    expected = []
    t_k = fly
    side = +1
    while t_k < 0.02:
        expected += [(t_k, 0, side), (t_k + touch, side, 0)]  # (time, mode before, mode after)
        t_k += touch + 2 * HALF / W0
        side = -side
    got = [(tau, a, b) for tau, _, a, b in seg.events]
    expected = [e for e in expected if e[0] < t[-1]]
    assert len(got) == len(expected)
    for (tg, a, b), (te, ae, be) in zip(got, expected):
        assert (a, b) == (ae, be)
        assert abs(tg - te) < 1e-10
    # between contacts the relative speed is +-W0 (elastic), the momentum zero throughout
    rel = seg.Z[2] - seg.Z[3]
    free = np.array([all(not (e[0] - 1e-9 <= tt <= e[0] + touch + 1e-9) for e in expected[::2]) for tt in t])
    assert free.sum() > len(t) / 2
    assert np.allclose(np.abs(rel[free]), W0, rtol=1e-9)
    assert np.allclose(J1 * seg.Z[2] + J2 * seg.Z[3], 0.0, atol=1e-14)
    # the deflection between two samples in the lash follows the free flight exactly
    d = seg.Z[0] - seg.Z[1]
    assert np.all(np.abs(d[free]) <= HALF * (1 + 1e-9))


def test_damped_contact_releases_when_the_force_vanishes(kernel):
    """With damping the contact opens where k e + c de/dt = 0, before the deflection returns to the edge."""
    zeta = 0.1
    omega = math.sqrt(K / J_EQ)
    c = 2 * zeta * omega * J_EQ
    prop = two_masses(c=c, kernel=kernel)
    seg, _ = run(prop, start(), 0.004)
    sigma, wd = zeta * omega, omega * math.sqrt(1 - zeta ** 2)

    def force(s):  # contact force of e(0) = 0, e'(0) = W0
        e = W0 / wd * math.exp(-sigma * s) * math.sin(wd * s)
        de = W0 * math.exp(-sigma * s) * (math.cos(wd * s) - sigma / wd * math.sin(wd * s))
        return K * e + c * de

    release = brentq(force, 0.5 * math.pi / wd, math.pi / wd, xtol=1e-15)
    assert release < math.pi / wd  # before the half period of the undamped contact
    t_close, t_open = seg.events[0][0], seg.events[1][0]
    assert abs(t_close - HALF / W0) < 1e-10
    assert abs(t_open - (HALF / W0 + release)) < 1e-10
    assert seg.events[0][2:] == (0, 1) and seg.events[1][2:] == (1, 0)
    # the relative speed after the release, from the analytic solution
    de = W0 * math.exp(-sigma * release) * (math.cos(wd * release) - sigma / wd * math.sin(wd * release))
    k_after = int(math.ceil(t_open / DT)) - 1
    rel = seg.Z[2, k_after] - seg.Z[3, k_after]
    assert abs(rel - de) < 1e-9 * W0


@pytest.mark.parametrize("amplitude, touches", [(1.0, False), (1 - 1e-9, False), (1 + 1e-3, True)])
def test_grazing_contact_does_not_chatter(amplitude, touches, kernel):
    """A parallel spring swings the deflection to ``amplitude`` times the lash edge and back, 5 times.

    At 1 (the deflection reaches the edge with zero rate) and below, the motion is the
    spring's harmonic one and no more than one pair of events per swing occurs; just
    above, every swing is one short contact: exactly two events.
    """
    k0 = 50.0
    w_spring = math.sqrt(k0 / J_EQ)
    prop = two_masses(k0=k0, kernel=kernel)
    period = 2 * math.pi / w_spring
    seg, t = run(prop, start(amplitude * HALF * w_spring), 2.5 * period)
    swings = 5
    if touches:
        assert len(seg.events) == 2 * swings
        assert all(a != b for _, _, a, b in seg.events)
    else:
        assert len(seg.events) <= 2 * swings
        d = seg.Z[0] - seg.Z[1]
        assert np.allclose(d, amplitude * HALF * np.sin(w_spring * t), atol=1e-9 * HALF)


@pytest.mark.parametrize("lead", [1e-10, 6e-10])
def test_a_release_located_short_of_its_root_is_one_event(lead, kernel):
    """A damped contact whose force is ``lead`` seconds of its fall from zero, with 1.6e-8 s of the step
    left. Brent's method may stop up to the event tolerance short of the root (1e-9 s here, loose so that
    it does), where a probe a thousandth of the step's rest later (1.6e-11 s) still sees a positive force
    in the new mode, as at a graze; that made the mode flip back until the run stopped. The release is
    one event, within the tolerance of its time."""
    zeta = 0.1
    c = 2 * zeta * math.sqrt(K / J_EQ) * J_EQ
    prop = two_masses(c=c, kernel=kernel)
    prop.event_tol = 1e-9
    rel = -7.5  # rad/s, relative speed: the force falls at about K * rel
    over = (-K * rel * lead - c * rel) / K  # deflection past the lash edge that gives that force
    z = np.array([HALF + over, 0.0, rel * J2 / (J1 + J2), -rel * J1 / (J1 + J2), 1.0])
    assert prop.mode_of(z) == (1,)
    seg = prop.propagate(z, 1, last=1.6e-8)
    assert [e[2:] for e in seg.events] == [(1, 0)] and seg.mode == (0,)
    assert abs(seg.events[0][0] - lead) <= prop.event_tol


def test_the_c_loop_is_the_python_loop():
    """Both grid loops on a damped rattle with a parallel spring (events, grazes and blocks of every length):
    the same events to the event tolerance, the same states and quadrature nodes to rounding."""
    segs = []
    for kernel in ("python", "c"):
        prop = two_masses(c=0.3, k0=20.0, kernel=kernel)
        assert prop.kernel == kernel
        segs.append((prop.propagate(start(), 3000), prop.counters))
    (a, ca_), (b, cb) = segs
    assert len(a.events) == len(b.events) > 10
    for ea, eb in zip(a.events, b.events):
        assert ea[1:] == eb[1:] and abs(ea[0] - eb[0]) < 1e-11
    scale = np.abs(a.Z).max(axis=1, keepdims=True)
    assert np.max(np.abs(a.Z - b.Z) / scale) < 1e-10
    assert np.array_equal(a.regular, b.regular) and a.mode == b.mode
    assert [n[0] for n in a.nodes] == [n[0] for n in b.nodes]
    assert max(np.max(np.abs(na[2] - nb[2]) / scale) for na, nb in zip(a.nodes, b.nodes)) < 1e-10
    assert ca_ == cb
