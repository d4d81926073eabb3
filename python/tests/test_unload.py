"""Loading and unloading an FMU's library, as fmpy does around every run, gives back all of its
memory.

fmpy's `freeInstance` unloads the shared library (dlclose). Memory that a library keeps in a
static is never freed then: a sweep of thousands of runs in one Python process would grow by it
every run. These tests make runs as fmpy makes them, 450 in a row on one extracted FMU, and bound
what the process keeps over the last 300. A library that cached its model descriptions kept 20 kB (controller) to
47 kB (plant) per run, 6 to 14 MB over these runs.
"""

import pathlib

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

REPO = pathlib.Path(__file__).resolve().parents[2]
RUNS = 300
WARM_UP = 150
# What the process may grow by over RUNS runs after WARM_UP (the allocator's and Python's own
# bookkeeping settle in the first runs: 0 to 0.3 MB here after them, up to 1 MB before); a
# description kept per load is 6 MB at the least.
ALLOWED_KIB = 2048


def rss_kib():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 // 1024


def one_run(version, md, unzipped, steps):
    """Instantiates, runs `steps` steps of 1 ms (none: instantiate and free only), frees and
    unloads."""
    ident = md.coSimulation.modelIdentifier
    if version == 2:
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=ident, instanceName="u")
        fmu.instantiate()
        if steps:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            for k in range(steps):
                fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
            fmu.terminate()
    else:
        fmu = FMU3Slave(
            guid=md.instantiationToken, unzipDirectory=unzipped, modelIdentifier=ident, instanceName="u"
        )
        fmu.instantiate()
        if steps:
            fmu.enterInitializationMode(startTime=0.0)
            fmu.exitInitializationMode()
            for k in range(steps):
                fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
            fmu.terminate()
    fmu.freeInstance()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize(
    "name,steps",
    [
        ("ImpedanceController", 10),
        ("FlexibleJointArm", 10),
        # No driver runs here: instantiation and free only, which is where a model's
        # description is made.
        ("FlexibleJointArmHIL", 0),
    ],
)
def test_runs_that_unload_the_library_leave_no_memory_behind(tmp_path, version, name, steps):
    path = REPO / "fmu" / ("fmi3" if version == 3 else "") / f"{name}.fmu"
    assert path.exists(), f"{path} is missing: run `cargo run --release -- fmu`"
    unzipped = extract(str(path), unzipdir=str(tmp_path / "fmu"))
    md = read_model_description(unzipped)
    for _ in range(WARM_UP):
        one_run(version, md, unzipped, steps)
    before = rss_kib()
    for _ in range(RUNS):
        one_run(version, md, unzipped, steps)
    grown = rss_kib() - before
    assert grown < ALLOWED_KIB, (
        f"{name} (FMI {version}.0): the process grew by {grown} KiB over {RUNS} runs, "
        f"{grown / RUNS:.1f} KiB a run: the library keeps memory that unloading does not free"
    )
