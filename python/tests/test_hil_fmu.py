"""The FlexibleJointArmHIL FMU (fmu/FlexibleJointArmHIL.fmu) in a strict co-simulation master.

Strict masters (OMSimulator, fmusim) stop at any status other than OK or Discard. Here fmpy
drives the ImpedanceController FMU and the HIL FMU step by step for 5 s in real time against
`flexjoint driver --sim` (the simulated Rapier robot) with a key made by `flexjoint keygen`, while
two busy CPU loops load the machine, and every FMI call must return fmi2OK: a command that the
driver had to cover by holding the previous torque is an event of normal operation, reported in
the FMU's link-diagnostic outputs and its log, never a warning.
"""

import os
import pathlib
import signal
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
FMU = REPO / "fmu"
DRIVER = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "release" / "flexjoint"
STEP = 1e-3

STATE = ["theta[1]", "theta[2]", "dtheta[1]", "dtheta[2]", "theta_m[1]", "theta_m[2]",
         "dtheta_m[1]", "dtheta_m[2]"]
CONTROLLER_IN = STATE + ["F[1]", "F[2]"]
DIAGNOSTICS = ["late_commands", "held_periods", "missed_deadlines", "overruns"]


def fmu_path(model):
    p = FMU / f"{model}.fmu"
    assert p.exists(), f"{p} is missing: run `cargo run --release -- fmu`"
    return str(p)


@pytest.fixture
def driver(tmp_path):
    """A driver process with a fresh key; yields (port, key path, its output lines)."""
    assert DRIVER.exists(), f"{DRIVER} is missing: run `cargo build --release`"
    key = tmp_path / "hil.key"
    subprocess.run([str(DRIVER), "keygen", str(key)], check=True, capture_output=True)
    assert key.stat().st_mode & 0o777 == 0o600
    proc = subprocess.Popen(
        [str(DRIVER), "driver", "--sim", "--key-file", str(key), "--port", "0",
         "--status-every", "0"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    first = proc.stdout.readline()
    assert "udp://" in first, first
    port = int(first.split("udp://")[1].split(",")[0].rsplit(":", 1)[1])
    yield port, str(key), first
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()


class Strict:
    """An fmpy FMU2Slave whose every FMI call must return fmi2OK."""

    def __init__(self, path, name):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.calls = []
        self.logs = []
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=extract(path),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
            fmiCallLogger=self.calls.append,
        )
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \
            fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
        from fmpy import calloc, free

        def logger(env, instance, status, category, message):
            self.logs.append((status, category.decode(), message.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = cb
        self.fmu.instantiate(callbacks=cb, loggingOn=True)

    def not_ok(self):
        """Every call so far that returned a status other than OK."""
        return [c for c in self.calls if " -> " in c and not c.endswith("-> OK")
                and not c.startswith(("fmi2Instantiate", "fmi2GetTypesPlatform", "fmi2GetVersion"))]

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], list(values))


def busy_loops(n):
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_the_hil_fmu_runs_5_s_in_a_strict_master_with_two_busy_loops(driver):
    port, key, _ = driver
    ctl = Strict(fmu_path("ImpedanceController"), "controller")
    hil = Strict(fmu_path("FlexibleJointArmHIL"), "robot")
    for s in (ctl, hil):
        s.fmu.setupExperiment(startTime=0.0, stopTime=5.0)
    hil.fmu.setInteger([hil.vr["driver_port"]], [port])
    hil.fmu.setString([hil.vr["key_file"]], [key])
    hil.fmu.setReal([hil.vr["timeout"]], [0.2])
    loops = busy_loops(2)
    try:
        for s in (ctl, hil):
            s.fmu.enterInitializationMode()
            s.fmu.exitInitializationMode()
        n = round(5.0 / STEP)
        for k in range(n):
            t = k * STEP
            y = hil.get(CONTROLLER_IN)
            ctl.set(CONTROLLER_IN, y)
            u = ctl.get(["u[1]", "u[2]"])
            hil.set(["u[1]", "u[2]"], u)
            ctl.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
            hil.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        diagnostics = dict(zip(DIAGNOSTICS, hil.fmu.getInteger([hil.vr[v] for v in DIAGNOSTICS])))
        rtt = hil.fmu.getReal([hil.vr["link_rtt"]])[0]
        p = hil.get(["p[1]", "p[2]"])
        for s in (ctl, hil):
            s.fmu.terminate()
    finally:
        for p_ in loops:
            p_.kill()
            p_.wait()
    print(f"strict master, 5 s with two busy loops: link diagnostics {diagnostics}, "
          f"link_rtt {rtt * 1e6:.0f} us, tip {p}")
    hil_log = [m for (_, c, m) in hil.logs if c == "logHil"]
    print("\n".join(hil_log[:5]))
    assert ctl.not_ok() == [], ctl.not_ok()[:5]
    assert hil.not_ok() == [], hil.not_ok()[:5]
    # The tip follows the planned path to its end, 0.15, 0.40 m.
    assert abs(p[0] - 0.15) < 0.01 and abs(p[1] - 0.40) < 0.01, p
    assert 0 < rtt < 0.2
    # At most one logHil line a second about link events, and none with a status but OK.
    assert len([m for m in hil_log if not m.startswith("armed")]) <= 7, hil_log
    assert all(status == 0 for (status, c, _) in hil.logs if c == "logHil")
    for s in (ctl, hil):
        s.fmu.freeInstance()


def test_without_a_driver_initialization_fails_and_says_why(tmp_path):
    key = tmp_path / "hil.key"
    subprocess.run([str(DRIVER), "keygen", str(key)], check=True, capture_output=True)
    hil = Strict(fmu_path("FlexibleJointArmHIL"), "robot")
    hil.fmu.setupExperiment(startTime=0.0, stopTime=1.0)
    hil.fmu.setInteger([hil.vr["driver_port"]], [9])  # discard: nothing answers
    hil.fmu.setString([hil.vr["key_file"]], [str(key)])
    hil.fmu.setReal([hil.vr["timeout"]], [0.05])
    hil.fmu.enterInitializationMode()
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException):
        hil.fmu.exitInitializationMode()
    errors = [m for (status, _, m) in hil.logs if status >= 3]
    assert any("initialization failed" in m and "fmi2Terminate has nothing to stop" in m
               for m in errors), errors
    hil.fmu.reset()
    hil.fmu.freeInstance()


def test_a_key_file_others_may_read_is_refused(tmp_path):
    key = tmp_path / "hil.key"
    subprocess.run([str(DRIVER), "keygen", str(key)], check=True, capture_output=True)
    key.chmod(0o644)
    hil = Strict(fmu_path("FlexibleJointArmHIL"), "robot")
    hil.fmu.setupExperiment(startTime=0.0, stopTime=1.0)
    hil.fmu.setString([hil.vr["key_file"]], [str(key)])
    hil.fmu.enterInitializationMode()
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException):
        hil.fmu.exitInitializationMode()
    errors = [m for (status, _, m) in hil.logs if status >= 3]
    assert any(f"chmod 600 {key}" in m for m in errors), errors
    hil.fmu.reset()
    hil.fmu.freeInstance()
