//! The project's models, by GUID. Every FMU of the project ships the same shared library under its
//! own model identifier; `fmi2Instantiate` looks the GUID it is given up here, so the one binary
//! becomes whichever model the FMU's `modelDescription.xml` names.

use super::model::{InstanceArgs, Logger, Model, ModelError};
use super::table::ModelDescription;

/// Makes a new instance of a model, with every variable at its start value.
pub type Instantiate = fn(&InstanceArgs<'_>, &dyn Logger) -> Result<Box<dyn Model>, ModelError>;

/// One model of the project.
#[derive(Clone, Copy)]
pub struct ModelEntry {
    /// Its description, built once on first use (immutable afterwards, shared by instances).
    pub description: fn() -> &'static ModelDescription,
    pub instantiate: Instantiate,
}

impl std::fmt::Debug for ModelEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelEntry")
            .field("model_identifier", &(self.description)().model_identifier)
            .finish()
    }
}

/// Every model the project packages as an FMU. Add one line per model.
pub const MODELS: &[ModelEntry] = &[
    super::controller::ENTRY,
    crate::hil::fmu::ENTRY,
    crate::plant::fmu::ENTRY,
];

/// The model whose GUID (FMI 2.0) or instantiation token (FMI 3.0) this is.
pub fn by_guid(guid: &str) -> Option<&'static ModelEntry> {
    MODELS.iter().find(|m| (m.description)().guid == guid)
}

/// The model with this model identifier (the FMU's file stem).
pub fn by_identifier(id: &str) -> Option<&'static ModelEntry> {
    MODELS
        .iter()
        .find(|m| (m.description)().model_identifier == id)
}

/// Builds a model's description once and keeps it; for a model's `description` function:
///
/// ```ignore
/// pub fn description() -> &'static ModelDescription {
///     static CELL: OnceLock<ModelDescription> = OnceLock::new();
///     registry::cached(&CELL, build_description)
/// }
/// ```
///
/// A malformed table is a bug of the binding that every test run catches, hence the panic (which
/// the FFI layer turns into a failed call, never an abort).
pub fn cached(
    cell: &'static std::sync::OnceLock<ModelDescription>,
    build: fn() -> ModelDescription,
) -> &'static ModelDescription {
    cell.get_or_init(|| match build().finish() {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    })
}
