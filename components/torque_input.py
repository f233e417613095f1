"""A torque on a flange taken from external inputs (the causal side of a cut, FMU inputs).

``coupling = "linearized"`` adds the other side's linearization at the cut, so that a
co-simulation master can hand over a stiff interface element without seeing its stiffness
only once per communication step: the applied torque is

    u = tau + stiffness * (phi_ref - phi) + damping * (w_ref - w)

where tau is the other side's torque evaluated at the reference motion (phi_ref, w_ref) and
stiffness/damping are minus its partial derivatives with respect to that motion (outputs
``<motion input>.stiffness`` / ``.damping`` of the other part, see MotionInput).  With
stiffness = damping = 0 (their start values) it is the plain torque input.

The linearized coupling also takes an added inertia (inputs ``<name>.inertia``, ``<name>.a_ref``):
the other side's torque to first order in the flange's acceleration a,

    u = tau + stiffness * (phi_ref - phi) + damping * (w_ref - w) + inertia * (a_ref - a),

so a body rigidly held by a stuck clutch on the other side (its inertia handed over as
``<motion input>.inertia``) moves with the joined inertia inside the step (the assembler adds
``inertia`` to the body's own; see MotionInput, acceleration='joined').  0 (the start value): none.
Output ``<name>.load``: the torque the rest of its part applies to the body (linearized coupling).

``slip_monitor = "input"`` (linearized coupling) takes the speed of the body across the cut that a
stuck element there would hold this flange to (input ``<name>.w_other``) and integrates the slip
s = w_other - w twice: states ``<name>.slip`` = integral of s and ``<name>.slip_abs`` = integral
of |s|.  Over a communication step they differ in magnitude only when the slip turned
round inside it, which a master sees at the step's end although both ends slip the same way
(a short lock-up the other side missed).
"""
from .base import Law, ParamSpec, ParameterError, PartialOneFlange


class TorqueInput(PartialOneFlange):
    DOC = ("External torque input on the flange (body feels +u): u = tau, or with coupling='linearized' "
           "u = tau + stiffness*(phi_ref - phi) + damping*(w_ref - w) + inertia*(a_ref - a) from inputs of "
           "those names (the inertia term: the other side's inertia, added to the body's own).")
    SYMBOL = "torque"
    PARAMS = {
        "start": ParamSpec("N*m", 0.0, "start value of the input", structural=True),
        "coupling": ParamSpec("", "plain", "plain (u = tau) or linearized (tau plus the other side's "
                              "stiffness and damping about a reference motion)", structural=True,
                              choices=("plain", "linearized"), kind=str),
        "slip_monitor": ParamSpec("", "none", "none, or input (linearized coupling: input <name>.w_other, the "
                                  "speed of the body across the cut, and the slip quadratures <name>.slip and "
                                  ".slip_abs a master watches for a slip reversal inside a step)",
                          structural=True, choices=("none", "input"), kind=str),
    }
    OUTPUTS = {"torque": "N*m", "power": "W", "load": "N*m"}

    def inputs(self):
        n = self.name
        out = [(f"{n}.tau", "N*m", self.values["start"])]
        if self.values["coupling"] == "linearized":
            out += [(f"{n}.phi_ref", "rad", 0.0), (f"{n}.w_ref", "rad/s", 0.0),
                    (f"{n}.stiffness", "N*m/rad", 0.0), (f"{n}.damping", "N*m*s/rad", 0.0),
                    (f"{n}.inertia", "kg*m^2", 0.0), (f"{n}.a_ref", "rad/s^2", 0.0)]
            if self.values["slip_monitor"] == "input":
                out.append((f"{n}.w_other", "rad/s", 0.0))
        return out

    def other_speed(self, u):
        """slip_monitor='input': the speed of the body across the cut (the slip quadratures' input), else None."""
        return u[f"{self.name}.w_other"] if self.values["slip_monitor"] == "input" else None

    def validate(self):
        if self.values["slip_monitor"] == "input" and self.values["coupling"] != "linearized":
            raise ParameterError(f"{self.name}.slip_monitor: 'input' needs coupling='linearized'")

    def added_inertia(self, u):
        """(inertia [kg*m^2], a_ref [rad/s^2]) the assembler adds at the flange (the term
        inertia*(a_ref - a) of the applied torque), or None (coupling='plain')."""
        if self.values["coupling"] != "linearized":
            return None
        return u[f"{self.name}.inertia"], u[f"{self.name}.a_ref"]

    def law(self, phi, w, t, p, u):
        n = self.name
        T = u[f"{n}.tau"]
        if self.values["coupling"] == "linearized":
            T = T + u[f"{n}.stiffness"] * (u[f"{n}.phi_ref"] - phi) + u[f"{n}.damping"] * (u[f"{n}.w_ref"] - w)
        return Law(tau=-T, power_in=T * w, outputs={"torque": T})
