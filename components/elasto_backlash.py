"""Backlash connected in series to a linear spring and damper (Modelica.Mechanics.Rotational.
Components.ElastoBacklash, its law).  With phi_diff = phi_rel - phi_rel0, the half gap b/2, and in
contact the spring torque tau_c = c (phi_diff -+ b/2) and the damper torque tau_d = d w_rel:

  tau = 0                                          for |phi_diff| <= b/2 (free in the gap)
      = 0 if tau_c + tau_d <= 0 else tau_c + min(tau_c, tau_d)    beyond +b/2
      = 0 if tau_c + tau_d >= 0 else tau_c + max(tau_c, tau_d)    beyond -b/2
      = tau_c + tau_d with tau_c = c phi_diff      for b <= 1e-10 rad (a spring-damper)

so the damper never pulls the flanks together and never pushes harder than the spring: the torque
is continuous at contact (zero at the flank).  tau is the torque on flange_b, phi_rel = phi_b -
phi_a.  Entering and leaving the flanks, the damper cut (tau_c + tau_d = 0) and the switch of the
limit (tau_c = tau_d) are events.  ElastoBacklash2 (components/elasto_backlash2.py) is Modelica's
variant whose torque jumps to d w_rel at contact.

The loss power is tau w_rel minus the spring's power in contact, so the energy balance closes:
min(tau_c, tau_d) w_rel while pushing, as in Modelica, and the spring energy left when the
flanks separate faster than the spring relaxes (tau = 0 while tau_c != 0; Modelica's lossPower
counts 0 there).
"""
import sympy as sp

from .base import NONNEG, POSITIVE, Law, ParamSpec, PartialCompliant

#: Modelica's bEps: a smaller backlash is none (the component is a spring-damper)
MIN_BACKLASH = 1e-10


class ElastoBacklash(PartialCompliant):
    DOC = ("Backlash b (total gap) in series with a spring c and damper d (Modelica's ElastoBacklash): no torque "
           "in the gap; in contact tau_c + min(tau_c, tau_d) with tau_c = c*(phi_diff -+ b/2), tau_d = d*w_rel, "
           "continuous at contact and never pulling; phi_diff = phi_rel - phi_rel0.")
    SYMBOL = "spring_damper"
    PARAMS = {
        "c": ParamSpec("N*m/rad", doc="spring constant", **POSITIVE),
        "d": ParamSpec("N*m*s/rad", 0.0, "damping constant", **NONNEG),
        "b": ParamSpec("rad", 0.0, "total backlash", **NONNEG),
        "phi_rel0": ParamSpec("rad", 0.0, "unstretched spring angle"),
    }
    OUTPUTS = {"phi_diff": "rad", "loss_power": "W"}

    @staticmethod
    def contact_torque(tau_c, tau_d):
        """The torque in contact on the +b/2 side (the -b/2 side is its mirror image)."""
        return sp.Piecewise((0, tau_c + tau_d <= 0), (tau_c + sp.Min(tau_c, tau_d), True))

    def limit_events(self, tau_c_b, tau_c_a, tau_d) -> dict:
        return {"limit_b": tau_c_b - tau_d, "limit_a": tau_c_a - tau_d}

    def law(self, phi_rel, w_rel, phi_a, t, p):
        c, d, half = p["c"], p["d"], p["b"] / 2
        diff = phi_rel - p["phi_rel0"]
        tau_d = d * w_rel
        tc_b, tc_a = c * (diff - half), c * (diff + half)
        none = sp.Abs(p["b"]) <= MIN_BACKLASH
        pieces = [(c * diff + tau_d, c * diff, none),
                  (self.contact_torque(tc_b, tau_d), tc_b, diff > half),
                  (-self.contact_torque(-tc_a, -tau_d), tc_a, diff < -half)]
        tau = sp.Piecewise(*[(torque, cond) for torque, _, cond in pieces], (0, True))
        loss = sp.Piecewise(*[((torque - spring) * w_rel, cond) for torque, spring, cond in pieces], (0, True))
        potential = sp.Piecewise((c * diff ** 2 / 2, none), (c * (diff - half) ** 2 / 2, diff > half),
                                 (c * (diff + half) ** 2 / 2, diff < -half), (0, True))
        events = {"contact_b": diff - half, "contact_a": diff + half, "cut_b": tc_b + tau_d, "cut_a": tc_a + tau_d,
                  **self.limit_events(tc_b, tc_a, tau_d)}
        return Law(tau=tau, loss_power=loss, potential=potential, events=events, outputs={"phi_diff": diff})
