//! One Co-Simulation instance, for FMI 2.0 and FMI 3.0 alike: the state machine, every check the
//! standard asks for (value references, types, causality, variability, finite values, step
//! points), the value store with its lazy outputs, tunable parameters that roll back when
//! refused, and the exact FMU-state image. Safe Rust only; `crate::abi` converts the C arguments
//! and calls in here.
//!
//! What differs between the versions is data on [`Version`] ([`super::fmi2::Fmi2`],
//! [`super::fmi3::Fmi3`]): the states and their masks, the words of the messages, the magic of the
//! state image, the `time` variable of FMI 3.0, and how a step that ends the simulation is
//! reported.

use super::log::Log;
use super::model::{err, Context, Model, ModelError, Reader, Status, StepOutcome, Values};
use super::states::States;
use super::table::{Causality, ModelDescription, Type, Variability, Variable, Vr, FIRST_VR};
use std::ffi::{c_char, CString};

/// An FMI version, as data and small hooks for [`Instance`].
pub trait Version: 'static {
    type State: States;
    /// "FMI 2.0", for messages.
    const NAME: &'static str;
    /// The prefix of the standard's function names ("fmi2").
    const PREFIX: &'static str;
    /// Where the standard lists the allowed states, for messages.
    const STATES_SECTION: &'static str;
    /// What the standard calls the model's token: GUID or instantiation token.
    const TOKEN: &'static str;
    /// The function that gives the experiment's start and stop time.
    const SETUP: &'static str;
    /// How the standard spells "FMU state" in its capability flags.
    const FMU_STATE_WORD: &'static str;
    /// The name of a directional derivative's seed, for messages.
    const SEED: &'static str;
    /// The names of the value-reference and value arrays of gets and sets, for messages.
    const VR_ARRAY: &'static str;
    const VALUE_ARRAY: &'static str;
    const INSTANTIATED: Self::State;
    const INITIALIZATION_MODE: Self::State;
    /// Where the instance is between steps.
    const STEP_MODE: Self::State;
    /// Where a step that did not complete leaves the instance (FMI 2.0); None: it stays in
    /// [`Self::STEP_MODE`] at the last successful time (FMI 3.0).
    const STEP_FAILED: Option<Self::State>;
    const TERMINATED: Self::State;
    const FATAL: Self::State;
    /// Magic and format version at the head of a serialized state; distinct per version, so
    /// that one version's state is refused by the other's FMU with a clear message.
    const STATE_MAGIC: &'static [u8; 8];
    /// Whether the state image carries the last successful time (FMI 2.0's does).
    const IMAGE_HAS_LAST_SUCCESSFUL_TIME: bool;
    /// The value reference of the independent variable `time`, if the version has one.
    const TIME_VR: Option<Vr>;
    /// What a step that ends the simulation returns (FMI 2.0: Discard; FMI 3.0: OK with
    /// `terminateSimulation`), and what the log line adds.
    const TERMINATE_STATUS: Status;
    const TERMINATE_NOTE: &'static str;

    /// The version's name of a table type (`Real` / `Float64`), for messages.
    fn type_name(t: Type) -> &'static str;
}

/// The relative tolerance on a communication point: masters that compute t as `t0 + n h` instead
/// of summing `t += h` land within a few ulps of the FMU's own sum.
const TIME_TOLERANCE: f64 = 1e-9;

/// The result of a call: the status and, on failure, what to log.
pub type CallResult = Result<Status, ModelError>;

/// Checks FMI 3.0's `nValues` against the number of scalar value references.
pub fn check_count(n_vrs: usize, n_values: usize) -> Result<(), ModelError> {
    if n_vrs != n_values {
        return Err(err(format!(
            "nValues = {n_values}, but {n_vrs} value references were given; every variable of \
             this FMU is a scalar, so they must be equal"
        )));
    }
    Ok(())
}

/// A saved FMU state: an exact image of the instance (see [`Instance::serialize`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SavedState {
    pub bytes: Vec<u8>,
}

/// What a step reports besides its status (FMI 3.0's `fmi3DoStep` out-arguments; FMI 2.0 asks
/// for them with `fmi2GetRealStatus` and `fmi2GetBooleanStatus`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    pub terminate_simulation: bool,
    pub last_successful_time: f64,
}

/// `s` as a C string, a NUL inside it replaced by U+FFFD (a C string ends at its first NUL).
pub fn c_string(s: &str) -> CString {
    CString::new(s.replace('\0', "\u{fffd}")).expect("NULs were replaced")
}

/// One Co-Simulation instance of version `V`.
pub struct Instance<V: Version> {
    pub desc: Box<ModelDescription>,
    model: Box<dyn Model>,
    values: Values,
    pub state: V::State,
    time: f64,
    stop_time: Option<f64>,
    last_successful_time: f64,
    terminate_requested: bool,
    pub log: Log,
    outputs_dirty: bool,
    params_dirty: bool,
    /// Strings returned by fmiXGetString stay valid until the next call on this instance.
    string_buffer: Vec<CString>,
}

impl<V: Version> Instance<V> {
    pub fn new(desc: ModelDescription, model: Box<dyn Model>, log: Log) -> Self {
        Instance {
            model,
            values: Values::new(&desc),
            state: V::INSTANTIATED,
            time: desc.default_experiment.start_time,
            stop_time: None,
            last_successful_time: desc.default_experiment.start_time,
            desc: Box::new(desc),
            terminate_requested: false,
            log,
            outputs_dirty: true,
            params_dirty: true,
            string_buffer: Vec::new(),
        }
    }

    /// Refuses a call outside its allowed states.
    pub fn check_state(&self, function: &str, allowed: u8) -> Result<(), ModelError> {
        if self.state.bit() & allowed != 0 {
            return Ok(());
        }
        // In initialization mode the likely cause is an exit that failed: say so, since a master
        // that saw the failure believes the instance has left initialization.
        let why = if self.state == V::INITIALIZATION_MODE {
            format!(
                "; {}ExitInitializationMode has not completed, so the instance is still \
                 initializing",
                V::PREFIX
            )
        } else {
            String::new()
        };
        Err(err(format!(
            "{function} is not allowed in state {:?} ({}, {}){why}",
            self.state,
            V::NAME,
            V::STATES_SECTION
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
        let time = V::TIME_VR.map_or(String::new(), |t| format!("{t} = time, "));
        err(format!(
            "value reference {vr} is unknown to {} (valid: {time}{FIRST_VR}..={})",
            self.desc.model_name,
            self.desc.variables.len() as Vr + FIRST_VR - 1
        ))
    }

    fn wrong_type(v: &Variable) -> ModelError {
        err(format!(
            "`{}` (value reference {}) is a {}; use {3}Get{2}/{3}Set{2}",
            v.name,
            v.vr,
            V::type_name(v.ty()),
            V::PREFIX
        ))
    }

    /// The variable behind `vr`, if it exists and has type `ty`.
    fn variable(&self, vr: Vr, ty: Type) -> Result<&Variable, ModelError> {
        let v = self.desc.variable(vr).ok_or_else(|| self.unknown(vr))?;
        if v.ty() != ty {
            return Err(Self::wrong_type(v));
        }
        Ok(v)
    }

    /// Refuses a value reference for a type no variable of the model has (FMI 3.0's Float32,
    /// Int8, …, Binary, Clock): every one is unknown for that type.
    pub fn no_such_type(&self, vrs: &[Vr], ty: &str) -> CallResult {
        let Some(&vr) = vrs.first() else {
            return Ok(Status::Ok);
        };
        let what = match self.desc.variable(vr) {
            Some(v) => Self::wrong_type(v).message,
            None if Some(vr) == V::TIME_VR => format!(
                "value reference {vr} is `time`, a Float64; use {}GetFloat64",
                V::PREFIX
            ),
            None => self.unknown(vr).message,
        };
        Err(err(format!(
            "{} has no {ty} variables: {what}",
            self.desc.model_name
        )))
    }

    /// Computes the outputs first when any of `vrs` is computed: parameters and inputs read back
    /// as set, anything computed needs valid parameters.
    fn prepare_read(&mut self, vrs: &[Vr], ty: Type) -> Result<(), ModelError> {
        let mut computed = false;
        for &vr in vrs {
            if ty == Type::Real && Some(vr) == V::TIME_VR {
                continue;
            }
            computed |= self.variable(vr, ty)?.is_computed();
        }
        if computed {
            self.ensure_outputs()?;
        }
        Ok(())
    }

    /// Reads Reals (FMI 3.0: Float64s, with `time`).
    pub fn get_reals(&mut self, vrs: &[Vr], out: &mut [f64]) -> CallResult {
        self.prepare_read(vrs, Type::Real)?;
        for (o, &vr) in out.iter_mut().zip(vrs) {
            *o = if Some(vr) == V::TIME_VR {
                self.time
            } else {
                self.values.real(vr)
            };
        }
        Ok(Status::Ok)
    }

    /// Reads `vrs` of type `ty` (not Real) through `read`.
    fn get<T>(
        &mut self,
        vrs: &[Vr],
        ty: Type,
        out: &mut [T],
        read: impl Fn(&Values, Vr) -> T,
    ) -> CallResult {
        self.prepare_read(vrs, ty)?;
        for (o, &vr) in out.iter_mut().zip(vrs) {
            *o = read(&self.values, vr);
        }
        Ok(Status::Ok)
    }

    pub fn get_integers(&mut self, vrs: &[Vr], out: &mut [i32]) -> CallResult {
        self.get(vrs, Type::Integer, out, Values::integer)
    }

    /// Reads Booleans as the C type of the version (`int` in FMI 2.0, `bool` in FMI 3.0).
    pub fn get_booleans<T: From<bool>>(&mut self, vrs: &[Vr], out: &mut [T]) -> CallResult {
        self.get(vrs, Type::Boolean, out, |v, vr| T::from(v.boolean(vr)))
    }

    /// Reads Strings; the pointers stay valid until the next call on this instance (they point
    /// into its string buffer), as the standard requires.
    pub fn get_strings(&mut self, vrs: &[Vr], out: &mut [*const c_char]) -> CallResult {
        self.prepare_read(vrs, Type::String)?;
        self.string_buffer = vrs
            .iter()
            .map(|&vr| c_string(self.values.string(vr)))
            .collect();
        for (o, s) in out.iter_mut().zip(&self.string_buffer) {
            *o = s.as_ptr();
        }
        Ok(Status::Ok)
    }

    /// Checks that every `vr` may be written now with the given values, then writes them all
    /// (nothing is written when one is refused).
    fn set(&mut self, vrs: &[Vr], ty: Type, write: &dyn Fn(&mut Values, usize, Vr)) -> CallResult {
        let initialized = self.state != V::INSTANTIATED && self.state != V::INITIALIZATION_MODE;
        let mut params = false;
        let mut inputs = false;
        for &vr in vrs {
            if Some(vr) == V::TIME_VR {
                return Err(err(format!(
                    "value reference {vr} is the independent variable `time`: the master sets it \
                     with {}EnterInitializationMode and {0}DoStep, never directly",
                    V::PREFIX
                )));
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
                        "it is a {} parameter: set it before {1}ExitInitializationMode, or \
                         {1}Reset the instance",
                        super::xml::variability_name(v.variability),
                        V::PREFIX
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

    pub fn set_integers(&mut self, vrs: &[Vr], values: &[i32]) -> CallResult {
        self.set(vrs, Type::Integer, &|v, i, vr| v.set_integer(vr, values[i]))
    }

    /// Writes Booleans from a C integer type: any nonzero value is true.
    pub fn set_booleans<T: Copy + Into<i32>>(&mut self, vrs: &[Vr], values: &[T]) -> CallResult {
        self.set(vrs, Type::Boolean, &|v, i, vr| {
            v.set_boolean(vr, values[i].into() != 0)
        })
    }

    pub fn set_strings(&mut self, vrs: &[Vr], values: &[&str]) -> CallResult {
        self.set(vrs, Type::String, &|v, i, vr| v.set_string(vr, values[i]))
    }

    /// The experiment's start and optional stop time (FMI 2.0's fmi2SetupExperiment; FMI 3.0
    /// passes them to fmi3EnterInitializationMode).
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
        self.state = V::INITIALIZATION_MODE;
        Ok(Status::Ok)
    }

    /// Leaves initialization for stepping (Co-Simulation without event mode).
    pub fn exit_initialization_mode(&mut self) -> CallResult {
        self.params_dirty = true;
        let done = self.ensure_parameters().and_then(|()| {
            let (mut ctx, model) = self.ctx();
            model.exit_initialization(&mut ctx)
        });
        if let Err(mut e) = done {
            // The refused call leaves the instance where it was (docs/status-policy.md, Error),
            // which a master rarely expects: say where it is and which calls lead on, in this
            // version's words, whichever of the parameters or the model refused.
            if e.status == Status::Error {
                let p = V::PREFIX;
                e.message = format!(
                    "{}; the instance stays in initialization mode: fix the cause and call \
                     {p}ExitInitializationMode again, or {p}Reset, or {p}FreeInstance \
                     ({p}Terminate only follows a completed initialization)",
                    e.message
                );
            }
            return Err(e);
        }
        self.outputs_dirty = true;
        self.state = V::STEP_MODE;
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
                    "a step to t = {end} passes stopTime = {stop} given in {}",
                    V::SETUP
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
                        V::TERMINATE_STATUS,
                        &format!(
                            "t = {end}: the model asks to end the simulation{}",
                            V::TERMINATE_NOTE
                        ),
                    );
                    if let Some(failed) = V::STEP_FAILED {
                        self.state = failed;
                    }
                    return Ok(V::TERMINATE_STATUS);
                }
                Ok(Status::Ok)
            }
            Err(e) => {
                if e.status == Status::Discard {
                    if let Some(failed) = V::STEP_FAILED {
                        self.state = failed;
                    }
                }
                Err(e)
            }
        }
    }

    /// The step report as of now (after a step: of that step).
    pub fn step_report(&self) -> StepReport {
        StepReport {
            terminate_simulation: self.terminate_requested,
            last_successful_time: self.last_successful_time,
        }
    }

    pub fn terminate(&mut self) -> CallResult {
        let (mut ctx, model) = self.ctx();
        let r = model.terminate(&mut ctx);
        self.state = V::TERMINATED;
        r.map(|_| Status::Ok)
    }

    pub fn reset(&mut self) -> CallResult {
        self.values.reset(&self.desc);
        self.time = self.desc.default_experiment.start_time;
        self.last_successful_time = self.time;
        self.stop_time = None;
        self.terminate_requested = false;
        self.outputs_dirty = true;
        self.params_dirty = true;
        let (mut ctx, model) = self.ctx();
        model.reset(&mut ctx)?;
        self.state = V::INSTANTIATED;
        Ok(Status::Ok)
    }

    pub fn set_debug_logging(&mut self, on: bool, categories: &[&str]) -> CallResult {
        self.log.set_debug_logging(on, categories)?;
        Ok(Status::Ok)
    }

    /// FMI 2.0's fmi2SetRealInputDerivatives.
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

    /// Output derivatives: none are provided (`maxOutputDerivativeOrder` is 0), so every request
    /// is refused with what to use instead.
    pub fn get_output_derivatives(&mut self, vrs: &[Vr], orders: &[i32]) -> CallResult {
        let max = self.desc.capabilities.max_output_derivative_order;
        for (&vr, &order) in vrs.iter().zip(orders) {
            let v = self.variable(vr, Type::Real)?;
            if v.causality != Causality::Output || order < 1 || order as u32 > max {
                return Err(err(format!(
                    "derivative of order {order} of `{}` is not provided \
                     (maxOutputDerivativeOrder = {max}; use {}GetDirectionalDerivative for \
                     input sensitivities)",
                    v.name,
                    V::PREFIX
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
        for (vrs, role, causality, kind) in [
            (unknowns, "unknown", Causality::Output, "output"),
            (knowns, "known", Causality::Input, "input"),
        ] {
            for &vr in vrs {
                let v = self.variable(vr, Type::Real)?;
                if v.causality != causality {
                    return Err(err(format!(
                        "{role} `{}` (value reference {vr}) is no {kind}",
                        v.name
                    )));
                }
            }
        }
        if let Some(x) = seed.iter().find(|x| !x.is_finite()) {
            return Err(err(format!("{} = {x} is not finite", V::SEED)));
        }
        self.ensure_parameters()?;
        let (mut ctx, model) = self.ctx();
        model.directional_derivative(&mut ctx, unknowns, knowns, seed, sensitivity)?;
        Ok(Status::Ok)
    }

    pub fn last_successful_time(&self) -> f64 {
        self.last_successful_time
    }

    pub fn terminate_requested(&self) -> bool {
        self.terminate_requested
    }

    /// Refuses the FMU-state functions of a model that cannot save its state.
    pub fn check_state_capability(
        &self,
        function: &str,
        serialize: bool,
    ) -> Result<(), ModelError> {
        let c = &self.desc.capabilities;
        let ok = if serialize {
            c.can_serialize_fmu_state
        } else {
            c.can_get_and_set_fmu_state
        };
        if ok {
            return Ok(());
        }
        Err(err(format!(
            "{function}: {} cannot save its state (canGetAndSet{1} or canSerialize{1} is false)",
            self.desc.model_name,
            V::FMU_STATE_WORD
        )))
    }

    /// An exact image: state machine, time, every value and the model's own state.
    pub fn serialize(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(1024);
        out.extend_from_slice(V::STATE_MAGIC);
        let guid = self.desc.guid.as_bytes();
        out.extend_from_slice(&(guid.len() as u32).to_le_bytes());
        out.extend_from_slice(guid);
        out.push(self.state.bit());
        out.extend_from_slice(&self.time.to_bits().to_le_bytes());
        if V::IMAGE_HAS_LAST_SUCCESSFUL_TIME {
            out.extend_from_slice(&self.last_successful_time.to_bits().to_le_bytes());
        }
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

    fn parse<'a>(&self, bytes: &'a [u8]) -> Result<Parsed<'a, V>, ModelError> {
        let bad = |why: String| err(format!("this FMU state cannot be restored: {why}"));
        let mut r = Reader::new(bytes);
        if r.bytes(8).map_err(bad)? != V::STATE_MAGIC {
            return Err(bad(format!(
                "it was not serialized by this library's {} layer",
                V::NAME
            )));
        }
        let n = r.u32().map_err(bad)? as usize;
        let guid = r.bytes(n).map_err(bad)?;
        if guid != self.desc.guid.as_bytes() {
            return Err(bad(format!(
                "it belongs to a model with {} {}, this is {} ({})",
                V::TOKEN,
                String::from_utf8_lossy(guid),
                self.desc.model_name,
                self.desc.guid
            )));
        }
        let state = V::State::from_bit(r.bytes(1).map_err(bad)?[0])
            .ok_or_else(|| bad("unknown state".into()))?;
        let time = r.f64().map_err(bad)?;
        let last_successful_time = if V::IMAGE_HAS_LAST_SUCCESSFUL_TIME {
            r.f64().map_err(bad)?
        } else {
            time
        };
        let has_stop = r.bytes(1).map_err(bad)?[0] != 0;
        let stop = r.f64().map_err(bad)?;
        let terminate_requested = r.bytes(1).map_err(bad)?[0] != 0;
        let mut values = Values::new(&self.desc);
        values.deserialize(&mut r).map_err(bad)?;
        let n = r.u32().map_err(bad)? as usize;
        let model = r.bytes(n).map_err(bad)?;
        if !r.is_empty() {
            return Err(bad(format!("{} trailing bytes", r.remaining().len())));
        }
        Ok(Parsed {
            state,
            time,
            last_successful_time,
            stop_time: has_stop.then_some(stop),
            terminate_requested,
            values,
            model,
        })
    }

    /// Restores an image written by [`Self::serialize`] (of this model). A refused image changes
    /// nothing: it is parsed whole before anything is touched, and if the model refuses its part,
    /// the model is put back from an image of itself taken first.
    pub fn restore(&mut self, bytes: &[u8]) -> CallResult {
        let p = self.parse(bytes)?;
        let mut own = Vec::new();
        self.model.save_state(&mut own);
        let backup = (self.values.clone(), self.time);
        self.values = p.values;
        self.time = p.time;
        let restored = {
            let (mut ctx, model) = self.ctx();
            model.restore_state(&mut ctx, &mut Reader::new(p.model))
        };
        if let Err(e) = restored {
            (self.values, self.time) = backup;
            let (mut ctx, model) = self.ctx();
            if let Err(again) = model.restore_state(&mut ctx, &mut Reader::new(&own)) {
                return Err(ModelError::fatal(
                    super::model::category::FATAL,
                    format!(
                        "{}; and the model could not be put back as it was ({}): free the \
                         instance",
                        e.message, again.message
                    ),
                ));
            }
            return Err(e);
        }
        self.state = p.state;
        self.last_successful_time = p.last_successful_time;
        self.stop_time = p.stop_time;
        self.terminate_requested = p.terminate_requested;
        self.params_dirty = false;
        self.outputs_dirty = true;
        Ok(Status::Ok)
    }
}

/// A parsed serialized state.
struct Parsed<'a, V: Version> {
    state: V::State,
    time: f64,
    last_successful_time: f64,
    stop_time: Option<f64>,
    terminate_requested: bool,
    values: Values,
    model: &'a [u8],
}
