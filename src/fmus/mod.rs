//! The project's FMUs, each a model of the FMI layer (`crate::fmi`) over the domain code:
//!
//! - [`controller`]: ImpedanceController, the law of `crate::control`;
//! - [`plant`]: FlexibleJointArm, the Rapier arm of `crate::plant`;
//! - [`plant_hil`]: FlexibleJointArmHIL, the same interface over the HIL link of `crate::hil`;
//! - [`arm`]: what they share: the arm-model parameters, the plant's inputs and outputs, and the
//!   default experiment.
//!
//! [`MODELS`] lists them: packaging writes one FMU per entry, and the exported instantiation
//! functions (`crate::abi`) pick the entry whose GUID the master gives.

pub mod arm;
pub mod controller;
pub mod plant;
pub mod plant_hil;

use crate::fmi::ModelEntry;

/// Every model the project packages as an FMU. Add one line per model.
pub const MODELS: &[ModelEntry] = &[controller::ENTRY, plant_hil::ENTRY, plant::ENTRY];

/// The model with this model identifier (the FMU's file stem).
pub fn by_identifier(id: &str) -> Option<&'static ModelEntry> {
    MODELS
        .iter()
        .find(|m| (m.description)().model_identifier == id)
}

/// The model with this GUID (FMI 2.0) or instantiation token (FMI 3.0).
pub fn by_guid(guid: &str) -> Option<&'static ModelEntry> {
    crate::fmi::model::by_guid(MODELS, guid)
}
