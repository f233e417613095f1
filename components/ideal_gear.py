"""IdealGear: rigid, lossless gear, flange_a.phi = ratio * flange_b.phi (Modelica's convention)."""
from .base import ParamSpec, PartialRigid, ParameterError


class IdealGear(PartialRigid):
    DOC = "Rigid gear: flange_a.phi = ratio*flange_b.phi; torques flange_b.tau = -ratio*flange_a.tau."
    SYMBOL = "gear"
    PORTS = ("flange_a", "flange_b")
    PARAMS = {"ratio": ParamSpec("1", 1.0, "transmission ratio phi_a/phi_b (structural)", structural=True)}

    def validate(self):
        if self.values["ratio"] == 0:
            raise ParameterError(f"{self.name}.ratio = 0: must be non-zero")

    def rigid_links(self):
        ratio = self.values["ratio"]
        return [(self.flange_a, self.flange_b, ratio, f"ideal gear {self.name} (ratio {ratio:g})")]
