"""study/uncoupled.py reads what components declare, not their classes: the periodic sources
(capabilities 'periodic' and 'periodic_motion'), the meshes (capability 'mesh') and the pinion (a
rigid body: output 'a', two flanges)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from gearrattle.assembly.model import Model, ModelError
from gearrattle.components import GearMesh, HarmonicTorque, Inertia, PrescribedSpeed
from gearrattle.components.base import PartialRigid, ParamSpec
from gearrattle.study.uncoupled import OrderFit, excitation_frequency, pair_model, unloaded_meshes

MESH = dict(r_P=0.012, r_S=0.047, b=4e-5, k_p=1e8, Z=0.0138, R=0.0107, z_P=11, eps=2.2, eps_alpha=1.4, mu=0.0)


class Shaker(PartialRigid):
    """An imposed motion that is no PrescribedSpeed: w = w0 + dw sin(2 w_c t), declared periodic."""
    PORTS = ("flange",)
    PARAMS = {"w0": ParamSpec("rad/s", doc="mean speed"), "w_c": ParamSpec("rad/s", doc="crank speed"),
              "dw": ParamSpec("rad/s", 0.0, "amplitude of order 2")}
    CAPABILITIES = frozenset({"periodic_motion"})

    def periodic_speed(self):
        return self.values["w_c"], [(2.0, self.values["dw"], 0.0)]

    def kinematics(self, t, p, u):
        w = p["w0"] + p["dw"] * sp.sin(2 * p["w_c"] * t)
        phi = p["w0"] * t + p["dw"] / (2 * p["w_c"]) * (1 - sp.cos(2 * p["w_c"] * t))
        return phi, w, sp.diff(w, t)


class Wheel(Inertia):
    """A rigid body under another class name (declares what Inertia declares)."""


def _pair(driver, pinion=None):
    pinion = pinion or Inertia("pinion", J=1e-4)
    return Model("pair", [driver, pinion, GearMesh("mesh", **MESH), Wheel("wheel", J=1.36e-3)],
                 [(f"{driver.name}.flange", "pinion.flange_a"), ("pinion.flange_b", "mesh.flange_a"),
                  ("mesh.flange_b", "wheel.flange_a")])


def _fit():
    return OrderFit(omega=80.0, w0=80.0, harmonics=np.array([1.0]), amplitudes=np.array([1.0]),
                    phases=np.array([0.0]), periods=4, t_start=0.0, residual_rms=0.0, fluctuation_rms=0.7)


def test_the_fundamental_comes_from_the_declared_periodic_sources():
    assert math.isclose(excitation_frequency(_pair(Shaker("drv", w0=80.0, w_c=40.0, dw=1.0))), 80.0)
    ps = PrescribedSpeed("drv", w0=80.0, w_c=40.0, orders=[2.0, 3.0], amplitudes=[1.0, 0.5])
    assert math.isclose(excitation_frequency(_pair(ps)), 40.0)          # gcd(2, 3) = 1
    ht = HarmonicTorque("eng", w_c=40.0, orders=[1.5, 2.0], amplitudes=[10.0, 5.0])
    model = _pair(PrescribedSpeed("drv", w0=80.0, w_c=40.0))
    model.add(ht)
    assert math.isclose(excitation_frequency(model), 20.0)              # orders 1.5, 2: fundamental 0.5 w_c


def test_no_periodic_source_is_one_clear_error():
    with pytest.raises(ModelError, match="no periodic source"):
        excitation_frequency(_pair(PrescribedSpeed("drv", w0=80.0, w_c=40.0)))   # no orders


def test_meshes_and_the_pinion_are_found_by_what_they_declare():
    model = _pair(Shaker("drv", w0=80.0, w_c=40.0, dw=1.0), pinion=Wheel("pinion", J=1e-4))
    assert unloaded_meshes(model) == ["mesh"]
    fit = _fit()
    pm = pair_model(model, "mesh", fit)
    assert pm.pinion == "pinion" and pm.model.components["pinion"] is model.components["pinion"]
    assert type(pm.model.components["mesh"]) is GearMesh


def test_a_pinion_that_is_no_rigid_body_is_refused():
    model = Model("pair", [Shaker("drv", w0=80.0, w_c=40.0, dw=1.0), GearMesh("mesh", **MESH),
                           Wheel("wheel", J=1.36e-3)],
                  [("drv.flange", "mesh.flange_a"), ("mesh.flange_b", "wheel.flange_a")])
    fit = _fit()
    with pytest.raises(ModelError, match="not connected to a rigid body"):
        pair_model(model, "mesh", fit)
