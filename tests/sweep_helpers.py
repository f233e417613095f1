"""Case functions for tests/test_sweep.py.

They live in an importable module (not in the test file) because the sweep
runner sends them to fresh worker processes by name.  They are small but real:
the metric is the analytic free response of a damped oscillator

    x'' + 2 zeta w x' + w^2 x = 0,   x(0) = 1, x'(0) = 0,

with zeta = "clutch.H1" (damping ratio) and w = 2 pi (1 + "clutch.H2") rad/s.
``gi_1`` is the RMS of x over [0, t_end], ``gi_2`` the logarithmic decrement.

Behaviour is steered through ``spec.options`` (part of the case id, and the
only channel that reaches every worker, local or Dask):

* ``log_dir``  -- each execution touches ``<log_dir>/<case id>.<pid>.<ns>``
* ``sleep``    -- seconds to sleep per case (to make kills land mid-sweep)
* ``fail_h1``  -- list of H1 values that raise ValueError ...
* ``fixed``    -- ... unless this file exists
* ``nan_h1``   -- list of H1 values whose gi_1 is NaN
* ``die_h1``   -- list of H1 values whose worker dies on the first attempt
                  (and ``die_h2``, if given, the H2 values)
                  (a marker file in ``die_dir`` records the attempt)
* ``death``    -- "exit" (os._exit, default), "sigkill", or "always-exit"
* ``hang_h1``  -- list of H1 values whose case never ends (``hangs_for``; with
                  ``ignore_sigterm`` it ignores SIGTERM too)
* ``interrupt_sweep`` -- the first case to start sends SIGINT (Ctrl-C) to the process
                  whose pid is in $GR_TEST_SWEEP_PID (once: a marker file next to
                  ``log_dir``), then sleeps as usual
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import numpy as np


def _note_run(case, spec) -> None:
    d = spec.options.get("log_dir")
    if d:
        Path(d, f"{case['id']}.{os.getpid()}.{time.monotonic_ns()}").touch()


def damped_response(zeta: float, w: float, t: np.ndarray) -> np.ndarray:
    if zeta < 1.0:
        wd = w * math.sqrt(1.0 - zeta * zeta)
        return np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
    if zeta == 1.0:
        return np.exp(-w * t) * (1.0 + w * t)
    s = math.sqrt(zeta * zeta - 1.0)
    r1, r2 = -w * (zeta - s), -w * (zeta + s)
    return (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r2 - r1)


def oscillator(case, spec) -> dict:
    _note_run(case, spec)
    opts = spec.options
    if opts.get("interrupt_sweep") and os.environ.get("GR_TEST_SWEEP_PID"):
        try:
            os.close(os.open(Path(opts["log_dir"]).parent / "interrupted.marker", os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            pass
        else:
            os.kill(int(os.environ["GR_TEST_SWEEP_PID"]), signal.SIGINT)
    if opts.get("sleep"):
        time.sleep(float(opts["sleep"]))
    zeta = float(case["params"].get("clutch.H1", 0.0))
    w = 2.0 * math.pi * (1.0 + float(case["params"].get("clutch.H2", 0.0)))
    t = np.linspace(0.0, float(opts.get("t_end", 1.0)), int(opts.get("n", 401)))
    x = damped_response(zeta, w, t)
    gi_1 = float(np.sqrt(np.mean(x * x)))
    # infinite for zeta >= 1 (no oscillation): the runner records that as a failed case
    gi_2 = 2.0 * math.pi * zeta / math.sqrt(1.0 - zeta * zeta) if zeta < 1.0 else math.inf
    return {"gi_1": gi_1, "gi_2": gi_2, "n_samples": len(t), "t": t, "x": x}


def raises_for(case, spec) -> dict:
    h1 = case["params"].get("clutch.H1")
    opts = spec.options
    if h1 in opts.get("fail_h1", []) and not Path(opts["fixed"]).exists():
        _note_run(case, spec)
        raise ValueError(f"clutch.H1 = {h1} is unphysical\n(second line of the message)")
    out = oscillator(case, spec)
    if h1 in opts.get("nan_h1", []):
        out["gi_1"] = float("nan")
    return out


def dies_once(case, spec) -> dict:
    h1 = case["params"].get("clutch.H1")
    opts = spec.options
    h2 = case["params"].get("clutch.H2")
    if h1 in opts.get("die_h1", []) and ("die_h2" not in opts or h2 in opts["die_h2"]):
        death = opts.get("death", "exit")
        marker = Path(opts["die_dir"], f"{case['id']}.died")
        first = True
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            os.close(fd)
        except FileExistsError:
            first = False
        if first or death == "always-exit":
            _note_run(case, spec)
            if death == "sigkill":
                os.kill(os.getpid(), signal.SIGKILL)
            os._exit(13)
    return oscillator(case, spec)


def not_a_dict(case, spec):
    return [1.0, 2.0]


def hangs_for(case, spec) -> dict:
    """A case that never ends for H1 in ``hang_h1`` (with ``ignore_sigterm``: not even on SIGTERM)."""
    opts = spec.options
    if case["params"].get("clutch.H1") in opts.get("hang_h1", []):
        _note_run(case, spec)
        if opts.get("ignore_sigterm"):
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        while True:
            time.sleep(3600)
    return oscillator(case, spec)


def engine_mean(case, spec) -> dict:
    """The indicated mean torque of the model's engine (read through the worker's checked reader)."""
    from gearrattle.runs.cases import verified_model

    _note_run(case, spec)
    model, _ = verified_model(spec)
    return {"indicated_mean": float(model.components["engine"].indicated_mean_torque)}
