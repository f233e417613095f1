"""Fixed: the ground, a flange held at phi = phi0."""
from .base import ParamSpec, PartialRigid


class Fixed(PartialRigid):
    DOC = "Ground: flange.phi = phi0 (rigid constraint, removes a degree of freedom)."
    SYMBOL = "ground"
    PORTS = ("flange",)
    PARAMS = {"phi0": ParamSpec("rad", 0.0, "fixed angle", structural=True)}

    def kinematics(self, t, p, u):
        return self.values["phi0"], 0, 0
