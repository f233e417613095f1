"""Angle source driven by a signal (Modelica.Mechanics.Rotational.Sources.Position with exact = true,
without support): the flange's angle is phi = phi_ref(t) read from the signal port ``phi_ref``,
its speed and acceleration the time derivatives of the signal.  Modelica's filtered variant
(exact = false, a critically damped second-order filter) is not provided.

The angle's speed must be continuous in time (for example a Sine started a whole number of half
periods before t = 0; not a TimeTable, whose kinks are speed jumps): the bodies tied to the source
through compliant elements keep their speeds relative to it, so a speed jump would carry them
along.  Modelica's exact = true likewise needs a signal it can differentiate twice."""
import sympy as sp

from .base import PartialRigid


class Position(PartialRigid):
    DOC = ("Angle source (Modelica's Sources.Position, exact): the flange's angle is the signal phi_ref [rad] "
           "(signal port), its speed and acceleration the signal's time derivatives. Output <name>.power: the "
           "power the source delivers.")
    SYMBOL = "motion"
    PORTS = ("flange", "phi_ref")
    PORT_KINDS = {"phi_ref": "signal"}
    OUTPUTS = {"power": "W"}

    def kinematics(self, t, p, u):
        phi = sp.sympify(p["phi_ref"])
        w = sp.diff(phi, t)
        return phi, w, sp.diff(w, t)
