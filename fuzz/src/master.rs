//! A master for each FMI version over the project's C ABI, called in-process (the fuzzed library
//! is the instrumented crate itself): the calls a fuzz target makes, each with arrays exactly as
//! long as the counts it passes, as the standard requires of every master.

use flexjoint::abi::{fmi2 as f2, fmi3 as f3};
use flexjoint::fmi::table::{ModelDescription, Type};
use flexjoint::fmus;
use fmi_sys::fmi2::*;
use fmi_sys::fmi3::*;
use std::ffi::{c_char, c_void, CStr, CString};
use std::ptr::{null, null_mut};

pub const OK: u32 = 0;
pub const WARNING: u32 = 1;
pub const ERROR: u32 = 3;
pub const FATAL: u32 = 4;

/// The FMUs a fuzzer may drive: all but FlexibleJointArmHIL, whose initialization waits for a
/// driver on the network (up to its `timeout`), which belongs to the driver targets.
pub fn models() -> Vec<&'static ModelDescription> {
    fmus::MODELS
        .iter()
        .map(|m| (m.description)())
        .filter(|d| d.model_identifier != "FlexibleJointArmHIL")
        .collect()
}

/// One instance's calls, either version.
pub trait Master: Sized {
    fn instantiate(d: &ModelDescription, token_ok: bool, logging: bool) -> Option<Self>;
    fn enter_init(&mut self, start: f64, stop: Option<f64>) -> u32;
    fn exit_init(&mut self) -> u32;
    fn step(&mut self, t: f64, h: f64) -> u32;
    fn terminate(&mut self) -> u32;
    fn reset(&mut self) -> u32;
    fn set_real(&mut self, vrs: &[u32], vals: &[f64], n_values: usize) -> u32;
    fn get_real(&mut self, vrs: &[u32], out: &mut [f64], n_values: usize) -> u32;
    fn set_int(&mut self, vrs: &[u32], vals: &[i32]) -> u32;
    fn get_int(&mut self, vrs: &[u32], out: &mut [i32]) -> u32;
    fn set_bool(&mut self, vrs: &[u32], vals: &[bool]) -> u32;
    fn get_bool(&mut self, vrs: &[u32], out: &mut [bool]) -> u32;
    fn set_string(&mut self, vrs: &[u32], vals: &[CString]) -> u32;
    fn get_string(&mut self, vrs: &[u32]) -> u32;
    fn debug_logging(&mut self, on: bool, categories: &[CString]) -> u32;
    fn get_state(&mut self, s: &mut *mut c_void) -> u32;
    fn set_state(&mut self, s: *mut c_void) -> u32;
    fn free_state(&mut self, s: &mut *mut c_void) -> u32;
    fn serialize(&mut self, s: *mut c_void) -> (u32, Vec<u8>);
    fn deserialize(&mut self, bytes: &[u8], s: &mut *mut c_void) -> u32;
    fn free(self);
}

/// Every Real variable's value reference of a model.
pub fn reals(d: &ModelDescription) -> Vec<u32> {
    d.variables
        .iter()
        .filter(|v| v.ty() == Type::Real)
        .map(|v| v.vr)
        .collect()
}

unsafe extern "C" fn fmi3_log(_: *mut c_void, _: fmi3Status, _: *const c_char, m: *const c_char) {
    // SAFETY: the FMU passes a NUL-terminated message valid for the call (FMI 3.0); reading it
    // makes the fuzzer's build check that it is.
    let _ = unsafe { CStr::from_ptr(m) }.to_bytes().len();
}

/// The FMI 2.0 callbacks, one set per thread (a thread-local needs no `Sync`, which a struct of
/// raw pointers is not); the fuzzer runs its inputs on one thread, so the set outlives every
/// instance that holds its address.
fn callbacks2() -> *const fmi2CallbackFunctions {
    thread_local! {
        static CB: fmi2CallbackFunctions = const {
            fmi2CallbackFunctions {
                logger: Some(fmi_sys::fmi2::logger::callback_logger_handler),
                allocateMemory: None,
                freeMemory: None,
                stepFinished: None,
                componentEnvironment: null_mut(),
            }
        };
    }
    CB.with(|cb| cb as *const fmi2CallbackFunctions)
}

pub struct Fmi2(fmi2Component);
pub struct Fmi3(fmi3Instance);

impl Master for Fmi2 {
    fn instantiate(d: &ModelDescription, token_ok: bool, logging: bool) -> Option<Self> {
        let name = CString::new("fuzz").unwrap();
        let guid = CString::new(if token_ok {
            d.guid.as_str()
        } else {
            "{not-its-guid}"
        })
        .unwrap();
        let c = f2::fmi2Instantiate(
            name.as_ptr(),
            fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            null(),
            callbacks2(),
            0,
            i32::from(logging),
        );
        (!c.is_null()).then_some(Fmi2(c))
    }
    fn enter_init(&mut self, start: f64, stop: Option<f64>) -> u32 {
        let s = f2::fmi2SetupExperiment(
            self.0,
            0,
            0.0,
            start,
            i32::from(stop.is_some()),
            stop.unwrap_or(0.0),
        );
        s.max(f2::fmi2EnterInitializationMode(self.0))
    }
    fn exit_init(&mut self) -> u32 {
        f2::fmi2ExitInitializationMode(self.0)
    }
    fn step(&mut self, t: f64, h: f64) -> u32 {
        f2::fmi2DoStep(self.0, t, h, 1)
    }
    fn terminate(&mut self) -> u32 {
        f2::fmi2Terminate(self.0)
    }
    fn reset(&mut self) -> u32 {
        f2::fmi2Reset(self.0)
    }
    fn set_real(&mut self, vrs: &[u32], vals: &[f64], _: usize) -> u32 {
        let n = vrs.len().min(vals.len());
        f2::fmi2SetReal(self.0, vrs.as_ptr(), n, vals.as_ptr())
    }
    fn get_real(&mut self, vrs: &[u32], out: &mut [f64], _: usize) -> u32 {
        let n = vrs.len().min(out.len());
        f2::fmi2GetReal(self.0, vrs.as_ptr(), n, out.as_mut_ptr())
    }
    fn set_int(&mut self, vrs: &[u32], vals: &[i32]) -> u32 {
        let n = vrs.len().min(vals.len());
        f2::fmi2SetInteger(self.0, vrs.as_ptr(), n, vals.as_ptr())
    }
    fn get_int(&mut self, vrs: &[u32], out: &mut [i32]) -> u32 {
        let n = vrs.len().min(out.len());
        f2::fmi2GetInteger(self.0, vrs.as_ptr(), n, out.as_mut_ptr())
    }
    fn set_bool(&mut self, vrs: &[u32], vals: &[bool]) -> u32 {
        let v: Vec<fmi2Boolean> = vals.iter().map(|b| i32::from(*b)).collect();
        let n = vrs.len().min(v.len());
        f2::fmi2SetBoolean(self.0, vrs.as_ptr(), n, v.as_ptr())
    }
    fn get_bool(&mut self, vrs: &[u32], out: &mut [bool]) -> u32 {
        let mut v = vec![0; out.len()];
        let n = vrs.len().min(v.len());
        let s = f2::fmi2GetBoolean(self.0, vrs.as_ptr(), n, v.as_mut_ptr());
        for (o, x) in out.iter_mut().zip(v) {
            *o = x != 0;
        }
        s
    }
    fn set_string(&mut self, vrs: &[u32], vals: &[CString]) -> u32 {
        let p: Vec<*const c_char> = vals.iter().map(|s| s.as_ptr()).collect();
        let n = vrs.len().min(p.len());
        f2::fmi2SetString(self.0, vrs.as_ptr(), n, p.as_ptr())
    }
    fn get_string(&mut self, vrs: &[u32]) -> u32 {
        let mut out = vec![null::<c_char>(); vrs.len()];
        let s = f2::fmi2GetString(self.0, vrs.as_ptr(), vrs.len(), out.as_mut_ptr());
        if s == OK {
            for p in out {
                assert!(!p.is_null(), "fmi2GetString returned OK with a null string");
                // SAFETY: OK promises NUL-terminated strings valid until the next call.
                let _ = unsafe { CStr::from_ptr(p) }.to_bytes().len();
            }
        }
        s
    }
    fn debug_logging(&mut self, on: bool, categories: &[CString]) -> u32 {
        let p: Vec<*const c_char> = categories.iter().map(|s| s.as_ptr()).collect();
        f2::fmi2SetDebugLogging(self.0, i32::from(on), p.len(), p.as_ptr())
    }
    fn get_state(&mut self, s: &mut *mut c_void) -> u32 {
        f2::fmi2GetFMUstate(self.0, s)
    }
    fn set_state(&mut self, s: *mut c_void) -> u32 {
        f2::fmi2SetFMUstate(self.0, s)
    }
    fn free_state(&mut self, s: &mut *mut c_void) -> u32 {
        f2::fmi2FreeFMUstate(self.0, s)
    }
    fn serialize(&mut self, s: *mut c_void) -> (u32, Vec<u8>) {
        let mut n = 0usize;
        let st = f2::fmi2SerializedFMUstateSize(self.0, s, &mut n);
        if st != OK || n > 1 << 24 {
            return (if st == OK { ERROR } else { st }, Vec::new());
        }
        let mut b = vec![0u8; n];
        let st = f2::fmi2SerializeFMUstate(self.0, s, b.as_mut_ptr().cast(), n);
        (st, b)
    }
    fn deserialize(&mut self, bytes: &[u8], s: &mut *mut c_void) -> u32 {
        f2::fmi2DeSerializeFMUstate(self.0, bytes.as_ptr().cast(), bytes.len(), s)
    }
    fn free(self) {
        f2::fmi2FreeInstance(self.0)
    }
}

impl Master for Fmi3 {
    fn instantiate(d: &ModelDescription, token_ok: bool, logging: bool) -> Option<Self> {
        let name = CString::new("fuzz").unwrap();
        let token = CString::new(if token_ok {
            d.guid.as_str()
        } else {
            "{not-its-token}"
        })
        .unwrap();
        let c = f3::fmi3InstantiateCoSimulation(
            name.as_ptr(),
            token.as_ptr(),
            null(),
            false,
            logging,
            false,
            false,
            null(),
            0,
            null_mut(),
            Some(fmi3_log),
            None,
        );
        (!c.is_null()).then_some(Fmi3(c))
    }
    fn enter_init(&mut self, start: f64, stop: Option<f64>) -> u32 {
        f3::fmi3EnterInitializationMode(
            self.0,
            false,
            0.0,
            start,
            stop.is_some(),
            stop.unwrap_or(0.0),
        )
    }
    fn exit_init(&mut self) -> u32 {
        f3::fmi3ExitInitializationMode(self.0)
    }
    fn step(&mut self, t: f64, h: f64) -> u32 {
        let (mut ev, mut term, mut early, mut last) = (false, false, false, 0.0);
        f3::fmi3DoStep(
            self.0, t, h, true, &mut ev, &mut term, &mut early, &mut last,
        )
    }
    fn terminate(&mut self) -> u32 {
        f3::fmi3Terminate(self.0)
    }
    fn reset(&mut self) -> u32 {
        f3::fmi3Reset(self.0)
    }
    fn set_real(&mut self, vrs: &[u32], vals: &[f64], n_values: usize) -> u32 {
        f3::fmi3SetFloat64(
            self.0,
            vrs.as_ptr(),
            vrs.len(),
            vals.as_ptr(),
            n_values.min(vals.len()),
        )
    }
    fn get_real(&mut self, vrs: &[u32], out: &mut [f64], n_values: usize) -> u32 {
        let n = n_values.min(out.len());
        f3::fmi3GetFloat64(self.0, vrs.as_ptr(), vrs.len(), out.as_mut_ptr(), n)
    }
    fn set_int(&mut self, vrs: &[u32], vals: &[i32]) -> u32 {
        f3::fmi3SetInt32(self.0, vrs.as_ptr(), vrs.len(), vals.as_ptr(), vals.len())
    }
    fn get_int(&mut self, vrs: &[u32], out: &mut [i32]) -> u32 {
        f3::fmi3GetInt32(self.0, vrs.as_ptr(), vrs.len(), out.as_mut_ptr(), out.len())
    }
    fn set_bool(&mut self, vrs: &[u32], vals: &[bool]) -> u32 {
        f3::fmi3SetBoolean(self.0, vrs.as_ptr(), vrs.len(), vals.as_ptr(), vals.len())
    }
    fn get_bool(&mut self, vrs: &[u32], out: &mut [bool]) -> u32 {
        f3::fmi3GetBoolean(self.0, vrs.as_ptr(), vrs.len(), out.as_mut_ptr(), out.len())
    }
    fn set_string(&mut self, vrs: &[u32], vals: &[CString]) -> u32 {
        let p: Vec<*const c_char> = vals.iter().map(|s| s.as_ptr()).collect();
        f3::fmi3SetString(self.0, vrs.as_ptr(), vrs.len(), p.as_ptr(), p.len())
    }
    fn get_string(&mut self, vrs: &[u32]) -> u32 {
        let mut out = vec![null::<c_char>(); vrs.len()];
        let s = f3::fmi3GetString(self.0, vrs.as_ptr(), vrs.len(), out.as_mut_ptr(), out.len());
        if s == OK {
            for p in out {
                assert!(!p.is_null(), "fmi3GetString returned OK with a null string");
                // SAFETY: OK promises NUL-terminated strings valid until the next call.
                let _ = unsafe { CStr::from_ptr(p) }.to_bytes().len();
            }
        }
        s
    }
    fn debug_logging(&mut self, on: bool, categories: &[CString]) -> u32 {
        let p: Vec<*const c_char> = categories.iter().map(|s| s.as_ptr()).collect();
        f3::fmi3SetDebugLogging(self.0, on, p.len(), p.as_ptr())
    }
    fn get_state(&mut self, s: &mut *mut c_void) -> u32 {
        f3::fmi3GetFMUState(self.0, s)
    }
    fn set_state(&mut self, s: *mut c_void) -> u32 {
        f3::fmi3SetFMUState(self.0, s)
    }
    fn free_state(&mut self, s: &mut *mut c_void) -> u32 {
        f3::fmi3FreeFMUState(self.0, s)
    }
    fn serialize(&mut self, s: *mut c_void) -> (u32, Vec<u8>) {
        let mut n = 0usize;
        let st = f3::fmi3SerializedFMUStateSize(self.0, s, &mut n);
        if st != OK || n > 1 << 24 {
            return (if st == OK { ERROR } else { st }, Vec::new());
        }
        let mut b = vec![0u8; n];
        let st = f3::fmi3SerializeFMUState(self.0, s, b.as_mut_ptr(), n);
        (st, b)
    }
    fn deserialize(&mut self, bytes: &[u8], s: &mut *mut c_void) -> u32 {
        f3::fmi3DeserializeFMUState(self.0, bytes.as_ptr(), bytes.len(), s)
    }
    fn free(self) {
        f3::fmi3FreeInstance(self.0)
    }
}
