"""The Python package `flexjoint` (python/flexjoint): the FMUs it ships, one run through the Rust
runner from a TOML file or a dict, its signals and summary, errors, the figures, and the local
sweep against the runner's own summary.csv.

The package is installed into .venv by scripts/test.sh (pip install python/flexjoint); these
tests import the installed one, not the source folder.
"""

import csv
import math
import pathlib
import subprocess
import sys
import zipfile

import numpy as np
import pytest

flexjoint = pytest.importorskip("flexjoint", reason="install the package: pip install python/flexjoint")

REPO = pathlib.Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "scenarios"

# A short run: the paper's experiment over 0.5 s with one push from 0.1 to 0.4 s.
SHORT = {
    "name": "short",
    "duration": 0.5,
    "push": [{"start": 0.1, "end": 0.4, "force": [3.0, 0.0], "ramp": 0.05}],
}


def test_the_package_is_the_installed_wheel_not_the_source_folder():
    here = pathlib.Path(flexjoint.__file__).resolve()
    assert "site-packages" in here.parts, here


@pytest.mark.parametrize("version", [2, 3])
def test_the_wheel_ships_every_fmu_and_the_ssp(version):
    names = ["ImpedanceController", "FlexibleJointArm", "FlexibleJointArmHIL"]
    for name in names:
        path = pathlib.Path(flexjoint.fmu(name, fmi_version=version))
        assert path.is_file() and path.parent == pathlib.Path(flexjoint.fmu_dir(version))
        with zipfile.ZipFile(path) as z:
            listed = z.namelist()
        assert "modelDescription.xml" in listed
        platform = "linux64" if version == 2 else "x86_64-linux"
        assert f"binaries/{platform}/{name}.so" in listed
    with zipfile.ZipFile(flexjoint.ssp()) as z:
        assert "SystemStructure.ssd" in z.namelist()


def test_the_fmu_binary_is_the_projects_library_not_the_extension():
    # The FMU's binary must load without a Python interpreter around it: it is the cdylib, which
    # links no libpython symbols, while the extension module expects them from its host.
    with zipfile.ZipFile(flexjoint.fmu("ImpedanceController")) as z:
        binary = z.read("binaries/linux64/ImpedanceController.so")
    assert b"fmi2DoStep" in binary and b"fmi3DoStep" in binary
    assert b"PyInit__native" not in binary


def test_an_unknown_fmu_names_the_known_ones():
    with pytest.raises(FileNotFoundError, match="ImpedanceController"):
        flexjoint.fmu("Nope")


def test_fmpy_simulates_the_packaged_fmu_right_after_install():
    import fmpy

    result = fmpy.simulate_fmu(flexjoint.fmu("ImpedanceController"), stop_time=0.01, step_size=1e-3)
    assert "u[1]" in result.dtype.names and np.all(np.isfinite(result["u[1]"]))
    result3 = fmpy.simulate_fmu(
        flexjoint.fmu("ImpedanceController", fmi_version=3), stop_time=0.01, output_interval=1e-3
    )
    np.testing.assert_allclose(result3["u[1]"][-1], result["u[1]"][-1], rtol=1e-12, atol=1e-12)


def test_one_run_from_a_file_gives_the_runners_signals_and_summary(tmp_path):
    run = flexjoint.run(SCENARIOS / "wall.toml", out=tmp_path / "wall")
    assert run.error is None and run.completed
    assert run.name == "wall"
    assert run.columns == flexjoint.COLUMNS
    assert len(run) == round(run.duration / run.step)
    np.testing.assert_array_equal(run["time"], np.arange(len(run)) * run.step)
    # The signals are the runner's: its results.csv, written by the same call, reads back exactly.
    with open(tmp_path / "wall" / "results.csv") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == flexjoint.COLUMNS
    written = np.array([[float(x) for x in r] for r in rows[1:]])
    np.testing.assert_array_equal(written, run.data)
    assert run.summary_text.startswith("wall: controller and plant FMUs")
    assert (tmp_path / "wall" / "fig2_workspace_path.png").is_file()
    # The wall stops the tip: a contact force, and still a small free tracking error.
    assert np.abs(run["F[1]"]).max() > 1.0
    assert run.summary["free_error"] < 5e-3


def test_a_dict_runs_as_the_same_toml_file(tmp_path):
    from_dict = flexjoint.run(SHORT)
    text = flexjoint._native.dict_to_toml(SHORT)
    (tmp_path / "short.toml").write_text(text)
    from_file = flexjoint.run(tmp_path / "short.toml")
    np.testing.assert_array_equal(from_dict.data, from_file.data)
    assert from_dict.summary == from_file.summary
    push = from_dict.summary["compliance"][0]
    assert push["force"] == [3.0, 0.0] and 0.3 < push["ratio"] < 1.1
    assert from_dict.signals["saturated"].dtype == bool


def test_numpy_values_and_tuples_go_into_a_dict_scenario():
    a = flexjoint.run({"duration": 0.2, "push": [], "gains": {"K_theta": (4.5, 2.0)}})
    b = flexjoint.run({"duration": np.float64(0.2), "push": [], "gains": {"K_theta": np.array([4.5, 2.0])}})
    np.testing.assert_array_equal(a.data, b.data)


def test_unknown_fields_are_refused_in_a_dict_as_in_a_file(tmp_path):
    (tmp_path / "bad.toml").write_text("duration = 1.0\n[gains]\nK_thetta = [1.0, 2.0]\n")
    with pytest.raises(flexjoint.ScenarioError) as from_file:
        flexjoint.run(tmp_path / "bad.toml")
    with pytest.raises(flexjoint.ScenarioError) as from_dict:
        flexjoint.run({"duration": 1.0, "gains": {"K_thetta": [1.0, 2.0]}})
    for e in (from_file, from_dict):
        assert "unknown field `K_thetta`, expected one of `D_d`, `K_d`, `K_tau`, `K_theta`, `u_max`" in str(e.value)
    assert isinstance(from_dict.value, ValueError)


def test_bad_values_and_missing_files_raise_with_the_runners_message():
    with pytest.raises(flexjoint.ScenarioError, match="step"):
        flexjoint.run({"step": -1.0})
    with pytest.raises(FileNotFoundError, match="cannot read scenario"):
        flexjoint.run("no/such/scenario.toml")
    with pytest.raises(TypeError, match="TOML"):
        flexjoint.run({"duration": object()})


def test_a_run_that_cannot_load_its_fmus_raises_the_runners_message(tmp_path):
    with pytest.raises(flexjoint.RunError, match="cannot load .*ImpedanceController.fmu") as e:
        flexjoint.run(SHORT, fmu_dir=tmp_path)
    assert len(e.value.run) == 0
    partial = flexjoint.run(SHORT, fmu_dir=tmp_path, check=False)
    assert not partial.completed and "cannot load" in partial.error


def test_the_fmus_log_lines_reach_pythons_logging(caplog):
    # A 1e9 N push throws the plant far outside the model's range in one step; the plant FMU
    # refuses the next, whose state would not stay finite, and its log line says so. Behind a one-step
    # delay the paper's K_theta[2] = 4.5 is unstable (docs/control-law.md (39)): its warning
    # comes first.
    absurd = {
        "duration": 0.1,
        "coupling": "delayed",
        "gains": {"K_theta": [4.5, 4.5]},
        "push": [{"start": 0.0, "end": 0.1, "force": [1e9, 0.0]}],
    }
    with caplog.at_level("WARNING"):
        with pytest.raises(flexjoint.RunError, match="see the FMU's log above") as e:
            flexjoint.run(absurd)
    assert len(e.value.run) > 0
    plant = [r for r in caplog.records if r.name == "flexjoint.fmu.plant"]
    assert any(r.levelname == "WARNING" and "beyond what the model can integrate" in r.getMessage() for r in plant), [
        (r.name, r.levelname, r.getMessage()) for r in caplog.records
    ]
    fmu = [r for r in caplog.records if r.name == "flexjoint.fmu.controller"]
    assert any(r.levelname == "WARNING" and "sampled motor loop of joint" in r.getMessage() for r in fmu)


def test_the_summary_says_what_it_did_not_measure():
    pushed = flexjoint.run({"duration": 0.3, "push": [{"start": 0.0, "end": 0.3, "force": [1.0, 0.0]}]})
    assert pushed.summary["free_error"] is None
    assert [c["push"] for c in pushed.summary["compliance"]] == [1]
    free = flexjoint.run({"duration": 1.5, "push": []})
    assert 0.0 <= free.summary["free_error"] < 1e-3


def test_the_reference_backend_agrees_with_the_fmus():
    fmu = flexjoint.run(SHORT)
    ref = flexjoint.run(dict(SHORT, backend="reference"))
    # tests/runner.rs holds the whole experiment to 0.7 um; over 0.5 s the FMUs are closer still.
    assert np.max(np.abs(fmu["p[1]"] - ref["p[1]"])) < 1e-6


def test_to_pandas_is_indexed_by_time():
    pd = pytest.importorskip("pandas")
    frame = flexjoint.run(SHORT).to_pandas()
    assert isinstance(frame, pd.DataFrame) and frame.index.name == "time"
    assert list(frame.columns) == list(flexjoint.COLUMNS[1:])


def test_the_main_jobs_figures_from_python(tmp_path):
    run = flexjoint.run(SHORT)
    paths = run.figures(tmp_path / "fig")
    names = sorted(pathlib.Path(p).name for p in paths)
    assert names == sorted(
        [
            "fig2_workspace_path.png", "fig3_force.png", "fig4_xy_time.png", "fig5_joint_angles.png",
            "fig6_spring_deflection.png", "fig7_control_inputs.png", "lyapunov_V.png",
        ]
    )
    for p in paths:
        assert pathlib.Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    run.to_csv(tmp_path / "again.csv")
    with open(tmp_path / "again.csv") as f:
        back = np.array([[float(x) for x in r] for r in list(csv.reader(f))[1:]])
    np.testing.assert_array_equal(back, run.data)


def test_the_main_job_writes_out_paper(tmp_path):
    run = flexjoint.main_job(out=tmp_path / "paper")
    assert run.name == "paper" and run.completed and len(run) == 5000
    # The README's figures for the main job: 96 % of K_d^-1 F on both pushes.
    ratios = [c["ratio"] for c in run.summary["compliance"]]
    assert len(ratios) == 2 and all(0.9 < r < 1.0 for r in ratios)
    assert (tmp_path / "paper" / "lyapunov_V.png").is_file()


def test_a_run_releases_the_gil():
    import threading
    import time

    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.005)

    t = threading.Thread(target=tick)
    t.start()
    try:
        start = time.perf_counter()
        flexjoint.run({"duration": 5.0, "push": []})
        end = time.perf_counter()
    finally:
        stop.set()
        t.join()
    # With the GIL held for the whole run the thread could not tick meanwhile: at most once at
    # each end. Released, it ticks about every 5 ms of the run (a third of that on a busy machine).
    during = [x for x in ticks if start < x < end]
    assert len(during) >= max(5, 0.3 * (end - start) / 0.005), (len(during), end - start)


def test_the_local_sweep_is_the_runners_sweep(tmp_path):
    sweep = {
        "name": "local",
        "base": str(SCENARIOS / "paper.toml"),
        "couplings": ["direct", "delayed"],
        "set": {"duration": 0.4, "push": []},
        "grid": {"gains.K_theta[2]": [2.0, 4.5], "controller.I_M[2]": [0.002, 0.003]},
    }
    result = flexjoint.sweep(sweep, out=tmp_path / "py")
    assert len(result) == 8 and [r["run"] for r in result] == list(range(8))
    assert result.columns[:4] == ("run", "coupling", "gains.K_theta[2]", "controller.I_M[2]")
    # The runner's command line on the same sweep writes the same summary.csv, byte for byte.
    file = tmp_path / "local.toml"
    file.write_text(flexjoint._native.dict_to_toml(sweep))
    subprocess.run(
        ["cargo", "run", "--release", "--quiet", "--", "--fmu-dir", flexjoint.fmu_dir(), "sweep", str(file),
         "--out", str(tmp_path / "cli")],
        cwd=REPO, check=True, capture_output=True,
    )
    assert (tmp_path / "py" / "summary.csv").read_bytes() == (tmp_path / "cli" / "summary.csv").read_bytes()
    assert (tmp_path / "py" / "map.png").is_file()
    with open(tmp_path / "cli" / "summary.csv") as f:
        cli = list(csv.DictReader(f))
    for row, line in zip(result, cli):
        assert row["coupling"] == line["coupling"]
        assert float(line["free_error_m"]) == pytest.approx(row["free_error_m"], rel=1e-6)
        assert str(row["stable"]).lower() == line["stable"]


def test_sweep_points_are_the_runners_expansion():
    points = flexjoint.sweep_points(REPO / "scenarios" / "sweeps" / "stability_map.toml")
    assert len(points) == 80
    assert points[0].values == (1.0, 0.0015) and points[0].coupling == "direct"
    assert points[1].values == (1.0, 0.0015) and points[1].coupling == "delayed"
    # Each point's text is a scenario file of its own: the pair completed from the defaults.
    assert "K_theta = [4.5, 1.0]" in points[0].scenario and 'coupling = "direct"' in points[0].scenario
    random = {"random": {"samples": 3, "seed": 7, "ranges": {"gains.K_theta[2]": [1.0, 6.0]}}, "couplings": ["direct"]}
    a, b = flexjoint.sweep_points(random), flexjoint.sweep_points(random)
    assert [p.values for p in a] == [p.values for p in b] and len({p.values for p in a}) == 3


def test_a_bad_sweep_is_refused_before_any_run():
    with pytest.raises(flexjoint.ScenarioError, match="exactly one of"):
        flexjoint.sweep({"set": {"duration": 0.1}})
    with pytest.raises(flexjoint.ScenarioError, match="unknown field `grdi`"):
        flexjoint.sweep({"grdi": {"gains.K_theta[2]": [1.0]}})


def test_the_command_line_lists_the_fmus():
    done = subprocess.run([sys.executable, "-m", "flexjoint", "fmu"], capture_output=True, text=True, check=True)
    assert "ImpedanceController.fmu" in done.stdout and "FlexibleJointImpedance.ssp" in done.stdout


def test_a_sweep_point_runs_alone_with_its_signals():
    points = flexjoint.sweep_points(
        {"couplings": ["delayed"], "set": {"duration": 0.3, "push": []}, "grid": {"gains.K_theta[2]": [2.0, 7.0]}}
    )
    row, run = flexjoint.run_point(points[1], signals=True)
    alone = flexjoint.run_point(points[1])
    # Without a push the compliance columns are NaN, which equals nothing: compare them apart.
    nan_row = {k for k, v in row.items() if isinstance(v, float) and math.isnan(v)}
    nan_alone = {k for k, v in alone.items() if isinstance(v, float) and math.isnan(v)}
    assert "compliance_ratio" in nan_row and nan_row == nan_alone
    for k in nan_row:
        row.pop(k), alone.pop(k)
    assert row == alone
    assert run.name == "sweep" and len(run) == 300
    np.testing.assert_array_equal(flexjoint.run(points[1]).data, run.data)
    # K_theta[2] = 7 behind the delay: the motor loop of joint 2 chatters between its limits.
    assert not row["stable"] and run.summary["peak_u"][1] == pytest.approx(25.0)
