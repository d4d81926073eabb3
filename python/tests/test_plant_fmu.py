"""The FlexibleJointArm FMU (fmu/FlexibleJointArm.fmu): fmpy validates it, its model structure is
that of docs/interface.md, its FMU state rolls back, and closed around the ImpedanceController FMU
it reproduces the core's paper results: with a small fmpy master in the direct-feedthrough order
(plant outputs into the controller at t, u read at t, both stepped), and in libcosim, whose
coupling delays by one step (so K_theta[2] = 2, docs/control-law.md (24), "Sampled-data caution").
"""

import math
import pathlib

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
PLANT_FMU = REPO / "fmu" / "FlexibleJointArm.fmu"
STEP = 1e-3

# The paper's cosine straight line and impedance (docs/control-law.md (25), defaults).
P_O = np.array([0.343, 0.267])
P_F = np.array([0.15, 0.40])
T_F = 5.0
K_D = 35.0

STATE = ["theta[1]", "theta[2]", "dtheta[1]", "dtheta[2]", "theta_m[1]", "theta_m[2]",
         "dtheta_m[1]", "dtheta_m[2]"]
PLANT_OUT = STATE + ["F[1]", "F[2]", "p[1]", "p[2]"]
CONTROLLER_IN = STATE + ["F[1]", "F[2]"]


def planned(t):
    s = 0.5 * (1.0 - math.cos(math.pi * min(t, T_F) / T_F))
    return P_O + s * (P_F - P_O)


@pytest.fixture(scope="session")
def plant_fmu():
    assert PLANT_FMU.exists(), f"{PLANT_FMU} is missing: run `cargo run --release -- fmu`"
    return str(PLANT_FMU)


class Slave:
    """fmpy's FMU2Slave with the variable names resolved."""

    def __init__(self, fmu_path, name, parameters=None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(fmu_path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.vr = {n: v.valueReference for n, v in self.vars.items()}
        self.dir = extract(fmu_path)
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for k, v in (parameters or {}).items():
            kind = self.vars[k].type
            if kind == "Boolean":
                self.fmu.setBoolean([self.vr[k]], [bool(v)])
            elif kind == "Integer":
                self.fmu.setInteger([self.vr[k]], [int(v)])
            else:
                self.fmu.setReal([self.vr[k]], [float(v)])
        self.fmu.exitInitializationMode()

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], list(map(float, values)))

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_validate_fmu_reports_no_problem(plant_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(plant_fmu) == []


def test_model_structure_is_interface_md(plant_fmu):
    from fmpy import read_model_description

    md = read_model_description(plant_fmu)
    by_name = {v.name: v for v in md.modelVariables}
    for n in ("u[1]", "u[2]", "F_ext[1]", "F_ext[2]"):
        assert by_name[n].causality == "input"
    for n in PLANT_OUT:
        assert by_name[n].causality == "output"
    params = {"l[1]", "m[2]", "lc[1]", "I[2]", "m_elbow", "m_tip", "g", "K[1]", "I_M[2]",
              "theta_0[1]", "b_m[2]", "wall", "wall_p[1]", "wall_n[2]", "wall_k", "wall_c",
              "substeps", "rotor2_on_link1"}
    for n in params:
        assert by_name[n].causality == "parameter", n
    assert by_name["substeps"].type == "Integer"
    assert by_name["wall"].type == "Boolean"
    # F depends on F_ext of the same axis, nothing else on any input.
    deps = {o.variable.name: {d.name for d in (o.dependencies or [])} for o in md.outputs}
    for n in PLANT_OUT:
        if n.startswith("F["):
            assert deps[n] == {"F_ext" + n[1:]}, (n, deps[n])
        else:
            assert deps[n] == set(), (n, deps[n])
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate


def test_starts_at_rest_in_theta_0(plant_fmu):
    s = Slave(plant_fmu, "start", {"theta_0[1]": 0.3, "theta_0[2]": 1.2})
    x = s.get(STATE)
    assert x == [0.3, 1.2, 0.0, 0.0, 0.3, 1.2, 0.0, 0.0]
    p = s.get(["p[1]", "p[2]"])
    expected = [0.343 * math.cos(0.3) + 0.267 * math.cos(1.5),
                0.343 * math.sin(0.3) + 0.267 * math.sin(1.5)]
    assert np.allclose(p, expected, atol=1e-12)
    # The sensor reads the push at the same communication point.
    s.set(["F_ext[1]", "F_ext[2]"], [1.5, -0.5])
    assert s.get(["F[1]", "F[2]"]) == [1.5, -0.5]
    s.close()


def closed_loop(controller_fmu, plant_fmu, push=lambda t: (0.0, 0.0), stop=5.0, k_theta2=None):
    """The direct-feedthrough master: at every t the plant's outputs go into the controller, u is
    read at the same t and set into the plant, then both step. Rows: t, p, p_d, F."""
    cparams = {} if k_theta2 is None else {"K_theta[2]": k_theta2}
    controller = Slave(controller_fmu, "controller", cparams)
    plant = Slave(plant_fmu, "plant")
    log = []
    t = 0.0
    for k in range(int(round(stop / STEP))):
        t = k * STEP
        plant.set(["F_ext[1]", "F_ext[2]"], push(t))
        y = plant.get(PLANT_OUT)
        controller.set(CONTROLLER_IN, y[:10])
        u = controller.get(["u[1]", "u[2]"])
        plant.set(["u[1]", "u[2]"], u)
        log.append([t, y[10], y[11], *controller.get(["p_d[1]", "p_d[2]"]), y[8], y[9]])
        controller.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
    controller.close()
    plant.close()
    return np.array(log)


def test_fmpy_closed_loop_tracks_the_paper_path(controller_fmu, plant_fmu):
    log = closed_loop(controller_fmu, plant_fmu)
    err = np.hypot(log[:, 1] - log[:, 3], log[:, 2] - log[:, 4])
    # docs/control-law.md: free tracking error below 1 mm at 1 ms with direct feedthrough.
    assert err.max() < 1e-3, err.max()
    assert np.linalg.norm(log[-1, 1:3] - P_F) < 1e-3


def test_fmpy_closed_loop_yields_to_a_push_as_the_impedance(controller_fmu, plant_fmu):
    # A constant 3 N push in x from t = 1 s, applied by the plant FMU (F_ext) and measured by its
    # sensor: the tip settles at dP = K_d^-1 F (docs/control-law.md (10)), within 2 %.
    push = lambda t: (3.0, 0.0) if t >= 1.0 else (0.0, 0.0)
    log = closed_loop(controller_fmu, plant_fmu, push=push, stop=4.0)
    assert np.all(log[log[:, 0] >= 1.0, 5] == 3.0)
    dpx = log[-1, 1] - log[-1, 3]
    assert abs(dpx - 3.0 / K_D) < 0.02 * 3.0 / K_D, dpx
    assert abs(log[-1, 2] - log[-1, 4]) < 1e-3


def test_fmu_state_rolls_back_in_fmpy(plant_fmu):
    s = Slave(plant_fmu, "state", {"wall": True})
    t = 0.0
    for k in range(300):
        s.set(["u[1]", "u[2]", "F_ext[1]", "F_ext[2]"], [0.4, 0.05, -1.0, 0.0])
        s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        t += STEP
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)
    ahead = []
    for k in range(50):
        s.fmu.doStep(currentCommunicationPoint=t + k * STEP, communicationStepSize=STEP)
        ahead.append(s.get(PLANT_OUT))
    assert ahead[-1] != ahead[0]
    for restore in (lambda: s.fmu.setFMUstate(state),
                    lambda: s.fmu.setFMUstate(s.fmu.deSerializeFMUstate(blob))):
        restore()
        again = []
        for k in range(50):
            s.fmu.doStep(currentCommunicationPoint=t + k * STEP, communicationStepSize=STEP)
            again.append(s.get(PLANT_OUT))
        assert again == ahead
    s.fmu.freeFMUstate(state)
    s.close()


def test_invalid_parameter_is_refused(plant_fmu):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(plant_fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(plant_fmu),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["K[2]"]], [-1.0])
    with pytest.raises(Exception):
        fmu.exitInitializationMode()
    fmu.freeInstance()


def test_libcosim_pair_tracks_with_k_theta2_2(controller_fmu, plant_fmu):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    execution = CosimExecution.from_step_size(step_size=int(STEP * 1e9))
    # The slave objects must outlive the execution (libcosim keeps pointers into them).
    slaves = [
        CosimLocalSlave(fmu_path=controller_fmu, instance_name="controller"),
        CosimLocalSlave(fmu_path=plant_fmu, instance_name="plant"),
    ]
    c, p = (execution.add_local_slave(local_slave=s) for s in slaves)
    assert c >= 0 and p >= 0
    cv = {v.name.decode(): v.reference for v in execution.slave_variables(c)}
    pv = {v.name.decode(): v.reference for v in execution.slave_variables(p)}
    from libcosimpy import CosimConstants

    # connect_real_variables returns libcosim's status code, not a bool.
    for n in CONTROLLER_IN:
        assert execution.connect_real_variables(p, pv[n], c, cv[n]) == CosimConstants.success
    for n in ("u[1]", "u[2]"):
        assert execution.connect_real_variables(c, cv[n], p, pv[n]) == CosimConstants.success
    # Behind libcosim's one-step delay the paper's K_theta[2] = 4.5 diverges; 2 is stable.
    assert execution.real_initial_value(c, cv["K_theta[2]"], 2.0)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    refs = [cv[n] for n in ("p[1]", "p[2]", "p_d[1]", "p_d[2]")]
    worst = 0.0
    for k in range(5000):
        assert execution.step()
        if k % 10 == 0:
            v = observer.last_real_values(c, refs)
            assert all(math.isfinite(x) for x in v)
            worst = max(worst, math.hypot(v[0] - v[2], v[1] - v[3]))
    assert worst < 1e-3, worst
    final = observer.last_real_values(p, [pv["p[1]"], pv["p[2]"]])
    assert np.linalg.norm(np.array(final) - P_F) < 1e-3
