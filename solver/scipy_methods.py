"""The numeric path: scipy's integrators on the Python (lambdified) right-hand side.

No C compiler needed. Event indicators are located on the dense output (brentq) and the method
restarts there (contacts, clutch stages, stick/slip switches), like the compiled methods. Outputs at
the sample instants are evaluated at states from the dense output; the compiled methods step onto
every sample instead, which is why they are the default.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .base import Method, RawSolution, register


class _NonFiniteOutput(Exception):
    """An output sample is not finite: the run fails there (status 2), no NaN row is kept."""

    def __init__(self, index: int, t: float):
        super().__init__(index, t)
        self.index, self.t = index, t


class _ScipyMethod(Method):
    scipy_name = ""

    def run(self, system, t_out, x0, p, u, *, rtol, atol, max_steps, max_wall):
        from scipy import integrate, optimize   # here: the compiled path starts without scipy
        cls = getattr(integrate, self.scipy_name)
        n_out, nx = len(t_out), system.nx
        X = np.full((n_out, nx), np.nan)
        Y = np.full((n_out, system.ny), np.nan)
        M = np.zeros((n_out, system.nm), dtype=np.int32)
        mode = system.init_modes(t_out[0], x0, p, u)
        stats = dict(steps=0, rejected=0, n_rhs=0, n_jac=0, n_lu=0, events=0, mode_switches=0)
        t, x = float(t_out[0]), np.array(x0, dtype=float)
        k = 0
        wall0 = time.perf_counter()
        status, msg, worst, t_fail = 0, "", -1, math.nan
        kwargs = dict(rtol=rtol, atol=atol)
        if self.scipy_name in ("Radau", "BDF", "LSODA"):
            kwargs["jac"] = lambda tt, xx: system.jac(tt, xx, p, u, mode)

        def f(tt, xx):
            return system.rhs(tt, xx, p, u, mode)

        def sample(tt, xx):
            nonlocal k
            X[k] = xx
            Y[k] = system.outputs_at(tt, xx, p, u, mode)
            M[k] = mode
            bad = np.flatnonzero(~np.isfinite(Y[k]))
            if bad.size:
                raise _NonFiniteOutput(int(bad[0]), float(tt))
            k += 1

        t_end = float(t_out[-1])
        worst_output = -1
        try:
            while k < n_out and t_out[k] <= t + 1e-15:
                sample(t_out[k], x)
            while k < n_out:
                solver = cls(f, t, x, t_end, **kwargs)
                g_prev = system.events_at(t, x, p, u, mode)
                t_restart = t
                restart = False
                while not restart and k < n_out:
                    res = solver.step()
                    stats["steps"] += 1
                    if res is not None or solver.status == "failed":
                        status, msg, t_fail = 1, f"scipy {self.scipy_name}: {res}", solver.t
                        # the state furthest beyond its tolerance scale is the one that ran away
                        worst = int(np.argmax(np.abs(solver.y) / np.broadcast_to(atol, solver.y.shape)))
                        break
                    y_new = solver.y
                    if not np.all(np.isfinite(y_new)):
                        status, msg, t_fail = 2, "non-finite state", solver.t
                        worst = int(np.argmax(~np.isfinite(y_new)))
                        break
                    dense = solver.dense_output()
                    g_new = system.events_at(solver.t, y_new, p, u, mode)
                    crossed = np.nonzero((g_prev * g_new < 0))[0]
                    t_stop = solver.t
                    if len(crossed):
                        roots = []
                        for i in crossed:
                            gi = lambda tt, i=i: system.events_at(tt, dense(tt), p, u, mode)[i]
                            ga, gb = gi(solver.t_old), gi(solver.t)
                            if ga * gb > 0:          # the interpolant misses the sign change: take the step end
                                roots.append(solver.t)
                                continue
                            r = optimize.brentq(gi, solver.t_old, solver.t, xtol=1e-14, rtol=1e-14)
                            # restart on the far side of the crossing, where the sign has changed
                            while gi(r) * ga > 0 and r < solver.t:
                                r = min(solver.t, r + 1e-14 * max(1.0, abs(r)))
                            roots.append(r)
                        roots = [r for r in roots if r > t_restart + 1e-13 * max(1.0, abs(t_restart))]
                        if roots:
                            t_stop = min(roots)
                            restart = True
                    while k < n_out and t_out[k] <= t_stop:
                        sample(t_out[k], dense(t_out[k]))
                    t, x = t_stop, (dense(t_stop) if restart else y_new)
                    g_prev = g_new
                    if restart:
                        stats["events"] += 1
                        changed, x, new_mode = system.update_modes(t, x, p, u, mode)
                        if changed:
                            stats["mode_switches"] += 1
                            mode[:] = new_mode
                    if solver.status == "finished":
                        break
                    if max_steps and stats["steps"] >= max_steps:
                        status, msg, t_fail = 3, f"step budget of {max_steps} steps exceeded", solver.t
                        break
                    if max_wall and time.perf_counter() - wall0 > max_wall:
                        status, msg, t_fail = 4, f"wall-time budget of {max_wall} s exceeded", solver.t
                        break
                stats["n_rhs"] += solver.nfev
                stats["n_jac"] += getattr(solver, "njev", 0)
                stats["n_lu"] += getattr(solver, "nlu", 0)
                if status or (solver.status == "finished" and not restart):   # an event in the last step restarts
                    break
        except _NonFiniteOutput as e:
            status, msg, t_fail, worst_output = 2, f"non-finite output {e.index}", e.t, e.index
        except (OverflowError, ZeroDivisionError, ValueError) as e:   # math range/domain in the Python path
            status, msg, t_fail = 2, f"non-finite values ({e})", t
            worst = int(np.argmax(np.abs(x)))
        stats["wall"] = time.perf_counter() - wall0
        return RawSolution(t_out[:k], X[:k], Y[:k], M[:k], stats, status, msg, t_fail, worst, worst_output)


for _name in ("Radau", "BDF", "LSODA", "RK45", "DOP853"):
    register(type(f"Scipy{_name}", (_ScipyMethod,), {"name": f"scipy-{_name}", "scipy_name": _name,
                                                     "description": f"scipy.integrate.{_name} on the Python rhs"}))
