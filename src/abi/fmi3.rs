//! The exported FMI 3.0 functions of Co-Simulation and the common API (`fmi3Functions.h`); the
//! ones of what these FMUs do not provide are in [`super::fmi3_refused`] and
//! [`super::fmi3_types`]. The library exports
//! the FMI 2.0 functions beside these (FMI 3.0 prefixes every name with `fmi3`, so they never
//! clash); which version a master uses is its choice of `modelDescription.xml`.
//!
//! cbindgen reads this file, `fmi3_refused.rs` and `fmi3_types.rs` and writes `include/flexjoint_fmi3.h`, which a
//! test compiles together with the official `fmi3Functions.h`. Every body is one call of the
//! shared calling convention ([`super`]), with the FMI 3.0 states of [`crate::fmi::fmi3`].
#![allow(non_snake_case)]
#![allow(clippy::too_many_arguments)] // the signatures are the standard's

use super::log::Fmi3Sink;
use super::{guard, put, slice, string, Request};
use crate::fmi::fmi3::{mask, Fmi3};
use crate::fmi::instance::{check_count, Instance};
use crate::fmi::model::{err, Status};
use fmi_sys::fmi3::*;
use std::ffi::c_char;

/// The C status of a call.
pub(super) fn status(s: Status) -> fmi3Status {
    match s {
        Status::Ok => fmi3Status_fmi3OK,
        Status::Warning => fmi3Status_fmi3Warning,
        Status::Discard => fmi3Status_fmi3Discard,
        Status::Error => fmi3Status_fmi3Error,
        Status::Fatal => fmi3Status_fmi3Fatal,
    }
}

#[no_mangle]
pub extern "C" fn fmi3GetVersion() -> *const c_char {
    fmi3Version.as_ptr().cast()
}

#[no_mangle]
pub extern "C" fn fmi3SetDebugLogging(
    instance: fmi3Instance,
    loggingOn: fmi3Boolean,
    nCategories: usize,
    categories: *const fmi3String,
) -> fmi3Status {
    status(super::set_debug_logging::<Fmi3>(
        instance,
        "fmi3SetDebugLogging",
        mask::ANY,
        loggingOn,
        nCategories,
        categories,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3InstantiateCoSimulation(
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
    // SAFETY: the FMI contract: a non-null string argument is NUL-terminated; NULL is refused
    // with a message, or means no resources.
    let (name, token, resources) = unsafe {
        (
            string(instanceName, "instanceName").unwrap_or(""),
            string(instantiationToken, "instantiationToken"),
            string(resourcePath, "resourcePath").unwrap_or(""),
        )
    };
    let req = Request {
        function: "fmi3InstantiateCoSimulation",
        name,
        token,
        token_argument: "instantiationToken",
        resources,
        logging_on: loggingOn,
    };
    super::instantiate::<Fmi3>(
        req,
        || Fmi3Sink::boxed(logMessage, instanceEnvironment),
        |desc| {
            if eventModeUsed {
                return Err(format!(
                    "eventModeUsed is true, but {} has no event mode (hasEventMode is false); \
                     instantiate it with eventModeUsed = false",
                    desc.model_name
                ));
            }
            if nRequiredIntermediateVariables > 0 {
                return Err(format!(
                    "{nRequiredIntermediateVariables} required intermediate variables, but {} \
                     provides no intermediate updates (providesIntermediateUpdate is false)",
                    desc.model_name
                ));
            }
            Ok(())
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi3FreeInstance(instance: fmi3Instance) {
    super::free::<Fmi3>(instance)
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
    status(guard::<Fmi3>(
        instance,
        "fmi3EnterInitializationMode",
        mask::ENTER_INITIALIZATION_MODE,
        |inst| {
            inst.setup_experiment(startTime, stopTimeDefined.then_some(stopTime))?;
            inst.enter_initialization_mode()
        },
    ))
}

#[no_mangle]
pub extern "C" fn fmi3ExitInitializationMode(instance: fmi3Instance) -> fmi3Status {
    status(guard::<Fmi3>(
        instance,
        "fmi3ExitInitializationMode",
        mask::EXIT_INITIALIZATION_MODE,
        |inst| inst.exit_initialization_mode(),
    ))
}

#[no_mangle]
pub extern "C" fn fmi3Terminate(instance: fmi3Instance) -> fmi3Status {
    status(guard::<Fmi3>(
        instance,
        "fmi3Terminate",
        mask::TERMINATE,
        |inst| inst.terminate(),
    ))
}

#[no_mangle]
pub extern "C" fn fmi3Reset(instance: fmi3Instance) -> fmi3Status {
    status(guard::<Fmi3>(instance, "fmi3Reset", mask::RESET, |inst| {
        inst.reset()
    }))
}

#[no_mangle]
pub extern "C" fn fmi3GetFloat64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Float64,
    nValues: usize,
) -> fmi3Status {
    status(super::access::<Fmi3, _>(
        instance,
        "fmi3GetFloat64",
        mask::GET,
        (valueReferences, nValueReferences),
        (values, nValues),
        Instance::get_reals,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int32,
    nValues: usize,
) -> fmi3Status {
    status(super::access::<Fmi3, _>(
        instance,
        "fmi3GetInt32",
        mask::GET,
        (valueReferences, nValueReferences),
        (values, nValues),
        Instance::get_integers,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetBoolean(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Boolean,
    nValues: usize,
) -> fmi3Status {
    status(super::access::<Fmi3, _>(
        instance,
        "fmi3GetBoolean",
        mask::GET,
        (valueReferences, nValueReferences),
        (values, nValues),
        Instance::get_booleans,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetString(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3String,
    nValues: usize,
) -> fmi3Status {
    status(super::access::<Fmi3, _>(
        instance,
        "fmi3GetString",
        mask::GET,
        (valueReferences, nValueReferences),
        (values, nValues),
        Instance::get_strings,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3SetFloat64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Float64,
    nValues: usize,
) -> fmi3Status {
    status(super::access::<Fmi3, _>(
        instance,
        "fmi3SetFloat64",
        mask::SET,
        (valueReferences, nValueReferences),
        (values, nValues),
        Instance::set_reals,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3SetInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int32,
    nValues: usize,
) -> fmi3Status {
    status(super::access::<Fmi3, _>(
        instance,
        "fmi3SetInt32",
        mask::SET,
        (valueReferences, nValueReferences),
        (values, nValues),
        Instance::set_integers,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3SetBoolean(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Boolean,
    nValues: usize,
) -> fmi3Status {
    // Read as bytes: a C `bool` that is neither 0 nor 1 would be undefined behaviour as a Rust
    // `bool`, so any nonzero byte is true.
    status(super::access::<Fmi3, *const u8>(
        instance,
        "fmi3SetBoolean",
        mask::SET,
        (valueReferences, nValueReferences),
        (values.cast(), nValues),
        Instance::set_booleans,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3SetString(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3String,
    nValues: usize,
) -> fmi3Status {
    status(super::access::<Fmi3, _>(
        instance,
        "fmi3SetString",
        mask::SET,
        (valueReferences, nValueReferences),
        (values, nValues),
        super::set_c_strings,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetNumberOfVariableDependencies(
    instance: fmi3Instance,
    valueReference: fmi3ValueReference,
    nDependencies: *mut usize,
) -> fmi3Status {
    status(guard::<Fmi3>(
        instance,
        "fmi3GetNumberOfVariableDependencies",
        mask::DEPENDENCIES,
        |inst| {
            if nDependencies.is_null() {
                return Err(err("nDependencies is NULL"));
            }
            let n = inst.dependencies(valueReference)?.len();
            // SAFETY: non-null pointer to the master's variable (FMI contract).
            unsafe { put(nDependencies, n) };
            Ok(Status::Ok)
        },
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetVariableDependencies(
    instance: fmi3Instance,
    dependent: fmi3ValueReference,
    elementIndicesOfDependent: *mut usize,
    independents: *mut fmi3ValueReference,
    elementIndicesOfIndependents: *mut usize,
    dependencyKinds: *mut fmi3DependencyKind,
    nDependencies: usize,
) -> fmi3Status {
    status(guard::<Fmi3>(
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
                    slice(elementIndicesOfDependent, n, "elementIndicesOfDependent[]")?,
                    slice(independents, n, "independents[]")?,
                    slice(
                        elementIndicesOfIndependents,
                        n,
                        "elementIndicesOfIndependents[]",
                    )?,
                    slice(dependencyKinds, n, "dependencyKinds[]")?,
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
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetFMUState(
    instance: fmi3Instance,
    FMUState: *mut fmi3FMUState,
) -> fmi3Status {
    status(super::get_fmu_state::<Fmi3>(
        instance,
        "fmi3GetFMUState",
        mask::FMU_STATE,
        FMUState,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3SetFMUState(instance: fmi3Instance, FMUState: fmi3FMUState) -> fmi3Status {
    status(super::set_fmu_state::<Fmi3>(
        instance,
        "fmi3SetFMUState",
        mask::FMU_STATE,
        FMUState,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3FreeFMUState(
    instance: fmi3Instance,
    FMUState: *mut fmi3FMUState,
) -> fmi3Status {
    status(super::free_fmu_state::<Fmi3>(
        instance,
        "fmi3FreeFMUState",
        mask::FMU_STATE,
        FMUState,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3SerializedFMUStateSize(
    instance: fmi3Instance,
    FMUState: fmi3FMUState,
    size: *mut usize,
) -> fmi3Status {
    status(super::serialized_fmu_state_size::<Fmi3>(
        instance,
        "fmi3SerializedFMUStateSize",
        mask::FMU_STATE,
        FMUState,
        size,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3SerializeFMUState(
    instance: fmi3Instance,
    FMUState: fmi3FMUState,
    serializedState: *mut fmi3Byte,
    size: usize,
) -> fmi3Status {
    status(super::serialize_fmu_state::<Fmi3>(
        instance,
        "fmi3SerializeFMUState",
        mask::FMU_STATE,
        FMUState,
        (serializedState, size),
    ))
}

#[no_mangle]
pub extern "C" fn fmi3DeserializeFMUState(
    instance: fmi3Instance,
    serializedState: *const fmi3Byte,
    size: usize,
    FMUState: *mut fmi3FMUState,
) -> fmi3Status {
    status(super::deserialize_fmu_state::<Fmi3>(
        instance,
        "fmi3DeserializeFMUState",
        mask::FMU_STATE,
        (serializedState, size),
        FMUState,
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetDirectionalDerivative(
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
    status(guard::<Fmi3>(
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
                    slice(sensitivity, nSensitivity, "sensitivity[]")?,
                )
            };
            inst.directional_derivative(u, k, s, out)
        },
    ))
}

#[no_mangle]
pub extern "C" fn fmi3GetOutputDerivatives(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    orders: *const fmi3Int32,
    values: *mut fmi3Float64,
    nValues: usize,
) -> fmi3Status {
    status(guard::<Fmi3>(
        instance,
        "fmi3GetOutputDerivatives",
        mask::OUTPUT_DERIVATIVES,
        |inst| {
            check_count(nValueReferences, nValues)?;
            // SAFETY: FMI contract: the arrays hold nValueReferences / nValues elements.
            let (vrs, ord, _) = unsafe {
                (
                    slice(valueReferences, nValueReferences, "valueReferences[]")?,
                    slice(orders, nValueReferences, "orders[]")?,
                    slice(values, nValues, "values[]")?,
                )
            };
            inst.get_output_derivatives(vrs, ord)
        },
    ))
}

#[no_mangle]
pub extern "C" fn fmi3DoStep(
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
    let outs_given = !(eventHandlingNeeded.is_null()
        || terminateSimulation.is_null()
        || earlyReturn.is_null()
        || lastSuccessfulTime.is_null());
    let mut report = Default::default();
    let s = guard::<Fmi3>(instance, "fmi3DoStep", mask::DO_STEP, |inst| {
        if !outs_given {
            return Err(err(
                "an out-argument (eventHandlingNeeded, terminateSimulation, earlyReturn or \
                 lastSuccessfulTime) is NULL; FMI 3.0 requires all four",
            ));
        }
        let r = inst.do_step(currentCommunicationPoint, communicationStepSize);
        report = inst.step_report();
        r
    });
    if s != Status::Fatal && outs_given {
        // SAFETY: four non-null pointers to the master's variables (FMI contract). Written even
        // for a refused step, so a master never reads uninitialized out-arguments.
        unsafe {
            put(eventHandlingNeeded, false);
            put(terminateSimulation, report.terminate_simulation);
            put(earlyReturn, false);
            put(lastSuccessfulTime, report.last_successful_time);
        }
    }
    status(s)
}
