"""C source of a :class:`~gearrattle.system.System`, conforming to solver/csrc/gr_model.h.

Generated from the same sympy expressions as the Python evaluation (common subexpressions
eliminated), so the compiled solver and the FMU cannot disagree with the Python path.
The stick/slip mode logic below mirrors System.init_modes / System.update_modes.  A run-time
friction group (assembly/friction.py) has its torques F solved before every evaluation by
friction_forces (System._runtime_forces; jac adds d rhs/dF dF/dx) and its modes found by
active_set_modes (System._active_set).
"""
from __future__ import annotations

import hashlib
import math
import re

import sympy as sp
from sympy.printing.c import C99CodePrinter, get_math_macros

# what a symbol may print as: x[3], p[0], c12, t (every model symbol is mapped to an array element
# before printing, so a name never reaches the C)
_C_OPERAND = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\[[0-9]+\])?")
_HASH = re.compile(r"[A-Za-z0-9_.\-]{1,128}")
_COMMENT_MAX = 80


def comment_text(text) -> str:
    """``text`` as it may appear inside a C comment: letters, digits and ``_.+-`` only (no ``*/``,
    newline, backslash or ``??/`` trigraph can end the comment), at most 80 characters."""
    safe = re.sub(r"[^A-Za-z0-9_.+\-]", "_", str(text))
    return safe if len(safe) <= _COMMENT_MAX else safe[:_COMMENT_MAX - 3] + "..."


class _Printer(C99CodePrinter):
    # pi, 1/pi, ... as gr_model.h's GR_PI, GR_1_PI (M_PI is POSIX, not C99 or MSVC)
    math_macros = {e: "GR_" + m[2:] for e, m in get_math_macros().items()}

    def _print_Symbol(self, expr):
        if not _C_OPERAND.fullmatch(expr.name):
            raise ValueError(f"symbol {comment_text(expr.name)!r} is not a state, parameter, input or mode "
                             f"of the system and cannot be written as C")
        return expr.name

    def _print_Wrap(self, expr):
        return f"gr_wrap({self._print(expr.args[0])}, {self._print(expr.args[1])})"

    def _print_HarmonicSum(self, expr):
        return f"{_series_name(expr)}({self._print(expr.args[0])})"

    def _print_atan(self, expr):
        return f"gr_atan({self._print(expr.args[0])})"

    def _print_Pow(self, expr):
        # x**(k/2) of a plain operand (the cse temps, x[i], p[i]): sqrt and multiplications
        # (~5x cheaper than pow); x**n for n = 2..4 as products (gcc folds only n = 2 without fast-math)
        b, e = expr.base, expr.exp
        if isinstance(b, sp.Symbol) and e.is_Rational and e.q in (1, 2) and 0 < abs(e.p) <= 7 and e != 1 \
                and not (e.q == 1 and abs(e.p) == 1):
            name = self._print(b)
            whole = abs(e.p) // e.q if e.q == 1 else (abs(e.p) - 1) // 2
            factors = [name] * whole + ([f"sqrt({name})"] if e.q == 2 else [])
            if e.q == 1 and whole > 4:
                return super()._print_Pow(expr)
            body = "*".join(factors)
            return f"(1.0/({body}))" if e.p < 0 else f"({body})"
        return super()._print_Pow(expr)

    def _print_Relational(self, expr):
        return f"({self._print(expr.lhs)} {expr.rel_op} {self._print(expr.rhs)})"

    # every operand of && and || in parentheses: strict C99 builds (-Wall -Werror) refuse a && b || c
    def _print_And(self, expr):
        return "(" + " && ".join(f"({self._print(a)})" for a in sorted(expr.args, key=sp.default_sort_key)) + ")"

    def _print_Or(self, expr):
        return "(" + " || ".join(f"({self._print(a)})" for a in sorted(expr.args, key=sp.default_sort_key)) + ")"

    def _print_Not(self, expr):
        return f"(!({self._print(expr.args[0])}))"


def _series_name(expr) -> str:
    return "gr_series_" + hashlib.sha256(repr([float(c) for c in expr.coefficients]).encode()).hexdigest()[:16]


def _series_function(name: str, coefficients) -> str:
    """sum_i a_i cos(m_i theta) + b_i sin(m_i theta) (m_i increasing) as straight-line C: one cos and
    one sin, then the multiples by the angle-addition recurrence, operation for operation what
    components/base.py harmonic_sum does (so Python and C agree to rounding of the same steps)."""
    lines = [f"static double {name}(double theta)", "{",
             "    const double c1 = cos(theta), s1 = sin(theta);",
             "    double c = 1.0, s = 0.0, cn, total = 0.0;"]
    k = 0
    for i in range(0, len(coefficients), 3):
        m, a, b = int(coefficients[i]), float(coefficients[i + 1]), float(coefficients[i + 2])
        while k < m:
            lines.append("    cn = c * c1 - s * s1; s = s * c1 + c * s1; c = cn;")
            k += 1
        lines.append(f"    total += {a!r} * c + {b!r} * s;")
    return "\n".join(lines + ["    return total;", "}"])


def _series_tables(exprs_lists) -> list[str]:
    """A C function for every HarmonicSum in the expressions."""
    from ..components.base import HarmonicSum
    found = {}
    for exprs in exprs_lists:
        for e in exprs:
            for h in sp.sympify(e).atoms(HarmonicSum):
                found[_series_name(h)] = h
    return [_series_function(name, found[name].coefficients) for name in sorted(found)] + ([""] if found else [])


#: functions whose call costs tens of nanoseconds: a cse temp made of one, used only inside branches
#: of a Piecewise, is computed in those branches (_sink_conditional) instead of always
_EXPENSIVE = (sp.exp, sp.log, sp.sin, sp.cos, sp.tan, sp.asin, sp.acos, sp.atan, sp.atan2, sp.sinh,
              sp.cosh, sp.tanh)


def _expensive(e) -> bool:
    from ..components.base import HarmonicSum
    return any(isinstance(a, _EXPENSIVE + (HarmonicSum,)) or (a.is_Pow and not a.exp.is_Integer)
               for a in sp.preorder_traversal(e))


def _sink_conditional(subs, reduced):
    """Keep a cse temp that costs a function call from being computed where it is not needed:

    * needed only in branches of a Piecewise that exclude each other (a contact force's mesh
      stiffness: 3 exp per mesh, only in contact): put back into those branches, so the C's
      ternaries evaluate it only when a branch is taken;
    * needed only where one condition holds (the stuck clutch's constraint torque, in two event
      indicators, only while stuck): computed as ``cond ? value : 0``, once.
    Inlined anywhere else it would be computed twice."""
    temps = {sym for sym, _ in subs}
    defs = dict(subs)
    uses = {}          # temp -> [(container, path, guards)]; path: ((piecewise position, branch), ...)

    def walk(e, where, path, guards, pos):
        if e in temps:
            uses.setdefault(e, []).append((where, path, guards))
        elif isinstance(e, sp.Piecewise):
            for i, (value, cond) in enumerate(e.args):
                walk(cond, where, path if i == 0 else path + ((pos, "cond"),), guards, pos + (i, 1))
                walk(value, where, path + ((pos, i),), guards | {cond} if i == 0 else guards, pos + (i, 0))
        else:
            for k, a in enumerate(e.args):
                walk(a, where, path, guards, pos + (k,))

    def exclusive(u, v):
        if u[0] != v[0]:
            return False
        branch_u = dict(u[1])
        return any(pos in branch_u and branch_u[pos] != b != "cond" and branch_u[pos] != "cond"
                   for pos, b in v[1])

    def expanded(cond):
        for _ in range(len(subs) + 1):
            if not (cond.free_symbols & temps):
                return cond
            cond = cond.xreplace(defs)
        return None

    for i, e in enumerate(reduced):
        walk(e, ("out", i), (), frozenset(), ())
    sunk, guarded = set(), {}
    for sym, value in reversed(subs):
        occ = uses.get(sym, [])
        costly = bool(occ) and _expensive(value)
        if costly and all(path for _, path, _ in occ) \
                and all(exclusive(a, b) for k, a in enumerate(occ) for b in occ[k + 1:]):
            sunk.add(sym)
            for where, path, guards in occ:           # its own temps are used where it is
                walk(value, where, path, guards, ("in", str(sym)) + tuple(str(x) for x in path))
            continue
        common = frozenset.intersection(*[g for _, _, g in occ]) if costly else frozenset()
        guard = next((g for g in (expanded(c) for c in sorted(common, key=sp.srepr)) if g is not None
                      and not _expensive(g)), None)
        if guard is not None:
            guarded[sym] = sp.Piecewise((value, guard), (0.0, True))
            walk(value, ("temp", str(sym)), ((("guard", str(sym)), 0),), frozenset({guard}), ())
        else:
            walk(value, ("temp", str(sym)), (), frozenset(), ())
    if not sunk and not guarded:
        return subs, reduced
    inline, kept = {}, []
    for sym, value in subs:
        value = guarded.get(sym, value).xreplace(inline)
        if sym in sunk:
            inline[sym] = value
        else:
            kept.append((sym, value))
    return kept, [e.xreplace(inline) for e in reduced]


def _body(system, exprs, out="out", index=None):
    """C statements computing exprs into out[...] (cse'd)."""
    mapping = {}
    for i, s in enumerate(system.x_symbols):
        mapping[s] = sp.Symbol(f"x[{i}]", real=True)
    for i, s in enumerate(system.p_symbols):
        mapping[s] = sp.Symbol(f"p[{i}]", real=True)
    for i, s in enumerate(system.u_symbols):
        mapping[s] = sp.Symbol(f"u[{i}]", real=True)
    for i, s in enumerate(system.mode_symbols):
        mapping[s] = sp.Symbol(f"mode[{i}]", integer=True)
    for i, s in enumerate(getattr(system, "runtime_F", ())):     # solved first (friction_forces)
        mapping[s] = sp.Symbol(f"F[{i}]", real=True)
    exprs = [sp.sympify(e).xreplace(mapping) for e in exprs]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"), optimizations=None)
    subs, reduced = _sink_conditional(subs, reduced)
    pr = _Printer()
    lines = []
    for sym, e in subs:
        lines.append(f"    const double {sym} = {pr.doprint(e)};")
    for i, e in enumerate(reduced):
        target = f"{out}[{i if index is None else index(i)}]"
        lines.append(f"    {target} = {pr.doprint(e)};")
    return "\n".join(lines) if lines else "    (void)out;"


_SIG = "(double t, const double *x, const double *p, const double *u, const int *mode, double *out)"
#: a function of the run-time friction torques F[GR_NF] as well (computed by friction_forces)
_SIG_F = "(double t, const double *x, const double *p, const double *u, const int *mode, const double *F, double *out)"

_MODE_LOGIC = r"""
/* friction(t, x, p, u, mode, fr): per element F, limit, slip acceleration (under the given modes),
 * then each element's impulse direction (GR_NDOF each); A_ij = d(slip acceleration i)/dF_j. */
#define FR_F(k)         fr[k]
#define FR_LIM(k)       fr[GR_NM + (k)]
#define FR_ACC(k)       fr[2 * GR_NM + (k)]
#define FR_IMP(k, i)    fr[3 * GR_NM + (k) * GR_NDOF + (i)]
#define FR_A(i, j)      FR_IMP(j, friction_vel[i] - GR_NDOF)
#define FR_SIZE         (3 * GR_NM + GR_NM * GR_NDOF)

/* how far element k's trial mode is from consistent, as a torque (0: consistent; System._element_violation):
 * stuck, |F| beyond the limit; slipping, a slip acceleration against the slip direction (over |A_kk|) */
static double element_violation(const double *fr, const int *trial, int k)
{
    if (trial[k] == 0) return fmax(0.0, fabs(FR_F(k)) - FR_LIM(k));
    return fmax(0.0, -trial[k] * FR_ACC(k)) / fabs(FR_A(k, k));
}

/* the sum over the open elements (System._violation) */
static double mode_violation(const double *fr, const int *trial, const int *open_, int n_open)
{
    double total = 0.0;
    for (int a = 0; a < n_open; ++a) total += element_violation(fr, trial, open_[a]);
    return total;
}
@ACTIVE_SET@
/* the consistent modes of the open elements, group by group (System._choose_modes): the least
 * violation of the 3^n combinations, ties to more stuck elements, then to the first in the order
 * (0, +1, -1) per element, the first open element varying slowest@RUNTIME_NOTE@ */
static void choose_modes(double t, const double *x, const double *p, const double *u, int *mode,
                         const int *is_open)
{
    double fr[FR_SIZE];
    int trial[GR_NM], best[GR_NM], open_[GR_NM];
    for (int g = 0; g < GR_NM; ++g) {
        int n_open = 0, combos = 1;
        for (int k = 0; k < GR_NM; ++k)
            if (is_open[k] && friction_group[k] == g) open_[n_open++] = k;
        if (n_open == 0) continue;@DISPATCH@
        for (int a = 0; a < n_open; ++a) combos *= 3;
        double best_v = 0.0;
        int best_stuck = -1;
        for (int c = 0; c < combos; ++c) {
            int r = c, n_stuck = 0;
            for (int k = 0; k < GR_NM; ++k) trial[k] = mode[k];
            for (int a = n_open - 1; a >= 0; --a) {
                const int d = r % 3;
                r /= 3;
                trial[open_[a]] = d == 0 ? 0 : (d == 1 ? 1 : -1);
                n_stuck += d == 0;
            }
            friction(t, x, p, u, trial, fr);
            const double v = mode_violation(fr, trial, open_, n_open);
            if (best_stuck < 0 || v < best_v || (v == best_v && n_stuck > best_stuck)) {
                best_v = v; best_stuck = n_stuck;
                for (int k = 0; k < GR_NM; ++k) best[k] = trial[k];
            }
        }
        for (int k = 0; k < GR_NM; ++k) mode[k] = best[k];
    }
}

/* internal impulses through every stuck element, momentum conserving, that bring their slip
 * speeds to exactly 0 (System._stick_jump) */
static void stick_jump(double t, double *x, const double *p, const double *u, const int *mode)
{
    double fr[FR_SIZE], a[GR_NM * GR_NM], P[GR_NM];
    int stuck[GR_NM], piv[GR_NM], n = 0;
    friction(t, x, p, u, mode, fr);
    for (int k = 0; k < GR_NM; ++k) if (mode[k] == 0) stuck[n++] = k;
    for (int i = 0; i < n; ++i) {
        P[i] = -x[friction_vel[stuck[i]]];
        for (int j = 0; j < n; ++j) a[i * n + j] = FR_A(stuck[i], stuck[j]);
    }
    lu_factor(n, a, piv);
    lu_solve(n, a, piv, P);
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < GR_NDOF; ++i) x[GR_NDOF + i] += FR_IMP(stuck[j], i) * P[j];
    for (int i = 0; i < n; ++i) x[friction_vel[stuck[i]]] = 0.0;
}

/* init_modes and update_modes choose the modes for the motion that follows t: a signal switching
 * at t (a step at its start time, an event located exactly on it) has its new value just after t
 * (components/signals.py) */
static void init_modes(double t, const double *x, const double *p, const double *u, int *mode)
{
    int is_open[GR_NM];
    t = nextafter(t, HUGE_VAL);
    for (int k = 0; k < GR_NM; ++k) {
        const double v = x[friction_vel[k]];
        is_open[k] = fabs(v) <= GR_STICK_SPEED;
        mode[k] = is_open[k] ? 0 : (v > 0 ? 1 : -1);
    }
    choose_modes(t, x, p, u, mode, is_open);
}

static int update_modes(double t, double *x, const double *p, const double *u, int *mode)
{
    int is_open[GR_NM], nw[GR_NM], changed = 0, new_stick = 0;
    t = nextafter(t, HUGE_VAL);
    /* open: the stuck elements and the slipping ones whose slip speed reached zero */
    for (int k = 0; k < GR_NM; ++k) {
        is_open[k] = mode[k] == 0 || mode[k] * x[friction_vel[k]] <= GR_STICK_SPEED;
        nw[k] = mode[k];
    }
    choose_modes(t, x, p, u, nw, is_open);
    for (int k = 0; k < GR_NM; ++k) {
        new_stick |= nw[k] == 0 && mode[k] != 0;
        changed |= nw[k] != mode[k];
    }
    if (new_stick) stick_jump(t, x, p, u, nw);
    for (int k = 0; k < GR_NM; ++k) mode[k] = nw[k];
    return changed;
}
"""


_ACTIVE_SET = r"""
/* the modes of a run-time group's open elements (System._active_set): all stuck to begin with; then,
 * one element per iteration, the one of largest violation changes: a stuck one beyond its limit slips
 * in the direction of its constraint torque, a slipping one whose slip acceleration would reverse its
 * slip sticks.  The first consistent set (returns 0); after active_set_bound[n_open] iterations
 * without one, the least violating set met, returning GR_MODES_EXHAUSTED: update_modes passes it on
 * and its caller counts and reports it as the Python path warns (not expected: see System._active_set) */
@BOUND@
static int active_set_modes(double t, const double *x, const double *p, const double *u, int *mode,
                            const int *open_, int n_open)
{
    double fr[FR_SIZE], best_v = HUGE_VAL;
    int trial[GR_NM], best[GR_NM];
    for (int k = 0; k < GR_NM; ++k) trial[k] = mode[k];
    for (int a = 0; a < n_open; ++a) trial[open_[a]] = 0;
    for (int k = 0; k < GR_NM; ++k) best[k] = trial[k];
    for (int it = 0; it < active_set_bound[n_open]; ++it) {
        int worst = -1;
        double worst_v = 0.0, total = 0.0;
        friction(t, x, p, u, trial, fr);
        for (int a = 0; a < n_open; ++a) {
            const double v = element_violation(fr, trial, open_[a]);
            total += v;
            if (v > worst_v) { worst = open_[a]; worst_v = v; }
        }
        if (total < best_v) {
            best_v = total;
            for (int k = 0; k < GR_NM; ++k) best[k] = trial[k];
        }
        if (worst < 0) {
            for (int k = 0; k < GR_NM; ++k) mode[k] = trial[k];
            return 0;
        }
        trial[worst] = trial[worst] == 0 ? (FR_F(worst) > 0 ? 1 : -1) : 0;
    }
    for (int k = 0; k < GR_NM; ++k) mode[k] = best[k];
    return GR_MODES_EXHAUSTED;
}
"""

_DISPATCH = """
        if (friction_runtime[open_[0]]) {          /* a run-time group: the active-set iteration */
            exhausted |= active_set_modes(t, x, p, u, mode, open_, n_open);
            continue;
        }"""

#: the function a model with a run-time group defines besides the contract: init_modes with its
#: GR_MODES_EXHAUSTED (CompiledModel.init_modes_status; the FMU wrapper's FMU_INIT_STATUS)
INIT_MODES_STATUS = "gr_model_init_modes"
INIT_MODES_STATUS_DEF = f"\nint {INIT_MODES_STATUS}(double t, const double *x, const double *p, const double *u, int *mode)\n{{\n"

#: with a run-time group, choose_modes returns the GR_MODES_EXHAUSTED of its active-set iterations and
#: update_modes passes it on (the mode logic without one stays as it is: its C does not change)
_RUNTIME_STATUS = [
    ("static void choose_modes(double t, const double *x, const double *p, const double *u, int *mode,\n"
     "                         const int *is_open)",
     "static int choose_modes(double t, const double *x, const double *p, const double *u, int *mode,\n"
     "                        const int *is_open)"),
    ("    int trial[GR_NM], best[GR_NM], open_[GR_NM];\n    for (int g = 0;",
     "    int trial[GR_NM], best[GR_NM], open_[GR_NM], exhausted = 0;\n    for (int g = 0;"),
    ("        for (int k = 0; k < GR_NM; ++k) mode[k] = best[k];\n    }\n}",
     "        for (int k = 0; k < GR_NM; ++k) mode[k] = best[k];\n    }\n    return exhausted;\n}"),
    ("\nstatic void init_modes(double t, const double *x, const double *p, const double *u, int *mode)\n{\n",
     "\n/* init_modes with its GR_MODES_EXHAUSTED, for the callers that report it (solver/compiled_methods.py,\n"
     " * the FMU wrapper: FMU_INIT_STATUS) */" + INIT_MODES_STATUS_DEF),
    ("    choose_modes(t, x, p, u, mode, is_open);\n}",
     "    return choose_modes(t, x, p, u, mode, is_open);\n}\n\n"
     "static void init_modes(double t, const double *x, const double *p, const double *u, int *mode)\n{\n"
     f"    (void){INIT_MODES_STATUS}(t, x, p, u, mode);\n}}"),
    ("    int is_open[GR_NM], nw[GR_NM], changed = 0, new_stick = 0;",
     "    int is_open[GR_NM], nw[GR_NM], changed = 0, new_stick = 0, exhausted;"),
    ("    choose_modes(t, x, p, u, nw, is_open);\n    for",
     "    exhausted = choose_modes(t, x, p, u, nw, is_open);\n    for"),
    ("    return changed;\n}", "    return (changed ? GR_MODES_CHANGED : 0) | exhausted;\n}"),
]


def _edited(text: str, edits) -> str:
    """text with each (old, new) of edits replaced; every old occurs exactly once."""
    for old, new in edits:
        if text.count(old) != 1:
            raise AssertionError(f"codegen template: {old!r} occurs {text.count(old)} times, not once")
        text = text.replace(old, new)
    return text


def _active_set_bound_table(system) -> str:
    """System.active_set_bound for every number of open elements of the largest run-time group, as
    the table active_set_modes reads: the Python path and the C stop after the same iterations."""
    from . import system as system_module
    n = max(len(g.members) for g in system.friction_groups)
    bounds = [int(system_module.active_set_bound(k)) for k in range(n + 1)]
    if any(b < 1 for b in bounds):
        raise ValueError(f"active_set_bound must be >= 1, got {bounds}")
    return ("/* active_set_bound(n_open) of system/system.py, n_open = 0 .. GR_FG_MAX */\n"
            f"static const int active_set_bound[GR_FG_MAX + 1] = {{{', '.join(map(str, bounds))}}};")


#: Gaussian elimination with partial pivoting: the stick jump and the run-time friction solve
_LU = r"""
/* a[n*n] row-major := its LU factors, partial pivoting (rows exchanged as recorded in piv) */
static void lu_factor(int n, double *a, int *piv)
{
    for (int c = 0; c < n; ++c) {
        int m = c;
        for (int r = c + 1; r < n; ++r) if (fabs(a[r * n + c]) > fabs(a[m * n + c])) m = r;
        piv[c] = m;
        if (m != c)
            for (int j = 0; j < n; ++j) { const double s = a[c * n + j]; a[c * n + j] = a[m * n + j]; a[m * n + j] = s; }
        for (int r = c + 1; r < n; ++r) {
            a[r * n + c] /= a[c * n + c];
            for (int j = c + 1; j < n; ++j) a[r * n + j] -= a[r * n + c] * a[c * n + j];
        }
    }
}

/* b := A^-1 b with the factors of lu_factor */
static void lu_solve(int n, const double *a, const int *piv, double *b)
{
    for (int c = 0; c < n; ++c) {
        if (piv[c] != c) { const double s = b[c]; b[c] = b[piv[c]]; b[piv[c]] = s; }
        for (int r = c + 1; r < n; ++r) b[r] -= a[r * n + c] * b[c];
    }
    for (int c = n - 1; c >= 0; --c) {
        for (int j = c + 1; j < n; ++j) b[c] -= a[c * n + j] * b[j];
        b[c] /= a[c * n + c];
    }
}
"""

_RUNTIME_SOLVE = r"""
/* run-time friction groups (System._runtime_forces): friction_data gives per run-time torque its c0,
 * then each group's A (row-major), then per torque its sliding magnitude; friction_data_dx the
 * derivatives of c0 and sliding by x (GR_NX each).  Per group: its size, its first torque in F and
 * the offset of its A in friction_data's output; per torque its friction element. */
#define FD_C0(i)        fd[i]
#define FD_SLIDE(i)     fd[FD_SIZE - GR_NF + (i)]
#define FDX_C0(i, j)    fdx[(i) * GR_NX + (j)]
#define FDX_SLIDE(i, j) fdx[(GR_NF + (i)) * GR_NX + (j)]

/* the run-time torques F[GR_NF] under the modes: slipping F_j = m_j sliding_j, stuck
 * A_SS F_S = -(c0_S + A_SN F_N); with dF (GR_NF x GR_NX, row-major, or null) dF/dx by implicit
 * differentiation, A constant (fdx: room for friction_data_dx, 2 GR_NF GR_NX; null when dF is) */
static void friction_forces(double t, const double *x, const double *p, const double *u, const int *mode,
                            double *F, double *dF, double *fdx)
{
    double fd[FD_SIZE], a[GR_FG_MAX * GR_FG_MAX], b[GR_FG_MAX];
    int S[GR_FG_MAX], N[GR_FG_MAX], piv[GR_FG_MAX];
    friction_data(t, x, p, u, mode, fd);
    if (dF) friction_data_dx(t, x, p, u, mode, fdx);
    for (int g = 0; g < GR_NFG; ++g) {
        const int n = fg_size[g], st = fg_start[g];
        const double *A = fd + fg_aoff[g];
        int nS = 0, nN = 0;
        for (int i = 0; i < n; ++i) {
            if (mode[fg_elem[st + i]] == 0) S[nS++] = i;
            else N[nN++] = i;
        }
        for (int i = 0; i < nN; ++i) {
            const int r = st + N[i];
            const double m = mode[fg_elem[r]];
            F[r] = m * FD_SLIDE(r);
            if (dF) for (int j = 0; j < GR_NX; ++j) dF[r * GR_NX + j] = m * FDX_SLIDE(r, j);
        }
        if (nS == 0) continue;
        for (int i = 0; i < nS; ++i) {
            double acc = 0.0;
            for (int j = 0; j < nN; ++j) acc += A[S[i] * n + N[j]] * F[st + N[j]];
            b[i] = -(FD_C0(st + S[i]) + acc);
            for (int j = 0; j < nS; ++j) a[i * nS + j] = A[S[i] * n + S[j]];
        }
        lu_factor(nS, a, piv);
        lu_solve(nS, a, piv, b);
        for (int i = 0; i < nS; ++i) F[st + S[i]] = b[i];
        if (!dF) continue;
        for (int c = 0; c < GR_NX; ++c) {
            for (int i = 0; i < nS; ++i) {
                double acc = 0.0;
                for (int j = 0; j < nN; ++j) acc += A[S[i] * n + N[j]] * dF[(st + N[j]) * GR_NX + c];
                b[i] = -(FDX_C0(st + S[i], c) + acc);
            }
            lu_solve(nS, a, piv, b);
            for (int i = 0; i < nS; ++i) dF[(st + S[i]) * GR_NX + c] = b[i];
        }
    }
}
"""


def _with_forces(system, name: str, body: str) -> str:
    """C function ``name`` of the model contract with the statements ``body`` (see _body): without
    run-time friction groups one plain function; with them ``name``_F, a function of the torques F
    too, and ``name`` computing F first (friction_forces)."""
    if not system.runtime_F:
        # (void)x: a Jacobian constant in the states (a linear law, a rigid train) reads no x
        return f"static void {name}{_SIG}\n{{\n    (void)t; (void)x; (void)p; (void)u; (void)mode;\n{body}\n}}"
    return (f"static void {name}_F{_SIG_F}\n{{\n    (void)t; (void)x; (void)p; (void)u; (void)mode; (void)F;\n"
            f"{body}\n}}\n\n"
            f"static void {name}{_SIG}\n{{\n    double F[GR_NF];\n"
            f"    friction_forces(t, x, p, u, mode, F, (double *)0, (double *)0);\n"
            f"    {name}_F(t, x, p, u, mode, F, out);\n}}")


def _runtime_parts(system) -> list[str]:
    """The sizes, tables and functions of the run-time solve (empty without run-time groups)."""
    groups = system.friction_groups
    if not groups:
        return []
    sizes = [len(g.members) for g in groups]
    starts = [sum(sizes[:i]) for i in range(len(sizes))]
    nf = sum(sizes)
    aoffs = [nf + sum(n * n for n in sizes[:i]) for i in range(len(sizes))]
    elems = [int(k) for g in groups for k in g.members]
    if [system.frictions[k].F for k in elems] != list(system.runtime_F):
        raise ValueError(f"{comment_text(system.name)}: the run-time friction torques are not its groups' members")
    fd = system.runtime_friction_exprs()
    head = "    (void)t; (void)x; (void)p; (void)u; (void)mode;\n"
    return [
        f"#define GR_NF {nf}", f"#define GR_NFG {len(groups)}", f"#define GR_FG_MAX {max(sizes)}",
        f"#define FD_SIZE {len(fd)}",
        f"static const int fg_size[GR_NFG] = {{{', '.join(map(str, sizes))}}};",
        f"static const int fg_start[GR_NFG] = {{{', '.join(map(str, starts))}}};",
        f"static const int fg_aoff[GR_NFG] = {{{', '.join(map(str, aoffs))}}};",
        f"static const int fg_elem[GR_NF] = {{{', '.join(map(str, elems))}}};",
        f"static void friction_data{_SIG}\n{{\n{head}{_body(system, fd)}\n}}",
        f"static void friction_data_dx{_SIG}\n{{\n{head}{_body(system, system.runtime_friction_dx_exprs())}\n}}",
        _RUNTIME_SOLVE,
    ]


def _jacobian(system) -> str:
    """jac: d rhs/dx, modes fixed; with run-time groups the partial one plus d rhs/dF dF/dx."""
    if not system.runtime_F:
        return _with_forces(system, "jac", _body(system, list(system.jacobian_exprs)))
    head = "    (void)t; (void)x; (void)p; (void)u; (void)mode; (void)F;\n"
    return "\n\n".join([
        f"static void jac_x{_SIG_F}\n{{\n{head}{_body(system, list(system.jacobian_exprs))}\n}}",
        f"static void jac_F{_SIG_F}\n{{\n{head}{_body(system, system.jacobian_F_exprs)}\n}}",
        f"static void jac{_SIG}\n{{\n"
        "    double F[GR_NF], dF[GR_NF * GR_NX], JF[GR_NX * GR_NF], fdx[2 * GR_NF * GR_NX];\n"
        "    friction_forces(t, x, p, u, mode, F, dF, fdx);\n"
        "    jac_x(t, x, p, u, mode, F, out);\n"
        "    jac_F(t, x, p, u, mode, F, JF);\n"
        "    for (int i = 0; i < GR_NX; ++i)\n"
        "        for (int j = 0; j < GR_NX; ++j) {\n"
        "            double acc = 0.0;\n"
        "            for (int k = 0; k < GR_NF; ++k) acc += JF[i * GR_NF + k] * dF[k * GR_NX + j];\n"
        "            out[i * GR_NX + j] += acc;\n"
        "        }\n}"])


#: atan, with a short path for |z| > 2^13 (a smoothed sign xi = 2/pi atan(sigma w) at any speed away
#: from 0: a bearing drag's sigma w is ~1e7): pi/2 - atan(1/|z|), the series of atan(u) to u^5 (the
#: next term, u^7/7 < 1e-28, is far below an ulp), pi/2 in two parts as fdlibm does.  Correctly
#: rounded but in about 2 of 1e6 arguments (half an ulp at most, tests/test_codegen_branches.py);
#: 3.5 ns against glibc's 12 ns on this machine, two such calls in every paper_idle rhs.
_GR_ATAN = """static inline double gr_atan(double z)
{
    const double a = fabs(z);
    if (a > 8192.0) {
        const double u = 1.0 / a, u2 = u * u;
        return copysign(1.57079632679489655800e+00
                        - (u * (1.0 - u2 * (1.0 / 3.0 - u2 * 0.2)) - 6.12323399573676603587e-17), z);
    }
    return atan(z);
}"""


def _rebase_rows(system) -> list[str]:
    """The C initializers of the model's rebase table (gr_model.h; assembler._rebase_table)."""
    out = []
    for name, state, coef, mode in system.info.get("rebase", ()):
        k = system.input_names.index(name)
        if not (0 <= int(state) < system.nx and -1 <= int(mode) < system.nm and math.isfinite(float(coef))):
            raise ValueError(f"{comment_text(system.name)}: rebase row for input {k} does not fit the model")
        out.append(f"{{{k}, {int(state)}, {int(mode)}, {float(coef)!r}}}")
    return out


def generate_c(system) -> str:
    from .system import STICK_SPEED
    nx, npar, nu, ny, ng, nm = system.nx, system.np_, system.nu, system.ny, system.ng, system.nm
    content_hash = str(system.content_hash)
    if not _HASH.fullmatch(content_hash):
        raise ValueError(f"content hash {comment_text(content_hash)!r} is not a hash")
    if not all(math.isfinite(a) and a > 0 for a in map(float, system.atol)):
        raise ValueError(f"{comment_text(system.name)}: absolute tolerances must be positive and finite")
    parts = [
        f"/* generated by gearrattle from system {comment_text(system.name)} -- do not edit",
        f" * content hash {content_hash} */",
        "#include <math.h>",
        '#include "gr_model.h"',
        "",
        f"#define GR_NX {nx}", f"#define GR_NP {npar}", f"#define GR_NU {nu}", f"#define GR_NY {ny}",
        f"#define GR_NG {ng}", f"#define GR_NM {nm}", f"#define GR_NDOF {int(system.n_dof)}",
        f"#define GR_STICK_SPEED {STICK_SPEED!r}",
        "",
        "static inline double gr_wrap(double x, double P) { return x - P * floor(x / P); }",
        _GR_ATAN,
        "",
        *_series_tables([system.rhs_exprs, system.jacobian_exprs, system.output_exprs, system.event_exprs,
                         system._start_exprs, list(system.balance.values()),
                         system.friction_exprs() if system.nm else []]),
        "/* states: " + ", ".join(f"x[{i}] {comment_text(n)}" for i, n in enumerate(system.state_names)) + " */",
        "/* parameters: " + ", ".join(f"p[{i}] {comment_text(n)}" for i, n in enumerate(system.param_names)) + " */",
        "",
        *([_LU, ""] if nm else []),
        *(piece for part in _runtime_parts(system) for piece in (part, "")),
        _with_forces(system, "rhs", _body(system, system.rhs_exprs)),
        "",
        _jacobian(system),
        "",
        _with_forces(system, "outputs", _body(system, system.output_exprs)),
        "",
        _with_forces(system, "events", _body(system, system.event_exprs) if ng else "    (void)x; (void)out;"),
        "",
        "/* for the warm start (ctypes, system/numeric.py): the position starts in terms of the parameters",
        " * (System.start_state) and the flange speed of each source balancing the losses (resolve_parameters) */",
        f"void gr_model_start_state{_SIG}\n{{\n    (void)t; (void)x; (void)p; (void)u; (void)mode;\n"
        f"{_body(system, system._start_exprs)}\n}}",
        "",
        f"void gr_model_balance_speed{_SIG}\n{{\n    (void)t; (void)x; (void)p; (void)u; (void)mode;\n"
        f"{_body(system, list(system.balance.values()))}\n}}",
        "",
    ]
    if nm:
        n = int(system.n_dof)
        for f in system.frictions:      # the mode logic's buffers are sized by GR_NDOF
            if not (n <= f.vel_index < 2 * n and len(f.impulse) == n):
                raise ValueError(f"{comment_text(system.name)}: friction {comment_text(f.name)} does not fit "
                                 f"{n} degrees of freedom")
        vel_idx = ", ".join(str(int(f.vel_index)) for f in system.frictions)
        groups = ", ".join(str(int(f.group)) for f in system.frictions)
        parts.append(f"static const int friction_vel[GR_NM] = {{{vel_idx}}};")
        parts.append(f"static const int friction_group[GR_NM] = {{{groups}}};")
        runtime = {int(k) for g in system.friction_groups for k in g.members}
        parts.append(_with_forces(system, "friction", _body(system, system.friction_exprs())))
        if runtime:
            flags = ", ".join("1" if k in runtime else "0" for k in range(nm))
            parts.append(f"static const int friction_runtime[GR_NM] = {{{flags}}};")
        logic = (_MODE_LOGIC.replace("@ACTIVE_SET@", _ACTIVE_SET if runtime else "")
                 .replace("@DISPATCH@", _DISPATCH if runtime else "")
                 .replace("@RUNTIME_NOTE@", "; a run-time group by its active-set iteration" if runtime else ""))
        if runtime:
            logic = _edited(logic, _RUNTIME_STATUS).replace("@BOUND@", _active_set_bound_table(system))
        parts.append(logic)
    else:
        parts.append("static void init_modes(double t, const double *x, const double *p, const double *u, int *mode)\n"
                     "{ (void)t; (void)x; (void)p; (void)u; (void)mode; }\n"
                     "static int update_modes(double t, double *x, const double *p, const double *u, int *mode)\n"
                     "{ (void)t; (void)x; (void)p; (void)u; (void)mode; return 0; }")
    atol = ", ".join(repr(float(a)) for a in system.atol)
    rebase = _rebase_rows(system)
    parts += [
        f"static const double atol_[GR_NX] = {{{atol}}};",
        *([f"static const gr_rebase rebase_[{len(rebase)}] = {{{', '.join(rebase)}}};"] if rebase else []),
        "",
        "const gr_model GR_MODEL = {",
        "    GR_NX, GR_NP, GR_NU, GR_NY, GR_NG, GR_NM,",
        "    rhs, jac, outputs, events, update_modes, init_modes, atol_,",
        f'    "{content_hash}",',
        f"    {len(rebase)}, {'rebase_' if rebase else '0'}",
        "};",
        "",
    ]
    return "\n".join(parts)
