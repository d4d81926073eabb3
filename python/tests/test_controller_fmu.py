"""The ImpedanceController FMU (fmu/ImpedanceController.fmu) in the tools users import it into:
fmpy validates and simulates it, its torque equals the Rust core's, it closes a loop around a
numpy model of the arm and tracks the paper's path, and libcosim loads and steps it.

The numpy arm is the plant model of docs/control-law.md (1)-(7) written again here, independently
of the Rust code:
    M(q) q'' + C(q, q') q' = K (theta_m - q) + J(q)^T F,    I_M theta_m'' + K (theta_m - q) = u
with g = 0 (the paper's horizontal arm) and the default parameters of docs/control-law.md.
"""

import math

import numpy as np
import pytest

INPUTS = [
    "theta[1]", "theta[2]", "dtheta[1]", "dtheta[2]", "theta_m[1]", "theta_m[2]",
    "dtheta_m[1]", "dtheta_m[2]", "F[1]", "F[2]", "dF[1]", "dF[2]",
]
REALS_OUT = [
    "u[1]", "u[2]", "p[1]", "p[2]", "p_d[1]", "p_d[2]", "tau_d[1]", "tau_d[2]",
    "e_tau[1]", "e_tau[2]", "V",
]

# docs/control-law.md defaults.
L1, L2 = 0.343, 0.267
M1, M2 = 0.8, 0.3
LC1, LC2 = 0.17, 0.13
I1, I2 = M1 * L1**2 / 12, M2 * L2**2 / 12
M_ELBOW, M_TIP = 1.5, 0.25
K = np.array([9.0, 4.0])
I_M = np.array([0.0635, 0.0030])
P_O = np.array([0.343, 0.267])
P_F = np.array([0.15, 0.40])
T_F = 5.0
POSE = np.array([0.0, math.pi / 2])


def planned(t):
    s = 0.5 * (1.0 - math.cos(math.pi * min(t, T_F) / T_F))
    return P_O + s * (P_F - P_O)


def tip(q):
    return np.array([
        L1 * math.cos(q[0]) + L2 * math.cos(q[0] + q[1]),
        L1 * math.sin(q[0]) + L2 * math.sin(q[0] + q[1]),
    ])


def jacobian(q):
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([[-L1 * s1 - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]])


# M11 = a + 2 b c2, M12 = d + b c2, M22 = d (docs/control-law.md (5)).
A = M1 * LC1**2 + I1 + M_ELBOW * L1**2 + M2 * (L1**2 + LC2**2) + I2 + M_TIP * (L1**2 + L2**2)
B = M2 * L1 * LC2 + M_TIP * L1 * L2
D = M2 * LC2**2 + I2 + M_TIP * L2**2


def arm_rates(x, u, f):
    """d/dt of x = (q, q', theta_m, theta_m'), Coriolis from the Christoffel symbols of M."""
    q, qd, th, thd = x[0:2], x[2:4], x[4:6], x[6:8]
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    m = np.array([[A + 2 * B * c2, D + B * c2], [D + B * c2, D]])
    h = -B * s2
    c = np.array([[h * qd[1], h * (qd[0] + qd[1])], [-h * qd[0], 0.0]])
    spring = K * (th - q)
    qdd = np.linalg.solve(m, spring + jacobian(q).T @ f - c @ qd)
    thdd = (u - spring) / I_M
    return np.concatenate([qd, qdd, thd, thdd])


def rk4(x, u, f, h):
    k1 = arm_rates(x, u, f)
    k2 = arm_rates(x + 0.5 * h * k1, u, f)
    k3 = arm_rates(x + 0.5 * h * k2, u, f)
    k4 = arm_rates(x + h * k3, u, f)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def measured(x, f, df=(0.0, 0.0)):
    return [*x[0:2], *x[2:4], *x[4:6], *x[6:8], *f, *df]


#: The paper's torque limits (N.m), far above what its experiment asks.
PAPER_U_MAX = {"u_max[1]": 25.0, "u_max[2]": 25.0}


class Slave:
    """fmpy's FMU2Slave with the variable names resolved."""

    def __init__(self, fmu_path, name, start_time=0.0, parameters=None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(fmu_path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(fmu_path)
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        for k, v in (parameters or {}).items():
            self.fmu.setReal([self.vr[k]], [v])
        self.fmu.exitInitializationMode()
        self.inputs = [self.vr[n] for n in INPUTS]
        self.outputs = [self.vr[n] for n in REALS_OUT]

    def set_inputs(self, values):
        self.fmu.setReal(self.inputs, list(map(float, values)))

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_validate_fmu_reports_no_problem(controller_fmu):
    from fmpy.validation import validate_fmu

    problems = validate_fmu(controller_fmu)
    assert problems == [], problems


def test_model_description_as_fmpy_reads_it(controller_fmu):
    from fmpy import read_model_description

    md = read_model_description(controller_fmu)
    assert md.fmiVersion == "2.0"
    assert md.variableNamingConvention == "structured"
    cs = md.coSimulation
    assert cs.modelIdentifier == "ImpedanceController"
    assert cs.canHandleVariableCommunicationStepSize
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert cs.providesDirectionalDerivative
    d = md.defaultExperiment
    assert (float(d.startTime), float(d.stopTime), float(d.stepSize)) == (0.0, 5.0, 0.001)
    by_name = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables if v.causality == "input"] == INPUTS
    assert all(v.description for v in md.modelVariables)
    assert by_name["u[1]"].unit == "N.m" and by_name["theta[1]"].unit == "rad"
    assert by_name["K_theta[2]"].variability == "tunable"
    assert by_name["K[1]"].variability == "fixed"
    # Direct feedthrough: u depends on every input.
    u1 = next(o for o in md.outputs if o.variable.name == "u[1]")
    assert sorted(d.name for d in u1.dependencies) == sorted(INPUTS)
    p_d = next(o for o in md.outputs if o.variable.name == "p_d[1]")
    assert p_d.dependencies == []


def test_simulate_fmu_with_inputs(controller_fmu):
    from fmpy import simulate_fmu

    t = np.linspace(0.0, 1.0, 101)
    signals = np.zeros(len(t), dtype=[("time", np.float64)] + [(n, np.float64) for n in INPUTS])
    signals["time"] = t
    signals["theta[1]"] = 0.2 * np.sin(2 * t)
    signals["theta[2]"] = math.pi / 2 + 0.1 * t
    signals["theta_m[1]"] = signals["theta[1]"] + 0.01
    signals["theta_m[2]"] = signals["theta[2]"]
    signals["F[1]"] = 1.0
    result = simulate_fmu(
        controller_fmu,
        start_time=0.0,
        stop_time=1.0,
        step_size=1e-3,
        input=signals,
        output=["u[1]", "u[2]", "p[1]", "p[2]", "p_d[1]", "p_d[2]", "saturated"],
        # The paper's torque limits: these made-up inputs ask more of joint 2 than its drive's
        # 0.82 N.m, the FMU's default u_max (docs/control-law.md, "The drives").
        start_values=PAPER_U_MAX,
    )
    time = result["time"]
    assert len(time) == 1001
    assert np.all(np.isfinite(result["u[1]"])) and np.all(np.isfinite(result["u[2]"]))
    assert not result["saturated"].any()
    # fmpy records after each step, with the inputs applied at its start: p at t is f(theta) of
    # the inputs at t - h, p_d at t is the path at t.
    for k in range(1, len(time), 50):
        t_in = time[k - 1]
        q = [np.interp(t_in, t, signals["theta[1]"]), np.interp(t_in, t, signals["theta[2]"])]
        assert np.allclose([result["p[1]"][k], result["p[2]"][k]], tip(q), atol=1e-12)
        assert np.allclose([result["p_d[1]"][k], result["p_d[2]"][k]], planned(time[k]), atol=1e-12)


def random_inputs(rng):
    theta = np.array([rng.uniform(-1, 1), rng.uniform(0.6, 2.4)])
    return np.concatenate([
        theta,
        rng.uniform(-1, 1, 2),
        theta + rng.uniform(-0.1, 0.1, 2),
        rng.uniform(-1, 1, 2),
        rng.uniform(-5, 5, 2),
        rng.uniform(-10, 10, 2),
    ])


def test_u_equals_the_rust_core_at_random_inputs(controller_fmu, core_eval):
    rng = np.random.default_rng(2020)
    rows = [np.concatenate([[rng.uniform(0.0, 6.0)], random_inputs(rng)]) for _ in range(200)]
    want = core_eval(rows)
    assert want.shape == (200, 12)
    worst = 0.0
    # One instance per communication point t: setupExperiment(startTime = t).
    for k, row in enumerate(rows):
        s = Slave(controller_fmu, f"core-{k}", start_time=row[0])
        s.set_inputs(row[1:])
        got = np.array(s.fmu.getReal(s.outputs))
        s.close()
        worst = max(worst, float(np.max(np.abs(got - want[k, :11]) / np.maximum(1.0, np.abs(want[k, :11])))))
    assert worst <= 1e-12, worst


def closed_loop(controller_fmu, push=None, stop=5.0, h=1e-3, substeps=4, parameters=None):
    """fmpy as the master, with direct feedthrough: measure at t, read u at t, hold it over the
    step while the numpy arm integrates, then fmi2DoStep(t, h)."""
    s = Slave(controller_fmu, "loop", parameters=parameters)
    x = np.concatenate([POSE, [0, 0], POSE, [0, 0]])
    n = int(round(stop / h))
    log = np.zeros((n, 6))
    for k in range(n):
        t = k * h
        f = np.zeros(2) if push is None else np.asarray(push(t))
        s.set_inputs(measured(x, f))
        u = np.array(s.get(["u[1]", "u[2]"]))
        log[k] = [t, *tip(x[0:2]), *planned(t), u[0]]
        for _ in range(substeps):
            x = rk4(x, u, f, h / substeps)
        s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    s.close()
    return log


def test_fmpy_closed_loop_tracks_the_paper_path(controller_fmu):
    log = closed_loop(controller_fmu)
    err = np.hypot(log[:, 1] - log[:, 3], log[:, 2] - log[:, 4])
    # docs/control-law.md: free tracking error below 1 mm, sampled at 1 ms with direct feedthrough.
    assert err.max() < 1e-3, err.max()
    assert np.linalg.norm(log[-1, 1:3] - P_F) < 1e-3
    assert np.all(np.isfinite(log[:, 5]))


def test_fmpy_closed_loop_yields_to_a_push_as_the_impedance(controller_fmu):
    # A constant 3 N push in x from t = 1 s: the tip settles toward dP_x = 3 / K_d = 85.7 mm
    # (docs/control-law.md: 85.0 mm after 1.9 s), and the sensor reports the same push to the
    # controller.
    # The paper's torque limits: under 3 N joint 2 asks 0.91 N.m, more than its drive's 0.82.
    log = closed_loop(
        controller_fmu,
        push=lambda t: (3.0, 0.0) if t >= 1.0 else (0.0, 0.0),
        stop=2.9,
        parameters=PAPER_U_MAX,
    )
    dpx = log[-1, 1] - log[-1, 3]
    assert abs(dpx - 3.0 / 35.0) < 3e-3, dpx


def test_fmu_state_rolls_back_in_fmpy(controller_fmu):
    s = Slave(controller_fmu, "state")
    rng = np.random.default_rng(1)
    t = 0.0
    for _ in range(10):
        s.set_inputs(random_inputs(rng))
        s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
        t += 1e-3
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)
    x = random_inputs(rng)
    s.set_inputs(x)
    first = s.fmu.getReal(s.outputs)
    s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
    s.fmu.setFMUstate(s.fmu.deSerializeFMUstate(blob))
    s.set_inputs(x)
    assert s.fmu.getReal(s.outputs) == first
    s.fmu.freeFMUstate(state)
    s.close()


def test_libcosim_loads_and_steps_it(controller_fmu):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    execution = CosimExecution.from_step_size(step_size=int(1e-3 * 1e9))
    slave = CosimLocalSlave(fmu_path=controller_fmu, instance_name="controller")
    index = execution.add_local_slave(local_slave=slave)
    assert index >= 0
    variables = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
    assert set(INPUTS) <= set(variables)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    assert execution.real_initial_value(index, variables["K_theta[2]"], 2.0)
    refs = [variables[n] for n in ("u[1]", "u[2]", "p_d[1]", "p_d[2]")]
    for _ in range(1000):
        assert execution.step()
    u1, u2, pd1, pd2 = observer.last_real_values(index, refs)
    assert math.isfinite(u1) and math.isfinite(u2)
    # After 1000 steps of 1 ms the path is at t = 1 s (or one step before: libcosim samples the
    # outputs at the start or the end of a step).
    assert min(np.linalg.norm([pd1, pd2] - planned(t)) for t in (0.999, 1.0)) < 1e-9
