//! The FMI layer shared by every FMU of the project: safe Rust that knows no model. It holds the
//! variable table and what is generated from it ([`table`], [`xml`]), the contract a model
//! implements ([`model`]), one Co-Simulation instance for both versions ([`instance`], with the
//! version data in [`fmi2`] and [`fmi3`], their states declared with [`states`]), the log filter
//! ([`log`]) and packaging ([`package`]).
//! The project's FMUs are in `crate::fmus`; the exported C functions, which bind the two, in
//! `crate::abi`.
//!
//! # One binary, several FMUs
//!
//! The crate's cdylib (`target/release/libflexjoint.so`) exports the FMI 2.0 functions once
//! and the FMI 3.0 Co-Simulation functions beside them (FMI 3.0 prefixes every name with `fmi3`,
//! so the two sets never clash). Every FMU of the project ships a copy of that same library
//! renamed to its model identifier (`binaries/linux64/<modelIdentifier>.so`), and `fmi2Instantiate` picks the model whose GUID it is given
//! ([`model::by_guid`] over `crate::fmus::MODELS`). The GUID is a hash of the model's variable table
//! ([`table::ModelDescription::finish`]), so it is stable across builds and changes whenever the
//! table does: an FMU whose binary and `modelDescription.xml` disagree is refused at
//! instantiation, with a log line.
//!
//! # FMI 2.0 and FMI 3.0 from one table
//!
//! Every model is packaged twice, from the same table and the same binary:
//! `fmu/<modelIdentifier>.fmu` (FMI 2.0, `binaries/linux64/`) and
//! `fmu/fmi3/<modelIdentifier>.fmu` (FMI 3.0 Co-Simulation, `binaries/x86_64-linux/`). The FMI 3.0
//! `instantiationToken` is the FMI 2.0 GUID, so `fmi3InstantiateCoSimulation` finds the model the
//! same way. Both descriptions ([`xml::fmi2_model_description`], [`xml::fmi3_model_description`])
//! declare the same scalar variables with the same names (`theta[1]`, `theta[2]`, …) and value
//! references; FMI 3.0 adds `time` at value reference 0. Arrays (`theta` of dimension 2) were
//! considered and not taken: one naming for both versions lets users, SSP files and scripts move
//! between them unchanged, and keeps per-element dependencies in `ModelStructure` (see
//! [`fmi3`]'s module docs). A [`model::Model`] knows nothing of the version: the two layers
//! drive it through the same calls.
//!
//! # Writing a model
//!
//! A model is three things, in its own file under `src/fmus/` (the project's controller there is
//! the worked example):
//!
//! 1. **The variable table**, built once with [`table::TableBuilder`] and kept by
//!    [`model::cached`]. Value references are dense from [`table::FIRST_VR`] in table order;
//!    declare them with [`vr_layout!`](crate::vr_layout) and check them while building. Give
//!    every output its input dependencies (`Some(vec![])` for none), every variable a
//!    description, every Real a unit from the table's `units`. The table is the one source of
//!    the model description (FMI 2.0 and FMI 3.0), the documentation page and the layer's
//!    run-time checks.
//! 2. **A type implementing [`model::Model`]**. The layer has already checked the state machine,
//!    value references, types, causality and variability (no write to an output, no write to a
//!    fixed parameter after initialization, no non-finite Real) and stored what the master set in
//!    [`model::Values`]; the model reads its inputs and parameters there and writes its outputs
//!    in `update_outputs`. Errors are [`model::ModelError`]s with a message that says what to
//!    do; a panic is caught and becomes `fmi2Fatal` for that call. Internal state that is not in
//!    `Values` is saved and restored byte-exactly by `save_state`/`restore_state` (FMU state and
//!    its serialization are then free).
//! 3. **One line in `crate::fmus::MODELS`**, with a [`ModelEntry`]
//!    `{ description, build, instantiate }` exported by the model's file: the cached description
//!    (for Rust callers), the function that builds the table (each instance made through the C
//!    ABI owns a fresh copy, so that unloading the library frees everything), and
//!    `instantiate` ([`model::instantiate_default`] for a model whose new instance is its
//!    `Default` value).
//!
//! ```ignore
//! // src/fmus/<model>.rs
//! pub const ENTRY: ModelEntry = ModelEntry {
//!     description,
//!     build: build_description,
//!     instantiate: model::instantiate_default::<MyFmu>,
//! };
//! pub fn description() -> &'static ModelDescription {
//!     static CELL: OnceLock<ModelDescription> = OnceLock::new();
//!     model::cached(&CELL, build_description)
//! }
//! impl Model for MyFmu {
//!     fn parameters_changed(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> { … }
//!     fn update_outputs(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> { … }
//!     fn do_step(&mut self, ctx: &mut Context<'_>, h: f64) -> Result<StepOutcome, ModelError> { … }
//!     fn save_state(&self, out: &mut Vec<u8>) { … }
//!     fn restore_state(&mut self, ctx: &mut Context<'_>, r: &mut Reader<'_>) -> Result<(), ModelError> { … }
//!     fn reset(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> { … }
//! }
//! ```
//!
//! Packaging ([`package::write_all`], `cargo run --release -- fmu`) then writes
//! `fmu/<modelIdentifier>.fmu` and `fmu/fmi3/<modelIdentifier>.fmu` for every registered model,
//! and the tests in `tests/fmi2.rs` and `tests/fmi3.rs` that iterate over `fmus::MODELS` (model
//! description valid, GUID check, state round trip) cover it.
//!
//! # Rules the layer keeps
//!
//! - No global mutable state: every instance owns its values, model, logger and FMU states. The
//!   only statics are the immutable model descriptions, built once.
//! - No `unsafe` here: pointers are `crate::abi`'s, and each of its blocks has a `SAFETY:`
//!   argument.
//! - Every entry point catches panics; every pointer argument is checked.
//! - Communication steps may vary; a step must start at the current communication point.

pub mod fmi2;
pub mod fmi3;
pub mod instance;
pub mod log;
pub mod model;
pub mod package;
pub mod states;
pub mod table;
pub mod xml;

pub use model::{
    standard_log_categories, Context, InstanceArgs, Logger, Model, ModelEntry, ModelError, NoLog,
    Reader, Status, StepOutcome, Values,
};
pub use table::{ModelDescription, Variable, Vr};
