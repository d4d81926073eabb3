//! A run's time series (every signal named as in the FMUs), its CSV, and the summary the main job
//! prints.

use super::scenario::RunSpec;
use crate::closed_loop::Sample;
use std::io::Write;

/// One communication point: the plant's outputs, the controller's outputs, the push.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Record {
    pub t: f64,
    pub theta: [f64; 2],
    pub dtheta: [f64; 2],
    pub theta_m: [f64; 2],
    pub dtheta_m: [f64; 2],
    /// Sensor force (contact plus push), on the robot.
    pub f: [f64; 2],
    pub p: [f64; 2],
    pub f_ext: [f64; 2],
    pub u: [f64; 2],
    pub p_d: [f64; 2],
    pub tau_d: [f64; 2],
    pub e_tau: [f64; 2],
    pub v: f64,
    pub saturated: bool,
}

impl Record {
    /// From a sample of the pure-Rust reference loop.
    pub fn from_sample(s: &Sample) -> Self {
        Record {
            t: s.t,
            theta: s.inputs.theta,
            dtheta: s.inputs.dtheta,
            theta_m: s.inputs.theta_m,
            dtheta_m: s.inputs.dtheta_m,
            f: s.inputs.f,
            p: s.outputs.p,
            f_ext: s.f_ext,
            u: s.outputs.u,
            p_d: s.outputs.p_d,
            tau_d: s.outputs.tau_d,
            e_tau: s.outputs.e_tau,
            v: s.outputs.v,
            saturated: s.outputs.saturated,
        }
    }

    pub fn dp(&self) -> [f64; 2] {
        [self.p[0] - self.p_d[0], self.p[1] - self.p_d[1]]
    }

    /// Spring deflection θ_M − θ.
    pub fn deflection(&self) -> [f64; 2] {
        [
            self.theta_m[0] - self.theta[0],
            self.theta_m[1] - self.theta[1],
        ]
    }

    pub const COLUMNS: [&'static str; 27] = [
        "time",
        "theta[1]",
        "theta[2]",
        "dtheta[1]",
        "dtheta[2]",
        "theta_m[1]",
        "theta_m[2]",
        "dtheta_m[1]",
        "dtheta_m[2]",
        "F[1]",
        "F[2]",
        "p[1]",
        "p[2]",
        "F_ext[1]",
        "F_ext[2]",
        "u[1]",
        "u[2]",
        "p_d[1]",
        "p_d[2]",
        "tau_d[1]",
        "tau_d[2]",
        "e_tau[1]",
        "e_tau[2]",
        "V",
        "saturated",
        "dP[1]",
        "dP[2]",
    ];

    /// The values of [`Record::COLUMNS`], in order (`saturated` as 0 or 1).
    pub fn row(&self) -> [f64; 27] {
        let dp = self.dp();
        [
            self.t,
            self.theta[0],
            self.theta[1],
            self.dtheta[0],
            self.dtheta[1],
            self.theta_m[0],
            self.theta_m[1],
            self.dtheta_m[0],
            self.dtheta_m[1],
            self.f[0],
            self.f[1],
            self.p[0],
            self.p[1],
            self.f_ext[0],
            self.f_ext[1],
            self.u[0],
            self.u[1],
            self.p_d[0],
            self.p_d[1],
            self.tau_d[0],
            self.tau_d[1],
            self.e_tau[0],
            self.e_tau[1],
            self.v,
            f64::from(u8::from(self.saturated)),
            dp[0],
            dp[1],
        ]
    }

    /// The inverse of [`Record::row`] (`dP` is derived from `p` and `p_d`, not read).
    pub fn from_row(v: &[f64; 27]) -> Self {
        Record {
            t: v[0],
            theta: [v[1], v[2]],
            dtheta: [v[3], v[4]],
            theta_m: [v[5], v[6]],
            dtheta_m: [v[7], v[8]],
            f: [v[9], v[10]],
            p: [v[11], v[12]],
            f_ext: [v[13], v[14]],
            u: [v[15], v[16]],
            p_d: [v[17], v[18]],
            tau_d: [v[19], v[20]],
            e_tau: [v[21], v[22]],
            v: v[23],
            saturated: v[24] != 0.0,
        }
    }
}

/// Writes the records as CSV with the FMU variable names as header.
pub fn write_csv(path: &std::path::Path, records: &[Record]) -> std::io::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(Record::COLUMNS)?;
    let mut buf = Vec::with_capacity(27);
    for r in records {
        buf.clear();
        // The shortest text that reads back to the same f64: exact, and cheaper than fixed digits.
        buf.extend(r.row().iter().map(|v| v.to_string()));
        w.write_record(&buf)?;
    }
    w.flush()
}

/// Reads a CSV written by [`write_csv`] (for tests and comparisons).
pub fn read_csv(path: &std::path::Path) -> Result<Vec<Record>, Box<dyn std::error::Error>> {
    let mut r = csv::Reader::from_path(path)?;
    let header: Vec<String> = r.headers()?.iter().map(str::to_string).collect();
    if header != Record::COLUMNS {
        return Err(format!("{}: unexpected columns {header:?}", path.display()).into());
    }
    let mut out = Vec::new();
    for row in r.records() {
        let row = row?;
        let v: Vec<f64> = row.iter().map(str::parse).collect::<Result<_, _>>()?;
        let v: &[f64; 27] = v[..]
            .try_into()
            .map_err(|_| format!("{}: a row of {} values", path.display(), v.len()))?;
        out.push(Record::from_row(v));
    }
    Ok(out)
}

/// The compliance of one push: ΔP at the end of its plateau against K_d⁻¹ F.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compliance {
    pub t: f64,
    pub force: [f64; 2],
    pub dp: [f64; 2],
    pub expected: [f64; 2],
    /// |ΔP| / |K_d⁻¹ F|.
    pub ratio: f64,
}

/// What the main job prints.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Largest |ΔP| while no force acted for at least [`Summary::SETTLE`] s (m).
    pub free_error: f64,
    pub compliance: Vec<Compliance>,
    pub peak_u: [f64; 2],
    /// Time with a torque limit active (s).
    pub saturated_time: f64,
    pub peak_deflection: [f64; 2],
    pub steps: usize,
    /// False when the run ended early (an FMU or the law refused).
    pub diverged: bool,
}

impl Summary {
    /// After a force ends, the return transient is not counted as tracking error.
    pub const SETTLE: f64 = 1.0;

    pub fn of(spec: &RunSpec, records: &[Record]) -> Self {
        let mut last_force = f64::NEG_INFINITY;
        let mut free_error: f64 = 0.0;
        let mut peak_u = [0.0f64; 2];
        let mut peak_deflection = [0.0f64; 2];
        let mut saturated = 0usize;
        for r in records {
            if r.f[0].hypot(r.f[1]) > 1e-9 {
                last_force = r.t;
            } else if r.t - last_force >= Self::SETTLE {
                free_error = free_error.max(r.dp()[0].hypot(r.dp()[1]));
            }
            for i in 0..2 {
                peak_u[i] = peak_u[i].max(r.u[i].abs());
                peak_deflection[i] = peak_deflection[i].max(r.deflection()[i].abs());
            }
            saturated += usize::from(r.saturated);
        }
        let k_d = spec.controller.gains.k_d;
        let compliance = spec
            .push
            .segments
            .iter()
            .filter_map(|seg| {
                let ramp = seg.ramp.min(0.5 * (seg.end - seg.start));
                let t = seg.end - ramp - spec.step;
                let rec = records.iter().rev().find(|r| r.t <= t)?;
                let expected = [rec.f[0] / k_d[0], rec.f[1] / k_d[1]];
                let e = expected[0].hypot(expected[1]);
                (e > 0.0).then(|| Compliance {
                    t: rec.t,
                    force: rec.f,
                    dp: rec.dp(),
                    expected,
                    ratio: rec.dp()[0].hypot(rec.dp()[1]) / e,
                })
            })
            .collect();
        let expected_steps = (spec.duration / spec.step).round() as usize;
        Summary {
            free_error,
            compliance,
            peak_u,
            saturated_time: saturated as f64 * spec.step,
            peak_deflection,
            steps: records.len(),
            diverged: records.len() < expected_steps,
        }
    }

    pub fn print(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(
            out,
            "  tracking error while free:   {:.3} mm (max |P - P_d| with no force for {} s)",
            1e3 * self.free_error,
            Self::SETTLE
        )?;
        for (k, c) in self.compliance.iter().enumerate() {
            writeln!(
                out,
                "  push {} at t = {:.2} s:       F = ({:+.2}, {:+.2}) N, dP = ({:+.1}, {:+.1}) mm, \
                 K_d^-1 F = ({:+.1}, {:+.1}) mm: {:.1} %",
                k + 1,
                c.t,
                c.force[0],
                c.force[1],
                1e3 * c.dp[0],
                1e3 * c.dp[1],
                1e3 * c.expected[0],
                1e3 * c.expected[1],
                100.0 * c.ratio
            )?;
        }
        writeln!(
            out,
            "  peak torque:                 u1 {:.3} N.m, u2 {:.3} N.m; saturated {:.3} s",
            self.peak_u[0], self.peak_u[1], self.saturated_time
        )?;
        writeln!(
            out,
            "  peak spring deflection:      {:.2} mrad, {:.2} mrad",
            1e3 * self.peak_deflection[0],
            1e3 * self.peak_deflection[1]
        )?;
        if self.diverged {
            writeln!(out, "  the run ended early after {} steps", self.steps)?;
        }
        Ok(())
    }
}
