//! FMI 3.0 Co-Simulation: the instance state machine and every check of the standard, in safe
//! Rust. [`ffi`] converts the C arguments and calls into here; nothing below touches a raw
//! pointer except the logger callback.
//!
//! The same [`Model`]s, [`Values`] and variable tables as FMI 2.0 ([`super::fmi2`]) drive it, so
//! a model written once is both an FMI 2.0 and an FMI 3.0 FMU, with the same value references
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
//! The controller is not declared as a clocked (sampled) component: in Co-Simulation a
//! time-based clock needs Event Mode in the importer (`hasEventMode`, `eventModeUsed`), which
//! importers do not drive by default (fmpy's `simulate_fmu` instantiates with `eventModeUsed =
//! false`), and a master running the FMU at its 1 ms period gets that period from
//! `DefaultExperiment stepSize` exactly as with FMI 2.0. The law is evaluated at every communication point either way.
//!
//! Departures shared with the FMI 2.0 layer, each deliberate: argument errors (bad value
//! reference, wrong causality, null pointer, step at the wrong point) return `fmi3Error` but leave
//! the instance in its state, so a master that logs and goes on can; a model's `Fatal` or a caught
//! panic moves it to the fatal state, where only `fmi3FreeInstance` is accepted. A model that asks
//! to end the simulation completes its step and sets `terminateSimulation` (FMI 3.0's way, where
//! FMI 2.0 has `fmi2Discard` plus `fmi2GetBooleanStatus`). A `fmi3Discard` from a step (the HIL
//! adapter's timeout) keeps the instance in Step Mode at the last successful time, which
//! `fmi3DoStep` reports.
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

pub mod ffi;

use super::model::{Context, Logger, Model, ModelError, Reader, Status, StepOutcome, Values};
use super::table::{Causality, ModelDescription, Type, Variability, Variable, Vr, FIRST_VR};
use std::cell::Cell;
use std::ffi::{c_void, CString};

/// The value reference of the independent variable `time` (FMI 3.0 requires one).
pub const VR_TIME: Vr = 0;

/// The FMI 3.0 Co-Simulation states these FMUs can be in (module docs: why no others).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum State {
    Instantiated = 1 << 0,
    InitializationMode = 1 << 1,
    StepMode = 1 << 2,
    Terminated = 1 << 3,
    Fatal = 1 << 4,
}

impl State {
    fn from_bits(b: u8) -> Option<State> {
        [
            State::Instantiated,
            State::InitializationMode,
            State::StepMode,
            State::Terminated,
            State::Fatal,
        ]
        .into_iter()
        .find(|s| *s as u8 == b)
    }
}

/// Sets of states in which a function may be called (FMI 3.0, section 4.2.5 for Co-Simulation,
/// restricted to the reachable states).
pub mod mask {
    use super::State as S;
    const fn m(states: &[S]) -> u8 {
        let mut bits = 0;
        let mut i = 0;
        while i < states.len() {
            bits |= states[i] as u8;
            i += 1;
        }
        bits
    }
    /// Every state but the fatal one.
    pub const ANY: u8 = m(&[
        S::Instantiated,
        S::InitializationMode,
        S::StepMode,
        S::Terminated,
    ]);
    pub const ENTER_INITIALIZATION_MODE: u8 = m(&[S::Instantiated]);
    pub const EXIT_INITIALIZATION_MODE: u8 = m(&[S::InitializationMode]);
    pub const TERMINATE: u8 = m(&[S::StepMode]);
    pub const RESET: u8 = ANY;
    pub const GET: u8 = m(&[S::InitializationMode, S::StepMode, S::Terminated]);
    pub const SET: u8 = m(&[S::Instantiated, S::InitializationMode, S::StepMode]);
    pub const FMU_STATE: u8 = ANY;
    pub const DIRECTIONAL_DERIVATIVE: u8 = m(&[S::InitializationMode, S::StepMode]);
    pub const DEPENDENCIES: u8 = ANY;
    pub const DO_STEP: u8 = m(&[S::StepMode]);
    pub const OUTPUT_DERIVATIVES: u8 = m(&[S::StepMode, S::Terminated]);
    /// Functions of states these FMUs never reach (Event, Configuration, Model Exchange,
    /// Scheduled Execution): callable anywhere but the fatal state, and always an error with a
    /// log line that says why.
    pub const UNSUPPORTED: u8 = ANY;
}

/// The relative tolerance on a communication point, as in FMI 2.0: masters that compute t as
/// `t0 + n h` land within a few ulps of the FMU's own sum.
const TIME_TOLERANCE: f64 = 1e-9;

fn c_string(s: &str) -> CString {
    CString::new(s.replace('\0', "\u{fffd}")).expect("NULs were replaced")
}

/// The logger of one instance: the master's callback, filtered by its debug-logging settings.
pub struct Fmi3Logger {
    callback: fmi_sys::fmi3::fmi3LogMessageCallback,
    env: *mut c_void,
    logging_on: bool,
    /// Categories enabled by fmi3SetDebugLogging, as indices into `categories`.
    enabled: Vec<bool>,
    categories: Vec<&'static str>,
    /// The worst status logged during the current call (a warning makes the call return
    /// fmi3Warning).
    worst: Cell<Status>,
}

// SAFETY: `env` is the master's opaque instance environment, only passed back to the master's
// own callback; FMI 3.0 lets a master call an instance from any thread as long as calls to one
// instance do not overlap, and the instance (with its logger) moves with those calls.
unsafe impl Send for Fmi3Logger {}

impl Fmi3Logger {
    pub fn new(
        callback: fmi_sys::fmi3::fmi3LogMessageCallback,
        env: *mut c_void,
        logging_on: bool,
        desc: Option<&ModelDescription>,
    ) -> Self {
        let categories: Vec<&'static str> = match desc {
            Some(d) => d.log_categories.iter().map(|c| c.name).collect(),
            None => Vec::new(),
        };
        Fmi3Logger {
            callback,
            env,
            logging_on,
            enabled: vec![true; categories.len()],
            categories,
            worst: Cell::new(Status::Ok),
        }
    }

    fn category_index(&self, category: &str) -> Option<usize> {
        self.categories.iter().position(|c| *c == category)
    }

    fn status_category(status: Status) -> &'static str {
        match status {
            Status::Ok => "logCalls",
            Status::Warning => "logStatusWarning",
            Status::Discard => "logStatusDiscard",
            Status::Error => "logStatusError",
            Status::Fatal => "logStatusFatal",
        }
    }

    /// Logs under the standard category of `status`.
    pub fn status(&self, status: Status, message: &str) {
        self.log(status, Self::status_category(status), message);
    }

    fn emit(&self, status: Status, category: &str, message: &str) {
        let Some(cb) = self.callback else { return };
        let cat = c_string(category);
        let msg = c_string(message);
        // SAFETY: the master gave this callback and environment for this instance at
        // instantiation; both strings are NUL-terminated and alive for the call. FMI 3.0 passes
        // the message as plain text (no format string), so a '%' in it is harmless.
        unsafe { cb(self.env, ffi::status(status), cat.as_ptr(), msg.as_ptr()) }
    }
}

impl Logger for Fmi3Logger {
    fn enabled(&self, category: &str) -> bool {
        self.callback.is_some()
            && self.logging_on
            && self
                .category_index(category)
                .is_none_or(|i| self.enabled[i])
    }

    /// Warnings and worse always reach the master (a master that turned debug logging off still
    /// needs to know why a call failed); other messages only when their category is enabled.
    fn log(&self, status: Status, category: &str, message: &str) {
        if status > self.worst.get() {
            self.worst.set(status);
        }
        if status >= Status::Warning || self.enabled(category) {
            self.emit(status, category, message);
        }
    }
}

/// The result of a call: the status and, on failure, what to log.
pub type CallResult = Result<Status, ModelError>;

fn err(message: impl Into<String>) -> ModelError {
    ModelError::error("logStatusError", message)
}

/// The FMI 3.0 name of a table type, for messages (`fmi3GetFloat64`, …).
pub fn type_name(ty: Type) -> &'static str {
    match ty {
        Type::Real => "Float64",
        Type::Integer => "Int32",
        Type::Boolean => "Boolean",
        Type::String => "String",
    }
}

/// A saved FMU state: an exact image of the instance (see [`Instance::serialize`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SavedState {
    pub bytes: Vec<u8>,
}

/// Magic and format version at the head of a serialized state. Distinct from FMI 2.0's, so that a
/// state serialized by one version's FMU is refused by the other's with a clear message.
const STATE_MAGIC: &[u8; 8] = b"FJFMU3S1";

/// What `fmi3DoStep` reports besides its status.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    pub terminate_simulation: bool,
    pub last_successful_time: f64,
}

/// One FMI 3.0 Co-Simulation instance.
pub struct Instance {
    pub desc: &'static ModelDescription,
    model: Box<dyn Model>,
    values: Values,
    pub state: State,
    time: f64,
    stop_time: Option<f64>,
    terminate_requested: bool,
    pub log: Fmi3Logger,
    outputs_dirty: bool,
    params_dirty: bool,
    /// Strings returned by fmi3GetString stay valid until the next call on this instance.
    string_buffer: Vec<CString>,
}

impl Instance {
    pub fn new(desc: &'static ModelDescription, model: Box<dyn Model>, log: Fmi3Logger) -> Self {
        Instance {
            desc,
            model,
            values: Values::new(desc),
            state: State::Instantiated,
            time: desc.default_experiment.start_time,
            stop_time: None,
            terminate_requested: false,
            log,
            outputs_dirty: true,
            params_dirty: true,
            string_buffer: Vec::new(),
        }
    }

    /// Refuses a call outside its allowed states.
    pub fn check_state(&self, function: &str, allowed: u8) -> Result<(), ModelError> {
        if self.state as u8 & allowed != 0 {
            return Ok(());
        }
        Err(err(format!(
            "{function} is not allowed in state {:?} (FMI 3.0, section 4.2.5)",
            self.state
        )))
    }

    fn ctx(&mut self) -> (Context<'_>, &mut dyn Model) {
        (
            Context {
                time: self.time,
                values: &mut self.values,
                log: &self.log,
            },
            self.model.as_mut(),
        )
    }

    fn ensure_parameters(&mut self) -> Result<(), ModelError> {
        if self.params_dirty {
            let (mut ctx, model) = self.ctx();
            model.parameters_changed(&mut ctx)?;
            self.params_dirty = false;
            self.outputs_dirty = true;
        }
        Ok(())
    }

    fn ensure_outputs(&mut self) -> Result<(), ModelError> {
        self.ensure_parameters()?;
        if self.outputs_dirty {
            let (mut ctx, model) = self.ctx();
            model.update_outputs(&mut ctx)?;
            self.outputs_dirty = false;
        }
        Ok(())
    }

    fn unknown(&self, vr: Vr) -> ModelError {
        err(format!(
            "value reference {vr} is unknown to {} (valid: {VR_TIME} = time, {FIRST_VR}..={})",
            self.desc.model_name,
            self.desc.variables.len() as Vr + FIRST_VR - 1
        ))
    }

    /// The variable behind `vr`, if it exists and has type `ty`.
    fn variable(&self, vr: Vr, ty: Type) -> Result<&'static Variable, ModelError> {
        let desc = self.desc;
        let v = desc.variable(vr).ok_or_else(|| self.unknown(vr))?;
        if v.ty() != ty {
            return Err(err(format!(
                "`{}` (value reference {vr}) is a {}; use fmi3Get{1}/fmi3Set{1}",
                v.name,
                type_name(v.ty())
            )));
        }
        Ok(v)
    }

    /// Refuses a value reference for a type no variable of these models has (Float32, Int8, …,
    /// Binary, Clock): every one is unknown for that type.
    pub fn no_such_type(&self, vrs: &[Vr], ty: &str) -> CallResult {
        match vrs.first() {
            None => Ok(Status::Ok),
            Some(&vr) => {
                let what = match self.desc.variable(vr) {
                    Some(v) => format!(
                        "`{}` (value reference {vr}) is a {}; use fmi3Get{1}/fmi3Set{1}",
                        v.name,
                        type_name(v.ty())
                    ),
                    None if vr == VR_TIME => {
                        "value reference 0 is `time`, a Float64; use fmi3GetFloat64".to_owned()
                    }
                    None => self.unknown(vr).message,
                };
                Err(err(format!(
                    "{} has no {ty} variables: {what}",
                    self.desc.model_name
                )))
            }
        }
    }

    /// Checks FMI 3.0's `nValues` against the number of scalar value references.
    pub fn check_count(n_vrs: usize, n_values: usize) -> Result<(), ModelError> {
        if n_vrs != n_values {
            return Err(err(format!(
                "nValues = {n_values}, but {n_vrs} value references were given; every variable \
                 of this FMU is a scalar, so they must be equal"
            )));
        }
        Ok(())
    }

    /// Reads `vrs` of type `ty` through `read`, computing outputs first when needed. Value
    /// reference 0 reads the current time (Float64 only).
    pub fn get<T>(
        &mut self,
        vrs: &[Vr],
        ty: Type,
        out: &mut [T],
        read: impl Fn(&Values, Vr) -> T,
        time: impl Fn(f64) -> T,
    ) -> CallResult {
        let mut computed = false;
        for &vr in vrs {
            if vr == VR_TIME && ty == Type::Real {
                continue;
            }
            computed |= self.variable(vr, ty)?.is_computed();
        }
        // Parameters and inputs read back as set; anything computed needs valid parameters.
        if computed {
            self.ensure_outputs()?;
        }
        for (o, &vr) in out.iter_mut().zip(vrs) {
            *o = if vr == VR_TIME {
                time(self.time)
            } else {
                read(&self.values, vr)
            };
        }
        Ok(Status::Ok)
    }

    pub fn get_strings(&mut self, vrs: &[Vr]) -> Result<Vec<*const std::ffi::c_char>, ModelError> {
        let mut computed = false;
        for &vr in vrs {
            computed |= self.variable(vr, Type::String)?.is_computed();
        }
        if computed {
            self.ensure_outputs()?;
        }
        self.string_buffer = vrs
            .iter()
            .map(|&vr| c_string(self.values.string(vr)))
            .collect();
        Ok(self.string_buffer.iter().map(|s| s.as_ptr()).collect())
    }

    /// Checks that every `vr` may be written now, then writes them all (nothing is written when
    /// one is refused).
    pub fn set(
        &mut self,
        vrs: &[Vr],
        ty: Type,
        write: &dyn Fn(&mut Values, usize, Vr),
    ) -> CallResult {
        let initialized = !matches!(self.state, State::Instantiated | State::InitializationMode);
        let mut params = false;
        let mut inputs = false;
        for &vr in vrs {
            if vr == VR_TIME {
                return Err(err(
                    "value reference 0 is the independent variable `time`: the master sets it \
                     with fmi3EnterInitializationMode and fmi3DoStep, never directly",
                ));
            }
            let v = self.variable(vr, ty)?;
            let allowed = if initialized {
                v.settable_after_init()
            } else {
                v.settable_before_init()
            };
            if !allowed {
                let why = match (v.causality, v.variability) {
                    (Causality::Output | Causality::CalculatedParameter | Causality::Local, _) => {
                        "it is computed by the FMU (read it, do not write it)".to_owned()
                    }
                    (_, Variability::Fixed | Variability::Constant) => format!(
                        "it is a {} parameter: set it before fmi3ExitInitializationMode, or \
                         fmi3Reset the instance",
                        super::xml::variability_name(v.variability)
                    ),
                    _ => "the standard does not allow it in this state".to_owned(),
                };
                return Err(err(format!(
                    "cannot set `{}` (value reference {vr}) in state {:?}: {why}",
                    v.name, self.state
                )));
            }
            params |= v.causality == Causality::Parameter;
            inputs |= v.causality == Causality::Input;
        }
        let saved = (params && initialized).then(|| self.values.clone());
        for (i, &vr) in vrs.iter().enumerate() {
            write(&mut self.values, i, vr);
        }
        if inputs || params {
            self.outputs_dirty = true;
        }
        if params {
            self.params_dirty = true;
            // After initialization a tunable parameter takes effect now, and a refused one
            // leaves the instance as it was.
            if let Some(saved) = saved {
                if let Err(e) = self.ensure_parameters() {
                    self.values = saved;
                    self.params_dirty = true;
                    self.ensure_parameters()?;
                    return Err(e);
                }
            }
        }
        Ok(Status::Ok)
    }

    /// Refuses non-finite Float64s before [`Self::set`].
    pub fn set_float64s(&mut self, vrs: &[Vr], values: &[f64]) -> CallResult {
        for (&vr, &x) in vrs.iter().zip(values) {
            if !x.is_finite() {
                let name = self
                    .desc
                    .variable(vr)
                    .map_or("?".to_owned(), |v| v.name.clone());
                return Err(err(format!(
                    "`{name}` (value reference {vr}) = {x} is not finite; refused, the previous \
                     value is kept (check the sensor or the upstream FMU)"
                )));
            }
        }
        self.set(vrs, Type::Real, &|v, i, vr| v.set_real(vr, values[i]))
    }

    /// fmi3EnterInitializationMode: FMI 3.0 passes the experiment here (FMI 2.0's
    /// fmi2SetupExperiment).
    pub fn enter_initialization_mode(&mut self, start: f64, stop: Option<f64>) -> CallResult {
        if !start.is_finite() {
            return Err(err(format!("startTime = {start} is not finite")));
        }
        if let Some(stop) = stop {
            if stop.is_nan() || stop < start {
                return Err(err(format!(
                    "stopTime = {stop} is before startTime = {start}"
                )));
            }
        }
        self.time = start;
        self.stop_time = stop;
        self.outputs_dirty = true;
        self.state = State::InitializationMode;
        Ok(Status::Ok)
    }

    /// Leaves initialization for Step Mode (Co-Simulation without event mode).
    pub fn exit_initialization_mode(&mut self) -> CallResult {
        self.params_dirty = true;
        self.ensure_parameters()?;
        let (mut ctx, model) = self.ctx();
        model.exit_initialization(&mut ctx)?;
        self.outputs_dirty = true;
        self.state = State::StepMode;
        Ok(Status::Ok)
    }

    pub fn do_step(&mut self, current: f64, h: f64, report: &mut StepReport) -> CallResult {
        report.last_successful_time = self.time;
        report.terminate_simulation = self.terminate_requested;
        if !(h > 0.0 && h.is_finite()) {
            return Err(err(format!(
                "communicationStepSize = {h}: a step must be positive and finite"
            )));
        }
        let tol = TIME_TOLERANCE * self.time.abs().max(1.0);
        if !current.is_finite() || (current - self.time).abs() > tol {
            return Err(err(format!(
                "currentCommunicationPoint = {current}, but the FMU is at t = {}; step from \
                 there, or restore an FMU state saved at {current}",
                self.time
            )));
        }
        let end = self.time + h;
        if let Some(stop) = self.stop_time {
            if end > stop + TIME_TOLERANCE * stop.abs().max(1.0) {
                return Err(err(format!(
                    "a step to t = {end} passes stopTime = {stop} given in \
                     fmi3EnterInitializationMode"
                )));
            }
        }
        self.ensure_parameters()?;
        let (mut ctx, model) = self.ctx();
        let outcome = model.do_step(&mut ctx, h)?;
        self.time = end;
        self.outputs_dirty = true;
        report.last_successful_time = end;
        if outcome == StepOutcome::Terminate {
            self.terminate_requested = true;
            report.terminate_simulation = true;
            self.log.log(
                Status::Ok,
                "logCalls",
                &format!("t = {end}: the model asks to end the simulation (terminateSimulation)"),
            );
        }
        Ok(Status::Ok)
    }

    pub fn terminate(&mut self) -> CallResult {
        let (mut ctx, model) = self.ctx();
        let r = model.terminate(&mut ctx);
        self.state = State::Terminated;
        r.map(|_| Status::Ok)
    }

    pub fn reset(&mut self) -> CallResult {
        self.values.reset(self.desc);
        self.time = self.desc.default_experiment.start_time;
        self.stop_time = None;
        self.terminate_requested = false;
        self.outputs_dirty = true;
        self.params_dirty = true;
        let (mut ctx, model) = self.ctx();
        model.reset(&mut ctx)?;
        self.state = State::Instantiated;
        Ok(Status::Ok)
    }

    pub fn set_debug_logging(&mut self, on: bool, categories: &[&str]) -> CallResult {
        let mut enabled = vec![categories.is_empty(); self.log.categories.len()];
        for c in categories {
            match self.log.category_index(c) {
                Some(i) => enabled[i] = true,
                None => {
                    return Err(err(format!(
                        "log category `{c}` is not declared; declared: {}",
                        self.log.categories.join(", ")
                    )));
                }
            }
        }
        self.log.logging_on = on;
        self.log.enabled = enabled;
        Ok(Status::Ok)
    }

    pub fn get_output_derivatives(&mut self, vrs: &[Vr], orders: &[i32]) -> CallResult {
        let max = self.desc.capabilities.max_output_derivative_order;
        for (&vr, &order) in vrs.iter().zip(orders) {
            let v = self.variable(vr, Type::Real)?;
            if v.causality != Causality::Output || order < 1 || order as u32 > max {
                return Err(err(format!(
                    "derivative of order {order} of `{}` is not provided \
                     (maxOutputDerivativeOrder = {max}; use fmi3GetDirectionalDerivative for \
                     input sensitivities)",
                    v.name
                )));
            }
        }
        if vrs.is_empty() {
            return Ok(Status::Ok);
        }
        Err(err("no output derivatives are provided"))
    }

    /// The inputs an output depends on at the same communication point (`ModelStructure`), for
    /// fmi3GetNumberOfVariableDependencies / fmi3GetVariableDependencies.
    pub fn dependencies(&self, vr: Vr) -> Result<Vec<Vr>, ModelError> {
        let v = self.desc.variable(vr).ok_or_else(|| self.unknown(vr))?;
        if v.causality != Causality::Output {
            return Err(err(format!(
                "`{}` (value reference {vr}) is no output: dependencies are declared for outputs",
                v.name
            )));
        }
        Ok(match &v.depends_on {
            Some(d) => d.clone(),
            None => self
                .desc
                .variables
                .iter()
                .filter(|w| w.causality == Causality::Input)
                .map(|w| w.vr)
                .collect(),
        })
    }

    pub fn directional_derivative(
        &mut self,
        unknowns: &[Vr],
        knowns: &[Vr],
        seed: &[f64],
        sensitivity: &mut [f64],
    ) -> CallResult {
        if !self.desc.capabilities.provides_directional_derivative {
            return Err(err(
                "this FMU provides no directional derivatives (providesDirectionalDerivative is \
                 false)",
            ));
        }
        for &vr in unknowns {
            let v = self.variable(vr, Type::Real)?;
            if v.causality != Causality::Output {
                return Err(err(format!(
                    "unknown `{}` (value reference {vr}) is no output",
                    v.name
                )));
            }
        }
        for &vr in knowns {
            let v = self.variable(vr, Type::Real)?;
            if v.causality != Causality::Input {
                return Err(err(format!(
                    "known `{}` (value reference {vr}) is no input",
                    v.name
                )));
            }
        }
        if let Some(x) = seed.iter().find(|x| !x.is_finite()) {
            return Err(err(format!("seed = {x} is not finite")));
        }
        self.ensure_parameters()?;
        let (mut ctx, model) = self.ctx();
        model.directional_derivative(&mut ctx, unknowns, knowns, seed, sensitivity)?;
        Ok(Status::Ok)
    }

    /// An exact image: state machine, time, every value and the model's own state.
    pub fn serialize(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(1024);
        out.extend_from_slice(STATE_MAGIC);
        let guid = self.desc.guid.as_bytes();
        out.extend_from_slice(&(guid.len() as u32).to_le_bytes());
        out.extend_from_slice(guid);
        out.push(self.state as u8);
        out.extend_from_slice(&self.time.to_bits().to_le_bytes());
        out.push(self.stop_time.is_some() as u8);
        out.extend_from_slice(&self.stop_time.unwrap_or(0.0).to_bits().to_le_bytes());
        out.push(self.terminate_requested as u8);
        self.values.serialize(&mut out);
        let mut model = Vec::new();
        self.model.save_state(&mut model);
        out.extend_from_slice(&(model.len() as u32).to_le_bytes());
        out.extend_from_slice(&model);
        out
    }

    /// Checks a serialized image without applying it.
    pub fn check_serialized(&self, bytes: &[u8]) -> Result<(), ModelError> {
        self.parse(bytes).map(|_| ())
    }

    fn parse<'a>(&self, bytes: &'a [u8]) -> Result<Parsed<'a>, ModelError> {
        let bad = |why: String| err(format!("this FMU state cannot be restored: {why}"));
        let mut r = Reader::new(bytes);
        if r.bytes(8).map_err(bad)? != STATE_MAGIC {
            return Err(bad(
                "it was not serialized by this library's FMI 3.0 layer".into()
            ));
        }
        let n = r.u32().map_err(bad)? as usize;
        let guid = r.bytes(n).map_err(bad)?;
        if guid != self.desc.guid.as_bytes() {
            return Err(bad(format!(
                "it belongs to a model with instantiation token {}, this is {} ({})",
                String::from_utf8_lossy(guid),
                self.desc.model_name,
                self.desc.guid
            )));
        }
        let state = State::from_bits(r.bytes(1).map_err(bad)?[0])
            .ok_or_else(|| bad("unknown state".into()))?;
        let time = r.f64().map_err(bad)?;
        let has_stop = r.bytes(1).map_err(bad)?[0] != 0;
        let stop = r.f64().map_err(bad)?;
        let terminate_requested = r.bytes(1).map_err(bad)?[0] != 0;
        let mut values = Values::new(self.desc);
        values.deserialize(&mut r).map_err(bad)?;
        let n = r.u32().map_err(bad)? as usize;
        let model = r.bytes(n).map_err(bad)?;
        if !r.is_empty() {
            return Err(bad(format!("{} trailing bytes", r.remaining().len())));
        }
        Ok(Parsed {
            state,
            time,
            stop_time: has_stop.then_some(stop),
            terminate_requested,
            values,
            model,
        })
    }

    /// Restores an image written by [`Self::serialize`] (of this model).
    pub fn restore(&mut self, bytes: &[u8]) -> CallResult {
        let p = self.parse(bytes)?;
        let backup = (self.values.clone(), self.time);
        self.values = p.values;
        self.time = p.time;
        let restored = {
            let (mut ctx, model) = self.ctx();
            model.restore_state(&mut ctx, &mut Reader::new(p.model))
        };
        if let Err(e) = restored {
            (self.values, self.time) = backup;
            return Err(e);
        }
        self.state = p.state;
        self.stop_time = p.stop_time;
        self.terminate_requested = p.terminate_requested;
        self.params_dirty = false;
        self.outputs_dirty = true;
        Ok(Status::Ok)
    }

    /// Test hook: a panic inside a guarded entry point (see `ffi::flexjoint_fmi3_test_panic`).
    pub fn panic_for_test(&mut self) -> CallResult {
        panic!(
            "test hook: a deliberate panic inside {}",
            self.desc.model_name
        )
    }
}

/// A parsed serialized state.
struct Parsed<'a> {
    state: State,
    time: f64,
    stop_time: Option<f64>,
    terminate_requested: bool,
    values: Values,
    model: &'a [u8],
}
