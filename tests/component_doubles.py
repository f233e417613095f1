"""Components for the tests: laws of shipped components in classes of another name and lineage, so
that a test can show that the assembler and the cut dispatch on declarations, not on class names."""
from gearrattle.components import HarmonicTorque
from gearrattle.components.base import PartialOneFlange


class Pulsator(PartialOneFlange):
    """HarmonicTorque's law in a class of another name and lineage."""
    PARAMS = HarmonicTorque.PARAMS
    OUTPUTS = HarmonicTorque.OUTPUTS
    CAPABILITIES = HarmonicTorque.CAPABILITIES
    balanced = HarmonicTorque.balanced
    periodic_torque = HarmonicTorque.periodic_torque
    law = HarmonicTorque.law

    def __init__(self, name, mean=0.0, **params):
        self.balance = mean == "balance"
        super().__init__(name, mean=0.0 if self.balance else mean, **params)
