"""Integration methods for one stage of the hybrid simulation, passed in as objects.

The simulator asks a method for two things: the state on an output grid
(``grid``) and the state after a given duration (``advance``, used to locate
events and profile breakpoints). Both return the quadratures of
``[input power, dissipation, stored power]`` as well.

* :class:`Cvodes` -- CasADi's CVODES (variable-order BDF, exact sparse Jacobian);
  the default.
* :class:`dctctrl.sundials.SundialsCvodes` -- CVODES of the system's SUNDIALS,
  looping in C on the compiled stage functions (no CasADi call per step).
* :class:`Scipy` -- any :func:`scipy.integrate.solve_ivp` method on the same
  right-hand side (the paper's MATLAB ``ode45`` is ``Scipy("RK45", max_step=1e-6,
  rtol=1e-4, atol=1e-7)``), for benchmarks and independent checks.

:func:`compiled` turns CasADi functions into C, compiled once per machine and
kept in :func:`cache_dir` (private to the user, mode 0700; a library is loaded
only if it matches the hashes recorded when it was built); ``Cvodes.build(..., compiled=True)`` runs CVODES on
the compiled right-hand side, Jacobian and quadratures. The C code performs
the same floating-point operations in the same order as CasADi's virtual
machine (no contraction into fused multiply-adds), so results do not change.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from dctctrl.errors import SolverError


@dataclass(frozen=True)
class StageODE:
    """A stage's ODE: ``xdot(x, p, t0 + t)`` and its power quadratures, all CasADi SX.

    ``guards`` (optional) are the stage's guards as functions of the same symbols, each
    decreasing through zero at its event: an integrator that locates events itself
    (``locates_events``) stops at them.
    """

    name: str
    x: ca.SX
    p: ca.SX  # model parameters and t0 (the chunk start time) last
    t: ca.SX
    ode: ca.SX
    quad: ca.SX
    guards: ca.SX | None = None


#: Counters kept by every stage integrator (summed over its calls since ``reset``).
STAT_KEYS = ("calls", "steps", "rhs_evals", "jac_evals", "quad_evals", "lin_setups", "newton_iters",
             "error_test_fails", "wall_s", "rhs_wall_s", "jac_wall_s", "quad_wall_s")


def new_stats() -> dict:
    """Zeroed solver counters (see :data:`STAT_KEYS`); wall times in seconds."""
    return dict.fromkeys(STAT_KEYS, 0) | {k: 0.0 for k in STAT_KEYS if k.endswith("wall_s")}


@dataclass(frozen=True)
class Cvodes:
    """CasADi CVODES. ``rtol``/``atol`` of ``None`` take the simulator's options.

    ``options`` are extra CasADi integrator options as ``(name, value)`` pairs
    (a tuple, so that the method stays hashable), e.g. ``(("max_order", 3),)``.

    ``quadratures_as_states`` (default) integrates the energy quadratures as three more
    states rather than as CVODES quadratures. Both are under the same error control;
    as states they cost no evaluation of their own. CasADi times every function call
    its integrator makes with a process-CPU clock, a system call of about 1.8 us on a
    virtual machine, and CVODES evaluates the quadratures once a step apart from the
    right-hand side: ``False`` (CVODES quadratures) makes 2.3 calls per step instead of
    1.3 (docs/simulation.md, section 12.2). As states, the dissipation's row of the
    Newton matrix depends on most states, and CasADi's default sparse QR then costs more
    than it saves (measured with backlash), so the linear solver is sparse LU
    (``csparse``) unless ``options`` name one.
    """

    rtol: float | None = None
    atol: float | None = None
    max_num_steps: int = 200000
    options: tuple = ()
    quadratures_as_states: bool = True

    def build(self, ode: StageODE, dt_out: float, chunk: int, rtol: float, atol: float, compiled: bool = False):
        opts = dict(abstol=self.atol or atol, reltol=self.rtol or rtol, max_num_steps=self.max_num_steps)
        if self.quadratures_as_states:
            opts["linear_solver"] = "csparse"
        else:
            opts["quad_err_con"] = True
        return _CvodesStage(ode, dt_out, chunk, opts | dict(self.options), compiled, self.quadratures_as_states)


#: C compiler flags of :func:`compiled`. ``-ffp-contract=off``: no fused multiply-adds, so
#: that the compiled code rounds exactly as CasADi's virtual machine.
CFLAGS = ("-O1", "-ffp-contract=off")


def cache_dir() -> Path:
    """Where compiled functions are kept: ``$DCTCTRL_CACHE``, else ``$XDG_CACHE_HOME/dctctrl`` (``~/.cache``)."""
    if os.environ.get("DCTCTRL_CACHE"):
        return Path(os.environ["DCTCTRL_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dctctrl"


def private_cache_dir() -> Path:
    """:func:`cache_dir`, created if missing, as a folder only its owner can use (mode 0700).

    A looser mode of an existing folder is tightened to 0700.

    Raises
    ------
    SolverError
        The folder is a symlink, not a folder, or belongs to another user (nothing is loaded from it).
    """
    d = cache_dir()
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    st = os.lstat(d)
    if not stat.S_ISDIR(st.st_mode):
        raise SolverError(f"compiled-code cache {d} is not a folder (a symlink or a file)")
    if st.st_uid != os.getuid():
        raise SolverError(f"compiled-code cache {d} belongs to another user (uid {st.st_uid})")
    if stat.S_IMODE(st.st_mode) != 0o700:
        os.chmod(d, 0o700)
    return d


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _record_path(lib: Path) -> Path:
    """The record beside a library: the hashes of the C source and of the library as built."""
    return lib.with_name(lib.name + ".json")


def _verified(lib: Path, source_sha256: str) -> bool:
    """Whether ``lib`` is the library built from the source with hash ``source_sha256``, unchanged since."""
    try:
        if lib.is_symlink() or not lib.is_file():
            return False
        record = json.loads(_record_path(lib).read_text())
        return (isinstance(record, dict) and record.get("source_sha256") == source_sha256
                and record.get("library_sha256") == _sha256(lib.read_bytes()))
    except (OSError, ValueError):
        return False


def _build(cc: str, flags: tuple, source: str, lib: Path, name: str, libs: tuple = ()) -> None:
    """Compile ``source`` into ``lib`` (linked against ``libs``) and record its hashes beside it, each file
    renamed into place."""
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        (Path(tmp) / "fn.c").write_text(source)
        # relative names and cwd=tmp: the library does not depend on the temporary folder's name
        run = subprocess.run([cc, "-shared", "-fPIC", *flags, "-o", lib.name, "fn.c", *libs, "-lm"],
                             capture_output=True, text=True, cwd=tmp)
        if run.returncode != 0:
            raise SolverError(f"compiling {name} failed: {run.stderr.strip()[:500]}")
        out = Path(tmp) / lib.name
        record = Path(tmp) / "record.json"
        record.write_text(json.dumps({"function": name, "source_sha256": _sha256(source.encode()),
                                      "library_sha256": _sha256(out.read_bytes())}) + "\n")
        os.replace(out, lib)
        os.replace(record, _record_path(lib))


def compiler() -> str | None:
    """The C compiler :func:`compiled` uses (``$CC``, else ``cc``), or ``None`` if there is none."""
    return shutil.which(os.environ.get("CC", "cc"))


def compiled_library(functions: list[ca.Function], flags: tuple = CFLAGS, extra_source: str = "",
                     libs: tuple = (), name: str | None = None) -> Path:
    """A shared library exporting ``functions`` under their names, from the cache or compiled now.

    ``extra_source`` is C appended to the generated code, ``libs`` the linker's ``-l`` options,
    ``name`` the library's name (default: the first function's; required without functions).

    The key is a hash of the generated C source, the compiler, its flags and the
    CasADi version: the same functions are compiled once per machine. A library
    is written under a temporary name and renamed into place, so concurrent
    processes never load a partial file. Beside it, ``<library>.json`` records the
    SHA-256 of the C source and of the library; a cached library is returned only
    if both match (the source generated now, the library's bytes now), otherwise
    it is compiled again. The cache folder is private (:func:`private_cache_dir`).

    Raises
    ------
    SolverError
        No C compiler, the cache folder is not the user's own, or the compilation failed.
    """
    cc = compiler()
    if cc is None:
        raise SolverError("no C compiler (set CC or install cc) for compiled stage functions")
    source = extra_source
    if functions:
        gen = ca.CodeGenerator("dctctrl_fn.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        source = gen.dump() + extra_source
    name = name or functions[0].name()
    key = hashlib.sha256("\0".join([source, cc, *flags, *libs, ca.__version__]).encode()).hexdigest()[:32]
    lib = private_cache_dir() / f"{name}-{key}.so"
    if not _verified(lib, _sha256(source.encode())):
        _build(cc, flags, source, lib, name, libs)
    return lib


def compiled(*fns: ca.Function) -> list[ca.Function]:
    """``fns`` as compiled C code in one library (:func:`compiled_library`).

    Without a C compiler, or if compiling fails, ``fns`` themselves, with a warning.
    """
    try:
        lib = str(compiled_library(list(fns)))
    except SolverError as exc:
        warnings.warn(f"{exc}; evaluating {fns[0].name()} in CasADi's virtual machine", RuntimeWarning, stacklevel=2)
        return list(fns)
    return [ca.external(f.name(), lib) for f in fns]


def _compiled_dae(F: ca.Function) -> ca.Function | None:
    """A compiled DAE for CVODES integrators like ``F``: its ``dae``, ``daeF``, ``jacF`` and ``quadF`` as C.

    CasADi's integrator asks its DAE function for those by name; an external
    function serves them from its library, so the compiled ones are used.
    ``None`` (with a warning) when there is no compiler or compiling fails.
    """
    fns = [F.get_function(n) for n in ("dae", "daeF", "jacF", "quadF") if n in F.get_function()]
    try:
        lib = compiled_library(fns)
    except SolverError as exc:
        warnings.warn(f"{exc}; CVODES runs on CasADi's virtual machine", RuntimeWarning, stacklevel=4)
        return None
    return ca.external("dae", str(lib))


#: (our key, CasADi statistic) of the statistics CasADi accumulates over all calls of one buffer
_CUMULATIVE = (("jac_evals", "n_call_jacF"), ("quad_evals", "n_call_quadF"), ("rhs_wall_s", "t_wall_daeF"),
               ("jac_wall_s", "t_wall_jacF"), ("quad_wall_s", "t_wall_quadF"))


class _Call:
    """One CasADi integrator evaluated on numpy buffers bound once (no DM conversion per call)."""

    def __init__(self, F: ca.Function, nq_states: int = 0):
        """``nq_states``: the last states of ``F`` are quadratures, which start every call at zero."""
        self.F = F
        self._buf, self._eval = F.buffer()
        self.x0 = np.zeros(F.size1_in(F.index_in("x0")))
        self.p = np.zeros(F.size1_in(F.index_in("p")))
        self.nx = self.x0.size - nq_states
        xf, qf = (F.sparsity_out(F.index_out(k)) for k in ("xf", "qf"))
        # column-major nonzeros, viewed as (rows, grid points)
        self._xf = np.zeros(xf.numel())
        xf = self._xf.reshape(xf.shape, order="F")
        self._buf.set_arg(F.index_in("x0"), memoryview(self.x0))
        self._buf.set_arg(F.index_in("p"), memoryview(self.p))
        self._buf.set_res(F.index_out("xf"), memoryview(self._xf))
        if nq_states:
            self.xf, self.qf = xf[:self.nx], xf[self.nx:]
        else:
            self._qf = np.zeros(qf.numel())
            self.xf, self.qf = xf, self._qf.reshape(qf.shape, order="F")
            self._buf.set_res(F.index_out("qf"), memoryview(self._qf))
        self._seen = {}  # CasADi's running totals at the end of the previous call

    def __call__(self, x, p, stats: dict):
        self.x0[:self.nx] = x
        self.x0[self.nx:] = 0.0
        self.p[:] = p
        t0 = time.perf_counter()
        try:
            self._eval()
        except RuntimeError as exc:
            raise SolverError(f"CVODES: {str(exc).splitlines()[0]}") from None
        finally:
            stats["wall_s"] += time.perf_counter() - t0
        if self._buf.ret() != 0:
            raise SolverError(f"CVODES: {self.F.name()} returned {self._buf.ret()}")
        s = self._buf.stats()
        stats["calls"] += 1
        # CVODES' counters restart with every call; CasADi's call counts and timers run on
        for key, name in (("steps", "nsteps"), ("rhs_evals", "nfevals"), ("lin_setups", "nlinsetups"),
                          ("newton_iters", "nniters"), ("error_test_fails", "netfails")):
            stats[key] += int(s[name])
        for key, name in _CUMULATIVE:
            stats[key] += s.get(name, 0) - self._seen.get(name, 0)
            self._seen[name] = s.get(name, 0)


#: Output grids one stage integrator keeps (its full chunk and the shorter ones it was asked for).
MAX_GRIDS = 32


class _CvodesStage:
    def __init__(self, ode, dt_out, chunk, opts, compiled=False, quadratures_as_states=True):
        self.dt_out, self.chunk, self.opts = dt_out, chunk, opts
        self.nq_states = ode.quad.numel() if quadratures_as_states else 0
        if quadratures_as_states:
            x, rhs = ca.vertcat(ode.x, ca.SX.sym("energy", self.nq_states)), ca.vertcat(ode.ode, ode.quad)
            dae = {"x": x, "p": ode.p, "t": ode.t, "ode": rhs}
        else:
            x, rhs = ode.x, ode.ode
            dae = {"x": x, "p": ode.p, "t": ode.t, "ode": rhs, "quad": ode.quad}
        tau, h = ca.SX.sym("tau"), ca.SX.sym("h")
        # the same stage on tau in [0, 1] over a duration h, for advance()
        scaled = {k: ca.substitute(h * v, ode.t, h * tau) for k, v in dae.items() if k in ("ode", "quad")}
        scaled |= {"x": x, "p": ca.vertcat(ode.p, h), "t": tau}
        self.name, self._dae = ode.name, dae
        F = self._integrator(chunk)
        Fh = ca.integrator(f"Fh_{ode.name}", "cvodes", scaled, 0.0, 1.0, opts)
        if compiled:
            self._dae = _compiled_dae(F) or dae
            F = self._integrator(chunk)
            Fh = ca.integrator(f"Fh_{ode.name}", "cvodes", _compiled_dae(Fh) or scaled, 0.0, 1.0, opts)
        self.F, self.Fh = F, Fh
        self._grids, self._advance = {chunk: _Call(F, self.nq_states)}, _Call(Fh, self.nq_states)
        self.stats = new_stats()

    def _integrator(self, nb: int) -> ca.Function:
        """CVODES on the stage's DAE with output samples ``dt_out, 2 dt_out, .., nb dt_out``."""
        return ca.integrator(f"F{'' if nb == self.chunk else nb}_{self.name}", "cvodes", self._dae, 0.0,
                             self.dt_out * np.arange(1, nb + 1), self.opts)

    def reset(self):
        """Zero the counters in ``stats``."""
        self.stats = new_stats()

    def grid(self, x, p, nb):
        """The states and quadratures on the first ``nb`` samples, integrated to the last of them only.

        A grid of ``chunk`` samples serves a full chunk; a shorter one (a stage that ends
        at a profile breakpoint or at the horizon) has its own integrator, built once:
        CVODES integrates to the end of its grid, and the engaged stage's grid is the
        whole post-lockup window, so integrating it to serve a few milliseconds before a
        breakpoint multiplied that stage's cost by the breakpoints after lock-up.
        """
        call = self._grids.get(nb)
        if call is None:
            if len(self._grids) >= MAX_GRIDS:
                self._grids = {self.chunk: self._grids[self.chunk]}
            call = self._grids[nb] = _Call(self._integrator(nb), self.nq_states)
        call(x, p, self.stats)
        return call.xf.copy(), call.qf.copy()

    def advance(self, x, p, h):
        self._advance(x, np.concatenate([p, [h]]), self.stats)
        return self._advance.xf[:, 0].copy(), self._advance.qf[:, 0].copy()


def stage_loop(compiled: bool) -> str:
    """The CVODES that integrates the stages by default (``Options.integrator`` ``None``).

    ``"sundials"`` (:class:`dctctrl.sundials.SundialsCvodes`: the stage loop in C on the
    system's SUNDIALS, stopping at events by CVODES' own root finding) for compiled stage
    functions where :func:`dctctrl.sundials.available`; ``"casadi"`` (:class:`Cvodes`)
    otherwise. The two agree to the solver's tolerance, not to the bit.
    """
    from dctctrl import sundials  # it builds on this module

    return "sundials" if compiled and sundials.available() is None else "casadi"


def default_integrator(compiled: bool):
    """The integration method of :func:`stage_loop`."""
    from dctctrl.sundials import SundialsCvodes

    return SundialsCvodes() if stage_loop(compiled) == "sundials" else Cvodes()


@dataclass(frozen=True)
class Scipy:
    """:func:`scipy.integrate.solve_ivp` with ``method`` on the same right-hand side.

    ``jacobian=True`` hands implicit methods (BDF, Radau, LSODA) the exact CasADi
    Jacobian. Tolerances of ``None`` take the simulator's options.
    """

    method: str = "RK45"
    max_step: float = np.inf
    rtol: float | None = None
    atol: float | None = None
    jacobian: bool = True

    def build(self, ode: StageODE, dt_out: float, chunk: int, rtol: float, atol: float, compiled: bool = False):
        """The stage integrator; ``compiled`` is accepted and ignored (scipy's cost is its Python loop)."""
        return _ScipyStage(ode, dt_out, chunk, self, self.rtol or rtol, self.atol or atol)


class _ScipyStage:
    def __init__(self, ode, dt_out, chunk, cfg: Scipy, rtol, atol):
        n = ode.x.numel()
        aug = ca.vertcat(ode.ode, ode.quad)
        xq = ca.SX.sym("xq", n + ode.quad.numel())
        rhs = ca.substitute(aug, ode.x, xq[:n])
        self.f = ca.Function(f"rhs_{ode.name}", [ode.t, xq, ode.p], [rhs])
        self.J = ca.Function(f"rhsjac_{ode.name}", [ode.t, xq, ode.p], [ca.jacobian(rhs, xq)])
        self.n, self.nq, self.dt, self.chunk = n, ode.quad.numel(), dt_out, chunk
        self.cfg, self.rtol, self.atol = cfg, rtol, atol
        self.stats = new_stats()

    def reset(self):
        """Zero the counters in ``stats`` (solve_ivp reports no step count: ``steps`` stays 0)."""
        self.stats = new_stats()

    def _solve(self, x, p, t_end, t_eval):
        y0 = np.concatenate([x, np.zeros(self.nq)])
        kw = {}
        if self.cfg.jacobian and self.cfg.method in ("BDF", "Radau", "LSODA"):
            kw["jac"] = lambda t, y: np.asarray(self.J(t, y, p))
        t0 = time.perf_counter()
        sol = solve_ivp(lambda t, y: np.asarray(self.f(t, y, p)).ravel(), (0.0, t_end), y0, method=self.cfg.method,
                        t_eval=t_eval, rtol=self.rtol, atol=self.atol, max_step=self.cfg.max_step, **kw)
        s = self.stats
        s["wall_s"] += time.perf_counter() - t0
        s["calls"] += 1
        s["rhs_evals"] += sol.nfev
        s["jac_evals"] += sol.njev
        s["lin_setups"] += sol.nlu
        if not sol.success:
            raise SolverError(f"scipy {self.cfg.method} failed: {sol.message}")
        return sol.y

    def grid(self, x, p, nb):
        tg = self.dt * np.arange(1, nb + 1)
        Y = self._solve(x, p, tg[-1], tg)
        return Y[: self.n], Y[self.n:]

    def advance(self, x, p, h):
        Y = self._solve(x, p, h, np.array([h]))
        return Y[: self.n, -1], Y[self.n:, -1]


class Batched:
    """``fn(x, p, t, t0)`` on many samples: one call of ``mapped`` (:meth:`block_map`) per block of columns.

    The call goes through a :class:`casadi.FunctionBuffer` bound once to
    preallocated numpy arrays: converting a (nx, n) numpy array to a DM and the
    result back costs several times the evaluation itself. ``p`` and ``t0`` are
    shared by the block (``reduce_in``); a last, partial block is padded with
    copies of its last column, whose results are dropped.
    """

    def __init__(self, mapped: ca.Function):
        self.name, self.block, self.n_out = mapped.name(), mapped.size2_in(0), mapped.size1_out(0)
        # the buffers are viewed as dense (rows, block) arrays
        assert all(mapped.sparsity_in(i).is_dense() for i in range(4)) and mapped.sparsity_out(0).is_dense()
        self._buf, self._eval = mapped.buffer()
        flat = [np.zeros(mapped.nnz_in(i)) for i in range(4)]
        for i, a in enumerate(flat):
            self._buf.set_arg(i, memoryview(a))
        out = np.zeros(mapped.nnz_out(0))
        self._buf.set_res(0, memoryview(out))
        # column-major views of the bound buffers
        self._X, self._p, self._tau, self._t0 = flat[0].reshape((-1, self.block), order="F"), *flat[1:]
        self._Y = out.reshape((-1, self.block), order="F")

    @staticmethod
    def block_map(fn: ca.Function, block: int) -> ca.Function:
        """``fn`` on ``block`` columns of ``x`` and ``t`` with one ``p`` and ``t0``: what ``Batched`` runs."""
        return fn.map(f"{fn.name()}_block{block}", "serial", block, [1, 3], [])

    def __call__(self, X, p, tau, t0) -> np.ndarray:
        """``fn`` on each column of ``X`` at time ``t0 + tau``; returns (n_out, n)."""
        n, B = X.shape[1], self.block
        Y = np.empty((self.n_out, n))
        self._p[:] = p
        self._t0[0] = t0
        for a in range(0, n, B):
            b = min(n, a + B)
            m = b - a
            self._X[:, :m] = X[:, a:b]
            self._tau[:m] = tau[a:b]
            if m < B:
                self._X[:, m:] = X[:, b - 1:b]
                self._tau[m:] = tau[b - 1]
            self._eval()
            if self._buf.ret() != 0:
                raise SolverError(f"evaluation of {self.name} failed")
            Y[:, a:b] = self._Y[:, :m]
        return Y
