"""Torque source driven by a signal (Modelica.Mechanics.Rotational.Sources.Torque, without support):
the flange's body is driven by the torque tau [N*m] read from the signal port ``tau``."""
from .base import Law, PartialOneFlange


class Torque(PartialOneFlange):
    DOC = "Torque source: the body at the flange is driven by the signal tau [N*m] (signal port)."
    SYMBOL = "torque"
    PORTS = ("flange", "tau")
    PORT_KINDS = {"tau": "signal"}
    OUTPUTS = {"torque": "N*m", "power": "W"}

    def law(self, phi, w, t, p, u):
        T = p["tau"]
        return Law(tau=-T, power_in=T * w, outputs={"torque": T})
