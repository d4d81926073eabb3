//! The paper's implementation, for comparison: τ̇_d and θ̈_Md by filtered numerical
//! differentiation of the sampled τ_d and θ̇_Md (paper section IV, "its numerical
//! differentiation"), instead of exact derivatives along the model flow.
//!
//! Unlike [`Controller`], this mode has state and lags by the filter; it needs no Ḟ and is less
//! sensitive to a poor model of q̈, which is why it is kept.

use super::{ControlError, Controller, ControllerParams, Inputs, LawTerms, Outputs};
use crate::model::{c, positive, ParamError, Vec2};

/// A first-order filtered difference ("dirty derivative"):
/// `ẏ_k = (T_f ẏ_{k−1} + y_k − y_{k−1}) / (T_f + h)`, the backward difference when T_f = 0.
#[derive(Debug, Clone, Copy, Default)]
struct FilteredDerivative {
    last: Option<[f64; 2]>,
    rate: [f64; 2],
}

impl FilteredDerivative {
    fn update(&mut self, y: [f64; 2], h: f64, tf: f64) -> [f64; 2] {
        if let Some(last) = self.last {
            for i in 0..2 {
                self.rate[i] = (tf * self.rate[i] + y[i] - last[i]) / (tf + h);
            }
        }
        self.last = Some(y);
        self.rate
    }
}

/// The backstepping law with numerically differentiated τ_d and θ̇_Md ("numerical mode").
#[derive(Debug, Clone)]
pub struct NumericalController {
    law: Controller,
    /// Time constant of the derivative filter (s); 0 is a plain backward difference.
    filter_time: f64,
    dtau_d: FilteredDerivative,
    ddtheta_md: FilteredDerivative,
}

impl NumericalController {
    pub fn new(params: ControllerParams, filter_time: f64) -> Result<Self, ParamError> {
        if filter_time != 0.0 {
            positive("filter_time", filter_time)?;
        }
        Ok(NumericalController {
            law: Controller::new(params)?,
            filter_time,
            dtau_d: FilteredDerivative::default(),
            ddtheta_md: FilteredDerivative::default(),
        })
    }

    /// Forgets the filter history (the next sample gives zero derivatives).
    pub fn reset(&mut self) {
        self.dtau_d = FilteredDerivative::default();
        self.ddtheta_md = FilteredDerivative::default();
    }

    /// One sample, `h` after the previous one.
    pub fn step(&mut self, t: f64, x: &Inputs, h: f64) -> Result<Outputs, ControlError> {
        Controller::check_inputs(t, x)?;
        let p = self.law.params();
        let (arm, gains) = (&p.arm, &p.gains);
        let kinv = [1.0 / arm.k[0], 1.0 / arm.k[1]];
        let pd = p.path.eval(t);
        let (q, qd) = (Vec2(x.theta), Vec2(x.dtheta));
        let first = self.law.first_law(&q, &qd, &[pd[0], pd[1], pd[2]]);

        // First law, then its filtered difference in place of τ̇_d.
        let dtau_d = Vec2(self.dtau_d.update(first.tau_d.0, h, self.filter_time));
        let e_tau = arm.spring_torque(&q, &Vec2(x.theta_m)) - first.tau_d;
        // Second law: θ̇_Md = q̇ + K⁻¹ (τ̇_d − K_τ e_τ − J⁻¹ ΔṖ).
        let dtheta_md = qd + (dtau_d - e_tau.scale(gains.k_tau) - first.w).scale(kinv);
        let ddtheta_md = Vec2(self.ddtheta_md.update(dtheta_md.0, h, self.filter_time));
        let e_theta = Vec2(x.dtheta_m) - dtheta_md;
        // Third law (erratum 3): u = I_M θ̈_Md − K_θ e_θ + τ_d.
        let u = ddtheta_md.scale(arm.i_m) - e_theta.scale(gains.k_theta) + first.tau_d;

        let ki_m = [arm.k[0] * arm.i_m[0], arm.k[1] * arm.i_m[1]];
        let w = first.w;
        let v = c::<f64>(0.5)
            * (w.dot(&(first.mass * w))
                + first.dp.dot(&first.dp.scale(gains.k_d))
                + e_tau.dot(&e_tau)
                + e_theta.dot(&e_theta.scale(ki_m)));
        self.law.finish(&LawTerms {
            u,
            p: first.p,
            p_d: first.p_d,
            tau_d: first.tau_d,
            e_tau,
            dtheta_md,
            e_theta,
            dp: first.dp,
            dpd: first.dpd,
            v,
            singular: first.singular,
        })
    }
}
