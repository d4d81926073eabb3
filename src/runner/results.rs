//! A run's time series (every signal named as in the FMUs), its CSV, and the summary the main job
//! prints.

use super::scenario::RunSpec;
use crate::closed_loop::Sample;
use crate::control::DRIVE_LIMITS;
use crate::model::Signals;
use std::io::Write;

/// One communication point: the plant's outputs, the controller's outputs, the push.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Record {
    pub t: f64,
    /// The plant's measured signals; `f` is the sensor force (contact plus push) on the robot.
    /// The force rate is not recorded: `df` is 0.
    pub signals: Signals,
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
            signals: unrecorded_rate(s.inputs),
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
        let s = &self.signals;
        [s.theta_m[0] - s.theta[0], s.theta_m[1] - s.theta[1]]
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
        let measured = &self.signals.to_array()[..10];
        let pairs = [self.p, self.f_ext, self.u, self.p_d, self.tau_d, self.e_tau];
        let tail = [self.v, f64::from(u8::from(self.saturated))];
        let mut values = std::iter::once(self.t)
            .chain(measured.iter().copied())
            .chain(pairs.into_iter().flatten())
            .chain(tail)
            .chain(self.dp());
        let row = std::array::from_fn(|_| values.next().expect("27 values"));
        debug_assert!(values.next().is_none(), "27 columns");
        row
    }

    /// The inverse of [`Record::row`] (`dP` is derived from `p` and `p_d`, not read).
    pub fn from_row(v: &[f64; 27]) -> Self {
        Record {
            t: v[0],
            signals: Signals::from_array(std::array::from_fn(
                |i| if i < 10 { v[1 + i] } else { 0.0 },
            )),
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

/// The signals as a record keeps them: without the force rate, which the CSV has no column for.
pub fn unrecorded_rate(s: Signals) -> Signals {
    Signals { df: [0.0; 2], ..s }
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
    /// Which push of the scenario (1 for the first).
    pub push: usize,
    pub t: f64,
    pub force: [f64; 2],
    pub dp: [f64; 2],
    pub expected: [f64; 2],
    /// |ΔP| / |K_d⁻¹ F|.
    pub ratio: f64,
}

/// A span of time with a joint's torque limit active.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    pub start: f64,
    pub end: f64,
}

/// What the main job prints.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Largest |ΔP| while no force acted for at least [`Summary::SETTLE`] s (m); None when no
    /// sample was free that long.
    pub free_error: Option<f64>,
    pub compliance: Vec<Compliance>,
    pub peak_u: [f64; 2],
    /// Time with a torque limit active on either joint (s).
    pub saturated_time: f64,
    /// Of that, the time while no force acted: a loop chattering between its limits, not a
    /// drive too weak for a push (s).
    pub saturated_free: f64,
    /// Time with each joint's torque at its drive's limit ([`DRIVE_LIMITS`], or u_max where
    /// that is lower): the time that joint saturates on the robot (s), and when: the spans of
    /// consecutive samples. With u_max above the drives (the paper's numbers) the controller
    /// does not clip there; the robot's drive would.
    pub saturated_joint: [f64; 2],
    pub saturated_spans: [Vec<Span>; 2],
    /// The limits those are counted against (N·m).
    pub drive_limit: [f64; 2],
    /// Whether the controller's u_max clips at them (else only the robot's drive would).
    pub clipped_at_drive: [bool; 2],
    /// Torque ripple of each joint: the RMS of u minus its centred moving average over
    /// [`Summary::RIPPLE_WINDOW`] samples (N·m): what sensor noise and quantization add.
    pub ripple: [f64; 2],
    pub peak_deflection: [f64; 2],
    pub steps: usize,
    /// False when the run ended early (an FMU or the law refused).
    pub diverged: bool,
}

impl Summary {
    /// After a force ends, the return transient is not counted as tracking error.
    pub const SETTLE: f64 = 1.0;
    /// Samples of the moving average the ripple is measured against (21 ms at 1 ms).
    pub const RIPPLE_WINDOW: usize = 21;
    /// Samples over which the measured force is averaged for the compliance target when the
    /// sensor is noisy (50 ms at 1 ms); one sample when it is not.
    pub const FORCE_WINDOW: usize = 50;

    pub fn of(spec: &RunSpec, records: &[Record]) -> Self {
        // A force acts when a push is applied or the sensor reads more than its bias and six
        // standard deviations of its noise (a wall's contact).
        let bias = spec.sensor.force_bias;
        let threshold = 1e-9 + 6.0 * spec.sensor.force_noise;
        let sensed = |r: &Record| [r.signals.f[0] - bias[0], r.signals.f[1] - bias[1]];
        let mut last_force = f64::NEG_INFINITY;
        let mut free_error: Option<f64> = None;
        let mut peak_u = [0.0f64; 2];
        let mut peak_deflection = [0.0f64; 2];
        let mut saturated = 0usize;
        let mut saturated_free = 0usize;
        let mut saturated_joint = [0usize; 2];
        let mut saturated_spans: [Vec<Span>; 2] = [Vec::new(), Vec::new()];
        let u_max = spec.controller.u_max;
        let limit: [f64; 2] = std::array::from_fn(|i| u_max[i].min(DRIVE_LIMITS[i]));
        for (k, r) in records.iter().enumerate() {
            let f = sensed(r);
            if f[0].hypot(f[1]) > threshold || r.f_ext[0].hypot(r.f_ext[1]) > 1e-9 {
                last_force = r.t;
            } else {
                saturated_free += usize::from(r.saturated);
                if r.t - last_force >= Self::SETTLE {
                    let e = r.dp()[0].hypot(r.dp()[1]);
                    free_error = Some(free_error.map_or(e, |m| m.max(e)));
                }
            }
            for i in 0..2 {
                peak_u[i] = peak_u[i].max(r.u[i].abs());
                peak_deflection[i] = peak_deflection[i].max(r.deflection()[i].abs());
                // The limit clips to exactly ±u_max, so a joint at its limit is the one clipped.
                if r.u[i].abs() >= limit[i] {
                    saturated_joint[i] += 1;
                    let spans = &mut saturated_spans[i];
                    let continues = k > 0
                        && spans
                            .last()
                            .is_some_and(|s| (s.end - records[k - 1].t).abs() < 1e-12);
                    match spans.last_mut() {
                        Some(s) if continues => s.end = r.t,
                        _ => spans.push(Span {
                            start: r.t,
                            end: r.t,
                        }),
                    }
                }
            }
            saturated += usize::from(r.saturated);
        }
        let k_d = spec.controller.gains.k_d;
        let window = if spec.sensor.force_noise > 0.0 {
            Self::FORCE_WINDOW
        } else {
            1
        };
        let expected_steps = (spec.duration / spec.step).round() as usize;
        let diverged = records.len() < expected_steps;
        let compliance = spec
            .push
            .segments
            .iter()
            .enumerate()
            .filter_map(|(k, seg)| {
                let ramp = seg.ramp.min(0.5 * (seg.end - seg.start));
                let t = seg.end - ramp - spec.step;
                // A run that stopped before the plateau's end has no compliance for this push
                // (where the scenario's duration ends first, its last sample is measured).
                if diverged && records.last()?.t < t - 0.5 * spec.step {
                    return None;
                }
                let at = records.iter().rposition(|r| r.t <= t)?;
                let rec = &records[at];
                let from = at + 1 - window.min(at + 1);
                let part = &records[from..=at];
                let n = part.len() as f64;
                let force: [f64; 2] = if window == 1 {
                    sensed(rec)
                } else {
                    std::array::from_fn(|i| part.iter().map(|r| sensed(r)[i]).sum::<f64>() / n)
                };
                let expected = [force[0] / k_d[0], force[1] / k_d[1]];
                let e = expected[0].hypot(expected[1]);
                (e > 0.0).then(|| Compliance {
                    push: k + 1,
                    t: rec.t,
                    force,
                    dp: rec.dp(),
                    expected,
                    ratio: rec.dp()[0].hypot(rec.dp()[1]) / e,
                })
            })
            .collect();
        Summary {
            free_error,
            compliance,
            peak_u,
            saturated_time: saturated as f64 * spec.step,
            saturated_free: saturated_free as f64 * spec.step,
            saturated_joint: saturated_joint.map(|n| n as f64 * spec.step),
            saturated_spans,
            drive_limit: limit,
            clipped_at_drive: std::array::from_fn(|i| u_max[i] <= DRIVE_LIMITS[i]),
            ripple: ripple(records),
            peak_deflection,
            steps: records.len(),
            diverged,
        }
    }

    pub fn print(&self, out: &mut impl Write) -> std::io::Result<()> {
        match self.free_error {
            Some(e) => writeln!(
                out,
                "  tracking error while free:   {:.3} mm (max |P - P_d| with no force for {} s)",
                1e3 * e,
                Self::SETTLE
            )?,
            None => writeln!(
                out,
                "  tracking error while free:   not measured (no sample with no force for {} s)",
                Self::SETTLE
            )?,
        }
        for c in &self.compliance {
            writeln!(
                out,
                "  push {} at t = {:.2} s:       F = ({:+.2}, {:+.2}) N, dP = ({:+.1}, {:+.1}) mm, \
                 K_d^-1 F = ({:+.1}, {:+.1}) mm: {:.1} %",
                c.push,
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
        for i in 0..2 {
            let spans = &self.saturated_spans[i];
            if spans.is_empty() {
                continue;
            }
            let shown: Vec<String> = spans
                .iter()
                .take(3)
                .map(|s| format!("{:.3}-{:.3} s", s.start, s.end))
                .collect();
            let more = if spans.len() > 3 {
                format!(" and {} more", spans.len() - 3)
            } else {
                String::new()
            };
            let how = if self.clipped_at_drive[i] {
                "saturated"
            } else {
                "beyond its drive"
            };
            writeln!(
                out,
                "  joint {} {how} ({:.2} N.m):   {:.3} s, from t = {:.3} s ({}{more})",
                i + 1,
                self.drive_limit[i],
                self.saturated_joint[i],
                spans[0].start,
                shown.join(", ")
            )?;
        }
        writeln!(
            out,
            "  torque ripple:               u1 {:.4} N.m, u2 {:.4} N.m (RMS about a {}-sample mean)",
            self.ripple[0],
            self.ripple[1],
            Self::RIPPLE_WINDOW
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

/// The RMS of each torque about its centred moving average of [`Summary::RIPPLE_WINDOW`]
/// samples (the ends, where the window does not fit, left out).
pub fn ripple(records: &[Record]) -> [f64; 2] {
    let w = Summary::RIPPLE_WINDOW;
    let half = w / 2;
    if records.len() < w {
        return [0.0; 2];
    }
    std::array::from_fn(|i| {
        let u: Vec<f64> = records.iter().map(|r| r.u[i]).collect();
        let mut sum: f64 = u[..w].iter().sum();
        let mut acc = 0.0;
        let mut n = 0usize;
        for k in half..u.len() - half {
            if k > half {
                sum += u[k + half] - u[k - half - 1];
            }
            let d = u[k] - sum / w as f64;
            acc += d * d;
            n += 1;
        }
        (acc / n as f64).sqrt()
    })
}
