"""The engaged stage integrated exactly: a piecewise-affine driveline and the decoupled actuator.

After full engagement the stage splits into parts that do not act on each other
(connected components of the Jacobian's sparsity, found symbolically):

* the **driveline**: every rotational and bearing coordinate with its speed. It is
  affine in each contact mode of its dead-zone contacts (gear meshes, dog
  splines; :mod:`dctctrl.pwa`) apart from terms that depend on body speeds only
  and vary on the rigid-body time scale: the engine map (bilinear, so affine
  inside one speed cell), the road load (``V|V|`` and ``tanh(V/v_ref)``) and the
  open clutch's drag (``tanh`` of a slip that stays far above ``w_ref``). They
  are linearised at the lock-up speeds; :attr:`ExactStage.stats` reports, as
  ``affine_defect``, the largest relative difference between the model's
  right-hand side and the affine one at the end of every grid call, and
  ``docs/simulation.md`` the figures measured.
* the **rest** (sleeve, valve, chamber pressures, cone film): smooth and nonlinear
  (orifice flow, seal friction, end stop), driven by the line pressure. CVODES
  integrates it on its own, a handful of states, with the stages' integration method
  (the driveline does not depend on it, so the clonk does not either).

Energy quadratures (input work, dissipation, stored oil energy) are separable
between the two parts (checked symbolically at build time): CVODES integrates
the rest's, and the driveline's are Simpson's rule on the exact states at the
grid points, the half steps and either side of every contact event.

:class:`ExactStage` offers the stage-integrator interface of
:mod:`dctctrl.integrators` (``grid``, ``advance``, ``reset``, ``stats``).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
from scipy.sparse.csgraph import connected_components

from dctctrl.components import CompliantGearPair, LashedSynchronizer
from dctctrl.errors import SolverError
from dctctrl.integrators import STAT_KEYS, Batched, StageODE, default_integrator, new_stats
from dctctrl.integrators import compiled as compiled_functions
from dctctrl.pwa import Contact, Propagator, quadrature, single_threaded_blas


#: What to try when a model's engaged stage cannot be propagated exactly.
USE_CVODES = "run it with the CVODES engaged stage: --integrator cvodes, Options(engaged='cvodes')"


def _blocks(ode: StageODE, seeds: list[int]) -> tuple[list[int], list[int]]:
    """``(driveline, rest)``: the states connected to ``seeds`` through the Jacobian's sparsity, and the others."""
    sp = ca.jacobian(ode.ode, ode.x).sparsity()
    rows, cols = sp.get_triplet()
    n = ode.x.numel()
    adj = np.zeros((n, n), bool)
    adj[rows, cols] = True
    _, label = connected_components(adj, directed=False)
    keep = set(label[seeds])
    drive = [i for i in range(n) if label[i] in keep]
    return drive, [i for i in range(n) if label[i] not in keep]


def _separable(expr: ca.SX, a: ca.SX, b: ca.SX) -> bool:
    """Whether ``expr`` is a sum of a function of ``a`` and a function of ``b``."""
    return all(ca.jacobian(ca.gradient(expr[i], a), b).nnz() == 0 for i in range(expr.numel()))


class ExactStage:
    """Stage integrator of the engaged stage: exact piecewise-affine driveline, CVODES on the rest.

    Parameters
    ----------
    model : :class:`dctctrl.assembly.Model`
        The engaged stage model (its components name the contacts).
    ode : StageODE
        The stage's ODE as the simulator built it (parameters ``[pv; t0]``).
    dt_out : float
        Output grid step [s].
    chunk : int
        Samples per grid call of the rest's CVODES integrator.
    rtol, atol : float
        CVODES tolerances of the rest.
    compiled : bool
        Run the rest's CVODES functions as compiled C.
    event_tol : float
        Contact-event time tolerance [s].
    kernel : {"auto", "c", "python"}
        The propagation's grid loop (:class:`dctctrl.pwa.Propagator`).
    integrator : the rest's integration method (``None``:
        :func:`dctctrl.integrators.default_integrator`).

    Raises
    ------
    SolverError
        The driveline depends on time or on the rest, or the energy quadratures do
        not separate: the stage is not one this method propagates exactly.
    """

    def __init__(self, model, ode: StageODE, dt_out: float, chunk: int, rtol: float, atol: float,
                 compiled: bool = False, event_tol: float = 1e-12, kernel: str = "auto", integrator=None):
        self.name, self.dt = ode.name, float(dt_out)
        self.event_tol, self.kernel = event_tol, kernel
        x, p, t = ode.x, ode.p, ode.t
        s = model.state
        contacts = [c for c in model.graph.components if isinstance(c, (CompliantGearPair, LashedSynchronizer))]
        parts = [(c.name, *c.deflection(s), c.k, c.c, c.lash) for c in contacts]
        self.contact_names = [c[0] for c in parts]
        n_coord = len(model.coordinates)
        # seeds: every rotational coordinate except the sleeve's translation, and the contacts' states
        seeds = [i for i, c in enumerate(model.coordinates) if c.name != "sleeve"]
        seeds += [int(j) for c in parts for j in ca.jacobian(c[1], x).sparsity().get_col()]
        D, R = _blocks(ode, seeds)
        self.D, self.R = np.array(D), np.array(R)
        xD, xR = ca.vertcat(*[x[i] for i in D]), ca.vertcat(*[x[i] for i in R])
        t0 = p[p.numel() - 1]
        fD = ca.vertcat(*[ode.ode[i] for i in D])
        if ca.depends_on(fD, ca.vertcat(t, t0)) or (R and ca.depends_on(fD, xR)):
            raise SolverError(f"stage {ode.name}: the driveline depends on time or on the actuator; "
                              f"it cannot be propagated exactly ({USE_CVODES})")
        if not _separable(ode.quad, xD, ca.vertcat(xR, t, t0)):
            raise SolverError(f"stage {ode.name}: its energy quadratures do not separate into driveline and "
                              f"actuator parts ({USE_CVODES})")
        self.positions = np.array([k for k, i in enumerate(D) if i < n_coord])
        self._f = ca.Function("fD", [x, p], [fD, ca.jacobian(fD, xD)])
        self._contact_fn = ca.Function("contacts", [x, p], [ca.vertcat(*[ca.vertcat(c[1], c[2]) for c in parts]),
                                                            ca.jacobian(ca.vertcat(*[c[1] for c in parts]), xD),
                                                            ca.jacobian(ca.vertcat(*[c[2] for c in parts]), xD),
                                                            ca.vertcat(*[ca.vertcat(c[3], c[4], c[5])
                                                                         for c in parts])])
        self._q = ca.Function("q", [x, p, t], [ode.quad])
        # the driveline's integrand with the rest at its reference, q(x_D, x_R_ref), on many samples
        xR_ref, tq, zD = ca.SX.sym("xR_ref", len(R)), ca.SX.sym("tq"), ca.SX.sym("zD", len(D) + 1)
        q_drive = ca.Function("q_drive", [zD, ca.vertcat(p, xR_ref), tq, ca.SX.sym("t0q")],
                              [ca.substitute(ode.quad, ca.vertcat(xD, xR, t), ca.vertcat(zD[:len(D)], xR_ref, tq))])
        mapped = Batched.block_map(q_drive, 512)
        self._q_drive = Batched(compiled_functions(mapped)[0] if compiled else mapped)
        # the rest: its own ODE, with the driveline's reference state as parameters
        self.xD_ref_sym = ca.SX.sym("xD_ref", len(D))
        self.rest = None
        if R:
            sub = ca.Function("sub", [x, p, t, self.xD_ref_sym], [ca.vertcat(*[ode.ode[i] for i in R]), ode.quad])
            xfull = ca.SX(x)
            for k, i in enumerate(D):
                xfull[i] = self.xD_ref_sym[k]
            # integrated in y = x_R / scale: the absolute tolerance is atol * scale per state, with
            # scale = max(1, |x_R| at lock-up) in SI units. A chamber pressure of 2e6 Pa then has an
            # absolute tolerance of 2e-4 Pa instead of 1e-10 Pa: near its end stop the vented chamber
            # sits at ~1e-9 Pa, whose rate is rounding noise at that scale, and CVODES failed two of
            # every three error tests there
            y, scale = ca.SX.sym("y", len(R)), ca.SX.sym("scale", len(R))
            f_rest, q_rest = sub(xfull, p, t, self.xD_ref_sym)
            f_rest, q_rest = (ca.substitute(e, xR, y * scale) for e in (f_rest, q_rest))
            rest = StageODE(f"{ode.name}_rest", y, ca.vertcat(p, self.xD_ref_sym, scale), t, f_rest / scale, q_rest)
            integrator = integrator or default_integrator(compiled)
            self.rest = integrator.build(rest, dt_out, chunk, rtol, atol, compiled=compiled)
        self._run = None  # (p, x_ref, propagator) of the current run
        self.stats = new_stats()
        self.stats.update(events=0, modes=0, affine_defect=0.0)

    def reset(self):
        """Zero the counters in ``stats`` and forget the modes (a new run)."""
        self.stats = new_stats()
        self.stats.update(events=0, modes=0, affine_defect=0.0)
        self._run = None
        if self.rest is not None:
            self.rest.reset()

    # --------------------------------------------------------------- a run
    def _setup(self, x: np.ndarray, p: np.ndarray):
        """Contacts and mode matrices of the run whose engaged stage starts at ``x`` with parameters ``p``."""
        D = self.D
        nD = len(D)
        defl, dq, dv, kcl = (np.asarray(v) for v in self._contact_fn(x, p))
        defl, kcl = defl.reshape(-1, 2), kcl.reshape(-1, 3)
        xD = x[D]
        # a contact without lash is a plain spring-damper (contact_force): linear, so it is part of
        # every mode's affine system and switches nothing
        lashed = [i for i in range(len(self.contact_names)) if kcl[i, 2] > 0]
        defl, dq, dv, kcl = defl[lashed], dq[lashed], dv[lashed], kcl[lashed]
        contacts = []
        for j, i in enumerate(lashed):
            d = np.append(dq[j], defl[j, 0] - dq[j] @ xD)
            v = np.append(dv[j], defl[j, 1] - dv[j] @ xD)
            k, c, lash = kcl[j]
            contacts.append(Contact(self.contact_names[i], d, v, float(k), float(c), float(lash / 2)))
        # positions only move a contact into a mode: the Jacobian and the affine part in the
        # speed-dependent terms stay those at the lock-up speeds
        Dq = dq[:, self.positions] if len(contacts) else np.zeros((0, len(self.positions)))
        pinv = np.linalg.pinv(Dq) if len(contacts) else None

        def matrix(mode):
            xt = x.copy()
            if contacts:
                target = np.array([0.0 if m == 0 else m * (c.half + max(c.half, 2 * c.c * abs(defl[i, 1]) / c.k))
                                   for i, (m, c) in enumerate(zip(mode, contacts))])
                shift = pinv @ (target - defl[:, 0])
                xt[D[self.positions]] += shift
            f, A = (np.asarray(v) for v in self._f(xt, p))
            M = np.zeros((nD + 1, nD + 1))
            M[:nD, :nD] = A
            M[:nD, nD] = f.ravel() - A @ xt[D]
            return M

        self._run = (p.copy(), x.copy(), Propagator(matrix, contacts, self.dt, self.event_tol, self.kernel))

    def _ensure(self, x, p):
        """The run's setup, made at its first call (the lock-up state); a chunk after a profile
        breakpoint has another ``t0`` (the last entry of ``p``) but the same run."""
        if self._run is None or not np.array_equal(self._run[0][:-1], p[:-1]):
            self._setup(x, p)
        return self._run

    def _propagate(self, x, p, nb, last=None):
        # small matrices throughout (the mode setup's pseudo-inverse, the quadrature): one BLAS thread
        with single_threaded_blas():
            return self._propagate_run(x, p, nb, last)

    def _propagate_run(self, x, p, nb, last):
        t_start = time.perf_counter()
        p = np.asarray(p, float)
        _, x_ref, prop = self._ensure(x, p)
        # q at the reference now (the rest's part depends on time through the line pressure)
        q_ref = np.asarray(self._q(x_ref, p, 0.0)).ravel()
        D, R = self.D, self.R
        z = np.append(x[D], 1.0)
        ev0 = prop.counters["events"]
        seg = prop.propagate(z, nb, last)
        X = np.empty((x.size, nb))
        X[D] = seg.Z[:-1]
        # driveline quadratures: q at the nodes with the rest at its reference, less q at the reference
        pq = np.concatenate([p, x_ref[R]])

        def q(Zn):
            return self._q_drive(Zn, pq, np.zeros(Zn.shape[1]), 0.0) - q_ref[:, None]

        Q = quadrature(seg, q, self.dt)
        if len(R):
            scale = np.maximum(1.0, np.abs(x_ref[R]))
            pr = np.concatenate([p, x_ref[D], scale])
            if last is None:
                YR, QR = self.rest.grid(x[R] / scale, pr, nb)
            else:
                # only the end of an advance is used
                YR, QR = (v.reshape(-1, 1) for v in self.rest.advance(x[R] / scale, pr, (nb - 1) * self.dt + last))
            X[R] = YR * scale[:, None]
            Q = Q + QR
            for k in STAT_KEYS:
                if k != "wall_s":  # the stage's own clock
                    self.stats[k] = self.rest.stats[k]
        # how far the model is from the affine one at the end (the speed-dependent terms)
        f_end = np.asarray(self._f(X[:, -1], p)[0]).ravel()
        # in the mode the end state is in (a grazed contact may sit a rounding error past its edge)
        affine = prop._get(prop.mode_of(seg.Z[:, -1])).M[:-1] @ seg.Z[:, -1]
        defect = float(np.max(np.abs(f_end - affine)) / (np.max(np.abs(f_end)) + 1e-300))
        self.stats["affine_defect"] = max(self.stats["affine_defect"], defect)
        self.stats["events"] += prop.counters["events"] - ev0
        self.stats["modes"] = prop.counters["modes"]
        self.stats["wall_s"] += time.perf_counter() - t_start
        return X, Q

    def grid(self, x, p, nb):
        """States and quadratures on the first ``nb`` samples of ``dt_out`` (``p``: ``[pv; t0]``)."""
        return self._propagate(np.asarray(x, float), p, nb)

    def advance(self, x, p, h):
        """State and quadratures after ``h`` [s]."""
        x = np.asarray(x, float)
        if h <= 0:
            return x.copy(), np.zeros(3)
        n_full = int(np.floor(h / self.dt * (1 + 1e-12)))
        last = h - n_full * self.dt
        if last <= 1e-15 * self.dt:
            X, Q = self._propagate(np.asarray(x, float), p, n_full)
        else:
            X, Q = self._propagate(np.asarray(x, float), p, n_full + 1, last)
        return X[:, -1].copy(), Q[:, -1].copy()
