//! The exported FMI 2.0 functions (common and Co-Simulation API of `fmi2Functions.h`), and the
//! only `unsafe` code of the FMI layer.
//!
//! Each function is a plain `#[no_mangle] pub unsafe extern "C" fn` so that cbindgen writes its
//! prototype into `include/flexjoint_fmi2.h`, which a test compiles together with the official
//! `fmi2Functions.h`: a signature that drifts from the standard fails there.
//!
//! # Safety
//!
//! The contract of every function is the FMI 2.0 standard's: a non-null `fmi2Component` is one
//! this library returned from `fmi2Instantiate` and has not freed, calls on one instance do not
//! overlap, every non-null array holds at least the given number of elements, and every non-null
//! string is NUL-terminated. Within that contract the functions check what can be checked: null
//! pointers, value references, states, values. Every entry point runs under `catch_unwind`.

#![allow(non_snake_case)]
#![allow(clippy::missing_safety_doc)] // the contract is the FMI standard's, stated above
#![deny(unsafe_op_in_unsafe_fn)]

use super::{mask, CallResult, Fmi2Logger, Instance, SavedState, State};
use crate::fmi::model::{InstanceArgs, Logger as _, ModelError, Status};
use crate::fmi::registry;
use crate::fmi::table::Type;
use fmi_sys::fmi2::*;
use std::ffi::{c_char, c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

pub(super) fn status(s: Status) -> fmi2Status {
    match s {
        Status::Ok => fmi2Status_fmi2OK,
        Status::Warning => fmi2Status_fmi2Warning,
        Status::Discard => fmi2Status_fmi2Discard,
        Status::Error => fmi2Status_fmi2Error,
        Status::Fatal => fmi2Status_fmi2Fatal,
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
/// turns a panic into `fmi2Fatal` (and the instance into the fatal state), and raises an `Ok`
/// to `fmi2Warning` when a warning was logged during the call.
fn with_instance(
    c: fmi2Component,
    function: &str,
    allowed: u8,
    f: impl FnOnce(&mut Instance) -> CallResult,
) -> fmi2Status {
    if c.is_null() {
        // No instance, so no logger to tell: the status is all a master gets.
        return fmi2Status_fmi2Error;
    }
    let inst = c.cast::<Instance>();
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: `c` is non-null and, by the FMI contract (module docs), a live instance made
        // by fmi2Instantiate, not used concurrently; the reference lives only for this call.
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
            fmi2Status_fmi2Fatal
        }
    }
}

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

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    fmi2TypesPlatform.as_ptr().cast()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    fmi2Version.as_ptr().cast()
}

#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instanceName: fmi2String,
    fmuType: fmi2Type,
    fmuGUID: fmi2String,
    fmuResourceLocation: fmi2String,
    functions: *const fmi2CallbackFunctions,
    visible: fmi2Boolean,
    loggingOn: fmi2Boolean,
) -> fmi2Component {
    let _ = visible; // nothing to show
    let made = catch_unwind(AssertUnwindSafe(|| {
        if functions.is_null() {
            return None;
        }
        // SAFETY: non-null; the master's callback struct, valid for this call.
        let f = unsafe { &*functions };
        // SAFETY: the FMI contract: a non-null string argument is NUL-terminated.
        let name = unsafe { string(instanceName, "instanceName") }.unwrap_or("");
        let early = Fmi2Logger::new(f.logger, f.componentEnvironment, name, true, None);
        let fail = |msg: String| {
            early.status(Status::Error, &format!("fmi2Instantiate: {msg}"));
            None
        };
        if name.is_empty() {
            return fail("instanceName is NULL or empty; give the instance a name".into());
        }
        // SAFETY: as above.
        let guid = match unsafe { string(fmuGUID, "fmuGUID") } {
            Ok(g) => g,
            Err(e) => return fail(e.message),
        };
        let Some(entry) = registry::by_guid(guid) else {
            let known: Vec<String> = registry::MODELS
                .iter()
                .map(|m| {
                    let d = (m.description)();
                    format!("{} {}", d.model_identifier, d.guid)
                })
                .collect();
            return fail(format!(
                "GUID {guid} matches no model of this library (it has: {}); the FMU's binary and \
                 modelDescription.xml come from different builds: rebuild the FMU with \
                 `cargo run --release -- fmu`",
                known.join(", ")
            ));
        };
        let desc = (entry.description)();
        if fmuType != fmi2Type_fmi2CoSimulation {
            return fail(format!(
                "{} is a Co-Simulation FMU only; fmuType {fmuType} (Model Exchange) is not \
                 supported",
                desc.model_name
            ));
        }
        // SAFETY: as above; NULL is allowed and means no resources.
        let resources = unsafe { string(fmuResourceLocation, "fmuResourceLocation") }.unwrap_or("");
        let log = Fmi2Logger::new(
            f.logger,
            f.componentEnvironment,
            name,
            loggingOn != 0,
            Some(desc),
        );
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
pub unsafe extern "C" fn fmi2FreeInstance(c: fmi2Component) {
    if c.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: a live instance from fmi2Instantiate (FMI contract), freed exactly once here;
        // the master does not use `c` afterwards.
        drop(unsafe { Box::from_raw(c.cast::<Instance>()) });
    }));
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: fmi2Component,
    loggingOn: fmi2Boolean,
    nCategories: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    with_instance(c, "fmi2SetDebugLogging", mask::SET_DEBUG_LOGGING, |inst| {
        // SAFETY: FMI contract: `categories` holds nCategories strings.
        let cats = unsafe { slice(categories, nCategories, "categories") }?;
        let mut names = Vec::with_capacity(cats.len());
        for &p in cats {
            // SAFETY: each element is a NUL-terminated string (FMI contract).
            names.push(unsafe { string(p, "a category") }?);
        }
        inst.set_debug_logging(loggingOn != 0, &names)
    })
}

#[no_mangle]
pub extern "C" fn fmi2SetupExperiment(
    c: fmi2Component,
    toleranceDefined: fmi2Boolean,
    tolerance: fmi2Real,
    startTime: fmi2Real,
    stopTimeDefined: fmi2Boolean,
    stopTime: fmi2Real,
) -> fmi2Status {
    // The tolerance is for an FMU's own integrator; the controller has none, and the plant's
    // accuracy is set by its `substeps` parameter.
    let _ = (toleranceDefined, tolerance);
    with_instance(c, "fmi2SetupExperiment", mask::SETUP_EXPERIMENT, |inst| {
        inst.setup_experiment(startTime, (stopTimeDefined != 0).then_some(stopTime))
    })
}

#[no_mangle]
pub extern "C" fn fmi2EnterInitializationMode(c: fmi2Component) -> fmi2Status {
    with_instance(
        c,
        "fmi2EnterInitializationMode",
        mask::ENTER_INITIALIZATION_MODE,
        Instance::enter_initialization_mode,
    )
}

#[no_mangle]
pub extern "C" fn fmi2ExitInitializationMode(c: fmi2Component) -> fmi2Status {
    with_instance(
        c,
        "fmi2ExitInitializationMode",
        mask::EXIT_INITIALIZATION_MODE,
        Instance::exit_initialization_mode,
    )
}

#[no_mangle]
pub extern "C" fn fmi2Terminate(c: fmi2Component) -> fmi2Status {
    with_instance(c, "fmi2Terminate", mask::TERMINATE, Instance::terminate)
}

#[no_mangle]
pub extern "C" fn fmi2Reset(c: fmi2Component) -> fmi2Status {
    with_instance(c, "fmi2Reset", mask::RESET, Instance::reset)
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, "fmi2GetReal", mask::GET, |inst| {
        // SAFETY: FMI contract: both arrays hold nvr elements; `value` is the master's output.
        let (vrs, out) = unsafe { (slice(vr, nvr, "vr[]")?, slice_mut(value, nvr, "value[]")?) };
        inst.get(vrs, Type::Real, out, |v, vr| v.real(vr))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Integer,
) -> fmi2Status {
    with_instance(c, "fmi2GetInteger", mask::GET, |inst| {
        // SAFETY: as in fmi2GetReal.
        let (vrs, out) = unsafe { (slice(vr, nvr, "vr[]")?, slice_mut(value, nvr, "value[]")?) };
        inst.get(vrs, Type::Integer, out, |v, vr| v.integer(vr))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    with_instance(c, "fmi2GetBoolean", mask::GET, |inst| {
        // SAFETY: as in fmi2GetReal.
        let (vrs, out) = unsafe { (slice(vr, nvr, "vr[]")?, slice_mut(value, nvr, "value[]")?) };
        inst.get(vrs, Type::Boolean, out, |v, vr| {
            v.boolean(vr) as fmi2Boolean
        })
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2String,
) -> fmi2Status {
    with_instance(c, "fmi2GetString", mask::GET, |inst| {
        // SAFETY: as in fmi2GetReal. The strings stay valid until the next call on this
        // instance (they live in its string buffer), as FMI 2.0 requires.
        let (vrs, out) = unsafe { (slice(vr, nvr, "vr[]")?, slice_mut(value, nvr, "value[]")?) };
        let ptrs = inst.get_strings(vrs)?;
        out.copy_from_slice(&ptrs);
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Real,
) -> fmi2Status {
    with_instance(c, "fmi2SetReal", mask::SET_REAL, |inst| {
        // SAFETY: FMI contract: both arrays hold nvr elements.
        let (vrs, vals) = unsafe { (slice(vr, nvr, "vr[]")?, slice(value, nvr, "value[]")?) };
        inst.set_reals(vrs, vals)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Integer,
) -> fmi2Status {
    with_instance(c, "fmi2SetInteger", mask::SET_OTHER, |inst| {
        // SAFETY: as in fmi2SetReal.
        let (vrs, vals) = unsafe { (slice(vr, nvr, "vr[]")?, slice(value, nvr, "value[]")?) };
        inst.set(vrs, Type::Integer, &|v, i, vr| v.set_integer(vr, vals[i]))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Boolean,
) -> fmi2Status {
    with_instance(c, "fmi2SetBoolean", mask::SET_OTHER, |inst| {
        // SAFETY: as in fmi2SetReal.
        let (vrs, vals) = unsafe { (slice(vr, nvr, "vr[]")?, slice(value, nvr, "value[]")?) };
        inst.set(vrs, Type::Boolean, &|v, i, vr| {
            v.set_boolean(vr, vals[i] != 0)
        })
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2String,
) -> fmi2Status {
    with_instance(c, "fmi2SetString", mask::SET_OTHER, |inst| {
        // SAFETY: as in fmi2SetReal.
        let (vrs, ptrs) = unsafe { (slice(vr, nvr, "vr[]")?, slice(value, nvr, "value[]")?) };
        let mut strings = Vec::with_capacity(nvr);
        for &p in ptrs {
            // SAFETY: each element is NUL-terminated (FMI contract).
            strings.push(unsafe { string(p, "a value[] string") }?);
        }
        inst.set(vrs, Type::String, &|v, i, vr| v.set_string(vr, strings[i]))
    })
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
            "{function}: {} cannot save its state (canGetAndSetFMUstate or canSerializeFMUstate \
             is false)",
            inst.desc.model_name
        )))
    }
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, "fmi2GetFMUstate", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi2GetFMUstate")?;
        if FMUstate.is_null() {
            return Err(err("FMUstate is NULL; pass the address of an fmi2FMUstate"));
        }
        let bytes = inst.serialize();
        // SAFETY: non-null pointer to the master's fmi2FMUstate variable.
        let slot = unsafe { &mut *FMUstate };
        if slot.is_null() {
            *slot = Box::into_raw(Box::new(SavedState { bytes })).cast();
        } else {
            // SAFETY: a non-null *FMUstate is one this library made (FMI 2.0: it is reused).
            unsafe { &mut *slot.cast::<SavedState>() }.bytes = bytes;
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetFMUstate(c: fmi2Component, FMUstate: fmi2FMUstate) -> fmi2Status {
    with_instance(c, "fmi2SetFMUstate", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi2SetFMUstate")?;
        if FMUstate.is_null() {
            return Err(err("FMUstate is NULL; pass one from fmi2GetFMUstate"));
        }
        // SAFETY: a non-null FMU state made by fmi2GetFMUstate/fmi2DeSerializeFMUstate and not
        // freed (FMI contract).
        let saved = unsafe { &*FMUstate.cast::<SavedState>() };
        inst.restore(&saved.bytes)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, "fmi2FreeFMUstate", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi2FreeFMUstate")?;
        if FMUstate.is_null() {
            return Err(err("FMUstate is NULL; pass the address of an fmi2FMUstate"));
        }
        // SAFETY: non-null pointer to the master's fmi2FMUstate variable.
        let slot = unsafe { &mut *FMUstate };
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
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    with_instance(c, "fmi2SerializedFMUstateSize", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi2SerializedFMUstateSize")?;
        if FMUstate.is_null() || size.is_null() {
            return Err(err("FMUstate or size is NULL"));
        }
        // SAFETY: FMU state made by this library (FMI contract); `size` is the master's variable.
        unsafe { *size = (*FMUstate.cast::<SavedState>()).bytes.len() };
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    serializedState: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    with_instance(c, "fmi2SerializeFMUstate", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi2SerializeFMUstate")?;
        if FMUstate.is_null() {
            return Err(err("FMUstate is NULL"));
        }
        // SAFETY: FMU state made by this library (FMI contract).
        let bytes = &unsafe { &*FMUstate.cast::<SavedState>() }.bytes;
        if size < bytes.len() {
            return Err(err(format!(
                "size = {size}, but the state needs {} bytes (ask fmi2SerializedFMUstateSize)",
                bytes.len()
            )));
        }
        // SAFETY: the master's buffer of `size` bytes (FMI contract).
        let out = unsafe { slice_mut(serializedState.cast::<u8>(), size, "serializedState") }?;
        out[..bytes.len()].copy_from_slice(bytes);
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: fmi2Component,
    serializedState: *const fmi2Byte,
    size: usize,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    with_instance(c, "fmi2DeSerializeFMUstate", mask::FMU_STATE, |inst| {
        check_capability(inst, "fmi2DeSerializeFMUstate")?;
        if FMUstate.is_null() {
            return Err(err("FMUstate is NULL; pass the address of an fmi2FMUstate"));
        }
        // SAFETY: the master's buffer of `size` bytes (FMI contract).
        let bytes = unsafe { slice(serializedState.cast::<u8>(), size, "serializedState") }?;
        inst.check_serialized(bytes)?;
        // SAFETY: non-null pointer to the master's fmi2FMUstate variable.
        let slot = unsafe { &mut *FMUstate };
        if slot.is_null() {
            *slot = Box::into_raw(Box::new(SavedState {
                bytes: bytes.to_vec(),
            }))
            .cast();
        } else {
            // SAFETY: a non-null *FMUstate is one this library made; it is reused.
            unsafe { &mut *slot.cast::<SavedState>() }.bytes = bytes.to_vec();
        }
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: fmi2Component,
    vUnknown_ref: *const fmi2ValueReference,
    nUnknown: usize,
    vKnown_ref: *const fmi2ValueReference,
    nKnown: usize,
    dvKnown: *const fmi2Real,
    dvUnknown: *mut fmi2Real,
) -> fmi2Status {
    with_instance(
        c,
        "fmi2GetDirectionalDerivative",
        mask::DIRECTIONAL_DERIVATIVE,
        |inst| {
            // SAFETY: FMI contract: the arrays hold nUnknown, nKnown, nKnown, nUnknown elements.
            let (unknowns, knowns, seed, out) = unsafe {
                (
                    slice(vUnknown_ref, nUnknown, "vUnknown_ref[]")?,
                    slice(vKnown_ref, nKnown, "vKnown_ref[]")?,
                    slice(dvKnown, nKnown, "dvKnown[]")?,
                    slice_mut(dvUnknown, nUnknown, "dvUnknown[]")?,
                )
            };
            inst.directional_derivative(unknowns, knowns, seed, out)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    order: *const fmi2Integer,
    value: *const fmi2Real,
) -> fmi2Status {
    with_instance(
        c,
        "fmi2SetRealInputDerivatives",
        mask::SET_REAL_INPUT_DERIVATIVES,
        |inst| {
            // SAFETY: FMI contract: the three arrays hold nvr elements.
            let (vrs, orders, vals) = unsafe {
                (
                    slice(vr, nvr, "vr[]")?,
                    slice(order, nvr, "order[]")?,
                    slice(value, nvr, "value[]")?,
                )
            };
            inst.set_real_input_derivatives(vrs, orders, vals)
        },
    )
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    order: *const fmi2Integer,
    value: *mut fmi2Real,
) -> fmi2Status {
    with_instance(
        c,
        "fmi2GetRealOutputDerivatives",
        mask::GET_REAL_OUTPUT_DERIVATIVES,
        |inst| {
            // SAFETY: FMI contract: the three arrays hold nvr elements.
            let (vrs, orders, _) = unsafe {
                (
                    slice(vr, nvr, "vr[]")?,
                    slice(order, nvr, "order[]")?,
                    slice_mut(value, nvr, "value[]")?,
                )
            };
            inst.get_real_output_derivatives(vrs, orders)
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2DoStep(
    c: fmi2Component,
    currentCommunicationPoint: fmi2Real,
    communicationStepSize: fmi2Real,
    noSetFMUStatePriorToCurrentPoint: fmi2Boolean,
) -> fmi2Status {
    // Saved states are independent images, so whether the master will roll back does not matter.
    let _ = noSetFMUStatePriorToCurrentPoint;
    with_instance(c, "fmi2DoStep", mask::DO_STEP, |inst| {
        inst.do_step(currentCommunicationPoint, communicationStepSize)
    })
}

#[no_mangle]
pub extern "C" fn fmi2CancelStep(c: fmi2Component) -> fmi2Status {
    // CANCEL_STEP allows no state: steps are synchronous, there is never one to cancel.
    with_instance(c, "fmi2CancelStep", mask::CANCEL_STEP, |_| {
        Err(err(
            "no step is in progress (fmi2DoStep never returns fmi2Pending)",
        ))
    })
}

fn not_available(what: &str) -> CallResult {
    Err(ModelError::discard(
        "logStatusDiscard",
        format!("{what} is not available: fmi2DoStep is synchronous and never returns fmi2Pending"),
    ))
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Status,
) -> fmi2Status {
    with_instance(c, "fmi2GetStatus", mask::GET_STATUS, |_| {
        if value.is_null() {
            return Err(err("value is NULL"));
        }
        not_available(&format!("status kind {s}"))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Real,
) -> fmi2Status {
    with_instance(c, "fmi2GetRealStatus", mask::GET_STATUS, |inst| {
        if value.is_null() {
            return Err(err("value is NULL"));
        }
        if s != fmi2StatusKind_fmi2LastSuccessfulTime {
            return not_available(&format!("Real status kind {s}"));
        }
        // SAFETY: non-null pointer to the master's variable.
        unsafe { *value = inst.last_successful_time() };
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetIntegerStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Integer,
) -> fmi2Status {
    with_instance(c, "fmi2GetIntegerStatus", mask::GET_STATUS, |_| {
        if value.is_null() {
            return Err(err("value is NULL"));
        }
        not_available(&format!("Integer status kind {s}"))
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    with_instance(c, "fmi2GetBooleanStatus", mask::GET_STATUS, |inst| {
        if value.is_null() {
            return Err(err("value is NULL"));
        }
        if s != fmi2StatusKind_fmi2Terminated {
            return not_available(&format!("Boolean status kind {s}"));
        }
        // SAFETY: non-null pointer to the master's variable.
        unsafe { *value = inst.terminate_requested() as fmi2Boolean };
        Ok(Status::Ok)
    })
}

#[no_mangle]
pub unsafe extern "C" fn fmi2GetStringStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2String,
) -> fmi2Status {
    with_instance(c, "fmi2GetStringStatus", mask::GET_STATUS, |_| {
        if value.is_null() {
            return Err(err("value is NULL"));
        }
        not_available(&format!("String status kind {s}"))
    })
}

/// Test hook, not part of FMI: makes the instance panic inside a guarded call, so the tests can
/// check that the panic is caught (`fmi2Fatal`, a log line, the process goes on). Hidden from
/// the header.
#[doc(hidden)]
#[no_mangle]
pub extern "C" fn flexjoint_fmi2_test_panic(c: fmi2Component) -> fmi2Status {
    with_instance(c, "flexjoint_fmi2_test_panic", !0, Instance::panic_for_test)
}
