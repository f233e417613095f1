"""A runtime parameter that no equation uses is refused when set (it would silently change nothing):
``clutch.sigma`` only shapes the smooth clutch law; the stick/slip law has no use for it."""
import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model_file import load_model
from gearrattle.components.errors import ParameterError
from gearrattle.runs.assembled import find_model_file, set_formulation


def _system(formulation=None):
    model, presets = load_model(find_model_file("paper_idle"))
    if formulation:
        set_formulation(model, formulation)
    return assemble(model), presets


def _evaluations(system, p, states):
    """rhs, outputs and events at the given states and every mode, and the start state."""
    rows = [system.start_state(p)]
    for x in states:
        for mode in ([[m] * len(system.frictions) for m in (-1, 0, 1)] if system.frictions else [None]):
            rows += [system.rhs(0.013, x, p, mode=mode), system.outputs_at(0.013, x, p, mode=mode),
                     system.events_at(0.013, x, p, mode=mode)]
    return np.concatenate([np.ravel(r) for r in rows])


def test_the_unused_set_is_what_the_equations_ignore():
    """Changing an 'unused' parameter changes no rhs, output, event or start value (bitwise) at random
    states; changing any other runtime parameter changes at least one of them."""
    system, _ = _system()
    rng = np.random.default_rng(7)
    # wide enough to reach both clutch stages, both flanks and the open backlash of every mesh
    states = [system.start_state() + rng.normal(0, s, system.x0.size) for s in (1e-5, 1e-3, 0.1, 0.5) for _ in range(3)]
    base = _evaluations(system, system.p0, states)
    unused = {f"{c}.{k}" for c, e in system.parameter_table.items() for k in e["unused"]}
    assert unused == {"clutch.sigma"}
    for name in system.param_names:
        if name == "w0":
            continue
        p = system.p0.copy()
        i = system.param_names.index(name)
        p[i] = p[i] * 1.1 + 1e-3
        changed = not np.array_equal(_evaluations(system, p, states), base)
        assert changed == (name not in unused), name


def test_setting_an_unused_parameter_is_one_line_naming_it():
    system, presets = _system()
    with pytest.raises(ParameterError) as e:
        system.configure(overrides={"clutch.sigma": 1e5}, source="paper_idle.toml")
    assert str(e.value).startswith("paper_idle.toml: clutch.sigma has no effect in this model")
    assert "\n" not in str(e.value)
    system.configure("full", presets={"full": {**presets["full"], "clutch.sigma": 1e5}})   # presets may


def test_the_smooth_law_uses_sigma():
    system, _ = _system("smooth")
    assert not any(e["unused"] for e in system.parameter_table.values())
    p = system.configure(overrides={"clutch.sigma": 1e5})
    assert p[system.param_names.index("clutch.sigma")] == 1e5
