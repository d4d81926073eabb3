//! The call guard's promises for a panic inside a call, which no input of a master should cause
//! (so the shipped library has no way to provoke one; these tests panic inside [`guard`]
//! directly): the call returns Fatal with a log line that says what happened and what to do,
//! the instance refuses everything but being freed, and the process goes on.

use super::{fmi2 as f2, fmi3 as f3, guard};
use crate::fmi::fmi2::Fmi2;
use crate::fmi::fmi3::Fmi3;
use crate::fmi::model::Status;
use crate::fmus::controller;
use fmi_sys::fmi2::{fmi2CallbackFunctions, fmi2Type_fmi2CoSimulation};
use std::ffi::{c_char, c_void, CStr, CString};
use std::sync::Mutex;

/// FMI 3.0 log lines: (status, message).
static LINES3: Mutex<Vec<(u32, String)>> = Mutex::new(Vec::new());

extern "C" fn log3(_: *mut c_void, status: u32, _: *const c_char, message: *const c_char) {
    // SAFETY: the library passes a NUL-terminated message alive for the call.
    let m = unsafe { CStr::from_ptr(message) }
        .to_string_lossy()
        .into_owned();
    LINES3.lock().unwrap().push((status, m));
}

/// FMI 2.0 log lines arrive through fmi-sys's C logger at the `log` facade: (level, message).
static LINES2: Mutex<Vec<(log::Level, String)>> = Mutex::new(Vec::new());

struct Capture;
impl log::Log for Capture {
    fn enabled(&self, _: &log::Metadata) -> bool {
        true
    }
    fn log(&self, r: &log::Record) {
        LINES2
            .lock()
            .unwrap()
            .push((r.level(), r.args().to_string()));
    }
    fn flush(&self) {}
}

fn token() -> CString {
    CString::new(controller::description().guid.as_str()).unwrap()
}

fn instance3(name: &str) -> *mut c_void {
    let name = CString::new(name).unwrap();
    let inst = f3::fmi3InstantiateCoSimulation(
        name.as_ptr(),
        token().as_ptr(),
        std::ptr::null(),
        false,
        false,
        false,
        false,
        std::ptr::null(),
        0,
        std::ptr::null_mut(),
        Some(log3),
        None,
    );
    assert!(!inst.is_null());
    assert_eq!(
        f3::fmi3EnterInitializationMode(inst, false, 0.0, 0.0, false, 0.0),
        f3::status(Status::Ok)
    );
    assert_eq!(f3::fmi3ExitInitializationMode(inst), f3::status(Status::Ok));
    inst
}

fn u3(inst: *mut c_void) -> (u32, [f64; 2]) {
    let vrs = [controller::U, controller::U + 1];
    let mut u = [f64::NAN; 2];
    let s = f3::fmi3GetFloat64(inst, vrs.as_ptr(), 2, u.as_mut_ptr(), 2);
    (s, u)
}

fn step3(inst: *mut c_void) -> u32 {
    let (mut eh, mut term, mut early, mut last) = (false, false, false, 0.0);
    f3::fmi3DoStep(
        inst, 0.0, 0.001, false, &mut eh, &mut term, &mut early, &mut last,
    )
}

fn instance2(name: &str) -> *mut c_void {
    let functions = fmi2CallbackFunctions {
        logger: Some(fmi_sys::fmi2::logger::callback_logger_handler),
        allocateMemory: None,
        freeMemory: None,
        stepFinished: None,
        componentEnvironment: std::ptr::null_mut(),
    };
    let name = CString::new(name).unwrap();
    let inst = f2::fmi2Instantiate(
        name.as_ptr(),
        fmi2Type_fmi2CoSimulation,
        token().as_ptr(),
        std::ptr::null(),
        &functions,
        0,
        0,
    );
    assert!(!inst.is_null());
    assert_eq!(f2::fmi2SetupExperiment(inst, 0, 0.0, 0.0, 0, 0.0), 0);
    assert_eq!(f2::fmi2EnterInitializationMode(inst), 0);
    assert_eq!(f2::fmi2ExitInitializationMode(inst), 0);
    inst
}

fn u2(inst: *mut c_void) -> (u32, [f64; 2]) {
    let vrs = [controller::U, controller::U + 1];
    let mut u = [f64::NAN; 2];
    let s = f2::fmi2GetReal(inst, vrs.as_ptr(), 2, u.as_mut_ptr());
    (s, u)
}

/// One version's exports, as the panic tests call them.
struct Exports {
    make: fn(&str) -> *mut c_void,
    /// Reads the two torques.
    u: fn(*mut c_void) -> (u32, [f64; 2]),
    step: fn(*mut c_void) -> u32,
    reset: extern "C" fn(*mut c_void) -> u32,
    free: extern "C" fn(*mut c_void),
    status: fn(Status) -> u32,
}

impl Exports {
    /// After a panic in `inst`: every call but freeing it is refused, and the process goes on
    /// (a new instance named `again` works).
    fn assert_contained(&self, inst: *mut c_void, again: &str) {
        let error = (self.status)(Status::Error);
        assert_eq!((self.step)(inst), error);
        assert_eq!((self.u)(inst).0, error);
        assert_eq!((self.reset)(inst), error);
        (self.free)(inst);
        let again = (self.make)(again);
        let (s, u) = (self.u)(again);
        assert_eq!(s, (self.status)(Status::Ok));
        assert!(u.iter().all(|x| x.is_finite()));
        (self.free)(again);
    }
}

#[test]
fn a_panic_in_an_fmi3_call_is_fatal_logged_and_contained() {
    let inst = instance3("panics3");
    let s = guard::<Fmi3>(inst, "fmi3Test", !0, |_| panic!("deliberate"));
    assert_eq!(s, Status::Fatal);
    let lines = LINES3.lock().unwrap().clone();
    assert!(
        lines.iter().any(|(st, m)| *st == f3::status(Status::Fatal)
            && m.contains("fmi3Test: internal error (caught panic: deliberate)")
            && m.contains("free it")),
        "{lines:?}"
    );
    let fmi3 = Exports {
        make: instance3,
        u: u3,
        step: step3,
        reset: f3::fmi3Reset,
        free: f3::fmi3FreeInstance,
        status: f3::status,
    };
    fmi3.assert_contained(inst, "after-panic3");
}

#[test]
fn a_panic_in_an_fmi2_call_is_fatal_logged_and_contained() {
    static CAPTURE: Capture = Capture;
    let _ = log::set_logger(&CAPTURE);
    log::set_max_level(log::LevelFilter::Trace);
    let inst = instance2("panics2");
    let s = guard::<Fmi2>(inst, "fmi2Test", !0, |_| panic!("deliberate"));
    assert_eq!(s, Status::Fatal);
    let lines = LINES2.lock().unwrap().clone();
    assert!(
        lines.iter().any(|(l, m)| *l == log::Level::Error
            && m.contains("fmi2Test: internal error (caught panic: deliberate)")),
        "{lines:?}"
    );
    let fmi2 = Exports {
        make: instance2,
        u: u2,
        step: |inst| f2::fmi2DoStep(inst, 0.0, 0.001, 1),
        reset: f2::fmi2Reset,
        free: f2::fmi2FreeInstance,
        status: f2::status,
    };
    fmi2.assert_contained(inst, "after-panic2");
}
