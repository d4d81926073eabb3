"""The FMI 3.0 FMUs (fmu/fmi3/*.fmu): fmpy validates each one and simulates the controller and the
plant; the HIL adapter is validated only (it needs a running driver). The FMI 3.0 controller gives
the FMI 2.0 controller's outputs, and an FMI 3.0 closed loop (controller + plant, a small fmpy
master in the direct-feedthrough order) matches the FMI 2.0 one.
"""

import math
import pathlib

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
FMU2 = REPO / "fmu"
FMU3 = REPO / "fmu" / "fmi3"
MODELS = ["ImpedanceController", "FlexibleJointArm", "FlexibleJointArmHIL"]
STEP = 1e-3

STATE = ["theta[1]", "theta[2]", "dtheta[1]", "dtheta[2]", "theta_m[1]", "theta_m[2]",
         "dtheta_m[1]", "dtheta_m[2]"]
PLANT_OUT = STATE + ["F[1]", "F[2]", "p[1]", "p[2]"]
CONTROLLER_IN = STATE + ["F[1]", "F[2]"]
INPUTS = CONTROLLER_IN + ["dF[1]", "dF[2]"]
CONTROLLER_OUT = ["u[1]", "u[2]", "p[1]", "p[2]", "p_d[1]", "p_d[2]", "tau_d[1]", "tau_d[2]",
                  "e_tau[1]", "e_tau[2]", "V"]


def path3(model):
    p = FMU3 / f"{model}.fmu"
    assert p.exists(), f"{p} is missing: run `cargo run --release -- fmu`"
    return str(p)


def path2(model):
    p = FMU2 / f"{model}.fmu"
    assert p.exists(), f"{p} is missing: run `cargo run --release -- fmu`"
    return str(p)


class Slave3:
    """fmpy's FMU3Slave with the variable names resolved, initialized at t = 0."""

    def __init__(self, fmu_path, name):
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave

        self.md = read_model_description(fmu_path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = FMU3Slave(
            guid=self.md.instantiationToken,
            unzipDirectory=extract(fmu_path),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate()
        self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()

    def get(self, names):
        return self.fmu.getFloat64([self.vr[n] for n in names])

    def set(self, names, values):
        self.fmu.setFloat64([self.vr[n] for n in names], list(map(float, values)))

    def step(self, t):
        event, terminate, early, last = self.fmu.doStep(
            currentCommunicationPoint=t, communicationStepSize=STEP)
        assert not (event or terminate or early)
        assert last == pytest.approx(t + STEP, abs=1e-12)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


class Slave2:
    """The same over fmpy's FMU2Slave."""

    def __init__(self, fmu_path, name):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(fmu_path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=extract(fmu_path),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], list(map(float, values)))

    def step(self, t):
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.mark.parametrize("model", MODELS)
def test_validate_fmu_reports_no_problem(model):
    from fmpy.validation import validate_fmu

    assert validate_fmu(path3(model)) == []


@pytest.mark.parametrize("model", MODELS)
def test_fmi3_description_has_the_fmi2_variables(model):
    from fmpy import read_model_description

    md3 = read_model_description(path3(model))
    md2 = read_model_description(path2(model))
    assert md3.fmiVersion == "3.0" and md2.fmiVersion == "2.0"
    assert md3.instantiationToken == md2.guid
    assert float(md3.defaultExperiment.stepSize) == float(md2.defaultExperiment.stepSize) == STEP
    v3 = {v.name: v for v in md3.modelVariables}
    v2 = {v.name: v for v in md2.modelVariables}
    # The same scalar names and value references; FMI 3.0 adds the independent `time` at 0.
    assert set(v3) == set(v2) | {"time"}
    assert v3["time"].causality == "independent" and v3["time"].valueReference == 0
    type3 = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
    for name, v in v2.items():
        w = v3[name]
        assert w.valueReference == v.valueReference, name
        assert (w.causality, w.variability, w.unit) == (v.causality, v.variability, v.unit), name
        assert w.type == type3[v.type], name
        assert w.start == v.start, name
    deps2 = {o.variable.name: sorted(d.name for d in (o.dependencies or [])) for o in md2.outputs}
    deps3 = {o.variable.name: sorted(d.name for d in (o.dependencies or [])) for o in md3.outputs}
    assert deps3 == deps2
    cs2, cs3 = md2.coSimulation, md3.coSimulation
    # fmpy reads FMI 3.0's canGetAndSetFMUState into the FMI 2.0 spelling of the attribute.
    assert cs3.canGetAndSetFMUstate == cs2.canGetAndSetFMUstate
    assert cs3.canSerializeFMUstate == cs2.canSerializeFMUstate
    assert cs3.providesDirectionalDerivative == cs2.providesDirectionalDerivative


def test_simulate_controller_with_inputs():
    from fmpy import simulate_fmu

    t = np.linspace(0.0, 1.0, 101)
    signals = np.zeros(len(t), dtype=[("time", np.float64)] + [(n, np.float64) for n in INPUTS])
    signals["time"] = t
    signals["theta[1]"] = 0.2 * np.sin(2 * t)
    signals["theta[2]"] = math.pi / 2 + 0.1 * t
    signals["theta_m[1]"] = signals["theta[1]"] + 0.01
    signals["theta_m[2]"] = signals["theta[2]"]
    signals["F[1]"] = 1.0
    out = ["u[1]", "u[2]", "p_d[1]", "p_d[2]", "saturated"]
    # The paper's torque limits: these made-up inputs ask more of joint 2 than its drive's
    # 0.82 N.m, the FMU's default u_max.
    limits = {"u_max[1]": 25.0, "u_max[2]": 25.0}
    r3 = simulate_fmu(path3("ImpedanceController"), start_time=0.0, stop_time=1.0, step_size=STEP,
                      input=signals, output=out, start_values=limits)
    r2 = simulate_fmu(path2("ImpedanceController"), start_time=0.0, stop_time=1.0, step_size=STEP,
                      input=signals, output=out, start_values=limits)
    assert len(r3["time"]) == 1001
    assert np.all(np.isfinite(r3["u[1]"])) and not r3["saturated"].any()
    # fmpy drives both versions the same way, so the results are the same bits.
    for n in out:
        assert np.array_equal(r3[n], r2[n]), n


def test_simulate_plant():
    from fmpy import simulate_fmu

    t = np.array([0.0, 1.0])
    signals = np.zeros(2, dtype=[("time", np.float64), ("u[1]", np.float64), ("u[2]", np.float64)])
    signals["time"] = t
    signals["u[1]"] = 0.3
    r3 = simulate_fmu(path3("FlexibleJointArm"), start_time=0.0, stop_time=0.5, step_size=STEP,
                      input=signals, output=PLANT_OUT)
    r2 = simulate_fmu(path2("FlexibleJointArm"), start_time=0.0, stop_time=0.5, step_size=STEP,
                      input=signals, output=PLANT_OUT)
    assert len(r3["time"]) == 501
    assert r3["theta[1]"][-1] != r3["theta[1]"][0], "the torque moves the arm"
    for n in PLANT_OUT:
        assert np.array_equal(r3[n], r2[n]), n


def test_fmi3_controller_u_equals_fmi2_at_random_inputs():
    rng = np.random.default_rng(5)
    c3 = Slave3(path3("ImpedanceController"), "c3")
    c2 = Slave2(path2("ImpedanceController"), "c2")
    t = 0.0
    for _ in range(200):
        theta = np.array([rng.uniform(-1, 1), rng.uniform(0.6, 2.4)])
        x = np.concatenate([theta, rng.uniform(-1, 1, 2), theta + rng.uniform(-0.1, 0.1, 2),
                            rng.uniform(-1, 1, 2), rng.uniform(-5, 5, 2), rng.uniform(-10, 10, 2)])
        c3.set(INPUTS, x)
        c2.set(INPUTS, x)
        assert c3.get(CONTROLLER_OUT) == c2.get(CONTROLLER_OUT)
        c3.step(t)
        c2.step(t)
        t += STEP
    c3.close()
    c2.close()


def closed_loop(slave, push=lambda t: (0.0, 0.0), stop=3.0):
    """The direct-feedthrough master: at every t the plant's outputs go into the controller, u is
    read at the same t and set into the plant, then both step. Rows: t, p, p_d, F, u."""
    version = "3" if slave is Slave3 else "2"
    path = path3 if slave is Slave3 else path2
    controller = slave(path("ImpedanceController"), "controller" + version)
    plant = slave(path("FlexibleJointArm"), "plant" + version)
    log = []
    for k in range(int(round(stop / STEP))):
        t = k * STEP
        plant.set(["F_ext[1]", "F_ext[2]"], push(t))
        y = plant.get(PLANT_OUT)
        controller.set(CONTROLLER_IN, y[:10])
        u = controller.get(["u[1]", "u[2]"])
        plant.set(["u[1]", "u[2]"], u)
        log.append([t, y[10], y[11], *controller.get(["p_d[1]", "p_d[2]"]), y[8], y[9], *u])
        controller.step(t)
        plant.step(t)
    controller.close()
    plant.close()
    return np.array(log)


def test_fmi3_closed_loop_matches_fmi2_and_tracks():
    push = lambda t: (3.0, 0.0) if t >= 1.0 else (0.0, 0.0)
    log3 = closed_loop(Slave3, push=push)
    log2 = closed_loop(Slave2, push=push)
    assert log3.shape == log2.shape == (3000, 9)
    # The same binary behind both APIs: the loops agree to the bit.
    diff = np.abs(log3 - log2).max()
    assert diff == 0.0, diff
    # And the loop does what the product promises (docs/control-law.md: tracking below 1 mm free,
    # the tip yields to the push as the impedance K_d).
    free = log3[log3[:, 0] < 1.0]
    assert np.hypot(free[:, 1] - free[:, 3], free[:, 2] - free[:, 4]).max() < 1e-3
    assert np.all(np.isfinite(log3[:, 7:9]))


def test_fmi3_fmu_state_rolls_back_in_fmpy():
    s = Slave3(path3("FlexibleJointArm"), "state3")
    t = 0.0
    for _ in range(200):
        s.set(["u[1]", "u[2]"], [0.4, 0.05])
        s.step(t)
        t += STEP
    state = s.fmu.getFMUState()
    blob = s.fmu.serializeFMUState(state)
    ahead = []
    for k in range(50):
        s.step(t + k * STEP)
        ahead.append(s.get(PLANT_OUT))
    assert ahead[-1] != ahead[0]
    for restore in (lambda: s.fmu.setFMUState(state),
                    lambda: s.fmu.setFMUState(s.fmu.deserializeFMUState(blob))):
        restore()
        again = []
        for k in range(50):
            s.step(t + k * STEP)
            again.append(s.get(PLANT_OUT))
        assert again == ahead
    s.fmu.freeFMUState(state)
    s.close()
