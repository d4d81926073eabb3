"""Every FMU and the SSP system, with their shipped defaults, run 5 s at 1 ms as a strict master runs
them (OMSimulator and fmusim stop at the first status other than OK or Discard): every FMI call
is recorded through fmpy's call logger and any status but OK fails the test (docs/status-policy.md).

The SSP system, run here by a Gauss-Seidel master written on fmpy's raw calls (plant outputs at t,
then the controller at t, then both step), is also held to the project's own runner on the same
experiment: the tip positions agree to 1e-9 m.
"""

import csv
import pathlib
import re
import subprocess
import zipfile

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
FMU_DIR = REPO / "fmu"
SSP = FMU_DIR / "FlexibleJointImpedance.ssp"
STEP = 1e-3
STEPS = 5000


class Calls:
    """fmpy's fmiCallLogger: keeps every call whose status is not OK."""

    def __init__(self):
        self.bad = []
        self.count = 0

    def __call__(self, message):
        self.count += 1
        m = re.search(r" -> (\w+)$", message)
        if m and m.group(1) not in ("OK", "0x0") and not m.group(1).startswith("0x"):
            self.bad.append(message)


def fmu_path(name, version):
    path = FMU_DIR / f"{name}.fmu" if version == 2 else FMU_DIR / "fmi3" / f"{name}.fmu"
    assert path.exists(), f"{path} missing: run `cargo run --release -- fmu`"
    return path


def open_slave(path, version, calls, tmp_path, instance_name):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(path))
    unzipdir = extract(str(path), unzipdir=str(tmp_path / instance_name))
    cls = FMU2Slave if version == 2 else FMU3Slave
    guid = md.guid if version == 2 else md.instantiationToken
    slave = cls(
        guid=guid,
        unzipDirectory=unzipdir,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=instance_name,
        fmiCallLogger=calls,
    )
    slave.instantiate(loggingOn=False)
    return md, slave


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", ["ImpedanceController", "FlexibleJointArm"])
def test_each_fmu_runs_5_s_with_its_defaults_and_only_ok(name, version, tmp_path):
    calls = Calls()
    md, slave = open_slave(fmu_path(name, version), version, calls, tmp_path, f"strict-{name}")
    outputs = [
        v.valueReference
        for v in md.modelVariables
        if v.causality == "output" and v.type in ("Real", "Float64")
    ]
    if version == 2:
        slave.setupExperiment(startTime=0.0, stopTime=STEPS * STEP)
        slave.enterInitializationMode()
    else:
        slave.enterInitializationMode(startTime=0.0, stopTime=STEPS * STEP)
    slave.exitInitializationMode()
    t = 0.0
    for k in range(STEPS):
        values = slave.getReal(outputs) if version == 2 else slave.getFloat64(outputs)
        assert np.all(np.isfinite(values)), (k, values)
        slave.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        t = (k + 1) * STEP  # as masters compute it: the FMU's own sum differs in its last bits
    slave.terminate()
    slave.freeInstance()
    assert calls.count > 2 * STEPS
    assert calls.bad == [], calls.bad[:5]


def ssp_components(tmp_path):
    """The SSP's components: FMU paths and their bound parameters, and its connections."""
    from fmpy.ssp.ssd import read_ssd, find_components, get_connections

    ssd = read_ssd(str(SSP))
    out = {}
    with zipfile.ZipFile(SSP) as z:
        for c in find_components(ssd.system):
            z.extract(c.source, path=tmp_path)
            params = {
                p.name: p
                for b in c.parameterBindings
                for ps in b.parameterValues
                for p in ps.parameters
            }
            out[c.name] = (tmp_path / c.source, params)
    connections = [
        (start.parent.name, start.name, end.parent.name, end.name)
        for start, end in get_connections(ssd.system)
    ]
    return out, connections


def apply_parameters(md, slave, params):
    by_name = {v.name: v for v in md.modelVariables}
    for name, p in params.items():
        v = by_name[name]
        if p.type == "Real":
            slave.setReal([v.valueReference], [float(p.value)])
        elif p.type == "Integer":
            slave.setInteger([v.valueReference], [int(p.value)])
        elif p.type == "Boolean":
            slave.setBoolean([v.valueReference], [p.value in (True, "true", "1", 1)])
        else:
            raise AssertionError(f"parameter {name} of type {p.type}")


def runner_tip(tmp_path, k_theta):
    """The project's runner on the same experiment: no push, direct feedthrough."""
    scenario = tmp_path / "ssp_defaults.toml"
    scenario.write_text(
        'name = "ssp_defaults"\nduration = 5.0\nstep = 0.001\ncoupling = "direct"\npush = []\n'
        f"[gains]\nK_theta = [{k_theta[0]!r}, {k_theta[1]!r}]\n"
    )
    out = tmp_path / "runner"
    done = subprocess.run(
        ["cargo", "run", "--release", "--quiet", "--", "--fmu-dir", str(FMU_DIR), "run",
         str(scenario), "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    return np.array([[float(r["p[1]"]), float(r["p[2]"])] for r in rows])


def test_the_ssp_runs_5_s_in_a_strict_gauss_seidel_master_and_matches_the_runner(tmp_path):
    assert SSP.exists(), f"{SSP} missing: run `cargo run --release -- fmu`"
    from fmpy import read_model_description

    components, connections = ssp_components(tmp_path)
    calls = Calls()
    slaves = {}
    for name, (path, params) in components.items():
        md, slave = open_slave(path, 2, calls, tmp_path, name)
        slave.setupExperiment(startTime=0.0, stopTime=STEPS * STEP)
        slave.enterInitializationMode()
        apply_parameters(md, slave, params)
        slaves[name] = (md, slave, {v.name: v.valueReference for v in md.modelVariables})
    for _, slave, _ in slaves.values():
        slave.exitInitializationMode()

    ctl_md, ctl, ctl_vr = slaves["controller"]
    _, plant, plant_vr = slaves["plant"]
    to_controller = [(plant_vr[a], ctl_vr[b]) for (se, a, ee, b) in connections if se == "plant"]
    to_plant = [(ctl_vr[a], plant_vr[b]) for (se, a, ee, b) in connections if se == "controller"]
    assert len(to_controller) == 10 and len(to_plant) == 2
    k_theta = ctl.getReal([ctl_vr["K_theta[1]"], ctl_vr["K_theta[2]"]])
    assert k_theta == [4.5, 2.0], "the SSP ships K_theta[2] = 2 (stable with any master)"

    tip = []
    t = 0.0
    for k in range(STEPS):
        # Gauss-Seidel with the controller's direct feedthrough honoured: the plant's outputs at
        # t, the controller's u at t, then both advance.
        ctl.setReal([b for _, b in to_controller], plant.getReal([a for a, _ in to_controller]))
        plant.setReal([b for _, b in to_plant], ctl.getReal([a for a, _ in to_plant]))
        tip.append(plant.getReal([plant_vr["p[1]"], plant_vr["p[2]"]]))
        plant.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        ctl.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        t = (k + 1) * STEP
    for _, slave, _ in slaves.values():
        slave.terminate()
        slave.freeInstance()
    assert calls.bad == [], calls.bad[:5]

    tip = np.array(tip)
    planned_end = np.array([0.15, 0.40])
    assert np.hypot(*(tip[-1] - planned_end)) < 2e-3
    runner = runner_tip(tmp_path, k_theta)
    n = min(len(runner), len(tip))
    assert n >= STEPS - 1
    assert np.abs(runner[:n] - tip[:n]).max() < 1e-9, np.abs(runner[:n] - tip[:n]).max()
