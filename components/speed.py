"""Speed source driven by a signal (Modelica.Mechanics.Rotational.Sources.Speed with exact = true,
without support): the flange turns at w = w_ref(t) read from the signal port ``w_ref``; its angle
is the integral of w_ref from t = 0 (phi(0) = 0, in closed form: the signals are piecewise
polynomials and sines of time) and its acceleration dw_ref/dt.  Modelica's filtered variant
(exact = false, a first-order filter of cut-off f_crit) is not provided.

The speed must be continuous in time (a Ramp, a TimeTable, a Sine started with phase 0, a
Constant; not a Step): the bodies tied to the source through compliant elements keep their speeds
relative to it, so a jump of w_ref would carry them along.  Modelica's exact = true likewise needs
a signal it can differentiate."""
import sympy as sp

from .base import ParameterError, PartialRigid


class Speed(PartialRigid):
    DOC = ("Speed source (Modelica's Sources.Speed, exact): the flange turns at the signal w_ref [rad/s] (signal "
           "port); its angle is the integral of w_ref from t = 0, its acceleration dw_ref/dt. Output <name>.power: "
           "the power the source delivers.")
    SYMBOL = "motion"
    PORTS = ("flange", "w_ref")
    PORT_KINDS = {"w_ref": "signal"}
    OUTPUTS = {"power": "W"}

    def kinematics(self, t, p, u):
        w = sp.sympify(p["w_ref"])
        tau = sp.Dummy("tau", real=True)
        phi = sp.piecewise_fold(sp.integrate(w.subs(t, tau), (tau, 0, t)))
        if phi.has(sp.Integral):
            raise ParameterError(f"{self.name}.w_ref: the angle of this signal has no closed form; drive a Position "
                                 f"source with the angle instead")
        return phi, w, sp.diff(w, t)
