"""The FlexibleJointArmHIL FMU (fmu/FlexibleJointArmHIL.fmu) in a strict co-simulation master.

Strict masters (OMSimulator, fmusim) stop at any status other than OK or Discard. Here fmpy
drives the ImpedanceController FMU and the HIL FMU step by step for 5 s in real time against
`flexjoint driver --sim` (the simulated Rapier robot) with a key made by `flexjoint keygen`, while
two busy CPU loops load the machine, and every FMI call must return fmi2OK: a command that the
driver had to cover by holding the previous torque is an event of normal operation, reported in
the FMU's link-diagnostic outputs and its log, never a warning. Also: without a driver,
initialization fails and says why; a key file that others may read is refused.
"""

import os
import pathlib
import re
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
        from ctypes import CFUNCTYPE, c_char_p, c_int, c_void_p, cast
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \
            fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
        from fmpy import calloc, free

        # The FMU logs every message as ("%s", text); on x86-64 the first variadic argument is
        # passed as a sixth argument would be, so a six-argument callback reads the text.
        with_text = CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p, c_char_p)

        def logger(env, instance, status, category, message, text):
            fmt = message.decode()
            self.logs.append((status, category.decode(), text.decode() if fmt == "%s" else fmt))

        cb = fmi2CallbackFunctions()
        self._logger = with_text(logger)
        cb.logger = cast(self._logger, fmi2CallbackLoggerTYPE)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._callbacks = cb
        self.fmu.instantiate(callbacks=cb, loggingOn=False)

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
    # The link's log lines, and no others (logCalls would log every call).
    hil.fmu.setDebugLogging(True, ["logHil"])
    for s in (ctl, hil):
        s.fmu.setupExperiment(startTime=0.0, stopTime=5.0)
    # The controller warns (its sampled-data caution) with the paper's K_theta[2] at h = 1 ms, and
    # a strict master stops at a warning; 2.5 is within what it calls safe. The HIL FMU is the
    # subject here.
    ctl.fmu.setReal([ctl.vr["K_theta[2]"]], [2.5])
    hil.fmu.setInteger([hil.vr["driver_port"]], [port])
    hil.fmu.setString([hil.vr["key_file"]], [key])
    hil.fmu.setReal([hil.vr["timeout"]], [0.2])
    loops = busy_loops(2)
    # The master asks for SCHED_FIFO, as an HIL master on a real-time host would (and as the
    # Rust tests' and the bench's clients do); after the busy loops started, which would inherit
    # it. Without the privilege it runs at normal priority.
    policy = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
    except (PermissionError, AttributeError):
        pass
    try:
        run_strict(ctl, hil, loops)
    finally:
        try:
            os.sched_setscheduler(0, policy[0], policy[1])
        except (PermissionError, AttributeError):
            pass
        for s in (ctl, hil):
            s.fmu.freeInstance()


def run_strict(ctl, hil, loops):
    import time

    started = time.monotonic()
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
        elapsed = time.monotonic() - started
    except Exception:
        print("\n".join(f"{st} {c}: {m}" for (st, c, m) in hil.logs[-5:]))
        raise
    finally:
        for p_ in loops:
            p_.kill()
            p_.wait()
    print(f"strict master, 5 s with two busy loops ({elapsed:.1f} s of wall time): link "
          f"diagnostics {diagnostics}, link_rtt {rtt * 1e6:.0f} us, tip {p}")
    hil_log = [m for (_, c, m) in hil.logs if c == "logHil"]
    print("\n".join(m[:300] for m in hil_log))
    assert ctl.not_ok() == [], (ctl.not_ok()[:5], ctl.logs[:3])
    assert hil.not_ok() == [], hil.not_ok()[:5]
    # The tip follows the planned path to its end, 0.15, 0.40 m.
    assert abs(p[0] - 0.15) < 0.01 and abs(p[1] - 0.40) < 0.01, p
    assert 0 < rtt < 0.2
    # At most one logHil line a second about link events (the loop runs longer than 5 s when the
    # master falls behind), and none with a status but OK.
    events = [m for m in hil_log if not m.startswith("armed")]
    assert len(events) <= elapsed + 2, (elapsed, hil_log)
    assert all(status == 0 for (status, c, _) in hil.logs if c == "logHil")


def test_without_a_driver_initialization_fails_and_says_why(tmp_path):
    key = tmp_path / "hil.key"
    made = subprocess.run([str(DRIVER), "keygen", str(key)], check=True, capture_output=True,
                          text=True)
    fingerprint = re.search(r"fingerprint ([0-9a-f]{8})", made.stdout + made.stderr).group(1)
    hil = Strict(fmu_path("FlexibleJointArmHIL"), "robot")
    try:
        hil.fmu.setupExperiment(startTime=0.0, stopTime=1.0)
        hil.fmu.setInteger([hil.vr["driver_port"]], [9])  # discard: nothing answers
        hil.fmu.setString([hil.vr["key_file"]], [str(key)])
        hil.fmu.setReal([hil.vr["timeout"]], [0.05])
        hil.fmu.enterInitializationMode()
        from fmpy.fmi1 import FMICallException

        with pytest.raises(FMICallException):
            hil.fmu.exitInitializationMode()
        errors = [m for (status, _, m) in hil.logs if status >= 3]
        assert any("initialization failed" in m and "stays in initialization mode" in m
                   and "fmi2Reset" in m and "fmi3" not in m for m in errors), errors
        # The key's fingerprint, as keygen (and the driver) print it, so that a key mismatch,
        # which the driver answers with silence, can be seen.
        assert any(f"key fingerprint {fingerprint}" in m for m in errors), errors
        # A master that goes on to terminate hears why it may not.
        with pytest.raises(FMICallException):
            hil.fmu.terminate()
        assert "still initializing" in hil.logs[-1][2], hil.logs[-1]
        hil.fmu.reset()
    finally:
        hil.fmu.freeInstance()


def test_a_key_file_others_may_read_is_refused(tmp_path):
    key = tmp_path / "hil.key"
    subprocess.run([str(DRIVER), "keygen", str(key)], check=True, capture_output=True)
    key.chmod(0o644)
    hil = Strict(fmu_path("FlexibleJointArmHIL"), "robot")
    try:
        hil.fmu.setupExperiment(startTime=0.0, stopTime=1.0)
        hil.fmu.setString([hil.vr["key_file"]], [str(key)])
        hil.fmu.enterInitializationMode()
        from fmpy.fmi1 import FMICallException

        with pytest.raises(FMICallException):
            hil.fmu.exitInitializationMode()
        errors = [m for (status, _, m) in hil.logs if status >= 3]
        assert any(f"chmod 600 {key}" in m for m in errors), errors
        hil.fmu.reset()
    finally:
        hil.fmu.freeInstance()
