"""Freewheel (Modelica.Mechanics.Rotational.Components.OneWayClutch, simplified to its freewheel).

With w_rel = flange_b.w - flange_a.w (Modelica's convention):
  free-wheeling, w_rel > 0:  tau = tau_drag            (no torque with the default tau_drag = 0)
  locked, w_rel = 0:         -tau_max <= tau <= tau_drag, the torque that keeps w_rel = 0
tau is the torque on flange_b (the output <name>.friction_torque; the body at flange_b feels -tau),
so the locked freewheel transmits tau_transmitted = -tau >= -tau_drag from flange_a to flange_b
(the output <name>.tau): flange_a drives flange_b forward and never pulls it back.  A relative speed
w_rel < 0 happens only when the locked torque would exceed tau_max; the freewheel then slips at
tau = -tau_max (the lock's strength, a large number by default: in Modelica the lock is ideal).

It is a one-sided stick/slip friction (FrictionSpec with limit = tau_drag, limit_neg = tau_max):
the lock and release are the stick and slip events of the assembler's mode logic
(assembly/friction.py), coupled with any other friction element of the driveline.  What differs
from Modelica: its OneWayClutch is a freewheel in series with a plate clutch driven by a normal
force (locked only when the clutch is engaged); here the clutch part is left out (put a
FrictionClutch in series for it).
"""
import sympy as sp

from .base import NONNEG, POSITIVE, FrictionSpec, Law, ParameterError, ParamSpec, PartialCompliant


class OneWayClutch(PartialCompliant):
    DOC = ("Freewheel (Modelica's OneWayClutch without its plate clutch): with w_rel = flange_b.w - flange_a.w, "
           "free-wheeling for w_rel > 0 (torque tau_drag), locked otherwise, transmitting up to tau_max from "
           "flange_a to flange_b.")
    SYMBOL = "friction"
    PARAMS = {
        "tau_max": ParamSpec("N*m", 1e6, "largest torque the locked freewheel transmits (beyond it slips at "
                             "tau_max; default: in practice ideal)", **POSITIVE),
        "tau_drag": ParamSpec("N*m", 0.0, "drag torque while free-wheeling (and the torque it can take in the "
                              "free direction while locked)", **NONNEG),
    }
    CAPABILITIES = frozenset({"friction"})

    def validate(self):
        if self.values["tau_drag"] >= self.values["tau_max"]:
            raise ParameterError(f"{self.name}.tau_drag = {self.values['tau_drag']!r} N*m: must be below "
                                 f"tau_max = {self.values['tau_max']!r} N*m")

    def law(self, phi_rel, w_rel, phi_a, t, p):
        return Law(tau=sp.Integer(0), friction=FrictionSpec(limit=p["tau_drag"], limit_neg=p["tau_max"]))
