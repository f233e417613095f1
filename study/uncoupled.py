"""The "uncoupled" rattle analysis of the seed paper's introduction, built from a coupled model.

The paper's model is *coupled*: the unloaded wheels rattle against pinions that sit on the
loaded path (flywheel, clutch, primary shaft), so every impact also kicks the shaft.  The older
*uncoupled* approach (the paper's ref. [4]) splits the problem in two:

1. the loaded path alone -- the coupled model with every analysed mesh removed, and the wheel
   behind it either dropped (``wheels="none"``) or rigidly reflected onto its pinion through an
   :class:`~gearrattle.components.IdealGear` of ratio r_S/r_P with its drag (``"reflected"``,
   the default: the clutch then sees the gear inertias as if the wheels never left their flanks);
2. its steady-state pinion speeds expanded in orders of the excitation (an FFT over a whole
   number of excitation periods after the transient: mean plus harmonics of the fundamental);
3. each unloaded pair as its own one-degree-of-freedom system (:class:`PrescribedSpeed` driving
   the pinion, the same mesh, wheel and drag as in the coupled model), whose G.I. is taken against
   the loaded path's flywheel acceleration.

:func:`compare` does all three and the coupled ensemble, and returns both G.I.s as ensemble
means with standard errors (the motion is chaotic: single runs spread by several per cent).

    from gearrattle.study.uncoupled import compare
    cmp = compare("paper_idle", n=8)
    print(cmp.table())
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from functools import reduce

import numpy as np

from ..analysis.rattle import ensemble_stats, gear_index, rms
from ..assembly.model import Model, ModelError
from ..components.errors import UserError
from ..components import IdealGear, PrescribedSpeed

__all__ = ["OrderFit", "PairModel", "UncoupledComparison", "compare", "excitation_frequency", "fit_orders",
           "loaded_path", "pair_model", "unloaded_meshes", "unloaded_side", "with_contact_damping"]


# --- model surgery ---------------------------------------------------------------------------
def _is_mesh(component) -> bool:
    return "mesh" in type(component).CAPABILITIES


def _meshes(model: Model, meshes=None) -> list[str]:
    names = list(meshes if meshes is not None else model.analysis.get("meshes", []))
    if not names:
        raise ModelError(f"{model.name}: no meshes to analyse (give meshes= or [analysis] meshes)")
    for m in names:
        if m not in model.components or not _is_mesh(model.components[m]):
            raise ModelError(f"{model.name}: {m!r} is not a gear mesh of the model (capability 'mesh')")
    return names


def _neighbours(model: Model, comp_name: str, port: str | None = None):
    """(component, port name) pairs connected to comp_name (optionally to one of its ports)."""
    out = []
    for a, b in model.port_connections():
        for x, y in ((a, b), (b, a)):
            if x.component.name == comp_name and (port is None or x.name == port):
                out.append((y.component, y.name))
    return out


def unloaded_side(model: Model, mesh: str) -> list[str]:
    """Names of the components reached from the mesh's wheel flange without crossing the mesh.

    That is the idling wheel and what acts on it alone (its bearing drag). It must not lead back
    to the loaded path: a wheel that is also tied to something else is not an unloaded pair.
    """
    start = [c for c, _ in _neighbours(model, mesh, "flange_b")]
    seen, stack = set(), list(start)
    while stack:
        c = stack.pop()
        if c.name in seen or c.name == mesh:
            continue
        seen.add(c.name)
        stack += [n for n, _ in _neighbours(model, c.name)]
    pinion_side = {c.name for c, _ in _neighbours(model, mesh, "flange_a")}
    if seen & pinion_side or any(_is_mesh(model.components[n]) for n in seen):
        raise ModelError(f"{model.name}: the wheel side of {mesh} leads back to the loaded path "
                         f"({', '.join(sorted(seen))}); it is not an unloaded pair")
    return sorted(seen)


def _pinion_inertia(model: Model, mesh: str) -> str:
    """The rigid body (output 'a') with two flanges on the mesh's flange_a: the pinion."""
    for c, _ in _neighbours(model, mesh, "flange_a"):
        if "a" in type(c).output_units() and {"flange_a", "flange_b"} <= set(c.PORTS):
            return c.name
    raise ModelError(f"{model.name}: {mesh}.flange_a is not connected to a rigid body with flange_a and flange_b "
                     f"(the pinion)")


def _copy(model: Model, name: str, keep, extra=(), connections=()) -> Model:
    new = Model(name)
    for c in model.components.values():
        if c.name in keep:
            new.add(c)
    for c in extra:
        new.add(c)
    for a, b in model.port_connections():
        if a.component.name in keep and b.component.name in keep:
            new.connect(a.path, b.path)
    for a, b in connections:
        new.connect(a, b)
    new.experiment = dict(model.experiment)
    new.source = model.source
    return new


def unloaded_meshes(model: Model) -> list[str]:
    """Every gear mesh (capability 'mesh') of the model whose wheel side is an unloaded pair (see :func:`unloaded_side`)."""
    out = []
    for c in model.components.values():
        if _is_mesh(c):
            try:
                unloaded_side(model, c.name)
            except ModelError:
                continue
            out.append(c.name)
    return out


def loaded_path(model: Model, *, wheels: str = "reflected") -> Model:
    """The coupled model without its unloaded pairs: the loaded torsional path.

    Every mesh whose wheel idles (:func:`unloaded_meshes`) is taken out. ``wheels="reflected"``:
    each such mesh becomes an ideal gear (ratio r_S/r_P, pinion on flange_a), so the wheel and its
    drag ride rigidly on the pinion; ``"none"``: the wheel side is dropped.
    """
    if wheels not in ("reflected", "none"):
        raise UserError(f"wheels = {wheels!r}: must be 'reflected' or 'none'")
    names = unloaded_meshes(model)
    if not names:
        raise ModelError(f"{model.name}: no unloaded gear pair to take out of the loaded path")
    drop = set(names)
    extra, conns = [], []
    for m in names:
        side = unloaded_side(model, m)
        mesh = model.components[m]
        if wheels == "none":
            drop |= set(side)
            continue
        gear = IdealGear(f"{m}_rigid", ratio=mesh.values["r_S"] / mesh.values["r_P"])
        extra.append(gear)
        for a, b in model.port_connections():
            for x, y in ((a, b), (b, a)):
                if x.component.name == m:
                    conns.append((f"{gear.name}.{x.name}", y.path))
    new = _copy(model, f"{model.name}_loaded_path", set(model.components) - drop, extra, conns)
    new.analysis = {k: v for k, v in model.analysis.items() if k == "reference"}
    return new


def with_contact_damping(model: Model, d_contact: float, *, meshes=None) -> Model:
    """A copy of ``model`` whose analysed meshes have the contact damping ``d_contact`` [N*s/m]
    (GearMesh's damping that never pulls; it enters the law only when non-zero at construction).
    The component order is kept (the assembled parameter order follows it)."""
    names = set(_meshes(model, meshes))
    new = Model(model.name)
    for c in model.components.values():
        new.add(type(c)(c.name, **dict(c.values, d_contact=float(d_contact))) if c.name in names else c)
    for a, b in model.port_connections():
        new.connect(a.path, b.path)
    new.analysis = dict(model.analysis)
    new.experiment = dict(model.experiment)
    new.source = model.source
    return new


# --- order fit -------------------------------------------------------------------------------
def excitation_frequency(model: Model) -> float:
    """Fundamental angular frequency of the model's periodic sources [rad/s] (capabilities 'periodic',
    e.g. HarmonicTorque, and 'periodic_motion', e.g. PrescribedSpeed): gcd of their orders times the
    crank speed w_c."""
    terms = []
    for c in model.components.values():
        for periodic in (c.periodic_torque(), c.periodic_speed()):
            if periodic is not None and periodic[1]:
                terms.append((periodic[0], [k for k, _, _ in periodic[1]]))
    if not terms:
        raise ModelError(f"{model.name}: no periodic source (capability 'periodic' or 'periodic_motion', e.g. "
                         f"HarmonicTorque, PrescribedSpeed) to expand in orders")
    w_c = terms[0][0]
    if any(not math.isclose(w, w_c, rel_tol=1e-12) for w, _ in terms):
        raise ModelError(f"{model.name}: periodic sources with different crank speeds w_c; no common period")
    fr = [Fraction(o).limit_denominator(1000) for _, orders in terms for o in orders]
    num = reduce(math.gcd, (f.numerator for f in fr))
    den = reduce(lambda a, b: a * b // math.gcd(a, b), (f.denominator for f in fr))
    return w_c * num / den


@dataclass
class OrderFit:
    """w(t) ~ w0 + sum_k amplitudes[k] sin(harmonics[k]*omega*t + phases[k]) (absolute time t).

    ``omega`` is the fundamental of the fitted period: the excitation's fundamental divided by
    ``period_multiple`` (2 for a period-doubled response, whose period is two firing intervals).
    """
    omega: float                   # fundamental of the fitted period [rad/s]
    w0: float                      # mean speed [rad/s]
    harmonics: np.ndarray          # multiples of omega kept (amplitude above the cut)
    amplitudes: np.ndarray         # [rad/s]
    phases: np.ndarray             # [rad]
    periods: int                   # whole periods fitted
    t_start: float
    residual_rms: float            # rms of (signal - fit) over the fitted window [rad/s]
    fluctuation_rms: float         # rms of (signal - mean) [rad/s]
    period_multiple: int = 1

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        return self.w0 + np.sum(self.amplitudes[:, None] * np.sin(np.outer(self.harmonics, self.omega * t)
                                                                  + self.phases[:, None]), axis=0)

    def angle(self, t):
        """The angle of the fitted motion with phi(0) = 0 (as PrescribedSpeed integrates it)."""
        t = np.asarray(t, dtype=float)
        k = self.harmonics[:, None]
        return self.w0 * t + np.sum(self.amplitudes[:, None] / (k * self.omega)
                                    * (np.cos(self.phases)[:, None]
                                       - np.cos(np.outer(self.harmonics, self.omega * t) + self.phases[:, None])),
                                    axis=0)

    @property
    def relative_residual(self) -> float:
        """residual_rms / fluctuation_rms: the part of the fluctuation that is not periodic (or not
        resolved by the kept harmonics)."""
        return self.residual_rms / self.fluctuation_rms if self.fluctuation_rms > 0 else 0.0


def _fit_one(t, w, omega, n_harmonics, i0, amplitude_cut, period_multiple):
    dt = (t[-1] - t[0]) / (t.size - 1)
    per = 2 * math.pi / omega
    spp = per / dt
    if abs(spp - round(spp)) > 1e-6 * spp:
        raise UserError(f"the period {per:g} s is not a whole number of samples ({spp:g}); "
                         f"choose a sample rate that is a multiple of {1 / per:g} Hz")
    spp = int(round(spp))
    periods = (t.size - i0) // spp
    if periods < 1:
        raise UserError(f"the record after t = {t[i0]:g} s is shorter than one period ({per:g} s)")
    n = periods * spp
    seg, ts = w[i0:i0 + n], t[i0]
    kmax = min(n_harmonics, spp // 2 - 1)
    c = np.fft.rfft(seg) / n
    k = np.arange(1, kmax + 1)
    ck = 2 * c[k * periods]                      # complex amplitude of harmonic k, time from ts
    amp = np.abs(ck)
    keep = amp > amplitude_cut * (amp.max() if amp.size else 0.0)
    k, ck, amp = k[keep], ck[keep], amp[keep]
    # Re(ck e^{i k W (t - ts)}) = amp sin(k W t + arg(ck) + pi/2 - k W ts)
    ph = np.mod(np.angle(ck) + math.pi / 2 - k * omega * ts + math.pi, 2 * math.pi) - math.pi
    fit = OrderFit(omega, float(c[0].real), k.astype(float), amp, ph, periods, float(ts), 0.0,
                   float(np.sqrt(np.mean((seg - seg.mean()) ** 2))), period_multiple)
    fit.residual_rms = float(np.sqrt(np.mean((seg - fit(t[i0:i0 + n])) ** 2)))
    return fit


def fit_orders(t, w, omega: float, *, n_harmonics: int = 60, t_start: float | None = None,
               period_multiples=(1, 2, 3, 4), amplitude_cut: float = 1e-4) -> OrderFit:
    """Fit the periodic part of a sampled speed by an FFT over a whole number of periods.

    ``omega`` is the excitation's fundamental [rad/s]. A nonlinear driveline may answer with a
    multiple of the excitation period (period doubling), so the fit tries the periods
    m * 2 pi/omega for m in ``period_multiples`` and keeps the smallest m whose residual is within
    10 % (or 0.2 % of the fluctuation) of the best. ``n_harmonics`` counts multiples of ``omega``
    (m * n_harmonics harmonics of the fitted period); harmonics below ``amplitude_cut`` times the
    largest are dropped. The window starts at ``t_start`` (default the first sample) and is the
    longest whole number of periods in the record; the samples must be uniform with a whole number
    per period (10 kHz and 25 Hz: 400).
    """
    t = np.asarray(t, dtype=float)
    w = np.asarray(w, dtype=float)
    if t.ndim != 1 or t.shape != w.shape or t.size < 4:
        raise UserError("t and w must be 1-D arrays of the same length (>= 4 samples)")
    if not (math.isfinite(omega) and omega > 0):
        raise UserError(f"omega = {omega!r}: must be a positive angular frequency")
    dt = (t[-1] - t[0]) / (t.size - 1)
    i0 = 0 if t_start is None else int(np.searchsorted(t, t_start - 0.5 * dt))
    fits = []
    for m in period_multiples:
        try:
            fits.append(_fit_one(t, w, omega / m, n_harmonics * m, i0, amplitude_cut, m))
        except ValueError:
            if not fits and m == period_multiples[-1]:
                raise
    if not fits:
        raise UserError("no period fits into the record")
    best = min(f.residual_rms for f in fits)
    for f in fits:
        if f.residual_rms <= 1.1 * best or f.residual_rms - best <= 2e-3 * f.fluctuation_rms:
            return f
    return fits[0]  # pragma: no cover


# --- one-degree-of-freedom pair models ---------------------------------------------------------
@dataclass
class PairModel:
    model: Model
    mesh: str
    pinion: str
    fit: OrderFit


def pair_model(model: Model, mesh: str, fit: OrderFit, *, pinion_angle_offset: float = 0.0) -> PairModel:
    """One unloaded pair of ``model`` driven by the fitted pinion speed (PrescribedSpeed).

    ``pinion_angle_offset`` is the loaded path's pinion angle minus the prescribed one; it is
    folded into the mesh's ``phase`` so that the mesh stiffness K(phi_P) runs in step with the
    coupled model's.
    """
    side = unloaded_side(model, mesh)
    pinion = _pinion_inertia(model, mesh)
    mc = model.components[mesh]
    pvals = {k: v for k, v in mc.values.items()}
    pvals["phase"] = pvals.get("phase", 0.0) - pinion_angle_offset
    new_mesh = type(mc)(mesh, **pvals)
    drv = PrescribedSpeed(f"{pinion}_motion", w0=fit.w0, w_c=fit.omega, orders=list(fit.harmonics),
                          amplitudes=list(fit.amplitudes), phases=list(fit.phases))
    pin = model.components[pinion]
    new = _copy(model, f"{model.name}_{mesh}_uncoupled", set(side), [drv, pin, new_mesh],
                [(f"{drv.name}.flange", f"{pinion}.flange_a"), (f"{pinion}.flange_b", f"{mesh}.flange_a")])
    for a, b in model.port_connections():      # the mesh's wheel-side connection(s)
        for x, y in ((a, b), (b, a)):
            if x.component.name == mesh and x.name == "flange_b":
                new.connect(f"{mesh}.flange_b", y.path)
    new.analysis = {"reference": pinion, "meshes": [mesh]}
    new.experiment["speed"] = fit.w0
    return PairModel(new, mesh, pinion, fit)


# --- the comparison ----------------------------------------------------------------------------
@dataclass
class UncoupledComparison:
    coupled: dict                  # mesh -> EnsembleStats of the coupled G.I.
    uncoupled: dict                # mesh -> EnsembleStats of the uncoupled G.I. (vs the loaded flywheel)
    coupled_rms_arel: dict         # mesh -> EnsembleStats of rms(relative acceleration) [rad/s^2]
    uncoupled_rms_arel: dict
    fits: dict                     # mesh -> OrderFit of the loaded path's pinion speed
    reproduction_rms: dict         # mesh -> rms(prescribed pinion speed - loaded pinion speed) [rad/s]
    speed_fluctuation: dict        # mesh -> {"loaded": rms, "coupled": rms} of the pinion speed about its mean
    reference_rms: dict            # {"loaded": rms(flywheel a) of the loaded path, "coupled": ensemble mean}
    wheels: str = "reflected"
    contact_damping: float | None = None
    n: int = 0
    window: tuple = ()
    results: dict = field(default_factory=dict, repr=False)

    def table(self) -> str:
        lines = [f"uncoupled vs coupled G.I. (ensemble mean ± s.e., n = {self.n}, wheels {self.wheels}, "
                 f"window {self.window[0]:g}-{self.window[1]:g} s, contact damping "
                 f"{'none' if not self.contact_damping else f'{self.contact_damping:g} N*s/m'})",
                 "| mesh | coupled G.I. | uncoupled G.I. | ratio | coupled rms a_rel [rad/s²] | "
                 "uncoupled rms a_rel [rad/s²] | pinion speed fit residual | loaded / coupled pinion speed rms [rad/s] |",
                 "|---|---|---|---|---|---|---|---|"]
        for m in self.coupled:
            c, u, f = self.coupled[m], self.uncoupled[m], self.fits[m]
            ca, ua = self.coupled_rms_arel[m], self.uncoupled_rms_arel[m]
            sf = self.speed_fluctuation[m]
            lines.append(f"| {m} | {c.mean:.3f} ± {c.sem:.3f} | {u.mean:.3f} ± {u.sem:.3f} | {u.mean / c.mean:.2f} | "
                         f"{ca.mean:.4g} ± {ca.sem:.2g} | {ua.mean:.4g} ± {ua.sem:.2g} | "
                         f"{100 * f.relative_residual:.2f} % | {sf['loaded']:.2f} / {sf['coupled']:.2f} |")
        lines.append(f"reference rms(flywheel a): loaded path {self.reference_rms['loaded']:.4g}, "
                     f"coupled {self.reference_rms['coupled']:.4g} rad/s²")
        return "\n".join(lines)


def _overrides_for(model: Model, overrides):
    """The overrides that name a runtime parameter of ``model`` (by component name)."""
    names = {n for c in model.components.values() for n, *_ in c.runtime_parameters()}
    return {k: v for k, v in (overrides or {}).items() if k in names}


def compare(model="paper_idle", *, preset: str | None = None, parameters: dict | None = None, n: int = 8,
            t_end: float | None = None, transient: float | None = None, wheels: str = "reflected",
            meshes=None, n_harmonics: int = 40,
            amplitude_cut: float = 1e-3, contact_damping: float | None = None, method: str = "auto",
            rtol: float = 1e-6, perturbation: float = 1e-9, seed: int = 0,
            progress: bool = True) -> UncoupledComparison:
    """Coupled vs uncoupled G.I. of every analysed mesh of ``model`` (file, shipped name or Model).

    ``preset``/``parameters`` apply to the coupled model and, by name, to the loaded path and the
    pair models. The coupled ensemble and each pair's ensemble use ``n`` starts that differ by
    ``perturbation`` rad in the mesh angles (``Simulation.perturbed_starts(n, perturbation, seed)``);
    the loaded path has no backlash and is solved once.
    ``contact_damping`` [N*s/m] gives every analysed mesh (coupled and uncoupled alike) a contact
    damping that never pulls; None keeps the model's meshes as they are. The G.I. window is
    [transient, t_end] (default: the model's experiment).
    """
    from ..assembly.model_file import ModelFileError, load_model
    from ..runs.assembled import AssembledModel, find_model_file
    from ..solver import solve

    if isinstance(model, Model):
        base, presets = model, {}
    else:
        base, presets = load_model(find_model_file(model))
    overrides = {}
    if preset is not None:
        if preset not in presets:
            raise ModelFileError(f"{base.source or base.name}: no preset {preset!r} "
                                 f"(available: {', '.join(presets) or 'none'})")
        overrides.update(presets[preset])
    overrides.update(parameters or {})
    names = _meshes(base, meshes)
    if contact_damping is not None:
        base = with_contact_damping(base, contact_damping,
                                    meshes=[m for m in base.components if m in set(names) | set(unloaded_meshes(base))])
    coupled_sim = AssembledModel(base, parameters=overrides)
    exp = coupled_sim.system.info["experiment"]
    t_end = float(exp.get("t_end", 3.0) if t_end is None else t_end)
    fs = float(exp.get("sample_rate", 1e4))
    transient = float(exp.get("transient", t_end / 2) if transient is None else transient)
    if transient >= t_end:
        transient = t_end / 2
    reference = base.analysis.get("reference")
    if reference is None:
        raise ModelError(f"{base.name}: the comparison needs [analysis] reference (the flywheel)")

    try:
        from tqdm import tqdm
        bar = tqdm(total=n * (1 + len(names)) + 1, desc="uncoupled vs coupled", unit="run", disable=not progress)
    except ImportError:  # pragma: no cover - tqdm is a dependency
        bar = None

    def tick():
        if bar is not None:
            bar.update(1)

    results = {"coupled": [], "loaded": None, "pairs": {}}
    c_gi, c_ar, c_ref, c_wfl = {m: [] for m in names}, {m: [] for m in names}, [], {m: [] for m in names}
    for x0 in coupled_sim.perturbed_starts(n, perturbation, seed):
        res = coupled_sim.solve(t_end, x0=x0, method=method, rtol=rtol)
        win = res.window(transient)
        c_ref.append(rms(res[f"{reference}.a"][win]))
        for m in names:
            c_gi[m].append(res.gear_index(m, start=transient))
            c_ar[m].append(rms(res[f"{m}.a_rel"][win]))
            wp = res[f"{_pinion_inertia(base, m)}.w"][win]
            c_wfl[m].append(float(np.sqrt(np.mean((wp - wp.mean()) ** 2))))
        results["coupled"].append(res)
        tick()

    lp_model = loaded_path(base, wheels=wheels)
    lp_sys = AssembledModel(lp_model, parameters=_overrides_for(lp_model, overrides))
    lp = lp_sys.solve(t_end, method=method, rtol=rtol)
    results["loaded"] = lp
    tick()
    omega = excitation_frequency(lp_model)
    lwin = lp.window(transient)
    a_ref_loaded = lp[f"{reference}.a"][lwin]

    fits, repro, u_gi, u_ar, fluct = {}, {}, {}, {}, {}
    for m in names:
        pinion = _pinion_inertia(base, m)
        fit = fit_orders(lp.t, lp[f"{pinion}.w"], omega, n_harmonics=n_harmonics, t_start=transient,
                         amplitude_cut=amplitude_cut)
        # the loaded pinion angle minus the prescribed one (a constant if the fit were exact)
        ts = lp.t[lwin]
        offset = float(np.mean(lp[f"{pinion}.phi"][lwin] - fit.angle(ts)))
        pm = pair_model(base, m, fit, pinion_angle_offset=offset)
        ov = _overrides_for(pm.model, overrides)
        if f"{m}.phase" in ov:                  # keep the pair in step with the loaded path
            ov[f"{m}.phase"] -= offset
        sim = AssembledModel(pm.model, parameters=ov)
        gis, ars, runs = [], [], []
        for x0 in sim.perturbed_starts(n, perturbation, seed):
            r = solve(sim.system, t_end, p=sim.p, x0=x0, method=method, rtol=rtol, sample_rate=fs)
            w = r.window(transient)
            if len(r.t[w]) != len(a_ref_loaded):
                raise RuntimeError(f"{m}: sample instants of the pair model and the loaded path differ")
            gis.append(gear_index(r[f"{m}.a_rel"][w], a_ref_loaded))
            ars.append(rms(r[f"{m}.a_rel"][w]))
            runs.append(r)
            tick()
        rw = runs[0].window(transient)
        repro[m] = float(np.sqrt(np.mean((runs[0][f"{pinion}.w"][rw] - lp[f"{pinion}.w"][lwin]) ** 2)))
        fits[m], u_gi[m], u_ar[m] = fit, ensemble_stats(gis), ensemble_stats(ars)
        fluct[m] = {"loaded": fit.fluctuation_rms, "coupled": float(np.mean(c_wfl[m]))}
        results["pairs"][m] = runs
    if bar is not None:
        bar.close()
    return UncoupledComparison(
        coupled={m: ensemble_stats(v) for m, v in c_gi.items()}, uncoupled=u_gi,
        coupled_rms_arel={m: ensemble_stats(v) for m, v in c_ar.items()}, uncoupled_rms_arel=u_ar,
        fits=fits, reproduction_rms=repro, speed_fluctuation=fluct,
        reference_rms={"loaded": rms(a_ref_loaded), "coupled": float(np.mean(c_ref))},
        wheels=wheels, contact_damping=contact_damping, n=n, window=(transient, t_end),
        results=results)
