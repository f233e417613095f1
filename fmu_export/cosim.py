"""A fixed-step co-simulation master for gearrattle FMUs, on fmpy's ``FMU2Slave`` API.

    from gearrattle.fmu_export.cosim import cosim
    res = cosim("Engine.fmu", "Gearbox.fmu", pairing, t_end=3.0, step=1e-4)
    res.gear_indices()                  # {'mesh1': ..., 'mesh2': ...} over [transient, t_end]
    res["gearbox.mesh1.s"], res.t, res.stats["wall"]
    res.to_npz("cosim.npz"); Result.load("cosim.npz")     # a gearrattle.results.Result

    gearrattle cosim models/paper_idle.toml --cut clutch --t-end 3 --step 1e-4 [--ensemble 8 --compare]
    gearrattle cosim --fmus Engine.fmu Gearbox.fmu --pairing pairing.json --t-end 3 --step 1e-4

The pairing is the table of :func:`gearrattle.fmu_export.cut.cut_model` (``Cut.pairing``, or the
JSON that ``gearrattle export-fmu --cut ... --pairing FILE`` writes): rows
``target.input := factor * source.output`` with, optionally, the source output that is the
time derivative of ``output``.

The master algorithm (``scheme="consistent"``, the default), at every communication point t_n:

1. Exchange: read the interface outputs, set the inputs, and repeat once per FMU, so that an
   output with direct feedthrough (the engine's clutch torque depends on the shaft angle and
   speed it receives) is evaluated with the inputs of t_n -- the interface values are consistent
   at t_n for any pairing without an algebraic loop (with one the values are those of the last
   sweep).
2. Input derivatives (``fmi2SetRealInputDerivatives``, order 1): if the pairing names the
   derivative (the speed for an angle, the acceleration for a speed, the torque's rate) its value
   at t_n; 0 for the rows of the linearized interface (held); otherwise the backward difference
   over the last communication step (linear extrapolation; 0 at t_0).  The FMUs therefore
   integrate their step with a ramp ``u(t) = u_n + du_n (t - t_n)``, not a staircase
   (``input_derivatives=False`` gives the staircase).
3. Step every FMU from t_n to t_n + H (Jacobi: independent of each other).
   When H is larger than the sample interval, the step is split into sub-steps of the sample
   interval with the same ramp (inputs are not exchanged inside H), only to record the outputs at
   the sample instants.
4. ``iterations=k`` (default 2): predictor-corrector with rollback.  The FMU states at t_n are
   saved (``fmi2GetFMUstate``; the gearrattle FMUs restore them bit for bit), the interface values
   at t_{n+1} are taken from the pass just done, the FMUs are reset to t_n and the step is redone
   with the *interpolating* ramps ``u_n -> u_{n+1}``; k times.  Only the last pass is recorded.
5. ``refine=m`` (default 1 = off): when the linearization's stiffness or damping handed over
   changes by more than ``refine_tol`` (relative, default 0.5) over the step's first pass -- a
   clutch stage change, where the stiffness jumps 5 -> 3.5e3 N*m/rad -- the step is redone as m
   steps of H/m (each with its own exchange and passes).  It touches ~2 % of the steps of the
   paper's driveline (~200 stage changes per second) and cuts the trajectory error over the first
   20 ms 2-6x (tests/test_fmu_system.py); the samples stay on the grid of H.

The linearized clutch interface (the pairing of :func:`~gearrattle.fmu_export.cut.cut_model`).
The clutch's second stage (k_c2 = 3.5e3 N*m/rad against the 1.4e-5 ... 6.5e-5 kg*m^2 pinion side:
7e3 ... 1.6e4 rad/s) acts across the FMU boundary.  Handed over as a torque alone it is seen once
per step: at 1e-4 s the starved H = 0 gear index is off by z = -3.5/-2.9 with one corrector
pass and doubled by the explicit scheme (2 passes bring it within 2 s.e.; with 1 pass it was
+13 s.e. at 5e-4 s).  So the engine part also outputs
the linearization of its torque at the cut (``input_shaft.stiffness``, ``.damping``: minus the
derivatives with respect to the shaft angle and speed; ``.tau_rate``: the slope with the shaft
frozen), and the gearbox's TorqueInput applies
``tau + stiffness (phi_ref - phi) + damping (w_ref - w)`` with phi_ref / w_ref its own angle and
speed at t_n: the gearbox's integrator resolves the stiff mode itself, the exchange carries
only what the linearization misses (stage changes within a step, the flywheel's acceleration).
Measured (benchmarks/bench_fmu_results.md, 8 runs, 3 s, window [2, 3] s): at 1e-4 s within
2 s.e. for starved / full H = 0 and starved H = (0.2, 1) with 2 corrector passes (the default;
1.3 s per simulated s) and with 1 pass (1.0 s); explicit (0.5 s) right for starved H = 0 only.
With 2 passes stable from 1e-3 s and converged from 5e-4 s down (4-run ensembles).  Masters without input
derivatives must not use the linearization (the torque's rate is part of it):
:func:`~gearrattle.fmu_export.cut.plain_pairing` drops it, as the SSP package does.

Hysteresis.  The derivatives hold the smoothed switches xi of the clutch law fixed (their slope,
~sigma, is valid only within 1/sigma = 1e-6 rad/s of a switch): the friction enters the interface
as a torque only.  With the engine keeping the clutch (``keep="a"``) the clutch is smoothed (a stuck
clutch there would make the flywheel follow the 7000x lighter pinion: fmu_export/cut.py); the gear
index agrees at 1e-4 s, but the clutch hardly sticks across the cut (|slip speed| < 1e-3 rad/s in
0.06 % of the samples vs 10-12 % monolithic).  With the gearbox keeping it (``keep="b"``, what the default ``keep="auto"``
picks here) the clutch keeps its stick/slip modes next to the flywheel's motion (angle, speed and
acceleration handed over), and the gearbox FMU re-evaluates the modes when the master sets its
inputs (a communication point is an event: fmi2_wrapper.c).  Measured (H = (0.2, 1) N*m, 1e-4 s,
8 + 8 runs of 3 s, window [2, 3] s; ``gearrattle cosim paper_idle --preset starved
--set clutch.H_1=0.2 --set clutch.H_2=1 --ensemble 8 --compare --json``): starved stuck 11.3 +- 0.4 %
vs 11.0 +- 0.5 % monolithic, G.I. mesh1 5.99 +- 0.12 vs 5.79 +- 0.11 (+1.2 s.e.), mesh2 10.54 +- 0.30
vs 10.15 +- 0.21 (+1.1 s.e.); full (``--preset full``) stuck 9.3 +- 0.4 % vs 8.9 +- 0.3 %, G.I. mesh1
3.17 +- 0.08 vs 3.35 +- 0.08 (-1.5 s.e.), mesh2 6.01 +- 0.18 vs 6.37 +- 0.23 (-1.2 s.e.).  ~5 s of wall
time per simulated s (both FMUs DOPRI5; the smoothed clutch of keep="a" needs RODAS4).

The engine keeping a stick/slip clutch (``keep="a"`` with ``stick="joined"``, fmu_export/cut.py;
docs/model_notes.md).  The pairing then has held rows (the stuck inertia ``<motion input>.inertia``
and its ``.a_ref``, from the engine to the gearbox's TorqueInput): they ramp in the corrector only
while the inertia is held at both ends (never across a lock-up or a breakaway).  The joined
boundary's inputs ramp consistently: the acceleration integrates to the speed ramp, the angle is
the integral of the speed ramp (``integral_pairs``, ``antiderivative_pairs``), and the relative
states across a slipping clutch take up the inputs' jumps at the communication points (the FMU's
rebase table): the flywheel keeps its own motion.  A step in which the clutch locks up, breaks
away or reverses (the engine's ``<motion input>.stuck_time`` quadrature and slip speed, watched
over each pass; ``info["friction"]["stuck_time"]``), or in which the gearbox's motion turns the
slip round, is redone in ``refine_stick`` sub-steps (default 32, two levels deep).  So is a step
that slips the same way at both ends while the gearbox's own body crossed the flywheel's speed
inside it (the gearbox integrates its slip against the flywheel, TorqueInput slip_monitor: the
integral of |slip| above the integral's magnitude; ``info["friction"]["across"]``): the short
lock-ups the engine would otherwise miss (at 1e-4 s, 87 of 121 stick phases of the monolithic
run last less than a step, 49 of them begin and end inside one).

``scheme="jacobi", input_derivatives=False, iterations=0`` is what fmpy's SSP runner does
(fmu_export/ssp.py): outputs read after each step are handed over at the next point as they are
(no re-evaluation), held constant over the step.  Signals are recorded at each communication
point after the inputs of that point are set (so recorded inputs are the values handed over).

The result is a :class:`~gearrattle.results.Result` (the type of every run: saved with ``to_npz`` /
``to_csv``, read back with ``Result.load``): recorded signals at every sample instant (default the
model's 1e-4 s), all outputs of every FMU, named ``"<fmu>.<variable>"`` (``res["<variable>"]`` works
when one FMU has it: ``info["parts"]``), with the FMUs' units; ``stats`` holds ``wall`` [s],
``n_steps`` and ``refined_steps``; ``info["cosim"]`` the settings (step, scheme, tolerance, passes);
``info["analysis"]`` / ``info["experiment"]["transient"]`` what ``gear_indices`` uses.  Each FMU runs
its own integrator (the FMU's CS method: RODAS4 in the engine with the smooth clutch, DOPRI5 in
the gearbox) at the tolerance given (default: the FMUs' default experiment, 1e-6).
"""
from __future__ import annotations

import ctypes
import math
import time

import numpy as np

from ..results.result import Result
from ..solver.solution import Layout
from .errors import CosimError, CosimUserError
from .pairing import load_pairing
from .slave import Batch, Slave

__all__ = ["cosim", "cosim_fmus", "CosimError", "CosimUserError", "cosim_info", "load_pairing", "stuck_fraction_of"]


#: most communication steps of one run (~3.6 h at the default 1e-4 s step): checked before anything
#: is recorded, so that a mistyped t_end is an error, not hours of work and an unbounded record
MAX_STEPS = 10**8


# ----------------------------------------------------------------------------------------------
# the master

def cosim(engine_fmu, gearbox_fmu, pairing, t_end: float, step: float, **kwargs) -> Result:
    """Co-simulate the two parts of a cut driveline (names "engine" and "gearbox" as in the
    pairing of :func:`~gearrattle.fmu_export.cut.cut_model`); see :func:`cosim_fmus`."""
    return cosim_fmus({"engine": engine_fmu, "gearbox": gearbox_fmu}, pairing, t_end, step, **kwargs)


def cosim_fmus(fmus: dict, pairing, t_end: float, step: float, *, sample_interval: float | None = 1e-4,
               start_values: dict | None = None, tolerance: float | None = None, input_derivatives: bool = True,
               scheme: str = "consistent", iterations: int = 2, record: dict | None = None,
               progress: bool = False, info: dict | None = None, max_wall: float = 0.0, refine: int = 1,
               refine_tol: float = 0.5, refine_stick: int = 32) -> Result:
    """Fixed-step co-simulation of FMUs ``{name: path}`` coupled by ``pairing`` (module docstring).

    step : communication step H [s]; sample_interval : recording interval (a multiple of H or H
        a multiple of it; None: every communication point); start_values : {fmu: {variable:
        value}} set before initialization (states, parameters, inputs); tolerance : relative
        tolerance of every FMU's integrator (default: each FMU's default experiment);
        input_derivatives : hand over ramps (True) or a staircase (in the predictor pass);
        scheme : "consistent" or "jacobi" (fmpy's SSP semantics); iterations : corrector passes per
        step (0 = explicit; needs canGetAndSetFMUstate); record : {fmu: [variables]} (default all
        outputs; any Real variable may be named); max_wall : wall-time budget [s] (0 = none),
        checked at every communication point: CosimError when exceeded; progress : report the
        steps on stderr (:class:`~gearrattle.runs.progress.Progress`); info : analysis metadata
        (``transient``, ``reference``, ``meshes``: :func:`cosim_info`) for the result's gear_indices.
    """
    pairing = load_pairing(pairing)
    t_end, step = float(t_end), float(step)
    n_steps, sub, every = _time_grid(t_end, step, sample_interval)
    _check_options(scheme, iterations, refine, refine_tol)
    if not isinstance(refine_stick, int) or refine_stick < 1:
        raise CosimUserError(f"refine_stick = {refine_stick!r}: must be an integer >= 1")
    _check_names(fmus, pairing, start_values)

    slaves = {}
    try:
        for name, path in fmus.items():
            slaves[name] = Slave(name, path, tolerance=tolerance, start_values=(start_values or {}).get(name),
                                  t_end=t_end, record=(record or {}).get(name))
        return _run(slaves, pairing, n_steps, step, sub, every, input_derivatives, scheme, iterations, progress,
                    info or {}, float(max_wall or 0.0), refine, float(refine_tol), refine_stick)
    finally:
        for s in slaves.values():
            s.free()


def _time_grid(t_end: float, step: float, sample_interval) -> tuple[int, int, int]:
    """(communication steps, sub-steps per step, steps per sample) of a run; one line if they do not fit."""
    if not (math.isfinite(t_end) and t_end > 0):
        raise CosimUserError(f"t_end = {t_end!r}: must be a positive time")
    if not (math.isfinite(step) and 0 < step <= t_end):
        raise CosimUserError(f"step = {step!r}: must be in (0, t_end]")
    if t_end / step > MAX_STEPS:
        raise CosimUserError(f"t_end / step = {t_end:g} s / {step:g} s: more than {MAX_STEPS:.0e} communication steps")
    n_steps = int(round(t_end / step))
    if not math.isclose(n_steps * step, t_end, rel_tol=1e-9):
        raise CosimUserError(f"t_end = {t_end:g} s is not a multiple of the communication step {step:g} s")
    sub, every = 1, 1
    if sample_interval is not None:
        si = float(sample_interval)
        if step > si * (1 + 1e-9):
            sub = int(round(step / si))
            if not math.isclose(sub * si, step, rel_tol=1e-9):
                raise CosimUserError(f"step {step:g} s is not a multiple of the sample interval {si:g} s")
        else:
            every = int(round(si / step))
            if not math.isclose(every * step, si, rel_tol=1e-9):
                raise CosimUserError(f"the sample interval {si:g} s is not a multiple of the step {step:g} s")
    return n_steps, sub, every


def _check_options(scheme, iterations, refine, refine_tol) -> None:
    if scheme not in ("consistent", "jacobi"):
        raise CosimUserError(f"scheme {scheme!r}: must be 'consistent' or 'jacobi'")
    if not isinstance(iterations, int) or iterations < 0:
        raise CosimUserError(f"iterations = {iterations!r}: must be an integer >= 0")
    if not isinstance(refine, int) or refine < 1:
        raise CosimUserError(f"refine = {refine!r}: must be an integer >= 1")
    if not (math.isfinite(refine_tol) and refine_tol > 0):
        raise CosimUserError(f"refine_tol = {refine_tol!r}: must be a positive number")


def _check_names(fmus: dict, pairing, start_values) -> None:
    """Every FMU the pairing and the start values name is one of ``fmus``."""
    for c in pairing:
        for n in (c.source, c.target):
            if n not in fmus:
                raise CosimUserError(f"pairing: {c}: no FMU named {n!r} (FMUs: {', '.join(fmus)})")
    for n in (start_values or {}):
        if n not in fmus:
            raise CosimUserError(f"start_values: no FMU named {n!r}")


def _run(slaves, pairing, n_steps, H, sub, every, input_derivatives, scheme, iterations, progress, info,
         max_wall=0.0, refine=1, refine_tol=0.5, refine_stick=32) -> Result:
    friction = (info or {}).get("friction") or {}
    monitor = ((friction["part"], friction["stuck_time"], friction["slip_speed"], friction.get("across"))
               if friction.get("stuck_time") else None)
    master = _Master(slaves, pairing, H=H, sub=sub, every=every, input_derivatives=input_derivatives,
                     scheme=scheme, iterations=iterations, refine=refine, refine_tol=refine_tol,
                     refine_stick=refine_stick, monitor=monitor)
    wall = master.run(n_steps, progress, max_wall)
    settings = {"step": H, "scheme": scheme, "tolerance": {n: s.tolerance for n, s in slaves.items()},
                "input_derivatives": input_derivatives, "iterations": iterations,
                "refine": master.refine if master.can_refine else 1,
                "refine_stick": master.refine_stick if master.can_refine else 1}
    run_stats = {"wall": wall, "n_steps": n_steps, "refined_steps": master.refined}
    return _result(slaves, master.rec_t, master.rec, info, settings, run_stats)


class _Master:
    """One run of the master algorithm (module docstring) over initialized FMUs: the interface
    buffers, the FMU-state snapshots of the corrector passes, the input history and the record."""

    def __init__(self, slaves, pairing, *, H, sub, every, input_derivatives, scheme, iterations, refine,
                 refine_tol, refine_stick=32, monitor=None):
        self.slaves, self.names = slaves, list(slaves)
        self.H, self.sub, self.every = H, sub, every
        self.input_derivatives, self.scheme, self.iterations = input_derivatives, scheme, iterations
        self.refine, self.refine_tol, self.refine_stick = int(refine or 1), refine_tol, int(refine_stick or 1)
        self._wire(pairing)
        stick = self.refine_stick > 1 and any(self.stick_rows.values())
        # (fmu, variable) of the stuck time of a joined boundary's elements: stuck for part of a step
        # (a lock-up, a breakaway, or both) redoes it in refine_stick sub-steps
        # and the slip speed: when the other part's motion at the step's end (the rebase) turns it round,
        # the slip went through 0 within the step unseen: the step is redone in sub-steps too
        # and the other part's integrals of the slip against its own body (slip, |slip|): they differ in
        # magnitude when the slip turned round inside a step that slips the same way at both ends
        # (a short lock-up the element's part never saw: its input ramps past it)
        self.monitor = self.across = None
        if stick and monitor is not None and monitor[0] in slaves:
            s = slaves[monitor[0]]
            self.monitor = (s, Batch([s.vr(monitor[1]), s.vr(monitor[2])]))
            across = monitor[3] if len(monitor) > 3 else None
            if across and across.get("part") in slaves:
                o = slaves[across["part"]]
                self.across = (o, Batch([o.vr(across["slip"]), o.vr(across["slip_abs"])]))
        self.can_refine = (self.refine > 1 or stick) and sub == 1 and scheme == "consistent"
        self.snap = self._snapshots() if (iterations or self.can_refine) else {}
        self.rec_t, self.rec = [], {n: [] for n in self.names}
        self.hist = {"prev": self.inputs_now(), "h": H, "have": False}
        self.refined = 0

    def _wire(self, pairing) -> None:
        """Batches: per source the interface outputs (+ derivative outputs); per target the inputs."""
        slaves, names = self.slaves, self.names
        src_names = {n: [] for n in names}
        for c in pairing:
            for o in (c.output, None if c.linearization else c.derivative):
                if o and o not in src_names[c.source]:
                    slaves[c.source].vr(o)
                    src_names[c.source].append(o)
            slaves[c.target].vr(c.input)
        self.get = {n: Batch([slaves[n].vr(o) for o in src_names[n]]) for n in names}
        self.pos = {n: {o: i for i, o in enumerate(src_names[n])} for n in names}
        self.tgt_rows = {n: [c for c in pairing if c.target == n] for n in names}
        self.put = {n: Batch([slaves[n].vr(c.input) for c in self.tgt_rows[n]]) for n in names}
        # the linearization's coefficients (stiffness, damping: rows from the other part); a jump
        # over a step (a clutch stage change, a tooth contact) triggers the local refinement
        self.coeff_rows = {n: [k for k, c in enumerate(self.tgt_rows[n]) if c.linearization and c.source != c.target]
                           for n in names}
        self.held_rows = {n: [k for k, c in enumerate(self.tgt_rows[n]) if c.held] for n in names}
        # an inertia held by a stuck element across the cut: it appears or goes at a lock-up or a
        # breakaway inside the step, which the other part learns only at its end (refine_stick)
        self.stick_rows = {n: [k for k in self.held_rows[n] if self.tgt_rows[n][k].source != n] for n in names}
        # an input without a derivative of its own that is another input's derivative (the acceleration
        # of a speed input): its ramp integrates to that input's ramp, so that a body on relative states
        # over that boundary keeps its own speed (the pairs: (this row, the other row))
        # (for a part that takes held rows: a joined boundary, fmu_export/cut.py stick='joined')
        self.integral_pairs = {n: [(k, j) for k, c in enumerate(self.tgt_rows[n]) for j, q in enumerate(self.tgt_rows[n])
                                   if not c.linearization and c.derivative is None and q.derivative == c.output
                                   and q.source == c.source and q.factor == c.factor]
                               if any(self.stick_rows[m] for m in names if m != n) else []
                               for n in names}
        # and the angle input of that speed input: its ramp integrates the speed ramp (the pairs: (angle
        # row, speed row)), so that the angle of such a body does not drift by the ramps' difference
        self.antiderivative_pairs = {n: [(k, j) for k, c in enumerate(self.tgt_rows[n])
                                         for j, q in enumerate(self.tgt_rows[n])
                                         if any(j == jj for _, jj in self.integral_pairs[n])
                                         and c.derivative == q.output and c.source == q.source
                                         and c.factor == q.factor]
                                     for n in names}

    def _snapshots(self) -> dict:
        for n in self.names:
            if not self.slaves[n].md.coSimulation.canGetAndSetFMUstate:
                raise CosimUserError(f"{self.slaves[n].path}: iterations > 0 or refine > 1 needs canGetAndSetFMUstate")
        return {n: ctypes.c_void_p() for n in self.names}

    # ---- the interface -------------------------------------------------------------------------
    def read(self, n):
        b = self.get[n]
        if b.n:
            self.slaves[n].fmu.fmi2GetReal(self.slaves[n].fmu.component, b.vr, b.n, b.val)
        return b.val

    def exchange(self):
        vals = {n: self.read(n) for n in self.names}
        for n in self.names:
            b = self.put[n]
            for k, c in enumerate(self.tgt_rows[n]):
                b.val[k] = c.factor * vals[c.source][self.pos[c.source][c.output]]
            if b.n:
                self.slaves[n].fmu.fmi2SetReal(self.slaves[n].fmu.component, b.vr, b.n, b.val)
        return vals

    def sweep(self):
        if self.scheme == "jacobi":
            self.exchange()           # outputs of the end of the last step, handed over as they are
        else:
            self.consistent()

    def consistent(self):
        """Exchange once per FMU: outputs with direct feedthrough see the inputs of this point."""
        for _ in range(len(self.names)):
            self.exchange()

    def inputs_now(self):
        return {n: np.array(self.put[n].val[:self.put[n].n]) for n in self.names}

    def derivatives(self, h):
        """du/dt for every target input at the current point (derivative outputs or extrapolation)."""
        h_prev, prev, have_prev = self.hist["h"], self.hist["prev"], self.hist["have"]
        vals = {n: self.read(n) for n in self.names}
        out = {}
        for n in self.names:
            d = np.zeros(self.put[n].n)
            for k, c in enumerate(self.tgt_rows[n]):
                if c.linearization:
                    continue
                if c.derivative:
                    d[k] = c.factor * vals[c.source][self.pos[c.source][c.derivative]]
                elif have_prev and h_prev > 0:
                    d[k] = (self.put[n].val[k] - prev[n][k]) / h_prev
            for k, j in self.integral_pairs[n]:     # integrates to the other input's ramp over the step
                d[k] = 2.0 * (d[j] - self.put[n].val[k]) / h
            for k, j in self.antiderivative_pairs[n]:
                d[k] = self.put[n].val[j] + 0.5 * d[j] * h
            out[n] = d
        return out

    def stick_changed(self, u0, u1, n) -> bool:
        """Did a held inertia from the other part go from 0 or to 0 (a lock-up or a breakaway)?"""
        return any((u0[n][k] == 0.0) != (u1[n][k] == 0.0) for k in self.stick_rows[n])

    def interpolating(self, u0, u1, h):
        """The corrector's ramps u0 -> u1, an acceleration's such that it integrates to its speed's change."""
        du = {n: (u1[n] - u0[n]) / h for n in self.names}
        for n in self.names:
            if self.stick_changed(u0, u1, n):   # a lock-up or a breakaway within the step: the ends mix
                for k in self.held_rows[n]:      # stuck and slipping
                    du[n][k] = 0.0
            for k, j in self.integral_pairs[n]:
                du[n][k] = 2.0 * ((u1[n][j] - u0[n][j]) - u0[n][k] * h) / (h * h)
            for k, j in self.antiderivative_pairs[n]:
                du[n][k] = 0.5 * (u0[n][j] + u1[n][j])
        return du

    def jumped(self, u0, u1):
        return any(abs(u1[n][k] - u0[n][k]) > self.refine_tol * max(abs(u0[n][k]), abs(u1[n][k]))
                   for n in self.names for k in self.coeff_rows[n])

    def stuck_time(self) -> float:
        return self.watch()[0]

    def watch(self) -> tuple[float, float]:
        """(stuck time, slip speed) of the monitored element."""
        s, b = self.monitor
        s.fmu.fmi2GetReal(s.fmu.component, b.vr, b.n, b.val)
        return b.val[0], b.val[1]

    def slip_changed(self, start, h: float) -> bool:
        """Did the monitored element's slip change within the step just done: stuck for part of it
        (a lock-up or a breakaway; a corrector pass may lock up where the predictor did not), or its
        slip turned round (the friction torque reversed, which the other part saw only as a ramp)?"""
        stuck_time, slip = self.watch()
        return 0.0 < stuck_time - start[0] < (1.0 - 1e-9) * h or slip * start[1] < 0.0

    def slip_integrals(self) -> tuple[float, float]:
        """(integral of the slip, of |slip|) the other part has integrated so far (0, 0: no monitor)."""
        if self.across is None:
            return 0.0, 0.0
        s, b = self.across
        s.fmu.fmi2GetReal(s.fmu.component, b.vr, b.n, b.val)
        return b.val[0], b.val[1]

    def crossed(self, start) -> bool:
        """Did the slip turn round inside a step that slipped throughout, as the other part saw it
        (the integral of |slip| above the integral's magnitude)?"""
        if self.across is None or self.watch()[0] > start[0]:
            return False
        slip, slip_abs = self.slip_integrals()
        d, d_abs = slip - start[2], slip_abs - start[3]
        return d_abs - abs(d) > max(1e-6 * d_abs, 1e-12)   # (rounding of the running integrals: ~1e-11)

    def turned_round(self) -> bool:
        """After a step: does the exchange at its end turn the slip speed round (the rebase: the other
        part's motion crossed this part's body within the step)?"""
        _, before = self.watch()
        self.consistent()
        _, after = self.watch()
        return before * after < 0.0

    def refinement(self, u0, u1, h, stuck=None, coefficients=True) -> int:
        """Sub-steps to redo the step of length h in (1: none): refine_stick where a held row from the
        other part went from 0 or to 0 (a stuck element's inertia across the cut: a lock-up or a
        breakaway) or the element was stuck for part of the predictor, else refine where the
        linearization jumped."""
        if self.refine_stick > 1 and any(self.stick_changed(u0, u1, n) for n in self.names):
            return self.refine_stick
        if stuck is not None and 0.0 < stuck[4] - stuck[0] < (1.0 - 1e-9) * h:
            return self.refine_stick
        return self.refine if coefficients and self.refine > 1 and self.jumped(u0, u1) else 1

    def sample(self, t):
        self.rec_t.append(t)
        for n in self.names:
            self.rec[n].append(self.slaves[n].record())

    # ---- FMU states and steps ------------------------------------------------------------------
    def save(self):
        for n, st in self.snap.items():
            s = self.slaves[n]
            s.fmu.fmi2GetFMUstate(s.fmu.component, ctypes.byref(st))

    def restore(self):
        for n, st in self.snap.items():
            s = self.slaves[n]
            s.fmu.fmi2SetFMUstate(s.fmu.component, st)     # restores x, modes, u

    def free_snapshots(self):
        for n, st in self.snap.items():
            if st.value:
                s = self.slaves[n]
                try:
                    s.fmu.fmi2FreeFMUstate(s.fmu.component, ctypes.byref(st))
                except Exception:
                    pass

    def do_step(self, t0, h, du):
        from fmpy.fmi1 import FMICallException
        for n in self.names:
            s = self.slaves[n]
            if du is not None and self.put[n].n:
                b = self.put[n]
                dv = (ctypes.c_double * b.n)(*du[n])
                s.fmu.fmi2SetRealInputDerivatives(s.fmu.component, b.vr, b.n, b.order, dv)
            try:
                s.fmu.fmi2DoStep(s.fmu.component, t0, h, 1)
            except FMICallException as e:
                raise CosimError(f"FMU {n} ({s.path}): doStep from t = {t0:.9g} s over {h:g} s failed "
                                 f"(status {e.status}); the coupling is probably unstable at this "
                                 f"communication step: try a smaller one") from None

    def advance(self, t0, h, allow_refine, stick_levels=2):
        """One communication step from t0 (interface values exchanged at t0).  ``allow_refine``: the
        step may be redone in sub-steps (refine, refine_stick); a sub-step of a lock-up may be again,
        ``stick_levels`` deep (a lock-up 3 us into a step at 1e-4 s: the other part's light body
        follows its own motion only for 1e-7 s)."""
        u0 = self.inputs_now()
        du = self.derivatives(h) if self.input_derivatives else None
        passes = self.iterations + 1
        if self.snap:
            self.save()
        watch = self.monitor is not None and stick_levels > 0 and (allow_refine or stick_levels < 2)
        # (stuck time, slip speed, the other part's slip integrals) at t0, and the stuck time after the predictor
        stuck = [*self.watch(), *self.slip_integrals(), None] if watch else None
        for it in range(passes):
            last = it == passes - 1
            if it > 0:
                self.restore()
            hs = h / self.sub
            for j in range(self.sub):
                self.do_step(t0 + j * hs, hs, du)
                if last and j < self.sub - 1:
                    self.sample(t0 + (j + 1) * hs)
            # the first pass is checked for a refinement (a jump, a lock-up) even when it is the last
            check = it == 0 and (allow_refine or stuck is not None)
            if last and not check:
                if stuck is not None and (self.slip_changed(stuck, h) or self.crossed(stuck) or self.turned_round()):
                    self.redo(t0, h, self.refine_stick, stick_levels)
                    return
                break
            self.consistent()         # the interface values at t0 + h from this pass
            u1 = self.inputs_now()
            if stuck is not None and it == 0:
                stuck[4] = self.stuck_time()
            m = self.refinement(u0, u1, h, stuck, allow_refine) if check else 1
            if m > 1:         # the linearization changed within the step, or the clutch locked up
                self.redo(t0, h, m, stick_levels)
                return
            if last:
                break
            # corrector: redo the step with the interpolating ramps u0 -> u1
            du = self.interpolating(u0, u1, h)
        self.hist.update(prev=u0, h=h, have=True)

    def redo(self, t0, h, m, stick_levels):
        """The step from t0 again, as m sub-steps (the FMUs restored to t0)."""
        self.refined += 1
        self.restore()
        for j in range(m):
            self.sweep()
            self.advance(t0 + j * h / m, h / m, False, stick_levels - 1)

    def run(self, n_steps: int, progress: bool, max_wall: float) -> float:
        """Every communication step from t = 0; returns the wall time [s]."""
        from ..runs.progress import Progress
        H, every, sub = self.H, self.every, self.sub
        bar = Progress(n_steps, "co-simulation", unit="step", enabled=progress)
        wall = time.perf_counter()
        self.consistent()             # consistent interface values at t_0 (every scheme)
        self.hist["prev"] = self.inputs_now()
        try:
            for k in range(n_steps):
                tn = k * H
                if max_wall > 0 and time.perf_counter() - wall > max_wall:
                    raise CosimError(f"wall-time budget of {max_wall:g} s exceeded at t = {tn:.9g} s")
                if k > 0:
                    self.sweep()
                if sub > 1 or k % every == 0:
                    self.sample(tn)
                self.advance(tn, H, self.can_refine)
                if k % 200 == 0:
                    bar.update(k - bar.done)
            self.sweep()
            if n_steps % every == 0 or sub > 1:
                self.sample(n_steps * H)
            bar.update(n_steps - bar.done)
        finally:
            bar.close()
            self.free_snapshots()
        return time.perf_counter() - wall


def _result(slaves, rec_t, rec, info, settings, stats) -> Result:
    """The Result of a co-simulation: every recorded variable as ``"<fmu>.<variable>"``."""
    names, units, cols = [], [], []
    for n, s in slaves.items():
        arr = np.array(rec[n], dtype=float).reshape(len(rec_t), -1)
        names += [f"{n}.{v}" for v in s.record_names]
        units += s.record_units()
        cols.append(arr)
    t = np.array(rec_t)
    y = np.column_stack(cols) if names else np.zeros((len(t), 0))
    layout = Layout("cosim(" + ", ".join(slaves) + ")", (), (), tuple(names), tuple(units), (), (),
                    info=_layout_info(info, list(slaves), names, settings, {n: s.path for n, s in slaves.items()}))
    empty = np.zeros((len(t), 0))
    return Result(layout, t, empty, y, empty, p=np.zeros(0), stats=stats, method=f"cosim-{settings['scheme']}")


def _layout_info(info: dict, parts: list[str], names: list[str], settings: dict, fmus: dict) -> dict:
    """The Result's model info: the parts, the analysis roles (reference inertia, meshes, the friction
    element at the cut: :func:`cosim_info`, or the analysis table of the pairing file), the
    transient and the master's settings.  Without roles the result has no gear index: the FMUs
    carry no analysis metadata, and which outputs are meshes is never guessed from their names."""
    analysis = {"reference": info.get("reference"), "meshes": list(info.get("meshes") or [])}
    if info.get("friction"):
        analysis["friction"] = dict(info["friction"])
    out = {"parts": parts, "analysis": analysis, "cosim": {**settings, "fmus": fmus}}
    if "transient" in info:
        out["experiment"] = {"transient": float(info["transient"])}
    return out


def cosim_info(cut) -> dict:
    """Analysis roles of a cut (transient, reference inertia, meshes, friction element at the cut):
    cosim_fmus's ``info``; :meth:`~gearrattle.fmu_export.cut.Cut.analysis_roles`."""
    return cut.analysis_roles()


def stuck_fraction_of(res: Result) -> float | None:
    """Share of the samples in the analysis window in which the friction element at the cut sticks
    (|slip speed| < STUCK_SPEED; analysis.rattle.stuck_fraction); None without a friction role."""
    from ..analysis.rattle import stuck_fraction
    role = res.info.get("analysis", {}).get("friction")
    if not role:
        return None
    return stuck_fraction(res[f"{role['part']}.{role['slip_speed']}"][res.window()])
