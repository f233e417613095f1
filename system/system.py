"""The system object: what the assembler emits and every solver / exporter consumes.

It holds named states (with start values and suggested absolute tolerances), a parameter vector
that can change without re-assembling, inputs, the right-hand side, its Jacobian, named outputs,
event indicators and the stick/slip friction modes — all as sympy expressions, from which both
the numeric Python evaluation (here) and the C source (:mod:`gearrattle.system.codegen`) are
generated. Nothing in here is physics; the physics is in the component laws.
"""
from __future__ import annotations

import hashlib
import itertools
import math
import warnings
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import sympy as sp

from ..components.base import harmonic_sum
from .numeric import SystemBase


@dataclass
class FrictionElement:
    """A stick/slip friction torque F on one tree edge (see assembler, step 4)."""
    name: str
    mode: sp.Symbol          # -1 slip negative, 0 stick, +1 slip positive
    F: sp.Symbol             # the friction torque symbol (substituted by F_expr in every equation)
    Fstar: sp.Expr           # constraint torque that keeps the relative speed at zero
    limit: sp.Expr           # friction limit (H/2 of the current stage)
    vel_index: int           # index of the relative-speed state in x
    impulse: list            # d(velocity derivatives)/dF: direction of the momentum-conserving jump
    F_expr: sp.Expr          # F by mode (stuck: the coupled constraint torque of its group)
    group: int = 0           # elements of one group are dynamically coupled (assembly/friction.py)
    sliding: sp.Expr = None  # magnitude while slipping (None: the limit)
    runtime: bool = False    # F is solved at run time (its FrictionGroup), F_expr is the symbol F


@dataclass
class FrictionGroup:
    """A coupled group of stick/slip elements whose torques are solved at run time (assembly/friction.py):
    the members' slip accelerations are ``c0 + A F``; stuck ones solve ``A_SS F_S = -(c0_S + A_SN F_N)``."""
    group: int               # the members' FrictionElement.group
    members: list            # indices into System.frictions
    c0: list                 # slip accelerations at F = 0 (state-dependent)
    A: list                  # A[a][b] = d(slip acceleration of member a)/dF of member b (inertias, ratios)


def active_set_bound(n_open: int) -> int:
    """Iterations the active-set mode logic may take for ``n_open`` free elements (the C reads the same
    numbers: system/codegen.py writes this function's values into its active_set_bound table)."""
    return 4 * n_open + 8


def _wrap(x, P):
    return x - P * math.floor(x / P)


def _harmonics(theta, *coeffs):
    return harmonic_sum(theta, coeffs)


_LAMBDA_MODULES = [{"Wrap": _wrap, "HarmonicSum": _harmonics}, "math"]
#: |relative speed| below which a friction element counts as at rest when modes are initialised
STICK_SPEED = 1e-9


class System(SystemBase):
    def __init__(self, *, structure_key=None, start_exprs=None, name, t, n_dof, state_roles=None, states, state_names,
                 state_units, x0, atol, params, param_symbols, inputs, input_symbols, rhs, outputs, events, frictions,
                 balance, info, parameter_table=None, friction_groups=None):
        self.name = name
        self.structure_key = structure_key
        self.n_dof = int(n_dof)              # x = [n_dof positions, n_dof velocities, quadratures]
        if not 0 <= 2 * self.n_dof <= len(states):
            raise ValueError(f"{name}: n_dof = {n_dof} does not fit {len(states)} states")
        #: per state (owner, kind): owner the root body or compliant element, kind one of "dphi",
        #: "dw" (root angle/speed), "phi_rel", "w_rel" (across an element), "quadrature" (owner "")
        self.state_roles = list(state_roles or [])
        self.t = t
        self.x_symbols = list(states)
        self.state_names = list(state_names)
        self.state_units = list(state_units)
        self.x0 = np.array(x0, dtype=float)
        self.atol = np.array(atol, dtype=float)
        self.param_names = [p[0] for p in params]
        self.p0 = np.array([p[1] for p in params], dtype=float)
        self.param_units = [p[2] for p in params]
        self.param_docs = [p[3] for p in params]
        self.p_symbols = list(param_symbols)
        self.input_names = [i[0] for i in inputs]
        self.input_units = [i[1] for i in inputs]
        self.u0 = np.array([i[2] for i in inputs], dtype=float)
        self.u_symbols = list(input_symbols)
        self.rhs_exprs = list(rhs)
        self.output_names = [o[0] for o in outputs]
        self.output_exprs = [o[1] for o in outputs]
        self.output_units = [o[2] for o in outputs]
        self.event_names = [e[0] for e in events]
        self.event_exprs = [e[1] for e in events]
        self.frictions = list(frictions)
        self.mode_symbols = [f.mode for f in frictions]
        self.mode_names = [f.name for f in frictions]
        #: the coupled groups solved at run time, and their torque symbols in that order (the F vector
        #: every evaluation computes first: _runtime_forces here, friction_forces in the C)
        self.friction_groups = list(friction_groups or [])
        self.runtime_F = [self.frictions[k].F for g in self.friction_groups for k in g.members]
        self.balance = balance               # HarmonicTorque name -> its flange speed expression
        self.balance_names = list(balance)
        self.info = info
        #: per component its runtime parameters' ranges and its fixed ones (numeric.parameter_table)
        self.parameter_table = dict(parameter_table or {})
        self._start_exprs = list(start_exprs or [])        # position starts in terms of the parameters
        self.n_start = len(self._start_exprs)
        if self._start_exprs:                               # one evaluation path: x0 == start_state(p0)
            self.x0[:self.n_start] = self._start_positions(self.p0)
        if self.balance:
            self.p0 = self.resolve_parameters(self.p0)

    @cached_property
    def _f_start(self):
        return sp.lambdify([self.p_symbols], self._start_exprs, modules=_LAMBDA_MODULES)

    def _start_positions(self, p):
        return self._f_start(list(map(float, p)))

    def _balance_speeds(self, x, p):
        return [float(self._balance_speed[n](0.0, list(x), list(p), list(self.u0))) for n in self.balance]

    # --- numeric evaluation (Python path) ----------------------------------------------------
    def _lambdify(self, exprs, runtime_F=True):
        args = [self.t, self.x_symbols, self.p_symbols, self.u_symbols, self.mode_symbols]
        if runtime_F and self.runtime_F:                  # the run-time friction torques, solved first
            args.append(self.runtime_F)
        return sp.lambdify(args, list(exprs), modules=_LAMBDA_MODULES, cse=True)

    @cached_property
    def _f_rhs(self):
        return self._lambdify(self.rhs_exprs)

    @cached_property
    def jacobian_exprs(self) -> sp.Matrix:
        """d rhs/dx; with run-time friction groups the partial one, their torques held (see jac)."""
        return sp.Matrix(self.rhs_exprs).jacobian(self.x_symbols)

    @cached_property
    def _f_jac(self):
        return self._lambdify(list(self.jacobian_exprs))

    # --- run-time friction groups (assembly/friction.py): data, solve, derivative -----------------
    def runtime_friction_exprs(self) -> list:
        """What the run-time solve evaluates (here and in the generated C's friction_data()): per
        run-time element its c0, then each group's A row-major, then per element its sliding magnitude."""
        fr = self.frictions
        return ([e for g in self.friction_groups for e in g.c0]
                + [e for g in self.friction_groups for row in g.A for e in row]
                + [fr[k].sliding for g in self.friction_groups for k in g.members])

    def runtime_friction_dx_exprs(self) -> list:
        """d c0/dx then d sliding/dx of every run-time element (nx each; C: friction_data_dx())."""
        fr = self.frictions
        rows = [e for g in self.friction_groups for e in g.c0] + [fr[k].sliding for g in self.friction_groups
                                                                   for k in g.members]
        return [sp.diff(e, x) for e in rows for x in self.x_symbols]

    @cached_property
    def jacobian_F_exprs(self) -> list:
        """d rhs/dF of the run-time torques, row-major nx x len(runtime_F) (C: jac's JF)."""
        return list(sp.Matrix(self.rhs_exprs).jacobian(self.runtime_F))

    @cached_property
    def _f_runtime_data(self):
        return self._lambdify(self.runtime_friction_exprs(), runtime_F=False)

    @cached_property
    def _f_runtime_dx(self):
        return self._lambdify(self.runtime_friction_dx_exprs(), runtime_F=False)

    @cached_property
    def _f_jac_F(self):
        return self._lambdify(self.jacobian_F_exprs)

    def _runtime_forces(self, t, x, p, u, mode, dx=False):
        """The run-time torques F (and with ``dx`` dF/dx, by implicit differentiation, A constant):
        slipping F_j = m_j sliding_j; stuck A_SS F_S = -(c0_S + A_SN F_N) (C: friction_forces)."""
        nr, nx = len(self.runtime_F), len(self.x_symbols)
        d = np.array(self._f_runtime_data(t, x, p, u, mode), dtype=float)
        c0, s = d[:nr], d[len(d) - nr:]
        F = np.zeros(nr)
        if dx:
            dd = np.array(self._f_runtime_dx(t, x, p, u, mode), dtype=float).reshape(2 * nr, nx)
            dc0, ds, dF = dd[:nr], dd[nr:], np.zeros((nr, nx))
        start, a_off = 0, nr
        for g in self.friction_groups:
            n = len(g.members)
            rows = range(start, start + n)
            A = d[a_off:a_off + n * n].reshape(n, n)
            m = np.array([mode[k] for k in g.members], dtype=float)
            S = [a for a in range(n) if m[a] == 0]
            N = [a for a in range(n) if m[a] != 0]
            F[[start + a for a in N]] = m[N] * s[[start + a for a in N]]
            if dx:
                dF[[start + a for a in N]] = m[N][:, None] * ds[[start + a for a in N]]
            if S:
                FN = F[list(rows)][N]
                A_SS = A[np.ix_(S, S)]
                F[[start + a for a in S]] = np.linalg.solve(A_SS, -(c0[[start + a for a in S]] + A[np.ix_(S, N)] @ FN))
                if dx:
                    rhs = dc0[[start + a for a in S]] + A[np.ix_(S, N)] @ dF[[start + a for a in N]]
                    dF[[start + a for a in S]] = np.linalg.solve(A_SS, -rhs)
            start, a_off = start + n, a_off + n * n
        return (F, dF) if dx else F

    @cached_property
    def _f_out(self):
        return self._lambdify(self.output_exprs)

    @cached_property
    def _f_events(self):
        return self._lambdify(self.event_exprs)

    def friction_exprs(self) -> list:
        """What the mode logic evaluates (here and in the generated C's friction()): per element F_j,
        then limit_j, then its slip acceleration, then each element's impulse direction (n_dof each)."""
        fr = self.frictions
        return ([f.F_expr for f in fr] + [f.limit for f in fr] + [self.rhs_exprs[f.vel_index] for f in fr]
                + [e for f in fr for e in f.impulse])

    @cached_property
    def _f_friction(self):
        return self._lambdify(self.friction_exprs())

    def _friction_state(self, t, x, p, u, mode):
        k = self.nm
        v = np.array(self._f_friction(*self._args(t, x, p, u, mode)), dtype=float)
        return v[:k], v[k:2 * k], v[2 * k:3 * k], v[3 * k:].reshape(k, self.n_dof)

    @cached_property
    def _balance_speed(self):
        args = [self.t, self.x_symbols, self.p_symbols, self.u_symbols]
        return {n: sp.lambdify(args, e, modules=_LAMBDA_MODULES) for n, e in self.balance.items()}

    def _args(self, t, x, p, u, mode, runtime_F=True):
        args = (float(t), list(map(float, x)), list(map(float, self.p0 if p is None else p)),
                list(map(float, self.u0 if u is None else u)),
                list(map(int, mode if mode is not None else [0] * self.nm)))
        if runtime_F and self.runtime_F:
            return args + (list(self._runtime_forces(*args)),)
        return args

    def rhs(self, t, x, p=None, u=None, mode=None) -> np.ndarray:
        return np.array(self._f_rhs(*self._args(t, x, p, u, mode)), dtype=float)

    def jac(self, t, x, p=None, u=None, mode=None) -> np.ndarray:
        """d rhs/dx (modes fixed); a run-time friction group adds d rhs/dF dF/dx."""
        if not self.runtime_F:
            return np.array(self._f_jac(*self._args(t, x, p, u, mode)), dtype=float).reshape(self.nx, self.nx)
        args = self._args(t, x, p, u, mode, runtime_F=False)
        F, dF = self._runtime_forces(*args, dx=True)
        J = np.array(self._f_jac(*args, list(F)), dtype=float).reshape(self.nx, self.nx)
        JF = np.array(self._f_jac_F(*args, list(F)), dtype=float).reshape(self.nx, len(F))
        return J + JF @ dF

    def outputs_at(self, t, x, p=None, u=None, mode=None) -> np.ndarray:
        # numpy scalars: common subexpressions of an unused Piecewise branch (h**-2.5 at h = 0
        # in a linearization) may be evaluated eagerly; they must give inf, not raise
        t, x, p, u, mode, *F = self._args(t, x, p, u, mode)
        with np.errstate(all="ignore"):
            return np.array(self._f_out(np.float64(t), list(np.asarray(x, dtype=np.float64)),
                                        list(np.asarray(p, dtype=np.float64)), list(np.asarray(u, dtype=np.float64)),
                                        mode, *[list(np.asarray(f, dtype=np.float64)) for f in F]), dtype=float)

    def events_at(self, t, x, p=None, u=None, mode=None) -> np.ndarray:
        return np.array(self._f_events(*self._args(t, x, p, u, mode)), dtype=float)

    # --- stick/slip modes (the same logic is generated in C by codegen) ------------------------
    def init_modes(self, t, x, p=None, u=None) -> list[int]:
        """The modes for the motion that follows t (as update_modes: a signal switching at t has its
        new value just after it)."""
        t = math.nextafter(float(t), math.inf)
        speeds = [x[f.vel_index] for f in self.frictions]
        mode = [0 if abs(v) <= STICK_SPEED else (1 if v > 0 else -1) for v in speeds]
        return self._choose_modes(t, x, p, u, mode, [k for k, v in enumerate(speeds) if abs(v) <= STICK_SPEED])

    def update_modes(self, t, x, p=None, u=None, mode=None):
        """At an event: new modes and (for a new stick) the momentum-conserving velocity jump.
        Returns (changed, x, mode).  The modes are those of the motion that follows t: a signal
        switching at t (an event located exactly on a step) has its new value just after it."""
        t = math.nextafter(float(t), math.inf)
        x = np.array(x, dtype=float)
        mode = list(mode if mode is not None else [0] * self.nm)
        # open: the stuck elements and the slipping ones whose slip speed reached zero (located to ~1e-12)
        free = [k for k, f in enumerate(self.frictions) if mode[k] == 0 or mode[k] * x[f.vel_index] <= STICK_SPEED]
        new = self._choose_modes(t, x, p, u, mode, free)
        if any(n == 0 and m != 0 for n, m in zip(new, mode)):
            x = self._stick_jump(t, x, p, u, new)
        return new != mode, x, new

    def _choose_modes(self, t, x, p, u, mode, free) -> list[int]:
        """The consistent modes of the ``free`` elements, group by group: of the 3**n combinations the
        one with the least violation (stuck: |F| beyond the limit; slipping: a slip acceleration
        against the slip direction, as a torque); ties go to more stuck elements, then to the first
        combination in the order (0, +1, -1) per element.  The violation is 0 for a consistent set."""
        mode = list(mode)
        runtime = {fg.group for fg in self.friction_groups}
        for g in sorted({self.frictions[k].group for k in free}):
            open_ = [k for k in free if self.frictions[k].group == g]
            if g in runtime:
                mode = self._active_set(t, x, p, u, mode, open_)
                continue
            best, best_key = mode, None
            for n, combo in enumerate(itertools.product((0, 1, -1), repeat=len(open_))):
                trial = list(mode)
                for k, m in zip(open_, combo):
                    trial[k] = m
                key = (self._violation(t, x, p, u, trial, open_), -combo.count(0), n)
                if best_key is None or key < best_key:
                    best, best_key = trial, key
            mode = best
        return mode

    def _violation(self, t, x, p, u, trial, open_) -> float:
        state = self._friction_state(t, x, p, u, trial)
        total = 0.0
        for k in open_:
            total += self._element_violation(state, trial, k)
        return total

    def _element_violation(self, state, trial, k) -> float:
        """Stuck: |F| beyond the limit; slipping: a slip acceleration against the slip direction, as a
        torque (divided by |A_kk|).  0 when element k is consistent."""
        F, lim, acc, imp = state
        if trial[k] == 0:
            return max(0.0, abs(F[k]) - lim[k])
        return max(0.0, -trial[k] * acc[k]) / abs(imp[k][self.frictions[k].vel_index - self.n_dof])

    def _active_set(self, t, x, p, u, mode, open_) -> list[int]:
        """The modes of a run-time group's ``open_`` elements (C: active_set_modes): all stuck to begin
        with; then, one element per iteration, the one of largest violation changes: a stuck one
        beyond its limit slips in the direction of its constraint torque (the direction it would
        slip), a slipping one whose slip acceleration would reverse its slip sticks.  Stops at the
        first consistent set; after active_set_bound iterations without one (not expected: with
        sliding = limit the consistent set is the unique minimum of a strictly convex box QP, A being
        -G M^-1 G^T), the least violating set met is taken, with a warning."""
        trial = list(mode)
        for k in open_:
            trial[k] = 0
        best, best_v = list(trial), math.inf
        bound = active_set_bound(len(open_))
        for _ in range(bound):
            state = self._friction_state(t, x, p, u, trial)
            worst, worst_v, total = -1, 0.0, 0.0
            for k in open_:
                v = self._element_violation(state, trial, k)
                total += v
                if v > worst_v:
                    worst, worst_v = k, v
            if total < best_v:
                best, best_v = list(trial), total
            if worst < 0:
                return trial
            trial[worst] = (1 if state[0][worst] > 0 else -1) if trial[worst] == 0 else 0
        names = ", ".join(self.frictions[k].name for k in open_)
        warnings.warn(f"{self.name}: no consistent stick/slip modes for the coupled friction elements {names} at "
                      f"t = {t:.17g} s in {bound} active-set iterations; taking the least inconsistent "
                      f"({best_v:.3g} N*m beyond the limits)", RuntimeWarning, stacklevel=2)
        return best

    def _stick_jump(self, t, x, p, u, mode):
        """Internal impulses through every stuck element, momentum conserving, that bring their slip
        speeds to exactly 0 (only the newly stuck ones are not 0 already, by ~1e-12)."""
        n = self.n_dof
        stuck = [k for k in range(self.nm) if mode[k] == 0]
        imp = self._friction_state(t, x, p, u, mode)[3][stuck]
        idx = [self.frictions[k].vel_index for k in stuck]
        impulse = np.linalg.solve(imp[:, [i - n for i in idx]].T, -x[idx])
        x[n:2 * n] += imp.T @ impulse
        x[idx] = 0.0
        return x

    # --- code generation -------------------------------------------------------------------------
    @cached_property
    def c_source(self) -> str:
        """C source for solver/csrc/gr_model.h; cached on disk by structure key (sympy codegen
        takes seconds, a sweep case should not pay it) as csrc/<key>.c with a record of its size
        and sha256 beside it: a damaged or foreign entry is regenerated."""
        from .cache import store_verified
        from .codegen import generate_c
        if not self.structure_key:
            return generate_c(self)
        cached = self._cached_c()
        if cached is not None:
            return cached
        src = generate_c(self)
        store_verified(self._c_cache_name, src.encode("utf-8"), self.structure_key)
        return src

    def forget_c_source(self) -> None:
        """Drop the C source (in memory and in the cache): the next use regenerates it."""
        self.__dict__.pop("c_source", None)
        if self.structure_key:
            from .cache import discard, writable_cache_dir
            discard(writable_cache_dir() / self._c_cache_name)

    @cached_property
    def content_hash(self) -> str:
        """Hash of the symbolic system (the structure key when the assembler gave one)."""
        if self.structure_key:
            return self.structure_key
        h = hashlib.sha256(repr((self.name, self.n_dof)).encode())
        for part in (self.state_names, self.param_names, self.input_names, self.output_names, self.event_names):
            h.update(repr(part).encode())
        for part in (self.rhs_exprs, self.output_exprs, self.event_exprs,
                     [(f.vel_index, f.group, f.F_expr, f.limit, f.impulse) for f in self.frictions],
                     *([[(g.members, g.c0, g.A) for g in self.friction_groups]] if self.friction_groups else [])):
            h.update(sp.srepr(part).encode())
        h.update(self.x0.tobytes())
        h.update(self.atol.tobytes())
        return h.hexdigest()

