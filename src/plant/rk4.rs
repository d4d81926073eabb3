//! Classical RK4 for both plants, with the penalty wall's contact switches located and each step
//! split there (event location).
//!
//! The plant model is paper eq. 1–2 (docs/control-law.md, "Plant model") with the wall's force
//! F = max(0, k d − c v·n) n in J(q)ᵀ F ([`super::Wall::force_at_depth`]). That force jumps at
//! touch-down (its damping term at zero depth) and has a kink at lift-off. A fixed-step RK4 whose
//! stages straddle either is first order there, and worse than the plant's old first-order
//! scheme across a touch-down (1.2e-5 against 1.1e-6 rad, measured). So the contact mode, pushing
//! or not, is a discrete state held over every step: no stage switches it, and the law is
//! [`super::Wall::force_in_contact`] while it pushes. A step whose end state disagrees with its
//! mode is integrated again to the located switch, and on from there in the other mode.

/// A state in the order of [`super::ArmState::to_array`]: q, q̇, θ_M, θ̇_M.
pub(crate) type State = [f64; 8];

/// Switches located within one internal step before the step is taken as it ends (a tip
/// grazing the wall could otherwise split a step forever).
const MAX_SWITCHES: usize = 4;

/// Bisection steps of a switch location: 2⁻⁶⁰ of a step is below the time's own round-off.
const LOCATE_ITERATIONS: usize = 60;

/// A plant's flow with the inputs of a step held: each plant implements [`Flow`] for it.
pub(crate) struct Held<P> {
    pub plant: P,
    pub u: [f64; 2],
    pub f_ext: [f64; 2],
}

impl<P> Held<P> {
    pub fn at_rest(plant: P) -> Self {
        Held {
            plant,
            u: [0.0; 2],
            f_ext: [0.0; 2],
        }
    }
}

/// What a plant gives the integrator.
pub(crate) trait Flow {
    /// ẋ at `x` with the inputs held and the contact mode held (`contact`: the wall pushes by
    /// [`super::Wall::force_in_contact`]); `None` if it is not finite.
    fn rate(&mut self, x: &State, contact: bool) -> Option<State>;
    /// The wall's [`super::Wall::contact_function`] at `x` (positive exactly when the wall pushes);
    /// `None` without a wall.
    fn contact_function(&mut self, x: &State) -> Option<f64>;
}

fn finite(x: &State) -> bool {
    x.iter().all(|v| v.is_finite())
}

fn axpy(x: &State, a: f64, k: &State) -> State {
    std::array::from_fn(|i| x[i] + a * k[i])
}

/// One classical RK4 step of length `dt` with the mode held; `None` when a stage is not finite
/// (then nothing non-finite reached the flow).
pub(crate) fn rk4(f: &mut impl Flow, x: &State, contact: bool, dt: f64) -> Option<State> {
    let mut rate = |x: State| {
        if finite(&x) {
            f.rate(&x, contact).filter(finite)
        } else {
            None
        }
    };
    let k1 = rate(*x)?;
    let k2 = rate(axpy(x, 0.5 * dt, &k1))?;
    let k3 = rate(axpy(x, 0.5 * dt, &k2))?;
    let k4 = rate(axpy(x, dt, &k3))?;
    let end =
        std::array::from_fn(|i| x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    finite(&end).then_some(end)
}

/// The cubic Hermite interpolant of the RK4 step from `x0` to `x1` (length `dt`) at `s`: each
/// angle from its values and rates at both ends, each rate as the interpolant's derivative. It
/// needs no extra evaluation of the flow; its angles are as accurate as the step (O(dt⁴)), which
/// is what locates a touch-down, where the force jumps.
fn hermite(x0: &State, x1: &State, dt: f64, s: f64) -> State {
    let t = s / dt;
    let (t2, t3) = (t * t, t * t * t);
    let (h00, h10, h01, h11) = (
        2.0 * t3 - 3.0 * t2 + 1.0,
        t3 - 2.0 * t2 + t,
        3.0 * t2 - 2.0 * t3,
        t3 - t2,
    );
    let (d00, d10, d01, d11) = (
        6.0 * (t2 - t),
        3.0 * t2 - 4.0 * t + 1.0,
        6.0 * (t - t2),
        3.0 * t2 - 2.0 * t,
    );
    let mut x = [0.0; 8];
    // (angle, rate) index pairs of ArmState::to_array.
    for (a, r) in [(0, 2), (1, 3), (4, 6), (5, 7)] {
        x[a] = h00 * x0[a] + h10 * dt * x0[r] + h01 * x1[a] + h11 * dt * x1[r];
        x[r] = (d00 * x0[a] + d01 * x1[a]) / dt + d10 * x0[r] + d11 * x1[r];
    }
    x
}

/// Where in (0, dt] the contact function of the step's interpolant takes the other mode's sign,
/// by bisection between the step's start (this mode) and its end (the other): robust at the
/// kink of lift-off, and it costs no evaluation of the flow. A step (1 ms at most by default) is
/// short against the period of the arm bouncing on the wall's spring, so it
/// holds one switch; should it hold more, [`step`] finds them one after the other.
fn locate(f: &mut impl Flow, x0: &State, x1: &State, dt: f64, contact: bool) -> f64 {
    let (mut lo, mut hi) = (0.0, dt);
    for _ in 0..LOCATE_ITERATIONS {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        match f.contact_function(&hermite(x0, x1, dt, mid)) {
            Some(g) if (g > 0.0) != contact => hi = mid,
            _ => lo = mid,
        }
    }
    hi
}

/// Advances `x` by `dt` in RK4, holding `contact` over each part of the step and splitting the
/// step where the mode switches; `contact` is the mode at the end. `None` (with `x` and
/// `contact` unspecified) when the state would not stay finite.
pub(crate) fn step(f: &mut impl Flow, x: &mut State, contact: &mut bool, dt: f64) -> Option<()> {
    let mut left = dt;
    let mut switches = 0;
    loop {
        let end = rk4(f, x, *contact, left)?;
        let Some(g) = f.contact_function(&end) else {
            *x = end;
            return Some(());
        };
        if (g > 0.0) == *contact || switches == MAX_SWITCHES {
            *x = end;
            *contact = g > 0.0;
            return Some(());
        }
        let s = locate(f, x, &end, left, *contact);
        *x = if s < left {
            rk4(f, x, *contact, s)?
        } else {
            end
        };
        *contact = !*contact;
        switches += 1;
        left -= s;
        if left <= 0.0 {
            return Some(());
        }
    }
}

/// The mode of a state: whether the wall pushes there.
pub(crate) fn contact_at(f: &mut impl Flow, x: &State) -> bool {
    f.contact_function(x).is_some_and(|g| g > 0.0)
}

/// Internal RK4 steps for a communication step of length `h` at `substeps` per millisecond:
/// ⌈h / (1 ms / substeps)⌉, at least one. The relative slack of 1e-12 keeps h = 1 ms, whose
/// binary value is not exactly 1e-3, at exactly `substeps`.
pub(crate) fn internal_steps(h: f64, substeps: u32) -> f64 {
    (h * 1e3 * f64::from(substeps) * (1.0 - 1e-12))
        .ceil()
        .max(1.0)
}
