"""A run-up: the engine speed ramped linearly from ``n_from`` to ``n_to`` rev/min over ``duration``
seconds, simulated in pieces with progress, then analysed (gearrattle.analysis.runup).

The excitation is the model's own source with its ``ramp`` parameter (no second law): a torque
source with engine orders (HarmonicTorque: crank angle w_c t + ramp t^2/2, the orders follow it)
or an imposed motion with orders (PrescribedSpeed).  The source's crank speed starts at ``n_from``;
every free root's reference speed w0 keeps its ratio to the crank speed of the model; a torque
source's mean is the balance of the losses at the start plus the driveline's inertia (reflected to
the crank, from its kinetic energy at the reference state) times the crank acceleration, so that
the driveline follows the ramp.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..analysis.frf import motion_sources, torque_sources
from ..analysis.runup import RunupRows, analyse_runup, crank_angle, engine_speed_rpm
from ..components.errors import UserError
from .progress import Progress

#: the longest run-up one call simulates [s], and the most samples it keeps per signal
MAX_DURATION = 600.0
MAX_SAMPLES = 20_000_000
#: simulated seconds per piece (one progress step)
PIECE = 0.5


@dataclass
class RunupSetup:
    """The parameter vector of the run-up and what it ramps."""
    source: str
    torque: bool
    w_from: float
    ramp: float
    p: np.ndarray


def runup_setup(system, model, p, n_from: float, n_to: float, duration: float) -> RunupSetup:
    """Parameters of a run-up from ``n_from`` to ``n_to`` rev/min over ``duration`` s (one-line
    UserErrors for a bad range or a model without exactly one excitation source with orders)."""
    if not (0 < n_from < 1e5 and 0 < n_to < 1e5 and n_from != n_to):
        raise UserError(f"run-up --from {n_from:g} --to {n_to:g}: need two different speeds in (0, 100000) rev/min")
    if not (0 < duration <= MAX_DURATION):
        raise UserError(f"run-up --duration {duration:g}: must be within (0, {MAX_DURATION:g}] s")
    torque, motion = torque_sources(model), motion_sources(model)
    if len(torque) + len(motion) != 1:
        found = ", ".join(torque + motion) or "none"
        raise UserError(f"{model.name}: a run-up ramps one source with engine orders (a torque source or an imposed "
                        f"motion), found {found}")
    source = (torque + motion)[0]
    w_from, w_to = n_from * math.pi / 30, n_to * math.pi / 30
    ramp = (w_to - w_from) / duration
    p = np.array(p, dtype=float)
    w_c = p[system.index("param", f"{source}.w_c")]
    ratio = p[system.index("param", "w0")] / w_c
    values = {"w0": w_from * ratio, f"{source}.w_c": w_from, f"{source}.ramp": ramp}
    if motion:
        values[f"{source}.w0"] = w_from * p[system.index("param", f"{source}.w0")] / w_c
    p = system.parameter_vector(values, base=p)          # the balance re-resolved at the start speed
    if torque:
        x_ref = system.reference_state()
        y = system.outputs_at(0.0, x_ref, p, None, system.init_modes(0.0, x_ref, p))
        inertia = 2.0 * y[system.index("output", "total.kinetic_energy")] / w_from ** 2
        p[system.index("param", f"{source}.mean")] += inertia * ramp
    return RunupSetup(source, bool(torque), w_from, ramp, p)


@dataclass
class RunupRecord:
    """The sampled run-up: times [s], the engine speed [rev/min] and crank angle [rad], and the kept
    signals by name (SI)."""
    t: np.ndarray
    speed_rpm: np.ndarray
    theta: np.ndarray
    signals: dict[str, np.ndarray]


def simulate_runup(system, setup: RunupSetup, duration: float, signals, *, sample_rate: float,
                   method: str = "auto", rtol: float = 1e-6, progress: bool = True) -> RunupRecord:
    """Integrate the run-up in pieces of :data:`PIECE` s (each continuing from the last state), keeping
    only ``signals``; progress on stderr."""
    from ..solver import solve
    n = int(round(duration * sample_rate)) + 1
    if n * max(len(signals), 1) > MAX_SAMPLES:
        raise UserError(f"run-up: {n} samples of {len(signals)} signals exceed {MAX_SAMPLES}: "
                        f"shorten --duration or lower --sample-rate")
    t_all = np.arange(n) / sample_rate
    pieces = max(1, math.ceil(duration / PIECE))
    edges = np.linspace(0, n - 1, pieces + 1).round().astype(int)
    kept = {name: np.empty(n) for name in signals}
    x = system.start_state(setup.p)
    with Progress(pieces, "run-up", unit="piece", enabled=progress) as bar:
        for a, b in zip(edges[:-1], edges[1:]):
            sol = solve(system, t_out=t_all[a:b + 1], x0=x, p=setup.p, method=method, rtol=rtol)
            for name in signals:
                kept[name][a:b + 1] = sol[name]
            x = np.asarray(sol.x[-1], dtype=float)
            bar.update()
    return RunupRecord(t_all, engine_speed_rpm(t_all, setup.w_from, setup.ramp),
                       crank_angle(t_all, setup.w_from, setup.ramp), kept)


def mesh_signals(system) -> list[str]:
    """What a run-up keeps: each declared mesh's s, s_dot and a_rel, and the reference body's a and w."""
    meshes = system.info.get("analysis", {}).get("meshes", [])
    ref = system.info.get("analysis", {}).get("reference")
    names = [f"{m}.{k}" for m in meshes for k in ("s", "s_dot", "a_rel")]
    return names + ([f"{ref}.a", f"{ref}.w"] if ref else [])


def analyse_meshes(system, p, record: RunupRecord, *, window: float, orders=(2, 4, 6)) -> RunupRows:
    """The run-up rows of each declared mesh's relative acceleration along the line of action
    (s'' = r_S a_rel, m/s^2), its G.I. against the reference body and its impact rate."""
    meshes = system.info.get("analysis", {}).get("meshes", [])
    ref = system.info.get("analysis", {}).get("reference")
    r_s = {m: float(p[system.index("param", f"{m}.r_S")]) for m in meshes}
    acc = {m: r_s[m] * record.signals[f"{m}.a_rel"] for m in meshes}
    per_mesh = {m: (record.signals[f"{m}.s"], record.signals[f"{m}.s_dot"],
                    float(p[system.index("param", f"{m}.b")]), record.signals[f"{m}.a_rel"]) for m in meshes}
    return analyse_runup(record.t, record.speed_rpm, record.theta, acc, window=window, orders=orders,
                         meshes=per_mesh, reference_acc=record.signals.get(f"{ref}.a"),
                         reference_speed=record.signals.get(f"{ref}.w"))
