"""Ideal planetary gear (Modelica.Mechanics.Rotational.Components.IdealPlanetary): sun, carrier and
ring on one axis, ratio = z_ring / z_sun, no inertia, no loss.

  (1 + ratio) * w_carrier = w_sun + ratio * w_ring          (and so for the angles)
  tau_ring = ratio * tau_sun,   tau_carrier = -(1 + ratio) * tau_sun

(flange torques positive into the gear, Modelica's convention; the three flange powers sum to 0).
It removes one degree of freedom and merges no flanges: the assembler makes one of the three bodies
follow the other two (a body whose motion is imposed, e.g. a ring held by Fixed, never) and solves
the constraint torque tau_sun from the bodies' accelerations (components/base.py,
PartialConstraint).  What differs from Modelica: the three flanges must sit on three separate
drivelines (no compliant path between two of them other than through ground: such a loop is
refused), and every flange needs a body (an Inertia, or a Fixed) as for any flange here.
"""
from .base import ParamSpec, PartialConstraint


class IdealPlanetary(PartialConstraint):
    DOC = ("Ideal planetary gear (Modelica's IdealPlanetary): (1+ratio)*w_carrier = w_sun + ratio*w_ring, "
           "tau_ring = ratio*tau_sun, tau_carrier = -(1+ratio)*tau_sun; ratio = z_ring/z_sun.")
    SYMBOL = "gear"
    PORTS = ("sun", "carrier", "ring")
    PARAMS = {"ratio": ParamSpec("1", 2.0, "number of ring teeth / number of sun teeth, above 1",
                                 structural=True, lo=1.0, lo_open=True)}
    OUTPUTS = {"tau_sun": "N*m", "tau_carrier": "N*m", "tau_ring": "N*m"}

    def constraint(self, p):
        r = p["ratio"]
        # sum c_i phi_i = phi_sun + r phi_ring - (1 + r) phi_carrier = 0 (times -1: tau_sun = lambda)
        return [(self.sun, -1), (self.carrier, 1 + r), (self.ring, -r)]
