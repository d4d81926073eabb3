//! The FMI 3.0 functions of what these FMUs do not provide: Model Exchange and Scheduled
//! Execution, Event and Configuration Mode, clocks, adjoint derivatives (the getters and setters
//! of the types no variable has are in `fmi3_types`). The model descriptions declare only `<CoSimulation>`
//! without those capabilities, so a master that follows them never calls these; one that does
//! gets `fmi3Error` (or NULL from an instantiation) with a log line that says why, and the
//! instance stays usable.
#![allow(non_snake_case)]
#![allow(clippy::too_many_arguments)] // the signatures are the standard's
#![allow(unused_variables)] // each function refuses, reading nothing but the instance

use super::fmi3::status;
use super::guard;
use super::log::Fmi3Sink;
use crate::fmi::fmi3::{mask, Fmi3};
use crate::fmi::log::Log;
use crate::fmi::model::{err, Status};
use fmi_sys::fmi3::*;
use std::panic::{catch_unwind, AssertUnwindSafe};

/// A function of a capability these FMUs do not declare: `fmi3Error` and a log line saying why.
fn unsupported(c: fmi3Instance, function: &str, why: &str) -> fmi3Status {
    status(guard::<Fmi3>(c, function, mask::UNSUPPORTED, |inst| {
        Err(err(format!(
            "{} does not support this: {why}",
            inst.desc.model_name
        )))
    }))
}

/// A refused instantiation: NULL, and a log line through the master's callback (there is no
/// instance yet).
fn refuse(
    log: fmi3LogMessageCallback,
    env: fmi3InstanceEnvironment,
    function: &str,
    msg: &str,
) -> fmi3Instance {
    let _ = catch_unwind(AssertUnwindSafe(|| {
        Log::new(Fmi3Sink::boxed(log, env), true, None)
            .status(Status::Error, &format!("{function}: {msg}"))
    }));
    std::ptr::null_mut()
}

const NO_MODEL_EXCHANGE: &str =
    "it is a Co-Simulation FMU only (no <ModelExchange> in its modelDescription.xml)";
const NO_EVENTS: &str = "it has no events and no clocks (hasEventMode is false, no Clock \
                         variables), so Event Mode is never entered";
const NO_CLOCKS: &str = "it has no Clock variables";

#[no_mangle]
pub extern "C" fn fmi3InstantiateModelExchange(
    instanceName: fmi3String,
    instantiationToken: fmi3String,
    resourcePath: fmi3String,
    visible: fmi3Boolean,
    loggingOn: fmi3Boolean,
    instanceEnvironment: fmi3InstanceEnvironment,
    logMessage: fmi3LogMessageCallback,
) -> fmi3Instance {
    refuse(
        logMessage,
        instanceEnvironment,
        "fmi3InstantiateModelExchange",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub extern "C" fn fmi3InstantiateScheduledExecution(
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
    refuse(
        logMessage,
        instanceEnvironment,
        "fmi3InstantiateScheduledExecution",
        "it is a Co-Simulation FMU only (no <ScheduledExecution> in its modelDescription.xml)",
    )
}

#[no_mangle]
pub extern "C" fn fmi3EnterEventMode(instance: fmi3Instance) -> fmi3Status {
    unsupported(instance, "fmi3EnterEventMode", NO_EVENTS)
}

#[no_mangle]
pub extern "C" fn fmi3GetAdjointDerivative(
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
pub extern "C" fn fmi3GetIntervalDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    intervals: *mut fmi3Float64,
    qualifiers: *mut fmi3IntervalQualifier,
) -> fmi3Status {
    unsupported(instance, "fmi3GetIntervalDecimal", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3GetIntervalFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *mut fmi3UInt64,
    resolutions: *mut fmi3UInt64,
    qualifiers: *mut fmi3IntervalQualifier,
) -> fmi3Status {
    unsupported(instance, "fmi3GetIntervalFraction", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3GetShiftDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    shifts: *mut fmi3Float64,
) -> fmi3Status {
    unsupported(instance, "fmi3GetShiftDecimal", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3GetShiftFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *mut fmi3UInt64,
    resolutions: *mut fmi3UInt64,
) -> fmi3Status {
    unsupported(instance, "fmi3GetShiftFraction", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3SetIntervalDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    intervals: *const fmi3Float64,
) -> fmi3Status {
    unsupported(instance, "fmi3SetIntervalDecimal", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3SetIntervalFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *const fmi3UInt64,
    resolutions: *const fmi3UInt64,
) -> fmi3Status {
    unsupported(instance, "fmi3SetIntervalFraction", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3SetShiftDecimal(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    shifts: *const fmi3Float64,
) -> fmi3Status {
    unsupported(instance, "fmi3SetShiftDecimal", NO_CLOCKS)
}

#[no_mangle]
pub extern "C" fn fmi3SetShiftFraction(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    counters: *const fmi3UInt64,
    resolutions: *const fmi3UInt64,
) -> fmi3Status {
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
pub extern "C" fn fmi3UpdateDiscreteStates(
    instance: fmi3Instance,
    discreteStatesNeedUpdate: *mut fmi3Boolean,
    terminateSimulation: *mut fmi3Boolean,
    nominalsOfContinuousStatesChanged: *mut fmi3Boolean,
    valuesOfContinuousStatesChanged: *mut fmi3Boolean,
    nextEventTimeDefined: *mut fmi3Boolean,
    nextEventTime: *mut fmi3Float64,
) -> fmi3Status {
    unsupported(instance, "fmi3UpdateDiscreteStates", NO_EVENTS)
}

#[no_mangle]
pub extern "C" fn fmi3EnterContinuousTimeMode(instance: fmi3Instance) -> fmi3Status {
    unsupported(instance, "fmi3EnterContinuousTimeMode", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub extern "C" fn fmi3CompletedIntegratorStep(
    instance: fmi3Instance,
    noSetFMUStatePriorToCurrentPoint: fmi3Boolean,
    enterEventMode: *mut fmi3Boolean,
    terminateSimulation: *mut fmi3Boolean,
) -> fmi3Status {
    unsupported(instance, "fmi3CompletedIntegratorStep", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub extern "C" fn fmi3SetTime(instance: fmi3Instance, time: fmi3Float64) -> fmi3Status {
    unsupported(instance, "fmi3SetTime", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub extern "C" fn fmi3SetContinuousStates(
    instance: fmi3Instance,
    continuousStates: *const fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    unsupported(instance, "fmi3SetContinuousStates", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub extern "C" fn fmi3GetContinuousStateDerivatives(
    instance: fmi3Instance,
    derivatives: *mut fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    unsupported(
        instance,
        "fmi3GetContinuousStateDerivatives",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub extern "C" fn fmi3GetEventIndicators(
    instance: fmi3Instance,
    eventIndicators: *mut fmi3Float64,
    nEventIndicators: usize,
) -> fmi3Status {
    unsupported(instance, "fmi3GetEventIndicators", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub extern "C" fn fmi3GetContinuousStates(
    instance: fmi3Instance,
    continuousStates: *mut fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    unsupported(instance, "fmi3GetContinuousStates", NO_MODEL_EXCHANGE)
}

#[no_mangle]
pub extern "C" fn fmi3GetNominalsOfContinuousStates(
    instance: fmi3Instance,
    nominals: *mut fmi3Float64,
    nContinuousStates: usize,
) -> fmi3Status {
    unsupported(
        instance,
        "fmi3GetNominalsOfContinuousStates",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub extern "C" fn fmi3GetNumberOfEventIndicators(
    instance: fmi3Instance,
    nEventIndicators: *mut usize,
) -> fmi3Status {
    unsupported(
        instance,
        "fmi3GetNumberOfEventIndicators",
        NO_MODEL_EXCHANGE,
    )
}

#[no_mangle]
pub extern "C" fn fmi3GetNumberOfContinuousStates(
    instance: fmi3Instance,
    nContinuousStates: *mut usize,
) -> fmi3Status {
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
pub extern "C" fn fmi3ActivateModelPartition(
    instance: fmi3Instance,
    clockReference: fmi3ValueReference,
    activationTime: fmi3Float64,
) -> fmi3Status {
    unsupported(
        instance,
        "fmi3ActivateModelPartition",
        "it is a Co-Simulation FMU only (no Scheduled Execution)",
    )
}
