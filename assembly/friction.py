"""Stick/slip friction elements, coupled through the driveline (assembler step 4).

Every friction element j adds an unknown torque F_j to its law, on a tree edge whose relative
speed state is v_j.  The relative accelerations of the friction edges are linear in the F's,
``qdd = c0 + A F``, with ``A`` made of inertias and ratios only.  By mode m_j: slipping (+1/-1)
``F_j = m_j * sliding_j``; stuck (0) the torques ``F_S`` of the stuck set S solve
``A_SS F_S = -(c0_S + A_SN F_N)``, so every stuck slip acceleration is exactly zero.

Elements linked by a nonzero entry of A form a *group* (a chain of clutches between inertias is
one group; elements separated by a spring are not).  F_j depends only on the modes of its group:
a Piecewise over the stuck subsets of the group that contain j, closed form per subset (precomputed
here, so the rhs, its Jacobian and the events stay plain expressions).  Which modes are consistent
at an event is decided at run time by the mode logic (System.update_modes and its C twin in
system/codegen.py), by enumeration over the group's free elements.

A group of ``RUNTIME_GROUP`` or more elements (the closed form costs 2**n - 1 symbolic solves, minutes
at 5) is solved at run time instead: its elements keep their torque symbols F_j in every equation, and
the group's c0 (state-dependent) and A (inertias and ratios) are handed to the System as a
:class:`FrictionGroup`; System and the generated C solve ``A_SS F_S = -(c0_S + A_SN m_N sliding_N)``
before each evaluation (a dense solve with partial pivoting), and their mode logic finds the stuck
set by an active-set iteration instead of enumerating 3**n combinations (System._active_set).
"""
from __future__ import annotations

from itertools import combinations

import sympy as sp

from ..system.cache import announce
from ..system.system import FrictionElement, FrictionGroup
from .model import ModelError

#: coupled groups of at least this many elements have their stuck torques solved at run time (and
#: their modes found by an active-set iteration); smaller ones keep the closed form per stuck set
RUNTIME_GROUP = 4
#: largest group of coupled stick/slip elements (the run-time solve is dense: n**2 per evaluation)
MAX_COUPLED = 64
#: closed-form groups at least this large take long to assemble (k = 4: ~11 s, 5: ~80 s, 6: ~8 min):
#: announced (reached only with a raised ``runtime_from``)
SLOW_GROUP = 4


def coupling_groups(A: sp.Matrix) -> list[int]:
    """Group index of every element: elements linked (directly or through others) by A_ij != 0."""
    k = A.shape[0]
    group = list(range(k))

    def root(i):
        while group[i] != i:
            i = group[i]
        return i
    for i in range(k):
        for j in range(k):
            if i != j and sp.simplify(A[i, j]) != 0:
                group[root(i)] = root(j)
    roots = [root(i) for i in range(k)]
    first = {r: n for n, r in enumerate(dict.fromkeys(roots))}
    return [first[r] for r in roots]


def _stuck_torques(A, c0, slip, S, modes):
    """F_S for the stuck subset S (indices) given the slipping torques F_N = m_N * slip_N."""
    N = [j for j in range(len(c0)) if j not in S]
    b = sp.Matrix([-(c0[i] + sum((A[i, j] * modes[j] * slip[j] for j in N), sp.Integer(0))) for i in S])
    if len(S) == 1:                                    # the single element: -c0/c1 as before
        return [b[0] / A[S[0], S[0]]]
    return list(A.extract(list(S), list(S)).LUsolve(b))


def _own_mode_stuck(e, mode):
    return e.subs(mode, 0) if e.has(mode) else e


def resolve_frictions(model_name: str, frictions: list, dvel: list, vel: list, n_pos: int,
                      runtime_from: int = RUNTIME_GROUP, stuck_rows: list | None = None):
    """The friction torques by mode, substituted into the velocity derivatives ``dvel``.

    ``frictions``: [(component, F symbol, FrictionSpec, index of its relative speed in ``vel``)];
    groups of ``runtime_from`` or more coupled elements are solved at run time (their F symbols stay).
    ``stuck_rows``: the velocity derivatives the stuck torques are solved from, where they differ from
    ``dvel`` (a boundary joined to the body across a cut: assembler.py); stuck, dvel is 0 either way.
    Returns (FrictionElement list, mode symbols, new dvel, event indicators [(name, expr)],
    FrictionGroup list of the run-time groups)."""
    k = len(frictions)
    if k == 0:
        return [], [], dvel, [], []
    modes = [sp.Symbol(f"__mode_{j}", integer=True) for j in range(k)]
    Fs = [F for _, F, _, _ in frictions]
    idx = [i for *_, i in frictions]
    limits = [spec.limit for _, _, spec, _ in frictions]
    limits_neg = [spec.limit if spec.limit_neg is None else spec.limit_neg for _, _, spec, _ in frictions]
    slip = []
    for j, (_, _, spec, _) in enumerate(frictions):
        pos = spec.limit if spec.sliding is None else spec.sliding
        # one-sided magnitudes: the slipping torque by the slip direction (the mode), never by the
        # speed, which is 0 when a slip starts
        neg = pos if spec.sliding_neg is None and spec.limit_neg is None else (
            limits_neg[j] if spec.sliding_neg is None else spec.sliding_neg)
        slip.append(pos if neg is pos else sp.Piecewise((neg, modes[j] < 0), (pos, True)))
    zero = {F: 0 for F in Fs}
    # element j's row with its own mode stuck: an element whose dynamics depend on its mode (a lossy
    # gear's quadrant while rolling) is solved from its stuck case
    rows = [_own_mode_stuck((dvel if stuck_rows is None else stuck_rows)[i], modes[j]) for j, i in enumerate(idx)]
    A = sp.Matrix(k, k, lambda i, j: sp.diff(rows[i], Fs[j]))
    c0 = [e.subs(zero) for e in rows]
    group = coupling_groups(A)
    for g in set(group):
        members = [frictions[j][0].name for j in range(k) if group[j] == g]
        if len(members) > MAX_COUPLED:
            raise ModelError(f"{model_name}: {len(members)} stick/slip friction elements are dynamically coupled "
                             f"({', '.join(members)}); at most {MAX_COUPLED} are supported, use formulation='smooth' "
                             f"for some")
    stuck_branches = {j: [] for j in range(k)}       # j -> [(F_j when stuck, condition on the modes)]
    runtime_groups = []
    for g in sorted(set(group)):
        members = [j for j in range(k) if group[j] == g]
        if len(members) >= runtime_from:                # solved at run time: c0 and A as expressions
            runtime_groups.append(FrictionGroup(g, members, [c0[i] for i in members],
                                                [[A[i, j] for j in members] for i in members]))
            continue
        if len(members) >= SLOW_GROUP:                  # minutes at 5 and 6 elements: say what takes the time
            announce(f"solving the stuck torques of {len(members)} coupled friction elements "
                     f"({2 ** len(members) - 1} stuck sets; slow beyond {SLOW_GROUP - 1})")
        for size in range(1, len(members) + 1):
            for S in combinations(members, size):
                cond = sp.And(*[sp.Eq(modes[j], 0) for j in S],
                              *[sp.Ne(modes[j], 0) for j in members if j not in S])
                for j, Fj in zip(S, _stuck_torques(A, c0, slip, S, modes)):
                    stuck_branches[j].append((Fj, cond))
    # dvel/dF_j with j stuck: the momentum-conserving jump direction
    impulses = [[sp.diff(_own_mode_stuck(e, modes[j]), F) for e in dvel] for j, F in enumerate(Fs)]
    elems, events, subs = [], [], {}
    runtime = {j for fg in runtime_groups for j in fg.members}
    for j, (c, F, spec, i) in enumerate(frictions):
        branches = stuck_branches[j]
        if j in runtime:                                 # F stays: its value comes from the run-time solve
            Fstar = F_expr = F
        else:
            Fstar = branches[0][0] if len(branches) == 1 else sp.Piecewise(*branches, (0, True))
            F_expr = sp.Piecewise(*branches, (modes[j] * slip[j], True))
            subs[F] = F_expr
        stuck = sp.Eq(modes[j], 0)
        # a limit may depend on the element's own stuck torque (a lossy gear's, through its flange torque)
        lim_pos, lim_neg = (sp.sympify(e).subs(F, Fstar) if sp.sympify(e).has(F) else e
                            for e in (limits[j], limits_neg[j]))
        events += [(f"{c.name}.stick_pos", sp.Piecewise((lim_pos - Fstar, stuck), (vel[i], True))),
                   (f"{c.name}.stick_neg", sp.Piecewise((lim_neg + Fstar, stuck), (vel[i], True)))]
        # the bound |F| is held to: by the side the stuck torque is on, where the two sides differ
        limit = lim_pos if lim_neg is lim_pos else sp.Piecewise((lim_neg, Fstar < 0), (lim_pos, True))
        elems.append(FrictionElement(c.name, modes[j], F, Fstar, limit, n_pos + i, impulses[j], F_expr,
                                     group=group[j], sliding=slip[j], runtime=j in runtime))
    dvel = [e.subs(subs) for e in dvel]
    for j, i in enumerate(idx):
        dvel[i] = sp.Piecewise((0, sp.Eq(modes[j], 0)), (dvel[i], True))
    return elems, modes, dvel, events, runtime_groups
