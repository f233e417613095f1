"""Kinematic sources: a flange whose motion is imposed (removes a degree of freedom).

PrescribedSpeed: w(t) = w0 + sum_k dw_k sin(k w_c t + phase_k) (a pinion speed fluctuation as in
the one-pair rattle model), angle and acceleration from the same expression.  With ``ramp`` the
crank angle is theta_c = w_c t + ramp t^2/2, the mean speed w0 + ramp t, and each order's angle
amplitude dw_k / (k w_c) is kept, so its speed amplitude grows with the crank speed (a run-up).
MotionInput: angle and speed taken from external inputs (FMU cut interfaces); the assembler
gives it the outputs of the torque on it and that torque's linearization (for co-simulation).
"""
import sympy as sp

from .base import ParameterError, ParamSpec, PartialRigid, POSITIVE


class PrescribedSpeed(PartialRigid):
    DOC = ("Imposed motion w(t) = w0 + sum_k dw_k sin(k*w_c*t + phase_k), phi(0) = 0; ramp > 0: a run-up (mean "
           "and crank speed rise by ramp*t, each order's angle amplitude kept). Output <name>.power: "
           "the power the source delivers (counted in the energy balance).")
    SYMBOL = "motion"
    PORTS = ("flange",)
    PARAMS = {
        "w0": ParamSpec("rad/s", doc="mean speed"),
        "w_c": ParamSpec("rad/s", doc="crank speed that defines the orders (at t = 0)", **POSITIVE),
        "ramp": ParamSpec("rad/s^2", 0.0, "acceleration of the mean and the crank speed (a run-up)", lo=-1e5, hi=1e5),
        "orders": ParamSpec("1", [], "orders", structural=True, kind=list),
        "amplitudes": ParamSpec("rad/s", [], "speed amplitude of each order", structural=True, kind=list),
        "phases": ParamSpec("rad", [], "phase of each order", structural=True, kind=list),
    }
    OUTPUTS = {"power": "W"}
    CAPABILITIES = frozenset({"periodic_motion"})

    def periodic_speed(self):
        v = self.values
        phases = v["phases"] or [0.0] * len(v["orders"])
        return v["w_c"], list(zip(v["orders"], v["amplitudes"], phases))

    def validate(self):
        v = self.values
        if len(v["amplitudes"]) != len(v["orders"]) or (v["phases"] and len(v["phases"]) != len(v["orders"])):
            raise ParameterError(f"{self.name}.amplitudes/phases: need one per order")

    def kinematics(self, t, p, u):
        v = self.values
        phases = v["phases"] or [0.0] * len(v["orders"])
        crank = p["w_c"] * t + p["ramp"] * t ** 2 / 2
        phi = (p["w0"] * t + p["ramp"] * t ** 2 / 2 + sum(dw / (k * p["w_c"]) * (sp.cos(ph) - sp.cos(k * crank + ph))
                                                        for k, dw, ph in zip(v["orders"], v["amplitudes"], phases)))
        w = sp.diff(phi, t)
        return phi, w, sp.diff(w, t)


class MotionInput(PartialRigid):
    DOC = ("Imposed motion from inputs <name>.phi and <name>.w (the causal side of a cut); with "
           "acceleration='input' also <name>.a. Without it the assembler keeps it a boundary: elements attached "
           "to it see its angle and speed, no state needs its acceleration. With it the boundary roots the "
           "state tree like a prescribed speed: an element attached to it gets relative states, so a stick/slip "
           "friction there keeps exact stick phases (its body then follows the input). "
           "acceleration='joined': the same, and a stuck friction element's torque is solved for its body joined "
           "to the body across the cut (inertia leader_inertia, input <name>.tau_load: the torque the rest of "
           "its part applies to that body), with outputs <name>.inertia (the inertia a stuck element holds at the cut) "
           "and <name>.a_ref (the joined acceleration) for a TorqueInput's added inertia. "
           "Outputs: <name>.tau (torque on the boundary) and its linearization <name>.stiffness, .damping "
           "(minus its derivatives by the inputs) and .tau_rate (its slope with the inputs frozen); "
           "<name>.power with an acceleration input.")
    SYMBOL = "motion"
    PORTS = ("flange",)
    PARAMS = {
        "acceleration": ParamSpec("", "none", "none (angle and speed inputs), input (also the acceleration, "
                                  "input <name>.a: exact stick/slip next to the boundary) or joined (also the "
                                  "torque the body across the cut feels: a stuck element there is solved for the "
                                  "two bodies joined)", structural=True,
                                  choices=("none", "input", "joined"), kind=str),
        "leader_inertia": ParamSpec("kg*m^2", 1.0, "acceleration='joined': the inertia of the body across the cut",
                                    **POSITIVE),
    }
    OUTPUTS = {"tau": "N*m", "stiffness": "N*m/rad", "damping": "N*m*s/rad", "tau_rate": "N*m/s", "power": "W",
               "inertia": "kg*m^2", "a_ref": "rad/s^2"}
    CAPABILITIES = frozenset({"cut"})

    @property
    def exact_acceleration(self) -> bool:
        return self.values["acceleration"] != "none"

    def motion_inputs(self):
        return f"{self.name}.phi", f"{self.name}.w"

    def acceleration_input(self) -> str | None:
        """The name of the acceleration input, if it has one."""
        return f"{self.name}.a" if self.exact_acceleration else None

    def joined(self, p, u):
        """acceleration='joined': (leader inertia, the torque on the leader from the rest of its part), else None."""
        if self.values["acceleration"] != "joined":
            return None
        return p["leader_inertia"], u[f"{self.name}.tau_load"]

    def inputs(self):
        phi, w = self.motion_inputs()
        a = self.acceleration_input()
        out = [(phi, "rad", 0.0), (w, "rad/s", 0.0)] + ([(a, "rad/s^2", 0.0)] if a else [])
        if self.values["acceleration"] == "joined":
            out.append((f"{self.name}.tau_load", "N*m", 0.0))
        return out

    def kinematics(self, t, p, u):
        phi, w = self.motion_inputs()
        a = self.acceleration_input()
        return u[phi], u[w], (u[a] if a else sp.nan)
