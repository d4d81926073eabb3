//! The flexjoint command line: the main job (the paper's experiment), FMU packaging, scenarios,
//! sweeps, the robot driver and its key.

use clap::{Parser, Subcommand};
use flexjoint::runner::{self, scenario::RunSpec, scenario::Scenario, sweep::Sweep};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Backstepping impedance control of a flexible-joint arm (Jiang & Irie 2020), as FMUs",
    long_about = "Without a subcommand: the paper's experiment (section V), the controller FMU and \
                  the plant FMU co-simulated at 1 ms for 5 s with a push on the end effector; \
                  writes out/paper/results.csv, the figures, summary.txt and arm.gif."
)]
struct Cli {
    /// Where the FMUs are (and are written when missing or stale).
    #[arg(long, global = true, default_value = "fmu")]
    fmu_dir: PathBuf,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Package every FMU into fmu/<modelIdentifier>.fmu, and the SSP system that wires the
    /// controller to the plant (fmu/FlexibleJointImpedance.ssp).
    Fmu,
    /// Run a scenario file (TOML; see scenarios/ and docs/scenarios.md).
    Run {
        scenario: PathBuf,
        /// Output folder; default out/<scenario name>.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Run against a robot: the driver (`flexjoint driver`) at HOST:PORT serves the plant
        /// through the FlexibleJointArmHIL FMU (docs/hil.md, "A scenario against the robot").
        #[arg(long, value_name = "HOST:PORT", requires = "key_file")]
        hil: Option<String>,
        /// The driver's pre-shared key file, with --hil.
        #[arg(long, value_name = "PATH", requires = "hil")]
        key_file: Option<PathBuf>,
        /// With --hil: agree on at least this command delay (driver periods), whatever the
        /// link's round trip asks for: a repeatable loop delay, the same on every link.
        #[arg(long, value_name = "PERIODS", requires = "hil", default_value_t = 0)]
        min_delay: u16,
        #[command(flatten)]
        animation: runner::animate::AnimationArgs,
    },
    /// Run a sweep file: a grid or random samples of scenario fields, on all cores.
    Sweep {
        sweep: PathBuf,
        /// Output folder; default out/sweep-<name>.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also write each run's results.csv, into runs/<run>/ of the output folder (the
        /// summary alone is kept otherwise).
        #[arg(long)]
        save_runs: bool,
    },
    /// Run the robot-side driver of an HIL session (`--sim`: the simulated robot).
    // Boxed: with the simulated robot's sensor options it is many times the other variants.
    Driver(Box<flexjoint::hil::DriverArgs>),
    /// Write a new pre-shared key for the HIL link to PATH (mode 0600; never replaces a file).
    Keygen { path: PathBuf },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_log();
    let result = match cli.command {
        None => main_job(&cli.fmu_dir),
        Some(Command::Fmu) => package(&cli.fmu_dir),
        Some(Command::Run {
            scenario,
            out,
            hil,
            key_file,
            min_delay,
            animation,
        }) => match (hil, key_file) {
            (Some(addr), Some(key)) => run_file_hil(
                &cli.fmu_dir,
                &scenario,
                out,
                &addr,
                &key,
                min_delay,
                animation.options(),
            ),
            _ => run_file(&cli.fmu_dir, &scenario, out, animation.options()),
        },
        Some(Command::Sweep {
            sweep,
            out,
            save_runs,
        }) => sweep_file(&cli.fmu_dir, &sweep, out, save_runs),
        Some(Command::Driver(args)) => flexjoint::hil::run_driver_cli(*args),
        Some(Command::Keygen { path }) => flexjoint::hil::run_keygen(&path),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The FMUs' log lines reach this process through the importer, which forwards them to `log`
/// with the instance's name as the target; without a logger they would be lost, and an error
/// that says "see the FMU's log above" would have nothing above it. RUST_LOG sets the level
/// (default: warnings and errors, `RUST_LOG=info` adds every line an FMU logs, `RUST_LOG=off`
/// none).
fn init_log() {
    use std::io::Write;
    let logger =
        env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn"))
            .format(|out, r| {
                let level = r.level().as_str().to_lowercase();
                if r.module_path() == Some("logger") {
                    writeln!(out, "  {} FMU, {level}: {}", r.target(), r.args())
                } else {
                    writeln!(out, "  {level}: {}", r.args())
                }
            })
            .build();
    // A sweep's runs take their FMUs' warnings into their rows (runner::logs).
    log::set_max_level(logger.filter());
    log::set_boxed_logger(Box::new(runner::logs::Capturing(logger)))
        .expect("the logger is set once, first thing");
}

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// The paper's experiment through the FMUs, with the default push.
fn main_job(fmu_dir: &std::path::Path) -> Result<()> {
    let start = std::time::Instant::now();
    runner::ensure_fmus(fmu_dir)?;
    let spec = RunSpec::default();
    let dir = PathBuf::from("out").join(&spec.name);
    runner::run_report_and_animate(
        &spec,
        &dir,
        || runner::simulate(&spec, fmu_dir),
        Some(&Default::default()),
    )?;
    println!(
        "  total wall time:             {:.3} s",
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn package(dir: &std::path::Path) -> Result<()> {
    for path in flexjoint::fmi::package::write_all(flexjoint::fmus::MODELS, dir)? {
        println!("wrote {}", path.display());
    }
    println!("wrote {}", runner::ssp::write(dir)?.display());
    Ok(())
}

fn run_file(
    fmu_dir: &std::path::Path,
    file: &std::path::Path,
    out: Option<PathBuf>,
    animation: Option<runner::animate::Options>,
) -> Result<()> {
    // A bad animation option is refused before the run, not after it.
    animation.as_ref().map(|a| a.validate()).transpose()?;
    let spec = Scenario::from_file(file)?;
    if spec.backend == runner::scenario::Backend::Fmu {
        runner::ensure_fmus(fmu_dir)?;
    }
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(&spec.name));
    // A run that stopped early is animated too: it shows how.
    let (result, _) = runner::run_report_and_animate(
        &spec,
        &out,
        || runner::simulate(&spec, fmu_dir),
        animation.as_ref(),
    )?;
    match result.error {
        Some(e) => Err(format!("the run stopped early: {e}").into()),
        None => Ok(()),
    }
}

/// `run FILE --hil HOST:PORT --key-file KEY`: the scenario against the driver's robot.
fn run_file_hil(
    fmu_dir: &std::path::Path,
    file: &std::path::Path,
    out: Option<PathBuf>,
    addr: &str,
    key: &std::path::Path,
    min_delay: u16,
    animation: Option<runner::animate::Options>,
) -> Result<()> {
    animation.as_ref().map(|a| a.validate()).transpose()?;
    let spec = Scenario::from_file(file)?;
    let mut target = runner::hil::HilTarget::parse(addr, key)?;
    target.min_delay = min_delay;
    runner::ensure_fmus(fmu_dir)?;
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-hil", spec.name)));
    // The co-simulation is the driver's real-time client: a step it takes late is a period the
    // driver holds the torque over, and 50 ms of them its watchdog's fault. SCHED_FIFO where the
    // host grants it (below the driver's loop), normal priority otherwise.
    if !flexjoint::hil::os::try_realtime(40) {
        println!("  note: SCHED_FIFO refused: the run's steps are at normal priority");
    }
    let result =
        runner::run_and_report_with(&spec, &out, || runner::hil::run(&spec, fmu_dir, &target))?;
    // What the robot did, drawn from what the FMU recorded, as for a simulated run.
    if let Some(opts) = &animation {
        runner::animate_run(&spec, &result, &out, opts)?;
    }
    match result.error {
        Some(e) => Err(format!("the run stopped early: {e}").into()),
        None => Ok(()),
    }
}

fn sweep_file(
    fmu_dir: &std::path::Path,
    file: &std::path::Path,
    out: Option<PathBuf>,
    save_runs: bool,
) -> Result<()> {
    let sweep = Sweep::from_file(file)?;
    if sweep
        .points
        .iter()
        .any(|p| p.spec.backend == runner::scenario::Backend::Fmu)
    {
        runner::ensure_fmus(fmu_dir)?;
    }
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("sweep-{}", sweep.name)));
    let keep = runner::sweep::Keep {
        runs: save_runs.then(|| out.clone()),
    };
    runner::sweep::run(&sweep, fmu_dir, &out, &keep)?;
    Ok(())
}
