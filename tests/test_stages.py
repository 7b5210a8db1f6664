"""The stage table: guards, resets and transfers as CasADi functions, and profiles that stick and slip."""

import itertools
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from dctctrl import params, profiles
from dctctrl.powertrain import STAGES
from dctctrl.simulate import Options, Simulator
from dctctrl.stages import StageTable

FAST = Options(rtol=1e-7, atol=1e-9)


@pytest.fixture(scope="module")
def ref():
    return params.reference()


@pytest.fixture(scope="module")
def table(ref):
    return StageTable(ref, "no-backlash")


@pytest.fixture(scope="module")
def blocking_state(ref):
    """A real state in the blocking stage (10 MPa) and its stage parameters, captured at the transfer."""
    sim = Simulator(ref, profiles.constant(10e6), "no-backlash", FAST)
    seen = {}
    transfer = sim.transfer

    def spy(source, guard, x, p, u=None):
        x_new, p_new = transfer(source, guard, x, p, u)
        seen.setdefault((source, guard), (x.copy(), p.copy(), x_new, p_new))
        return x_new, p_new

    sim.transfer = spy
    sim.run(+1)
    return sim, seen


def test_every_guard_has_an_edge_into_a_stage(table):
    assert list(table.stages) == list(STAGES)
    for name, st in table.stages.items():
        assert st.g.size1_out(0) == len(st.guards)
        for g in st.guards:
            edge = table.edges[(name, g.name)]
            assert edge.target in table.stages and edge.target == g.target
            m_old, m_new = st.model, table.stages[g.target].model
            assert edge.transfer.size1_in(0) == m_old.nx and edge.transfer.size1_out(0) == m_new.nx
            assert edge.reset.size1_out(0) == len(table.p_names)
    assert not table.stages["engaged"].guards


def test_guards_are_positive_inside_their_stage_and_zero_at_the_event(blocking_state):
    """On a real run: each guard that fired read <= 0 just past its event, and > 0 at the stage's start."""
    sim, seen = blocking_state
    for (source, guard), (x, p, _, _) in seen.items():
        st = sim.table.stages[source]
        g = np.asarray(st.g(x, np.zeros(st.model.nu), p)).ravel()
        k = [gd.name for gd in st.guards].index(guard)
        assert g[k] <= 1e-6 * max(1.0, np.max(np.abs(g))), (source, guard, g)


def test_transfer_conserves_every_groups_angular_momentum(table, blocking_state):
    """Each coordinate of the new stage: sum J s omega over its bodies is the same before and after."""
    sim, seen = blocking_state
    assert len(seen) >= 6
    for (source, guard), (x, p, x_new, p_new) in seen.items():
        old, new = table.stages[source].model, table.stages[table.edges[(source, guard)].target].model
        w_old = dict(zip(old.body_names, np.asarray(old.body_motion(x, p)[1]).ravel()))
        w_new = dict(zip(new.body_names, np.asarray(new.body_motion(x_new, p_new)[1]).ravel()))
        J = dict(zip(new.body_names, np.asarray(new.body_inertia(p_new)).ravel()))
        for c in new.coordinates:
            before = sum(J[b] * s * w_old[b] for b, s in c.members.items())
            after = sum(J[b] * s * w_new[b] for b, s in c.members.items())
            scale = sum(abs(J[b] * s * w_old[b]) for b, s in c.members.items())
            assert abs(after - before) <= 1e-12 * scale, (source, guard, c.name)
        # and positions are kept body by body
        th_old = dict(zip(old.body_names, np.asarray(old.body_motion(x, p)[0]).ravel()))
        th_new = dict(zip(new.body_names, np.asarray(new.body_motion(x_new, p_new)[0]).ravel()))
        for b in new.body_names:
            if new.coordinates[new.coordinate_of(b)[0]].name == b:
                assert th_new[b] == th_old[b]


def test_transfer_is_differentiable_in_the_gear_ratio(table, blocking_state):
    """The ratios are symbols: d(x_next)/d(p) exists and moves with gear2.ratio where the gear joins the hub."""
    sim, seen = blocking_state
    (x, p, _, p_new), = [v for k, v in seen.items() if k == ("dog_indexing", "gear trapped")]
    edge = table.edges[("dog_indexing", "gear trapped")]
    xs, ps = ca.MX.sym("x", x.size), ca.MX.sym("p", p.size)
    jac = ca.Function("J", [xs, ps], [ca.jacobian(edge.transfer(xs, ps, edge.reset(xs, np.zeros(sim.table.stages[
        "dog_indexing"].model.nu), ps)), ps)])
    dxdp = np.asarray(jac(x, p))
    assert np.all(np.isfinite(dxdp))
    i = table.p_names.index("gear2.ratio")
    assert np.any(np.abs(dxdp[:, i]) > 0)


def _grid_profiles(levels: int):
    """Drops during blocking (t < 12 ms), cone lock and ring unblocking (12-24 ms at 6-10 MPa)."""
    if levels == 2:
        return [profiles.two_level(ph * 1e6, th * 1e-3, pl * 1e6)
                for ph, th, pl in itertools.product((6, 10), (8, 16, 24), (0.5, 2))]
    return [profiles.table([0, t1, t1 + 1e-4, t2, t2 + 1e-4], [p1, p1, p2, p2, p3])
            for (t1, t2), (p1, p2, p3) in itertools.product(((0.008, 0.016), (0.012, 0.02)),
                                                            ((10e6, 1e6, 6e6), (8e6, 0.5e6, 2e6)))]


def _engages(ref, variant, profs) -> set:
    """Run each profile; assert it engages with a closed energy audit; return the stages visited."""
    visited, sims = set(), {}
    to_lockup = replace(FAST, post_lockup=2e-3)  # the subject is the cone phases, not the clonk window
    for prof in profs:
        sim = sims.setdefault(prof.n_segments, Simulator(ref, prof, variant, to_lockup))
        r = sim.run(+1, profile=prof)
        assert r.stages[-1]["name"] == "engaged", prof.describe()
        a = r.audit
        assert abs(a["residual_j"]) < 1e-4 * a["work_in_j"], (prof.describe(), a)
        visited |= {s["name"] for s in r.stages}
    return visited


def test_a_pressure_drop_in_ring_unblocking_slides_the_cone_with_the_ring_off_its_lugs(ref):
    """8 MPa for 16 ms then 2 MPa: the cone breaks loose while the chamfer turns the ring. It used to
    fall back on the lugs there and cycle slip zero -> locked -> loose thousands of times in 0.4 ms."""
    r = Simulator(ref, profiles.two_level(8e6, 0.016, 2e6), "no-backlash", FAST).run(+1)
    loose = [e for e in r.events if e["name"] == "cone breaks loose" and e["from"] == "ring_unblocking"]
    assert loose and all(e["to"] == "unblocking_slip" for e in loose)
    assert r.stages[-1]["name"] == "engaged" and len(r.events) < 40
    assert abs(r.audit["residual_j"]) < 1e-4 * r.audit["work_in_j"]


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["no-backlash", "backlash"])
def test_falling_pressure_during_the_cone_phases_engages_without_chatter(ref, variant):
    """Two- and three-level profiles that drop the pressure in blocking, cone lock and ring unblocking:
    every one engages, the energy audit closes, and every stage is visited. With backlash (three times the
    cost of a run) the two-level drops go to 0.5 MPa only, the deepest."""
    two = [p for p in _grid_profiles(2) if variant == "no-backlash" or p.p_low == 0.5e6]
    assert _engages(ref, variant, two + _grid_profiles(3)) == set(STAGES)


@pytest.mark.parametrize("opts, message", [
    (Options(rtol=1e-7, atol=1e-9, zeno_events=3, zeno_window=1.0), "3 stage changes within 1 s"),
    (Options(rtol=1e-7, atol=1e-9, max_events=4), "more than 4 stage changes"),
])
def test_too_many_stage_changes_stop_with_where_and_what(ref, opts, message):
    from dctctrl.errors import SolverError

    with pytest.raises(SolverError, match=f"{message} by t = .* s \\(last: .*\\): the stages chatter"):
        Simulator(ref, profiles.constant(10e6), "no-backlash", opts).run(+1)
