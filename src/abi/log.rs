//! The masters' logger callbacks as [`Sink`]s: one unsafe call each. What reaches them (which
//! categories, when) is decided once, in `crate::fmi::log`.

use crate::fmi::instance::c_string;
use crate::fmi::log::Sink;
use crate::fmi::model::Status;
use fmi_sys::{fmi2, fmi3};
use std::ffi::{c_void, CString};

/// A log line's category and message as C strings (a NUL inside becomes U+FFFD).
fn c_line(category: &str, message: &str) -> (CString, CString) {
    (c_string(category), c_string(message))
}

/// FMI 2.0's `fmi2CallbackLogger`, with the instance name and the master's environment.
pub struct Fmi2Sink {
    callback: unsafe extern "C" fn(
        fmi2::fmi2ComponentEnvironment,
        fmi2::fmi2String,
        fmi2::fmi2Status,
        fmi2::fmi2String,
        fmi2::fmi2String,
        ...
    ),
    env: *mut c_void,
    name: CString,
}

// SAFETY: `env` is the master's opaque environment pointer, only passed back to the master's own
// callback; FMI 2.0 lets a master call an instance from any thread as long as calls to one
// instance do not overlap, and the instance (with its log) moves with those calls.
unsafe impl Send for Fmi2Sink {}

impl Fmi2Sink {
    /// The sink of the master's callback; None when it gave none.
    pub fn boxed(
        callback: fmi2::fmi2CallbackLogger,
        env: *mut c_void,
        instance_name: &str,
    ) -> Option<Box<dyn Sink>> {
        Some(Box::new(Fmi2Sink {
            callback: callback?,
            env,
            name: c_string(instance_name),
        }))
    }
}

impl Sink for Fmi2Sink {
    fn emit(&self, status: Status, category: &str, message: &str) {
        let (cat, msg) = c_line(category, message);
        // SAFETY: the master gave this callback for this instance at instantiation; every
        // pointer passed is a NUL-terminated string alive for the duration of the call, and the
        // message goes through "%s" so that a '%' in it is not read as a conversion.
        unsafe {
            (self.callback)(
                self.env,
                self.name.as_ptr(),
                super::fmi2::status(status),
                cat.as_ptr(),
                c"%s".as_ptr(),
                msg.as_ptr(),
            );
        }
    }
}

/// FMI 3.0's `fmi3LogMessageCallback`, with the master's instance environment.
pub struct Fmi3Sink {
    callback: unsafe extern "C" fn(
        fmi3::fmi3InstanceEnvironment,
        fmi3::fmi3Status,
        fmi3::fmi3String,
        fmi3::fmi3String,
    ),
    env: *mut c_void,
}

// SAFETY: as for Fmi2Sink: the environment only goes back to the master's own callback.
unsafe impl Send for Fmi3Sink {}

impl Fmi3Sink {
    /// The sink of the master's callback; None when it gave none.
    pub fn boxed(
        callback: fmi3::fmi3LogMessageCallback,
        env: *mut c_void,
    ) -> Option<Box<dyn Sink>> {
        Some(Box::new(Fmi3Sink {
            callback: callback?,
            env,
        }))
    }
}

impl Sink for Fmi3Sink {
    fn emit(&self, status: Status, category: &str, message: &str) {
        let (cat, msg) = c_line(category, message);
        // SAFETY: the master gave this callback and environment for this instance at
        // instantiation; both strings are NUL-terminated and alive for the call. FMI 3.0 passes
        // the message as plain text (no format string), so a '%' in it is harmless.
        unsafe {
            (self.callback)(
                self.env,
                super::fmi3::status(status),
                cat.as_ptr(),
                msg.as_ptr(),
            )
        }
    }
}
