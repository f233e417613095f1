"""Linear torsional spring and damper (the primary-shaft segment K_t, sigma_t)."""
from .base import NONNEG, POSITIVE, Law, ParamSpec, PartialCompliant


class SpringDamper(PartialCompliant):
    DOC = "tau = k*phi_rel + d*w_rel (linear shaft segment); lossPower = d*w_rel^2."
    SYMBOL = "spring_damper"
    PARAMS = {
        "k": ParamSpec("N*m/rad", doc="torsional stiffness", **POSITIVE),
        "d": ParamSpec("N*m*s/rad", 0.0, "torsional damping", **NONNEG),
    }
    OUTPUTS = {"loss_power": "W"}

    def law(self, phi_rel, w_rel, phi_a, t, p):
        k, d = p["k"], p["d"]
        return Law(tau=k * phi_rel + d * w_rel, loss_power=d * w_rel ** 2,
                   potential=k * phi_rel ** 2 / 2)


class Spring(PartialCompliant):
    DOC = "tau = k*phi_rel (linear spring)."
    SYMBOL = "spring"
    PARAMS = {"k": ParamSpec("N*m/rad", doc="torsional stiffness", **POSITIVE)}

    def law(self, phi_rel, w_rel, phi_a, t, p):
        return Law(tau=p["k"] * phi_rel, potential=p["k"] * phi_rel ** 2 / 2)


class Damper(PartialCompliant):
    DOC = "tau = d*w_rel (linear damper); lossPower = d*w_rel^2."
    SYMBOL = "damper"
    PARAMS = {"d": ParamSpec("N*m*s/rad", doc="torsional damping", **POSITIVE)}
    OUTPUTS = {"loss_power": "W"}

    def law(self, phi_rel, w_rel, phi_a, t, p):
        return Law(tau=p["d"] * w_rel, loss_power=p["d"] * w_rel ** 2)
