//! The FMI 3.0 getters and setters of the types no variable of these FMUs has (Float32, the
//! 8/16/64-bit and unsigned integers, Binary, Clock). The model descriptions declare none, so a
//! master that follows them passes no value references; any it does pass is refused with
//! `fmi3Error` and a log line that names the variable's real type, and the instance stays usable.
#![allow(non_snake_case)]

use super::fmi3::status;
use super::guard;
use crate::fmi::fmi3::{mask, Fmi3};
use fmi_sys::fmi3::*;

/// The getters and setters of the types no variable of these models has: the value references
/// are checked (an empty list is fine, any reference is an error with a log line).
fn other_type(
    c: fmi3Instance,
    function: &str,
    allowed: u8,
    ty: &str,
    (vrs, n): (*const fmi3ValueReference, usize),
) -> fmi3Status {
    status(guard::<Fmi3>(c, function, allowed, |inst| {
        // SAFETY: FMI contract: `vrs` holds n elements.
        let vrs = unsafe { super::slice(vrs, n, "valueReferences[]") }?;
        inst.no_such_type(vrs, ty)
    }))
}

fn get_other(c: fmi3Instance, f: &str, ty: &str, vrs: *const u32, n: usize) -> fmi3Status {
    other_type(c, f, mask::GET, ty, (vrs, n))
}

fn set_other(c: fmi3Instance, f: &str, ty: &str, vrs: *const u32, n: usize) -> fmi3Status {
    other_type(c, f, mask::SET, ty, (vrs, n))
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetFloat32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Float32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetFloat32",
        "Float32",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetInt8",
        "Int8",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetUInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetUInt8",
        "UInt8",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetInt16",
        "Int16",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetUInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetUInt16",
        "UInt16",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetUInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetUInt32",
        "UInt32",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Int64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetInt64",
        "Int64",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetUInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3UInt64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    get_other(
        instance,
        "fmi3GetUInt64",
        "UInt64",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetBinary(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    valueSizes: *mut usize,
    values: *mut fmi3Binary,
    nValues: usize,
) -> fmi3Status {
    let _ = (valueSizes, values, nValues);
    get_other(
        instance,
        "fmi3GetBinary",
        "Binary",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3GetClock(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *mut fmi3Clock,
) -> fmi3Status {
    let _ = values;
    get_other(
        instance,
        "fmi3GetClock",
        "Clock",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetFloat32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Float32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetFloat32",
        "Float32",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetInt8",
        "Int8",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetUInt8(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt8,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetUInt8",
        "UInt8",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetInt16",
        "Int16",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetUInt16(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt16,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetUInt16",
        "UInt16",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetUInt32(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt32,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetUInt32",
        "UInt32",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Int64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetInt64",
        "Int64",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetUInt64(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3UInt64,
    nValues: usize,
) -> fmi3Status {
    let _ = (values, nValues);
    set_other(
        instance,
        "fmi3SetUInt64",
        "UInt64",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetBinary(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    valueSizes: *const usize,
    values: *const fmi3Binary,
    nValues: usize,
) -> fmi3Status {
    let _ = (valueSizes, values, nValues);
    set_other(
        instance,
        "fmi3SetBinary",
        "Binary",
        valueReferences,
        nValueReferences,
    )
}

/// A type that no variable of these models has: every value reference is refused.
#[no_mangle]
pub extern "C" fn fmi3SetClock(
    instance: fmi3Instance,
    valueReferences: *const fmi3ValueReference,
    nValueReferences: usize,
    values: *const fmi3Clock,
) -> fmi3Status {
    let _ = values;
    set_other(
        instance,
        "fmi3SetClock",
        "Clock",
        valueReferences,
        nValueReferences,
    )
}
