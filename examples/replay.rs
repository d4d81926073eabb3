//! The replay of the paper loop's torques, for `python/bench/mujoco_compare.py` (and anyone who wants
//! the numbers): the reference loop's held inputs and states, and the Rapier plant's errors and
//! cost against them.
//!
//! ```text
//! cargo run --release --example replay -- torques FILE.csv   # t, u, F_ext, reference state
//! cargo run --release --example replay -- wall-torques FILE.csv   # the same for the wall case, + F
//! cargo run --release --example replay -- rapier 1 5 10      # one CSV row per substeps value
//! cargo run --release --example replay -- default-substeps    # PlantParams::default().substeps
//! ```
//!
//! `torques` writes one row per 1 ms communication point: `t, u1, u2, fext1, fext2` (held over
//! [t, t + 1 ms]) then the reference state at t: `q1, q2, qd1, qd2, thm1, thm2, thmd1, thmd2`.
//! `wall-torques` does the same for the paper loop without its push against the default wall
//! (the wall case of `benches/plant_step.rs`), with the reference's sensor force `f1, f2` at t
//! appended: the data to replay into another build of the plant.
//! `rapier` prints `substeps, max_dtheta, max_deflection, max_ddtheta, us_per_step` (rad, rad,
//! rad/s, µs per 1 ms step, best of three runs) for the same replay; the cost is the mean step
//! over the steps the machine did not interrupt (`flexjoint::closed_loop::replay::undisturbed_mean`).

use flexjoint::closed_loop::replay::{paper_experiment, paper_samples, replay};
use flexjoint::closed_loop::{self, LoopConfig};
use flexjoint::plant::{PlantParams, Wall};
use std::io::Write;

const H: f64 = 1e-3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let command = args.first().map(String::as_str);
    let wall = command == Some("wall-torques");
    let samples = if wall {
        closed_loop::run(&LoopConfig {
            plant: PlantParams {
                wall: Some(Wall::default()),
                ..PlantParams::default()
            },
            ..LoopConfig::default()
        })?
    } else {
        paper_samples()?
    };
    match command {
        Some("torques" | "wall-torques") => {
            let path = args.get(1).ok_or("torques needs an output file")?;
            let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
            let force = if wall { ",f1,f2" } else { "" };
            writeln!(
                out,
                "t,u1,u2,fext1,fext2,q1,q2,qd1,qd2,thm1,thm2,thmd1,thmd2{force}"
            )?;
            for s in &samples {
                let x = &s.inputs;
                let row = [
                    s.t,
                    s.applied[0],
                    s.applied[1],
                    s.f_ext[0],
                    s.f_ext[1],
                    x.theta[0],
                    x.theta[1],
                    x.dtheta[0],
                    x.dtheta[1],
                    x.theta_m[0],
                    x.theta_m[1],
                    x.dtheta_m[0],
                    x.dtheta_m[1],
                ];
                let f = if wall { &x.f[..] } else { &[] };
                // `{:?}` prints the shortest text that reads back to the same f64.
                let text: Vec<String> = row.iter().chain(f).map(|v| format!("{v:?}")).collect();
                writeln!(out, "{}", text.join(","))?;
            }
        }
        Some("rapier") => {
            println!("substeps,max_dtheta,max_deflection,max_ddtheta,us_per_step");
            let params = paper_experiment().plant;
            for n in &args[1..] {
                let substeps: u32 = n.parse()?;
                let mut best = None;
                for _ in 0..3 {
                    let r = replay(PlantParams { substeps, ..params }, &samples, H)?;
                    if best.is_none_or(|b: flexjoint::closed_loop::replay::ReplayReport| {
                        r.undisturbed < b.undisturbed
                    }) {
                        best = Some(r);
                    }
                }
                let r = best.expect("three runs");
                println!(
                    "{},{:e},{:e},{:e},{}",
                    substeps,
                    r.max_theta,
                    r.max_deflection,
                    r.max_dtheta,
                    r.undisturbed * 1e6
                );
            }
        }
        Some("default-substeps") => println!("{}", PlantParams::default().substeps),
        _ => {
            return Err(
                "usage: replay torques FILE.csv | replay wall-torques FILE.csv | replay rapier \
             SUBSTEPS... | replay default-substeps"
                    .into(),
            )
        }
    }
    Ok(())
}
