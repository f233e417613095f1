"""Start values declared on the bodies (Inertia.phi_start, w_start: Modelica's phi(start=...),
w(start=...)) turned into the start of the states that carry them (assembler step 4)."""
from __future__ import annotations

import sympy as sp


def declared_starts(sel, Phi, W, pos, vel, start_exprs: list, starts: list, known: dict) -> None:
    """In place: the angle and speed state of each body that declares a start (a root's deviation
    from w0*t and w0, or the relative angle and speed of the tree edge to its parent) solve
    Phi_body = phi_start and W_body = w_start.  A body without a declared start keeps its default
    (it turns rigidly with its parent).  ``Phi``, ``W``: body index -> expressions in the ``pos``,
    ``vel`` symbols; ``start_exprs``: the angle starts (expressions), ``starts``: the numbers
    (angles, then speeds); ``known``: numbers for the parameters, w0 and t (= 0)."""
    n = len(pos)
    own = {r.index: i for i, r in enumerate(sel.roots)}
    own.update({child.index: len(sel.roots) + k for k, (_, _, child) in enumerate(sel.tree_edges)})
    for exprs, symbols, declared_of, offset in ((Phi, pos, "start_angle", 0), (W, vel, "start_speed", n)):
        declared = {b.index: v / f for b in sel.order for c, f in b.inertias
                    if (v := getattr(c, declared_of)()) is not None}
        if not declared:
            continue
        values = dict(known)
        for b in sel.order:
            if b.index not in own:                  # imposed motion
                continue
            i = own[b.index]
            if b.index in declared:                 # linear in the body's own state
                e = sp.sympify(exprs[b.index]).subs(values)
                slope, at_zero = float(sp.diff(e, symbols[i])), float(e.subs(symbols[i], 0))
                starts[offset + i] = (declared[b.index] - at_zero) / slope
                if offset == 0:
                    start_exprs[i] = sp.Float(starts[i])
            values[symbols[i]] = starts[offset + i]
