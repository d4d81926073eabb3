//! The driver's last line of defence against a client whose loop is unstable: a joint whose
//! applied torque swings from one side to the other at or near its limit, many times in a short
//! window, latches [`super::Fault::Chatter`] (docs/hil-protocol.md, "States and faults").
//!
//! A half-cycle is the run of periods between two sign changes of a joint's torque; it counts
//! when its peak |u| reached `near_limit` · u_max. The detector trips when more than
//! `rate` · `window` counted half-cycles end within `window` seconds. It looks only at the torque
//! the driver applies (after its own limits), so it works whatever the client runs.

use serde::Deserialize;

/// When a joint's torque counts as chattering (command line `--chatter-*`; the robot file's
/// `[chatter]` table).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChatterLimits {
    /// The fraction of the joint's u_max that a half-cycle's peak must reach to count.
    pub near_limit: f64,
    /// Counted sign changes per second beyond which the torque chatters (1/s).
    pub rate: f64,
    /// The window over which the rate is counted (s).
    pub window: f64,
}

impl Default for ChatterLimits {
    /// Half the limit, 100 sign changes a second (a 50 Hz square wave), over 0.1 s: more than
    /// ten half-swings beyond ±u_max/2 within 100 ms. The paper's experiment, with ideal or
    /// realistic sensors, changes sign at that amplitude only a few times in a whole run (its
    /// torque follows the arm at a few hertz; the sensors' ripple is 0.14 N·m, a sixth of
    /// joint 2's 0.82 N·m), while an unstable motor loop at the limit (joint 2 at 128 Hz with
    /// the paper's K_θ2 = 4.5 on estimated rates) makes 256 a second: it trips within about
    /// 40 ms. A real motor loop's bandwidth (docs/control-law.md, "Sampled-data caution") puts
    /// no legitimate full-scale reversal above a few tens of hertz.
    fn default() -> Self {
        ChatterLimits {
            near_limit: 0.5,
            rate: 100.0,
            window: 0.1,
        }
    }
}

impl ChatterLimits {
    /// Checks the limits for a driver period (s): each names what to fix.
    pub fn validate(&self, period: f64) -> Result<(), String> {
        if !(self.near_limit > 0.0 && self.near_limit <= 1.0) {
            return Err(format!(
                "chatter near_limit = {}: give a fraction of u_max in (0, 1]",
                self.near_limit
            ));
        }
        if !(self.rate > 0.0 && self.rate.is_finite()) {
            return Err(format!(
                "chatter rate = {}: give sign changes per second, positive",
                self.rate
            ));
        }
        if !(self.window.is_finite() && self.window >= period) {
            return Err(format!(
                "chatter window = {} s: give at least one period ({period} s)",
                self.window
            ));
        }
        if self.count() < 2 {
            return Err(format!(
                "chatter rate * window = {}: at least 2 sign changes must fit in the window",
                self.rate * self.window
            ));
        }
        if self.count() > MAX_EVENTS {
            return Err(format!(
                "chatter rate * window = {} is more than {MAX_EVENTS} sign changes",
                self.rate * self.window
            ));
        }
        Ok(())
    }

    /// The counted half-cycles within a window that trip the fault: more than rate · window.
    fn count(&self) -> usize {
        (self.rate * self.window).floor() as usize + 1
    }
}

/// The most sign changes one window may need to hold (rate · window + 1).
pub const MAX_EVENTS: usize = 4096;

/// One joint: the current half-cycle and the ends of the last counted ones.
#[derive(Debug, Clone)]
struct Joint {
    sign: i8,
    peak: f64,
    /// Times (s) of the last counted sign changes, oldest first, at most `count` of them.
    ends: std::collections::VecDeque<f64>,
}

/// The detector for both joints.
#[derive(Debug, Clone)]
pub struct ChatterDetector {
    limits: ChatterLimits,
    count: usize,
    joints: [Joint; 2],
}

impl ChatterDetector {
    pub fn new(limits: ChatterLimits, period: f64) -> Result<Self, String> {
        limits.validate(period)?;
        let count = limits.count();
        let joint = Joint {
            sign: 0,
            peak: 0.0,
            // Allocated once: the loop pushes and pops within this capacity.
            ends: std::collections::VecDeque::with_capacity(count + 1),
        };
        Ok(ChatterDetector {
            limits,
            count,
            joints: [joint.clone(), joint],
        })
    }

    pub fn limits(&self) -> &ChatterLimits {
        &self.limits
    }

    /// Forgets every half-cycle (a new arming starts afresh).
    pub fn reset(&mut self) {
        for j in &mut self.joints {
            j.sign = 0;
            j.peak = 0.0;
            j.ends.clear();
        }
    }

    /// One period at time `t` (s) with the applied torque `u` and the limits `u_max`, while
    /// `armed` (else it resets): the joint (0 or 1) whose torque chatters, if one does.
    pub fn update(&mut self, armed: bool, t: f64, u: [f64; 2], u_max: [f64; 2]) -> Option<usize> {
        if !armed {
            self.reset();
            return None;
        }
        let (count, window, near) = (self.count, self.limits.window, self.limits.near_limit);
        let mut tripped = None;
        for (i, j) in self.joints.iter_mut().enumerate() {
            let sign = if u[i] > 0.0 {
                1
            } else if u[i] < 0.0 {
                -1
            } else {
                0
            };
            if sign != 0 && j.sign != 0 && sign != j.sign {
                // A half-cycle ended: count it if it reached near the limit.
                if j.peak >= near * u_max[i] {
                    j.ends.push_back(t);
                    if j.ends.len() > count {
                        j.ends.pop_front();
                    }
                    if j.ends.len() == count && t - j.ends[0] <= window {
                        tripped = tripped.or(Some(i));
                    }
                }
                j.peak = 0.0;
            }
            if sign != 0 {
                j.sign = sign;
            }
            j.peak = j.peak.max(u[i].abs());
        }
        tripped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: f64 = 1e-3;
    const U_MAX: [f64; 2] = [8.4, 0.82];

    fn run(d: &mut ChatterDetector, u: impl Fn(f64) -> [f64; 2], seconds: f64) -> Option<f64> {
        let n = (seconds / H).round() as usize;
        (0..n).find_map(|k| {
            let t = k as f64 * H;
            d.update(true, t, u(t), U_MAX).map(|_| t)
        })
    }

    #[test]
    fn bang_bang_at_the_limit_trips_within_the_window() {
        // Joint 2 between its limits at 128 Hz: 256 sign changes a second.
        let mut d = ChatterDetector::new(ChatterLimits::default(), H).unwrap();
        let square = |t: f64| {
            let s = (std::f64::consts::TAU * 128.0 * t).sin().signum();
            [0.1, 0.82 * s]
        };
        let t = run(&mut d, square, 1.0).expect("trips");
        // 11 counted sign changes at 256 a second: about 43 ms.
        assert!(t > 0.03 && t < 0.06, "tripped at {t}");
    }

    #[test]
    fn slow_reversals_and_small_ripple_do_not_trip() {
        let mut d = ChatterDetector::new(ChatterLimits::default(), H).unwrap();
        // Full-scale reversals at 40 Hz (80 a second, below 100) for 2 s.
        let slow = |t: f64| [0.0, 0.82 * (std::f64::consts::TAU * 40.0 * t).sin()];
        assert_eq!(run(&mut d, slow, 2.0), None);
        // Fast ripple of 0.3 N·m about zero (below half of 0.82) at 300 Hz.
        let ripple = |t: f64| [0.0, 0.3 * (std::f64::consts::TAU * 300.0 * t).sin()];
        d.reset();
        assert_eq!(run(&mut d, ripple, 2.0), None);
        // Above the rate, just beyond half the limit: trips.
        let fast = |t: f64| [0.0, 0.42 * (std::f64::consts::TAU * 60.0 * t).sin()];
        d.reset();
        assert!(run(&mut d, fast, 2.0).is_some());
    }

    #[test]
    fn disarming_forgets() {
        let mut d = ChatterDetector::new(ChatterLimits::default(), H).unwrap();
        for k in 0..10 {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            assert_eq!(d.update(true, k as f64 * H, [0.0, 0.82 * s], U_MAX), None);
        }
        assert_eq!(d.update(false, 0.011, [0.0; 2], U_MAX), None);
        // Ten more after the reset: not yet eleven in the window.
        for k in 0..10 {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            assert_eq!(
                d.update(true, 0.012 + k as f64 * H, [0.0, 0.82 * s], U_MAX),
                None
            );
        }
    }

    #[test]
    fn bad_limits_name_what_to_fix() {
        let bad = |l: ChatterLimits| ChatterDetector::new(l, H).unwrap_err();
        let d = ChatterLimits::default();
        assert!(bad(ChatterLimits {
            near_limit: 0.0,
            ..d
        })
        .contains("near_limit"));
        assert!(bad(ChatterLimits {
            near_limit: 1.5,
            ..d
        })
        .contains("near_limit"));
        assert!(bad(ChatterLimits {
            rate: f64::NAN,
            ..d
        })
        .contains("rate"));
        assert!(bad(ChatterLimits { window: 1e-4, ..d }).contains("window"));
        assert!(bad(ChatterLimits {
            rate: 10.0,
            window: 0.05,
            ..d
        })
        .contains("at least 2"));
        let parsed: ChatterLimits = toml::from_str("rate = 200.0").unwrap();
        assert_eq!(parsed, ChatterLimits { rate: 200.0, ..d });
        assert!(toml::from_str::<ChatterLimits>("rates = 200.0").is_err());
    }
}
