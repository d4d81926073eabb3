//! What the project's FMUs share, declared once:
//! - the arm-model parameters of docs/interface.md (`l`, `m`, `lc`, `I`, `m_elbow`, `m_tip`, `g`,
//!   `K`, `I_M`), which the controller and the plant declare with the same names, units, defaults
//!   and descriptions, at consecutive value references;
//! - the plant's inputs and outputs ([`io`]), which FlexibleJointArm and FlexibleJointArmHIL
//!   declare at the same value references, so that one replaces the other without rewiring;
//!   only the descriptions differ (a simulation, a robot);
//! - the default experiment of all three ([`EXPERIMENT`]), and the rest of what their
//!   descriptions share ([`description`]).

use crate::fmi::model::{self, Values};
use crate::fmi::table::{
    parameter, parameter_pair, units, Capabilities, DefaultExperiment, ModelDescription,
    TableBuilder, Variability, Vr,
};
use crate::model::ArmParams;

/// The default experiment of the controller and the plants: the paper's 5 s at its 1 ms period.
pub const EXPERIMENT: DefaultExperiment = DefaultExperiment {
    start_time: 0.0,
    stop_time: 5.0,
    step_size: 0.001,
};

/// The description of one of the project's FMUs: its name (also its model identifier, the FMU's
/// file stem), what it is, its units in `UnitDefinitions` order, its table and its equations.
/// The rest is what all three share, for a model to add to: the layer's standard log
/// categories, the default experiment [`EXPERIMENT`] and a variable communication step size.
pub fn description(
    name: &'static str,
    description: &'static str,
    unit_names: &[&'static str],
    table: TableBuilder,
    equations_html: &'static str,
) -> ModelDescription {
    ModelDescription {
        model_name: name,
        model_identifier: name,
        description,
        // `ModelDescription::finish` computes it from the rest.
        guid: String::new(),
        units: units(unit_names),
        log_categories: model::standard_log_categories(),
        default_experiment: EXPERIMENT,
        capabilities: Capabilities {
            can_handle_variable_communication_step_size: true,
            ..Capabilities::default()
        },
        variables: table.into_variables(),
        equations_html,
    }
}

/// The units of the arm's signals and physical parameters, first in the `UnitDefinitions` of
/// the controller and the plant (their order is part of each model description, and so of its
/// GUID).
pub const UNITS: [&str; 11] = [
    "rad", "rad/s", "N", "N/s", "Hz", "N.m", "m", "kg", "kg.m2", "m/s2", "N.m/rad",
];

/// The joints and axes, as descriptions name them.
pub const JOINT: [&str; 2] = ["joint 1 (shoulder)", "joint 2 (elbow, relative to link 1)"];
pub const AXIS: [&str; 2] = ["x", "y"];

/// The plant's inputs and outputs, the first variables of both plant FMUs.
pub mod io {
    crate::vr_layout! {
        pub U: 2,
        pub F_EXT: 2,
        pub THETA: 2,
        pub DTHETA: 2,
        pub THETA_M: 2,
        pub DTHETA_M: 2,
        pub F: 2,
        pub P: 2,
        /// The measured force rate: declared right after the interface of before (so that the
        /// plant and the HIL adapter keep it at the same value reference; their parameters
        /// moved up by two).
        pub DF: 2,
        /// The first value reference after them.
        pub END: 0,
    }

    use crate::fmi::model::Values;
    use crate::fmi::table::{pair, TableBuilder, Vr};
    use crate::model::Signals;

    /// The variables of the plant interface: (first value reference, name, unit, input).
    const VARIABLES: [(Vr, &str, &str, bool); 9] = [
        (U, "u", "N.m", true),
        (F_EXT, "F_ext", "N", true),
        (THETA, "theta", "rad", false),
        (DTHETA, "dtheta", "rad/s", false),
        (THETA_M, "theta_m", "rad", false),
        (DTHETA_M, "dtheta_m", "rad/s", false),
        (F, "F", "N", false),
        (P, "p", "m", false),
        (DF, "dF", "N/s", false),
    ];

    /// Declares them; `describe(name, i)` gives the description of `name[i + 1]`. Every output
    /// depends on the state only, except the sensor force, which includes the push `F_ext` at
    /// the same communication point; nothing depends on `u` within a step.
    pub fn declare(b: &mut TableBuilder, describe: &dyn Fn(&str, usize) -> String) {
        for (vr, name, unit, input) in VARIABLES {
            pair(b, vr, name, |b, n, i| {
                let d = describe(name, i);
                if input {
                    b.real_input(n, unit, 0.0, &d)
                } else {
                    let deps = if vr == F {
                        vec![F_EXT + i as Vr]
                    } else {
                        vec![]
                    };
                    b.real_output(n, Some(unit), Some(deps), &d)
                }
            });
        }
    }

    /// Writes the outputs: the measured signals and the tip position `p`, in table order
    /// (`theta, dtheta, theta_m, dtheta_m, F, p, dF`).
    pub fn set_outputs(v: &mut Values, y: &Signals, p: [f64; 2]) {
        let outputs = [y.theta, y.dtheta, y.theta_m, y.dtheta_m, y.f, p, y.df];
        let vrs = VARIABLES
            .iter()
            .filter(|&&(_, _, _, input)| !input)
            .map(|&(vr, ..)| vr);
        for (vr, x) in vrs.zip(outputs) {
            v.set_real2(vr, x);
        }
    }
}

// Offsets from the first value reference of the arm parameters.
crate::vr_layout! {
    from 0;
    L: 2,
    M: 2,
    LC: 2,
    I: 2,
    M_ELBOW: 1,
    M_TIP: 1,
    G: 1,
    K: 2,
    I_M: 2,
    /// How many value references they take.
    pub COUNT: 0,
}

/// Declares the arm parameters (fixed, defaults from `arm`) from value reference `first` on;
/// `joint` names the joints in descriptions.
pub fn declare(b: &mut TableBuilder, first: Vr, arm: &ArmParams, joint: &[&str; 2]) {
    let fixed = Variability::Fixed;
    parameter_pair(b, first + L, "l", "m", arm.l, fixed, |i| {
        format!("length of link {}", i + 1)
    });
    parameter_pair(b, first + M, "m", "kg", arm.m, fixed, |i| {
        format!("mass of link {}", i + 1)
    });
    parameter_pair(b, first + LC, "lc", "m", arm.lc, fixed, |i| {
        format!(
            "distance from joint {0} to the centre of mass of link {0}",
            i + 1
        )
    });
    parameter_pair(b, first + I, "I", "kg.m2", arm.inertia, fixed, |i| {
        format!("inertia of link {} about its centre of mass", i + 1)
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
        parameter(b, first + offset, name, unit, start, fixed, desc);
    }
    parameter_pair(b, first + K, "K", "N.m/rad", arm.k, fixed, |i| {
        format!("joint spring stiffness of {}", joint[i])
    });
    parameter_pair(b, first + I_M, "I_M", "kg.m2", arm.i_m, fixed, |i| {
        format!("motor inertia reflected through the gear, {}", joint[i])
    });
}

/// The arm parameters a master set, from value reference `first` on (as [`declare`] laid them).
pub fn read(v: &Values, first: Vr) -> ArmParams {
    ArmParams {
        l: v.real2(first + L),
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
