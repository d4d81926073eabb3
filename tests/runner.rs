//! The runner: scenario files, sweeps, results, and the main job through the FMUs against the
//! exact reference loop.

use flexjoint::closed_loop::{self, Coupling, LoopConfig};
use flexjoint::runner::results::{read_csv, write_csv, Record};
use flexjoint::runner::scenario::{Backend, RunSpec, Scenario, ScenarioError};
use flexjoint::runner::sweep::{self, Sweep};
use flexjoint::runner::{self, simulate};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn shipped_scenarios() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(repo().join("scenarios"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    v
}

/// The FMUs as `cargo run --release -- fmu` packages them, once per test run, in a folder of
/// this test binary's own.
fn fmus() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir =
            std::env::temp_dir().join(format!("flexjoint-runner-fmus-{}", std::process::id()));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
            .args(["fmu", "--fmu-dir"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
}

#[test]
fn every_shipped_scenario_parses_and_runs_a_short_version() {
    let files = shipped_scenarios();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    for want in ["paper", "wall", "mismatch", "delayed", "realistic"] {
        assert!(
            names.iter().any(|n| n == want),
            "scenarios/{want}.toml missing"
        );
    }
    for file in files {
        let mut spec = Scenario::from_file(&file).unwrap_or_else(|e| panic!("{e}"));
        spec.duration = 1.5;
        // Through the FMUs, and on the exact reference loop: the two agree.
        spec.backend = Backend::Fmu;
        let fmu = simulate(&spec, fmus());
        spec.backend = Backend::Reference;
        let reference = simulate(&spec, Path::new("unused"));
        for out in [&fmu, &reference] {
            assert!(out.error.is_none(), "{}: {:?}", file.display(), out.error);
            assert_eq!(out.records.len(), 1500, "{}", file.display());
            let e = out.summary.free_error.expect("free for a second");
            assert!(e < 5e-3, "{}: {e:e}", file.display());
        }
        let dp = fmu
            .records
            .iter()
            .zip(&reference.records)
            .map(|(a, b)| (a.p[0] - b.p[0]).hypot(a.p[1] - b.p[1]))
            .fold(0.0, f64::max);
        eprintln!("{}: max |p_fmu - p_ref| = {dp:.3e} m", file.display());
        assert!(
            dp < 1e-3,
            "{}: FMUs and reference differ by {dp:e} m",
            file.display()
        );
    }
}

#[test]
fn the_paper_scenario_file_is_the_main_jobs_default() {
    let file = Scenario::from_file(&repo().join("scenarios/paper.toml")).unwrap();
    let default = RunSpec::default();
    assert_eq!(file.controller.gains, default.controller.gains);
    assert_eq!(file.controller.arm, default.controller.arm);
    assert_eq!(file.plant, default.plant);
    assert_eq!(file.push, default.push);
    assert_eq!(file.coupling, default.coupling);
    assert_eq!((file.step, file.duration), (default.step, default.duration));
}

#[test]
fn the_scenarios_mean_what_they_say() {
    let load = |n: &str| Scenario::from_file(&repo().join(format!("scenarios/{n}.toml"))).unwrap();
    let wall = load("wall");
    assert!(wall.plant.wall.is_some() && wall.push.segments.is_empty());
    let mismatch = load("mismatch");
    assert!((mismatch.plant.arm.m[0] - 1.2 * mismatch.controller.arm.m[0]).abs() < 1e-12);
    assert!((mismatch.plant.arm.m_tip - 1.2 * mismatch.controller.arm.m_tip).abs() < 1e-12);
    assert_eq!(mismatch.plant.b_m, [4.0, 1.5]);
    let delayed = load("delayed");
    assert_eq!(delayed.coupling, Coupling::OneStepDelay);
    assert_eq!(delayed.controller.gains.k_theta[1], 2.0);
}

fn parse_err(text: &str) -> String {
    match Scenario::parse(text, "bad.toml", None) {
        Ok(_) => panic!("accepted: {text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_scenario_files_name_the_field() {
    let e = parse_err("duraton = 5.0\n");
    assert!(e.contains("bad.toml") && e.contains("duraton"), "{e}");
    let e = parse_err("[gains]\nK_teta = [1.0, 2.0]\n");
    assert!(e.contains("K_teta"), "{e}");
    let e = parse_err("[plant]\nmass = 2.0\n");
    assert!(e.contains("mass"), "{e}");
    let e = parse_err("[[push]]\nstart = 1.0\nend = 2.0\nforce = [1.0, 0.0]\nramps = 0.1\n");
    assert!(e.contains("ramps"), "{e}");
    let e = parse_err("coupling = \"sideways\"\n");
    assert!(e.contains("sideways"), "{e}");
    // Values of the right type but outside their range name the parameter.
    let e = parse_err("[gains]\nK_theta = [4.5, -2.0]\n");
    assert!(e.contains("K_theta[2]"), "{e}");
    let e = parse_err("[plant.arm]\nK = [9.0, 0.0]\n");
    assert!(e.contains("K[2]"), "{e}");
    let e = parse_err("step = 0.0\n");
    assert!(e.contains("step"), "{e}");
    let e = parse_err("[path]\np_f = [0.9, 0.0]\n");
    assert!(e.contains("p_f"), "{e}");
    assert!(matches!(
        Scenario::from_file(Path::new("/nonexistent/x.toml")),
        Err(ScenarioError::Io { .. })
    ));
    // A path to something that is not a scenario's file is refused at once, never read on:
    // a device that never ends, a directory.
    for odd in ["/dev/zero", "/tmp"] {
        match Scenario::from_file(Path::new(odd)) {
            Err(e @ ScenarioError::Io { .. }) => {
                assert!(e.to_string().contains("not a regular file"), "{e}")
            }
            other => panic!("{odd}: {other:?}"),
        }
    }
}

#[test]
fn the_reference_backend_is_the_closed_loop() {
    let spec = RunSpec {
        backend: Backend::Reference,
        duration: 2.0,
        ..RunSpec::default()
    };
    let out = simulate(&spec, Path::new("unused"));
    let cfg = LoopConfig {
        controller: spec.controller.clone(),
        plant: spec.plant,
        push: spec.push.clone(),
        duration: 2.0,
        ..LoopConfig::default()
    };
    let samples = closed_loop::run(&cfg).unwrap();
    assert_eq!(out.records.len(), samples.len());
    for (r, s) in out.records.iter().zip(&samples) {
        assert_eq!(*r, Record::from_sample(s));
    }
    // The push of the main job shows in the compliance figures: near K_d⁻¹F at its plateau.
    let c = &out.summary.compliance[0];
    assert!(c.ratio > 0.9 && c.ratio < 1.02, "{c:?}");
}

/// The summary reports only what the run measured: a push whose plateau the run never
/// reached has no compliance line (the others keep their numbers), and with a force on the
/// whole run the tracking error while free is "not measured", not 0 mm.
#[test]
fn the_summary_claims_nothing_a_run_did_not_reach() {
    use flexjoint::runner::results::Summary;
    let spec = RunSpec {
        backend: Backend::Reference,
        ..RunSpec::default()
    };
    let whole = simulate(&spec, Path::new("unused"));
    let pushes: Vec<usize> = whole.summary.compliance.iter().map(|c| c.push).collect();
    assert_eq!(pushes, [1, 2]);
    assert!(whole.summary.free_error.is_some());
    // Cut between the two pushes' plateau ends (2.3 s and 3.8 s).
    let cut = &whole.records[..3000];
    let part = Summary::of(&spec, cut);
    assert!(part.diverged);
    assert_eq!(part.compliance, whole.summary.compliance[..1]);
    assert_eq!(part.compliance[0].push, 1);
    // Before push 1's plateau ended, no compliance at all.
    assert!(Summary::of(&spec, &whole.records[..2000])
        .compliance
        .is_empty());

    let pushed = RunSpec {
        duration: 1.5,
        push: flexjoint::closed_loop::Push {
            segments: vec![flexjoint::closed_loop::PushSegment {
                start: 0.0,
                end: 1.5,
                force: [1.0, 0.0],
                ramp: 0.0,
            }],
        },
        ..spec
    };
    let out = simulate(&pushed, Path::new("unused"));
    assert_eq!(out.summary.free_error, None);
    let mut text = Vec::new();
    out.summary.print(&mut text).unwrap();
    let text = String::from_utf8(text).unwrap();
    assert!(
        text.contains("tracking error while free:   not measured"),
        "{text}"
    );
}

#[test]
fn csv_round_trips_with_fmu_names() {
    let spec = RunSpec {
        backend: Backend::Reference,
        duration: 0.2,
        ..RunSpec::default()
    };
    let out = simulate(&spec, Path::new("unused"));
    let dir = tempdir();
    let path = dir.join("results.csv");
    write_csv(&path, &out.records).unwrap();
    let header = std::fs::read_to_string(&path).unwrap();
    let first = header.lines().next().unwrap();
    for name in [
        "time",
        "theta[1]",
        "theta_m[2]",
        "F[1]",
        "u[2]",
        "p_d[1]",
        "tau_d[2]",
        "e_tau[1]",
        "V",
        "saturated",
    ] {
        assert!(
            first.split(',').any(|c| c == name),
            "{name} missing from {first}"
        );
    }
    // Shortest round-trip text: the CSV holds every value exactly.
    let back = read_csv(&path).unwrap();
    assert_eq!(back, out.records);
}

fn tempdir() -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "flexjoint-runner-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_sweep_runs_every_point_and_maps_stability() {
    let dir = tempdir();
    let file = dir.join("sweep.toml");
    std::fs::write(
        &file,
        format!(
            "base = \"{}\"\ncouplings = [\"direct\", \"delayed\"]\n[set]\nduration = 1.0\nbackend = \"reference\"\n\
             [grid]\n\"gains.K_theta[2]\" = [2.0, 4.5]\n\"controller.I_M[2]\" = [0.003]\n",
            repo().join("scenarios/paper.toml").display()
        ),
    )
    .unwrap();
    let sweep = Sweep::from_file(&file).unwrap();
    assert_eq!(sweep.points.len(), 4);
    assert_eq!(sweep.points[0].spec.controller.gains.k_theta, [4.5, 2.0]);
    let rows = sweep::run(
        &sweep,
        Path::new("unused"),
        &dir.join("out"),
        &sweep::Keep::default(),
    )
    .unwrap();
    let stable = |k: f64, c: &str| {
        rows.iter()
            .find(|r| r.point.values[0] == k && r.point.coupling == c)
            .unwrap()
            .stable
    };
    // docs/control-law.md (24), "Sampled-data caution": K_θ2 = 4.5 fails
    // only behind the one-step delay.
    assert!(stable(2.0, "direct") && stable(2.0, "delayed") && stable(4.5, "direct"));
    assert!(!stable(4.5, "delayed"));
    let csv = std::fs::read_to_string(dir.join("out/summary.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(csv.lines().next().unwrap().contains("gains.K_theta[2]"));
    assert!(dir.join("out/map.png").exists());
    // The shipped sweep parses.
    let shipped = Sweep::from_file(&repo().join("scenarios/sweeps/stability_map.toml")).unwrap();
    assert_eq!(shipped.points.len(), 8 * 5 * 2);
    let p = &shipped.points[3];
    assert_eq!(p.spec.plant.arm.i_m[1], p.spec.controller.arm.i_m[1]);
}

/// A sweep through the FMUs as a user runs it: the controller FMU's warning of the unstable
/// runs is one line for its kind after the progress bar, naming the runs, not one line a run;
/// each row of summary.csv says what its run was warned of; `--save-runs` writes each run's
/// results.csv, and without it no run's file is written.
#[test]
fn a_sweep_prints_one_line_per_kind_of_warning() {
    let dir = tempdir().join("warned");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("warned.toml");
    std::fs::write(
        &file,
        format!(
            "base = \"{}\"\ncouplings = [\"direct\"]\n[set]\nduration = 0.2\n\
             [grid]\n\"gains.K_theta[2]\" = [2.0, 7.0, 2.5, 8.0]\n",
            repo().join("scenarios/paper.toml").display()
        ),
    )
    .unwrap();
    let sweep = |extra: &[&str], out: &str| {
        let done = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
            .env_remove("RUST_LOG")
            .arg("--fmu-dir")
            .arg(fmus())
            .arg("sweep")
            .arg(&file)
            .arg("--out")
            .arg(dir.join(out))
            .args(extra)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&done.stderr).into_owned();
        assert!(done.status.success(), "{err}");
        err
    };
    let err = sweep(&[], "plain");
    let lines: Vec<&str> = err.lines().filter(|l| l.contains("FMU")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].starts_with(
            "  warning: controller FMU: the sampled motor loop of joint 2 is unstable: \
             in 2 of 4 runs (run 1, 3); first, run 1: t = 0, step h = 0.001 s: the sampled"
        ),
        "{err}"
    );
    let csv = std::fs::read_to_string(dir.join("plain/summary.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    assert_eq!(header.last(), Some(&"warnings"));
    let warned: Vec<bool> = csv
        .lines()
        .skip(1)
        .map(|l| l.ends_with("controller FMU: the sampled motor loop of joint 2 is unstable ×1"))
        .collect();
    assert_eq!(warned, [false, true, false, true], "{csv}");
    assert!(!dir.join("plain/runs").exists());
    sweep(&["--save-runs"], "kept");
    for k in 0..4 {
        let records = read_csv(&dir.join(format!("kept/runs/{k}/results.csv"))).unwrap();
        assert_eq!(records.len(), 200, "run {k}");
    }
}

#[test]
fn bad_sweep_files_are_refused_with_the_field() {
    let dir = tempdir();
    let write = |text: &str| {
        let f = dir.join("bad_sweep.toml");
        std::fs::write(&f, text).unwrap();
        Sweep::from_file(&f).map(|_| ()).unwrap_err().to_string()
    };
    assert!(write("[grid]\n\"gains.K_thta[2]\" = [1.0]\n").contains("K_thta"));
    assert!(write("[grid]\n\"gains.K_theta[3]\" = [1.0]\n").contains("index"));
    assert!(write("couplings = [\"direct\"]\n").contains("[grid]"));
    assert!(write("grid = 3\n").contains("grid"));
}

#[test]
fn runs_write_results_and_figures() {
    let spec = RunSpec {
        backend: Backend::Reference,
        duration: 0.5,
        ..RunSpec::default()
    };
    let dir = tempdir().join("report");
    let out = runner::run_and_report(&spec, Path::new("unused"), &dir).unwrap();
    assert!(out.error.is_none());
    for f in [
        "results.csv",
        "summary.txt",
        "fig2_workspace_path.png",
        "fig3_force.png",
        "fig4_xy_time.png",
        "fig5_joint_angles.png",
        "fig6_spring_deflection.png",
        "fig7_control_inputs.png",
        "lyapunov_V.png",
    ] {
        let meta = std::fs::metadata(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(meta.len() > 500, "{f} is only {} bytes", meta.len());
    }
    let summary = std::fs::read_to_string(dir.join("summary.txt")).unwrap();
    assert!(summary.contains("tracking error while free"));
    assert!(
        summary.contains("stability radius of the sampled motor loops: "),
        "the loop's margin is in the summary: {summary}"
    );
}

/// A sweep worker loads the FMUs once and renews them for each run: a run that fails between
/// two good ones changes neither, to the bit, against each run on FMUs loaded for it alone
/// (issue 28). The failing run is a push of 1e9 N, whose second step the plant FMU refuses.
#[test]
fn a_worker_loads_once_and_a_failed_run_leaves_the_next_unchanged() {
    let good = |k: f64| {
        let mut s = RunSpec {
            duration: 0.3,
            ..RunSpec::default()
        };
        s.controller.gains.k_theta[1] = k;
        s
    };
    let bad = Scenario::parse(
        "name = \"absurd\"\nduration = 0.1\n\n[[push]]\nstart = 0.0\nend = 0.1\nforce = [1e9, 0.0]\n",
        "absurd",
        None,
    )
    .unwrap();
    let mut worker = runner::Worker::new(fmus());
    let first = worker.simulate(&good(2.0));
    let failed = worker.simulate(&bad);
    let second = worker.simulate(&good(6.0));
    let failed_again = worker.simulate(&bad);
    let third = worker.simulate(&good(2.0));
    assert_eq!(worker.loads(), 1, "the FMUs were loaded once");
    assert!(failed.error.is_some() && failed_again.error.is_some());
    assert_eq!(failed.records, failed_again.records);
    let bits = |o: &runner::RunOutput| -> Vec<[u64; 27]> {
        o.records
            .iter()
            .map(|r| r.row().map(f64::to_bits))
            .collect()
    };
    for (run, k) in [(&first, 2.0), (&second, 6.0), (&third, 2.0)] {
        assert!(run.error.is_none(), "{:?}", run.error);
        let alone = simulate(&good(k), fmus());
        assert_eq!(bits(run), bits(&alone), "K_theta[2] = {k}");
        assert_eq!(run.summary, alone.summary);
    }
    // The rows of a sweep's points: the same through one worker as each alone, warnings too
    // (K_theta[2] = 6 with the paper's others is unstable at 1 ms: the controller warns).
    let points: Vec<sweep::Point> = [good(2.0), bad.clone(), good(6.0)]
        .into_iter()
        .map(|spec| sweep::Point {
            values: vec![],
            coupling: "direct".into(),
            spec,
            scenario: String::new(),
        })
        .collect();
    let mut worker = runner::Worker::new(fmus());
    for p in &points {
        let shared = sweep::run_point_with(p, &mut worker, None);
        let alone = sweep::run_point(p, fmus());
        assert_eq!(format!("{shared:?}"), format!("{alone:?}"));
    }
    let unstable = sweep::run_point_with(&points[2], &mut worker, None);
    assert_eq!(unstable.warnings.len(), 1, "{:?}", unstable.warnings);
    assert_eq!(
        unstable.warnings[0].kind,
        "controller FMU: the sampled motor loop of joint 2 is unstable"
    );
    assert_eq!(worker.loads(), 1);
    // FMUs packaged anew since they were loaded (a newer file) are loaded anew, once.
    std::fs::File::options()
        .write(true)
        .open(fmus().join("FlexibleJointArm.fmu"))
        .unwrap()
        .set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(1))
        .unwrap();
    let renewed = sweep::run_point_with(&points[0], &mut worker, None);
    sweep::run_point_with(&points[0], &mut worker, None);
    assert_eq!(worker.loads(), 2);
    assert_eq!(
        format!("{renewed:?}"),
        format!("{:?}", sweep::run_point(&points[0], fmus()))
    );
}

/// A run an FMU stops says so, and the FMU's own line that says why is printed before it (the
/// error points to it). A push of 1e9 N throws the plant far outside the model's range in one
/// step; the plant then refuses the next, whose state would not stay finite (Discard).
#[test]
fn a_run_an_fmu_stops_shows_the_fmus_log_line() {
    let dir = tempdir().join("stopped");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("absurd.toml");
    std::fs::write(
        &file,
        "name = \"absurd\"\nduration = 0.1\n\n[[push]]\nstart = 0.0\nend = 0.1\nforce = [1e9, 0.0]\n",
    )
    .unwrap();
    // The run with RUST_LOG as given (None: unset, the default).
    let run = |rust_log: Option<&str>| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"));
        cmd.env_remove("RUST_LOG");
        if let Some(level) = rust_log {
            cmd.env("RUST_LOG", level);
        }
        cmd.arg("--fmu-dir")
            .arg(fmus())
            .arg("run")
            .arg(&file)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap()
    };
    let out = run(None);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    // The plant refuses the step that would leave its state no longer finite, and says so.
    let line = stderr
        .find("plant FMU, warn: fmi2DoStep: the step from t = 0.001 s was not taken")
        .unwrap_or_else(|| panic!("no line of the plant FMU in:\n{stderr}"));
    assert!(
        stderr[line..].contains("the inputs are beyond what the model can integrate"),
        "{stderr}"
    );
    let stopped = stderr
        .find("error: the run stopped early: FlexibleJointArm: fmi2DoStep failed at t = 0.0010 s: Discard")
        .unwrap_or_else(|| panic!("{stderr}"));
    assert!(
        line < stopped,
        "the FMU's line comes before the error:\n{stderr}"
    );
    // The stopped run is still drawn: its animation shows how it went.
    assert!(dir.join("out").join(runner::animate::FILE_NAME).exists());
    // RUST_LOG=off is the way to silence them.
    let quiet = run(Some("off"));
    let quiet_err = String::from_utf8_lossy(&quiet.stderr);
    assert!(!quiet.status.success());
    assert!(!quiet_err.contains("FMU, "), "{quiet_err}");
}

/// The main job as a newcomer runs it (`cargo run --release`, here the built binary in a fresh
/// folder): it packages the FMUs, co-simulates them, and its CSV agrees with the same scenario
/// on the exact reference loop.
#[test]
fn the_main_job_through_the_fmus_agrees_with_the_reference_loop() {
    let dir = tempdir().join("main-job");
    std::fs::create_dir_all(&dir).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .current_dir(&dir)
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("controller and plant FMUs"), "{stdout}");
    // The paper's gains at 1 ms with direct feedthrough are stable with margin in both motor
    // loops (docs/control-law.md (38)): the summary gives the radii, and the controller FMU has
    // no caution to log.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stdout.contains("stability radius of the sampled motor loops: 0.93"),
        "{stdout}"
    );
    assert!(!stderr.contains("sampled motor loop"), "{stderr}");
    for f in [
        "ImpedanceController.fmu",
        "FlexibleJointArm.fmu",
        "FlexibleJointImpedance.ssp",
    ] {
        assert!(dir.join("fmu").join(f).exists(), "{f} not packaged");
    }
    let fmu = read_csv(&dir.join("out/paper/results.csv")).unwrap();
    let spec = RunSpec {
        backend: Backend::Reference,
        ..RunSpec::default()
    };
    let reference = simulate(&spec, Path::new("unused"));
    assert_eq!(fmu.len(), 5000);
    assert_eq!(fmu.len(), reference.records.len());
    let mut dp: f64 = 0.0;
    let mut du: f64 = 0.0;
    for (a, b) in fmu.iter().zip(&reference.records) {
        assert!((a.t - b.t).abs() < 1e-9);
        dp = dp.max((a.p[0] - b.p[0]).hypot(a.p[1] - b.p[1]));
        du = du.max((a.u[0] - b.u[0]).abs().max((a.u[1] - b.u[1]).abs()));
        let same_plan = (a.p_d[0] - b.p_d[0]).abs().max((a.p_d[1] - b.p_d[1]).abs());
        assert!(same_plan < 1e-9, "the planned path differs at t = {}", a.t);
    }
    // The Rapier plant's stated accuracy is 1e-8 rad on the links open loop (tests/plant.rs);
    // closed loop, the tip of the two runs stays within 10 nm, the torques within 1e-6 N.m
    // (measured 6e-10 m and 6e-9 N.m).
    eprintln!("main job: max |p_fmu - p_ref| = {dp:.3e} m, max |u_fmu - u_ref| = {du:.3e} N.m");
    assert!(dp < 1e-8, "max |p_fmu - p_ref| = {dp:e} m");
    assert!(du < 1e-6, "max |u_fmu - u_ref| = {du:e} N.m");
    let summary = flexjoint::runner::results::Summary::of(&spec, &fmu);
    let free = summary.free_error.expect("free for a second");
    assert!(free < 1e-3, "free tracking {free:e}");
    for (c, r) in summary.compliance.iter().zip(&reference.summary.compliance) {
        assert!((c.ratio - r.ratio).abs() < 0.01, "{c:?} vs {r:?}");
    }
    for f in [
        "fig2_workspace_path.png",
        "fig7_control_inputs.png",
        "summary.txt",
    ] {
        assert!(dir.join("out/paper").join(f).exists(), "{f}");
    }
    // The animation, written after the summary: real time at 25 fps, so 5 s in 125 frames of
    // 40 ms, small enough for the README (under 2 MB).
    let gif_path = dir.join("out/paper").join(runner::animate::FILE_NAME);
    let bytes = std::fs::metadata(&gif_path)
        .unwrap_or_else(|e| panic!("{}: {e}", gif_path.display()))
        .len();
    assert!(bytes < 2_000_000, "arm.gif is {bytes} bytes");
    let mut decoder = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(&gif_path).unwrap())
        .unwrap();
    assert_eq!(
        (u32::from(decoder.width()), u32::from(decoder.height())),
        runner::animate::SIZE
    );
    let mut frames = 0;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!(frame.delay, 4, "frame {frames}");
        frames += 1;
    }
    assert_eq!(frames, 125);
    let line = stdout
        .lines()
        .find(|l| l.contains("animation:"))
        .unwrap_or_else(|| panic!("no animation line in:\n{stdout}"));
    assert!(line.contains("out/paper/arm.gif, 125 frames"), "{line}");
    let total = stdout
        .find("total wall time")
        .expect("the total is printed");
    assert!(stdout.find("animation:").unwrap() < total, "{stdout}");
}

/// Issue 14's bar: with the paper robot's encoders and force sensor, and the controller
/// estimating velocities and force rate, the paper's experiment through the FMUs tracks within
/// 1.5 mm while free, settles both pushes within 5 % of K_d⁻¹F, and shows no limit cycle: it never
/// reaches its torque limit, and held at rest at the path's end the tip stays within the
/// quantization's reach without the torque growing.
#[test]
fn the_realistic_experiment_through_the_fmus_meets_its_bar() {
    let spec = Scenario::from_file(&repo().join("scenarios/realistic.toml")).unwrap();
    assert_eq!(spec.backend, Backend::Fmu);
    assert!(!spec.sensor.is_ideal() && spec.estimator.velocities && spec.estimator.force_rate);
    let out = simulate(&spec, fmus());
    assert!(out.error.is_none(), "{:?}", out.error);
    let s = &out.summary;
    let free = s.free_error.expect("free for a second");
    eprintln!(
        "realistic: free {:.3} mm, compliance {:?}, ripple {:?} N.m, joint 2 beyond its drive {:.3} s",
        1e3 * free,
        s.compliance.iter().map(|c| c.ratio).collect::<Vec<_>>(),
        s.ripple,
        s.saturated_joint[1]
    );
    assert!(free < 1.5e-3, "free tracking {free:e} m");
    assert_eq!(s.compliance.len(), 2);
    for c in &s.compliance {
        assert!((c.ratio - 1.0).abs() < 0.05, "{c:?}");
    }
    assert_eq!(s.saturated_time, 0.0);
    // The noise costs torque ripple, two orders above the ideal run's, and bounded.
    assert!(
        s.ripple.iter().all(|&r| r > 0.02 && r < 0.3),
        "{:?}",
        s.ripple
    );
    // At rest at P_f after t_f: no push, 2 s past t_f.
    let rest = RunSpec {
        duration: 7.0,
        push: flexjoint::closed_loop::Push::none(),
        ..spec.clone()
    };
    let out = simulate(&rest, fmus());
    assert!(out.error.is_none(), "{:?}", out.error);
    let tail: Vec<&Record> = out.records.iter().filter(|r| r.t >= 6.0).collect();
    let worst = |a: f64, b: f64| {
        tail.iter()
            .filter(|r| r.t >= a && r.t < b)
            .map(|r| r.dp()[0].hypot(r.dp()[1]))
            .fold(0.0, f64::max)
    };
    let peak_u = |a: f64, b: f64| {
        tail.iter()
            .filter(|r| r.t >= a && r.t < b)
            .map(|r| r.u[0].abs().max(r.u[1].abs()))
            .fold(0.0, f64::max)
    };
    let (e1, e2) = (worst(6.0, 6.5), worst(6.5, 7.0));
    let (u1, u2) = (peak_u(6.0, 6.5), peak_u(6.5, 7.0));
    eprintln!("realistic at rest: max |dP| {e1:.2e}, {e2:.2e} m; max |u| {u1:.3}, {u2:.3} N.m");
    // One link count is 2 pi / 4096 = 1.5 mrad, about 0.5 mm at the tip.
    assert!(e1 < 1.5e-3 && e2 < 1.5e-3, "{e1:e}, {e2:e}");
    assert!(
        u2 < 1.5 * u1 + 0.05 && u2 < 1.0,
        "the torque grows at rest: {u1} -> {u2}"
    );
}

/// The paper scenario keeps the paper's numbers (u_max 25 N.m) and reports the time joint 2
/// spends beyond its drive's 0.82 N.m under the 3 N push; with the drives' limits as u_max (the
/// controller FMU's default) the same span is clipped.
#[test]
fn the_paper_scenario_reports_joint_2_beyond_its_drive() {
    let mut spec = Scenario::from_file(&repo().join("scenarios/paper.toml")).unwrap();
    spec.backend = Backend::Reference;
    let out = simulate(&spec, Path::new("unused"));
    let s = &out.summary;
    assert_eq!(s.saturated_time, 0.0);
    assert_eq!(s.saturated_joint[0], 0.0);
    assert!(!s.clipped_at_drive[1]);
    let spans = &s.saturated_spans[1];
    eprintln!(
        "paper: joint 2 beyond its drive {:.3} s: {spans:?}",
        s.saturated_joint[1]
    );
    assert!(
        s.saturated_joint[1] > 0.2 && s.saturated_joint[1] < 0.5,
        "{}",
        s.saturated_joint[1]
    );
    // Under the 3 N push (1 to 2.5 s), and nowhere else.
    assert!(
        spans.iter().all(|sp| sp.start > 1.0 && sp.end < 2.5),
        "{spans:?}"
    );
    let mut text = Vec::new();
    s.print(&mut text).unwrap();
    assert!(String::from_utf8(text)
        .unwrap()
        .contains("joint 2 beyond its drive"));
    spec.controller.u_max = flexjoint::control::DRIVE_LIMITS;
    let clipped = simulate(&spec, Path::new("unused")).summary;
    assert!(clipped.clipped_at_drive[1] && clipped.saturated_time > 0.2);
    assert!(clipped.saturated_spans[1]
        .iter()
        .any(|sp| sp.start > 1.0 && sp.start < 1.5));
}
