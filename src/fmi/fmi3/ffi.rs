//! The exported FMI 3.0 functions (every function of `fmi3Functions.h`), and the only `unsafe`
//! code of the FMI 3.0 layer.
//!
//! Each function is a plain `#[no_mangle] pub unsafe extern "C" fn` so that cbindgen writes its
//! prototype into `include/flexjoint_fmi3.h`, which a test compiles together with the official
//! `fmi3Functions.h`: a signature that drifts from the standard fails there. The library exports
//! the FMI 2.0 functions beside these (FMI 3.0 prefixes every name with `fmi3`, so they never
//! clash); which version a master uses is its choice of `modelDescription.xml`.
//!
//! Model Exchange and Scheduled Execution are not provided (the model descriptions declare only
//! `<CoSimulation>`): their instantiation returns NULL with a log line, and their functions answer
//! `fmi3Error` with a log line, as do the functions of the capabilities the models do not declare
//! (event mode, clocks, configuration mode, adjoint derivatives).
//!
//! # Safety
//!
//! The contract of every function is the FMI 3.0 standard's: a non-null `fmi3Instance` is one
//! this library returned from `fmi3InstantiateCoSimulation` and has not freed, calls on one
//! instance do not overlap, every non-null array holds at least the given number of elements, and
//! every non-null string is NUL-terminated. Within that contract the functions check what can be
//! checked: null pointers, value references, counts, states, values. Every entry point runs under
//! `catch_unwind`.

#![allow(non_snake_case)]
#![allow(clippy::missing_safety_doc)] // the contract is the FMI standard's, stated above
#![allow(clippy::too_many_arguments)] // the signatures are the standard's
#![deny(unsafe_op_in_unsafe_fn)]

use super::{mask, CallResult, Fmi3Logger, Instance, SavedState, State, StepReport};
use crate::fmi::model::{InstanceArgs, Logger as _, ModelError, Status};
use crate::fmi::registry;
use crate::fmi::table::Type;
use fmi_sys::fmi3::*;
use std::ffi::{c_char, c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

pub(super) fn status(s: Status) -> fmi3Status {
    match s {
        Status::Ok => fmi3Status_fmi3OK,
        Status::Warning => fmi3Status_fmi3Warning,
        Status::Discard => fmi3Status_fmi3Discard,
        Status::Error => fmi3Status_fmi3Error,
        Status::Fatal => fmi3Status_fmi3Fatal,
    }
}

fn err(message: impl Into<String>) -> ModelError {
    ModelError::error("logStatusError", message)
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without message".to_owned())
}

/// Runs `f` on the instance behind `c` if `function` is allowed in its state: logs failures,
/// turns a panic into `fmi3Fatal` (and the instance into the fatal state), and raises an `Ok`
/// to `fmi3Warning` when a warning was logged during the call.
fn with_instance(
    c: fmi3Instance,
    function: &str,
    allowed: u8,
    f: impl FnOnce(&mut Instance) -> CallResult,
) -> fmi3Status {
    if c.is_null() {
        // No instance, so no logger to tell: the status is all a master gets.
        return fmi3Status_fmi3Error;
    }
    let inst = c.cast::<Instance>();
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: `c` is non-null and, by the FMI contract (module docs), a live instance made
        // by fmi3InstantiateCoSimulation, not used concurrently; the reference lives only for
        // this call.
        let inst = unsafe { &mut *inst };
        inst.log.worst.set(Status::Ok);
        inst.check_state(function, allowed)?;
        let r = f(inst);
        if inst.log.enabled("logCalls") {
            let s = match &r {
                Ok(s) => format!("{s:?}"),
                Err(e) => format!("{:?}", e.status),
            };
            inst.log
                .log(Status::Ok, "logCalls", &format!("{function}: {s}"));
        }
        r
    }));
    // SAFETY: as above; the borrow inside the closure has ended.
    let inst = unsafe { &mut *inst };
    match outcome {
        Ok(Ok(s)) => {
            let worst = inst.log.worst.get();
            status(if s == Status::Ok && worst == Status::Warning {
                Status::Warning
            } else {
                s
            })
        }
        Ok(Err(e)) => {
            if e.status == Status::Fatal {
                inst.state = State::Fatal;
            }
            inst.log
                .log(e.status, e.category, &format!("{function}: {}", e.message));
            status(e.status)
        }
        Err(p) => {
            inst.state = State::Fatal;
            let msg = format!(
                "{function}: internal error (caught panic: {}); the instance is unusable, free \
                 it and report the message",
                panic_message(p.as_ref())
            );
            // The logger is the master's code; if it unwinds too, there is no one left to tell.
            let _ = catch_unwind(AssertUnwindSafe(|| inst.log.status(Status::Fatal, &msg)));
            fmi3Status_fmi3Fatal
        }
    }
}

/// A function of a capability these FMUs do not declare: `fmi3Error` and a log line saying why.
fn unsupported(c: fmi3Instance, function: &str, why: &str) -> fmi3Status {
    with_instance(c, function, mask::UNSUPPORTED, |inst| {
        Err(err(format!(
            "{} does not support this: {why}",
            inst.desc.model_name
        )))
    })
}

const NO_MODEL_EXCHANGE: &str =
    "it is a Co-Simulation FMU only (no <ModelExchange> in its modelDescription.xml)";
const NO_EVENTS: &str = "it has no events and no clocks (hasEventMode is false, no Clock \
                         variables), so Event Mode is never entered";
const NO_CLOCKS: &str = "it has no Clock variables";

/// A C array as a slice; `None` for a null pointer with `n > 0`.
///
/// # Safety
/// A non-null `p` points to at least `n` initialized elements, valid and not written through
/// another pointer for `'a`.
unsafe fn slice<'a, T>(p: *const T, n: usize, what: &str) -> Result<&'a [T], ModelError> {
    if n == 0 {
        return Ok(&[]);
    }
    if p.is_null() {
        return Err(err(format!("{what} is NULL but its length is {n}")));
    }
    // SAFETY: non-null, and the caller guarantees n elements.
    Ok(unsafe { std::slice::from_raw_parts(p, n) })
}

/// Like [`slice`], mutable.
///
/// # Safety
/// As [`slice`], and no other reference to the elements exists for `'a`.
unsafe fn slice_mut<'a, T>(p: *mut T, n: usize, what: &str) -> Result<&'a mut [T], ModelError> {
    if n == 0 {
        return Ok(&mut []);
    }
    if p.is_null() {
        return Err(err(format!("{what} is NULL but its length is {n}")));
    }
    // SAFETY: non-null, and the caller guarantees n exclusive elements.
    Ok(unsafe { std::slice::from_raw_parts_mut(p, n) })
}

/// A C string as `&str`.
///
/// # Safety
/// A non-null `p` is NUL-terminated and valid for `'a`.
unsafe fn string<'a>(p: *const c_char, what: &str) -> Result<&'a str, ModelError> {
    if p.is_null() {
        return Err(err(format!("{what} is NULL")));
    }
    // SAFETY: non-null and NUL-terminated by the caller's guarantee.
    unsafe { CStr::from_ptr(p) }
        .to_str()
        .map_err(|e| err(format!("{what} is not UTF-8: {e}")))
}

/// Writes through an optional out-pointer.
///
/// # Safety
/// A non-null `p` points to a writable `T`.
unsafe fn put<T>(p: *mut T, x: T) {
    if !p.is_null() {
        // SAFETY: non-null and writable by the caller's guarantee.
        unsafe { p.write(x) }
    }
}

#[no_mangle]
pub extern "C" fn fmi3GetVersion() -> *const c_char {
    fmi3Version.as_ptr().cast()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetDebugLogging(
    instance: fmi3Instance,
    loggingOn: fmi3Boolean,
    nCategories: usize,
    categories: *const fmi3String,
) -> fmi3Status {
    with_instance(instance, "fmi3SetDebugLogging", mask::ANY, |inst| {
        // SAFETY: FMI contract: `categories` holds nCategories strings.
        let cats = unsafe { slice(categories, nCategories, "categories") }?;
        let mut names = Vec::with_capacity(cats.len());
        for &p in cats {
            // SAFETY: each element is a NUL-terminated string (FMI contract).
            names.push(unsafe { string(p, "a category") }?);
        }
        inst.set_debug_logging(loggingOn, &names)
    })
}

/// Logs a refused instantiation through the master's callback (there is no instance yet).
fn refuse(log: fmi3LogMessageCallback, env: fmi3InstanceEnvironment, function: &str, msg: &str) {
    Fmi3Logger::new(log, env, true, None).status(Status::Error, &format!("{function}: {msg}"));
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateModelExchange(
    instanceName: fmi3String,
    instantiationToken: fmi3String,
    resourcePath: fmi3String,
    visible: fmi3Boolean,
    loggingOn: fmi3Boolean,
    instanceEnvironment: fmi3InstanceEnvironment,
    logMessage: fmi3LogMessageCallback,
) -> fmi3Instance {
    let _ = (
        instanceName,
        instantiationToken,
        resourcePath,
        visible,
        loggingOn,
    );
    let _ = catch_unwind(AssertUnwindSafe(|| {
        refuse(
            logMessage,
            instanceEnvironment,
            "fmi3InstantiateModelExchange",
            NO_MODEL_EXCHANGE,
        )
    }));
    std::ptr::null_mut()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateScheduledExecution(
    instanceName: fmi3String,
    instantiationToken: fmi3String,
    resourcePath: fmi3String,
    visible: fmi3Boolean,
    loggingOn: fmi3Boolean,
    instanceEnvironment: fmi3InstanceEnvironment,
    logMessage: fmi3LogMessageCallback,
    clockUpdate: fmi3ClockUpdateCallback,
    lockPreemption: fmi3LockPreemptionCallback,
    unlockPreemption: fmi3UnlockPreemptionCallback,
) -> fmi3Instance {
    let _ = (
        instanceName,
        instantiationToken,
        resourcePath,
        visible,
        loggingOn,
        clockUpdate,
        lockPreemption,
        unlockPreemption,
    );
    let _ = catch_unwind(AssertUnwindSafe(|| {
        refuse(
            logMessage,
            instanceEnvironment,
            "fmi3InstantiateScheduledExecution",
            "it is a Co-Simulation FMU only (no <ScheduledExecution> in its modelDescription.xml)",
        )
    }));
    std::ptr::null_mut()
}

#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateCoSimulation(
    instanceName: fmi3String,
    instantiationToken: fmi3String,
    resourcePath: fmi3String,
    visible: fmi3Boolean,
    loggingOn: fmi3Boolean,
    eventModeUsed: fmi3Boolean,
    earlyReturnAllowed: fmi3Boolean,
    requiredIntermediateVariables: *const fmi3ValueReference,
    nRequiredIntermediateVariables: usize,
    instanceEnvironment: fmi3InstanceEnvironment,
    logMessage: fmi3LogMessageCallback,
    intermediateUpdate: fmi3IntermediateUpdateCallback,
) -> fmi3Instance {
    // Nothing to show; steps never return early (mightReturnEarlyFromDoStep is false), so
    // allowing it changes nothing; no intermediate updates are provided, so the callback is
    // never called.
    let _ = (
        visible,
        earlyReturnAllowed,
        requiredIntermediateVariables,
        intermediateUpdate,
    );
    let made = catch_unwind(AssertUnwindSafe(|| {
        let fail = |msg: String| {
            refuse(
                logMessage,
                instanceEnvironment,
                "fmi3InstantiateCoSimulation",
                &msg,
            );
            None
        };
        // SAFETY: the FMI contract: a non-null string argument is NUL-terminated.
        let name = unsafe { string(instanceName, "instanceName") }.unwrap_or("");
        if name.is_empty() {
            return fail("instanceName is NULL or empty; give the instance a name".into());
        }
        // SAFETY: as above.
        let token = match unsafe { string(instantiationToken, "instantiationToken") } {
            Ok(g) => g,
            Err(e) => return fail(e.message),
        };
        let Some(entry) = registry::by_guid(token) else {
            let known: Vec<String> = registry::MODELS
                .iter()
                .map(|m| {
                    let d = (m.description)();
                    format!("{} {}", d.model_identifier, d.guid)
                })
                .collect();
            return fail(format!(
                "instantiationToken {token} matches no model of this library (it has: {}); the \
                 FMU's binary and modelDescription.xml come from different builds: rebuild the \
                 FMU with `cargo run --release -- fmu`",
                known.join(", ")
            ));
        };
        let desc = (entry.description)();
        if eventModeUsed {
            return fail(format!(
                "eventModeUsed is true, but {} has no event mode (hasEventMode is false); \
                 instantiate it with eventModeUsed = false",
                desc.model_name
            ));
        }
        if nRequiredIntermediateVariables > 0 {
            return fail(format!(
                "{nRequiredIntermediateVariables} required intermediate variables, but {} \
                 provides no intermediate updates (providesIntermediateUpdate is false)",
                desc.model_name
            ));
        }
        // SAFETY: as above; NULL is allowed and means no resources.
        let resources = unsafe { string(resourcePath, "resourcePath") }.unwrap_or("");
        let log = Fmi3Logger::new(logMessage, instanceEnvironment, loggingOn, Some(desc));
        let args = InstanceArgs {
            instance_name: name,
            resource_location: resources,
        };
        match (entry.instantiate)(&args, &log) {
            Ok(model) => Some(Box::new(Instance::new(desc, model, log))),
            Err(e) => fail(e.message),
        }
    }));
    match made {
        Ok(Some(inst)) => Box::into_raw(inst).cast::<c_void>(),
        _ => std::ptr::null_mut(),
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeInstance(instance: fmi3Instance) {
    if instance.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: a live instance from fmi3InstantiateCoSimulation (FMI contract), freed
        // exactly once here; the master does not use it afterwards.
        drop(unsafe { Box::from_raw(instance.cast::<Instance>()) });
    }));
}

#[no_mangle]
pub extern "C" fn fmi3EnterInitializationMode(
    instance: fmi3Instance,
    toleranceDefined: fmi3Boolean,
    tolerance: fmi3Float64,
    startTime: fmi3Float64,
    stopTimeDefined: fmi3Boolean,
    stopTime: fmi3Float64,
) -> fmi3Status {
    // The tolerance is for an FMU's own integrator; the controller has none, and the plant's
    // accuracy is set by its `substeps` parameter.
    let _ = (toleranceDefined, tolerance);
    with_instance(
        instance,
        "fmi3EnterInitializationMode",
        mask::ENTER_INITIALIZATION_MODE,
        |inst| inst.enter_initialization_mode(startTime, stopTimeDefined.then_some(stopTime)),
    )
}

#[no_mangle]
pub extern "C" fn fmi3ExitInitializationMode(instance: fmi3Instance) -> fmi3Status {
    with_instance(
        instance,
        "fmi3ExitInitializationMode",
        mask::EXIT_INITIALIZATION_MODE,
        Instance::exit_initialization_mode,
    )
}

#[no_mangle]
pub extern "C" fn fmi3EnterEventMode(instance: fmi3Instance) -> fmi3Status {
    unsupported(instance, "fmi3EnterEventMode", NO_EVENTS)
}

#[no_mangle]
pub extern "C" fn fmi3Terminate(instance: fmi3Instance) -> fmi3Status {
    with_instance(
        instance,
        "fmi3Terminate",
        mask::TERMINATE,
        Instance::terminate,
    )
}

#[no_mangle]
pub extern "C" fn fmi3Reset(instance: fmi3Instance) -> fmi3Status {
    with_instance(instance, "fmi3Reset", mask::RESET, Instance::reset)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFloat64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Float64,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3GetFloat64", mask::GET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: FMI contract: the arrays hold nValueReferences and nValues elements.
        let (vrs, out) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice_mut(values, nValues, "values[]")?,
            )
        };
        inst.get(vrs, Type::Real, out, |v, vr| v.real(vr), |t| t)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int32,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3GetInt32", mask::GET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: as in fmi3GetFloat64.
        let (vrs, out) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice_mut(values, nValues, "values[]")?,
            )
        };
        inst.get(vrs, Type::Integer, out, |v, vr| v.integer(vr), |_| 0)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetBoolean(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Boolean,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3GetBoolean", mask::GET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: as in fmi3GetFloat64.
        let (vrs, out) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice_mut(values, nValues, "values[]")?,
            )
        };
        inst.get(vrs, Type::Boolean, out, |v, vr| v.boolean(vr), |_| false)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetString(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3String,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3GetString", mask::GET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: as in fmi3GetFloat64. The strings stay valid until the next call on this
        // instance (they live in its string buffer), as FMI 3.0 requires.
        let (vrs, out) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice_mut(values, nValues, "values[]")?,
            )
        };
        let ptrs = inst.get_strings(vrs)?;
        out.copy_from_slice(&ptrs);
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFloat64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Float64,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3SetFloat64", mask::SET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: FMI contract: the arrays hold nValueReferences and nValues elements.
        let (vrs, vals) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice(values, nValues, "values[]")?,
            )
        };
        inst.set_float64s(vrs, vals)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int32,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3SetInt32", mask::SET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: as in fmi3SetFloat64.
        let (vrs, vals) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice(values, nValues, "values[]")?,
            )
        };
        inst.set(vrs, Type::Integer, &|v, i, vr| v.set_integer(vr, vals[i]))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetBoolean(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Boolean,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3SetBoolean", mask::SET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: as in fmi3SetFloat64. The values are read as bytes: a C `bool` that is neither
        // 0 nor 1 would be undefined behaviour as a Rust `bool`, so any nonzero byte is true.
        let (vrs, vals) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice(values.cast::<u8>(), nValues, "values[]")?,
            )
        };
        inst.set(vrs, Type::Boolean, &|v, i, vr| {
            v.set_boolean(vr, vals[i] != 0)
        })
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetString(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3String,
    nValues: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3SetString", mask::SET, |inst| {
        Instance::check_count(nValueReferences, nValues)?;
        // SAFETY: as in fmi3SetFloat64.
        let (vrs, ptrs) = unsafe {
            (
                slice(valueReferences, nValueReferences, "valueReferences[]")?,
                slice(values, nValues, "values[]")?,
            )
        };
        let mut strings = Vec::with_capacity(ptrs.len());
        for &p in ptrs {
            // SAFETY: each element is NUL-terminated (FMI contract).
            strings.push(unsafe { string(p, "a values[] string") }?);
        }
        inst.set(vrs, Type::String, &|v, i, vr| v.set_string(vr, strings[i]))
    })
}

/// The getters and setters of the types no variable of these models has: the value references
/// are checked (an empty list is fine, any reference is an error with a log line).
///
/// # Safety
/// `valueReferences` holds `n` elements (FMI contract).
unsafe fn other_type(
    instance: fmi3Instance,
    function: &str,
    allowed: u8,
    ty: &str,
    valueReferences: *const fmi3ValueReference,
    n: usize,
) -> fmi3Status {
    with_instance(instance, function, allowed, |inst| {
        // SAFETY: the caller's guarantee.
        let vrs = unsafe { slice(valueReferences, n, "valueReferences[]") }?;
        inst.no_such_type(vrs, ty)
    })
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetFloat32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Float32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetFloat32",
            mask::GET,
            "Float32",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetInt8",
            mask::GET,
            "Int8",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetUInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetUInt8",
            mask::GET,
            "UInt8",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetInt16",
            mask::GET,
            "Int16",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetUInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetUInt16",
            mask::GET,
            "UInt16",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetUInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetUInt32",
            mask::GET,
            "UInt32",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetInt64",
            mask::GET,
            "Int64",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetUInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetUInt64",
            mask::GET,
            "UInt64",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetBinary(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    valueSizes: *mut usize,
    values: *mut fmi3Binary,
    nValues: usize,
) -> fmi3Status {
    let _ = (valueSizes, values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetBinary",
            mask::GET,
            "Binary",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetClock(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Clock,
) -> fmi3Status {
    let _ = values;
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3GetClock",
            mask::GET,
            "Clock",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetFloat32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Float32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetFloat32",
            mask::SET,
            "Float32",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetInt8",
            mask::SET,
            "Int8",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetUInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetUInt8",
            mask::SET,
            "UInt8",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetInt16",
            mask::SET,
            "Int16",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetUInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetUInt16",
            mask::SET,
            "UInt16",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetUInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetUInt32",
            mask::SET,
            "UInt32",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetInt64",
            mask::SET,
            "Int64",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetUInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetUInt64",
            mask::SET,
            "UInt64",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetBinary(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    valueSizes: *const usize,
    values: *const fmi3Binary,
    nValues: usize,
) -> fmi3Status {
    let _ = (valueSizes, values, nValues);
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetBinary",
            mask::SET,
            "Binary",
            valueReferences,
            nValueReferences,
        )
    }
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetClock(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Clock,
) -> fmi3Status {
    let _ = values;
    // SAFETY: FMI contract (module docs).
    unsafe {
        other_type(
            instance,
            "fmi3SetClock",
            mask::SET,
            "Clock",
            valueReferences,
            nValueReferences,
        )
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfVariableDependencies(
    instance: fmi3Instance,
    valueReference: fmi3ValueReference,
    nDependencies: *mut usize,
) -> fmi3Status {
    with_instance(
        instance,
        "fmi3GetNumberOfVariableDependencies",
        mask::DEPENDENCIES,
        |inst| {
            if nDependencies.is_null() {
                return Err(err("nDependencies is NULL"));
            }
            let n = inst.dependencies(valueReference)?.len();
            // SAFETY: non-null pointer to the master's variable.
            unsafe { put(nDependencies, n) };
            Ok(Status::Ok)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetVariableDependencies(
    instance: fmi3Instance,
    dependent: fmi3ValueReference,
    elementIndicesOfDependent: *mut usize,
    independents: *mut fmi3ValueReference,
    elementIndicesOfIndependents: *mut usize,
    dependencyKinds: *mut fmi3DependencyKind,
    nDependencies: usize,
) -> fmi3Status {
    with_instance(
        instance,
        "fmi3GetVariableDependencies",
        mask::DEPENDENCIES,
        |inst| {
            let deps = inst.dependencies(dependent)?;
            if nDependencies != deps.len() {
                return Err(err(format!(
                    "nDependencies = {nDependencies}, but the output has {} (ask \
                     fmi3GetNumberOfVariableDependencies)",
                    deps.len()
                )));
            }
            let n = deps.len();
            // SAFETY: FMI contract: the four arrays hold nDependencies elements.
            let (ed, ind, ei, kinds) = unsafe {
                (
                    slice_mut(elementIndicesOfDependent, n, "elementIndicesOfDependent[]")?,
                    slice_mut(independents, n, "independents[]")?,
                    slice_mut(
                        elementIndicesOfIndependents,
                        n,
                        "elementIndicesOfIndependents[]",
                    )?,
                    slice_mut(dependencyKinds, n, "dependencyKinds[]")?,
                )
            };
            for (i, &vr) in deps.iter().enumerate() {
                // Scalars: element index 0 means "the whole (scalar) variable".
                ed[i] = 0;
                ind[i] = vr;
                ei[i] = 0;
                // The outputs are nonlinear in their inputs (the law), so `dependent`.
                kinds[i] = fmi3DependencyKind_fmi3Dependent;
            }
            Ok(Status::Ok)
        },
    )
}

fn check_capability(inst: &Instance, function: &str) -> Result<(), ModelError> {
    let c = &inst.desc.capabilities;
    let ok = if function.contains("erializ") {
        c.can_serialize_fmu_state
    } else {
        c.can_get_and_set_fmu_state
    };
    if ok {
        Ok(())
    } else {
        Err(err(format!(
            "{function}: {} cannot save its state (canGetAndSetFMUState or canSerializeFMUState \
             is false)",
            inst.desc.model_name
        )))
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetFMUState(
    instance: fmi3Instance,
    FMUState: *mut fmi3FMUState,
) -> fmi3Status {
    with_instance(instance, "fmi3GetFMUState", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi3GetFMUState")?;
        if FMUState.is_null() {
            return Err(err("FMUState is NULL; pass the address of an fmi3FMUState"));
        }
        let bytes = inst.serialize();
        // SAFETY: non-null pointer to the master's fmi3FMUState variable.
        let slot = unsafe { &mut *FMUState };
        if slot.is_null() {
            *slot = Box::into_raw(Box::new(SavedState { bytes })).cast();
        } else {
            // SAFETY: a non-null *FMUState is one this library made (FMI 3.0: it is reused).
            unsafe { &mut *slot.cast::<SavedState>() }.bytes = bytes;
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetFMUState(
    instance: fmi3Instance,
    FMUState: fmi3FMUState,
) -> fmi3Status {
    with_instance(instance, "fmi3SetFMUState", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi3SetFMUState")?;
        if FMUState.is_null() {
            return Err(err("FMUState is NULL; pass one from fmi3GetFMUState"));
        }
        // SAFETY: a non-null FMU state made by fmi3GetFMUState/fmi3DeserializeFMUState and not
        // freed (FMI contract).
        let saved = unsafe { &*FMUState.cast::<SavedState>() };
        inst.restore(&saved.bytes)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3FreeFMUState(
    instance: fmi3Instance,
    FMUState: *mut fmi3FMUState,
) -> fmi3Status {
    with_instance(instance, "fmi3FreeFMUState", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi3FreeFMUState")?;
        if FMUState.is_null() {
            return Err(err("FMUState is NULL; pass the address of an fmi3FMUState"));
        }
        // SAFETY: non-null pointer to the master's fmi3FMUState variable.
        let slot = unsafe { &mut *FMUState };
        if !slot.is_null() {
            // SAFETY: made by this library with Box::into_raw and freed only here, once: the
            // slot is cleared.
            drop(unsafe { Box::from_raw(slot.cast::<SavedState>()) });
            *slot = std::ptr::null_mut();
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SerializedFMUStateSize(
    instance: fmi3Instance,
    FMUState: fmi3FMUState,
    size: *mut usize,
) -> fmi3Status {
    with_instance(
        instance,
        "fmi3SerializedFMUStateSize",
        mask::FMU_STATE,
        |inst| {
            check_capability(inst, "fmi3SerializedFMUStateSize")?;
            if FMUState.is_null() || size.is_null() {
                return Err(err("FMUState or size is NULL"));
            }
            // SAFETY: FMU state made by this library (FMI contract); `size` is the master's.
            unsafe { *size = (*FMUState.cast::<SavedState>()).bytes.len() };
            Ok(Status::Ok)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SerializeFMUState(
    instance: fmi3Instance,
    FMUState: fmi3FMUState,
    serializedState: *mut fmi3Byte,
    size: usize,
) -> fmi3Status {
    with_instance(instance, "fmi3SerializeFMUState", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi3SerializeFMUState")?;
        if FMUState.is_null() {
            return Err(err("FMUState is NULL"));
        }
        // SAFETY: FMU state made by this library (FMI contract).
        let bytes = &unsafe { &*FMUState.cast::<SavedState>() }.bytes;
        if size < bytes.len() {
            return Err(err(format!(
                "size = {size}, but the state needs {} bytes (ask fmi3SerializedFMUStateSize)",
                bytes.len()
            )));
        }
        // SAFETY: the master's buffer of `size` bytes (FMI contract).
        let out = unsafe { slice_mut(serializedState, size, "serializedState") }?;
        out[..bytes.len()].copy_from_slice(bytes);
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DeserializeFMUState(
    instance: fmi3Instance,
    serializedState: *const fmi3Byte,
    size: usize,
    FMUState: *mut fmi3FMUState,
) -> fmi3Status {
    with_instance(
        instance,
        "fmi3DeserializeFMUState",
        mask::FMU_STATE,
        |inst| {
            check_capability(inst, "fmi3DeserializeFMUState")?;
            if FMUState.is_null() {
                return Err(err("FMUState is NULL; pass the address of an fmi3FMUState"));
            }
            // SAFETY: the master's buffer of `size` bytes (FMI contract).
            let bytes = unsafe { slice(serializedState, size, "serializedState") }?;
            inst.check_serialized(bytes)?;
            // SAFETY: non-null pointer to the master's fmi3FMUState variable.
            let slot = unsafe { &mut *FMUState };
            if slot.is_null() {
                *slot = Box::into_raw(Box::new(SavedState {
                    bytes: bytes.to_vec(),
                }))
                .cast();
            } else {
                // SAFETY: a non-null *FMUState is one this library made; it is reused.
                unsafe { &mut *slot.cast::<SavedState>() }.bytes = bytes.to_vec();
            }
            Ok(Status::Ok)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetDirectionalDerivative(
    instance: fmi3Instance,
    unknowns: *const fmi3ValueReference,
    nUnknowns: usize,
    knowns: *const fmi3ValueReference,
    nKnowns: usize,
    seed: *const fmi3Float64,
    nSeed: usize,
    sensitivity: *mut fmi3Float64,
    nSensitivity: usize,
) -> fmi3Status {
    with_instance(
        instance,
        "fmi3GetDirectionalDerivative",
        mask::DIRECTIONAL_DERIVATIVE,
        |inst| {
            if nSeed != nKnowns || nSensitivity != nUnknowns {
                return Err(err(format!(
                    "nSeed = {nSeed}, nKnowns = {nKnowns}, nSensitivity = {nSensitivity}, \
                     nUnknowns = {nUnknowns}: every variable is a scalar, so nSeed must equal \
                     nKnowns and nSensitivity nUnknowns"
                )));
            }
            // SAFETY: FMI contract: the arrays hold nUnknowns, nKnowns, nSeed, nSensitivity
            // elements.
            let (u, k, s, out) = unsafe {
                (
                    slice(unknowns, nUnknowns, "unknowns[]")?,
                    slice(knowns, nKnowns, "knowns[]")?,
                    slice(seed, nSeed, "seed[]")?,
                    slice_mut(sensitivity, nSensitivity, "sensitivity[]")?,
                )
            };
            inst.directional_derivative(u, k, s, out)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetAdjointDerivative(
    instance: fmi3Instance,
    unknowns: *const fmi3ValueReference,
    nUnknowns: usize,
    knowns: *const fmi3ValueReference,
    nKnowns: usize,
    seed: *const fmi3Float64,
    nSeed: usize,
    sensitivity: *mut fmi3Float64,
    nSensitivity: usize,
) -> fmi3Status {
    let _ = (
        unknowns,
        nUnknowns,
        knowns,
        nKnowns,
        seed,
        nSeed,
        sensitivity,
        nSensitivity,
    );
    unsupported(
        instance,
        "fmi3GetAdjointDerivative",
        "providesAdjointDerivatives is false; use fmi3GetDirectionalDerivative (the \
         controller's Jacobian is 13 x 12, so forward mode costs as much as adjoint)",
    )
}

#[no_mangle]
pub extern "C" fn fmi3EnterConfigurationMode(instance: fmi3Instance) -> fmi3Status {
    unsupported(
        instance,
        "fmi3EnterConfigurationMode",
        "it has no structural parameters, so there is nothing to configure",
    )
}

#[no_mangle]
pub extern "C" fn fmi3ExitConfigurationMode(instance: fmi3Instance) -> fmi3Status {
    unsupported(
        instance,
        "fmi3ExitConfigurationMode",
        "it has no structural parameters, so Configuration Mode is never entered",
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetIntervalDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    intervals: *mut fmi3Float64,
    qualifiers: *mut fmi3IntervalQualifier,
) -> fmi3Status {
    let _ = (valueReferences, nValueReferences, intervals, qualifiers);
    unsupported(instance, "fmi3GetIntervalDecimal", NO_CLOCKS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetIntervalFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *mut fmi3UInt64,
    resolutions: *mut fmi3UInt64,
    qualifiers: *mut fmi3IntervalQualifier,
) -> fmi3Status {
    let _ = (
        valueReferences,
        nValueReferences,
        counters,
        resolutions,
        qualifiers,
    );
    unsupported(instance, "fmi3GetIntervalFraction", NO_CLOCKS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetShiftDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    shifts: *mut fmi3Float64,
) -> fmi3Status {
    let _ = (valueReferences, nValueReferences, shifts);
    unsupported(instance, "fmi3GetShiftDecimal", NO_CLOCKS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetShiftFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *mut fmi3UInt64,
    resolutions: *mut fmi3UInt64,
) -> fmi3Status {
    let _ = (valueReferences, nValueReferences, counters, resolutions);
    unsupported(instance, "fmi3GetShiftFraction", NO_CLOCKS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetIntervalDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    intervals: *const fmi3Float64,
) -> fmi3Status {
    let _ = (valueReferences, nValueReferences, intervals);
    unsupported(instance, "fmi3SetIntervalDecimal", NO_CLOCKS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetIntervalFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *const fmi3UInt64,
    resolutions: *const fmi3UInt64,
) -> fmi3Status {
    let _ = (valueReferences, nValueReferences, counters, resolutions);
    unsupported(instance, "fmi3SetIntervalFraction", NO_CLOCKS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetShiftDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    shifts: *const fmi3Float64,
) -> fmi3Status {
    let _ = (valueReferences, nValueReferences, shifts);
    unsupported(instance, "fmi3SetShiftDecimal", NO_CLOCKS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetShiftFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *const fmi3UInt64,
    resolutions: *const fmi3UInt64,
) -> fmi3Status {
    let _ = (valueReferences, nValueReferences, counters, resolutions);
    unsupported(instance, "fmi3SetShiftFraction", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3EvaluateDiscreteStates(instance: fmi3Instance) -> fmi3Status {
    unsupported(
        instance,
        "fmi3EvaluateDiscreteStates",
        "providesEvaluateDiscreteStates is false",
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3UpdateDiscreteStates(
    instance: fmi3Instance,
    discreteStatesNeedUpdate: *mut fmi3Boolean,
    terminateSimulation: *mut fmi3Boolean,
    nominalsOfContinuousStatesChanged: *mut fmi3Boolean,
    valuesOfContinuousStatesChanged: *mut fmi3Boolean,
    nextEventTimeDefined: *mut fmi3Boolean,
    nextEventTime: *mut fmi3Float64,
) -> fmi3Status {
    let _ = (
        discreteStatesNeedUpdate,
        terminateSimulation,
        nominalsOfContinuousStatesChanged,
        valuesOfContinuousStatesChanged,
        nextEventTimeDefined,
        nextEventTime,
    );
    unsupported(instance, "fmi3UpdateDiscreteStates", NO_EVENTS)
}

#[no_mangle]
pub extern "C" fn fmi3EnterContinuousTimeMode(instance: fmi3Instance) -> fmi3Status {
    unsupported(instance, "fmi3EnterContinuousTimeMode", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3CompletedIntegratorStep(
    instance: fmi3Instance,
    noSetFMUStatePriorToCurrentPoint: fmi3Boolean,
    enterEventMode: *mut fmi3Boolean,
    terminateSimulation: *mut fmi3Boolean,
) -> fmi3Status {
    let _ = (
        noSetFMUStatePriorToCurrentPoint,
        enterEventMode,
        terminateSimulation,
    );
    unsupported(instance, "fmi3CompletedIntegratorStep", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub extern "C" fn fmi3SetTime(instance: fmi3Instance, time: fmi3Float64) -> fmi3Status {
    let _ = time;
    unsupported(instance, "fmi3SetTime", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3SetContinuousStates(
    instance: fmi3Instance,
    continuousStates: *const fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    let _ = (continuousStates, nContinuousStates);
    unsupported(instance, "fmi3SetContinuousStates", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetContinuousStateDerivatives(
    instance: fmi3Instance,
    derivatives: *mut fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    let _ = (derivatives, nContinuousStates);
    unsupported(
        instance,
        "fmi3GetContinuousStateDerivatives",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetEventIndicators(
    instance: fmi3Instance,
    eventIndicators: *mut fmi3Float64,
    nEventIndicators: usize,
) -> fmi3Status {
    let _ = (eventIndicators, nEventIndicators);
    unsupported(instance, "fmi3GetEventIndicators", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetContinuousStates(
    instance: fmi3Instance,
    continuousStates: *mut fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    let _ = (continuousStates, nContinuousStates);
    unsupported(instance, "fmi3GetContinuousStates", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNominalsOfContinuousStates(
    instance: fmi3Instance,
    nominals: *mut fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    let _ = (nominals, nContinuousStates);
    unsupported(
        instance,
        "fmi3GetNominalsOfContinuousStates",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfEventIndicators(
    instance: fmi3Instance,
    nEventIndicators: *mut usize,
) -> fmi3Status {
    let _ = nEventIndicators;
    unsupported(
        instance,
        "fmi3GetNumberOfEventIndicators",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetNumberOfContinuousStates(
    instance: fmi3Instance,
    nContinuousStates: *mut usize,
) -> fmi3Status {
    let _ = nContinuousStates;
    unsupported(
        instance,
        "fmi3GetNumberOfContinuousStates",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub extern "C" fn fmi3EnterStepMode(instance: fmi3Instance) -> fmi3Status {
    // Only reachable from Event Mode, which these FMUs never enter: exiting initialization goes
    // straight to Step Mode.
    unsupported(instance, "fmi3EnterStepMode", NO_EVENTS)
}

#[no_mangle]
pub unsafe extern "C" fn fmi3GetOutputDerivatives(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    orders: *const fmi3Int32,
    values: *mut fmi3Float64,
    nValues: usize,
) -> fmi3Status {
    with_instance(
        instance,
        "fmi3GetOutputDerivatives",
        mask::OUTPUT_DERIVATIVES,
        |inst| {
            Instance::check_count(nValueReferences, nValues)?;
            // SAFETY: FMI contract: the arrays hold nValueReferences / nValues elements.
            let (vrs, ord, _) = unsafe {
                (
                    slice(valueReferences, nValueReferences, "valueReferences[]")?,
                    slice(orders, nValueReferences, "orders[]")?,
                    slice_mut(values, nValues, "values[]")?,
                )
            };
            inst.get_output_derivatives(vrs, ord)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi3DoStep(
    instance: fmi3Instance,
    currentCommunicationPoint: fmi3Float64,
    communicationStepSize: fmi3Float64,
    noSetFMUStatePriorToCurrentPoint: fmi3Boolean,
    eventHandlingNeeded: *mut fmi3Boolean,
    terminateSimulation: *mut fmi3Boolean,
    earlyReturn: *mut fmi3Boolean,
    lastSuccessfulTime: *mut fmi3Float64,
) -> fmi3Status {
    // Saved states are independent images, so whether the master will roll back does not matter.
    let _ = noSetFMUStatePriorToCurrentPoint;
    let mut report = StepReport::default();
    let s = with_instance(instance, "fmi3DoStep", mask::DO_STEP, |inst| {
        if eventHandlingNeeded.is_null()
            || terminateSimulation.is_null()
            || earlyReturn.is_null()
            || lastSuccessfulTime.is_null()
        {
            return Err(err(
                "an out-argument (eventHandlingNeeded, terminateSimulation, earlyReturn or \
                 lastSuccessfulTime) is NULL; FMI 3.0 requires all four",
            ));
        }
        inst.do_step(
            currentCommunicationPoint,
            communicationStepSize,
            &mut report,
        )
    });
    if s != fmi3Status_fmi3Fatal
        && !(eventHandlingNeeded.is_null()
            || terminateSimulation.is_null()
            || earlyReturn.is_null()
            || lastSuccessfulTime.is_null())
    {
        // SAFETY: four non-null pointers to the master's variables (FMI contract). Written even
        // for a refused step, so a master never reads uninitialized out-arguments.
        unsafe {
            put(eventHandlingNeeded, false);
            put(terminateSimulation, report.terminate_simulation);
            put(earlyReturn, false);
            put(lastSuccessfulTime, report.last_successful_time);
        }
    }
    s
}

#[no_mangle]
pub extern "C" fn fmi3ActivateModelPartition(
    instance: fmi3Instance,
    clockReference: fmi3ValueReference,
    activationTime: fmi3Float64,
) -> fmi3Status {
    let _ = (clockReference, activationTime);
    unsupported(
        instance,
        "fmi3ActivateModelPartition",
        "it is a Co-Simulation FMU only (no Scheduled Execution)",
    )
}

/// Test hook, not part of FMI: makes the instance panic inside a guarded call, so the tests can
/// check that the panic is caught (`fmi3Fatal`, a log line, the process goes on). Hidden from
/// the header.
#[doc(hidden)]
#[no_mangle]
pub extern "C" fn flexjoint_fmi3_test_panic(instance: fmi3Instance) -> fmi3Status {
    with_instance(
        instance,
        "flexjoint_fmi3_test_panic",
        !0,
        Instance::panic_for_test,
    )
}
