"""Port-based driveline components: one module per component, one constitutive law each.

The names are imported on first use (module ``__getattr__``), so that the light modules of this
package (``units``, ``files``) can be imported without sympy."""
from importlib import import_module

_MODULES = {
    "Component": "base", "FrictionSpec": "base", "Law": "base", "ParameterError": "base", "ParamSpec": "base",
    "Port": "base", "BearingDrag": "bearing_drag", "Clutch": "clutch", "Fixed": "fixed", "GearMesh": "gear_mesh",
    "HarmonicTorque": "harmonic_torque", "IdealGear": "ideal_gear", "Inertia": "inertia",
    "MotionInput": "prescribed_motion", "PrescribedSpeed": "prescribed_motion", "Damper": "spring_damper",
    "Spring": "spring_damper", "SpringDamper": "spring_damper", "TorqueInput": "torque_input",
    "FrictionClutch": "friction_clutch", "Brake": "brake", "Torque": "torque", "Constant": "signals",
    "Step": "signals", "Sine": "signals", "Ramp": "signals", "TimeTable": "signals", "Product": "signals", "ElastoBacklash": "elasto_backlash",
    "BearingFriction": "bearing_friction", "OneWayClutch": "one_way_clutch",
    "IdealPlanetary": "ideal_planetary", "LossyGear": "lossy_gear", "Speed": "speed", "Position": "position",
    "ElastoBacklash2": "elasto_backlash2",
}
#: the registered types, in the order of the reference documentation
_TYPES = ("Inertia", "Fixed", "IdealGear", "Spring", "Damper", "SpringDamper", "Clutch", "GearMesh", "BearingDrag",
          "HarmonicTorque", "TorqueInput", "PrescribedSpeed", "MotionInput", "FrictionClutch", "Brake", "Torque",
          "Constant", "Step", "Sine", "Ramp", "TimeTable", "Product", "ElastoBacklash", "BearingFriction",
          "OneWayClutch", "IdealPlanetary", "LossyGear", "Speed", "Position", "ElastoBacklash2")

__all__ = ["Component", "FrictionSpec", "Law", "ParameterError", "ParamSpec", "Port", "COMPONENT_TYPES", *_TYPES]


def __getattr__(name):
    if name == "COMPONENT_TYPES":
        #: type name (as used in model files) -> class
        value = {t: __getattr__(t) for t in _TYPES}
    elif name in _MODULES:
        value = getattr(import_module(f"{__name__}.{_MODULES[name]}"), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value
