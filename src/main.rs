//! The flexjoint command line: the main job (the paper's experiment), FMU packaging, scenarios,
//! sweeps and the robot driver.

use clap::{Parser, Subcommand};
use flexjoint::closed_loop::{self, LoopConfig, Push, PushSegment};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Backstepping impedance control of a flexible-joint arm (Jiang & Irie 2020)"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => paper(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The paper's experiment on the exact reference loop, with a push in x then one in y.
fn paper() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = LoopConfig {
        push: Push {
            segments: vec![
                PushSegment {
                    start: 1.0,
                    end: 2.5,
                    force: [3.0, 0.0],
                    ramp: 0.2,
                },
                PushSegment {
                    start: 3.0,
                    end: 4.0,
                    force: [0.0, -2.0],
                    ramp: 0.2,
                },
            ],
        },
        ..LoopConfig::default()
    };
    let t0 = std::time::Instant::now();
    let samples = closed_loop::run(&cfg)?;
    let wall = t0.elapsed().as_secs_f64();
    println!(
        "paper experiment (reference loop, 1 ms, 5 s): {} samples",
        samples.len()
    );
    println!(
        "  tracking error while free (0-1 s): {:.3} mm",
        1e3 * closed_loop::max_tracking_error(&samples, 0.0, 1.0)
    );
    println!(
        "  wall time {:.3} s, real-time factor {:.0}",
        wall,
        cfg.duration / wall
    );
    Ok(())
}
