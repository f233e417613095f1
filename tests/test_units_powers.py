"""components/units.py reads Python's power spelling "**" (it once matched "*" first, so "m**2" never
parsed) the same as "^" and FMI's bare integer."""
from __future__ import annotations

import math

import pytest

from gearrattle.components.units import UnitError, dimension, si_base, to_si


@pytest.mark.parametrize("python, caret", [("m**2", "m^2"), ("kg*m**2", "kg*m^2"), ("1/s**2", "1/s^2"),
                                           ("m**-2", "m^-2"), ("N*m/rad", "N*m/rad"), ("mm**3", "mm^3")])
def test_double_star_powers_read_as_caret_powers(python, caret):
    assert dimension(python) == dimension(caret)
    assert si_base(python) == si_base(caret)


def test_values_with_double_star_powers_convert_to_si():
    assert math.isclose(to_si(2.0, "kg*cm**2", "kg*m^2"), 2e-4)
    assert math.isclose(to_si(3.0, "N*mm/deg", "N*m/rad"), 3e-3 * 180 / math.pi)
    assert math.isclose(to_si(5.0, "1/ms**2", "1/s^2"), 5e6)
    assert si_base("kg*m**2") == (1.0, {"kg": 1, "m": 2})


@pytest.mark.parametrize("bad", ["m***2", "m**", "**2", "m**x"])
def test_malformed_powers_are_unit_errors(bad):
    with pytest.raises(UnitError):
        dimension(bad)
