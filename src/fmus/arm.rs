//! The arm-model parameters of docs/interface.md (`l`, `m`, `lc`, `I`, `m_elbow`, `m_tip`, `g`,
//! `K`, `I_M`), which the controller and the plant declare with the same names, units, defaults
//! and descriptions: declared and read back here once, at consecutive value references.

use crate::fmi::model::Values;
use crate::fmi::table::{expect, pair, TableBuilder, Variability, Vr};
use crate::model::ArmParams;

/// Offsets from the first value reference: `l[1..2]`, `m`, `lc`, `I`, `m_elbow`, `m_tip`, `g`,
/// `K`, `I_M`; 16 references in all.
const M: Vr = 2;
const LC: Vr = 4;
const I: Vr = 6;
const M_ELBOW: Vr = 8;
const M_TIP: Vr = 9;
const G: Vr = 10;
const K: Vr = 11;
const I_M: Vr = 13;
pub const COUNT: Vr = 15 + 1;

/// Declares the arm parameters (fixed, defaults from `arm`) from value reference `first` on;
/// `joint` names the joints in descriptions.
pub fn declare(b: &mut TableBuilder, first: Vr, arm: &ArmParams, joint: &[&str; 2]) {
    let fixed = Variability::Fixed;
    pair(b, first, "l", |b, n, i| {
        let d = format!("length of link {}", i + 1);
        b.real_parameter(n, "m", arm.l[i], fixed, &d)
    });
    pair(b, first + M, "m", |b, n, i| {
        b.real_parameter(n, "kg", arm.m[i], fixed, &format!("mass of link {}", i + 1))
    });
    pair(b, first + LC, "lc", |b, n, i| {
        let d = format!(
            "distance from joint {0} to the centre of mass of link {0}",
            i + 1
        );
        b.real_parameter(n, "m", arm.lc[i], fixed, &d)
    });
    pair(b, first + I, "I", |b, n, i| {
        let d = format!("inertia of link {} about its centre of mass", i + 1);
        b.real_parameter(n, "kg.m2", arm.inertia[i], fixed, &d)
    });
    let scalars: [(Vr, &str, &str, f64, &str); 3] = [
        (
            M_ELBOW,
            "m_elbow",
            "kg",
            arm.m_elbow,
            "mass lumped at the elbow (joint-2 drive)",
        ),
        (
            M_TIP,
            "m_tip",
            "kg",
            arm.m_tip,
            "mass at the tip (force sensor and tool)",
        ),
        (
            G,
            "g",
            "m/s2",
            arm.g,
            "gravity along -y; 0 for an arm in the horizontal plane",
        ),
    ];
    for (offset, name, unit, start, desc) in scalars {
        expect(
            b.real_parameter(name, unit, start, fixed, desc),
            first + offset,
            name,
        );
    }
    pair(b, first + K, "K", |b, n, i| {
        let d = format!("joint spring stiffness of {}", joint[i]);
        b.real_parameter(n, "N.m/rad", arm.k[i], fixed, &d)
    });
    pair(b, first + I_M, "I_M", |b, n, i| {
        let d = format!("motor inertia reflected through the gear, {}", joint[i]);
        b.real_parameter(n, "kg.m2", arm.i_m[i], fixed, &d)
    });
}

/// The arm parameters a master set, from value reference `first` on (as [`declare`] laid them).
pub fn read(v: &Values, first: Vr) -> ArmParams {
    ArmParams {
        l: v.real2(first),
        m: v.real2(first + M),
        lc: v.real2(first + LC),
        inertia: v.real2(first + I),
        m_elbow: v.real(first + M_ELBOW),
        m_tip: v.real(first + M_TIP),
        g: v.real(first + G),
        k: v.real2(first + K),
        i_m: v.real2(first + I_M),
    }
}
