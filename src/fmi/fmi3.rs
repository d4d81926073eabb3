//! FMI 3.0 Co-Simulation as data for the shared instance core ([`super::instance`]): its states,
//! the states each function may be called in, and the words its messages use.
//!
//! The same [`super::Model`]s, [`super::Values`] and variable tables as FMI 2.0 drive it, so a
//! model written once is both an FMI 2.0 and an FMI 3.0 FMU, with the same value references
//! (FMI 3.0's `time` takes the value reference 0 that the table leaves free).
//!
//! # States
//!
//! The Co-Simulation states of FMI 3.0 (section 4.2, figure "Co-Simulation state machine") that
//! these FMUs can reach: Instantiated, Initialization Mode, Step Mode, Terminated, and the
//! terminal fatal state. The others are not reachable, on purpose:
//! - Configuration / Reconfiguration Mode exist for structural parameters; the tables have none,
//!   so `fmi3EnterConfigurationMode` answers `fmi3Error` with a log line (FMI 3.0 only allows it
//!   when the model has structural parameters);
//! - Event Mode: the models have no events or clocks (`hasEventMode` is not declared), so an
//!   instantiation with `eventModeUsed = true` is refused and `fmi3EnterEventMode` is an error;
//! - Intermediate Update Mode: `providesIntermediateUpdate` is false, the callback is never
//!   called.
//!
//! Departures shared with FMI 2.0, each deliberate: argument errors (bad value reference, wrong
//! causality, null pointer, step at the wrong point) return `fmi3Error` but leave the instance in
//! its state, so a master that logs and goes on can; a model's `Fatal` or a caught panic moves it
//! to the fatal state, where only `fmi3FreeInstance` is accepted. A model that asks to end the
//! simulation completes its step and sets `terminateSimulation` (FMI 3.0's way, where FMI 2.0 has
//! `fmi2Discard` plus `fmi2GetBooleanStatus`). A `fmi3Discard` from a step (a model that
//! could not complete it, such as a timeout) keeps the instance in Step Mode at the last successful time, which `fmi3DoStep`
//! reports.
//!
//! # Scalars, not arrays
//!
//! The FMI 3.0 description declares the same scalar variables as the FMI 2.0 one (`theta[1]`,
//! `theta[2]`, … with the same value references), not arrays `theta` of dimension 2. A user, an
//! SSP file or a script then names a signal identically in both versions, a master that connects
//! FMI 2.0 and FMI 3.0 FMUs maps them one to one, and the dependency lists of `ModelStructure`
//! stay per element (arrays would force whole-array dependencies or
//! `providesPerElementDependencies`). Arrays would save a master a few value references per call,
//! which at 12 inputs is not worth a second naming scheme.

use super::instance::Version;
use super::states::states;
use super::table::{Type, Vr};

/// The value reference of the independent variable `time` (FMI 3.0 requires one).
pub const VR_TIME: Vr = 0;

states! {
    /// The FMI 3.0 Co-Simulation states these FMUs can be in (module docs: why no others).
    pub enum State {
        Instantiated,
        InitializationMode,
        StepMode,
        Terminated,
        Fatal,
    }
}

/// Sets of states in which a function may be called (FMI 3.0, section 4.2.5 for Co-Simulation,
/// restricted to the reachable states).
pub mod mask {
    use super::State as S;
    /// Every state but the fatal one.
    pub const ANY: u8 = !S::Fatal.bit();
    pub const ENTER_INITIALIZATION_MODE: u8 = S::Instantiated.bit();
    pub const EXIT_INITIALIZATION_MODE: u8 = S::InitializationMode.bit();
    pub const TERMINATE: u8 = S::StepMode.bit();
    pub const RESET: u8 = ANY;
    pub const GET: u8 = ANY & !S::Instantiated.bit();
    pub const SET: u8 = ANY & !S::Terminated.bit();
    pub const FMU_STATE: u8 = ANY;
    pub const DIRECTIONAL_DERIVATIVE: u8 = S::InitializationMode.bit() | S::StepMode.bit();
    pub const DEPENDENCIES: u8 = ANY;
    pub const DO_STEP: u8 = S::StepMode.bit();
    pub const OUTPUT_DERIVATIVES: u8 = S::StepMode.bit() | S::Terminated.bit();
    /// Functions of states these FMUs never reach (Event, Configuration, Model Exchange,
    /// Scheduled Execution): callable anywhere but the fatal state, and always an error with a
    /// log line that says why.
    pub const UNSUPPORTED: u8 = ANY;
}

/// FMI 3.0 Co-Simulation.
#[derive(Debug)]
pub enum Fmi3 {}

impl Version for Fmi3 {
    type State = State;
    const NAME: &'static str = "FMI 3.0";
    const PREFIX: &'static str = "fmi3";
    const STATES_SECTION: &'static str = "section 4.2.5";
    const TOKEN: &'static str = "instantiation token";
    const SETUP: &'static str = "fmi3EnterInitializationMode";
    const FMU_STATE_WORD: &'static str = "FMUState";
    const VR_ARRAY: &'static str = "valueReferences[]";
    const VALUE_ARRAY: &'static str = "values[]";
    const SEED: &'static str = "seed";
    const INSTANTIATED: State = State::Instantiated;
    const INITIALIZATION_MODE: State = State::InitializationMode;
    const STEP_MODE: State = State::StepMode;
    const STEP_FAILED: Option<State> = None;
    const TERMINATED: State = State::Terminated;
    const FATAL: State = State::Fatal;
    const STATE_MAGIC: &'static [u8; 8] = b"FJFMU3S1";
    const IMAGE_HAS_LAST_SUCCESSFUL_TIME: bool = false;
    const TIME_VR: Option<Vr> = Some(VR_TIME);
    const TERMINATE_NOTE: &'static str = " (terminateSimulation)";
    const TERMINATE_STATUS: super::Status = super::Status::Ok;

    fn type_name(t: Type) -> &'static str {
        t.fmi3_name()
    }
}
