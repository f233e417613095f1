"""Engine torque as a Fourier series in the crank angle theta_c(t) = w_c t + ramp t^2 / 2 (time based):

T_e(t) = mean + sum_k A_k cos(k * theta_c(t) + phase_k)

k are orders of crank speed (a 4-stroke 4-cylinder fires at order 2: 25 Hz at 750 rev/min).  With
``ramp`` > 0 the crank speed w_c + ramp t rises linearly (a run-up) and the orders follow it; the
driveline follows when the mean also supplies its inertia times the acceleration (gearrattle runup).
``mean`` may be a number or the string "balance": the assembler then sets it to the losses of the
driveline at the start speed divided by the crank speed, so that the idle speed holds.
Build it from a pressure cycle (slider crank, 4 cylinders 1-3-4-2, synthetic diesel cycle or a
measured trace) with :meth:`HarmonicTorque.from_engine_cycle`.
"""
import dataclasses
from pathlib import Path

import sympy as sp

from .base import POSITIVE, Constructor, HarmonicSum, Law, ParameterError, ParamSpec, PartialOneFlange, dataclass_field_docs
from .files import shown, shown_key

#: most orders of one source (explicit lists and n_orders of an engine cycle): each order is a term
#: of the generated equations, and order 200 at 750 rev/min is already 2.5 kHz
MAX_ORDERS = 200

#: the keys of HarmonicTorque.from_engine_cycle besides the engine-cycle fields
ENGINE_CYCLE = {
    "speed_rpm": ParamSpec("rpm", 750.0, "crank speed (the unit of this key is rev/min)", **POSITIVE),
    "n_orders": ParamSpec("1", 16, "number of orders kept", lo=1, hi=MAX_ORDERS, kind=int),
    "mean": ParamSpec("N*m", "balance", "mean torque, or 'balance' (the driveline's losses)", words=("balance",)),
    "pressure_csv": ParamSpec("", None, "a measured cylinder-pressure cycle (CSV), relative to the model file",
                              kind=Path),
    "pressure_unit": ParamSpec("", None, "unit of the CSV's pressure column (default: from its header)", kind=str),
    "firing_tdc_deg": ParamSpec("deg", 0.0, "crank angle of the firing TDC in the CSV"),
}
#: units of the CrankGeometry, DieselCycle and EngineCycle fields a model file may give
ENGINE_CYCLE_FIELD_UNITS = {
    "bore_m": "m", "stroke_m": "m", "conrod_m": "m", "compression_ratio": "1", "reciprocating_mass_kg": "kg",
    "intake_pressure_Pa": "Pa", "exhaust_pressure_Pa": "Pa", "polytropic_exponent": "1", "fuel_mass_kg": "kg",
    "lower_heating_value_J_per_kg": "J/kg", "apparent_heat_fraction": "1", "wiebe_a": "1", "wiebe_m": "1",
    "combustion_start_deg": "deg", "combustion_duration_deg": "deg", "exhaust_opening_deg": "deg",
    "blowdown_deg": "deg", "overlap_deg": "deg", "crankcase_pressure_Pa": "Pa", "include_inertia": "",
}


def engine_cycle_fields() -> dict[str, ParamSpec]:
    """The engine-cycle fields as parameter specs: default and meaning from the dataclasses."""
    from .source_engine_cycle import CrankGeometry, DieselCycle, EngineCycle
    specs = {}
    for cls in (CrankGeometry, DieselCycle, EngineCycle):
        docs = dataclass_field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.name in ENGINE_CYCLE_FIELD_UNITS:
                kind = bool if isinstance(f.default, bool) else float
                specs[f.name] = ParamSpec(ENGINE_CYCLE_FIELD_UNITS[f.name], f.default,
                                          f"{docs.get(f.name, '')} ({cls.__name__})", kind=kind)
    return specs


class HarmonicTorque(PartialOneFlange):
    DOC = ("Torque source T = mean + sum_k A_k cos(k*(w_c*t + ramp*t^2/2) + phase_k); mean='balance' holds the "
           "idle speed, ramp > 0 raises the orders' speed (a run-up).")
    SYMBOL = "torque"
    PARAMS = {
        "mean": ParamSpec("N*m", 0.0, "mean torque; 'balance': the driveline's losses at the start speed",
                          words=("balance",)),
        "w_c": ParamSpec("rad/s", doc="crank speed that defines the orders (at t = 0)", **POSITIVE),
        "ramp": ParamSpec("rad/s^2", 0.0, "crank acceleration: the orders' speed is w_c + ramp t (a run-up)",
                          lo=-1e5, hi=1e5),
        "orders": ParamSpec("1", [], "orders of crank speed", structural=True, kind=list),
        "amplitudes": ParamSpec("N*m", [], "amplitude of each order", structural=True, kind=list),
        "phases": ParamSpec("rad", [], "phase of each order", structural=True, kind=list),
    }

    OUTPUTS = {"torque": "N*m", "power": "W"}
    CAPABILITIES = frozenset({"balance", "periodic"})

    def __init__(self, name, mean=0.0, **params):
        self.balance = mean == "balance"
        super().__init__(name, mean=0.0 if self.balance else mean, **params)

    def balanced(self):
        return self.balance

    def periodic_torque(self):
        v = self.values
        phases = v["phases"] or [0.0] * len(v["orders"])
        return v["w_c"], list(zip(v["orders"], v["amplitudes"], phases))

    @classmethod
    def constructors(cls):
        return {"engine_cycle": Constructor("from_engine_cycle", {**ENGINE_CYCLE, **engine_cycle_fields()})}

    @classmethod
    def from_engine_cycle(cls, name, *, n_orders: float = 16, pressure_csv=None, pressure_unit=None,
                          firing_tdc_deg: float = 0.0, speed_rpm: float = 750.0, mean="balance", **fields):
        """Orders of the engine torque of an :class:`~gearrattle.components.source_engine_cycle.EngineCycle`.

        ``fields`` are CrankGeometry / DieselCycle fields (bore_m, stroke_m, fuel_mass_kg, ...).
        The mean is 'balance' by default (the driveline's losses), not the indicated torque.
        """
        from .source_engine_cycle import CrankGeometry, DieselCycle, EngineCycle
        geo_keys = {f.name for f in dataclasses.fields(CrankGeometry)}
        comb_keys = {f.name for f in dataclasses.fields(DieselCycle)}
        unknown = set(fields) - geo_keys - comb_keys - {"include_inertia", "crankcase_pressure_Pa"}
        if unknown:
            raise ParameterError(f"{name}: unknown engine-cycle field(s) {', '.join(shown_key(k) for k in sorted(unknown))} "
                                 f"(known: {', '.join(sorted(geo_keys | comb_keys))})")
        if not 1 <= n_orders <= MAX_ORDERS:
            raise ParameterError(f"{name}.n_orders = {shown(n_orders)}: must be within [1, {MAX_ORDERS}]")
        try:
            geo = CrankGeometry(**{k: v for k, v in fields.items() if k in geo_keys})
            comb = DieselCycle(**{k: v for k, v in fields.items() if k in comb_keys})
            extra = {k: fields[k] for k in ("include_inertia", "crankcase_pressure_Pa") if k in fields}
            if pressure_csv is not None:
                cycle = EngineCycle.from_csv(pressure_csv, unit=pressure_unit, firing_tdc_deg=firing_tdc_deg,
                                             geometry=geo, speed_rpm=speed_rpm, **extra)
            else:
                cycle = EngineCycle(geometry=geo, combustion=comb, speed_rpm=speed_rpm, **extra)
            c = cycle.harmonic_coefficients(n_orders, rel_tol=1e-6)
        except (ValueError, TypeError, ArithmeticError) as e:
            raise ParameterError(f"{name}: engine cycle: {e}") from None
        src = cls(name, mean=mean, w_c=cycle.omega, orders=c["orders"], amplitudes=c["amplitudes"],
                  phases=c["phases"])
        src.cycle = cycle
        src.indicated_mean_torque = c["mean"]
        return src

    def validate(self):
        v = self.values
        n = len(v["orders"])
        if n > MAX_ORDERS:
            raise ParameterError(f"{self.name}.orders: {n} orders, more than the limit of {MAX_ORDERS}")
        if len(v["amplitudes"]) != n or (v["phases"] and len(v["phases"]) != n):
            raise ParameterError(f"{self.name}.amplitudes/phases: need one per order ({n} orders)")
        if any(k <= 0 for k in v["orders"]):
            raise ParameterError(f"{self.name}.orders: must be positive")

    def law(self, phi, w, t, p, u):
        v = self.values
        phases = v["phases"] or [0.0] * len(v["orders"])
        crank = p["w_c"] * t + p["ramp"] * t ** 2 / 2
        series = HarmonicSum.of(crank, v["orders"], v["amplitudes"], phases)
        if series is None:      # orders without a common step: one cos each
            series = sum(A * sp.cos(k * crank + ph) for k, A, ph in zip(v["orders"], v["amplitudes"], phases))
        T = p["mean"] + series
        return Law(tau=-T, power_in=T * w, outputs={"torque": T})
