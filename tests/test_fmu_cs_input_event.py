"""A Co-Simulation FMU treats inputs set at a communication point as an event there
(fmu_export/csrc/fmi2_wrapper.c, step_start_event): a stuck friction element whose constraint
torque the new inputs put beyond its limit slips from that point on.  The integrator alone sees
only indicators that change sign within a step, and the stick indicator ``limit - |F*|`` is
already negative when the step starts: without the event the clutch stays stuck, with a
constraint torque above its friction limit, until some other event of the step (measured: the
slip speed after the step 3 % short of the reference below).  The reference: the in-process
solver started at the communication point from the FMU's state with the new inputs (its start
modes say slip), over the same step.

The FMU: the gearbox part of the paper's driveline cut at the clutch, the gearbox keeping it
(its inputs: the flywheel's angle, speed and acceleration), H_1 = 0.2 N*m (limit 0.1 N*m in the
first stage).  Stuck, the pinion (1.38e-5 kg*m^2) follows the flywheel; an input acceleration of
1e5 rad/s^2 needs ~1.4 N*m, far above the limit.  Run in a subprocess (fmpy loads the binary)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

RUN = """
import json, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path = sys.argv[1]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="gearbox")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
names = ["clutch.w_rel_out", "clutch.friction_torque", "clutch.tau"]
def state(t):
    y = fmu.getReal([vr[n] for n in names])
    return {"t": t, "mode": fmu.getInteger([vr["clutch.mode"]])[0], **dict(zip(names, y))}
out = [state(0.0)]
fmu.doStep(0.0, 1e-5)
out.append(state(1e-5))
states = [d.variable.derivative.name for d in md.derivatives]
inputs = [v.name for v in md.modelVariables if v.causality == "input"]
out.append({"x": dict(zip(states, fmu.getReal([vr[n] for n in states]))),
            "u": dict(zip(inputs, fmu.getReal([vr[n] for n in inputs])))})
fmu.setReal([vr["input_shaft.a"]], [1e5])
fmu.doStep(1e-5, 1e-5)
out.append(state(2e-5))
fmu.terminate()
fmu.freeInstance()
print(json.dumps(out))
"""


def test_inputs_set_between_steps_unstick_a_clutch_beyond_its_limit(tmp_path):
    from gearrattle.fmu_export.cut import cut_model
    from gearrattle.fmu_export.export import export_fmu, load_for_export
    from gearrattle.solver import solve
    model, hysteresis = ROOT / "models" / "paper_idle.toml", {"clutch.H_1": 0.2, "clutch.H_2": 1.0}
    fmu = export_fmu(model, tmp_path / "Gearbox.fmu", cut="clutch", side="gearbox", keep="b", parameters=hysteresis)
    r = subprocess.run([sys.executable, "-c", RUN, str(fmu)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    start, stuck, at_point, pushed = json.loads(r.stdout)
    limit = 0.1                                   # H_1 / 2 in the first stage
    for s in (start, stuck):                      # stuck from the start (the monolithic start sticks)
        assert s["mode"] == 0 and s["clutch.w_rel_out"] == 0.0 and abs(s["clutch.friction_torque"]) < limit
    assert pushed["mode"] != 0, pushed           # slipping from the communication point on
    assert abs(pushed["clutch.friction_torque"]) == limit
    # the reference: the same step in-process, from the FMU's state and the new inputs
    sim = load_for_export(model, parameters=hysteresis)
    gearbox = cut_model(sim.model, "clutch", keep="b", system=sim.system, p=sim.p).system("gearbox")
    x = [at_point["x"][n] for n in gearbox.state_names]
    u = [1e5 if n == "input_shaft.a" else at_point["u"][n] for n in gearbox.input_names]
    ref = solve(gearbox, t_out=[1e-5, 2e-5], x0=x, u=u, method="dopri5")
    w_ref = ref["clutch.w_rel"][-1]
    assert abs(w_ref) > 0.5                                   # ~(1e5 - 7e3) rad/s^2 * 1e-5 s of slip
    assert abs(pushed["clutch.w_rel_out"] - w_ref) < 1e-3 * abs(w_ref), (pushed["clutch.w_rel_out"], w_ref)
