"""Gear with mesh efficiency (Modelica.Mechanics.Rotational.Components.LossyGear, simplified: one
constant efficiency for both directions of the power flow, no bearing friction).

flange_a.phi = ratio * flange_b.phi (as IdealGear).  With the power into the gear at flange_a,
P_a = tau_a * w_a, and at flange_b, P_b = tau_b * w_b (flange torques positive into the gear):
  driving from flange_a (P_a > 0):  -P_b = eta * P_a,  i.e. tau_b = -eta * ratio * tau_a
  driving from flange_b (P_b > 0):  -P_a = eta * P_b,  i.e. tau_a = -eta * tau_b / ratio
and the loss lossPower = P_a + P_b = (1 - eta) * (the power that drives) >= 0 (the output
<name>.loss_power).  The gear is a kinematic constraint between its two bodies (components/base.py,
PartialConstraint); which direction the power flows is decided where the torques are solved
(assembly/assembler.py, solve_constraints): the torque through the gear keeps its sign in both
cases, so exactly one is consistent, and the switch (the torque or the speed at flange_a changing
sign) is an event.

What differs from Modelica: its LossyGear reads the efficiencies and the bearing friction from a
table over the speed (lossTable: eta_mf1, eta_mf2, tau_bf1, tau_bf2) and has a locked mode, in which
a gear at rest holds the torque its friction can take (self-locking between two opposing torques
within the efficiency band).  Here eta is one constant, there is no bearing friction (put a
BearingFriction on a shaft for it), and the locked mode is missing: a gear brought to rest between
two opposing torques whose difference the efficiency cannot overcome is not held.  The two flanges
must sit on separate drivelines (as for IdealPlanetary), and the direction of the power flow may
not hinge on a stick/slip friction element coupled to the gear without compliance.
"""
from .base import ParameterError, ParamSpec, PartialConstraint


class LossyGear(PartialConstraint):
    DOC = ("Gear with mesh efficiency (Modelica's LossyGear, one constant eta, no bearing friction): "
           "flange_a.phi = ratio*flange_b.phi; the driven flange gets eta times the driving flange's power, "
           "whichever drives; lossPower = (1 - eta) * the driving power.")
    SYMBOL = "gear"
    PORTS = ("flange_a", "flange_b")
    PARAMS = {"ratio": ParamSpec("1", 1.0, "transmission ratio phi_a/phi_b (structural)", structural=True),
              "eta": ParamSpec("1", 1.0, "mesh efficiency, 0 < eta <= 1, the same in both directions of "
                               "the power flow", lo=0.0, hi=1.0, lo_open=True)}
    OUTPUTS = {"tau_flange_a": "N*m", "tau_flange_b": "N*m"}

    def validate(self):
        if self.values["ratio"] == 0:
            raise ParameterError(f"{self.name}.ratio = 0: must be non-zero")

    def constraint(self, p):
        # phi_a - ratio * phi_b = 0: lossless tau_a = -lambda, tau_b = ratio * lambda = -ratio * tau_a
        return [(self.flange_a, 1), (self.flange_b, -p["ratio"])]

    def efficiency(self, p):
        return self.flange_a, p["eta"]
