//! One control cycle of the ImpedanceController FMU through its C ABI, as a master runs it:
//! fmi2SetReal of the 12 inputs, fmi2GetReal of u, fmi2DoStep. Goal (issue 3): at most 3 µs.
//! The same cycle through FMI 3.0 (fmi3SetFloat64, fmi3GetFloat64, fmi3DoStep) beside it.
//!
//! Loads this build's `libflexjoint.so` (`flexjoint::fmi::package::built_library`).

use criterion::{criterion_group, criterion_main, Criterion};
use flexjoint::control::Inputs;
use flexjoint::fmus::controller as ctl;
use fmi_sys::fmi2::*;
use libloading::Library;
use std::ffi::CString;
use std::hint::black_box;
use std::time::{Duration, Instant};

type SetReal = unsafe extern "C" fn(
    fmi2Component,
    *const fmi2ValueReference,
    usize,
    *const fmi2Real,
) -> fmi2Status;
type GetReal = unsafe extern "C" fn(
    fmi2Component,
    *const fmi2ValueReference,
    usize,
    *mut fmi2Real,
) -> fmi2Status;
type DoStep = unsafe extern "C" fn(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) -> fmi2Status;
type Simple = unsafe extern "C" fn(fmi2Component) -> fmi2Status;
type StateFn = unsafe extern "C" fn(fmi2Component, *mut fmi2FMUstate) -> fmi2Status;
type SetState = unsafe extern "C" fn(fmi2Component, fmi2FMUstate) -> fmi2Status;

fn library() -> Library {
    let lib = flexjoint::fmi::package::built_library().unwrap_or_else(|e| panic!("{e}"));
    // SAFETY: our own library; its initialisers have no side effects.
    unsafe { Library::new(&lib) }.unwrap_or_else(|e| panic!("{}: {e}", lib.display()))
}

fn cycle(c: &mut Criterion) {
    let lib = library();
    // SAFETY (every call below): the symbols are the library's FMI 2.0 functions with these
    // signatures (checked against fmi2Functions.h in tests/fmi2.rs), called on a live instance
    // with arrays of the stated lengths.
    unsafe {
        let instantiate: fmi2InstantiateTYPE = *lib.get(b"fmi2Instantiate\0").unwrap();
        let setup: fmi2SetupExperimentTYPE = *lib.get(b"fmi2SetupExperiment\0").unwrap();
        let enter: Simple = *lib.get(b"fmi2EnterInitializationMode\0").unwrap();
        let exit: Simple = *lib.get(b"fmi2ExitInitializationMode\0").unwrap();
        let set_real: SetReal = *lib.get(b"fmi2SetReal\0").unwrap();
        let get_real: GetReal = *lib.get(b"fmi2GetReal\0").unwrap();
        let do_step: DoStep = *lib.get(b"fmi2DoStep\0").unwrap();
        let get_state: StateFn = *lib.get(b"fmi2GetFMUstate\0").unwrap();
        let set_state: SetState = *lib.get(b"fmi2SetFMUstate\0").unwrap();
        let free_state: StateFn = *lib.get(b"fmi2FreeFMUstate\0").unwrap();
        let free: unsafe extern "C" fn(fmi2Component) = *lib.get(b"fmi2FreeInstance\0").unwrap();

        let callbacks = fmi2CallbackFunctions {
            logger: None,
            allocateMemory: None,
            freeMemory: None,
            stepFinished: None,
            componentEnvironment: std::ptr::null_mut(),
        };
        let name = CString::new("bench").unwrap();
        let guid = CString::new(ctl::description().guid.as_str()).unwrap();
        let inst = instantiate.unwrap()(
            name.as_ptr(),
            fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            std::ptr::null(),
            &callbacks,
            0,
            0,
        );
        assert!(!inst.is_null());
        assert_eq!(setup.unwrap()(inst, 0, 0.0, 0.0, 0, 0.0), fmi2Status_fmi2OK);
        assert_eq!(enter(inst), fmi2Status_fmi2OK);
        assert_eq!(exit(inst), fmi2Status_fmi2OK);
        let mut start: fmi2FMUstate = std::ptr::null_mut();
        assert_eq!(get_state(inst, &mut start), fmi2Status_fmi2OK);

        let in_vrs: Vec<fmi2ValueReference> = ctl::INPUTS.collect();
        let u_vrs = [ctl::U, ctl::U + 1];
        let base = Inputs::default().to_array();
        let h = 1e-3;
        // The path runs for 5 s; go back to t = 0 before it ends, so every cycle evaluates the
        // moving cosine line (the restore is one call in 4000).
        let period = 4000;
        c.bench_function(
            "fmi2 cycle: SetReal(12 inputs) + GetReal(u) + DoStep",
            |b| {
                b.iter_custom(|iters| {
                    let mut elapsed = Duration::ZERO;
                    let mut done = 0;
                    while done < iters {
                        assert_eq!(set_state(inst, start), fmi2Status_fmi2OK);
                        let n = period.min(iters - done);
                        let t0 = Instant::now();
                        for k in 0..n {
                            let t = k as f64 * h;
                            let mut x = base;
                            // Inputs that move, as measurements do.
                            x[2] = 0.01 * (k % 17) as f64;
                            x[6] = 0.02 * (k % 13) as f64;
                            let mut u = [0.0; 2];
                            black_box(set_real(inst, in_vrs.as_ptr(), 12, x.as_ptr()));
                            black_box(get_real(inst, u_vrs.as_ptr(), 2, u.as_mut_ptr()));
                            black_box(do_step(inst, t, h, 1));
                            black_box(u);
                        }
                        elapsed += t0.elapsed();
                        done += n;
                    }
                    elapsed
                })
            },
        );
        assert_eq!(free_state(inst, &mut start), fmi2Status_fmi2OK);
        free(inst);
    }
}

/// The FMI 3.0 cycle, on the same library and model, over the same moving inputs.
fn cycle3(c: &mut Criterion) {
    use fmi_sys::fmi3 as f3;
    type SetF64 = unsafe extern "C" fn(
        f3::fmi3Instance,
        *const f3::fmi3ValueReference,
        usize,
        *const f3::fmi3Float64,
        usize,
    ) -> f3::fmi3Status;
    type GetF64 = unsafe extern "C" fn(
        f3::fmi3Instance,
        *const f3::fmi3ValueReference,
        usize,
        *mut f3::fmi3Float64,
        usize,
    ) -> f3::fmi3Status;
    let lib = library();
    // SAFETY (every call below): the symbols are the library's FMI 3.0 functions with these
    // signatures (checked against fmi3Functions.h in tests/fmi3.rs), called on a live instance
    // with arrays of the stated lengths and valid out-pointers.
    unsafe {
        let instantiate: f3::fmi3InstantiateCoSimulationTYPE =
            *lib.get(b"fmi3InstantiateCoSimulation\0").unwrap();
        let enter: f3::fmi3EnterInitializationModeTYPE =
            *lib.get(b"fmi3EnterInitializationMode\0").unwrap();
        let exit: f3::fmi3ExitInitializationModeTYPE =
            *lib.get(b"fmi3ExitInitializationMode\0").unwrap();
        let set: SetF64 = *lib.get(b"fmi3SetFloat64\0").unwrap();
        let get: GetF64 = *lib.get(b"fmi3GetFloat64\0").unwrap();
        let do_step: f3::fmi3DoStepTYPE = *lib.get(b"fmi3DoStep\0").unwrap();
        let free: f3::fmi3FreeInstanceTYPE = *lib.get(b"fmi3FreeInstance\0").unwrap();
        let name = CString::new("bench3").unwrap();
        let token = CString::new(ctl::description().guid.as_str()).unwrap();
        let inst = instantiate.unwrap()(
            name.as_ptr(),
            token.as_ptr(),
            std::ptr::null(),
            false,
            false,
            false,
            false,
            std::ptr::null(),
            0,
            std::ptr::null_mut(),
            None,
            None,
        );
        assert!(!inst.is_null());
        assert_eq!(enter.unwrap()(inst, false, 0.0, 0.0, false, 0.0), 0);
        assert_eq!(exit.unwrap()(inst), 0);
        let in_vrs: Vec<f3::fmi3ValueReference> = ctl::INPUTS.collect();
        let u_vrs = [ctl::U, ctl::U + 1];
        let base = Inputs::default().to_array();
        let h = 1e-3;
        let mut k: u64 = 0;
        c.bench_function(
            "fmi3 cycle: SetFloat64(12 inputs) + GetFloat64(u) + DoStep",
            |b| {
                b.iter(|| {
                    // Time runs on: the path is held after 5 s, so the cost is that of a
                    // running controller either way.
                    let t = k as f64 * h;
                    let mut x = base;
                    x[2] = 0.01 * (k % 17) as f64;
                    x[6] = 0.02 * (k % 13) as f64;
                    let mut u = [0.0; 2];
                    let (mut event, mut terminate, mut early, mut last) =
                        (false, false, false, 0.0);
                    black_box(set(inst, in_vrs.as_ptr(), 12, x.as_ptr(), 12));
                    black_box(get(inst, u_vrs.as_ptr(), 2, u.as_mut_ptr(), 2));
                    black_box(do_step.unwrap()(
                        inst,
                        t,
                        h,
                        true,
                        &mut event,
                        &mut terminate,
                        &mut early,
                        &mut last,
                    ));
                    k += 1;
                    black_box(u)
                })
            },
        );
        free.unwrap()(inst);
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().measurement_time(Duration::from_secs(5));
    targets = cycle, cycle3
}
criterion_main!(benches);
