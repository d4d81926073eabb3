//! What a model implements to become an FMU of this project: [`Model`], and the [`ModelEntry`]
//! that lists it. The FMI layer does everything else (state machine, argument and causality
//! checks, value store, logging, panics, FMU state, serialization) for FMI 2.0 and FMI 3.0 alike,
//! so nothing here names a version.

use super::table::{LogCategory, ModelDescription, Type, Value, Variable, Vr, FIRST_VR};
use std::fmt;
use std::sync::OnceLock;

/// The log categories every model declares (the layer logs under them; models may too).
pub mod category {
    use super::Status;
    pub const WARNING: &str = "logStatusWarning";
    pub const DISCARD: &str = "logStatusDiscard";
    pub const ERROR: &str = "logStatusError";
    pub const FATAL: &str = "logStatusFatal";
    pub const CALLS: &str = "logCalls";

    /// The category a message of this status is logged under by default.
    pub fn of_status(status: Status) -> &'static str {
        match status {
            Status::Ok => CALLS,
            Status::Warning => WARNING,
            Status::Discard => DISCARD,
            Status::Error => ERROR,
            Status::Fatal => FATAL,
        }
    }
}

/// The standard categories with their descriptions, for a model's table.
pub fn standard_log_categories() -> Vec<LogCategory> {
    let c = |name, description| LogCategory { name, description };
    vec![
        c(
            category::WARNING,
            "warnings: expected events a user should know of (a call that logs one stays OK)",
        ),
        c(category::DISCARD, "calls that return fmi2Discard"),
        c(
            category::ERROR,
            "calls that return fmi2Error: what was wrong and what to do",
        ),
        c(
            category::FATAL,
            "calls that return fmi2Fatal (a caught panic); free the instance",
        ),
        c(
            category::CALLS,
            "every FMI call with its arguments (verbose)",
        ),
    ]
}

/// A refused call: `Error` status, logged under `logStatusError`.
pub fn err(message: impl Into<String>) -> ModelError {
    ModelError::error(category::ERROR, message)
}

/// Makes a new instance of a model, with every variable at its start value.
pub type Instantiate = fn(&InstanceArgs<'_>, &dyn Logger) -> Result<Box<dyn Model>, ModelError>;

/// The [`Instantiate`] of a model that needs nothing from its arguments: a new instance is its
/// `Default` value.
pub fn instantiate_default<M: Model + Default + 'static>(
    _: &InstanceArgs<'_>,
    _: &dyn Logger,
) -> Result<Box<dyn Model>, ModelError> {
    Ok(Box::new(M::default()))
}

/// One model, as the list of a library's FMUs holds it (`crate::fmus::MODELS` for this project).
#[derive(Clone, Copy)]
pub struct ModelEntry {
    /// Its description, built once on first use and kept for the life of the process: for Rust
    /// callers (packaging, the runner, tests), which link the crate rather than load it.
    pub description: fn() -> &'static ModelDescription,
    /// Builds its table anew (unchecked: see [`ModelEntry::fresh_description`]).
    pub build: fn() -> ModelDescription,
    pub instantiate: Instantiate,
}

impl ModelEntry {
    /// A description of its own, for an instance to own. The exported functions keep nothing on
    /// the heap beyond the instances and FMU states they hand out: a master that unloads the
    /// library (fmpy does after every run) gets all of its memory back, which memory held by a
    /// static would never return.
    pub fn fresh_description(&self) -> ModelDescription {
        checked((self.build)())
    }
}

impl fmt::Debug for ModelEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ModelEntry")
            .field("model_identifier", &(self.description)().model_identifier)
            .finish()
    }
}

/// The model of `models` whose GUID (FMI 2.0) or instantiation token (FMI 3.0) this is.
pub fn by_guid<'a>(models: &'a [ModelEntry], guid: &str) -> Option<&'a ModelEntry> {
    models.iter().find(|m| (m.description)().guid == guid)
}

/// The same, with a fresh description of that model ([`ModelEntry::fresh_description`]).
pub fn fresh_by_guid<'a>(
    models: &'a [ModelEntry],
    guid: &str,
) -> Option<(&'a ModelEntry, ModelDescription)> {
    models.iter().find_map(|m| {
        let d = m.fresh_description();
        (d.guid == guid).then_some((m, d))
    })
}

/// Builds a model's description once and keeps it; for a model's `description` function:
///
/// ```ignore
/// pub fn description() -> &'static ModelDescription {
///     static CELL: OnceLock<ModelDescription> = OnceLock::new();
///     fmi::model::cached(&CELL, build_description)
/// }
/// ```
///
/// A malformed table is a bug of the binding that every test run catches, hence the panic (which
/// the call guard turns into a failed call, never an abort).
pub fn cached(
    cell: &'static OnceLock<ModelDescription>,
    build: fn() -> ModelDescription,
) -> &'static ModelDescription {
    cell.get_or_init(|| checked(build()))
}

fn checked(table: ModelDescription) -> ModelDescription {
    match table.finish() {
        Ok(d) => d,
        Err(e) => panic!("{e}"),
    }
}

/// Status of a call, in the vocabulary shared by FMI 2.0 and 3.0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Status {
    Ok,
    Warning,
    Discard,
    Error,
    Fatal,
}

/// Why a model call failed. `status` is what the master gets: `Discard` for a step that did not
/// complete but may be retried (HIL timeout), `Error` for a refused call after which the instance
/// is still usable through the calls the standard allows, `Fatal` when the instance is lost.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelError {
    pub status: Status,
    /// A category declared in the model description; the message is logged under it.
    pub category: &'static str,
    pub message: String,
}

impl ModelError {
    pub fn error(category: &'static str, message: impl Into<String>) -> Self {
        ModelError {
            status: Status::Error,
            category,
            message: message.into(),
        }
    }

    pub fn discard(category: &'static str, message: impl Into<String>) -> Self {
        ModelError {
            status: Status::Discard,
            category,
            message: message.into(),
        }
    }

    pub fn fatal(category: &'static str, message: impl Into<String>) -> Self {
        ModelError {
            status: Status::Fatal,
            category,
            message: message.into(),
        }
    }
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} [{}]: {}",
            self.category,
            self.status_name(),
            self.message
        )
    }
}

impl ModelError {
    fn status_name(&self) -> &'static str {
        match self.status {
            Status::Ok => "ok",
            Status::Warning => "warning",
            Status::Discard => "discard",
            Status::Error => "error",
            Status::Fatal => "fatal",
        }
    }
}

/// Where a model's log lines go: the master's logger, filtered by the categories it enabled.
pub trait Logger {
    /// Whether a message of this category would reach the master (skip building costly ones).
    fn enabled(&self, category: &str) -> bool;
    fn log(&self, status: Status, category: &str, message: &str);
}

/// A logger that drops everything (tests of a model outside an FMU).
#[derive(Debug, Default, Clone, Copy)]
pub struct NoLog;

impl Logger for NoLog {
    fn enabled(&self, _: &str) -> bool {
        false
    }
    fn log(&self, _: Status, _: &str, _: &str) {}
}

/// The values of every variable of one instance, indexed by value reference. The layer writes
/// the ones the master sets (after its checks); the model writes the ones it computes.
#[derive(Debug, Clone, PartialEq)]
pub struct Values {
    reals: Vec<f64>,
    integers: Vec<i32>,
    booleans: Vec<bool>,
    strings: Vec<String>,
}

impl Values {
    /// Every variable at its start value.
    pub fn new(desc: &ModelDescription) -> Self {
        let n = desc.variables.len() + FIRST_VR as usize;
        let mut v = Values {
            reals: vec![0.0; n],
            integers: vec![0; n],
            booleans: vec![false; n],
            strings: vec![String::new(); n],
        };
        for var in &desc.variables {
            v.set(var.vr, &var.start);
        }
        v
    }

    /// Resets the variables the master can set to their start values (fmi2Reset).
    pub fn reset(&mut self, desc: &ModelDescription) {
        *self = Values::new(desc);
    }

    pub fn real(&self, vr: Vr) -> f64 {
        self.reals[vr as usize]
    }
    pub fn set_real(&mut self, vr: Vr, x: f64) {
        self.reals[vr as usize] = x;
    }
    pub fn integer(&self, vr: Vr) -> i32 {
        self.integers[vr as usize]
    }
    pub fn set_integer(&mut self, vr: Vr, x: i32) {
        self.integers[vr as usize] = x;
    }
    pub fn boolean(&self, vr: Vr) -> bool {
        self.booleans[vr as usize]
    }
    pub fn set_boolean(&mut self, vr: Vr, x: bool) {
        self.booleans[vr as usize] = x;
    }
    pub fn string(&self, vr: Vr) -> &str {
        &self.strings[vr as usize]
    }
    pub fn set_string(&mut self, vr: Vr, x: &str) {
        x.clone_into(&mut self.strings[vr as usize]);
    }

    /// Two consecutive reals `[vr, vr + 1]` (the `x[1]`, `x[2]` pairs of docs/interface.md).
    pub fn real2(&self, vr: Vr) -> [f64; 2] {
        [self.real(vr), self.real(vr + 1)]
    }
    pub fn set_real2(&mut self, vr: Vr, x: [f64; 2]) {
        self.set_real(vr, x[0]);
        self.set_real(vr + 1, x[1]);
    }

    pub fn get(&self, var: &Variable) -> Value {
        match var.ty() {
            Type::Real => Value::Real(self.real(var.vr)),
            Type::Integer => Value::Integer(self.integer(var.vr)),
            Type::Boolean => Value::Boolean(self.boolean(var.vr)),
            Type::String => Value::String(self.string(var.vr).to_owned()),
        }
    }

    pub fn set(&mut self, vr: Vr, x: &Value) {
        match x {
            Value::Real(x) => self.set_real(vr, *x),
            Value::Integer(x) => self.set_integer(vr, *x),
            Value::Boolean(x) => self.set_boolean(vr, *x),
            Value::String(x) => self.set_string(vr, x),
        }
    }

    /// Appends an exact binary image (f64 bit patterns) to `out`.
    pub fn serialize(&self, out: &mut Vec<u8>) {
        let n = self.reals.len() as u32;
        out.extend_from_slice(&n.to_le_bytes());
        for x in &self.reals {
            out.extend_from_slice(&x.to_bits().to_le_bytes());
        }
        for x in &self.integers {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out.extend(self.booleans.iter().map(|&b| b as u8));
        for s in &self.strings {
            out.extend_from_slice(&(s.len() as u32).to_le_bytes());
            out.extend_from_slice(s.as_bytes());
        }
    }

    /// Reads what [`Self::serialize`] wrote, for a table of the same size.
    pub fn deserialize(&mut self, r: &mut Reader<'_>) -> Result<(), String> {
        let n = r.u32()? as usize;
        if n != self.reals.len() {
            return Err(format!(
                "the state holds {n} values, this model has {}",
                self.reals.len()
            ));
        }
        for x in &mut self.reals {
            *x = f64::from_bits(r.u64()?);
        }
        for x in &mut self.integers {
            *x = r.u32()? as i32;
        }
        for x in &mut self.booleans {
            *x = match r.bytes(1)?[0] {
                0 => false,
                1 => true,
                b => return Err(format!("byte {b} is no Boolean")),
            };
        }
        for s in &mut self.strings {
            let len = r.u32()? as usize;
            *s = std::str::from_utf8(r.bytes(len)?)
                .map_err(|e| format!("a String is not UTF-8: {e}"))?
                .to_owned();
        }
        Ok(())
    }
}

/// A cursor over a serialized state, for [`Model::restore_state`].
#[derive(Debug)]
pub struct Reader<'a> {
    data: &'a [u8],
}

impl<'a> Reader<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Reader { data }
    }
    pub fn bytes(&mut self, n: usize) -> Result<&'a [u8], String> {
        if self.data.len() < n {
            return Err("the serialized state is truncated".into());
        }
        let (a, b) = self.data.split_at(n);
        self.data = b;
        Ok(a)
    }
    pub fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.bytes(4)?.try_into().expect("4 bytes"),
        ))
    }
    pub fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(
            self.bytes(8)?.try_into().expect("8 bytes"),
        ))
    }
    pub fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_bits(self.u64()?))
    }
    pub fn remaining(&self) -> &'a [u8] {
        self.data
    }
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// What the layer passes to every model call.
pub struct Context<'a> {
    /// The current communication point (before the step, in [`Model::do_step`]).
    pub time: f64,
    pub values: &'a mut Values,
    pub log: &'a dyn Logger,
}

/// How a step ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// The step reached `t + h`.
    Complete,
    /// The model asks the master to end the simulation (e.g. a latched e-stop) after this step.
    Terminate,
}

/// Arguments of instantiation that a model may use.
#[derive(Debug, Clone)]
pub struct InstanceArgs<'a> {
    pub instance_name: &'a str,
    /// `fmuResourceLocation` (a `file:` URI), empty when the master gave none.
    pub resource_location: &'a str,
}

/// A model of this project, as the FMI layer drives it.
///
/// The layer guarantees, before calling any method: the call is allowed in the current state, every
/// value reference is valid and of the right type, only settable variables were written, and
/// `values` holds what the master set. Methods report problems by returning [`ModelError`] (the
/// layer logs the message and returns its status); a panic is caught by the layer and becomes
/// `Fatal` for the call.
pub trait Model: Send {
    /// Parameters were written since the last call (always called once before leaving
    /// initialization mode, and lazily before outputs, steps or derivatives are needed).
    /// Validate and rebuild what depends on them; a refusal names the parameter and what to do.
    /// In step mode only tunable parameters can have changed, and on a refusal the layer restores
    /// their previous values.
    fn parameters_changed(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError>;

    /// Leaving initialization mode: parameters are valid (see above); set up the internal state.
    fn exit_initialization(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let _ = ctx;
        Ok(())
    }

    /// Writes the outputs at `ctx.time` from the inputs, parameters and internal state into
    /// `ctx.values`. Called lazily when the master reads a computed variable after a change.
    fn update_outputs(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError>;

    /// Advances from `ctx.time` to `ctx.time + h` (h > 0, checked). Outputs are recomputed
    /// afterwards by [`Self::update_outputs`] at the new time.
    fn do_step(&mut self, ctx: &mut Context<'_>, h: f64) -> Result<StepOutcome, ModelError>;

    /// `order`-th time derivative of Real input `vr` (FMI 2.0 `fmi2SetRealInputDerivatives`).
    /// Models that accept them declare `can_interpolate_inputs`.
    fn set_input_derivative(
        &mut self,
        ctx: &mut Context<'_>,
        vr: Vr,
        order: i32,
        value: f64,
    ) -> Result<(), ModelError> {
        let _ = (ctx, value);
        Err(err(format!(
            "this model takes no input derivatives (value reference {vr}, order {order})"
        )))
    }

    /// Directional derivative `dv_unknown = (∂unknowns/∂knowns) dv_known` at the current point.
    /// The layer has checked that the knowns are Real inputs and the unknowns Real outputs.
    fn directional_derivative(
        &mut self,
        ctx: &mut Context<'_>,
        unknowns: &[Vr],
        knowns: &[Vr],
        dv_known: &[f64],
        dv_unknown: &mut [f64],
    ) -> Result<(), ModelError> {
        let _ = (ctx, unknowns, knowns, dv_known, dv_unknown);
        Err(err("this model provides no directional derivatives"))
    }

    /// Appends the internal state that is not in [`Values`] (integrator state, counters), exactly.
    fn save_state(&self, out: &mut Vec<u8>) {
        let _ = out;
    }

    /// Restores what [`Self::save_state`] wrote; `ctx.values` already holds the saved values.
    /// Check the whole image before changing anything where you can; if this returns an error
    /// anyway, the layer restores the model from an image of itself taken before the call, so
    /// `save_state` followed by `restore_state` must always succeed.
    fn restore_state(
        &mut self,
        ctx: &mut Context<'_>,
        r: &mut Reader<'_>,
    ) -> Result<(), ModelError>;

    /// Back to the state right after instantiation (`values` are already at their starts).
    fn reset(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError>;

    /// The simulation ends; release external resources (sockets) here rather than in `Drop` if
    /// their release can fail.
    fn terminate(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let _ = ctx;
        Ok(())
    }
}
