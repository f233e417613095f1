"""Coulomb friction in a bearing (Modelica.Mechanics.Rotational.Components.BearingFriction).

With tau_pos(w) the table [w, tau] interpolated at |w_rel| (mirrored for w_rel < 0):
  slipping:  tau = sign(w_rel) * tau_pos(|w_rel|)
  stuck:     w_rel = 0 and |tau| <= peak * tau_pos(0)   (the breakaway torque)
tau is the friction torque on flange_b (the output <name>.friction_torque; the shaft feels -tau),
w_rel = flange_b.w - flange_a.w; lossPower = tau * w_rel.  The stick and slip modes, and the
coupling with other friction elements, are resolved by the assembler (assembly/friction.py).

Ports, and what differs from Modelica: Modelica's BearingFriction passes the shaft through
flange_a and flange_b (rigidly, phi_a = phi_b) and rubs it against its support (fixed when
useSupport = false).  Here, as for Brake, flange_a is the housing (connect a Fixed, or a carrier)
and flange_b the shaft: the stuck torque is solved for the relative speed of a compliant
element between two bodies (a state of its own), which a one-flange element to ground (such as
BearingDrag) has not.  The shaft itself is the Inertia at flange_b.  Modelica's smoothness
options are LinearSegments here (linear interpolation, extrapolated through the last two rows).
"""
import sympy as sp

from .base import FrictionSpec, Law, ParamSpec, PartialCompliant, check_slip_table, interpolate


class BearingFriction(PartialCompliant):
    DOC = ("Coulomb friction in a bearing (Modelica's BearingFriction) between the housing (flange_a) and the "
           "shaft (flange_b): slipping torque tau_pos(|w_rel|), stuck up to peak*tau_pos(0).")
    SYMBOL = "friction"
    PARAMS = {
        "tau_pos": ParamSpec("N*m", [0.0, 1.0], "sliding friction torque over w_rel >= 0, rows [w_rel in rad/s, "
                             "tau in N*m] flattened", structural=True, kind=list),
        "peak": ParamSpec("1", 1.0, "breakaway peak: the stuck limit is peak * tau_pos(0)", lo=1.0),
    }
    CAPABILITIES = frozenset({"friction"})

    def validate(self):
        self.tau_rows = check_slip_table(self.name, "tau_pos", self.values["tau_pos"], "torques")

    def law(self, phi_rel, w_rel, phi_a, t, p):
        sliding = interpolate(sp.Abs(w_rel), self.tau_rows)
        breakaway = p["peak"] * interpolate(sp.Integer(0), self.tau_rows)
        return Law(tau=sp.Integer(0), friction=FrictionSpec(limit=breakaway, sliding=sliding))
