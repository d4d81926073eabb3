//! The FMI 2.0 layer and the ImpedanceController FMU as a master sees them: through the C ABI of
//! the built shared library (`target/release/libflexjoint.so`, loaded with libloading), plus the
//! generated artefacts (model description, C header) checked against the checked-in copies.
//!
//! Regenerate the checked-in `modelDescription.xml` and `include/flexjoint_fmi2.h` after a
//! deliberate change: `FLEXJOINT_BLESS=1 cargo test --release --test fmi2`.

use flexjoint::control::{Controller, Inputs};
use flexjoint::fmi::table::{Causality, Vr};
use flexjoint::fmi::xml;
use flexjoint::fmus;
use flexjoint::fmus::controller as ctl;
use fmi_sys::fmi2::*;
mod common;

use common::{
    check_artefact, fmi2_functions, interface_doc, library_path, real_outputs, root, unique_name,
    Rng,
};
use libloading::Library;
use std::ffi::{c_char, c_int, c_void, CString};
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

const OK: fmi2Status = fmi2Status_fmi2OK;
const DISCARD: fmi2Status = fmi2Status_fmi2Discard;
const ERROR: fmi2Status = fmi2Status_fmi2Error;

// ---------------------------------------------------------------------------------------------
// Loading the library and capturing its log lines
// ---------------------------------------------------------------------------------------------

/// The library's FMI 2.0 functions. Loaded once per test process and never unloaded.
struct Api {
    _lib: Library,
    instantiate: unsafe extern "C" fn(
        fmi2String,
        fmi2Type,
        fmi2String,
        fmi2String,
        *const fmi2CallbackFunctions,
        fmi2Boolean,
        fmi2Boolean,
    ) -> fmi2Component,
    free: unsafe extern "C" fn(fmi2Component),
    set_debug_logging:
        unsafe extern "C" fn(fmi2Component, fmi2Boolean, usize, *const fmi2String) -> fmi2Status,
    setup: unsafe extern "C" fn(
        fmi2Component,
        fmi2Boolean,
        fmi2Real,
        fmi2Real,
        fmi2Boolean,
        fmi2Real,
    ) -> fmi2Status,
    enter_init: unsafe extern "C" fn(fmi2Component) -> fmi2Status,
    exit_init: unsafe extern "C" fn(fmi2Component) -> fmi2Status,
    terminate: unsafe extern "C" fn(fmi2Component) -> fmi2Status,
    reset: unsafe extern "C" fn(fmi2Component) -> fmi2Status,
    get_real: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *mut fmi2Real,
    ) -> fmi2Status,
    set_real: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *const fmi2Real,
    ) -> fmi2Status,
    get_integer: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *mut fmi2Integer,
    ) -> fmi2Status,
    get_boolean: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *mut fmi2Boolean,
    ) -> fmi2Status,
    set_boolean: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *const fmi2Boolean,
    ) -> fmi2Status,
    get_string: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *mut fmi2String,
    ) -> fmi2Status,
    get_state: unsafe extern "C" fn(fmi2Component, *mut fmi2FMUstate) -> fmi2Status,
    set_state: unsafe extern "C" fn(fmi2Component, fmi2FMUstate) -> fmi2Status,
    free_state: unsafe extern "C" fn(fmi2Component, *mut fmi2FMUstate) -> fmi2Status,
    state_size: unsafe extern "C" fn(fmi2Component, fmi2FMUstate, *mut usize) -> fmi2Status,
    serialize:
        unsafe extern "C" fn(fmi2Component, fmi2FMUstate, *mut fmi2Byte, usize) -> fmi2Status,
    deserialize: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2Byte,
        usize,
        *mut fmi2FMUstate,
    ) -> fmi2Status,
    directional: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *const fmi2ValueReference,
        usize,
        *const fmi2Real,
        *mut fmi2Real,
    ) -> fmi2Status,
    set_input_derivatives: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *const fmi2Integer,
        *const fmi2Real,
    ) -> fmi2Status,
    get_output_derivatives: unsafe extern "C" fn(
        fmi2Component,
        *const fmi2ValueReference,
        usize,
        *const fmi2Integer,
        *mut fmi2Real,
    ) -> fmi2Status,
    do_step: unsafe extern "C" fn(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) -> fmi2Status,
    cancel_step: unsafe extern "C" fn(fmi2Component) -> fmi2Status,
    get_real_status:
        unsafe extern "C" fn(fmi2Component, fmi2StatusKind, *mut fmi2Real) -> fmi2Status,
    get_boolean_status:
        unsafe extern "C" fn(fmi2Component, fmi2StatusKind, *mut fmi2Boolean) -> fmi2Status,
    get_status: unsafe extern "C" fn(fmi2Component, fmi2StatusKind, *mut fmi2Status) -> fmi2Status,
}

fn api() -> &'static Api {
    static API: OnceLock<Api> = OnceLock::new();
    API.get_or_init(|| {
        install_log_capture();
        // SAFETY: loading our own library; its initialisers are Rust's and have no side effects.
        let lib = unsafe { Library::new(library_path()) }.expect("load libflexjoint.so");
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the symbol is one of the library's exported functions, and the field
                // it goes to has that function's C signature (checked against fmi2Functions.h by
                // `header_compiles_against_the_official_fmi2_headers`).
                unsafe { *lib.get(concat!($name, "\0").as_bytes()).expect($name) }
            };
        }
        Api {
            instantiate: sym!("fmi2Instantiate"),
            free: sym!("fmi2FreeInstance"),
            set_debug_logging: sym!("fmi2SetDebugLogging"),
            setup: sym!("fmi2SetupExperiment"),
            enter_init: sym!("fmi2EnterInitializationMode"),
            exit_init: sym!("fmi2ExitInitializationMode"),
            terminate: sym!("fmi2Terminate"),
            reset: sym!("fmi2Reset"),
            get_real: sym!("fmi2GetReal"),
            set_real: sym!("fmi2SetReal"),
            get_integer: sym!("fmi2GetInteger"),
            get_boolean: sym!("fmi2GetBoolean"),
            set_boolean: sym!("fmi2SetBoolean"),
            get_string: sym!("fmi2GetString"),
            get_state: sym!("fmi2GetFMUstate"),
            set_state: sym!("fmi2SetFMUstate"),
            free_state: sym!("fmi2FreeFMUstate"),
            state_size: sym!("fmi2SerializedFMUstateSize"),
            serialize: sym!("fmi2SerializeFMUstate"),
            deserialize: sym!("fmi2DeSerializeFMUstate"),
            directional: sym!("fmi2GetDirectionalDerivative"),
            set_input_derivatives: sym!("fmi2SetRealInputDerivatives"),
            get_output_derivatives: sym!("fmi2GetRealOutputDerivatives"),
            do_step: sym!("fmi2DoStep"),
            cancel_step: sym!("fmi2CancelStep"),
            get_real_status: sym!("fmi2GetRealStatus"),
            get_boolean_status: sym!("fmi2GetBooleanStatus"),
            get_status: sym!("fmi2GetStatus"),
            _lib: lib,
        }
    })
}

/// Every log line of the process: (instance name, level, message). fmi-sys's C logger formats
/// the FMU's variadic message and hands it to the `log` facade, which lands here.
static LOGS: Mutex<Vec<(String, log::Level, String)>> = Mutex::new(Vec::new());

struct Capture;
impl log::Log for Capture {
    fn enabled(&self, _: &log::Metadata) -> bool {
        true
    }
    fn log(&self, r: &log::Record) {
        LOGS.lock()
            .unwrap()
            .push((r.target().to_owned(), r.level(), r.args().to_string()));
    }
    fn flush(&self) {}
}

fn install_log_capture() {
    static CAPTURE: Capture = Capture;
    let _ = log::set_logger(&CAPTURE);
    log::set_max_level(log::LevelFilter::Trace);
}

fn logs_of(instance: &str) -> Vec<(log::Level, String)> {
    LOGS.lock()
        .unwrap()
        .iter()
        .filter(|(n, _, _)| n == instance)
        .map(|(_, l, m)| (*l, m.clone()))
        .collect()
}

/// The importer's logger (crates/fmi-sys) gives every FMI 2.0 status a level an importer shows
/// as it should: a Discard says why a step or value was refused, so it is a warning, not a trace
/// line that a command line's default filter would drop.
#[test]
fn the_importers_logger_levels_each_status() {
    install_log_capture();
    let name = c"levels";
    for (status, level) in [
        (OK, log::Level::Info),
        (fmi2Status_fmi2Warning, log::Level::Warn),
        (DISCARD, log::Level::Warn),
        (ERROR, log::Level::Error),
        (fmi2Status_fmi2Fatal, log::Level::Error),
        (fmi2Status_fmi2Pending, log::Level::Info),
    ] {
        // SAFETY: NUL-terminated strings alive for the call; "%s" with one string argument.
        unsafe {
            fmi_sys::fmi2::logger::callback_logger_handler(
                std::ptr::null_mut(),
                name.as_ptr(),
                status,
                c"logStatus".as_ptr(),
                c"status %d: %s".as_ptr(),
                status as c_int,
                c"why".as_ptr(),
            );
        }
        let last = logs_of("levels").pop().unwrap();
        assert_eq!(last, (level, format!("status {status}: why")));
    }
}

fn callbacks() -> &'static fmi2CallbackFunctions {
    struct Sync(fmi2CallbackFunctions);
    // SAFETY: the struct is immutable and its environment pointer is null.
    unsafe impl std::marker::Sync for Sync {}
    // SAFETY: as above.
    unsafe impl Send for Sync {}
    static CB: OnceLock<Sync> = OnceLock::new();
    &CB.get_or_init(|| {
        Sync(fmi2CallbackFunctions {
            logger: Some(fmi_sys::fmi2::logger::callback_logger_handler),
            allocateMemory: None,
            freeMemory: None,
            stepFinished: None,
            componentEnvironment: std::ptr::null_mut(),
        })
    })
    .0
}

fn guid() -> CString {
    CString::new(ctl::description().guid.as_str()).unwrap()
}

// ---------------------------------------------------------------------------------------------
// A thin master over the raw functions
// ---------------------------------------------------------------------------------------------

struct Fmu {
    c: fmi2Component,
    name: String,
}

impl Drop for Fmu {
    fn drop(&mut self) {
        // SAFETY: `c` came from fmi2Instantiate and is freed once.
        unsafe { (api().free)(self.c) }
    }
}

impl Fmu {
    fn new(prefix: &str) -> Fmu {
        Fmu::with_guid(prefix, &guid())
    }

    fn with_guid(prefix: &str, g: &CString) -> Fmu {
        let name = unique_name(prefix);
        let cname = CString::new(name.clone()).unwrap();
        // SAFETY: valid strings and callbacks that outlive the instance.
        let c = unsafe {
            (api().instantiate)(
                cname.as_ptr(),
                fmi2Type_fmi2CoSimulation,
                g.as_ptr(),
                std::ptr::null(),
                callbacks(),
                0,
                0,
            )
        };
        assert!(!c.is_null(), "instantiation failed: {:?}", logs_of(&name));
        Fmu { c, name }
    }

    /// Instantiated, set up at t0 and initialized.
    fn ready(prefix: &str, t0: f64) -> Fmu {
        let f = Fmu::new(prefix);
        assert_eq!(f.setup(t0), OK);
        assert_eq!(f.enter_init(), OK);
        assert_eq!(f.exit_init(), OK, "{:?}", logs_of(&f.name));
        f
    }

    fn setup(&self, t0: f64) -> fmi2Status {
        // SAFETY: live instance.
        unsafe { (api().setup)(self.c, 0, 0.0, t0, 0, 0.0) }
    }
    fn enter_init(&self) -> fmi2Status {
        // SAFETY: live instance.
        unsafe { (api().enter_init)(self.c) }
    }
    fn exit_init(&self) -> fmi2Status {
        // SAFETY: live instance.
        unsafe { (api().exit_init)(self.c) }
    }
    fn set(&self, vrs: &[Vr], xs: &[f64]) -> fmi2Status {
        assert_eq!(vrs.len(), xs.len());
        // SAFETY: arrays of nvr elements.
        unsafe { (api().set_real)(self.c, vrs.as_ptr(), vrs.len(), xs.as_ptr()) }
    }
    fn get(&self, vrs: &[Vr]) -> (fmi2Status, Vec<f64>) {
        let mut out = vec![f64::NAN; vrs.len()];
        // SAFETY: arrays of nvr elements.
        let s = unsafe { (api().get_real)(self.c, vrs.as_ptr(), vrs.len(), out.as_mut_ptr()) };
        (s, out)
    }
    fn get_ok(&self, vrs: &[Vr]) -> Vec<f64> {
        let (s, v) = self.get(vrs);
        assert_eq!(s, OK, "fmi2GetReal: {:?}", logs_of(&self.name));
        v
    }
    fn set_inputs(&self, x: &Inputs) -> fmi2Status {
        let vrs: Vec<Vr> = ctl::INPUTS.collect();
        self.set(&vrs, &x.to_array())
    }
    fn step(&self, t: f64, h: f64) -> fmi2Status {
        // SAFETY: live instance.
        unsafe { (api().do_step)(self.c, t, h, 1) }
    }
    fn u(&self) -> [f64; 2] {
        let v = self.get_ok(&[ctl::U, ctl::U + 1]);
        [v[0], v[1]]
    }
    fn last_log(&self) -> String {
        logs_of(&self.name)
            .last()
            .map(|(_, m)| m.clone())
            .unwrap_or_default()
    }
    fn get_state(&self, s: &mut fmi2FMUstate) -> fmi2Status {
        // SAFETY: live instance; `s` is a valid slot.
        unsafe { (api().get_state)(self.c, s) }
    }
    fn set_state(&self, s: fmi2FMUstate) -> fmi2Status {
        // SAFETY: live instance; `s` from this library.
        unsafe { (api().set_state)(self.c, s) }
    }
    fn free_state(&self, s: &mut fmi2FMUstate) -> fmi2Status {
        // SAFETY: live instance; `s` from this library.
        unsafe { (api().free_state)(self.c, s) }
    }
    fn directional(&self, unknowns: &[Vr], knowns: &[Vr], seed: &[f64]) -> (fmi2Status, Vec<f64>) {
        let mut out = vec![f64::NAN; unknowns.len()];
        // SAFETY: arrays of the given lengths.
        let s = unsafe {
            (api().directional)(
                self.c,
                unknowns.as_ptr(),
                unknowns.len(),
                knowns.as_ptr(),
                knowns.len(),
                seed.as_ptr(),
                out.as_mut_ptr(),
            )
        };
        (s, out)
    }
}

// ---------------------------------------------------------------------------------------------
// Generated artefacts
// ---------------------------------------------------------------------------------------------

#[test]
fn model_description_is_the_checked_in_one() {
    check_artefact(
        &root().join("modelDescription.xml"),
        &xml::fmi2_model_description(ctl::description()),
    );
}

#[test]
fn interface_doc_lists_every_model_as_its_table_says() {
    let path = root().join("docs/interface.md");
    let checked_in = std::fs::read_to_string(&path).expect("docs/interface.md");
    for m in fmus::MODELS {
        let name = (m.description)().model_name;
        assert!(
            checked_in.contains(&format!("<!-- generated: {name} -->")),
            "docs/interface.md has no section for {name}"
        );
    }
    check_artefact(&path, &interface_doc(&checked_in));
}

#[test]
fn model_description_parses_and_matches_the_interface() {
    let text = xml::fmi2_model_description(ctl::description());
    let md: fmi_schema::fmi2::Fmi2ModelDescription = text.parse().expect("fmi-schema parses it");
    let d = ctl::description();
    assert_eq!(md.guid, d.guid);
    assert_eq!(md.model_variables.variables.len(), d.variables.len());
    assert_eq!(md.model_structure.outputs.unknowns.len(), 16);
    assert_eq!(md.model_structure.initial_unknowns.unknowns.len(), 16);
    assert_eq!(
        md.default_experiment.as_ref().unwrap().step_size,
        Some(0.001)
    );
    assert_eq!(
        md.unit_definitions.as_ref().unwrap().units.len(),
        d.units.len()
    );
    // docs/interface.md, section ImpedanceController: names and causalities.
    let inputs = [
        "theta[1]",
        "theta[2]",
        "dtheta[1]",
        "dtheta[2]",
        "theta_m[1]",
        "theta_m[2]",
        "dtheta_m[1]",
        "dtheta_m[2]",
        "F[1]",
        "F[2]",
        "dF[1]",
        "dF[2]",
    ];
    let outputs = [
        "u[1]",
        "u[2]",
        "p[1]",
        "p[2]",
        "p_d[1]",
        "p_d[2]",
        "tau_d[1]",
        "tau_d[2]",
        "e_tau[1]",
        "e_tau[2]",
        "V",
        "saturated",
        "sampling_ratio[1]",
        "sampling_ratio[2]",
        "stability_radius[1]",
        "stability_radius[2]",
    ];
    let by_causality = |c: Causality| {
        d.variables
            .iter()
            .filter(|v| v.causality == c)
            .map(|v| v.name.as_str())
            .collect::<Vec<_>>()
    };
    assert_eq!(by_causality(Causality::Input), inputs);
    assert_eq!(by_causality(Causality::Output), outputs);
    let tunable: Vec<&str> = d
        .variables
        .iter()
        .filter(|v| v.variability == flexjoint::fmi::table::Variability::Tunable)
        .map(|v| v.name.as_str())
        .collect();
    assert_eq!(
        tunable,
        [
            "D_d[1]",
            "D_d[2]",
            "K_d[1]",
            "K_d[2]",
            "K_tau[1]",
            "K_tau[2]",
            "K_theta[1]",
            "K_theta[2]",
            "u_max[1]",
            "u_max[2]"
        ]
    );
    // Starts are the defaults of docs/control-law.md, as the core's Default impls hold them.
    let p = ctl::default_params();
    let start = |n: &str| match d.by_name(n).unwrap().start {
        flexjoint::fmi::table::Value::Real(x) => x,
        ref other => panic!("{n}: {other:?}"),
    };
    assert_eq!(start("K[1]"), 9.0);
    assert_eq!(start("K[2]"), 4.0);
    assert_eq!(start("I_M[2]"), 0.003);
    assert_eq!(start("I[1]"), p.arm.inertia[0]);
    assert_eq!(start("K_theta[1]"), 4.5);
    // The drives' limits (docs/control-law.md, "The drives").
    assert_eq!(start("u_max[1]"), 8.4);
    assert_eq!(start("u_max[2]"), 0.82);
    assert_eq!(start("theta[2]"), std::f64::consts::FRAC_PI_2);
    assert_eq!(start("p_f[1]"), 0.15);
    assert_eq!(start("t_f"), 5.0);
    assert!(text.contains("variableNamingConvention=\"structured\""));
    assert!(
        text.contains("<DefaultExperiment startTime=\"0.0\" stopTime=\"5.0\" stepSize=\"0.001\"/>")
    );
}

#[test]
fn registry_guids_are_distinct_and_stable() {
    let guids: Vec<&str> = fmus::MODELS
        .iter()
        .map(|m| (m.description)().guid.as_str())
        .collect();
    for (i, g) in guids.iter().enumerate() {
        assert_eq!(g.len(), 38, "{g}");
        assert!(!guids[..i].contains(g), "GUID {g} is used twice");
        assert!(fmus::by_guid(g).is_some());
    }
    assert!(fmus::by_identifier("ImpedanceController").is_some());
}

/// What the layer promises for every model of the registry, the plant's and the HIL adapter's
/// too: a model description that fmi-schema reads, with every output's dependencies, and an
/// instance that the C ABI makes and frees by GUID. The description an instance owns is the
/// packaged one, found by the same GUID.
#[test]
fn every_registered_model_describes_itself_and_instantiates_by_guid() {
    for entry in fmus::MODELS {
        let d = (entry.description)();
        assert_eq!(entry.fresh_description(), *d, "{}", d.model_name);
        let (found, _) = flexjoint::fmi::model::fresh_by_guid(fmus::MODELS, &d.guid).unwrap();
        assert_eq!((found.description)().model_name, d.model_name);
        let text = xml::fmi2_model_description(d);
        let md: fmi_schema::fmi2::Fmi2ModelDescription = text
            .parse()
            .unwrap_or_else(|e| panic!("{}: {e}", d.model_name));
        assert_eq!(md.guid, d.guid);
        assert_eq!(
            md.model_structure.outputs.unknowns.len(),
            d.outputs().count(),
            "{}",
            d.model_name
        );
        assert!(d.variables.iter().all(|v| !v.description.is_empty()));
        if d.capabilities.can_be_instantiated_only_once_per_process {
            // Its own tests own the one instance this process may have.
            continue;
        }
        let name = unique_name(d.model_identifier);
        let c = instantiate_raw(Some(&name), fmi2Type_fmi2CoSimulation, Some(&d.guid));
        assert!(!c.is_null(), "{}: {:?}", d.model_name, logs_of(&name));
        // SAFETY: the live instance just made, freed once.
        unsafe { (api().free)(c) };
    }
}

fn cbindgen_header() -> String {
    common::cbindgen_header("cbindgen_fmi2.toml", &["src/abi/fmi2.rs"])
}

#[test]
fn header_is_the_checked_in_one() {
    check_artefact(&root().join("include/flexjoint_fmi2.h"), &cbindgen_header());
}
fn official_headers() -> PathBuf {
    common::official_headers("fmi-standard2/headers")
}

#[test]
fn header_compiles_against_the_official_fmi2_headers() {
    let dir = std::env::temp_dir().join(unique_name("flexjoint-header"));
    std::fs::create_dir_all(&dir).unwrap();
    // Every common and Co-Simulation function of fmi2Functions.h, through its standard TYPE:
    // a missing prototype is an undeclared identifier, a drifting one a conflicting type.
    let functions = fmi2_functions();
    let mut c = String::from(
        "#include \"fmi2Functions.h\"\n#include \"flexjoint_fmi2.h\"\n\nint main(void) {\n",
    );
    for f in &functions {
        c.push_str(&format!("    {f}TYPE *p_{f} = {f};\n    (void)p_{f};\n"));
    }
    c.push_str("    return 0;\n}\n");
    let src = dir.join("check.c");
    std::fs::write(&src, c).unwrap();
    let out = std::process::Command::new("gcc")
        .args([
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-fsyntax-only",
        ])
        .arg("-I")
        .arg(official_headers())
        .arg("-I")
        .arg(root().join("include"))
        .arg(&src)
        .output()
        .expect("gcc");
    assert!(
        out.status.success(),
        "gcc rejects include/flexjoint_fmi2.h with fmi2Functions.h:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let header = std::fs::read_to_string(root().join("include/flexjoint_fmi2.h")).unwrap();
    for f in &functions {
        assert!(
            header.contains(&format!("{f}(")),
            "{f} is not in the header"
        );
    }
}

#[test]
fn library_exports_every_common_and_co_simulation_function() {
    // SAFETY: as in `api`.
    let lib = unsafe { Library::new(library_path()) }.unwrap();
    for f in fmi2_functions() {
        // SAFETY: only the symbol's presence is checked; nothing is called.
        let sym = unsafe { lib.get::<*const c_void>(format!("{f}\0").as_bytes()) };
        assert!(sym.is_ok(), "{f} is not exported");
    }
}

#[test]
fn packaging_writes_the_fmu_layout() {
    let dir = std::env::temp_dir().join(unique_name("flexjoint-fmu"));
    let entry = fmus::by_identifier("ImpedanceController").unwrap();
    let path = flexjoint::fmi::package::write_fmu(entry, &library_path(), &dir).unwrap();
    assert_eq!(path.file_name().unwrap(), "ImpedanceController.fmu");
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&path).unwrap()).unwrap();
    let names: Vec<String> = zip.file_names().map(str::to_owned).collect();
    for n in [
        "modelDescription.xml",
        "binaries/linux64/ImpedanceController.so",
        "documentation/index.html",
    ] {
        assert!(names.iter().any(|m| m == n), "{n} missing from {names:?}");
    }
    let mut md = String::new();
    std::io::Read::read_to_string(&mut zip.by_name("modelDescription.xml").unwrap(), &mut md)
        .unwrap();
    assert_eq!(md, xml::fmi2_model_description(ctl::description()));
    let mut doc = String::new();
    std::io::Read::read_to_string(
        &mut zip.by_name("documentation/index.html").unwrap(),
        &mut doc,
    )
    .unwrap();
    assert!(doc.contains("K_theta[2]") && doc.contains("Third law"));
    let so = zip
        .by_name("binaries/linux64/ImpedanceController.so")
        .unwrap();
    assert_eq!(so.size(), std::fs::metadata(library_path()).unwrap().len());
}

// ---------------------------------------------------------------------------------------------
// Instantiation
// ---------------------------------------------------------------------------------------------

fn instantiate_raw(name: Option<&str>, ty: fmi2Type, guid: Option<&str>) -> fmi2Component {
    let n = name.map(|s| CString::new(s).unwrap());
    let g = guid.map(|s| CString::new(s).unwrap());
    let ptr = |s: &Option<CString>| s.as_ref().map_or(std::ptr::null(), |s| s.as_ptr());
    // SAFETY: valid or null strings, valid callbacks.
    unsafe { (api().instantiate)(ptr(&n), ty, ptr(&g), std::ptr::null(), callbacks(), 0, 0) }
}

#[test]
fn wrong_guid_gets_null_and_a_log_line() {
    let name = unique_name("guid");
    let c = instantiate_raw(
        Some(&name),
        fmi2Type_fmi2CoSimulation,
        Some("{00000000-0000-0000-0000-000000000000}"),
    );
    assert!(c.is_null());
    let logs = logs_of(&name);
    assert!(
        logs.iter().any(|(l, m)| *l == log::Level::Error
            && m.contains("GUID")
            && m.contains("cargo run --release -- fmu")),
        "{logs:?}"
    );
    let name = unique_name("guid-null");
    assert!(instantiate_raw(Some(&name), fmi2Type_fmi2CoSimulation, None).is_null());
    assert!(logs_of(&name)
        .iter()
        .any(|(_, m)| m.contains("fmuGUID is NULL")));
}

#[test]
fn model_exchange_null_name_and_null_callbacks_are_refused() {
    let g = ctl::description().guid.clone();
    let name = unique_name("me");
    assert!(instantiate_raw(Some(&name), fmi2Type_fmi2ModelExchange, Some(&g)).is_null());
    assert!(logs_of(&name)
        .iter()
        .any(|(_, m)| m.contains("Co-Simulation FMU only")));
    assert!(instantiate_raw(None, fmi2Type_fmi2CoSimulation, Some(&g)).is_null());
    assert!(instantiate_raw(Some(""), fmi2Type_fmi2CoSimulation, Some(&g)).is_null());
    let n = CString::new("x").unwrap();
    let gc = guid();
    // SAFETY: a null callbacks pointer is the misuse under test.
    let c = unsafe {
        (api().instantiate)(
            n.as_ptr(),
            fmi2Type_fmi2CoSimulation,
            gc.as_ptr(),
            std::ptr::null(),
            std::ptr::null(),
            0,
            0,
        )
    };
    assert!(c.is_null());
    // A null instance is refused by every function, without a crash.
    // SAFETY: null is handled by the library.
    unsafe {
        assert_eq!((api().do_step)(std::ptr::null_mut(), 0.0, 0.1, 0), ERROR);
        assert_eq!((api().enter_init)(std::ptr::null_mut()), ERROR);
        (api().free)(std::ptr::null_mut());
    }
}

/// A freed instance, a second free and a pointer that is no instance are refused (a free does
/// nothing), never dereferenced.
#[test]
fn freed_and_foreign_instances_are_refused() {
    let f = Fmu::ready("freed", 0.0);
    // SAFETY: the library checks instance pointers before it uses them: that is what is tested.
    unsafe {
        (api().free)(f.c);
        assert_eq!(
            (api().do_step)(f.c, 0.0, 0.001, 0),
            ERROR,
            "a call after the free"
        );
        assert_eq!((api().enter_init)(f.c), ERROR);
        // `f`'s drop frees it a third time.
        (api().free)(f.c);
    }
    let mut local = [0u64; 16];
    let foreign = local.as_mut_ptr().cast::<c_void>();
    // SAFETY: as above.
    unsafe {
        assert_eq!((api().do_step)(foreign, 0.0, 0.001, 0), ERROR);
        (api().free)(foreign);
    }
    assert_eq!(local, [0; 16], "nothing was written through it");
}

#[test]
fn version_and_platform() {
    // SAFETY: as in `api`.
    let lib = unsafe { Library::new(library_path()) }.unwrap();
    // SAFETY: the symbols have these signatures (fmi2Functions.h).
    unsafe {
        let v: libloading::Symbol<unsafe extern "C" fn() -> *const c_char> =
            lib.get(b"fmi2GetVersion\0").unwrap();
        assert_eq!(std::ffi::CStr::from_ptr(v()).to_str().unwrap(), "2.0");
        let p: libloading::Symbol<unsafe extern "C" fn() -> *const c_char> =
            lib.get(b"fmi2GetTypesPlatform\0").unwrap();
        assert_eq!(std::ffi::CStr::from_ptr(p()).to_str().unwrap(), "default");
    }
}

// ---------------------------------------------------------------------------------------------
// Misuse: every case gets fmi2Error and a log line, and the instance goes on
// ---------------------------------------------------------------------------------------------

#[test]
fn null_arrays_are_refused() {
    let f = Fmu::ready("null", 0.0);
    let vr = [ctl::U];
    let mut out = [0.0];
    // SAFETY: null arrays with n > 0 are the misuse under test.
    unsafe {
        assert_eq!(
            (api().get_real)(f.c, std::ptr::null(), 1, out.as_mut_ptr()),
            ERROR
        );
        assert!(f.last_log().contains("vr[] is NULL"));
        assert_eq!(
            (api().get_real)(f.c, vr.as_ptr(), 1, std::ptr::null_mut()),
            ERROR
        );
        assert!(f.last_log().contains("value[] is NULL"));
        assert_eq!(
            (api().set_real)(f.c, vr.as_ptr(), 1, std::ptr::null()),
            ERROR
        );
        // n = 0 with null arrays is fine.
        assert_eq!(
            (api().get_real)(f.c, std::ptr::null(), 0, std::ptr::null_mut()),
            OK
        );
        let mut s: fmi2FMUstate = std::ptr::null_mut();
        assert_eq!((api().get_state)(f.c, std::ptr::null_mut()), ERROR);
        assert_eq!((api().set_state)(f.c, std::ptr::null_mut()), ERROR);
        assert_eq!((api().state_size)(f.c, std::ptr::null_mut(), &mut 0), ERROR);
        assert_eq!(f.get_state(&mut s), OK);
        assert_eq!((api().state_size)(f.c, s, std::ptr::null_mut()), ERROR);
        assert_eq!(
            (api().serialize)(f.c, s, std::ptr::null_mut(), 10_000),
            ERROR
        );
        assert_eq!(f.free_state(&mut s), OK);
        assert!(s.is_null());
        let mut st: fmi2Status = 0;
        assert_eq!(
            (api().get_status)(f.c, fmi2StatusKind_fmi2DoStepStatus, &mut st),
            DISCARD
        );
        assert_eq!(
            (api().get_real_status)(
                f.c,
                fmi2StatusKind_fmi2LastSuccessfulTime,
                std::ptr::null_mut()
            ),
            ERROR
        );
        let cats = [std::ptr::null::<c_char>()];
        assert_eq!((api().set_debug_logging)(f.c, 1, 1, cats.as_ptr()), ERROR);
        assert_eq!(
            (api().set_debug_logging)(f.c, 1, 1, std::ptr::null()),
            ERROR
        );
    }
    assert_eq!(f.step(0.0, 0.001), OK, "the instance still works");
}

#[test]
fn unknown_and_mistyped_value_references_are_refused() {
    let f = Fmu::ready("vr", 0.0);
    let n = ctl::description().variables.len() as Vr;
    for vr in [0, n + 1, 10_000, Vr::MAX] {
        assert_eq!(f.get(&[vr]).0, ERROR);
        assert!(f.last_log().contains("unknown"), "{}", f.last_log());
        assert_eq!(f.set(&[vr], &[1.0]), ERROR);
    }
    // `saturated` is a Boolean: not through the Real functions, and the Boolean ones work.
    assert_eq!(f.get(&[ctl::SATURATED]).0, ERROR);
    assert!(f.last_log().contains("Boolean"));
    let mut b = [7];
    let mut i = [0];
    // SAFETY: arrays of one element.
    unsafe {
        assert_eq!(
            (api().get_boolean)(f.c, &ctl::SATURATED, 1, b.as_mut_ptr()),
            OK
        );
        assert_eq!((api().get_integer)(f.c, &ctl::U, 1, i.as_mut_ptr()), ERROR);
        let mut s = [std::ptr::null()];
        assert_eq!((api().get_string)(f.c, &ctl::U, 1, s.as_mut_ptr()), ERROR);
    }
    assert_eq!(b[0], 0);
    // A refused batch writes nothing.
    let before = f.get_ok(&[ctl::THETA]);
    assert_eq!(f.set(&[ctl::THETA, n + 5], &[0.3, 1.0]), ERROR);
    assert_eq!(f.get_ok(&[ctl::THETA]), before);
}

#[test]
fn writes_to_outputs_and_fixed_parameters_after_initialization_are_refused() {
    let f = Fmu::new("causality");
    // Before initialization: parameters and inputs yes, outputs no.
    assert_eq!(f.set(&[ctl::U], &[1.0]), ERROR);
    assert!(f.last_log().contains("computed by the FMU"));
    assert_eq!(f.set(&[ctl::K], &[9.5]), OK);
    let out = [1];
    // SAFETY: one element.
    assert_eq!(
        unsafe { (api().set_boolean)(f.c, &ctl::SATURATED, 1, out.as_ptr()) },
        ERROR
    );
    assert_eq!(f.setup(0.0), OK);
    assert_eq!(f.enter_init(), OK);
    assert_eq!(f.set(&[ctl::L], &[0.35]), OK);
    assert_eq!(f.set(&[ctl::L], &[0.343]), OK);
    assert_eq!(f.exit_init(), OK);
    // After: fixed parameters and outputs are refused, the value kept; tunable ones take effect.
    for vr in [ctl::K, ctl::L, ctl::I_M + 1, ctl::T_F, ctl::P_O] {
        assert_eq!(f.set(&[vr], &[0.2]), ERROR);
        assert!(f.last_log().contains("fixed parameter"), "{}", f.last_log());
    }
    assert_eq!(f.get_ok(&[ctl::K]), [9.5]);
    assert_eq!(f.set(&[ctl::P_D], &[0.0]), ERROR);
    let u0 = f.u();
    assert_eq!(f.set(&[ctl::K_THETA, ctl::K_THETA + 1], &[2.0, 2.0]), OK);
    assert_eq!(f.get_ok(&[ctl::K_THETA + 1]), [2.0]);
    let x = Inputs {
        dtheta_m: [0.3, -0.2],
        ..Inputs::default()
    };
    assert_eq!(f.set_inputs(&x), OK);
    let u1 = f.u();
    assert_ne!(u0, u1);
    // An invalid tunable value is refused and the previous one kept.
    assert_eq!(f.set(&[ctl::K_THETA], &[-1.0]), ERROR);
    assert!(f.last_log().contains("K_theta[1]"), "{}", f.last_log());
    assert_eq!(f.get_ok(&[ctl::K_THETA]), [2.0]);
    assert_eq!(f.u(), u1);
}

#[test]
fn invalid_parameters_fail_initialization_with_the_name_and_can_be_fixed() {
    let f = Fmu::new("params");
    assert_eq!(
        f.set(&[ctl::K + 1], &[-4.0]),
        OK,
        "checked at exit, not while being set"
    );
    assert_eq!(f.enter_init(), OK);
    assert_eq!(f.get(&[ctl::U]).0, ERROR, "outputs need valid parameters");
    assert_eq!(f.exit_init(), ERROR);
    assert!(f.last_log().contains("`K[2]`"), "{}", f.last_log());
    assert_eq!(f.set(&[ctl::K + 1], &[4.0]), OK);
    assert_eq!(f.exit_init(), OK);
    assert!(f.u().iter().all(|u| u.is_finite()));
}

#[test]
fn calls_in_the_wrong_state_are_refused() {
    let f = Fmu::new("state");
    let wrong = |s: fmi2Status, what: &str| {
        assert_eq!(s, ERROR, "{what}");
        assert!(
            f.last_log().contains("not allowed in state"),
            "{what}: {}",
            f.last_log()
        );
    };
    wrong(f.step(0.0, 0.001), "doStep before initialization");
    wrong(f.get(&[ctl::U]).0, "getReal while instantiated");
    wrong(f.exit_init(), "exit without enter");
    // SAFETY: live instance.
    wrong(
        unsafe { (api().terminate)(f.c) },
        "terminate while instantiated",
    );
    assert_eq!(f.enter_init(), OK);
    wrong(f.enter_init(), "enter twice");
    wrong(f.setup(0.0), "setup in initialization mode");
    // Outputs during initialization are finite and meaningful (docs/interface.md).
    let p = f.get_ok(&[ctl::P, ctl::P + 1, ctl::P_D, ctl::P_D + 1]);
    assert!(
        (p[0] - 0.343).abs() < 1e-12 && (p[1] - 0.267).abs() < 1e-12,
        "{p:?}"
    );
    assert!(
        (p[2] - 0.343).abs() < 1e-12 && (p[3] - 0.267).abs() < 1e-12,
        "{p:?}"
    );
    assert_eq!(f.exit_init(), OK);
    wrong(f.setup(0.0), "setup after initialization");
    // SAFETY: live instance.
    unsafe {
        assert_eq!((api().cancel_step)(f.c), ERROR);
        assert_eq!((api().terminate)(f.c), OK);
    }
    wrong(f.step(0.0, 0.001), "doStep after terminate");
    wrong(f.set(&[ctl::THETA], &[0.1]), "set after terminate");
    assert_eq!(f.get(&[ctl::U]).0, OK, "outputs can still be read");
    // Reset: back to instantiated with the start values.
    // SAFETY: live instance.
    assert_eq!(unsafe { (api().reset)(f.c) }, OK);
    assert_eq!(f.setup(0.0), OK);
    assert_eq!(f.enter_init(), OK);
    assert_eq!(f.exit_init(), OK);
    assert_eq!(f.step(0.0, 0.001), OK);
}

#[test]
fn do_step_at_the_wrong_point_or_with_a_bad_size_is_refused_and_sizes_may_vary() {
    let f = Fmu::ready("step", 0.5);
    for (t, h) in [
        (0.0, 0.001),
        (0.6, 0.001),
        (0.5, 0.0),
        (0.5, -0.001),
        (0.5, f64::NAN),
        (0.5, f64::INFINITY),
        (f64::NAN, 0.001),
    ] {
        assert_eq!(f.step(t, h), ERROR, "doStep({t}, {h})");
    }
    assert!(f.last_log().contains("currentCommunicationPoint"));
    // Variable communication steps; outputs follow the communication point.
    let mut t = 0.5;
    for h in [0.001, 0.0005, 0.01, 0.0001, 0.2] {
        let s = f.step(t, h);
        assert_eq!(s, OK, "doStep({t}, {h})");
        t += h;
        let pd = f.get_ok(&[ctl::P_D]);
        let want = Controller::new(ctl::default_params())
            .unwrap()
            .evaluate(t, &Inputs::default())
            .unwrap()
            .p_d[0];
        assert_eq!(pd[0], want, "p_d at t = {t}");
    }
    let mut last = 0.0;
    // SAFETY: one element.
    assert_eq!(
        unsafe { (api().get_real_status)(f.c, fmi2StatusKind_fmi2LastSuccessfulTime, &mut last) },
        OK
    );
    assert_eq!(last, t);
    let mut term = 1;
    // SAFETY: one element.
    assert_eq!(
        unsafe { (api().get_boolean_status)(f.c, fmi2StatusKind_fmi2Terminated, &mut term) },
        OK
    );
    assert_eq!(term, 0);
    // A master computing t = t0 + n h lands within rounding of the FMU's sum.
    let g = Fmu::ready("step-n", 0.0);
    for n in 0..1000 {
        let s = g.step(n as f64 * 0.001, 0.001);
        assert_eq!(s, OK, "step {n}");
    }
}

#[test]
fn stop_time_is_enforced() {
    let f = Fmu::new("stop");
    // SAFETY: live instance.
    assert_eq!(unsafe { (api().setup)(f.c, 0, 0.0, 0.0, 1, 0.002) }, OK);
    assert_eq!(f.enter_init(), OK);
    assert_eq!(f.exit_init(), OK);
    assert_ne!(f.step(0.0, 0.001), ERROR);
    assert_ne!(f.step(0.001, 0.001), ERROR);
    assert_eq!(f.step(0.002, 0.001), ERROR);
    assert!(f.last_log().contains("stopTime"));
}

#[test]
fn non_finite_inputs_get_an_error_and_never_a_non_finite_torque() {
    let f = Fmu::ready("nan", 0.0);
    let mut rng = Rng(7);
    let x = rng.inputs();
    assert_eq!(f.set_inputs(&x), OK);
    let u = f.u();
    for vr in ctl::INPUTS {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(f.set(&[vr], &[bad]), ERROR, "vr {vr} = {bad}");
            assert!(f.last_log().contains("not finite"));
            let now = f.u();
            assert!(now.iter().all(|u| u.is_finite()));
            assert_eq!(now, u, "a refused input leaves u as it was");
        }
    }
    // Parameters too.
    assert_eq!(f.set(&[ctl::K_D], &[f64::NAN]), ERROR);
    // Finite but absurd inputs: the law's result is refused rather than passed on.
    assert_eq!(f.set(&[ctl::DTHETA], &[1e300]), OK);
    let (s, v) = f.get(&[ctl::U, ctl::U + 1]);
    if s == OK {
        assert!(v.iter().all(|u| u.is_finite()), "{v:?}");
    } else {
        assert_eq!(s, ERROR);
        assert!(f.last_log().contains("non-finite"), "{}", f.last_log());
    }
    // Directional derivatives refuse non-finite seeds.
    assert_eq!(
        f.directional(&[ctl::U], &[ctl::THETA], &[f64::NAN]).0,
        ERROR
    );
}

#[test]
fn debug_logging_categories() {
    let f = Fmu::ready("logging", 0.0);
    let cat = CString::new("logNoSuchThing").unwrap();
    let cats = [cat.as_ptr()];
    // SAFETY: one category string.
    assert_eq!(
        unsafe { (api().set_debug_logging)(f.c, 1, 1, cats.as_ptr()) },
        ERROR
    );
    assert!(
        f.last_log().contains("logSampling"),
        "lists the declared ones"
    );
    let cat = CString::new("logCalls").unwrap();
    let cats = [cat.as_ptr()];
    // SAFETY: as above.
    assert_eq!(
        unsafe { (api().set_debug_logging)(f.c, 1, 1, cats.as_ptr()) },
        OK
    );
    let before = logs_of(&f.name).len();
    f.get_ok(&[ctl::U]);
    assert!(logs_of(&f.name)[before..]
        .iter()
        .any(|(_, m)| m.contains("fmi2GetReal")));
    // SAFETY: no categories.
    assert_eq!(
        unsafe { (api().set_debug_logging)(f.c, 0, 0, std::ptr::null()) },
        OK
    );
    let before = logs_of(&f.name).len();
    f.get_ok(&[ctl::U]);
    assert_eq!(logs_of(&f.name).len(), before, "logging off");
}

/// The sampled-data caution's Warning lines of joint 2 (docs/status-policy.md): one each time
/// its class changes.
fn cautions_of(name: &str) -> Vec<String> {
    logs_of(name)
        .into_iter()
        .filter(|(l, m)| *l == log::Level::Warn && m.contains("sampled motor loop of joint 2 is"))
        .map(|(_, m)| m)
        .collect()
}

/// Through the gain filter (docs/control-law.md (33)) a new K_theta[2] reaches the law over
/// T_g, and the margin (38) is computed on the smoothed gain: one line as the loop becomes poorly
/// damped, one as it becomes unstable, and the ratio output follows the smoothed gain to the
/// target.
#[test]
fn smoothed_gains_are_checked_as_they_move() {
    let f = Fmu::ready("smoothed", 0.0);
    assert_eq!(f.step(0.0, 0.001), OK);
    assert_eq!(f.set(&[ctl::K_THETA + 1], &[4.5]), OK);
    let mut t = 0.001;
    let mut ratios = Vec::new();
    let mut radii = Vec::new();
    for _ in 0..1500 {
        assert_eq!(f.step(t, 0.001), OK);
        t += 0.001;
        ratios.push(f.get_ok(&[ctl::SAMPLING_RATIO + 1])[0]);
        radii.push(f.get_ok(&[ctl::STABILITY_RADIUS + 1])[0]);
    }
    // T_g = 0.1 s: e^{-1} of the way left after 0.1 s, nothing visible after 1.5 s.
    let tg = flexjoint::control::DEFAULT_GAIN_TIME_CONSTANT;
    let want = |s: f64| (4.5 - 2.5 * (-s / tg).exp()) * 0.001 / 0.003;
    assert!(
        ratios.windows(2).all(|w| w[1] >= w[0]),
        "the ratio moves monotonically"
    );
    assert!((ratios[99] - want(0.101)).abs() < 0.02, "{}", ratios[99]);
    assert!((ratios[1499] - 1.5).abs() < 1e-4, "{}", ratios[1499]);
    assert!(
        radii[0] < 0.95 && radii[1499] > 1.0,
        "{} {}",
        radii[0],
        radii[1499]
    );
    let lines = cautions_of(&f.name);
    assert_eq!(lines.len(), 2, "{lines:?}");
    assert!(lines[0].contains("is poorly damped"), "{}", lines[0]);
    assert!(lines[1].contains("is unstable"), "{}", lines[1]);
}

#[test]
fn sampled_data_caution_is_logged_once_per_change_and_the_steps_stay_ok() {
    // docs/control-law.md (38), (39), docs/status-policy.md. The shipped K_theta[2] = 2 at 1 ms
    // behind the default coupling's one-step delay is stable with margin: nothing to say. Gains
    // that change at once here; the smoothed ones are checked above.
    let f = Fmu::new("sampling");
    assert_eq!(f.setup(0.0), OK);
    assert_eq!(f.enter_init(), OK);
    assert_eq!(f.set(&[ctl::GAIN_TIME_CONSTANT], &[0.0]), OK);
    assert_eq!(f.exit_init(), OK, "{:?}", logs_of(&f.name));
    assert_eq!(f.step(0.0, 0.001), OK);
    assert_eq!(cautions_of(&f.name).len(), 0);
    assert_eq!(f.get_ok(&[ctl::SAMPLING_RATIO + 1]), [2.0 * 0.001 / 0.003]);
    assert!(f.get_ok(&[ctl::STABILITY_RADIUS + 1])[0] <= 0.95);
    // The paper's K_theta[2] = 4.5: unstable behind the delay. Logged at the next step, once,
    // however the step size varies in its last bits, with the setting that would be stable.
    assert_eq!(f.set(&[ctl::K_THETA + 1], &[4.5]), OK);
    let mut t = 0.001;
    for k in 0..200 {
        let h = if k % 2 == 0 {
            0.001
        } else {
            0.001 + 1e-18 * k as f64 + f64::EPSILON * 1e-3
        };
        assert_eq!(f.step(t, h), OK, "{:?}", logs_of(&f.name));
        t += h;
    }
    let lines = cautions_of(&f.name);
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].contains("is unstable (spectral radius 1.24")
            && lines[0].contains("K_theta[2] <="),
        "{}",
        lines[0]
    );
    assert!(f.get_ok(&[ctl::STABILITY_RADIUS + 1])[0] > 1.0);
    assert!((f.get_ok(&[ctl::SAMPLING_RATIO + 1])[0] - 1.5).abs() < 1e-9);
    // A 2 ms step: still unstable, nothing new. Back to the shipped gain: stable, with no
    // Warning (its "stable again" line is at OK, for a logger that asks for it).
    assert_eq!(f.step(t, 0.002), OK);
    assert_eq!(f.set(&[ctl::K_THETA + 1], &[2.0]), OK);
    assert_eq!(f.step(t + 0.002, 0.001), OK);
    assert_eq!(cautions_of(&f.name).len(), 1, "{:?}", logs_of(&f.name));
    assert!(f.get_ok(&[ctl::STABILITY_RADIUS + 1])[0] <= 0.95);
}

// ---------------------------------------------------------------------------------------------
// Values
// ---------------------------------------------------------------------------------------------

#[test]
fn u_equals_the_core_at_random_inputs() {
    let core = Controller::new(ctl::default_params()).unwrap();
    let mut rng = Rng(42);
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let t = rng.range(0.0, 6.0);
        let x = rng.inputs();
        let f = Fmu::ready("core", t);
        assert_eq!(f.set_inputs(&x), OK);
        let want = core.evaluate(t, &x).unwrap();
        let got = f.get_ok(&[
            ctl::U,
            ctl::U + 1,
            ctl::P,
            ctl::P + 1,
            ctl::P_D,
            ctl::P_D + 1,
            ctl::TAU_D,
            ctl::TAU_D + 1,
            ctl::E_TAU,
            ctl::E_TAU + 1,
            ctl::V,
        ]);
        let want = [
            want.u[0],
            want.u[1],
            want.p[0],
            want.p[1],
            want.p_d[0],
            want.p_d[1],
            want.tau_d[0],
            want.tau_d[1],
            want.e_tau[0],
            want.e_tau[1],
            want.v,
        ];
        for (g, w) in got.iter().zip(want) {
            worst = worst.max((g - w).abs() / w.abs().max(1.0));
        }
    }
    println!("u through the C ABI vs the core: worst relative difference {worst:e}");
    assert!(worst <= 1e-12, "{worst}");
}

#[test]
fn saturation_clips_and_flags() {
    let f = Fmu::ready("sat", 0.0);
    assert_eq!(f.set(&[ctl::U_MAX, ctl::U_MAX + 1], &[0.01, 0.01]), OK);
    let x = Inputs {
        theta_m: [0.5, 2.0],
        ..Inputs::default()
    };
    assert_eq!(f.set_inputs(&x), OK);
    let u = f.u();
    assert!(u.iter().all(|u| u.abs() <= 0.01), "{u:?}");
    let mut b = [0];
    // SAFETY: one element.
    assert_eq!(
        unsafe { (api().get_boolean)(f.c, &ctl::SATURATED, 1, b.as_mut_ptr()) },
        OK
    );
    assert_eq!(b[0], 1);
    // The clipped torque does not move with the inputs.
    let (s, d) = f.directional(&[ctl::U, ctl::U + 1], &[ctl::THETA_M], &[1.0]);
    assert_eq!(s, OK);
    assert_eq!(d, [0.0, 0.0]);
}

#[test]
fn two_instances_do_not_interfere() {
    let core = Controller::new(ctl::default_params()).unwrap();
    let mut rng = Rng(3);
    let a = Fmu::ready("a", 0.0);
    let b = Fmu::ready("b", 0.0);
    assert_eq!(b.set(&[ctl::K_D], &[50.0]), OK);
    let mut pb = ctl::default_params();
    pb.gains.k_d[0] = 50.0;
    let core_b = Controller::new(pb).unwrap();
    let (mut ta, mut tb) = (0.0, 0.0);
    for k in 0..100 {
        let (xa, xb) = (rng.inputs(), rng.inputs());
        assert_eq!(a.set_inputs(&xa), OK);
        assert_eq!(b.set_inputs(&xb), OK);
        assert_eq!(a.u(), core.evaluate(ta, &xa).unwrap().u);
        assert_eq!(b.u(), core_b.evaluate(tb, &xb).unwrap().u);
        // Different step sizes: each instance keeps its own time.
        assert_ne!(a.step(ta, 0.001), ERROR);
        ta += 0.001;
        if k % 2 == 0 {
            assert_ne!(b.step(tb, 0.003), ERROR);
            tb += 0.003;
        }
    }
    // A refused call on one leaves the other working (a fatal one: src/abi/tests.rs).
    assert_eq!(b.step(tb + 1.0, 0.001), ERROR);
    assert_ne!(a.step(ta, 0.001), ERROR);
}

#[test]
fn threads_each_with_their_instance() {
    let core = Controller::new(ctl::default_params()).unwrap();
    std::thread::scope(|s| {
        for seed in 0..4 {
            let core = &core;
            s.spawn(move || {
                let mut rng = Rng(100 + seed);
                let f = Fmu::ready("thread", 0.0);
                let mut t = 0.0;
                for _ in 0..500 {
                    let x = rng.inputs();
                    assert_eq!(f.set_inputs(&x), OK);
                    assert_eq!(f.u(), core.evaluate(t, &x).unwrap().u);
                    assert_ne!(f.step(t, 0.001), ERROR);
                    t += 0.001;
                }
            });
        }
    });
}

#[test]
fn input_derivative_of_f_is_df() {
    let f = Fmu::ready("dF", 0.0);
    let x = Inputs {
        f: [1.0, -2.0],
        ..Inputs::default()
    };
    assert_eq!(f.set_inputs(&x), OK);
    let vrs = [ctl::F, ctl::F + 1];
    let orders = [1, 1];
    let vals = [3.0, -4.0];
    // SAFETY: arrays of two elements.
    assert_eq!(
        unsafe {
            (api().set_input_derivatives)(f.c, vrs.as_ptr(), 2, orders.as_ptr(), vals.as_ptr())
        },
        OK
    );
    let want = Controller::new(ctl::default_params())
        .unwrap()
        .evaluate(
            0.0,
            &Inputs {
                df: [3.0, -4.0],
                ..x
            },
        )
        .unwrap()
        .u;
    assert_eq!(f.u(), want);
    assert_eq!(f.get_ok(&[ctl::DF, ctl::DF + 1]), [3.0, -4.0]);
    // Derivatives of other inputs and higher orders are accepted and leave u as it is (the law
    // is evaluated at communication points only); outputs and order 0 are refused.
    let u = f.u();
    for (vr, order) in [(ctl::THETA, 1), (ctl::DTHETA_M + 1, 1), (ctl::F, 2)] {
        // SAFETY: one element each.
        let s = unsafe { (api().set_input_derivatives)(f.c, &vr, 1, &order, &1.0) };
        assert_eq!(s, OK, "vr {vr} order {order}");
    }
    assert_eq!(f.u(), u);
    for (vr, order) in [(ctl::U, 1), (ctl::K, 1), (ctl::F, 0), (ctl::F, -1)] {
        // SAFETY: one element each.
        let s = unsafe { (api().set_input_derivatives)(f.c, &vr, 1, &order, &1.0) };
        assert_eq!(s, ERROR, "vr {vr} order {order}");
    }
    // No output derivatives (maxOutputDerivativeOrder = 0).
    let mut out = [0.0];
    // SAFETY: one element.
    assert_eq!(
        unsafe { (api().get_output_derivatives)(f.c, &ctl::U, 1, &1, out.as_mut_ptr()) },
        ERROR
    );
}

// ---------------------------------------------------------------------------------------------
// FMU state
// ---------------------------------------------------------------------------------------------

/// Steps `n` times with inputs from `rng`, returning every output read along the way.
fn run(f: &Fmu, t: &mut f64, n: usize, rng: &mut Rng) -> Vec<u64> {
    let outs = real_outputs();
    let mut trace = Vec::new();
    for _ in 0..n {
        assert_eq!(f.set_inputs(&rng.inputs()), OK);
        trace.extend(f.get_ok(&outs).iter().map(|x| x.to_bits()));
        assert_ne!(f.step(*t, 0.0005), ERROR);
        *t += 0.0005;
    }
    trace
}

#[test]
fn fmu_state_get_set_restores_exactly() {
    let f = Fmu::ready("fmustate", 0.0);
    let mut t = 0.0;
    run(&f, &mut t, 50, &mut Rng(1));
    assert_eq!(f.set(&[ctl::K_D], &[40.0]), OK);
    let t_saved = t;
    let mut s: fmi2FMUstate = std::ptr::null_mut();
    assert_eq!(f.get_state(&mut s), OK);
    assert!(!s.is_null());
    let first = run(&f, &mut t, 30, &mut Rng(2));
    assert_eq!(f.set(&[ctl::K_D], &[30.0]), OK);
    let t_end = t;
    assert_eq!(f.set_state(s), OK);
    assert_eq!(f.get_ok(&[ctl::K_D]), [40.0], "tunable parameters restored");
    assert_eq!(f.step(t_end, 0.001), ERROR, "time restored");
    let mut t = t_saved;
    assert_eq!(run(&f, &mut t, 30, &mut Rng(2)), first);
    // Reusing the slot overwrites the state in place.
    let old = s;
    assert_eq!(f.get_state(&mut s), OK);
    assert_eq!(s, old);
    assert_eq!(f.free_state(&mut s), OK);
    assert!(s.is_null());
    let mut null: fmi2FMUstate = std::ptr::null_mut();
    assert_eq!(f.free_state(&mut null), OK, "freeing NULL is a no-op");
}

#[test]
fn fmu_state_serialization_round_trips_into_another_instance() {
    let a = Fmu::ready("ser-a", 0.0);
    let mut t = 0.0;
    run(&a, &mut t, 20, &mut Rng(5));
    assert_eq!(a.set(&[ctl::K_THETA + 1], &[2.0]), OK);
    let mut s: fmi2FMUstate = std::ptr::null_mut();
    assert_eq!(a.get_state(&mut s), OK);
    let mut size = 0;
    // SAFETY: valid state and out pointer.
    assert_eq!(unsafe { (api().state_size)(a.c, s, &mut size) }, OK);
    let mut bytes = vec![0 as fmi2Byte; size];
    // SAFETY: a buffer of `size` bytes; one too small is refused.
    unsafe {
        assert_eq!(
            (api().serialize)(a.c, s, bytes.as_mut_ptr(), size - 1),
            ERROR
        );
        assert_eq!((api().serialize)(a.c, s, bytes.as_mut_ptr(), size), OK);
    }
    let b = Fmu::ready("ser-b", 0.0);
    let mut sb: fmi2FMUstate = std::ptr::null_mut();
    // SAFETY: a buffer of `size` bytes.
    assert_eq!(
        unsafe { (api().deserialize)(b.c, bytes.as_ptr(), size, &mut sb) },
        OK
    );
    assert_eq!(b.set_state(sb), OK);
    let mut ta = t;
    let mut tb = t;
    assert_eq!(
        run(&a, &mut ta, 40, &mut Rng(6)),
        run(&b, &mut tb, 40, &mut Rng(6))
    );
    assert_eq!(b.get_ok(&[ctl::K_THETA + 1]), [2.0]);
    // Corrupt, truncated or foreign images are refused, and the instance is untouched.
    let before = b.get_ok(&[ctl::V]);
    for bad in [
        {
            let mut x = bytes.clone();
            x[0] ^= 1;
            x
        },
        bytes[..size / 2].to_vec(),
        {
            let mut x = bytes.clone();
            x.push(0);
            x
        },
        {
            let mut x = bytes.clone();
            x[15] ^= 0x20; // inside the GUID
            x
        },
    ] {
        let mut sx: fmi2FMUstate = std::ptr::null_mut();
        // SAFETY: a buffer of its length.
        assert_eq!(
            unsafe { (api().deserialize)(b.c, bad.as_ptr(), bad.len(), &mut sx) },
            ERROR
        );
        assert!(sx.is_null());
        assert!(
            b.last_log().contains("cannot be restored"),
            "{}",
            b.last_log()
        );
    }
    assert_eq!(b.get_ok(&[ctl::V]), before);
    assert_eq!(a.free_state(&mut s), OK);
    assert_eq!(b.free_state(&mut sb), OK);
}

/// A master's mistakes with FMU states get an error and a log line, and nothing is dereferenced
/// that is not a live state: the state itself where the address of its variable belongs, a
/// pointer that is no state, and a state already freed.
#[test]
fn misused_fmu_states_get_an_error_and_never_a_crash() {
    let f = Fmu::ready("misused-states", 0.0);
    let mut s: fmi2FMUstate = std::ptr::null_mut();
    assert_eq!(f.get_state(&mut s), OK);
    let as_slot = s.cast::<fmi2FMUstate>();
    // SAFETY: the library checks these pointers before it uses them: that is what is tested.
    assert_eq!(unsafe { (api().get_state)(f.c, as_slot) }, ERROR);
    assert!(
        f.last_log().contains("not to the variable holding one"),
        "{}",
        f.last_log()
    );
    assert_eq!(f.set_state(s), OK, "the state is still alive and whole");

    let mut local = [0u64; 8];
    let foreign: fmi2FMUstate = local.as_mut_ptr().cast::<c_void>();
    assert_eq!(f.set_state(foreign), ERROR);
    assert!(f.last_log().contains("still alive"), "{}", f.last_log());
    // SAFETY: as above.
    assert_eq!(unsafe { (api().state_size)(f.c, foreign, &mut 0) }, ERROR);
    let mut slot = foreign;
    assert_eq!(f.get_state(&mut slot), ERROR, "a variable holding no state");
    assert_eq!(f.free_state(&mut slot), ERROR);
    assert_eq!(slot, foreign, "the master's variable is left as it was");
    assert_eq!(local, [0; 8], "and nothing was written through it");

    // Freeing the state itself in place of its variable's address (fmusim's FMU-state files):
    // what to free is not in doubt, so it is freed, with a warning.
    // SAFETY: as above.
    assert_eq!(unsafe { (api().free_state)(f.c, as_slot) }, OK);
    assert!(f.last_log().contains("freed it"), "{}", f.last_log());
    assert_eq!(f.set_state(s), ERROR, "a freed state is refused");
    assert_eq!(f.free_state(&mut s), ERROR, "and so is a second free");
    assert_eq!(f.step(0.0, 0.001), OK, "and the instance goes on");
}

// ---------------------------------------------------------------------------------------------
// Directional derivatives
// ---------------------------------------------------------------------------------------------

#[test]
fn directional_derivatives_equal_finite_differences_and_the_declared_structure() {
    let desc = ctl::description();
    let outs = real_outputs();
    let inputs: Vec<Vr> = ctl::INPUTS.collect();
    let mut rng = Rng(11);
    let mut worst: f64 = 0.0;
    for _ in 0..20 {
        let t = rng.range(0.0, 5.0);
        let x = rng.inputs();
        let f = Fmu::ready("dd", t);
        assert_eq!(f.set_inputs(&x), OK);
        let base = x.to_array();
        for (k, &known) in inputs.iter().enumerate() {
            let (s, ad) = f.directional(&outs, &[known], &[1.0]);
            assert_eq!(s, OK);
            // Central differences of the FMU's own outputs, step scaled to the input.
            let h = 1e-6 * base[k].abs().max(1.0);
            let at = |dx: f64| {
                assert_eq!(f.set(&[known], &[base[k] + dx]), OK);
                f.get_ok(&outs)
            };
            let (plus, minus) = (at(h), at(-h));
            assert_eq!(f.set(&[known], &[base[k]]), OK);
            for (j, &out) in outs.iter().enumerate() {
                let fd = (plus[j] - minus[j]) / (2.0 * h);
                let err = (ad[j] - fd).abs() / ad[j].abs().max(1.0);
                worst = worst.max(err);
                assert!(
                    err < 1e-5,
                    "d {} / d {}: AD {} vs FD {fd}",
                    desc.variable(out).unwrap().name,
                    desc.variable(known).unwrap().name,
                    ad[j]
                );
                // Where the model description declares no dependency, the derivative is 0.
                let deps = desc.variable(out).unwrap().depends_on.as_ref().unwrap();
                if !deps.contains(&known) {
                    assert_eq!(
                        ad[j],
                        0.0,
                        "{} must not depend on {}",
                        desc.variable(out).unwrap().name,
                        desc.variable(known).unwrap().name
                    );
                }
            }
        }
        // A combined seed is the same combination of the columns.
        let seed: Vec<f64> = (0..12).map(|_| rng.range(-1.0, 1.0)).collect();
        let (s, combined) = f.directional(&outs, &inputs, &seed);
        assert_eq!(s, OK);
        for (j, &out) in outs.iter().enumerate() {
            let sum: f64 = inputs
                .iter()
                .zip(&seed)
                .map(|(&i, &w)| w * f.directional(&[out], &[i], &[1.0]).1[0])
                .sum();
            assert!((combined[j] - sum).abs() <= 1e-9 * sum.abs().max(1.0));
        }
    }
    println!("directional derivatives vs central differences: worst relative error {worst:e}");
    // Knowns must be inputs, unknowns outputs.
    let f = Fmu::ready("dd-bad", 0.0);
    assert_eq!(f.directional(&[ctl::U], &[ctl::K], &[1.0]).0, ERROR);
    assert_eq!(f.directional(&[ctl::THETA], &[ctl::THETA], &[1.0]).0, ERROR);
    assert_eq!(
        f.directional(&[ctl::SATURATED], &[ctl::THETA], &[1.0]).0,
        ERROR
    );
}

// ---------------------------------------------------------------------------------------------
// Resources
// ---------------------------------------------------------------------------------------------

fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: u64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096
}

/// One full life of an instance, with an FMU state.
fn cycle() {
    let f = Fmu::ready("cycle", 0.0);
    assert_eq!(f.set(&[ctl::K_THETA + 1], &[2.0]), OK);
    assert_eq!(f.set_inputs(&Inputs::default()), OK);
    f.u();
    assert_eq!(f.step(0.0, 0.001), OK);
    let mut s: fmi2FMUstate = std::ptr::null_mut();
    assert_eq!(f.get_state(&mut s), OK);
    assert_eq!(f.set_state(s), OK);
    assert_eq!(f.free_state(&mut s), OK);
}

/// Runs alone in a child process (see below), so that other tests' allocations do not blur the
/// figure.
#[test]
#[ignore = "run by ten_thousand_instantiate_free_cycles_do_not_leak in a process of its own"]
fn leak_probe() {
    for _ in 0..500 {
        cycle();
    }
    let before = rss_bytes();
    for _ in 0..10_000 {
        cycle();
    }
    let after = rss_bytes();
    println!("RSS {before} -> {after} bytes");
}

#[test]
fn ten_thousand_instantiate_free_cycles_do_not_leak() {
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "leak_probe",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = text
        .lines()
        .find_map(|l| l.find("RSS ").map(|i| &l[i..]))
        .expect("the probe's figure");
    let nums: Vec<u64> = line
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    let growth = nums[1] as i64 - nums[0] as i64;
    println!("10,000 instantiate/free cycles: {line}, growth {growth} bytes");
    // One leaked instance is several kilobytes (values, strings, the logger); 10,000 of them
    // would be tens of megabytes. Allow for allocator noise only.
    assert!(growth < 256 * 1024, "{line}");
}

/// docs/interface.md: the HIL adapter has every input and output of the plant, so a user swaps
/// one FMU for the other without rewiring. The two tables are written apart (their descriptions
/// differ: a simulation, a robot); this holds them to the same names, value references, types,
/// units, causalities, start values and output dependencies. After them the adapter has its link
/// diagnostics, outputs that depend on no input, so that nothing needs to wire them.
#[test]
fn the_hil_adapter_has_every_input_and_output_of_the_plant_plus_its_link_diagnostics() {
    let interface = |d: &flexjoint::fmi::ModelDescription| {
        d.variables
            .iter()
            .filter(|v| matches!(v.causality, Causality::Input | Causality::Output))
            .map(|v| {
                (
                    v.name.clone(),
                    v.vr,
                    v.causality,
                    v.start.clone(),
                    v.unit,
                    v.depends_on.clone(),
                )
            })
            .collect::<Vec<_>>()
    };
    let plant = interface(flexjoint::fmus::plant::description());
    let hil = interface(flexjoint::fmus::plant_hil::description());
    // u, F_ext, theta, dtheta, theta_m, dtheta_m, F, p, dF: nine pairs.
    assert_eq!(plant.len(), 18);
    assert!(hil.len() > plant.len());
    let (shared, diagnostics) = hil.split_at(plant.len());
    assert_eq!(shared, &plant[..]);
    let names: Vec<&str> = diagnostics.iter().map(|v| v.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "late_commands",
            "held_periods",
            "missed_deadlines",
            "overruns",
            "link_rtt",
            "command_delay",
            "arming_rtt",
            "commands_sent",
            "commands_applied",
            "lost_commands",
            "rejected_commands",
            "pending_commands"
        ]
    );
    let last_plant_vr = plant.iter().map(|v| v.1).max().unwrap();
    for (name, vr, causality, _, _, depends_on) in diagnostics {
        assert_eq!(*causality, Causality::Output, "{name}");
        assert!(
            *vr > last_plant_vr,
            "{name} comes after the plant's variables"
        );
        assert_eq!(
            depends_on.as_deref(),
            Some(&[][..]),
            "{name} depends on no input"
        );
    }
}

/// A refused fmi2SetFMUstate changes nothing (docs/status-policy.md): an image with a valid header
/// and a corrupt model part is refused, and the instance goes on exactly as its twin that never
/// saw it.
#[test]
fn a_refused_fmu_state_leaves_the_plant_as_it_was() {
    let plant = fmus::by_identifier("FlexibleJointArm").unwrap();
    let g = CString::new((plant.description)().guid.as_str()).unwrap();
    let [a, b] = ["refused-a", "refused-b"].map(|n| {
        let f = Fmu::with_guid(n, &g);
        assert_eq!(f.setup(0.0), OK);
        assert_eq!(f.enter_init(), OK);
        assert_eq!(f.exit_init(), OK, "{:?}", logs_of(&f.name));
        f
    });
    let u = fmus::plant::U;
    let outputs: Vec<Vr> = (plant.description)().outputs().map(|v| v.vr).collect();
    let mut t = 0.0;
    let run = |n: usize, t: &mut f64| {
        for k in 0..n {
            let x = [0.3 * (k as f64 * 0.01).sin(), 0.1];
            for f in [&a, &b] {
                assert_eq!(f.set(&[u, u + 1], &x), OK);
                assert_eq!(f.step(*t, 0.001), OK);
            }
            *t += 0.001;
        }
    };
    run(40, &mut t);
    let mut s: fmi2FMUstate = std::ptr::null_mut();
    assert_eq!(a.get_state(&mut s), OK);
    let mut size = 0;
    // SAFETY: a state of this instance and an out pointer.
    assert_eq!(unsafe { (api().state_size)(a.c, s, &mut size) }, OK);
    let mut bytes = vec![0 as fmi2Byte; size];
    // SAFETY: a buffer of `size` bytes.
    assert_eq!(
        unsafe { (api().serialize)(a.c, s, bytes.as_mut_ptr(), size) },
        OK
    );
    run(10, &mut t);
    // The image's framing stays intact; its last bytes, inside the plant's own part, do not.
    for x in bytes.iter_mut().rev().take(16) {
        *x = -1;
    }
    let mut bad: fmi2FMUstate = std::ptr::null_mut();
    // SAFETY: a buffer of its length.
    let des = unsafe { (api().deserialize)(a.c, bytes.as_ptr(), size, &mut bad) };
    if des == OK {
        assert_eq!(a.set_state(bad), ERROR, "a corrupt plant state is refused");
        assert!(
            a.last_log().contains("restore") || a.last_log().contains("state"),
            "{}",
            a.last_log()
        );
        assert_eq!(a.free_state(&mut bad), OK);
    } else {
        assert_eq!(des, ERROR);
    }
    assert_eq!(
        a.get_ok(&outputs),
        b.get_ok(&outputs),
        "outputs after the refusal"
    );
    run(20, &mut t);
    assert_eq!(
        a.get_ok(&outputs),
        b.get_ok(&outputs),
        "the next steps run from the same state"
    );
    assert_eq!(a.free_state(&mut s), OK);
}
