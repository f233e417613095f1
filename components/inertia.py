"""Inertia: a rigid rotating body, J * phi'' = flange_a.tau + flange_b.tau."""
from .base import POSITIVE, ParamSpec, PartialRigid


class Inertia(PartialRigid):
    DOC = ("Rigid body: J*phi'' = flange_a.tau + flange_b.tau. An unconnected flange carries no torque. "
           "w_start, phi_start: its start speed and angle (Modelica's w(start=...), phi(start=...)); 'free' "
           "(default): the assembler's.")
    SYMBOL = "disc"
    PORTS = ("flange_a", "flange_b")
    OPTIONAL_PORTS = ("flange_a", "flange_b")
    PARAMS = {"J": ParamSpec("kg*m^2", doc="moment of inertia", **POSITIVE),
              "w_start": ParamSpec("rad/s", "free", "start speed; 'free': the model's speed, or rigid with the "
                                   "body it is attached to", structural=True, words=("free",)),
              "phi_start": ParamSpec("rad", "free", "start angle; 'free': the assembler's (the elements "
                                     "between bodies at their start angles)", structural=True, words=("free",))}
    OUTPUTS = {"phi": "rad", "w": "rad/s", "a": "rad/s^2"}
    INERTIA = ("J", "flange_a")

    def start_speed(self):
        return None if self.values["w_start"] == "free" else self.values["w_start"]

    def start_angle(self):
        return None if self.values["phi_start"] == "free" else self.values["phi_start"]

    def rigid_links(self):
        return [(self.flange_a, self.flange_b, 1.0, f"inertia {self.name}")]
