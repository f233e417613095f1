"""Two-stage hysteretic clutch damper (Kim & Singh, the paper's Eq. 4 as intended; docs/model_notes.md).

With theta = phi_a - phi_b (flywheel minus first pinion, the paper's theta_c) the transmitted
torque is T_c = T_el(theta) + (H/2) sgn(theta'), where
  T_el = k_c1*theta                                  for |theta| < phi
       = sgn(theta)*k_c1*phi + k_c2*(theta - sgn(theta)*phi)   beyond,
and H = H_1 in the first stage, H_2 in the second.

Two formulations of the one law:
- ``smooth`` (the paper): every sgn replaced by xi(x, sigma) = (2/pi) atan(sigma x), in the form
  T_c = k_c2 th + (k_c2-k_c1)/2 [(th-phi) xi(th-phi) - (th+phi) xi(th+phi)]
        + xi(th') [H_2/2 - (H_2-H_1)/4 (xi(th+phi) - xi(th-phi))].
- ``stickslip``: sharp stages (events at theta = +-phi) and a Coulomb friction of limit H/2 with
  stick/slip modes resolved by the assembler (FrictionSpec).
"""
import math

import sympy as sp

from .base import NONNEG, POSITIVE, FrictionSpec, Law, ParameterError, ParamSpec, PartialCompliant, xi


class Clutch(PartialCompliant):
    DOC = ("Two-stage clutch damper: stiffness k_c1 for |theta|<phi, k_c2 beyond (continuous), "
           "hysteresis torque (H/2)*sgn(theta') with H=H_1 (stage 1) or H_2 (stage 2); "
           "theta = flange_a.phi - flange_b.phi.")
    SYMBOL = "clutch"
    PARAMS = {
        "k_c1": ParamSpec("N*m/rad", doc="first-stage stiffness", **POSITIVE),
        "k_c2": ParamSpec("N*m/rad", doc="second-stage stiffness", **POSITIVE),
        "phi": ParamSpec("rad", doc="transition angle between the stages", **POSITIVE),
        "H_1": ParamSpec("N*m", 0.0, "first-stage hysteresis (full width of the loop)", **NONNEG),
        "H_2": ParamSpec("N*m", 0.0, "second-stage hysteresis (full width of the loop)", **NONNEG),
        "sigma": ParamSpec("1", 1e6, "smoothing of sgn in the smooth formulation, xi = 2/pi atan(sigma x)",
                           **POSITIVE),
        "formulation": ParamSpec("", "smooth", "smooth (paper, xi-smoothed) or stickslip (modes + events)",
                                 structural=True, choices=("smooth", "stickslip"), kind=str),
    }
    OUTPUTS = {"theta": "rad", "stage": "1", "loss_power": "W", "friction_torque": "N*m"}
    CAPABILITIES = frozenset({"friction", "smoothing"})

    def smoothed(self):
        return self.values["formulation"] == "smooth"

    def validate(self):
        if self.values["phi"] >= math.pi:
            raise ParameterError(f"{self.name}.phi = {self.values['phi']!r} rad: a transition angle "
                                 f"beyond pi is not a clutch damper, allowed (0, pi)")

    def state_atol(self):
        # the smoothed friction switches within 1/sigma of zero slip speed: the error control must
        # resolve the slip speed well below that, or stick phases are left at random (docs/model_notes.md, Numerics)
        if self.smoothed():
            return 1e-9, 0.1 / self.values["sigma"]
        return 1e-9, 1e-6

    def elastic(self, th, p):
        """T_el(theta) and its potential, sharp (used by the stick/slip formulation)."""
        k1, k2, ph = p["k_c1"], p["k_c2"], p["phi"]
        t_el = sp.Piecewise((k1 * th, sp.Abs(th) <= ph),
                            (k1 * ph + k2 * (th - ph), th > ph),
                            (-k1 * ph + k2 * (th + ph), True))
        pot = sp.Piecewise((k1 * th ** 2 / 2, sp.Abs(th) <= ph),
                           (k1 * ph ** 2 / 2 + k1 * ph * (sp.Abs(th) - ph) + k2 * (sp.Abs(th) - ph) ** 2 / 2, True))
        return t_el, pot

    def law(self, phi_rel, w_rel, phi_a, t, p):
        th, thd = -phi_rel, -w_rel          # theta_c = phi_a - phi_b
        k1, k2, ph, H1, H2, sg = p["k_c1"], p["k_c2"], p["phi"], p["H_1"], p["H_2"], p["sigma"]
        if self.smoothed():
            t_c = (k2 * th + (k2 - k1) / 2 * ((th - ph) * xi(th - ph, sg) - (th + ph) * xi(th + ph, sg))
                   + xi(thd, sg) * (H2 / 2 - (H2 - H1) / 4 * (xi(th + ph, sg) - xi(th - ph, sg))))
            hyst = xi(thd, sg) * (H2 / 2 - (H2 - H1) / 4 * (xi(th + ph, sg) - xi(th - ph, sg)))
            _, pot = self.elastic(th, p)
            return Law(tau=-t_c, loss_power=hyst * thd, potential=pot,
                       outputs={"theta": th, "stage": sp.Piecewise((1, sp.Abs(th) <= ph), (2, True))})
        t_el, pot = self.elastic(th, p)
        limit = sp.Piecewise((H1 / 2, sp.Abs(th) <= ph), (H2 / 2, True))
        # tau = -T_c(theta, theta') ; the friction part enters as +F on tau (opposes w_rel)
        return Law(tau=-t_el, potential=pot, friction=FrictionSpec(limit=limit),
                   events={"stage_pos": th - ph, "stage_neg": th + ph},
                   outputs={"theta": th, "stage": sp.Piecewise((1, sp.Abs(th) <= ph), (2, True))})
