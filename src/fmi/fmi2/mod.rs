//! FMI 2.0 Co-Simulation: the instance state machine and every check of the standard, in safe
//! Rust. [`ffi`] converts the C arguments and calls into here; nothing below touches a raw
//! pointer except the logger callback.
//!
//! The allowed states of each function follow the Reference FMUs' per-function masks (FMI 2.0
//! section 4.2.4, Co-Simulation only). Departures, each deliberate:
//! - argument errors (bad value reference, wrong causality, null pointer, step at the wrong point)
//!   return `fmi2Error` but leave the instance in its state, so a master that logs and goes on
//!   can; a model's `Fatal` or a caught panic moves it to the fatal state, where only
//!   `fmi2FreeInstance` is accepted;
//! - `fmi2DoStep` never returns `fmi2Pending` (steps are synchronous), so `fmi2CancelStep` and
//!   the pending-status queries always report that there is nothing pending.

pub mod ffi;

use super::model::{Context, Logger, Model, ModelError, Reader, Status, StepOutcome, Values};
use super::table::{Causality, ModelDescription, Type, Variability, Vr};
use std::cell::Cell;
use std::ffi::{c_void, CString};

/// The FMI 2.0 states a Co-Simulation slave can be in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum State {
    Instantiated = 1 << 0,
    InitializationMode = 1 << 1,
    StepComplete = 1 << 2,
    StepFailed = 1 << 3,
    StepCanceled = 1 << 4,
    Terminated = 1 << 5,
    Error = 1 << 6,
    Fatal = 1 << 7,
}

impl State {
    fn from_bits(b: u8) -> Option<State> {
        [
            State::Instantiated,
            State::InitializationMode,
            State::StepComplete,
            State::StepFailed,
            State::StepCanceled,
            State::Terminated,
            State::Error,
            State::Fatal,
        ]
        .into_iter()
        .find(|s| *s as u8 == b)
    }
}

/// Sets of states in which a function may be called.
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
    pub const SET_DEBUG_LOGGING: u8 = m(&[
        S::Instantiated,
        S::InitializationMode,
        S::StepComplete,
        S::StepFailed,
        S::StepCanceled,
        S::Terminated,
        S::Error,
    ]);
    pub const SETUP_EXPERIMENT: u8 = m(&[S::Instantiated]);
    pub const ENTER_INITIALIZATION_MODE: u8 = m(&[S::Instantiated]);
    pub const EXIT_INITIALIZATION_MODE: u8 = m(&[S::InitializationMode]);
    pub const TERMINATE: u8 = m(&[S::StepComplete, S::StepFailed]);
    pub const RESET: u8 = m(&[
        S::Instantiated,
        S::InitializationMode,
        S::StepComplete,
        S::StepFailed,
        S::StepCanceled,
        S::Terminated,
        S::Error,
    ]);
    pub const GET: u8 = m(&[
        S::InitializationMode,
        S::StepComplete,
        S::StepFailed,
        S::StepCanceled,
        S::Terminated,
        S::Error,
    ]);
    pub const SET_REAL: u8 = m(&[S::Instantiated, S::InitializationMode, S::StepComplete]);
    pub const SET_OTHER: u8 = SET_REAL;
    pub const FMU_STATE: u8 = RESET;
    pub const DIRECTIONAL_DERIVATIVE: u8 = GET;
    pub const SET_REAL_INPUT_DERIVATIVES: u8 =
        m(&[S::Instantiated, S::InitializationMode, S::StepComplete]);
    pub const GET_REAL_OUTPUT_DERIVATIVES: u8 = m(&[
        S::StepComplete,
        S::StepFailed,
        S::StepCanceled,
        S::Terminated,
        S::Error,
    ]);
    pub const DO_STEP: u8 = m(&[S::StepComplete]);
    pub const CANCEL_STEP: u8 = 0;
    pub const GET_STATUS: u8 = m(&[S::StepComplete, S::StepFailed, S::Terminated]);
}

/// The relative tolerance on a communication point: masters that compute t as `t0 + n h` instead
/// of summing `t += h` land within a few ulps of the FMU's own sum.
const TIME_TOLERANCE: f64 = 1e-9;

/// The logger of one instance: the master's callback, filtered by its debug-logging settings.
pub struct Fmi2Logger {
    callback: fmi_sys::fmi2::fmi2CallbackLogger,
    env: *mut c_void,
    name: CString,
    logging_on: bool,
    /// Categories enabled by fmi2SetDebugLogging, as indices into the model's categories.
    enabled: Vec<bool>,
    categories: Vec<CString>,
    /// The worst status logged during the current call (a warning makes the call return
    /// fmi2Warning).
    worst: Cell<Status>,
}

// SAFETY: `env` is the master's opaque environment pointer, only passed back to the master's own
// callback; FMI 2.0 lets a master call an instance from any thread as long as calls to one
// instance do not overlap, and the instance (with its logger) moves with those calls.
unsafe impl Send for Fmi2Logger {}

fn c_string(s: &str) -> CString {
    CString::new(s.replace('\0', "\u{fffd}")).expect("NULs were replaced")
}

impl Fmi2Logger {
    pub fn new(
        callback: fmi_sys::fmi2::fmi2CallbackLogger,
        env: *mut c_void,
        instance_name: &str,
        logging_on: bool,
        desc: Option<&ModelDescription>,
    ) -> Self {
        let categories: Vec<CString> = match desc {
            Some(d) => d.log_categories.iter().map(|c| c_string(c.name)).collect(),
            None => Vec::new(),
        };
        Fmi2Logger {
            callback,
            env,
            name: c_string(instance_name),
            logging_on,
            enabled: vec![true; categories.len()],
            categories,
            worst: Cell::new(Status::Ok),
        }
    }

    fn category_index(&self, category: &str) -> Option<usize> {
        self.categories
            .iter()
            .position(|c| c.as_bytes() == category.as_bytes())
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
        let st = ffi::status(status);
        // SAFETY: the master gave this callback for this instance at instantiation; every
        // pointer passed is a NUL-terminated string alive for the duration of the call, and the
        // message goes through "%s" so that a '%' in it is not read as a conversion.
        unsafe {
            cb(
                self.env,
                self.name.as_ptr(),
                st,
                cat.as_ptr(),
                c"%s".as_ptr(),
                msg.as_ptr(),
            );
        }
    }
}

impl Logger for Fmi2Logger {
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

/// A saved FMU state: an exact image of the instance (see [`Instance::serialize`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SavedState {
    pub bytes: Vec<u8>,
}

/// Magic and format version at the head of a serialized state.
const STATE_MAGIC: &[u8; 8] = b"FJFMU2S1";

/// One FMI 2.0 Co-Simulation instance.
pub struct Instance {
    pub desc: &'static ModelDescription,
    model: Box<dyn Model>,
    values: Values,
    pub state: State,
    time: f64,
    stop_time: Option<f64>,
    last_successful_time: f64,
    terminate_requested: bool,
    pub log: Fmi2Logger,
    outputs_dirty: bool,
    params_dirty: bool,
    /// Strings returned by fmi2GetString stay valid until the next call on this instance.
    string_buffer: Vec<CString>,
}

impl Instance {
    pub fn new(desc: &'static ModelDescription, model: Box<dyn Model>, log: Fmi2Logger) -> Self {
        Instance {
            desc,
            model,
            values: Values::new(desc),
            state: State::Instantiated,
            time: desc.default_experiment.start_time,
            stop_time: None,
            last_successful_time: desc.default_experiment.start_time,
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
            "{function} is not allowed in state {:?} (FMI 2.0, section 4.2.4)",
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

    /// The variable behind `vr`, if it exists and has type `ty`.
    fn variable(&self, vr: Vr, ty: Type) -> Result<&'static super::table::Variable, ModelError> {
        let desc = self.desc;
        let v = desc.variable(vr).ok_or_else(|| {
            err(format!(
                "value reference {vr} is unknown to {} (valid: {}..={})",
                desc.model_name,
                super::table::FIRST_VR,
                desc.variables.len() as Vr + super::table::FIRST_VR - 1
            ))
        })?;
        if v.ty() != ty {
            return Err(err(format!(
                "`{}` (value reference {vr}) is a {}; use fmi2Get{1}/fmi2Set{1}",
                v.name,
                v.ty().fmi2_name()
            )));
        }
        Ok(v)
    }

    /// Reads `vrs` of type `ty` through `read`, computing outputs first when needed.
    pub fn get<T>(
        &mut self,
        vrs: &[Vr],
        ty: Type,
        out: &mut [T],
        read: impl Fn(&Values, Vr) -> T,
    ) -> CallResult {
        let mut computed = false;
        for &vr in vrs {
            computed |= self.variable(vr, ty)?.is_computed();
        }
        // Parameters and inputs read back as set; anything computed needs valid parameters.
        if computed {
            self.ensure_outputs()?;
        }
        for (o, &vr) in out.iter_mut().zip(vrs) {
            *o = read(&self.values, vr);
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

    /// Checks that every `vr` may be written now with the given values, then writes them all
    /// (nothing is written when one is refused).
    pub fn set(
        &mut self,
        vrs: &[Vr],
        ty: Type,
        write: &dyn Fn(&mut Values, usize, Vr),
    ) -> CallResult
where {
        let initialized = !matches!(self.state, State::Instantiated | State::InitializationMode);
        let mut params = false;
        let mut inputs = false;
        for &vr in vrs {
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
                        "it is a {} parameter: set it before fmi2ExitInitializationMode, or \
                         fmi2Reset the instance",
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

    /// Refuses non-finite Reals before [`Self::set`].
    pub fn set_reals(&mut self, vrs: &[Vr], values: &[f64]) -> CallResult {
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

    pub fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> CallResult {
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
        self.last_successful_time = start;
        self.stop_time = stop;
        self.outputs_dirty = true;
        Ok(Status::Ok)
    }

    pub fn enter_initialization_mode(&mut self) -> CallResult {
        self.state = State::InitializationMode;
        Ok(Status::Ok)
    }

    pub fn exit_initialization_mode(&mut self) -> CallResult {
        self.params_dirty = true;
        self.ensure_parameters()?;
        let (mut ctx, model) = self.ctx();
        model.exit_initialization(&mut ctx)?;
        self.outputs_dirty = true;
        self.state = State::StepComplete;
        Ok(Status::Ok)
    }

    pub fn do_step(&mut self, current: f64, h: f64) -> CallResult {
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
                    "a step to t = {end} passes stopTime = {stop} given in fmi2SetupExperiment"
                )));
            }
        }
        self.ensure_parameters()?;
        let (mut ctx, model) = self.ctx();
        match model.do_step(&mut ctx, h) {
            Ok(outcome) => {
                self.time = end;
                self.last_successful_time = end;
                self.outputs_dirty = true;
                if outcome == StepOutcome::Terminate {
                    self.terminate_requested = true;
                    self.log.status(
                        Status::Discard,
                        &format!("t = {end}: the model asks to end the simulation"),
                    );
                    self.state = State::StepFailed;
                    return Ok(Status::Discard);
                }
                Ok(Status::Ok)
            }
            Err(e) if e.status == Status::Discard => {
                self.state = State::StepFailed;
                Err(e)
            }
            Err(e) => Err(e),
        }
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
        self.last_successful_time = self.time;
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
                    let known: Vec<&str> =
                        self.desc.log_categories.iter().map(|c| c.name).collect();
                    return Err(err(format!(
                        "log category `{c}` is not declared; declared: {}",
                        known.join(", ")
                    )));
                }
            }
        }
        self.log.logging_on = on;
        self.log.enabled = enabled;
        Ok(Status::Ok)
    }

    pub fn set_real_input_derivatives(
        &mut self,
        vrs: &[Vr],
        orders: &[i32],
        values: &[f64],
    ) -> CallResult {
        if !self.desc.capabilities.can_interpolate_inputs {
            return Err(err(
                "this FMU takes no input derivatives (canInterpolateInputs is false)",
            ));
        }
        for (&vr, &order) in vrs.iter().zip(orders) {
            let v = self.variable(vr, Type::Real)?;
            if v.causality != Causality::Input {
                return Err(err(format!(
                    "`{}` (value reference {vr}) is no input: derivatives are for inputs",
                    v.name
                )));
            }
            if order < 1 {
                return Err(err(format!(
                    "derivative order {order} of `{}` is < 1",
                    v.name
                )));
            }
        }
        if let Some((&vr, x)) = vrs.iter().zip(values).find(|(_, x)| !x.is_finite()) {
            return Err(err(format!(
                "derivative of value reference {vr} = {x} is not finite; refused"
            )));
        }
        for ((&vr, &order), &x) in vrs.iter().zip(orders).zip(values) {
            let (mut ctx, model) = self.ctx();
            model.set_input_derivative(&mut ctx, vr, order, x)?;
        }
        self.outputs_dirty = true;
        Ok(Status::Ok)
    }

    pub fn get_real_output_derivatives(&mut self, vrs: &[Vr], orders: &[i32]) -> CallResult {
        for (&vr, &order) in vrs.iter().zip(orders) {
            let v = self.variable(vr, Type::Real)?;
            let max = self.desc.capabilities.max_output_derivative_order;
            if v.causality != Causality::Output || order < 1 || order as u32 > max {
                return Err(err(format!(
                    "derivative of order {order} of `{}` is not provided \
                     (maxOutputDerivativeOrder = {max}; use fmi2GetDirectionalDerivative for \
                     input sensitivities)",
                    v.name
                )));
            }
        }
        Err(err("no output derivatives are provided"))
    }

    pub fn directional_derivative(
        &mut self,
        unknowns: &[Vr],
        knowns: &[Vr],
        dv_known: &[f64],
        dv_unknown: &mut [f64],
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
        if let Some(x) = dv_known.iter().find(|x| !x.is_finite()) {
            return Err(err(format!("seed dvKnown = {x} is not finite")));
        }
        self.ensure_parameters()?;
        let (mut ctx, model) = self.ctx();
        model.directional_derivative(&mut ctx, unknowns, knowns, dv_known, dv_unknown)?;
        Ok(Status::Ok)
    }

    pub fn last_successful_time(&self) -> f64 {
        self.last_successful_time
    }

    pub fn terminate_requested(&self) -> bool {
        self.terminate_requested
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
        out.extend_from_slice(&self.last_successful_time.to_bits().to_le_bytes());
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

    #[allow(clippy::type_complexity)]
    fn parse<'a>(
        &self,
        bytes: &'a [u8],
    ) -> Result<(State, f64, f64, Option<f64>, bool, Values, &'a [u8]), ModelError> {
        let bad = |why: String| err(format!("this FMU state cannot be restored: {why}"));
        let mut r = Reader::new(bytes);
        if r.bytes(8).map_err(bad)? != STATE_MAGIC {
            return Err(bad(
                "it was not serialized by this library's FMI 2.0 layer".into()
            ));
        }
        let n = r.u32().map_err(bad)? as usize;
        let guid = r.bytes(n).map_err(bad)?;
        if guid != self.desc.guid.as_bytes() {
            return Err(bad(format!(
                "it belongs to a model with GUID {}, this is {} ({})",
                String::from_utf8_lossy(guid),
                self.desc.model_name,
                self.desc.guid
            )));
        }
        let state = State::from_bits(r.bytes(1).map_err(bad)?[0])
            .ok_or_else(|| bad("unknown state".into()))?;
        let time = r.f64().map_err(bad)?;
        let last = r.f64().map_err(bad)?;
        let has_stop = r.bytes(1).map_err(bad)?[0] != 0;
        let stop = r.f64().map_err(bad)?;
        let term = r.bytes(1).map_err(bad)?[0] != 0;
        let mut values = Values::new(self.desc);
        values.deserialize(&mut r).map_err(bad)?;
        let n = r.u32().map_err(bad)? as usize;
        let model = r.bytes(n).map_err(bad)?;
        if !r.is_empty() {
            return Err(bad(format!("{} trailing bytes", r.remaining().len())));
        }
        Ok((
            state,
            time,
            last,
            has_stop.then_some(stop),
            term,
            values,
            model,
        ))
    }

    /// Restores an image written by [`Self::serialize`] (of this model).
    pub fn restore(&mut self, bytes: &[u8]) -> CallResult {
        let (state, time, last, stop, term, values, model_bytes) = self.parse(bytes)?;
        let backup = (self.values.clone(), self.time);
        self.values = values;
        self.time = time;
        let restored = {
            let (mut ctx, model) = self.ctx();
            model.restore_state(&mut ctx, &mut Reader::new(model_bytes))
        };
        if let Err(e) = restored {
            (self.values, self.time) = backup;
            return Err(e);
        }
        self.state = state;
        self.last_successful_time = last;
        self.stop_time = stop;
        self.terminate_requested = term;
        self.params_dirty = false;
        self.outputs_dirty = true;
        Ok(Status::Ok)
    }

    /// Test hook: a panic inside a guarded entry point (see `ffi::flexjoint_fmi2_test_panic`).
    pub fn panic_for_test(&mut self) -> CallResult {
        panic!(
            "test hook: a deliberate panic inside {}",
            self.desc.model_name
        )
    }
}
