//! An FMI 2.0 logger callback that forwards an FMU's messages to the `log` facade, as the crates.io
//! fmi-sys does (the C side, logger.c, formats the printf-style message), except that a Discard
//! is a warning here: the crates.io crate logs it as a trace line, which a default filter drops.

use crate::fmi2 as binding;
use std::ffi::{c_char, c_int, c_void, CStr};

/// Called by logger.c with the formatted message (the name is the crates.io fmi-sys's, so that
/// the symbols of a binary that links this crate stay as they were).
#[no_mangle]
extern "C" fn callback_log(
    _env: *mut c_void,
    instance: *const c_char,
    status: c_int,
    _category: *const c_char,
    text: *const c_char,
) {
    let text_of = |p: *const c_char| {
        if p.is_null() {
            return "NULL".into();
        }
        // SAFETY: logger.c passes the FMU's NUL-terminated strings, or its own formatted buffer,
        // alive for this call.
        unsafe { CStr::from_ptr(p) }.to_string_lossy()
    };
    // Discard says why a step or a value was refused, which an importer shows like a warning
    // (the fmi crate's FMI 3.0 logger does the same); Pending is progress.
    let level = match status as binding::fmi2Status {
        binding::fmi2Status_fmi2OK | binding::fmi2Status_fmi2Pending => log::Level::Info,
        binding::fmi2Status_fmi2Warning | binding::fmi2Status_fmi2Discard => log::Level::Warn,
        _ => log::Level::Error,
    };
    let instance = text_of(instance);
    log::logger().log(
        &log::Record::builder()
            .args(format_args!("{}", text_of(text)))
            .level(level)
            .module_path(Some("logger"))
            .target(&instance)
            .build(),
    );
}

extern "C" {
    /// The `fmi2CallbackLogger` to give an FMU: formats the message (logger.c) and logs it.
    pub fn callback_logger_handler(
        componentEnvironment: binding::fmi2ComponentEnvironment,
        instanceName: binding::fmi2String,
        status: binding::fmi2Status,
        category: binding::fmi2String,
        message: binding::fmi2String,
        ...
    );
}
