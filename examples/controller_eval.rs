//! The Rust core's controller outputs for given measurements, for python/tests that compare the
//! ImpedanceController FMU with the core (`cargo run --release --example controller_eval`).
//!
//! stdin: one sample per line, `t` and the twelve inputs in FMU order (`Inputs::named`),
//! whitespace-separated. stdout: per line `u[1] u[2] p[1] p[2] p_d[1] p_d[2] tau_d[1] tau_d[2]
//! e_tau[1] e_tau[2] V saturated`, Reals in Rust's shortest round-trip form, so the comparison
//! sees every bit. The FMU's shipped parameters (`fmus::controller::default_params`: the paper's
//! experiment with K_theta[2] = 2).

use flexjoint::control::{Controller, Inputs};
use std::io::{BufRead, Write};
use std::process::ExitCode;

fn main() -> ExitCode {
    let core = Controller::new(flexjoint::fmus::controller::default_params())
        .expect("the shipped parameters are valid");
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    for (n, line) in std::io::stdin().lock().lines().enumerate() {
        let line = line.expect("stdin");
        if line.trim().is_empty() {
            continue;
        }
        let nums: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse).collect();
        let nums = match nums {
            Ok(v) if v.len() == 13 => v,
            _ => {
                eprintln!("line {}: expected t and 12 numbers, got `{line}`", n + 1);
                return ExitCode::FAILURE;
            }
        };
        let x = Inputs::from_array(std::array::from_fn(|i| nums[i + 1]));
        match core.evaluate(nums[0], &x) {
            Ok(o) => {
                let reals = [
                    o.u[0], o.u[1], o.p[0], o.p[1], o.p_d[0], o.p_d[1], o.tau_d[0], o.tau_d[1],
                    o.e_tau[0], o.e_tau[1], o.v,
                ];
                let text: Vec<String> = reals.iter().map(|r| format!("{r:?}")).collect();
                writeln!(out, "{} {}", text.join(" "), o.saturated as u8).expect("stdout");
            }
            Err(e) => {
                eprintln!("line {}: {e}", n + 1);
                return ExitCode::FAILURE;
            }
        }
    }
    ExitCode::SUCCESS
}
