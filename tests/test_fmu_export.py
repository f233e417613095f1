"""FMI 2.0 export (fmu_export/fmu.py + fmu_export/csrc/fmi2_wrapper.c) on a hand-written toy model.

The toy model (tests/data/toy_models/fmu_toy.c, metadata in fmu_toy_meta.py) is two inertias with
a backlash spring-damper, two torque inputs, two event indicators and one contact mode.

Everything that loads the FMU binary runs in a subprocess (this file run as a script:
``python test_fmu_export.py <worker> <json args>``), so a crash in the FMU cannot take pytest
down; the workers need only fmpy and numpy.  The reference solutions are independent scipy
integrations of the same equations with event location.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
TOY_DIR = HERE / "data" / "toy_models"
TOY_C = TOY_DIR / "fmu_toy.c"
MODEL_ID = "fmu_toy"

T_CS = 0.1         # CS horizon [s]
H_CS = 5e-4        # CS communication step [s]
T_ME = 0.05        # ME horizon [s]
DT_ME = 1e-4       # ME output interval [s]
X0_ME = [0.0, 0.0, 20.0, 0.0]   # J1 thrown at 20 rad/s into the backlash: ~40 impacts
U_ME = (1.0, 0.5)


def _load_toy_meta():
    spec = importlib.util.spec_from_file_location("fmu_toy_meta", TOY_DIR / "fmu_toy_meta.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TOY = _load_toy_meta()
# Value references of the toy FMU (fixed layout: x, dx, y, u, p, then the Integer modes).
VR = {n: i for i, n in enumerate(
    [s[0] for s in TOY.STATES] + [s[4] for s in TOY.STATES] + [o[0] for o in TOY.OUTPUTS]
    + [u[0] for u in TOY.INPUTS] + [p[0] for p in TOY.PARAMETERS] + [m[0] for m in TOY.MODES])}


# ----------------------------------------------------------------------------------------------
# subprocess workers (no gearrattle import needed)


def _run_worker(name: str, timeout: float = 120.0, **kwargs):
    """Run a worker in a fresh interpreter; return its JSON result (fail on crash/timeout)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), name, json.dumps(kwargs)]
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=timeout)
    assert r.returncode == 0, f"worker {name} exited with {r.returncode}\nstdout:\n{r.stdout[-4000:]}\nstderr:\n{r.stderr[-4000:]}"
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT:")]
    assert lines, f"worker {name} printed no result\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    return json.loads(lines[-1][len("RESULT:"):])


def _open(fmu_path, kind="cs", name="inst", logger=None, logging_on=False):
    """Load and instantiate the FMU with fmpy's low-level API; returns (fmu, model_description)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
    from fmpy import calloc, free
    md = read_model_description(fmu_path)
    unzip = extract(fmu_path)
    cls = FMU2Slave if kind == "cs" else FMU2Model
    ident = (md.coSimulation if kind == "cs" else md.modelExchange).modelIdentifier
    fmu = cls(guid=md.guid, unzipDirectory=unzip, modelIdentifier=ident, instanceName=name)
    cb = None
    if logger is not None:
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        fmu._keep_cb = cb
    fmu.instantiate(callbacks=cb, loggingOn=logging_on)
    return fmu, md


def _raw(fmu, name, *argtypes):
    """A raw ctypes handle to an FMI function of the loaded binary (returns the status as int)."""
    import ctypes
    f = getattr(fmu.dll, name)
    f.argtypes, f.restype = list(argtypes), ctypes.c_int
    return f


def _dptr(values):
    import ctypes
    arr = (ctypes.c_double * len(values))(*values)
    return arr


def _cs_run(fmu, t_end, h, inputs=None, derivs=None, record=()):
    """Plain CS master loop; inputs(t) -> values of [T_drive, T_load] set at each point."""
    rows = []
    n = int(round(t_end / h))
    t = 0.0
    for k in range(n):
        if inputs is not None:
            fmu.setReal([VR["T_drive"], VR["T_load"]], list(inputs(t)))
        if derivs is not None:
            fmu.setRealInputDerivatives([VR["T_drive"], VR["T_load"]], [1, 1], list(derivs(t)))
        fmu.doStep(t, h)
        t = (k + 1) * h
        rows.append([t] + fmu.getReal([VR[v] for v in record]))
    return rows


def worker_simulate(fmu_path, fmi_type, tol, stop, interval, start_values=None, signals=None, outputs=()):
    from fmpy import simulate_fmu
    kw = {}
    if signals is not None:
        kw["input"] = np.array([tuple(r) for r in signals],
                               dtype=[("time", float), ("T_drive", float), ("T_load", float)])
    t0 = time.perf_counter()
    res = simulate_fmu(fmu_path, fmi_type=fmi_type, start_time=0.0, stop_time=stop, output_interval=interval,
                       relative_tolerance=tol, start_values=start_values or {}, output=list(outputs), **kw)
    wall = time.perf_counter() - t0
    return {"time": res["time"].tolist(), **{n: res[n].tolist() for n in outputs}, "wall": wall}


def worker_cs_ramp(fmu_path, tol, stop, h, a, s):
    """Own CS loop with fmi2SetRealInputDerivatives: T_drive(t) = a + s*t given as value + slope."""
    fmu, md = _open(fmu_path)
    fmu.setupExperiment(tolerance=tol, startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([VR["T_load"]], [TOY.LOAD_TORQUE])
    fmu.exitInitializationMode()
    rows, u_after = [], []
    t = 0.0
    n = int(round(stop / h))
    for k in range(n):
        fmu.setReal([VR["T_drive"]], [a + s * t])
        fmu.setRealInputDerivatives([VR["T_drive"]], [1], [s])
        fmu.doStep(t, h)
        t = (k + 1) * h
        rows.append([t] + fmu.getReal([VR[v] for v in ("phi2", "d", "w1", "w2")]))
        u_after.append(fmu.getReal([VR["T_drive"]])[0])
    # a step without new derivatives holds the (advanced) input
    fmu.doStep(t, h)
    held = fmu.getReal([VR["T_drive"]])[0]
    fmu.terminate()
    fmu.freeInstance()
    return {"rows": rows, "u_after": u_after, "held": held}


def worker_two_instances(fmu_path, stop, h):
    rec = ("phi2", "d", "w1", "w2", "T_c", "P_drive")
    setups = {
        "A": dict(c2=0.05, k=2.0e4, drive=lambda t: TOY.drive_torque(t)),
        "B": dict(c2=0.2, k=3.0e4, drive=lambda t: 0.5 + 1.5 * math.sin(2 * math.pi * 80 * t)),
    }

    def start(name):
        fmu, _ = _open(fmu_path, name=name)
        fmu.setupExperiment(tolerance=1e-8, startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([VR["c2"], VR["k"]], [setups[name]["c2"], setups[name]["k"]])
        fmu.exitInitializationMode()
        return fmu

    # alone, one after the other
    alone = {}
    for name in ("A", "B"):
        fmu = start(name)
        drv = setups[name]["drive"]
        alone[name] = _cs_run(fmu, stop, h, inputs=lambda t: (drv(t), TOY.LOAD_TORQUE), record=rec)
        fmu.terminate()
        fmu.freeInstance()
    # together in one process, steps interleaved, plus an ME instance alive at the same time
    a, b = start("A"), start("B")
    me, _ = _open(fmu_path, kind="me", name="me")
    me.setupExperiment(startTime=0.0)
    me.enterInitializationMode()
    me.exitInitializationMode()
    together = {"A": [], "B": []}
    n = int(round(stop / h))
    t = 0.0
    for k in range(n):
        for name, fmu in (("A", a), ("B", b)):
            fmu.setReal([VR["T_drive"], VR["T_load"]], [setups[name]["drive"](t), TOY.LOAD_TORQUE])
            fmu.doStep(t, h)
        t = (k + 1) * h
        for name, fmu in (("A", a), ("B", b)):
            together[name].append([t] + fmu.getReal([VR[v] for v in rec]))
        me.getReal([VR["der(w1)"]])
    for fmu in (a, b):
        fmu.terminate()
        fmu.freeInstance()
    me.terminate()
    me.freeInstance()
    return {"alone": alone, "together": together}


def worker_fmu_state(fmu_path, h, n1, n2):
    """get/set/serialize FMU state round trips, CS and ME."""
    from fmpy.fmi2 import fmi2FMUstate
    rec = ("phi2", "d", "w1", "w2", "T_c", "w_rel", "P_drive")
    drive = lambda t: (TOY.drive_torque(t), TOY.LOAD_TORQUE)
    fmu, _ = _open(fmu_path)
    fmu.setupExperiment(tolerance=1e-8, startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    t = 0.0
    for k in range(n1):
        fmu.setReal([VR["T_drive"], VR["T_load"]], list(drive(t)))
        fmu.doStep(t, h)
        t = (k + 1) * h
    state = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(state)
    t1 = t

    def continuation(f):
        rows, tt = [], t1
        for k in range(n2):
            f.setReal([VR["T_drive"], VR["T_load"]], list(drive(tt)))
            f.doStep(tt, h)
            tt = t1 + (k + 1) * h
            rows.append(f.getReal([VR[v] for v in rec]) + f.getInteger([VR["contact"]]))
        return rows

    first = continuation(fmu)
    fmu.setFMUstate(state)
    second = continuation(fmu)
    # the state object is reusable; getFMUstate into an existing state updates it
    fmu.setFMUstate(state)
    third = continuation(fmu)
    fmu.freeFMUstate(state)
    # a fresh instance restored from the serialized bytes
    other, _ = _open(fmu_path, name="other")
    st2 = other.deSerializeFMUstate(blob)
    other.setFMUstate(st2)
    fourth = continuation(other)
    other.freeFMUstate(st2)
    other.freeInstance()
    fmu.terminate()
    fmu.freeInstance()

    # ME: state + time + modes restored
    me, _ = _open(fmu_path, kind="me", name="me")
    me.setupExperiment(startTime=0.0)
    me.enterInitializationMode()
    me.setReal([VR["w1"], VR["T_drive"]], [20.0, 1.0])
    me.exitInitializationMode()
    me.newDiscreteStates()
    me.enterContinuousTimeMode()
    me.setTime(1e-4)
    me.setContinuousStates(_dptr([0.0, 1.5e-3, 20.0, 0.0]), 4)
    me.enterEventMode()
    me.newDiscreteStates()          # enters contact: mode +1
    me.enterContinuousTimeMode()
    before = me.getReal([VR[v] for v in ("phi2", "d", "w1", "w2", "der(w1)", "T_c")]) + me.getInteger([VR["contact"]])
    mstate = me.getFMUstate()
    me.setTime(2e-4)
    me.setContinuousStates(_dptr([0.1, -5e-3, 1.0, 2.0]), 4)
    me.enterEventMode()
    me.newDiscreteStates()          # coast flank: mode -1
    changed = me.getReal([VR[v] for v in ("phi2", "d", "w1", "w2", "der(w1)", "T_c")]) + me.getInteger([VR["contact"]])
    me.setFMUstate(mstate)          # back to continuous-time mode at t=1e-4
    me.setContinuousStates(_dptr(before[:4]), 4)
    after = me.getReal([VR[v] for v in ("phi2", "d", "w1", "w2", "der(w1)", "T_c")]) + me.getInteger([VR["contact"]])
    me.freeFMUstate(mstate)
    me.terminate()
    me.freeInstance()
    return {"first": first, "second": second, "third": third, "fourth": fourth, "blob_len": len(blob),
            "me_before": before, "me_changed": changed, "me_after": after}


def worker_misuse(fmu_path):
    """Out-of-order and invalid calls: each must return the expected status and log a message."""
    import ctypes
    from ctypes import POINTER, byref, c_double, c_int, c_uint, c_void_p, create_string_buffer
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2EventInfo, fmi2FMUstate
    from fmpy.fmi2 import fmi2True, fmi2False

    log = []

    def logger(env, name, status, category, message):
        log.append((status, (category or b"").decode(), (message or b"").decode()))

    results = []

    def check(label, fn, expect, needs_log=True):
        del log[:]
        try:
            r = fn()
            status = 0 if r is None else int(r)
        except FMICallException as e:
            status = e.status
        logged = [m for m in log if m[0] == status] if status else []
        ok = status == expect and (not needs_log or expect == 0 or bool(logged))
        results.append({"case": label, "status": status, "expect": expect, "ok": ok,
                        "log": log[-1][2] if log else ""})

    OK, WARN, DISCARD, ERROR = 0, 1, 2, 3
    vr = lambda *v: (c_uint * len(v))(*v)
    dbl = lambda *v: (c_double * len(v))(*v)

    # --- Co-Simulation ---------------------------------------------------------------------
    cs, md = _open(fmu_path, logger=logger, name="cs")
    c = cs.component
    check("doStep before initialization", lambda: cs.fmi2DoStep(c, 0.0, 1e-3, fmi2True), ERROR)
    check("getReal in instantiated", lambda: cs.fmi2GetReal(c, vr(0), 1, dbl(0)), ERROR)
    check("exitInitializationMode before enter", lambda: cs.fmi2ExitInitializationMode(c), ERROR)
    check("setupExperiment negative tolerance", lambda: cs.fmi2SetupExperiment(c, fmi2True, -1.0, 0.0, fmi2False, 0.0), ERROR)
    check("setupExperiment stop < start", lambda: cs.fmi2SetupExperiment(c, fmi2False, 0.0, 1.0, fmi2True, 0.5), ERROR)
    check("setupExperiment NaN start", lambda: cs.fmi2SetupExperiment(c, fmi2False, 0.0, float("nan"), fmi2False, 0.0), ERROR)
    check("setupExperiment ok", lambda: cs.fmi2SetupExperiment(c, fmi2True, 1e-8, 0.0, fmi2True, 0.05), OK)
    check("setReal state start value", lambda: cs.fmi2SetReal(c, vr(VR["w1"]), 1, dbl(1.0)), OK)
    check("setReal NaN start value", lambda: cs.fmi2SetReal(c, vr(VR["w1"]), 1, dbl(float("nan"))), ERROR)
    check("enterInitializationMode", lambda: cs.fmi2EnterInitializationMode(c), OK)
    check("enterInitializationMode twice", lambda: cs.fmi2EnterInitializationMode(c), ERROR)
    check("setReal derivative (calculated)", lambda: cs.fmi2SetReal(c, vr(VR["der(w1)"]), 1, dbl(1.0)), ERROR)
    check("setReal output (calculated)", lambda: cs.fmi2SetReal(c, vr(VR["T_c"]), 1, dbl(1.0)), ERROR)
    check("setInteger mode (calculated)", lambda: cs.fmi2SetInteger(c, vr(VR["contact"]), 1, (c_int * 1)(1)), ERROR)
    check("exitInitializationMode", lambda: cs.fmi2ExitInitializationMode(c), OK)
    check("getReal bad value reference", lambda: cs.fmi2GetReal(c, vr(10**6), 1, dbl(0)), ERROR)
    check("getReal Integer value reference", lambda: cs.fmi2GetReal(c, vr(VR["contact"]), 1, dbl(0)), ERROR)
    check("setReal bad value reference", lambda: cs.fmi2SetReal(c, vr(12345), 1, dbl(1.0)), ERROR)
    check("getReal NULL vr", lambda: cs.fmi2GetReal(c, None, 2, dbl(0, 0)), ERROR)
    check("getReal NULL value", lambda: cs.fmi2GetReal(c, vr(0, 1), 2, None), ERROR)
    check("getReal nvr=0 NULL", lambda: cs.fmi2GetReal(c, None, 0, None), OK)
    check("getBoolean any vr", lambda: cs.fmi2GetBoolean(c, vr(0), 1, (c_int * 1)()), ERROR)
    check("getString any vr", lambda: cs.fmi2GetString(c, vr(0), 1, (ctypes.c_char_p * 1)()), ERROR)
    check("setReal NaN input", lambda: cs.fmi2SetReal(c, vr(VR["T_drive"]), 1, dbl(float("nan"))), ERROR)
    check("setReal Inf input", lambda: cs.fmi2SetReal(c, vr(VR["T_drive"], VR["T_load"]), 2, dbl(1.0, float("inf"))), ERROR)
    check("rejected setReal changed nothing", lambda: 0 if list(cs.getReal([VR["T_drive"], VR["T_load"]])) == [0.0, 0.0] else 99, OK)
    check("setReal fixed parameter after init", lambda: cs.fmi2SetReal(c, vr(VR["k"]), 1, dbl(1.0)), ERROR)
    check("setReal state after init", lambda: cs.fmi2SetReal(c, vr(VR["w1"]), 1, dbl(1.0)), ERROR)
    check("setReal tunable parameter after init", lambda: cs.fmi2SetReal(c, vr(VR["c2"]), 1, dbl(0.06)), OK)
    check("setReal input", lambda: cs.fmi2SetReal(c, vr(VR["T_drive"]), 1, dbl(1.0)), OK)
    check("setRealInputDerivatives non-input", lambda: cs.fmi2SetRealInputDerivatives(c, vr(VR["w1"]), 1, (c_int * 1)(1), dbl(1.0)), ERROR)
    check("setRealInputDerivatives order 0", lambda: cs.fmi2SetRealInputDerivatives(c, vr(VR["T_drive"]), 1, (c_int * 1)(0), dbl(1.0)), ERROR)
    check("setRealInputDerivatives NaN", lambda: cs.fmi2SetRealInputDerivatives(c, vr(VR["T_drive"]), 1, (c_int * 1)(1), dbl(float("nan"))), ERROR)
    check("setRealInputDerivatives order 2 ignored", lambda: cs.fmi2SetRealInputDerivatives(c, vr(VR["T_drive"]), 1, (c_int * 1)(2), dbl(1.0)), WARN)
    check("getRealOutputDerivatives", lambda: cs.fmi2GetRealOutputDerivatives(c, vr(VR["T_c"]), 1, (c_int * 1)(1), dbl(0)), ERROR)
    check("doStep negative step", lambda: cs.fmi2DoStep(c, 0.0, -1e-3, fmi2True), ERROR)
    check("doStep zero step", lambda: cs.fmi2DoStep(c, 0.0, 0.0, fmi2True), ERROR)
    check("doStep NaN step", lambda: cs.fmi2DoStep(c, 0.0, float("nan"), fmi2True), ERROR)
    check("doStep Inf step", lambda: cs.fmi2DoStep(c, 0.0, float("inf"), fmi2True), ERROR)
    check("doStep wrong communication point", lambda: cs.fmi2DoStep(c, 0.5, 1e-3, fmi2True), ERROR)
    check("doStep past stop time", lambda: cs.fmi2DoStep(c, 0.0, 1.0, fmi2True), ERROR)
    check("doStep ok after errors", lambda: cs.fmi2DoStep(c, 0.0, 1e-3, fmi2True), OK)
    check("doStep ok variable step", lambda: cs.fmi2DoStep(c, 1e-3, 2.5e-3, fmi2True), OK)
    get_der = _raw(cs, "fmi2GetDerivatives", c_void_p, POINTER(c_double), ctypes.c_size_t)
    check("ME function on CS instance", lambda: get_der(c, dbl(0, 0, 0, 0), 4), ERROR)
    check("cancelStep", lambda: cs.fmi2CancelStep(c), ERROR)
    st = c_int(-1)
    check("getStatus doStepStatus", lambda: cs.fmi2GetStatus(c, 0, byref(st)), OK)
    check("getStatus pending", lambda: cs.fmi2GetStatus(c, 1, byref(st)), DISCARD)
    check("getStatus NULL", lambda: cs.fmi2GetStatus(c, 0, None), ERROR)
    rt = c_double(-1)
    check("getRealStatus lastSuccessfulTime", lambda: cs.fmi2GetRealStatus(c, 2, byref(rt)), OK)
    check("lastSuccessfulTime value", lambda: 0 if abs(rt.value - 3.5e-3) < 1e-15 else 99, OK)
    check("setDebugLogging unknown category", lambda: cs.fmi2SetDebugLogging(c, fmi2True, 1, (ctypes.c_char_p * 1)(b"nope")), ERROR)
    check("setDebugLogging logEvents", lambda: cs.fmi2SetDebugLogging(c, fmi2True, 1, (ctypes.c_char_p * 1)(b"logEvents")), OK)
    check("getFMUstate NULL", lambda: cs.fmi2GetFMUstate(c, None), ERROR)
    fake = create_string_buffer(512)
    check("setFMUstate foreign pointer", lambda: cs.fmi2SetFMUstate(c, ctypes.cast(fake, c_void_p)), ERROR)
    check("setFMUstate NULL", lambda: cs.fmi2SetFMUstate(c, None), ERROR)
    junk = create_string_buffer(bytes(range(256)) * 8)
    out_state = fmi2FMUstate()
    check("deSerializeFMUstate junk", lambda: cs.fmi2DeSerializeFMUstate(c, junk, len(junk.raw), byref(out_state)), ERROR)
    size = ctypes.c_size_t(0)
    good = fmi2FMUstate()
    check("getFMUstate", lambda: cs.fmi2GetFMUstate(c, byref(good)), OK)
    check("serializedFMUstateSize", lambda: cs.fmi2SerializedFMUstateSize(c, good, byref(size)), OK)
    small = create_string_buffer(8)
    check("serializeFMUstate small buffer", lambda: cs.fmi2SerializeFMUstate(c, good, small, 8), ERROR)
    buf = create_string_buffer(size.value)
    check("serializeFMUstate", lambda: cs.fmi2SerializeFMUstate(c, good, buf, size.value), OK)
    tampered = bytearray(buf.raw)
    tampered[80:84] = b"\xff" * 4          # the state-machine field of the core
    tb = create_string_buffer(bytes(tampered), len(tampered))
    check("deSerializeFMUstate tampered", lambda: cs.fmi2DeSerializeFMUstate(c, tb, len(tampered), byref(out_state)), ERROR)
    check("deSerializeFMUstate truncated", lambda: cs.fmi2DeSerializeFMUstate(c, buf, size.value - 1, byref(out_state)), ERROR)
    check("freeFMUstate", lambda: cs.fmi2FreeFMUstate(c, byref(good)), OK)
    check("freeFMUstate twice (NULL now)", lambda: cs.fmi2FreeFMUstate(c, byref(good)), OK)
    check("freeFMUstate NULL pointer", lambda: cs.fmi2FreeFMUstate(c, None), ERROR)
    check("terminate", lambda: cs.fmi2Terminate(c), OK)
    check("doStep after terminate", lambda: cs.fmi2DoStep(c, 3.5e-3, 1e-3, fmi2True), ERROR)
    check("setReal input after terminate", lambda: cs.fmi2SetReal(c, vr(VR["T_drive"]), 1, dbl(1.0)), ERROR)
    check("getReal after terminate", lambda: cs.fmi2GetReal(c, vr(VR["w1"]), 1, dbl(0)), OK)
    check("terminate twice", lambda: cs.fmi2Terminate(c), ERROR)
    check("reset", lambda: cs.fmi2Reset(c), OK)
    check("setupExperiment after reset", lambda: cs.fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), OK)
    check("init after reset", lambda: cs.fmi2EnterInitializationMode(c) or cs.fmi2ExitInitializationMode(c), OK)
    check("reset restored start values", lambda: 0 if cs.getReal([VR["w1"], VR["c2"]]) == [0.0, 0.05] else 99, OK)
    check("doStep after reset", lambda: cs.fmi2DoStep(c, 0.0, 1e-3, fmi2True), OK)
    check("calls on NULL instance", lambda: cs.fmi2DoStep(None, 0.0, 1e-3, fmi2True), ERROR, needs_log=False)
    check("getReal on NULL instance", lambda: cs.fmi2GetReal(None, vr(0), 1, dbl(0)), ERROR, needs_log=False)
    cs.fmi2FreeInstance(c)
    # Freeing twice is undefined behaviour in FMI; the wrapper detects it by the instance's magic
    # number, which a sanitizer flags as a use after free: GR_FMU_SANITIZE=1 skips these cases.
    skip_ub = bool(os.environ.get("GR_FMU_SANITIZE"))
    if not skip_ub:
        check("freeInstance twice", lambda: cs.fmi2FreeInstance(c), OK, needs_log=False)
    check("freeInstance NULL", lambda: cs.fmi2FreeInstance(None), OK, needs_log=False)

    # instantiate with bad arguments
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    res = cs.fmi2Instantiate(b"x", 1, b"{00000000-0000-0000-0000-000000000000}", b"", byref(cb), fmi2False, fmi2False)
    results.append({"case": "instantiate wrong GUID", "status": 0 if res else 3, "expect": 3,
                    "ok": not res and any("GUID" in m[2] for m in log), "log": log[-1][2] if log else ""})
    del log[:]
    res = cs.fmi2Instantiate(b"", 1, md.guid.encode(), b"", byref(cb), fmi2False, fmi2False)
    results.append({"case": "instantiate empty name", "status": 0 if res else 3, "expect": 3,
                    "ok": not res and bool(log), "log": log[-1][2] if log else ""})
    res = cs.fmi2Instantiate(b"x", 7, md.guid.encode(), b"", byref(cb), fmi2False, fmi2False)
    results.append({"case": "instantiate bad type", "status": 0 if res else 3, "expect": 3, "ok": not res, "log": ""})
    res = cs.fmi2Instantiate(b"x", 1, md.guid.encode(), None, None, fmi2False, fmi2False)
    results.append({"case": "instantiate NULL callbacks", "status": 0 if res else 3, "expect": 3, "ok": not res, "log": ""})
    cs.freeLibrary()

    # --- Model Exchange --------------------------------------------------------------------
    me, md = _open(fmu_path, kind="me", logger=logger, name="me")
    m = me.component
    ev = fmi2EventInfo()
    x4 = dbl(0, 0, 0, 0)
    check("ME getDerivatives in instantiated", lambda: me.fmi2GetDerivatives(m, x4, 4), ERROR)
    do_step = _raw(me, "fmi2DoStep", c_void_p, c_double, c_double, c_int)
    check("CS doStep on ME instance", lambda: do_step(m, 0.0, 1e-3, 1), ERROR)
    check("ME setupExperiment", lambda: me.fmi2SetupExperiment(m, fmi2False, 0.0, 0.0, fmi2False, 0.0), OK)
    check("ME enterInitializationMode", lambda: me.fmi2EnterInitializationMode(m), OK)
    check("ME newDiscreteStates in init", lambda: me.fmi2NewDiscreteStates(m, byref(ev)), ERROR)
    check("ME exitInitializationMode", lambda: me.fmi2ExitInitializationMode(m), OK)
    check("ME newDiscreteStates NULL", lambda: me.fmi2NewDiscreteStates(m, None), ERROR)
    check("ME newDiscreteStates", lambda: me.fmi2NewDiscreteStates(m, byref(ev)), OK)
    check("ME setContinuousStates in event mode", lambda: me.fmi2SetContinuousStates(m, x4, 4), ERROR)
    check("ME enterContinuousTimeMode", lambda: me.fmi2EnterContinuousTimeMode(m), OK)
    check("ME newDiscreteStates in continuous mode", lambda: me.fmi2NewDiscreteStates(m, byref(ev)), ERROR)
    check("ME setContinuousStates wrong nx", lambda: me.fmi2SetContinuousStates(m, x4, 3), ERROR)
    check("ME setContinuousStates NaN", lambda: me.fmi2SetContinuousStates(m, dbl(0, float("nan"), 0, 0), 4), ERROR)
    check("ME setContinuousStates NULL", lambda: me.fmi2SetContinuousStates(m, None, 4), ERROR)
    check("ME getDerivatives wrong nx", lambda: me.fmi2GetDerivatives(m, x4, 5), ERROR)
    check("ME getEventIndicators wrong ni", lambda: me.fmi2GetEventIndicators(m, x4, 1), ERROR)
    check("ME setTime NaN", lambda: me.fmi2SetTime(m, float("nan")), ERROR)
    check("ME setReal NaN input", lambda: me.fmi2SetReal(m, vr(VR["T_drive"]), 1, dbl(float("inf"))), ERROR)
    check("ME setReal tunable parameter in continuous mode", lambda: me.fmi2SetReal(m, vr(VR["c2"]), 1, dbl(0.1)), ERROR)
    check("ME setReal input in continuous mode", lambda: me.fmi2SetReal(m, vr(VR["T_drive"]), 1, dbl(2.0)), OK)
    check("ME getDerivatives", lambda: me.fmi2GetDerivatives(m, x4, 4), OK)
    check("ME derivative value", lambda: 0 if abs(x4[2] - 2.0 / 0.01) < 1e-12 else 99, OK)
    check("ME completedIntegratorStep NULL", lambda: me.fmi2CompletedIntegratorStep(m, fmi2True, None, None), ERROR)
    check("ME completedIntegratorStep", lambda: me.fmi2CompletedIntegratorStep(m, fmi2True, ctypes.pointer(c_int()), ctypes.pointer(c_int())), OK)
    check("ME getDirectionalDerivative", lambda: me.fmi2GetDirectionalDerivative(m, vr(VR["der(w1)"]), 1, vr(VR["w1"]), 1, dbl(1.0), dbl(0)), ERROR)
    check("ME enterEventMode", lambda: me.fmi2EnterEventMode(m), OK)
    check("ME setReal tunable parameter in event mode", lambda: me.fmi2SetReal(m, vr(VR["c2"]), 1, dbl(0.1)), OK)
    check("ME setReal fixed parameter in event mode", lambda: me.fmi2SetReal(m, vr(VR["J1"]), 1, dbl(0.1)), ERROR)
    set_der = _raw(me, "fmi2SetRealInputDerivatives", c_void_p, POINTER(c_uint), ctypes.c_size_t, POINTER(c_int), POINTER(c_double))
    check("CS setRealInputDerivatives on ME instance", lambda: set_der(m, vr(VR["T_drive"]), 1, (c_int * 1)(1), dbl(1.0)), ERROR)
    check("ME terminate", lambda: me.fmi2Terminate(m), OK)
    check("ME getContinuousStates after terminate", lambda: me.fmi2GetContinuousStates(m, x4, 4), OK)
    me.fmi2FreeInstance(m)
    if not skip_ub:
        check("ME freeInstance twice", lambda: me.fmi2FreeInstance(m), OK, needs_log=False)
    me.freeLibrary()
    return {"results": results}


def worker_discard(fmu_path):
    """An integrator failure inside doStep: fmi2Discard, status queries, rollback via FMU state."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated, fmi2DoStepStatus
    log = []
    fmu, _ = _open(fmu_path, logger=lambda env, name, status, cat, msg: log.append((status, msg.decode())))
    fmu.setupExperiment(tolerance=1e-8, startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([VR["T_drive"], VR["T_load"]], [3.0, 0.5])
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
    before = fmu.getFMUstate()
    x_before = fmu.getReal([VR[v] for v in ("phi2", "d", "w1", "w2")])
    status = 0
    try:
        fmu.doStep(1e-3, 0.05)            # far more integrator steps than the budget allows
    except FMICallException as e:
        status = e.status
    res = {"status": status, "log": [m for s, m in log if s == 2],
           "terminated": fmu.getBooleanStatus(fmi2Terminated),
           "last_time": fmu.getRealStatus(fmi2LastSuccessfulTime),
           "step_status": fmu.getStatus(fmi2DoStepStatus),
           "x_failed": fmu.getReal([VR[v] for v in ("phi2", "d", "w1", "w2")])}
    try:
        fmu.doStep(res["last_time"], 1e-3)
        res["step_after_failure"] = 0
    except FMICallException as e:
        res["step_after_failure"] = e.status
    fmu.setFMUstate(before)               # roll back and continue with small steps
    res["x_restored"] = fmu.getReal([VR[v] for v in ("phi2", "d", "w1", "w2")])
    res["x_before"] = x_before
    t = 1e-3
    for k in range(5):
        fmu.doStep(t, 1e-4)
        t += 1e-4
    res["continued_to"] = t
    fmu.freeFMUstate(before)
    fmu.terminate()
    fmu.freeInstance()
    return res


def worker_fuzz(fmu_path, seed, n_calls):
    """Random call sequences with random (often invalid) arguments on a few instances.

    Only checks that nothing crashes and every status is a valid fmi2Status; the worker itself
    never passes freed instances or freed FMU states (that is undefined behaviour in FMI)."""
    import ctypes
    import random
    from ctypes import POINTER, byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2EventInfo

    rng = random.Random(seed)
    md = read_model_description(fmu_path)
    unzip = extract(fmu_path)
    lib = ctypes.CDLL(os.path.join(unzip, "binaries", "linux64", md.coSimulation.modelIdentifier + ".so"))
    P = POINTER
    sig = {
        "fmi2Instantiate": (c_void_p, [c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int]),
        "fmi2FreeInstance": (None, [c_void_p]),
        "fmi2SetupExperiment": (c_int, [c_void_p, c_int, c_double, c_double, c_int, c_double]),
        "fmi2EnterInitializationMode": (c_int, [c_void_p]), "fmi2ExitInitializationMode": (c_int, [c_void_p]),
        "fmi2Terminate": (c_int, [c_void_p]), "fmi2Reset": (c_int, [c_void_p]),
        "fmi2GetReal": (c_int, [c_void_p, P(c_uint), c_size_t, P(c_double)]),
        "fmi2SetReal": (c_int, [c_void_p, P(c_uint), c_size_t, P(c_double)]),
        "fmi2GetInteger": (c_int, [c_void_p, P(c_uint), c_size_t, P(c_int)]),
        "fmi2SetInteger": (c_int, [c_void_p, P(c_uint), c_size_t, P(c_int)]),
        "fmi2GetBoolean": (c_int, [c_void_p, P(c_uint), c_size_t, P(c_int)]),
        "fmi2SetDebugLogging": (c_int, [c_void_p, c_int, c_size_t, P(c_char_p)]),
        "fmi2GetFMUstate": (c_int, [c_void_p, P(c_void_p)]), "fmi2SetFMUstate": (c_int, [c_void_p, c_void_p]),
        "fmi2FreeFMUstate": (c_int, [c_void_p, P(c_void_p)]),
        "fmi2SerializedFMUstateSize": (c_int, [c_void_p, c_void_p, P(c_size_t)]),
        "fmi2SerializeFMUstate": (c_int, [c_void_p, c_void_p, c_char_p, c_size_t]),
        "fmi2DeSerializeFMUstate": (c_int, [c_void_p, c_char_p, c_size_t, P(c_void_p)]),
        "fmi2EnterEventMode": (c_int, [c_void_p]), "fmi2NewDiscreteStates": (c_int, [c_void_p, P(fmi2EventInfo)]),
        "fmi2EnterContinuousTimeMode": (c_int, [c_void_p]),
        "fmi2CompletedIntegratorStep": (c_int, [c_void_p, c_int, P(c_int), P(c_int)]),
        "fmi2SetTime": (c_int, [c_void_p, c_double]),
        "fmi2SetContinuousStates": (c_int, [c_void_p, P(c_double), c_size_t]),
        "fmi2GetDerivatives": (c_int, [c_void_p, P(c_double), c_size_t]),
        "fmi2GetEventIndicators": (c_int, [c_void_p, P(c_double), c_size_t]),
        "fmi2GetContinuousStates": (c_int, [c_void_p, P(c_double), c_size_t]),
        "fmi2GetNominalsOfContinuousStates": (c_int, [c_void_p, P(c_double), c_size_t]),
        "fmi2SetRealInputDerivatives": (c_int, [c_void_p, P(c_uint), c_size_t, P(c_int), P(c_double)]),
        "fmi2GetRealOutputDerivatives": (c_int, [c_void_p, P(c_uint), c_size_t, P(c_int), P(c_double)]),
        "fmi2DoStep": (c_int, [c_void_p, c_double, c_double, c_int]),
        "fmi2CancelStep": (c_int, [c_void_p]),
        "fmi2GetStatus": (c_int, [c_void_p, c_int, P(c_int)]),
        "fmi2GetRealStatus": (c_int, [c_void_p, c_int, P(c_double)]),
        "fmi2GetBooleanStatus": (c_int, [c_void_p, c_int, P(c_int)]),
    }
    F = {}
    for name, (res, args) in sig.items():
        f = getattr(lib, name)
        f.restype, f.argtypes = res, args
        F[name] = f
    n_log = [0]

    def logger(env, name, status, cat, msg):
        n_log[0] += 1

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    guid = md.guid.encode()
    n_vr = len(md.modelVariables)
    insts, states = [], []          # (component, kind, time)
    counts = {}
    bad_status = []

    def vrs(k):
        return (c_uint * k)(*[rng.choice([rng.randrange(n_vr), rng.randrange(n_vr), 2**32 - 1, n_vr, 10**6])
                               for _ in range(k)])

    def vals(k):
        return (c_double * max(k, 1))(*[rng.choice([0.0, 1.0, -1.0, 0.5, 1e-3, 1e6, -1e6, math.nan, math.inf,
                                                   rng.uniform(-2, 2)]) for _ in range(max(k, 1))])

    def arr(k):
        return (c_double * max(k, 1))()

    for i in range(n_calls):
        if not insts or (len(insts) < 3 and rng.random() < 0.05):
            kind = rng.choice([0, 1])
            c = F["fmi2Instantiate"](b"f%d" % i, kind, guid if rng.random() < 0.95 else b"{bad}", b"",
                                     ctypes.cast(byref(cb), c_void_p), 0, rng.choice([0, 1]))
            if c:
                insts.append([c, kind, 0.0])
            continue
        inst = rng.choice(insts)
        c, kind, t = inst
        op = rng.choice(list(sig))
        k = rng.choice([0, 1, 2, 3])
        st = None
        if op == "fmi2Instantiate":
            continue
        elif op == "fmi2FreeInstance":
            if rng.random() < 0.3:
                for s_ in [s_ for s_ in states if s_[1] == c]:
                    states.remove(s_)
                F[op](c)
                insts.remove(inst)
            continue
        elif op == "fmi2SetupExperiment":
            st = F[op](c, rng.choice([0, 1]), rng.choice([1e-6, 1e-9, -1.0, math.nan]), rng.choice([0.0, 0.0, 1.0, math.nan]),
                       rng.choice([0, 1]), rng.choice([0.02, 1.0, -1.0]))
            inst[2] = 0.0
        elif op in ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate", "fmi2Reset",
                    "fmi2EnterEventMode", "fmi2EnterContinuousTimeMode", "fmi2CancelStep"):
            st = F[op](c)
            if op == "fmi2Reset":
                inst[2] = 0.0
        elif op in ("fmi2GetReal", "fmi2SetReal"):
            st = F[op](c, vrs(k) if rng.random() > 0.05 else None, k, (vals(k) if op == "fmi2SetReal" else arr(k))
                       if rng.random() > 0.05 else None)
        elif op in ("fmi2GetInteger", "fmi2SetInteger", "fmi2GetBoolean"):
            st = F[op](c, vrs(k), k, (c_int * max(k, 1))())
        elif op == "fmi2SetDebugLogging":
            cats = (c_char_p * 2)(rng.choice([b"logEvents", b"logAll", b"bogus"]), b"logStatusError")
            st = F[op](c, rng.choice([0, 1]), rng.choice([0, 1, 2]), cats)
        elif op == "fmi2GetFMUstate":
            s = c_void_p()
            st = F[op](c, byref(s))
            if st == 0 and s.value:
                states.append([s, c])
        elif op in ("fmi2SetFMUstate", "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2FreeFMUstate"):
            if not states:
                continue
            entry = rng.choice(states)
            s, owner = entry
            if owner not in [x[0] for x in insts]:
                continue
            if op == "fmi2SetFMUstate":
                st = F[op](c, s)
            elif op == "fmi2FreeFMUstate":
                st = F[op](owner, byref(s))
                states.remove(entry)
            else:
                size = c_size_t()
                st = F["fmi2SerializedFMUstateSize"](c, s, byref(size))
                if st == 0:
                    buf = ctypes.create_string_buffer(size.value)
                    st = F["fmi2SerializeFMUstate"](c, s, buf, size.value if rng.random() < 0.8 else 3)
                    if st == 0:
                        raw = bytearray(buf.raw)
                        if rng.random() < 0.5:
                            raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
                        out = c_void_p()
                        st2 = F["fmi2DeSerializeFMUstate"](c, bytes(raw), len(raw), byref(out))
                        if st2 == 0 and out.value:
                            states.append([out, c])
                        elif st2 not in (0, 1, 2, 3):
                            bad_status.append((op, st2))
        elif op == "fmi2DeSerializeFMUstate":
            junk = bytes(rng.randrange(256) for _ in range(rng.choice([0, 8, 100, 400])))
            out = c_void_p()
            st = F[op](c, junk, len(junk), byref(out))
        elif op == "fmi2NewDiscreteStates":
            ev = fmi2EventInfo()
            st = F[op](c, byref(ev) if rng.random() > 0.05 else None)
        elif op == "fmi2CompletedIntegratorStep":
            a, b = c_int(), c_int()
            st = F[op](c, 1, byref(a), byref(b))
        elif op == "fmi2SetTime":
            t2 = rng.choice([t + 1e-4, t, math.nan, -1.0])
            st = F[op](c, t2)
        elif op in ("fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2GetEventIndicators",
                    "fmi2GetContinuousStates", "fmi2GetNominalsOfContinuousStates"):
            n = rng.choice([0, 1, 2, 4, 4, 4, 5])
            st = F[op](c, vals(max(n, 5)) if op == "fmi2SetContinuousStates" else arr(max(n, 5)), n)
        elif op in ("fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives"):
            st = F[op](c, vrs(k), k, (c_int * max(k, 1))(*[rng.choice([0, 1, 2])] * max(k, 1)),
                       vals(k) if op.startswith("fmi2Set") else arr(k))
        elif op == "fmi2DoStep":
            h = rng.choice([1e-3, 5e-4, 1e-4, 2e-2, 0.0, -1e-3, math.nan, math.inf, 1e-300])
            tc = rng.choice([t, t, t, t + 1.0, math.nan])
            st = F[op](c, tc, h, 1)
            if st in (0, 1):
                inst[2] = tc + h
            elif st == 2:
                rs = c_double()
                if F["fmi2GetRealStatus"](c, 2, byref(rs)) == 0:
                    inst[2] = rs.value
        elif op in ("fmi2GetStatus", "fmi2GetBooleanStatus"):
            v = c_int()
            st = F[op](c, rng.choice([0, 1, 2, 3, 9]), byref(v) if rng.random() > 0.05 else None)
        elif op == "fmi2GetRealStatus":
            v = c_double()
            st = F[op](c, rng.choice([0, 1, 2, 3, 9]), byref(v))
        counts[op] = counts.get(op, 0) + 1
        if st is not None and st not in (0, 1, 2, 3):
            bad_status.append((op, st))
    for s, owner in states:
        if owner in [x[0] for x in insts]:
            F["fmi2FreeFMUstate"](owner, byref(s))
    for c, _, _ in insts:
        F["fmi2FreeInstance"](c)
    return {"counts": counts, "bad_status": bad_status, "n_log": n_log[0]}


def _main():
    name, args = sys.argv[1], json.loads(sys.argv[2])
    fn = globals()["worker_" + name]
    res = fn(**args)
    print("RESULT:" + json.dumps(res), flush=True)


if __name__ == "__main__":
    _main()
    sys.exit(0)


# ----------------------------------------------------------------------------------------------
# in-process part (pytest)

from gearrattle.fmu_export.fmu import FmuLayout, FmuMetadata, build_fmu  # noqa: E402


def reference(p, x0, breaks, ufun, t_eval, rtol=1e-12, max_step=5e-5):
    """Independent scipy solution of the toy model.

    Integrates segment by segment between the input breakpoints (``ufun(t, k)`` gives the inputs
    on segment k), locating the flank contacts with terminal events; the contact state is
    switched by the direction of the crossing (not by the C model's logic).  ``max_step`` keeps
    steps short enough that no pair of crossings hides inside one step (free flight under a
    constant or ramp torque is a cubic that DOP853 would otherwise cross in a single step).
    """
    from scipy.integrate import solve_ivp

    J1, J2, k, c, b, c1, c2 = (p[n] for n in ("J1", "J2", "k", "c", "b", "c1", "c2"))

    def rhs(t, x, mode, kseg):
        Td, Tl = ufun(t, kseg)
        T = 0.0 if mode == 0 else k * (x[1] - mode * b) + c * (x[2] - x[3])
        return [x[3], x[2] - x[3], (Td - T - c1 * x[2]) / J1, (T - c2 * x[3] - Tl) / J2]

    def event(fun, direction):
        f = lambda t, x, *a: fun(x)
        f.terminal, f.direction = True, direction
        return f

    watch = {  # mode -> [(event, new mode)]
        0: [(event(lambda x: x[1] - b, 1), 1), (event(lambda x: x[1] + b, -1), -1)],
        1: [(event(lambda x: x[1] - b, -1), 0)],
        -1: [(event(lambda x: x[1] + b, 1), 0)],
    }
    atol = np.array([1e-13, 1e-15, 1e-11, 1e-11])
    t_eval = np.asarray(t_eval, float)
    X = np.full((len(t_eval), 4), np.nan)
    M = np.zeros(len(t_eval), int)
    x, mode, t, n_events = np.array(x0, float), 0, breaks[0], 0
    for kseg in range(len(breaks) - 1):
        t1 = breaks[kseg + 1]
        while t < t1:
            evs = watch[mode]
            sol = solve_ivp(rhs, (t, t1), x, method="DOP853", rtol=rtol, atol=atol, args=(mode, kseg),
                            events=[e for e, _ in evs], dense_output=True, max_step=max_step)
            assert sol.status >= 0, sol.message
            t_end = sol.t[-1]
            idx = np.where((t_eval >= t) & (t_eval <= t_end))[0]
            if len(idx):
                X[idx] = sol.sol(t_eval[idx]).T
                M[idx] = mode
            x = sol.y[:, -1].copy()
            if sol.status == 1:
                mode = next(nm for (e, nm), te in zip(evs, sol.t_events) if len(te))
                n_events += 1
            t = t_end
    return X, M, n_events


def _rel_err(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _cs_signals():
    tgrid = np.round(np.arange(0.0, T_CS + 0.5 * H_CS, H_CS), 12)
    ud = np.array([TOY.drive_torque(t) for t in tgrid])
    return tgrid, ud


@pytest.fixture(scope="module")
def toy_source():
    return TOY_C.read_text()


@pytest.fixture(scope="module")
def build_times():
    return {}


@pytest.fixture(scope="module")
def toy_fmu(tmp_path_factory, toy_source, build_times):
    out = tmp_path_factory.mktemp("fmu") / "fmu_toy.fmu"
    t0 = time.perf_counter()
    path = build_fmu(toy_source, TOY.META, out, model_identifier=MODEL_ID,
                     description="toy backlash model", default_experiment=(0.0, T_CS, H_CS, 1e-6))
    build_times["rodas4"] = time.perf_counter() - t0
    return str(path)


@pytest.fixture(scope="module")
def toy_fmu_dopri5(tmp_path_factory, toy_source, build_times):
    out = tmp_path_factory.mktemp("fmu5") / "fmu_toy_dopri5.fmu"
    t0 = time.perf_counter()
    path = build_fmu(toy_source, FmuMetadata.from_dict(TOY.META), out, model_identifier="fmu_toy_dopri5",
                     default_experiment=(0.0, T_CS, H_CS, 1e-6), cs_method="dopri5")
    build_times["dopri5"] = time.perf_counter() - t0
    return str(path)


def test_build_and_validate(toy_fmu, build_times):
    from fmpy.validation import validate_fmu

    assert validate_fmu(toy_fmu) == []
    with zipfile.ZipFile(toy_fmu) as zf:
        names = set(zf.namelist())
        md = zf.read("modelDescription.xml").decode()
    assert "modelDescription.xml" in names
    assert f"binaries/linux64/{MODEL_ID}.so" in names
    for f in ("gr_fmu.c", "gr_fmu_model.c", f"{MODEL_ID}_model.c", "fmi2_wrapper.c", "gr_integrators.c", "fmu_layout.h", "gr_model.h",
              "gr_integrators.h", "fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        assert f"sources/{f}" in names, f
    from fmpy import read_model_description

    d = read_model_description(toy_fmu)
    for iface in (d.modelExchange, d.coSimulation):
        assert iface.modelIdentifier == MODEL_ID
        assert iface.canGetAndSetFMUstate and iface.canSerializeFMUstate
        assert not iface.canBeInstantiatedOnlyOncePerProcess
    assert d.coSimulation.canHandleVariableCommunicationStepSize
    assert d.coSimulation.canInterpolateInputs
    src = d.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert src == ["gr_fmu.c", "gr_fmu_model.c"]      # they include the integrators + wrapper, and the model
    assert md.count("<SourceFiles>") == 2
    assert d.numberOfEventIndicators == 2 and d.numberOfContinuousStates == 4
    assert d.defaultExperiment.stopTime == str(T_CS) or float(d.defaultExperiment.stopTime) == T_CS
    assert d.guid.startswith("{") and len(d.guid) == 38
    print(f"build time (rodas4): {build_times['rodas4']:.2f} s")


def test_guid_deterministic_and_content_dependent(tmp_path, toy_source):
    from fmpy import read_model_description

    a = build_fmu(toy_source, TOY.META, tmp_path / "a.fmu", model_identifier=MODEL_ID)
    b = build_fmu(toy_source, TOY.META, tmp_path / "b.fmu", model_identifier=MODEL_ID)
    meta = dict(TOY.META, parameters=[list(p) for p in TOY.PARAMETERS])
    meta["parameters"][2][2] = 3.0e4                      # another default stiffness
    c = build_fmu(toy_source, meta, tmp_path / "c.fmu", model_identifier=MODEL_ID)
    ga, gb, gc = (read_model_description(str(p)).guid for p in (a, b, c))
    assert ga == gb
    assert ga != gc


def test_model_variables_match_metadata(toy_fmu):
    from fmpy import read_model_description

    d = read_model_description(toy_fmu)
    meta = FmuMetadata.from_dict(TOY.META)
    lay = FmuLayout(nx=4, ny=3, nu=2, np=7, nm=1)
    vars_ = d.modelVariables
    assert [v.name for v in vars_] == meta.variable_names()
    assert [v.valueReference for v in vars_] == list(range(lay.vr_end))
    units = {u.name for u in d.unitDefinitions}
    by_name = {v.name: v for v in vars_}
    for i, s in enumerate(meta.states):
        v, dv = by_name[s.name], by_name[s.derivative_name]
        assert (v.causality, v.variability, v.initial) == ("local", "continuous", "exact")
        assert v.unit == s.unit and float(v.start) == s.start and v.valueReference == lay.vr_x + i
        assert dv.derivative is v and dv.valueReference == lay.vr_dx + i
        assert (dv.causality, dv.initial) == ("local", "calculated") and dv.start is None
        assert dv.unit == {"rad": "rad/s", "rad/s": "rad/s2"}[s.unit]
    for i, o in enumerate(meta.outputs):
        v = by_name[o.name]
        assert (v.causality, v.variability, v.initial, v.unit) == ("output", "continuous", "calculated", o.unit)
        assert v.valueReference == lay.vr_y + i
    for i, u in enumerate(meta.inputs):
        v = by_name[u.name]
        assert (v.causality, v.variability, v.unit, float(v.start)) == ("input", "continuous", u.unit, u.start)
        assert v.valueReference == lay.vr_u + i
    for i, p in enumerate(meta.parameters):
        v = by_name[p.name]
        assert v.causality == "parameter" and v.unit == p.unit and float(v.start) == p.start
        assert v.variability == ("tunable" if p.tunable else "fixed")
        assert v.valueReference == lay.vr_p + i
    mv = by_name["contact"]
    assert (mv.type, mv.causality, mv.variability, mv.valueReference) == ("Integer", "local", "discrete", lay.vr_mode)
    for v in vars_:
        if v.unit:
            assert v.unit in units
    assert [u.variable.name for u in d.outputs] == [o.name for o in meta.outputs]
    assert [u.variable.name for u in d.derivatives] == [s.derivative_name for s in meta.states]
    assert {u.variable.name for u in d.initialUnknowns} == {s.derivative_name for s in meta.states} | {o.name for o in meta.outputs}
    # base units were derived for the composite units
    nm_unit = next(u for u in d.unitDefinitions if u.name == "N.m/rad")
    assert (nm_unit.baseUnit.kg, nm_unit.baseUnit.m, nm_unit.baseUnit.s, nm_unit.baseUnit.rad) == (1, 2, -2, -1)


def test_metadata_formats_and_checks(tmp_path, toy_source):
    a = FmuMetadata.from_dict(TOY.META)
    b = FmuMetadata.from_dict({
        "states": [dict(name=s[0], unit=s[1], start=s[2], description=s[3], derivative=s[4]) for s in TOY.STATES],
        "outputs": [dict(name=o[0], unit=o[1], description=o[2]) for o in TOY.OUTPUTS],
        "inputs": [dict(name=u[0], unit=u[1], start=u[2], description=u[3]) for u in TOY.INPUTS],
        "parameters": [dict(name=p[0], unit=p[1], start=p[2], description=p[3], tunable=p[4]) for p in TOY.PARAMETERS],
        "modes": [dict(name=m[0], description=m[1]) for m in TOY.MODES],
        "model_name": TOY.META["model_name"], "description": TOY.META["description"],
    })
    assert a == b
    with pytest.raises(ValueError, match="used twice"):
        FmuMetadata(states=[("x", "rad")], outputs=[("x", "rad")])
    with pytest.raises(ValueError, match="not finite"):
        FmuMetadata(inputs=[("u", "N.m", float("nan"))])
    with pytest.raises(ValueError, match="unknown field"):
        FmuMetadata(states=[{"name": "x", "colour": "red"}])
    bad = dict(TOY.META, states=TOY.STATES[:3])
    with pytest.raises(ValueError, match="states: metadata has 3, the model has 4"):
        build_fmu(toy_source, bad, tmp_path / "bad.fmu", model_identifier=MODEL_ID)
    with pytest.raises(ValueError, match="C identifier"):
        build_fmu(toy_source, TOY.META, tmp_path / "bad.fmu", model_identifier="has space")
    assert not (tmp_path / "bad.fmu").exists()


def test_model_exchange_cvode_matches_scipy(toy_fmu):
    te = np.round(np.arange(0.0, T_ME + 0.5 * DT_ME, DT_ME), 12)
    X, _, n_events = reference(TOY.PARAM_VALUES, X0_ME, [0.0, T_ME], lambda t, k: U_ME, te)
    assert n_events >= 20
    r = _run_worker("simulate", fmu_path=toy_fmu, fmi_type="ModelExchange", tol=1e-10, stop=T_ME,
                    interval=DT_ME, start_values={"w1": X0_ME[2], "T_drive": U_ME[0], "T_load": U_ME[1]},
                    outputs=["phi2", "d", "w1", "w2", "w_rel", "P_drive"])
    t = np.array(r["time"])
    # fmpy records events twice (before/after); take the last sample at each grid time
    idx = [np.where(np.abs(t - ti) < 1e-12)[0][-1] for ti in te]
    for j, n in enumerate(("phi2", "d", "w1", "w2")):
        err = _rel_err(np.array(r[n])[idx], X[:, j])
        assert err < 1e-5, (n, err)
    assert _rel_err(np.array(r["w_rel"])[idx], X[:, 2] - X[:, 3]) < 1e-5
    assert _rel_err(np.array(r["P_drive"])[idx], U_ME[0] * X[:, 2]) < 1e-5
    print(f"ME CVode wall time: {r['wall']:.3f} s, {n_events} events")


@pytest.mark.parametrize("method", ["rodas4", "dopri5"])
def test_co_simulation_matches_scipy(method, request):
    fmu = request.getfixturevalue("toy_fmu" if method == "rodas4" else "toy_fmu_dopri5")
    tgrid, ud = _cs_signals()
    # fmpy's CS master applies the input at each communication point and holds it over the step
    X, M, n_events = reference(TOY.PARAM_VALUES, [0, 0, 0, 0], tgrid, lambda t, k: (ud[k], TOY.LOAD_TORQUE), tgrid)
    assert n_events >= 10
    signals = [[t, u, TOY.LOAD_TORQUE] for t, u in zip(tgrid, ud)]
    r = _run_worker("simulate", fmu_path=fmu, fmi_type="CoSimulation", tol=1e-9, stop=T_CS, interval=H_CS,
                    signals=signals, outputs=["phi2", "d", "w1", "w2", "contact"])
    assert np.allclose(r["time"], tgrid, rtol=0, atol=1e-12)
    for j, n in enumerate(("phi2", "d", "w1", "w2")):
        err = _rel_err(r[n], X[:, j])
        assert err < 1e-5, (n, err)
    assert np.mean(np.array(r["contact"]) == M) > 0.98    # modes agree except right at an event
    print(f"CS {method} wall time: {r['wall']:.3f} s, {n_events} events")


def test_co_simulation_input_derivatives(toy_fmu):
    a, s, h, stop = 0.2, 60.0, 1e-3, 0.05      # T_drive ramps from 0.2 to 3.2 N.m
    r = _run_worker("cs_ramp", fmu_path=toy_fmu, tol=1e-8, stop=stop, h=h, a=a, s=s)
    rows = np.array(r["rows"])
    X, _, n_events = reference(TOY.PARAM_VALUES, [0, 0, 0, 0], [0.0, stop],
                               lambda t, k: (a + s * t, TOY.LOAD_TORQUE), rows[:, 0])
    assert n_events >= 1
    for j in range(4):
        assert _rel_err(rows[:, 1 + j], X[:, j]) < 1e-5, j
    # after each step the input sits at its extrapolated value; without new derivatives it is held
    assert np.allclose(r["u_after"], a + s * rows[:, 0], rtol=1e-14, atol=1e-13)
    assert r["held"] == pytest.approx(a + s * stop, rel=1e-14)


def test_two_instances_are_independent(toy_fmu):
    r = _run_worker("two_instances", fmu_path=toy_fmu, stop=0.03, h=H_CS)
    for name in ("A", "B"):
        assert r["together"][name] == r["alone"][name], name   # bit for bit
    assert r["alone"]["A"] != r["alone"]["B"]


def test_fmu_state_round_trip(toy_fmu):
    r = _run_worker("fmu_state", fmu_path=toy_fmu, h=H_CS, n1=40, n2=60)
    assert r["first"] == r["second"] == r["third"] == r["fourth"]    # exact continuation
    assert r["blob_len"] > 0
    assert r["me_before"][-1] == 1 and r["me_changed"][-1] == -1
    assert r["me_after"] == r["me_before"]


def test_misuse_returns_errors_and_does_not_crash(toy_fmu):
    r = _run_worker("misuse", fmu_path=toy_fmu)
    bad = [c for c in r["results"] if not c["ok"]]
    assert not bad, json.dumps(bad, indent=1)
    assert len(r["results"]) > 80


def test_runs_without_python(toy_fmu, tmp_path):
    """A plain C master (dlopen, no Python in the process) runs the CS binary."""
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        pytest.skip("no C compiler")
    unzip = tmp_path / "fmu"
    with zipfile.ZipFile(toy_fmu) as zf:
        zf.extractall(unzip)
    so = unzip / "binaries" / "linux64" / f"{MODEL_ID}.so"
    from fmpy import read_model_description

    guid = read_model_description(toy_fmu).guid
    master = tmp_path / "master.c"
    master.write_text(r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2FunctionTypes.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...)
{ (void)e; fprintf(stderr, "[%s %d %s] %s\n", n, (int)s, c, m); }
#define LOAD(T, name) T *name = (T *)dlsym(h, #name); if (!name) { printf("missing %s\n", #name); return 2; }
int main(int argc, char **argv) {
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { printf("dlopen: %s\n", dlerror()); return 2; }
    LOAD(fmi2InstantiateTYPE, fmi2Instantiate) LOAD(fmi2SetupExperimentTYPE, fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode) LOAD(fmi2DoStepTYPE, fmi2DoStep)
    LOAD(fmi2SetRealTYPE, fmi2SetReal) LOAD(fmi2GetRealTYPE, fmi2GetReal)
    LOAD(fmi2TerminateTYPE, fmi2Terminate) LOAD(fmi2FreeInstanceTYPE, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("c", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False);
    if (!c) return 3;
    fmi2ValueReference in[2] = {%(U0)d, %(U1)d}, st[2] = {%(X2)d, %(X3)d};
    double u[2] = {3.0, 0.5}, x[2];
    if (fmi2SetupExperiment(c, fmi2True, 1e-8, 0.0, fmi2False, 0.0) || fmi2EnterInitializationMode(c)
        || fmi2ExitInitializationMode(c)) return 4;
    for (int k = 0; k < 40; k++) {
        if (fmi2SetReal(c, in, 2, u) != fmi2OK) return 5;
        if (fmi2DoStep(c, k * 1e-3, 1e-3, fmi2True) != fmi2OK) return 6;
    }
    fmi2GetReal(c, st, 2, x);
    printf("%%.17g %%.17g\n", x[0], x[1]);
    fmi2Terminate(c); fmi2FreeInstance(c); dlclose(h);
    return 0;
}
""".replace("%(U0)d", str(VR["T_drive"])).replace("%(U1)d", str(VR["T_load"]))
     .replace("%(X2)d", str(VR["w1"])).replace("%(X3)d", str(VR["w2"])).replace("%%", "%"))
    exe = tmp_path / "master"
    subprocess.run([cc, "-O1", "-I", str(unzip / "sources"), str(master), "-o", str(exe), "-ldl"], check=True)
    r = subprocess.run([str(exe), str(so), guid], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                       timeout=60, env={"PATH": os.environ.get("PATH", "")})
    assert r.returncode == 0, r.stdout + r.stderr
    w1, w2 = map(float, r.stdout.split())
    X, _, _ = reference(TOY.PARAM_VALUES, [0, 0, 0, 0], [0.0, 0.04], lambda t, k: (3.0, 0.5), [0.04])
    assert w1 == pytest.approx(X[0, 2], rel=1e-5) and w2 == pytest.approx(X[0, 3], rel=1e-5)
    # the binary links no Python and exports the FMI API (and only a few other symbols)
    dyn = subprocess.run(["readelf", "-d", str(so)], stdout=subprocess.PIPE, text=True).stdout if shutil.which("readelf") else ""
    assert "python" not in dyn.lower()
    if shutil.which("nm"):
        syms = subprocess.run(["nm", "-D", "--defined-only", str(so)], stdout=subprocess.PIPE, text=True).stdout
        exported = {ln.split()[-1] for ln in syms.splitlines() if ln.strip()}
        assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetDerivatives", "fmi2NewDiscreteStates"} <= exported
        assert not any(s.startswith("gr_") or s == "GR_MODEL" for s in exported), sorted(exported)


def test_fmpy_compile_rebuilds_from_sources(toy_fmu, tmp_path):
    if not shutil.which("cmake"):
        pytest.skip("cmake (needed by `fmpy compile`) not available")
    fmu = tmp_path / "rebuilt.fmu"
    shutil.copy(toy_fmu, fmu)
    with zipfile.ZipFile(fmu) as zf:
        old_so = zf.read(f"binaries/linux64/{MODEL_ID}.so")
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "fmpy.cli", "compile", str(fmu)], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, timeout=300, cwd=tmp_path)
    wall = time.perf_counter() - t0
    assert r.returncode == 0, r.stdout[-4000:]
    with zipfile.ZipFile(fmu) as zf:
        new_so = zf.read(f"binaries/linux64/{MODEL_ID}.so")
    assert new_so != old_so
    tgrid, ud = _cs_signals()
    n = 41
    signals = [[t, u, TOY.LOAD_TORQUE] for t, u in zip(tgrid[:n], ud[:n])]
    kw = dict(fmi_type="CoSimulation", tol=1e-8, stop=float(tgrid[n - 1]), interval=H_CS, signals=signals,
              outputs=["d", "w1", "w2"])
    a = _run_worker("simulate", fmu_path=str(fmu), **kw)
    b = _run_worker("simulate", fmu_path=toy_fmu, **kw)
    for v in ("d", "w1", "w2"):
        assert _rel_err(a[v], b[v]) < 1e-9, v
    print(f"fmpy compile: {wall:.1f} s")


@pytest.fixture(scope="module")
def toy_fmu_small_budget(tmp_path_factory, toy_source):
    out = tmp_path_factory.mktemp("fmub") / "fmu_toy_budget.fmu"
    return str(build_fmu(toy_source, TOY.META, out, model_identifier="fmu_toy_budget",
                         max_steps_per_do_step=200))


def test_failed_step_discards_and_rolls_back(toy_fmu_small_budget):
    r = _run_worker("discard", fmu_path=toy_fmu_small_budget)
    assert r["status"] == 2                                   # fmi2Discard
    assert r["log"] and "failed" in r["log"][0]
    assert r["terminated"] is True and r["step_status"] == 2
    assert 1e-3 < r["last_time"] < 1e-3 + 0.05                # partial progress is reported
    assert r["step_after_failure"] == 3                       # stepFailed: no further doStep
    assert r["x_restored"] == r["x_before"]
    assert r["continued_to"] == pytest.approx(1.5e-3)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_call_sequences_do_not_crash(toy_fmu_small_budget, seed):
    r = _run_worker("fuzz", fmu_path=toy_fmu_small_budget, seed=seed, n_calls=4000)
    assert r["bad_status"] == []
    assert sum(r["counts"].values()) > 2000
    assert r["n_log"] > 100


GAIN_C = r"""
#include "gr_model.h"
/* no states: y = k * u */
static void rhs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)x; (void)p; (void)u; (void)m; (void)o; }
static void outs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)x; (void)m; o[0] = p[0] * u[0]; }
const gr_model GR_MODEL = {0, 1, 1, 1, 0, 0, rhs, 0, outs, 0, 0, 0, 0, "gain", 0, 0};
"""

OSC_C = r"""
#include "gr_model.h"
/* undamped oscillator without inputs, events or modes: x = [phi, w], y = phi */
static void rhs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)u; (void)m; o[0] = x[1]; o[1] = -p[0] * p[0] * x[0]; }
static void jac(double t, const double *x, const double *p, const double *u, const int *m, double *J)
{ (void)t; (void)x; (void)u; (void)m; J[0] = 0; J[1] = 1; J[2] = -p[0] * p[0]; J[3] = 0; }
static void outs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)p; (void)u; (void)m; o[0] = x[0]; }
static const double atol[2] = {1e-9, 1e-8};
const gr_model GR_MODEL = {2, 1, 0, 1, 0, 0, rhs, jac, outs, 0, 0, 0, atol, "osc", 0, 0};
"""


def test_edge_case_models(tmp_path):
    """No states (static gain) and no inputs/events/modes (oscillator): build, validate, run."""
    from fmpy.validation import validate_fmu

    gain = build_fmu(GAIN_C, {"outputs": [("y", "N.m")], "inputs": [("u", "N.m", 2.0)],
                              "parameters": [("k", "1", 3.0, "gain", True)]},
                     tmp_path / "gain.fmu", model_identifier="gain")
    osc = build_fmu(OSC_C, {"states": [("phi", "rad", 1.0), ("w", "rad/s", 0.0)], "outputs": [("phi_out", "rad")],
                            "parameters": [("omega", "rad/s", 2 * math.pi * 10)]},
                    tmp_path / "osc.fmu", model_identifier="osc", default_experiment=(0, 0.2, 1e-3, 1e-6))
    assert validate_fmu(str(gain)) == [] and validate_fmu(str(osc)) == []
    for ft in ("ModelExchange", "CoSimulation"):
        r = _run_worker("simulate", fmu_path=str(gain), fmi_type=ft, tol=1e-6, stop=0.01, interval=1e-3,
                        start_values={"u": 2.0}, outputs=["y"])
        assert np.allclose(r["y"], 6.0)
        r = _run_worker("simulate", fmu_path=str(osc), fmi_type=ft, tol=1e-10, stop=0.2, interval=1e-3,
                        outputs=["phi_out", "w"])
        t = np.array(r["time"])
        assert _rel_err(r["phi_out"], np.cos(2 * math.pi * 10 * t)) < 1e-6, ft
