"""Gear mesh with backlash, time-varying helical mesh stiffness and oil-squeeze damping.

flange_a is the pinion (P), flange_b the wheel (S). Relative coordinate (paper Eq. 2):
    dtheta = phi_S - phi_P * r_P / r_S,   s = r_S * dtheta  (line of action, m).
s = -b is contact on the drive flanks, s = +b on the coast flanks (b = half the backlash).
Force on the wheel along s (docs/model_notes.md, the intended Eq. 5):
    contact |s| >= b:  F = -K(phi_P) * (s - b sgn s)     [optional damping that never pulls]
    gap     |s| <  b:  F = -S(max(x, h_min)) * s'        x = b - s if s' > 0 else b + s
The wheel gets +F r_S and the pinion -F r_P.

Mesh stiffness (Cai, Eq. 6): the sum over the tooth pairs in contact of
    k_p exp(C_a |(psi - eps Theta/2) / (1.125 eps_alpha Theta)|^3),  psi in [0, eps Theta),
Theta = 2 pi / z_P, a new pair entering every Theta.

Oil squeeze (Eq. 13, the exact integral of the Reynolds pressure Eq. 12 over (-a, a)):
    S(x) = 3 R^(3/2) mu Z [a (a^2 - R x) sqrt(R x) + (a^2 + R x)^2 atan(a / sqrt(R x))]
           / (x^(3/2) (a^2 + R x)^2)
"""
from __future__ import annotations

import math

import sympy as sp

from .base import NONNEG, POSITIVE, Constructor, Law, ParameterError, ParamSpec, PartialCompliant, Wrap

# ISO 6336-1 mean mesh stiffness per unit face width, c_gamma ~ 20 N/(mm um)
C_GAMMA_ISO = 20.0e9   # N/m^2

#: the keys of GearMesh.from_gear_data (the paper's Table 2), SI units
GEAR_DATA = {
    "z_P": ParamSpec("1", doc="pinion tooth count", kind=int),
    "z_S": ParamSpec("1", doc="wheel tooth count", kind=int),
    "pressure_angle": ParamSpec("rad", doc="transverse pressure angle"),
    "face_width_P": ParamSpec("m", doc="pinion face width"),
    "face_width_S": ParamSpec("m", doc="wheel face width"),
    "eps_alpha": ParamSpec("1", doc="transverse contact ratio"),
    "eps": ParamSpec("1", doc="total contact ratio"),
    "backlash": ParamSpec("m", doc="backlash along the line of action (b = backlash / 2)"),
    "pitch_radius_P": ParamSpec("m", doc="pinion pitch radius (default module * z_P / 2)"),
    "pitch_radius_S": ParamSpec("m", doc="wheel pitch radius (default module * z_S / 2)"),
    "module": ParamSpec("m", doc="transverse module (with addendum: checks the contact ratios)"),
    "helix_angle": ParamSpec("rad", doc="helix angle (checks eps; enters only through the contact ratios)"),
    "addendum": ParamSpec("m", doc="addendum of both gears (with module: checks the contact ratios)"),
    "tooth_height": ParamSpec("m", doc="tooth height, bounds the oil film a (default 2.25 * module)"),
    "c_gamma": ParamSpec("N/m^2", C_GAMMA_ISO, "mean mesh stiffness per face width (ISO 6336-1), gives k_p"),
    "C_a": ParamSpec("1", -1.8, "Cai's shape coefficient"),
    "k_p": ParamSpec("N/m", doc="pair stiffness at the pitch point (default from c_gamma)"),
}


def squeeze_coefficient(x, mu, a, Z, R):
    """S(x) of Eq. 13 [N*s/m] as a sympy expression (x the film gap in m)."""
    rx = R * x
    srx = sp.sqrt(rx)
    return (3 * R ** sp.Rational(3, 2) * mu * Z * (a * (a ** 2 - rx) * srx + (a ** 2 + rx) ** 2 * sp.atan(a / srx))
            / (x ** sp.Rational(3, 2) * (a ** 2 + rx) ** 2))


_sx, _smu, _sa, _sZ, _sR = sp.symbols("x mu a Z R", positive=True)
#: numpy evaluation of the same expression, S(x, mu, a, Z, R)
squeeze_coefficient_numeric = sp.lambdify((_sx, _smu, _sa, _sZ, _sR),
                                          squeeze_coefficient(_sx, _smu, _sa, _sZ, _sR), "numpy")


def pair_stiffness_shape(u, eps, eps_alpha, C_a):
    """Cai's single-pair stiffness / k_p at meshing phase u = psi/Theta in [0, eps)."""
    return math.exp(C_a * abs((u - eps / 2) / (1.125 * eps_alpha)) ** 3)


def mean_stiffness_factor(eps, eps_alpha, C_a):
    """Mean mesh stiffness / k_p over one pitch = integral of the pair shape over [0, eps)."""
    from scipy.integrate import quad        # here: importing the component must not load scipy (0.4 s)
    return quad(pair_stiffness_shape, 0.0, eps, args=(eps, eps_alpha, C_a))[0]


def contact_ratios(z_P, z_S, module, addendum, pressure_angle, helix_angle, r_P, r_S, face_width):
    """(eps_alpha, eps) of an external pair from its geometry (standard involute formulas; module
    transverse, addendum equal on both gears, centre distance r_P + r_S)."""
    rb1, rb2 = r_P * math.cos(pressure_angle), r_S * math.cos(pressure_angle)
    ra1, ra2 = r_P + addendum, r_S + addendum
    pb = math.pi * module * math.cos(pressure_angle)
    eps_a = (math.sqrt(ra1 ** 2 - rb1 ** 2) + math.sqrt(ra2 ** 2 - rb2 ** 2)
             - (r_P + r_S) * math.sin(pressure_angle)) / pb
    if helix_angle is None:
        return eps_a, None
    eps_b = face_width * math.sin(helix_angle) / (math.pi * module * math.cos(helix_angle))
    return eps_a, eps_a + eps_b


def _check_contact_ratios(name, z_P, z_S, module, addendum, alpha, beta, r_P, r_S, width, eps_alpha, eps, tol=0.1):
    """The given contact ratios must agree with the tooth geometry within 10 % (the paper's Table 2
    agrees within 1.3 %)."""
    if module is None or addendum is None:
        return
    for key, val in (("module", module), ("addendum", addendum)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ParameterError(f"{name}.{key} = {val!r}: must be a positive number")
    if abs(r_P - module * z_P / 2) > 0.05 * r_P or abs(r_S - module * z_S / 2) > 0.05 * r_S:
        raise ParameterError(f"{name}.module = {module!r} m: inconsistent with the tooth counts and pitch radii "
                             f"(m z/2 = {module * z_P / 2:.5g}, {module * z_S / 2:.5g} m)")
    try:
        ea, et = contact_ratios(z_P, z_S, module, addendum, alpha, beta, r_P, r_S, width)
    except (ValueError, OverflowError):          # no contact (sqrt of a negative), or far beyond any gear
        raise ParameterError(f"{name}.addendum = {addendum!r} m: no involute contact with this geometry") from None
    if abs(ea - eps_alpha) > tol * ea:
        raise ParameterError(f"{name}.eps_alpha = {eps_alpha!r}: inconsistent with the tooth geometry "
                             f"(teeth, module, addendum and pressure angle give {ea:.3f})")
    if et is not None and abs(et - eps) > tol * et:
        raise ParameterError(f"{name}.eps = {eps!r}: inconsistent with the tooth geometry "
                             f"(eps_alpha + face width * sin(helix)/(pi m cos(helix)) = {et:.3f})")


class GearMesh(PartialCompliant):
    DOC = ("Gear pair with backlash: dead-zone contact force with Cai's time-varying helical mesh "
           "stiffness, oil-squeeze damping (Eq. 13) in the gap, flange_a = pinion, flange_b = wheel.")
    SYMBOL = "mesh"
    PARAMS = {
        "r_P": ParamSpec("m", doc="pinion base radius", **POSITIVE),
        "r_S": ParamSpec("m", doc="wheel base radius", **POSITIVE),
        "b": ParamSpec("m", doc="half backlash along the line of action", **POSITIVE),
        "k_p": ParamSpec("N/m", doc="pair stiffness at the pitch point (Cai)", **POSITIVE),
        "C_a": ParamSpec("1", -1.8, "Cai's shape coefficient (< 0: soft at entry and exit)", lo=-50.0, hi=0.0),
        "mu": ParamSpec("Pa*s", 0.004, "oil dynamic viscosity", **NONNEG),
        "a": ParamSpec("m", 1e-5, "half-extent of the oil film along the profile", **POSITIVE),
        "Z": ParamSpec("m", doc="axial width of the oil film (narrower face width)", **POSITIVE),
        "R": ParamSpec("m", doc="equivalent radius 2 rho1 rho2/(rho1+rho2) at the pitch point", **POSITIVE),
        "h_min": ParamSpec("m", 1e-6, "minimum film thickness (squeeze held at S(h_min) below)", **POSITIVE),
        "d_contact": ParamSpec("N*s/m", 0.0, "contact damping that never pulls (0 = off, as in the paper; "
                                              "the law has the damping terms only when it is above 0)",
                               structural=True, **NONNEG),
        "phase": ParamSpec("rad", 0.0, "pinion angle at which a pair enters the mesh"),
        "z_P": ParamSpec("1", doc="pinion tooth count", lo=3, hi=1000, structural=True, kind=int),
        "eps": ParamSpec("1", doc="total contact ratio", lo=1.0, hi=10.0, structural=True),
        "eps_alpha": ParamSpec("1", doc="transverse contact ratio", lo=1.0, hi=10.0, structural=True),
    }
    OUTPUTS = {"s": "m", "s_dot": "m/s", "F": "N", "K": "N/m", "penetration": "m", "loss_power": "W"}
    CAPABILITIES = frozenset({"mesh"})

    @classmethod
    def constructors(cls):
        return {"gear_data": Constructor(
            "from_gear_data", GEAR_DATA,
            required=("z_P", "z_S", "pressure_angle", "face_width_P", "face_width_S", "eps_alpha", "eps", "backlash"),
            component_params=("mu", "a", "h_min", "d_contact", "phase"))}

    def validate(self):
        v = self.values
        if v["b"] <= v["h_min"]:
            raise ParameterError(f"{self.name}.b = {v['b']!r} m: the half backlash must exceed "
                                 f"h_min = {v['h_min']!r} m")
        if v["eps_alpha"] > v["eps"]:
            raise ParameterError(f"{self.name}.eps_alpha = {v['eps_alpha']!r}: the transverse contact ratio "
                                 f"cannot exceed the total contact ratio eps = {v['eps']!r}")

    @classmethod
    def from_gear_data(cls, name, *, z_P, z_S, pressure_angle, face_width_P, face_width_S, eps_alpha, eps,
                       backlash, pitch_radius_P=None, pitch_radius_S=None, module=None, helix_angle=None,
                       addendum=None, tooth_height=None, c_gamma=C_GAMMA_ISO, C_a=-1.8, k_p=None, **lubricant):
        """Build a mesh from gear data as the paper's Table 2 gives it (SI: m, rad).

        Pitch radii from the table or from the transverse module (r = m z / 2); base radii
        r_b = r cos(alpha); curvature radii at the pitch point rho = r sin(alpha); Z the narrower
        face width; b = backlash / 2; k_p such that the mean mesh stiffness is c_gamma * Z
        (ISO 6336-1, c_gamma ~ 20 N/(mm um)) unless k_p is given. The helix angle enters only
        through the given contact ratios.
        """
        if pitch_radius_P is None or pitch_radius_S is None:
            if module is None:
                raise ParameterError(f"{name}: give pitch_radius_P/pitch_radius_S or module")
            pitch_radius_P = module * z_P / 2 if pitch_radius_P is None else pitch_radius_P
            pitch_radius_S = module * z_S / 2 if pitch_radius_S is None else pitch_radius_S
        for key, val in (("pressure_angle", pressure_angle), ("face_width_P", face_width_P),
                         ("face_width_S", face_width_S), ("backlash", backlash), ("c_gamma", c_gamma),
                         ("pitch_radius_P", pitch_radius_P), ("pitch_radius_S", pitch_radius_S)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ParameterError(f"{name}.{key} = {val!r}: must be a positive number")
        if pressure_angle >= math.pi / 2:
            raise ParameterError(f"{name}.pressure_angle = {pressure_angle!r} rad: must be below pi/2")
        ca = math.cos(pressure_angle)
        sa = math.sin(pressure_angle)
        rho1, rho2 = pitch_radius_P * sa, pitch_radius_S * sa
        Z = min(face_width_P, face_width_S)
        # The paper's text says a <= addendum, but its own full-lubrication a = 3 mm exceeds both
        # addenda (2.41, 2.17 mm); the film can cover the whole flank, so the bound is the tooth height.
        a = lubricant.get("a")
        depth = tooth_height if tooth_height is not None else (2.25 * module if module is not None else None)
        if depth is not None and a is not None and a > depth:
            raise ParameterError(f"{name}.a = {a!r} m: the oil film cannot extend beyond the tooth height "
                                 f"{depth!r} m")
        for key, val in (("eps", eps), ("eps_alpha", eps_alpha)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and 1.0 <= val <= 10.0):
                raise ParameterError(f"{name}.{key} = {val!r}: a contact ratio must be within [1, 10]")
        _check_contact_ratios(name, z_P, z_S, module, addendum, pressure_angle, helix_angle, pitch_radius_P,
                              pitch_radius_S, min(face_width_P, face_width_S), eps_alpha, eps)
        if k_p is None:
            if not (1.0 <= eps_alpha <= eps):
                raise ParameterError(f"{name}.eps_alpha = {eps_alpha!r}: need 1 <= eps_alpha <= eps = {eps!r}")
            if not (isinstance(C_a, (int, float)) and math.isfinite(C_a) and -50.0 <= C_a <= 0.0):
                raise ParameterError(f"{name}.C_a = {C_a!r}: Cai's shape coefficient must be within [-50, 0]")
            k_p = c_gamma * Z / mean_stiffness_factor(eps, eps_alpha, C_a)
        mesh = cls(name, r_P=pitch_radius_P * ca, r_S=pitch_radius_S * ca, b=backlash / 2, k_p=k_p, C_a=C_a,
                   Z=Z, R=2 * rho1 * rho2 / (rho1 + rho2), z_P=z_P, eps=eps, eps_alpha=eps_alpha, **lubricant)
        mesh.gear_data = dict(z_P=z_P, z_S=z_S, pressure_angle=pressure_angle, helix_angle=helix_angle,
                              face_width_P=face_width_P, face_width_S=face_width_S, module=module,
                              pitch_radius_P=pitch_radius_P, pitch_radius_S=pitch_radius_S, addendum=addendum,
                              c_gamma=c_gamma)
        return mesh

    # --- kinematics -----------------------------------------------------------------------
    def ratio(self, p):
        return p["r_P"] / p["r_S"]

    def start_phi_rel(self, p):
        return -p["b"] / p["r_S"]                              # resting on the drive flanks

    def state_atol(self):
        return 1e-6 * self.values["b"] / self.values["r_S"], 1e-6

    # --- the law --------------------------------------------------------------------------
    def stiffness(self, phi_P, p):
        """K(phi_P) [N/m]: Cai's pair stiffness summed over the pairs in contact."""
        z, eps, ea = self.values["z_P"], self.values["eps"], self.values["eps_alpha"]
        Theta = 2 * sp.pi / z
        psi0 = Wrap(phi_P - p["phase"], Theta)
        K = 0
        for j in range(math.ceil(eps)):
            psi = psi0 + j * Theta
            term = p["k_p"] * sp.exp(p["C_a"] * sp.Abs((psi - eps * Theta / 2) / (1.125 * ea * Theta)) ** 3)
            K += term if j + 1 <= math.floor(eps) else sp.Piecewise((term, psi < eps * Theta), (0, True))
        return K

    def law(self, phi_rel, w_rel, phi_a, t, p):
        b, rS, hmin = p["b"], p["r_S"], p["h_min"]
        s, sd = rS * phi_rel, rS * w_rel
        K = self.stiffness(phi_a, p)
        x = sp.Piecewise((b - s, sd > 0), (b + s, True))
        S = squeeze_coefficient(sp.Piecewise((x, x > hmin), (hmin, True)), p["mu"], p["a"], p["Z"], p["R"])
        f_gap = -S * sd
        if self.values["d_contact"] > 0:
            d = p["d_contact"]
            f_coast = -K * (s - b) - d * sd                   # never pulls: clipped at zero
            f_coast = sp.Piecewise((f_coast, f_coast < 0), (0, True))
            f_drive = -K * (s + b) - d * sd
            f_drive = sp.Piecewise((f_drive, f_drive > 0), (0, True))
        else:
            f_coast, f_drive = -K * (s - b), -K * (s + b)
        F = sp.Piecewise((f_coast, s >= b), (f_drive, s <= -b), (f_gap, True))
        delta = sp.Piecewise((s - b, s >= b), (s + b, s <= -b), (0, True))
        return Law(tau=-F * rS, loss_power=-(F + K * delta) * sd, potential=K * delta ** 2 / 2,
                   events={"drive_contact": s + b, "coast_contact": s - b},
                   outputs={"s": s, "s_dot": sd, "F": F, "K": K, "penetration": delta})
