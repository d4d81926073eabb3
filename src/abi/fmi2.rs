//! The exported FMI 2.0 functions: the common and Co-Simulation API of `fmi2Functions.h`.
//!
//! cbindgen reads this file alone and writes `include/flexjoint_fmi2.h`, which a test compiles
//! together with the official `fmi2Functions.h`: a signature that drifts from the standard
//! fails there. Every body is one call of the shared calling convention ([`super`]), with the
//! FMI 2.0 states of [`crate::fmi::fmi2`].
#![allow(non_snake_case)]

use super::log::Fmi2Sink;
use super::{guard, put, string, Request};
use crate::fmi::fmi2::{mask, Fmi2};
use crate::fmi::instance::Instance;
use crate::fmi::model::{err, ModelError, Status};
use fmi_sys::fmi2::*;
use std::ffi::c_char;

/// The C status of a call.
pub(super) fn status(s: Status) -> fmi2Status {
    match s {
        Status::Ok => fmi2Status_fmi2OK,
        Status::Warning => fmi2Status_fmi2Warning,
        Status::Discard => fmi2Status_fmi2Discard,
        Status::Error => fmi2Status_fmi2Error,
        Status::Fatal => fmi2Status_fmi2Fatal,
    }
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
pub extern "C" fn fmi2Instantiate(
    instanceName: fmi2String,
    fmuType: fmi2Type,
    fmuGUID: fmi2String,
    fmuResourceLocation: fmi2String,
    functions: *const fmi2CallbackFunctions,
    visible: fmi2Boolean,
    loggingOn: fmi2Boolean,
) -> fmi2Component {
    let _ = visible; // nothing to show
    if functions.is_null() {
        return std::ptr::null_mut();
    }
    // SAFETY: non-null; the master's callback struct, valid for this call (FMI contract). The
    // strings are NUL-terminated when non-null; NULL is refused with a message, or means no
    // resources.
    let (f, name, token, resources) = unsafe {
        (
            &*functions,
            string(instanceName, "instanceName").unwrap_or(""),
            string(fmuGUID, "fmuGUID"),
            string(fmuResourceLocation, "fmuResourceLocation").unwrap_or(""),
        )
    };
    let req = Request {
        function: "fmi2Instantiate",
        name,
        token,
        token_argument: "GUID",
        resources,
        logging_on: loggingOn != 0,
    };
    super::instantiate::<Fmi2>(
        req,
        || Fmi2Sink::boxed(f.logger, f.componentEnvironment, name),
        |desc| {
            if fmuType == fmi2Type_fmi2CoSimulation {
                return Ok(());
            }
            Err(format!(
                "{} is a Co-Simulation FMU only; fmuType {fmuType} (Model Exchange) is not \
                 supported",
                desc.model_name
            ))
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2FreeInstance(c: fmi2Component) {
    super::free::<Fmi2>(c)
}

#[no_mangle]
pub extern "C" fn fmi2SetDebugLogging(
    c: fmi2Component,
    loggingOn: fmi2Boolean,
    nCategories: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    status(super::set_debug_logging::<Fmi2>(
        c,
        "fmi2SetDebugLogging",
        mask::SET_DEBUG_LOGGING,
        loggingOn != 0,
        nCategories,
        categories,
    ))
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
    status(guard::<Fmi2>(
        c,
        "fmi2SetupExperiment",
        mask::SETUP_EXPERIMENT,
        |inst| inst.setup_experiment(startTime, (stopTimeDefined != 0).then_some(stopTime)),
    ))
}

#[no_mangle]
pub extern "C" fn fmi2EnterInitializationMode(c: fmi2Component) -> fmi2Status {
    status(guard::<Fmi2>(
        c,
        "fmi2EnterInitializationMode",
        mask::ENTER_INITIALIZATION_MODE,
        |inst| inst.enter_initialization_mode(),
    ))
}

#[no_mangle]
pub extern "C" fn fmi2ExitInitializationMode(c: fmi2Component) -> fmi2Status {
    status(guard::<Fmi2>(
        c,
        "fmi2ExitInitializationMode",
        mask::EXIT_INITIALIZATION_MODE,
        |inst| inst.exit_initialization_mode(),
    ))
}

#[no_mangle]
pub extern "C" fn fmi2Terminate(c: fmi2Component) -> fmi2Status {
    status(guard::<Fmi2>(c, "fmi2Terminate", mask::TERMINATE, |inst| {
        inst.terminate()
    }))
}

#[no_mangle]
pub extern "C" fn fmi2Reset(c: fmi2Component) -> fmi2Status {
    status(guard::<Fmi2>(c, "fmi2Reset", mask::RESET, |inst| {
        inst.reset()
    }))
}

#[no_mangle]
pub extern "C" fn fmi2GetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Real,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2GetReal",
        mask::GET,
        (vr, nvr),
        (value, nvr),
        Instance::get_reals,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2GetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Integer,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2GetInteger",
        mask::GET,
        (vr, nvr),
        (value, nvr),
        Instance::get_integers,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2GetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2GetBoolean",
        mask::GET,
        (vr, nvr),
        (value, nvr),
        Instance::get_booleans,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2GetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2String,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2GetString",
        mask::GET,
        (vr, nvr),
        (value, nvr),
        Instance::get_strings,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Real,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2SetReal",
        mask::SET,
        (vr, nvr),
        (value, nvr),
        Instance::set_reals,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Integer,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2SetInteger",
        mask::SET,
        (vr, nvr),
        (value, nvr),
        Instance::set_integers,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Boolean,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2SetBoolean",
        mask::SET,
        (vr, nvr),
        (value, nvr),
        Instance::set_booleans,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2String,
) -> fmi2Status {
    status(super::access::<Fmi2, _>(
        c,
        "fmi2SetString",
        mask::SET,
        (vr, nvr),
        (value, nvr),
        super::set_c_strings,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2GetFMUstate(c: fmi2Component, FMUstate: *mut fmi2FMUstate) -> fmi2Status {
    status(super::get_fmu_state::<Fmi2>(
        c,
        "fmi2GetFMUstate",
        mask::FMU_STATE,
        FMUstate,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SetFMUstate(c: fmi2Component, FMUstate: fmi2FMUstate) -> fmi2Status {
    status(super::set_fmu_state::<Fmi2>(
        c,
        "fmi2SetFMUstate",
        mask::FMU_STATE,
        FMUstate,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2FreeFMUstate(c: fmi2Component, FMUstate: *mut fmi2FMUstate) -> fmi2Status {
    status(super::free_fmu_state::<Fmi2>(
        c,
        "fmi2FreeFMUstate",
        mask::FMU_STATE,
        FMUstate,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SerializedFMUstateSize(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    status(super::serialized_fmu_state_size::<Fmi2>(
        c,
        "fmi2SerializedFMUstateSize",
        mask::FMU_STATE,
        FMUstate,
        size,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SerializeFMUstate(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    serializedState: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    status(super::serialize_fmu_state::<Fmi2>(
        c,
        "fmi2SerializeFMUstate",
        mask::FMU_STATE,
        FMUstate,
        (serializedState.cast(), size),
    ))
}

#[no_mangle]
pub extern "C" fn fmi2DeSerializeFMUstate(
    c: fmi2Component,
    serializedState: *const fmi2Byte,
    size: usize,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    status(super::deserialize_fmu_state::<Fmi2>(
        c,
        "fmi2DeSerializeFMUstate",
        mask::FMU_STATE,
        (serializedState.cast(), size),
        FMUstate,
    ))
}

#[no_mangle]
pub extern "C" fn fmi2GetDirectionalDerivative(
    c: fmi2Component,
    vUnknown_ref: *const fmi2ValueReference,
    nUnknown: usize,
    vKnown_ref: *const fmi2ValueReference,
    nKnown: usize,
    dvKnown: *const fmi2Real,
    dvUnknown: *mut fmi2Real,
) -> fmi2Status {
    status(guard::<Fmi2>(
        c,
        "fmi2GetDirectionalDerivative",
        mask::DIRECTIONAL_DERIVATIVE,
        |inst| {
            // SAFETY: FMI contract: the arrays hold nUnknown, nKnown, nKnown, nUnknown elements.
            let (unknowns, knowns, seed, out) = unsafe {
                (
                    super::slice(vUnknown_ref, nUnknown, "vUnknown_ref[]")?,
                    super::slice(vKnown_ref, nKnown, "vKnown_ref[]")?,
                    super::slice(dvKnown, nKnown, "dvKnown[]")?,
                    super::slice(dvUnknown, nUnknown, "dvUnknown[]")?,
                )
            };
            inst.directional_derivative(unknowns, knowns, seed, out)
        },
    ))
}

#[no_mangle]
pub extern "C" fn fmi2SetRealInputDerivatives(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    order: *const fmi2Integer,
    value: *const fmi2Real,
) -> fmi2Status {
    status(guard::<Fmi2>(
        c,
        "fmi2SetRealInputDerivatives",
        mask::SET_REAL_INPUT_DERIVATIVES,
        |inst| {
            // SAFETY: FMI contract: the three arrays hold nvr elements.
            let (vrs, orders, vals) = unsafe {
                (
                    super::slice(vr, nvr, "vr[]")?,
                    super::slice(order, nvr, "order[]")?,
                    super::slice(value, nvr, "value[]")?,
                )
            };
            inst.set_real_input_derivatives(vrs, orders, vals)
        },
    ))
}

#[no_mangle]
pub extern "C" fn fmi2GetRealOutputDerivatives(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    order: *const fmi2Integer,
    value: *mut fmi2Real,
) -> fmi2Status {
    status(guard::<Fmi2>(
        c,
        "fmi2GetRealOutputDerivatives",
        mask::GET_REAL_OUTPUT_DERIVATIVES,
        |inst| {
            // SAFETY: FMI contract: the three arrays hold nvr elements.
            let (vrs, orders, _) = unsafe {
                (
                    super::slice(vr, nvr, "vr[]")?,
                    super::slice(order, nvr, "order[]")?,
                    super::slice(value, nvr, "value[]")?,
                )
            };
            inst.get_output_derivatives(vrs, orders)
        },
    ))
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
    status(guard::<Fmi2>(c, "fmi2DoStep", mask::DO_STEP, |inst| {
        inst.do_step(currentCommunicationPoint, communicationStepSize)
    }))
}

#[no_mangle]
pub extern "C" fn fmi2CancelStep(c: fmi2Component) -> fmi2Status {
    // CANCEL_STEP allows no state: steps are synchronous, there is never one to cancel.
    status(guard::<Fmi2>(
        c,
        "fmi2CancelStep",
        mask::CANCEL_STEP,
        |_| {
            Err(err(
                "no step is in progress (fmi2DoStep never returns fmi2Pending)",
            ))
        },
    ))
}

fn not_available(what: String) -> Result<Status, ModelError> {
    Err(ModelError::discard(
        crate::fmi::model::category::DISCARD,
        format!("{what} is not available: fmi2DoStep is synchronous and never returns fmi2Pending"),
    ))
}

/// The status queries: `value` must not be NULL; `answer` gives the value of the kinds that
/// have one, or None.
fn get_status<T>(
    c: fmi2Component,
    function: &str,
    value: *mut T,
    what: &str,
    answer: impl FnOnce(&crate::fmi::instance::Instance<Fmi2>) -> Option<T>,
) -> fmi2Status {
    status(guard::<Fmi2>(c, function, mask::GET_STATUS, |inst| {
        if value.is_null() {
            return Err(err("value is NULL"));
        }
        let Some(x) = answer(inst) else {
            return not_available(what.to_owned());
        };
        // SAFETY: non-null pointer to the master's variable (FMI contract).
        unsafe { put(value, x) };
        Ok(Status::Ok)
    }))
}

#[no_mangle]
pub extern "C" fn fmi2GetStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Status,
) -> fmi2Status {
    get_status(
        c,
        "fmi2GetStatus",
        value,
        &format!("status kind {s}"),
        |_| None,
    )
}

#[no_mangle]
pub extern "C" fn fmi2GetRealStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Real,
) -> fmi2Status {
    get_status(
        c,
        "fmi2GetRealStatus",
        value,
        &format!("Real status kind {s}"),
        |inst| (s == fmi2StatusKind_fmi2LastSuccessfulTime).then(|| inst.last_successful_time()),
    )
}

#[no_mangle]
pub extern "C" fn fmi2GetIntegerStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Integer,
) -> fmi2Status {
    get_status(
        c,
        "fmi2GetIntegerStatus",
        value,
        &format!("Integer status kind {s}"),
        |_| None,
    )
}

#[no_mangle]
pub extern "C" fn fmi2GetBooleanStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    get_status(
        c,
        "fmi2GetBooleanStatus",
        value,
        &format!("Boolean status kind {s}"),
        |inst| {
            (s == fmi2StatusKind_fmi2Terminated).then(|| inst.terminate_requested() as fmi2Boolean)
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2GetStringStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2String,
) -> fmi2Status {
    get_status(
        c,
        "fmi2GetStringStatus",
        value,
        &format!("String status kind {s}"),
        |_| None,
    )
}
