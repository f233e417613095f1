"""Backlash connected in series to a linear spring and damper (Modelica.Mechanics.Rotational.
Components.ElastoBacklash, its law): with phi_diff = phi_rel - phi_rel0 and the half gap b/2,

  tau = 0                                   for |phi_diff| <= b/2 (free in the gap)
      = max(c (phi_diff - b/2) + d w_rel, 0)   beyond +b/2
      = min(c (phi_diff + b/2) + d w_rel, 0)   beyond -b/2

so the torque is continuous at contact (zero at the flank) and the damper never pulls the flanks
together.  tau is the torque on flange_b, phi_rel = phi_b - phi_a.  Entering and leaving the
flanks and the damper cut (c (.) + d w_rel = 0 in contact) are events.
"""
import sympy as sp

from .base import NONNEG, POSITIVE, Law, ParamSpec, PartialCompliant


class ElastoBacklash(PartialCompliant):
    DOC = ("Backlash b (total gap) in series with a spring c and damper d (Modelica's ElastoBacklash): no torque "
           "in the gap, c*(phi_diff -+ b/2) + d*w_rel beyond it, never pulling; phi_diff = phi_rel - phi_rel0.")
    SYMBOL = "spring_damper"
    PARAMS = {
        "c": ParamSpec("N*m/rad", doc="spring constant", **POSITIVE),
        "d": ParamSpec("N*m*s/rad", 0.0, "damping constant", **NONNEG),
        "b": ParamSpec("rad", 0.0, "total backlash", **NONNEG),
        "phi_rel0": ParamSpec("rad", 0.0, "unstretched spring angle"),
    }
    OUTPUTS = {"phi_diff": "rad", "loss_power": "W"}

    def law(self, phi_rel, w_rel, phi_a, t, p):
        c, d, half = p["c"], p["d"], p["b"] / 2
        diff = phi_rel - p["phi_rel0"]
        push_b, push_a = c * (diff - half) + d * w_rel, c * (diff + half) + d * w_rel
        tau = sp.Piecewise((sp.Max(push_b, 0), diff > half), (sp.Min(push_a, 0), diff < -half), (0, True))
        damping = sp.Piecewise((d * w_rel, (diff > half) & (push_b > 0)), (d * w_rel, (diff < -half) & (push_a < 0)),
                               (0, True))
        potential = sp.Piecewise((c * (diff - half) ** 2 / 2, diff > half), (c * (diff + half) ** 2 / 2, diff < -half),
                                 (0, True))
        return Law(tau=tau, loss_power=damping * w_rel, potential=potential,
                   events={"contact_b": diff - half, "contact_a": diff + half, "cut_b": push_b, "cut_a": push_a},
                   outputs={"phi_diff": diff})
