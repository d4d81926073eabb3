"""The SSP system written by `cargo run --release -- fmu` (fmu/FlexibleJointImpedance.ssp) opens and
runs in fmpy and in libcosim: the controller FMU wired to the plant FMU with the shipped
parameters (the paper's, with K_theta[2] = 2).

Both masters here couple with a one-step delay (fmpy's simulate_ssp steps every component, then
copies the outputs; libcosim is a Jacobi master). The shipped K_theta[2] = 2 holds there; the
paper's K_theta[2] = 4.5 is beyond the delayed motor loop's limit K_theta[2] < I_M[2]/h = 3
(docs/control-law.md (24), "Sampled-data caution"): the tests show both.
"""

import math
import pathlib
import zipfile

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SSP = REPO / "fmu" / "FlexibleJointImpedance.ssp"
STEP = 1e-3

# The paper's cosine straight line (docs/control-law.md (25), defaults).
P_O = np.array([0.343, 0.267])
P_F = np.array([0.15, 0.40])
T_F = 5.0


def planned(t):
    s = 0.5 * (1.0 - np.cos(np.pi * np.minimum(t, T_F) / T_F))
    return P_O[None, :] + s[:, None] * (P_F - P_O)[None, :]


@pytest.fixture(scope="module")
def ssp():
    assert SSP.exists(), f"{SSP} missing: run `cargo run --release -- fmu`"
    return str(SSP)


def test_ssp_is_schema_valid_and_complete(ssp, tmp_path):
    from fmpy.ssp.ssd import read_ssd, find_components, get_connections

    ssd = read_ssd(ssp, validate=True)  # raises on any SSP 1.0 schema violation
    names = sorted(c.name for c in find_components(ssd.system))
    assert names == ["controller", "plant"]
    connections = get_connections(ssd.system)
    assert len(connections) == 12
    with zipfile.ZipFile(ssp) as z:
        listed = set(z.namelist())
    assert {"resources/ImpedanceController.fmu", "resources/FlexibleJointArm.fmu"} <= listed
    # Every parameter binding names a real parameter of its FMU.
    from fmpy import read_model_description

    for component in find_components(ssd.system):
        with zipfile.ZipFile(ssp) as z:
            z.extract(component.source, path=tmp_path)
        md = read_model_description(str(tmp_path / component.source))
        params = {v.name for v in md.modelVariables if v.causality == "parameter"}
        bound = [
            p.name
            for binding in component.parameterBindings
            for parameter_set in binding.parameterValues
            for p in parameter_set.parameters
        ]
        assert len(bound) > 20, f"{component.name}: only {len(bound)} parameters bound"
        for name in bound:
            assert name in params, f"{component.name}: no parameter {name}"


def fmpy_run(ssp, k_theta2=None, stop=3.0):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import ParameterSet, Parameter

    ps = None
    if k_theta2 is not None:
        ps = ParameterSet(name="override", parameters=[])
        ps.parameters.append(
            Parameter(name="controller.K_theta[2]", type="Real", value=k_theta2)
        )
    return simulate_ssp(ssp, stop_time=stop, step_size=STEP, parameter_set=ps)


def test_fmpy_runs_the_system_as_shipped_and_tracks(ssp):
    result = fmpy_run(ssp)
    t = result["time"]
    p = np.stack([result["controller.p[1]"], result["controller.p[2]"]], axis=1)
    err = np.hypot(*(p - planned(t)).T)
    # fmpy starts every connector at 0 (theta = 0, a singular pose) for the first step; after
    # that the loop tracks within a millimetre.
    assert err[t > 0.2].max() < 1e-3, err[t > 0.2].max()
    assert np.all(np.isfinite(result["plant.u[1]"]))


def test_fmpy_paper_gains_behind_the_delay_chatter_between_the_limits(ssp):
    result = fmpy_run(ssp, 4.5, stop=1.0)
    u2 = result["controller.u[2]"]
    assert np.all(np.isfinite(u2))
    # The delayed motor loop of joint 2 is unstable: the torque is held at the limit, the
    # shipped u_max of joint 2 = its drive's 0.82 N.m.
    assert np.mean(np.abs(u2[200:]) > 0.8199) > 0.3, np.mean(np.abs(u2[200:]) > 0.8199)


def test_libcosim_runs_the_system(ssp):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver

    execution = CosimExecution.from_ssp_file(ssp_path=str(SSP), step_size=int(STEP * 1e9))
    assert execution is not None
    controller = execution.slave_index_from_instance_name("controller")
    assert controller is not None
    variables = {v.name.decode(): v.reference for v in execution.slave_variables(controller)}
    # As shipped: K_theta[2] = 2 holds behind libcosim's one-step delay.
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    refs = [variables[n] for n in ("p[1]", "p[2]", "p_d[1]", "p_d[2]", "u[1]", "u[2]")]
    worst = 0.0
    for k in range(3000):
        assert execution.step()
        if k > 200 and k % 10 == 0:
            v = observer.last_real_values(controller, refs)
            assert all(math.isfinite(x) for x in v)
            worst = max(worst, math.hypot(v[0] - v[2], v[1] - v[3]))
    assert worst < 1e-3, worst
