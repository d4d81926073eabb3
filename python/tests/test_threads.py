"""Instances of one FMU stepped in parallel threads, as libcosim steps its slaves, give the same
results to the bit as the same runs one after the other: instances share nothing that a step
writes.

ctypes lets go of the GIL for every foreign call, so the four instances' calls really overlap.
The HIL adapter is left out: it allows one instance a process (one robot).
"""

import pathlib
import threading

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

REPO = pathlib.Path(__file__).resolve().parents[2]
STEPS = 1500
RUNS = 4


def run(md, unzipped, seed, out):
    """A run of STEPS steps of 1 ms with random inputs of its own seed; every Real output of
    every step goes to out[seed]."""
    reals = [v for v in md.modelVariables if v.type == "Real"]
    inputs = [v.valueReference for v in reals if v.causality == "input"]
    base = np.array([float(v.start or 0.0) for v in reals if v.causality == "input"])
    outputs = [v.valueReference for v in reals if v.causality == "output"]
    rng = np.random.default_rng(seed)
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzipped,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=f"run{seed}",
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    rows = []
    for k in range(STEPS):
        # Near each input's start: small torques for the plant, readings near the rest pose
        # for the controller.
        fmu.setReal(inputs, list(base + rng.uniform(-0.2, 0.2, len(inputs))))
        fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        rows.append(fmu.getReal(outputs))
    fmu.terminate()
    out[seed] = np.array(rows)
    # fmpy unloads the library here; the other threads' instances keep it loaded.
    fmu.freeInstance()


@pytest.mark.parametrize("name", ["ImpedanceController", "FlexibleJointArm"])
def test_instances_in_parallel_threads_step_as_they_do_alone(tmp_path, name):
    unzipped = extract(str(REPO / "fmu" / f"{name}.fmu"), unzipdir=str(tmp_path / "fmu"))
    md = read_model_description(unzipped)
    alone = {}
    for seed in range(RUNS):
        run(md, unzipped, seed, alone)
    together = {}
    threads = [threading.Thread(target=run, args=(md, unzipped, s, together)) for s in range(RUNS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(together) == list(range(RUNS)), "a thread's run failed (see its traceback above)"
    for seed in range(RUNS):
        a, b = alone[seed], together[seed]
        n_outputs = sum(v.type == "Real" and v.causality == "output" for v in md.modelVariables)
        assert a.shape == (STEPS, n_outputs) and n_outputs > 0 and np.isfinite(a).all()
        # The seeds differ, so a run that read another's state would differ from its run alone.
        assert np.array_equal(a, b), (
            f"{name}, run {seed}: in parallel it differs from alone by up to "
            f"{np.max(np.abs(a - b)):.3g} (first at step {np.argmax(np.any(a != b, axis=1))})"
        )
    assert not np.array_equal(alone[0], alone[1]), "the runs' inputs differ, so must their outputs"
