"""Bearing drag on an idling gear: a torque opposing rotation.

T_drag = T_0 * xi(w, sigma) + c_v * w   (xi(x, sigma) = 2/pi atan(sigma x), a smoothed sgn)

T_0 is the speed-independent (load/seal) part, constant as in the paper; c_v the optional
viscous part [N*m*s/rad], the linearisation of the SKF speed-dependent drag around the operating
speed. The body feels -T_drag; lossPower = T_drag * w.
"""
from .base import NONNEG, POSITIVE, Law, ParamSpec, PartialOneFlange, xi


class BearingDrag(PartialOneFlange):
    DOC = "Drag torque opposing rotation: T = T_0*xi(w, sigma) + c_v*w; lossPower = T*w."
    SYMBOL = "drag"
    PARAMS = {
        "T_0": ParamSpec("N*m", 0.0, "constant drag torque", **NONNEG),
        "c_v": ParamSpec("N*m*s/rad", 0.0, "viscous drag coefficient", **NONNEG),
        "sigma": ParamSpec("s/rad", 1e3, "smoothing of sgn(w)", **POSITIVE),
    }
    OUTPUTS = {"loss_power": "W"}

    def law(self, phi, w, t, p, u):
        T = p["T_0"] * xi(w, p["sigma"]) + p["c_v"] * w
        return Law(tau=T, loss_power=T * w)
