"""Shared fixtures: the repository, the built controller FMU, and the Rust core's reference outputs."""

import os
import pathlib
import subprocess

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
CONTROLLER_FMU = REPO / "fmu" / "ImpedanceController.fmu"

# The tests read the FMUs' log lines at the default level (flexjoint reads RUST_LOG when it is
# imported, which is after this file).
os.environ.pop("RUST_LOG", None)


@pytest.fixture(scope="session")
def controller_fmu():
    assert CONTROLLER_FMU.exists(), f"{CONTROLLER_FMU} is missing: run `cargo run --release -- fmu`"
    return str(CONTROLLER_FMU)


@pytest.fixture(scope="session")
def core_eval():
    """The Rust core's outputs for rows of (t, 12 inputs): examples/controller_eval.rs."""

    def run(rows):
        text = "\n".join(" ".join(repr(float(x)) for x in row) for row in rows) + "\n"
        done = subprocess.run(
            ["cargo", "run", "--release", "--quiet", "--example", "controller_eval"],
            input=text,
            capture_output=True,
            text=True,
            cwd=REPO,
            check=False,
        )
        assert done.returncode == 0, done.stderr
        return np.array([[float(x) for x in line.split()] for line in done.stdout.splitlines()])

    return run
