//! FMI 2.0 Co-Simulation as data for the shared instance core ([`super::instance`]): its states,
//! the states each function may be called in, and the words its messages use.
//!
//! The allowed states of each function follow the Reference FMUs' per-function masks (FMI 2.0
//! section 4.2.4, Co-Simulation only). Departures, each deliberate:
//! - argument errors (bad value reference, wrong causality, null pointer, step at the wrong point)
//!   return `fmi2Error` but leave the instance in its state, so a master that logs and goes on
//!   can; a model's `Fatal` or a caught panic moves it to the fatal state, where only
//!   `fmi2FreeInstance` is accepted;
//! - `fmi2DoStep` never returns `fmi2Pending` (steps are synchronous), so `fmi2CancelStep` and
//!   the pending-status queries always report that there is nothing pending;
//! - a model that asks to end the simulation completes its step, which returns `fmi2Discard`;
//!   `fmi2GetBooleanStatus(fmi2Terminated)` then reports it (the standard's way).

use super::instance::Version;
use super::states::states;
use super::table::Type;

states! {
    /// The FMI 2.0 states a Co-Simulation slave can be in.
    pub enum State {
        Instantiated,
        InitializationMode,
        StepComplete,
        StepFailed,
        StepCanceled,
        Terminated,
        Error,
        Fatal,
    }
}

/// Sets of states in which a function may be called.
pub mod mask {
    use super::State as S;
    /// Every state but the fatal one.
    const NOT_FATAL: u8 = !S::Fatal.bit();
    pub const SET_DEBUG_LOGGING: u8 = NOT_FATAL;
    pub const SETUP_EXPERIMENT: u8 = S::Instantiated.bit();
    pub const ENTER_INITIALIZATION_MODE: u8 = S::Instantiated.bit();
    pub const EXIT_INITIALIZATION_MODE: u8 = S::InitializationMode.bit();
    pub const TERMINATE: u8 = S::StepComplete.bit() | S::StepFailed.bit();
    pub const RESET: u8 = NOT_FATAL;
    pub const GET: u8 = NOT_FATAL & !S::Instantiated.bit();
    /// fmi2SetReal, fmi2SetInteger, fmi2SetBoolean, fmi2SetString.
    pub const SET: u8 = S::Instantiated.bit() | S::InitializationMode.bit() | S::StepComplete.bit();
    pub const FMU_STATE: u8 = RESET;
    pub const DIRECTIONAL_DERIVATIVE: u8 = GET;
    pub const SET_REAL_INPUT_DERIVATIVES: u8 = SET;
    pub const GET_REAL_OUTPUT_DERIVATIVES: u8 = GET & !S::InitializationMode.bit();
    pub const DO_STEP: u8 = S::StepComplete.bit();
    pub const CANCEL_STEP: u8 = 0;
    pub const GET_STATUS: u8 = S::StepComplete.bit() | S::StepFailed.bit() | S::Terminated.bit();
}

/// FMI 2.0 Co-Simulation.
#[derive(Debug)]
pub enum Fmi2 {}

impl Version for Fmi2 {
    type State = State;
    const NAME: &'static str = "FMI 2.0";
    const PREFIX: &'static str = "fmi2";
    const STATES_SECTION: &'static str = "section 4.2.4";
    const TOKEN: &'static str = "GUID";
    const SETUP: &'static str = "fmi2SetupExperiment";
    const FMU_STATE_WORD: &'static str = "FMUstate";
    const VR_ARRAY: &'static str = "vr[]";
    const VALUE_ARRAY: &'static str = "value[]";
    const SEED: &'static str = "seed dvKnown";
    const INSTANTIATED: State = State::Instantiated;
    const INITIALIZATION_MODE: State = State::InitializationMode;
    const STEP_MODE: State = State::StepComplete;
    const STEP_FAILED: Option<State> = Some(State::StepFailed);
    const TERMINATED: State = State::Terminated;
    const FATAL: State = State::Fatal;
    const STATE_MAGIC: &'static [u8; 8] = b"FJFMU2S1";
    const IMAGE_HAS_LAST_SUCCESSFUL_TIME: bool = true;
    const TIME_VR: Option<u32> = None;
    const TERMINATE_NOTE: &'static str = "";
    const TERMINATE_STATUS: super::Status = super::Status::Discard;

    fn type_name(t: Type) -> &'static str {
        t.fmi2_name()
    }
}
