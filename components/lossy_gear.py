"""Gear with mesh efficiency and bearing friction, stuck or rolling
(Modelica.Mechanics.Rotational.Components.LossyGear with one row of its lossTable).

flange_a.phi = ratio * flange_b.phi.  With flange torques positive into the gear (Modelica's
convention) the torque balance is

    flange_b.tau = -ratio * (flange_a.tau - tau_loss)

and tau_loss is Modelica's, referred to flange_a, with w_a the speed of flange_a:

    rolling forward (w_a > 0):   tau_eta = flange_a.tau - tau_bf_a
        tau_eta >= 0 (flange_a drives):  tau_loss = (1 - eta_mf1) * flange_a.tau + tau_bf1
        tau_eta <  0 (flange_b drives):  tau_loss = (1 - 1/eta_mf2) * flange_a.tau + tau_bf2
    rolling backward (w_a < 0):  tau_eta = flange_a.tau + tau_bf_a
        tau_eta >= 0 (flange_b drives):  tau_loss = (1 - 1/eta_mf2) * flange_a.tau - tau_bf2
        tau_eta <  0 (flange_a drives):  tau_loss = (1 - eta_mf1) * flange_a.tau - tau_bf1
    stuck (w_a = 0):  tau_loss is the torque that holds the gear at rest, as long as it lies
        between the backward and the forward loss at w_a = 0 (the losses above at that flange
        torque): the gear locks between two opposing torques its losses cannot overcome.

tau_bf_a, the bearing friction on flange_a's side, follows from tau_bf1 = eta_mf1 tau_bf_a +
tau_bf_b/ratio and tau_bf2 = tau_bf_a/eta_mf2 + tau_bf_b/ratio (half of tau_bf1 when both
efficiencies are 1).  lossPower = tau_loss * w_a >= 0 (the output <name>.loss_power, the sum of the
flange powers); <name>.loss_torque is tau_loss.

The gear is a kinematic constraint between its two bodies (components/base.py, PartialConstraint)
and a stick/slip element of the assembler (assembly/friction.py) whose slip speed is w_a: the
stuck and rolling modes, the exact rest while stuck and the events are the friction elements'.
The quadrant while rolling is solved with the torques (assembly/assembler.py, solve_constraints):
the torque through the gear keeps its sign in both candidates, so exactly one is consistent, and
its change is an event.

What differs from Modelica: the efficiencies and bearing friction are constants (one row of the
lossTable, no dependence on |w_a|); the gear has no support flange (it is fixed to ground); the
two flanges must sit on separate drivelines (as for IdealPlanetary), one lossy gear per rigid
train, and the quadrant may not hinge on a stick/slip friction element coupled to the gear without
compliance.  The stuck mode needs the speed of flange_a to be proportional to one free body's
speed state (a rigid train of bodies and constraints); where it is not (imposed by a source, or
tied to one through a compliant element) the gear has no stuck mode and rolls in the direction of
that speed, with an event where it changes sign (at rest under bearing friction it may then
chatter).  A model with a LossyGear
measures its free bodies absolutely (rest is at zero speed): experiment.speed is their start speed.
"""
from .base import GearLosses, ParameterError, ParamSpec, PartialConstraint

_EFFICIENCY = dict(lo=0.0, hi=1.0, lo_open=True)


class LossyGear(PartialConstraint):
    DOC = ("Gear with mesh efficiency and bearing friction, stuck or rolling (Modelica's LossyGear, one row of its "
           "lossTable): flange_a.phi = ratio*flange_b.phi, flange_b.tau = -ratio*(flange_a.tau - tau_loss); rolling, "
           "tau_loss by the direction and the driving flange (eta_mf1, tau_bf1 while flange_a drives; eta_mf2, "
           "tau_bf2 while flange_b drives); at rest it is stuck while the torque it holds lies within the losses of "
           "both directions. lossPower = tau_loss * w_a.")
    SYMBOL = "gear"
    PORTS = ("flange_a", "flange_b")
    PARAMS = {"ratio": ParamSpec("1", 1.0, "transmission ratio phi_a/phi_b (structural)", structural=True),
              "eta_mf1": ParamSpec("1", 1.0, "mesh efficiency while flange_a drives, 0 < eta_mf1 <= 1", **_EFFICIENCY),
              "eta_mf2": ParamSpec("1", 1.0, "mesh efficiency while flange_b drives, 0 < eta_mf2 <= 1", **_EFFICIENCY),
              "tau_bf1": ParamSpec("N*m", 0.0, "bearing friction at flange_a while flange_a drives "
                                   "(|tau_bf_a*eta_mf1 + tau_bf_b/ratio|)", lo=0.0),
              "tau_bf2": ParamSpec("N*m", 0.0, "bearing friction at flange_a while flange_b drives "
                                   "(|tau_bf_a/eta_mf2 + tau_bf_b/ratio|)", lo=0.0)}
    OUTPUTS = {"tau_flange_a": "N*m", "tau_flange_b": "N*m", "loss_torque": "N*m"}

    def validate(self):
        v = self.values
        if v["ratio"] == 0:
            raise ParameterError(f"{self.name}.ratio = 0: must be non-zero")
        if v["eta_mf1"] == 1 and v["eta_mf2"] == 1 and v["tau_bf1"] != v["tau_bf2"]:
            raise ParameterError(f"{self.name}.tau_bf2 = {v['tau_bf2']!r}: with both efficiencies 1 the bearing friction "
                                 f"cannot depend on the driving flange; make it tau_bf1 = {v['tau_bf1']!r}")

    def constraint(self, p):
        # phi_a - ratio * phi_b = 0: lossless tau_a = -lambda, tau_b = ratio * lambda = -ratio * tau_a
        return [(self.flange_a, 1), (self.flange_b, -p["ratio"])]

    def losses(self, p):
        return GearLosses(self.flange_a, p["eta_mf1"], p["eta_mf2"], p["tau_bf1"], p["tau_bf2"])
