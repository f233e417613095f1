"""Clutch based on Coulomb friction, driven by a normalised normal force (Modelica.Mechanics.
Rotational.Components.Clutch; named FrictionClutch here, since Clutch is the paper's damper).

With fn = fn_max * f_normalized (free, no torque, for fn <= 0) and mu(w) the table mu_pos
interpolated at |w_rel|:
  slipping:  tau = sign(w_rel) * cgeo * fn * mu(|w_rel|)
  stuck:     w_rel = 0 and |tau| <= peak * cgeo * fn * mu(0)   (the breakaway torque)
tau is the friction torque on flange_b (Modelica's clutch.tau; the output <name>.friction_torque),
w_rel = flange_b.w - flange_a.w.  The stick and slip modes and the coupling with other friction
elements are resolved by the assembler (assembly/friction.py).  Modelica's "startForward" mode
(a slip that starts at the sliding torque mu(0), below the breakaway torque) is the slipping mode
from w_rel = 0 here.
"""
import sympy as sp

from .base import NONNEG, FrictionSpec, Law, ParamSpec, PartialCompliant, check_slip_table, interpolate


class FrictionClutch(PartialCompliant):
    DOC = ("Coulomb friction clutch (Modelica's Clutch): normal force fn = fn_max*f_normalized (signal port), "
           "slipping torque cgeo*fn*mu_pos(|w_rel|), stuck up to peak*cgeo*fn*mu_pos(0); free for fn <= 0.")
    SYMBOL = "friction"
    PORTS = ("flange_a", "flange_b", "f_normalized")
    PORT_KINDS = {"f_normalized": "signal"}
    PARAMS = {
        "mu_pos": ParamSpec("1", [0.0, 0.5], "friction coefficient over w_rel >= 0, rows [w_rel in rad/s, mu] "
                            "flattened", structural=True, kind=list),
        "peak": ParamSpec("1", 1.0, "breakaway peak: mu0_max = peak * mu_pos(0)", lo=1.0),
        "cgeo": ParamSpec("1", 1.0, "geometry constant (friction radius and number of surfaces)", **NONNEG),
        "fn_max": ParamSpec("N", doc="maximum normal force (at f_normalized = 1)", **NONNEG),
    }
    OUTPUTS = {"fn": "N"}
    CAPABILITIES = frozenset({"friction"})

    def validate(self):
        self.mu_rows = check_slip_table(self.name, "mu_pos", self.values["mu_pos"], "friction coefficients")

    def law(self, phi_rel, w_rel, phi_a, t, p):
        fn = p["fn_max"] * sp.Max(p["f_normalized"], 0)
        sliding = p["cgeo"] * fn * interpolate(sp.Abs(w_rel), self.mu_rows)
        breakaway = p["peak"] * p["cgeo"] * fn * interpolate(sp.Integer(0), self.mu_rows)
        return Law(tau=sp.Integer(0), friction=FrictionSpec(limit=breakaway, sliding=sliding), outputs={"fn": fn})
