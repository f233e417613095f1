"""One FMU in the co-simulation master (fmu_export/cosim.py), on fmpy's ``FMU2Slave``: extracted,
instantiated and initialized with its start values, with preallocated ctypes buffers for the
signals it records (:class:`Slave`) and for the interface calls (:class:`Batch`)."""
from __future__ import annotations

import ctypes
import shutil
from pathlib import Path

from .errors import CosimUserError
from .metadata import from_fmi_unit

__all__ = ["Slave", "Batch"]


class Slave:
    """An instantiated, initialized Co-Simulation FMU (free it with :meth:`free`)."""

    def __init__(self, name, path, *, tolerance, start_values, t_end, record):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        self.name = name
        self.path = str(path)
        if not Path(self.path).is_file():
            raise CosimUserError(f"{self.path}: no such FMU")
        try:
            self.md = read_model_description(self.path, validate=False)
        except Exception as e:        # fmpy raises plain Exceptions for broken archives
            raise CosimUserError(f"{self.path}: not a readable FMU ({e})") from None
        if self.md.coSimulation is None:
            raise CosimUserError(f"{self.path}: the FMU has no Co-Simulation interface")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.unzip = extract(self.path)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self.live = True
        exp = self.md.defaultExperiment
        tol = tolerance if tolerance is not None else (float(exp.tolerance) if exp and exp.tolerance else None)
        self.fmu.setupExperiment(tolerance=tol, startTime=0.0, stopTime=t_end * (1 + 1e-12) + 1e-12)
        self.tolerance = tol
        sv = dict(start_values or {})
        if sv:
            vrs = [self.vr(k) for k in sv]
            self.fmu.setReal(vrs, [float(v) for v in sv.values()])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        outs = [v.name for v in self.md.modelVariables if v.causality == "output" and v.type == "Real"]
        if record is not None:
            unknown = [n for n in record if n not in self.vars or self.vars[n].type != "Real"]
            if unknown:
                raise CosimUserError(f"{self.path}: cannot record {', '.join(unknown)} (no Real variable of that "
                                     f"name in FMU {name})")
        self.record_names = outs if record is None else list(record)
        self._rec_vr = (ctypes.c_uint * max(1, len(self.record_names)))(*[self.vr(n) for n in self.record_names])
        self._rec_val = (ctypes.c_double * max(1, len(self.record_names)))()

    def vr(self, name):
        v = self.vars.get(name)
        if v is None:
            raise CosimUserError(f"{self.path}: no variable {name!r} in FMU {self.name}")
        return v.valueReference

    def record(self):
        n = len(self.record_names)
        if n:
            self.fmu.fmi2GetReal(self.fmu.component, self._rec_vr, n, self._rec_val)
        return self._rec_val[:n]

    def record_units(self) -> list[str]:
        """The unit of each recorded variable in gearrattle's spelling ("N*m"; "" if the FMU gives none)."""
        return [from_fmi_unit(self.vars[n].unit or "") for n in self.record_names]

    def free(self):
        if self.live:
            try:
                self.fmu.terminate()
            except Exception:
                pass
            self.fmu.freeInstance()
            self.live = False
        shutil.rmtree(self.unzip, ignore_errors=True)


class Batch:
    """Preallocated ctypes arrays for one getReal / setReal / setRealInputDerivatives call."""

    def __init__(self, vrs):
        n = len(vrs)
        self.n = n
        self.vr = (ctypes.c_uint * max(1, n))(*vrs)
        self.val = (ctypes.c_double * max(1, n))()
        self.order = (ctypes.c_int * max(1, n))(*([1] * n))
