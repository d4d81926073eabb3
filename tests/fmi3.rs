//! The FMI 3.0 layer as a master sees it: through the C ABI of the built shared library
//! (this build's `libflexjoint.so`, loaded with libloading), plus the generated artefacts (C
//! header, model descriptions, packaging). The misuse cases of the FMI 2.0 controller FMU, for
//! FMI 3.0, and the FMI 3.0 controller against the FMI 2.0 one in the same process.
//!
//! Regenerate `include/flexjoint_fmi3.h` after a deliberate change:
//! `FLEXJOINT_BLESS=1 cargo test --release --test fmi3`.

use flexjoint::control::Inputs;
use flexjoint::fmi::table::Vr;
use flexjoint::fmi::xml;
use flexjoint::fmus;
use flexjoint::fmus::controller as ctl;
use fmi_sys::fmi3::*;
mod common;

use common::{fmi3_functions, library_path, real_outputs, root, unique_name, Rng};
use libloading::Library;
use std::ffi::{c_char, c_void, CStr, CString};
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

const OK: fmi3Status = fmi3Status_fmi3OK;
const ERROR: fmi3Status = fmi3Status_fmi3Error;

// ---------------------------------------------------------------------------------------------
// Loading the library
// ---------------------------------------------------------------------------------------------

type GetF64 =
    unsafe extern "C" fn(fmi3Instance, *const fmi3ValueReference, usize, *mut f64, usize) -> u32;
type SetF64 =
    unsafe extern "C" fn(fmi3Instance, *const fmi3ValueReference, usize, *const f64, usize) -> u32;
type Deriv = unsafe extern "C" fn(
    fmi3Instance,
    *const fmi3ValueReference,
    usize,
    *const fmi3ValueReference,
    usize,
    *const f64,
    usize,
    *mut f64,
    usize,
) -> fmi3Status;

/// The library's FMI 3.0 functions (and the few FMI 2.0 ones the comparison needs). Loaded once
/// per test process and never unloaded.
struct Api {
    lib: Library,
    instantiate: unsafe extern "C" fn(
        fmi3String,
        fmi3String,
        fmi3String,
        fmi3Boolean,
        fmi3Boolean,
        fmi3Boolean,
        fmi3Boolean,
        *const fmi3ValueReference,
        usize,
        fmi3InstanceEnvironment,
        fmi3LogMessageCallback,
        fmi3IntermediateUpdateCallback,
    ) -> fmi3Instance,
    instantiate_me: unsafe extern "C" fn(
        fmi3String,
        fmi3String,
        fmi3String,
        fmi3Boolean,
        fmi3Boolean,
        fmi3InstanceEnvironment,
        fmi3LogMessageCallback,
    ) -> fmi3Instance,
    free: unsafe extern "C" fn(fmi3Instance),
    set_debug_logging:
        unsafe extern "C" fn(fmi3Instance, fmi3Boolean, usize, *const fmi3String) -> fmi3Status,
    enter_init: unsafe extern "C" fn(fmi3Instance, bool, f64, f64, bool, f64) -> fmi3Status,
    exit_init: unsafe extern "C" fn(fmi3Instance) -> fmi3Status,
    enter_event: unsafe extern "C" fn(fmi3Instance) -> fmi3Status,
    enter_config: unsafe extern "C" fn(fmi3Instance) -> fmi3Status,
    enter_step: unsafe extern "C" fn(fmi3Instance) -> fmi3Status,
    terminate: unsafe extern "C" fn(fmi3Instance) -> fmi3Status,
    reset: unsafe extern "C" fn(fmi3Instance) -> fmi3Status,
    get_f64: GetF64,
    set_f64: SetF64,
    get_f32: unsafe extern "C" fn(
        fmi3Instance,
        *const fmi3ValueReference,
        usize,
        *mut f32,
        usize,
    ) -> fmi3Status,
    set_i64: unsafe extern "C" fn(
        fmi3Instance,
        *const fmi3ValueReference,
        usize,
        *const i64,
        usize,
    ) -> fmi3Status,
    get_i32: unsafe extern "C" fn(
        fmi3Instance,
        *const fmi3ValueReference,
        usize,
        *mut i32,
        usize,
    ) -> fmi3Status,
    get_boolean: unsafe extern "C" fn(
        fmi3Instance,
        *const fmi3ValueReference,
        usize,
        *mut bool,
        usize,
    ) -> fmi3Status,
    set_boolean: unsafe extern "C" fn(
        fmi3Instance,
        *const fmi3ValueReference,
        usize,
        *const bool,
        usize,
    ) -> fmi3Status,
    get_n_deps: unsafe extern "C" fn(fmi3Instance, fmi3ValueReference, *mut usize) -> fmi3Status,
    get_deps: unsafe extern "C" fn(
        fmi3Instance,
        fmi3ValueReference,
        *mut usize,
        *mut fmi3ValueReference,
        *mut usize,
        *mut fmi3DependencyKind,
        usize,
    ) -> fmi3Status,
    get_state: unsafe extern "C" fn(fmi3Instance, *mut fmi3FMUState) -> fmi3Status,
    set_state: unsafe extern "C" fn(fmi3Instance, fmi3FMUState) -> fmi3Status,
    free_state: unsafe extern "C" fn(fmi3Instance, *mut fmi3FMUState) -> fmi3Status,
    state_size: unsafe extern "C" fn(fmi3Instance, fmi3FMUState, *mut usize) -> fmi3Status,
    serialize: unsafe extern "C" fn(fmi3Instance, fmi3FMUState, *mut u8, usize) -> fmi3Status,
    deserialize:
        unsafe extern "C" fn(fmi3Instance, *const u8, usize, *mut fmi3FMUState) -> fmi3Status,
    directional: Deriv,
    adjoint: Deriv,
    do_step: unsafe extern "C" fn(
        fmi3Instance,
        f64,
        f64,
        bool,
        *mut bool,
        *mut bool,
        *mut bool,
        *mut f64,
    ) -> fmi3Status,
}

fn api() -> &'static Api {
    static API: OnceLock<Api> = OnceLock::new();
    API.get_or_init(|| {
        // SAFETY: loading our own library; its initialisers are Rust's and have no side effects.
        let lib = unsafe { Library::new(library_path()) }.expect("load libflexjoint.so");
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the symbol is one of the library's exported functions, and the field
                // it goes to has that function's C signature (checked against fmi3Functions.h by
                // `header_compiles_against_the_official_fmi3_headers`).
                unsafe { *lib.get(concat!($name, "\0").as_bytes()).expect($name) }
            };
        }
        Api {
            instantiate: sym!("fmi3InstantiateCoSimulation"),
            instantiate_me: sym!("fmi3InstantiateModelExchange"),
            free: sym!("fmi3FreeInstance"),
            set_debug_logging: sym!("fmi3SetDebugLogging"),
            enter_init: sym!("fmi3EnterInitializationMode"),
            exit_init: sym!("fmi3ExitInitializationMode"),
            enter_event: sym!("fmi3EnterEventMode"),
            enter_config: sym!("fmi3EnterConfigurationMode"),
            enter_step: sym!("fmi3EnterStepMode"),
            terminate: sym!("fmi3Terminate"),
            reset: sym!("fmi3Reset"),
            get_f64: sym!("fmi3GetFloat64"),
            set_f64: sym!("fmi3SetFloat64"),
            get_f32: sym!("fmi3GetFloat32"),
            set_i64: sym!("fmi3SetInt64"),
            get_i32: sym!("fmi3GetInt32"),
            get_boolean: sym!("fmi3GetBoolean"),
            set_boolean: sym!("fmi3SetBoolean"),
            get_n_deps: sym!("fmi3GetNumberOfVariableDependencies"),
            get_deps: sym!("fmi3GetVariableDependencies"),
            get_state: sym!("fmi3GetFMUState"),
            set_state: sym!("fmi3SetFMUState"),
            free_state: sym!("fmi3FreeFMUState"),
            state_size: sym!("fmi3SerializedFMUStateSize"),
            serialize: sym!("fmi3SerializeFMUState"),
            deserialize: sym!("fmi3DeserializeFMUState"),
            directional: sym!("fmi3GetDirectionalDerivative"),
            adjoint: sym!("fmi3GetAdjointDerivative"),
            do_step: sym!("fmi3DoStep"),
            lib,
        }
    })
}

// ---------------------------------------------------------------------------------------------
// Log capture: FMI 3.0's logger has no instance name, so each instance gets its own buffer as
// its instance environment.
// ---------------------------------------------------------------------------------------------

type LogBuffer = Mutex<Vec<(fmi3Status, String, String)>>;

unsafe extern "C" fn log_message(
    env: fmi3InstanceEnvironment,
    status: fmi3Status,
    category: fmi3String,
    message: fmi3String,
) {
    if env.is_null() {
        return;
    }
    // SAFETY: every environment these tests pass is a live `LogBuffer` (owned by the `Fmu` or
    // the test that instantiates), and the library passes NUL-terminated strings.
    let (buf, cat, msg) = unsafe {
        (
            &*env.cast::<LogBuffer>(),
            CStr::from_ptr(category).to_string_lossy().into_owned(),
            CStr::from_ptr(message).to_string_lossy().into_owned(),
        )
    };
    buf.lock().unwrap().push((status, cat, msg));
}

fn token() -> CString {
    CString::new(ctl::description().guid.as_str()).unwrap()
}

/// Instantiates with the given arguments; the logs land in `logs`.
fn instantiate_raw(
    name: Option<&str>,
    token: Option<&str>,
    event_mode: bool,
    logs: &LogBuffer,
) -> fmi3Instance {
    let name = name.map(|n| CString::new(n).unwrap());
    let token = token.map(|t| CString::new(t).unwrap());
    // SAFETY: valid or null strings; the log buffer outlives the call (and, when the result is
    // kept, the instance: callers keep it alive).
    unsafe {
        (api().instantiate)(
            name.as_ref().map_or(std::ptr::null(), |n| n.as_ptr()),
            token.as_ref().map_or(std::ptr::null(), |t| t.as_ptr()),
            std::ptr::null(),
            false,
            false,
            event_mode,
            false,
            std::ptr::null(),
            0,
            (logs as *const LogBuffer).cast_mut().cast(),
            Some(log_message),
            None,
        )
    }
}

// ---------------------------------------------------------------------------------------------
// A thin master over the raw functions
// ---------------------------------------------------------------------------------------------

struct Fmu {
    c: fmi3Instance,
    logs: Box<LogBuffer>,
}

impl Drop for Fmu {
    fn drop(&mut self) {
        // SAFETY: `c` came from fmi3InstantiateCoSimulation and is freed once, before the logs.
        unsafe { (api().free)(self.c) }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Step {
    status: fmi3Status,
    event: bool,
    terminate: bool,
    early: bool,
    last: f64,
}

impl Fmu {
    fn with_token(token: &str) -> Fmu {
        let logs = Box::new(LogBuffer::default());
        let name = unique_name("fmi3");
        let c = instantiate_raw(Some(&name), Some(token), false, &logs);
        assert!(!c.is_null(), "instantiation failed: {:?}", logs.lock());
        Fmu { c, logs }
    }

    fn new() -> Fmu {
        Fmu::with_token(&ctl::description().guid)
    }

    /// Instantiated and initialized at t0.
    fn ready(t0: f64) -> Fmu {
        let f = Fmu::new();
        assert_eq!(f.enter_init(t0), OK);
        assert_eq!(f.exit_init(), OK, "{:?}", f.logs.lock());
        f
    }

    fn enter_init(&self, t0: f64) -> fmi3Status {
        // SAFETY: live instance.
        unsafe { (api().enter_init)(self.c, false, 0.0, t0, false, 0.0) }
    }
    fn exit_init(&self) -> fmi3Status {
        // SAFETY: live instance.
        unsafe { (api().exit_init)(self.c) }
    }
    fn set(&self, vrs: &[Vr], xs: &[f64]) -> fmi3Status {
        assert_eq!(vrs.len(), xs.len());
        // SAFETY: arrays of the given lengths.
        unsafe { (api().set_f64)(self.c, vrs.as_ptr(), vrs.len(), xs.as_ptr(), xs.len()) }
    }
    fn get(&self, vrs: &[Vr]) -> (fmi3Status, Vec<f64>) {
        let mut out = vec![f64::NAN; vrs.len()];
        // SAFETY: arrays of the given lengths.
        let s = unsafe {
            (api().get_f64)(self.c, vrs.as_ptr(), vrs.len(), out.as_mut_ptr(), out.len())
        };
        (s, out)
    }
    fn get_ok(&self, vrs: &[Vr]) -> Vec<f64> {
        let (s, v) = self.get(vrs);
        assert_eq!(s, OK, "fmi3GetFloat64: {:?}", self.logs.lock());
        v
    }
    fn set_inputs(&self, x: &Inputs) -> fmi3Status {
        let vrs: Vec<Vr> = ctl::INPUTS.collect();
        self.set(&vrs, &x.to_array())
    }
    fn step(&self, t: f64, h: f64) -> Step {
        let (mut event, mut terminate, mut early, mut last) = (true, true, true, f64::NAN);
        // SAFETY: live instance and four valid out-pointers.
        let status = unsafe {
            (api().do_step)(
                self.c,
                t,
                h,
                true,
                &mut event,
                &mut terminate,
                &mut early,
                &mut last,
            )
        };
        Step {
            status,
            event,
            terminate,
            early,
            last,
        }
    }
    fn u(&self) -> [f64; 2] {
        let v = self.get_ok(&[ctl::U, ctl::U + 1]);
        [v[0], v[1]]
    }
    fn last_log(&self) -> String {
        self.logs
            .lock()
            .unwrap()
            .last()
            .map(|(_, _, m)| m.clone())
            .unwrap_or_default()
    }
    fn directional(&self, unknowns: &[Vr], knowns: &[Vr], seed: &[f64]) -> (fmi3Status, Vec<f64>) {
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
                seed.len(),
                out.as_mut_ptr(),
                out.len(),
            )
        };
        (s, out)
    }
    fn get_state(&self, s: &mut fmi3FMUState) -> fmi3Status {
        // SAFETY: live instance; `s` is a valid slot.
        unsafe { (api().get_state)(self.c, s) }
    }
    fn set_state(&self, s: fmi3FMUState) -> fmi3Status {
        // SAFETY: live instance; `s` from this library.
        unsafe { (api().set_state)(self.c, s) }
    }
    fn free_state(&self, s: &mut fmi3FMUState) -> fmi3Status {
        // SAFETY: live instance; `s` from this library.
        unsafe { (api().free_state)(self.c, s) }
    }
}

// ---------------------------------------------------------------------------------------------
// The header
// ---------------------------------------------------------------------------------------------

fn cbindgen_header() -> String {
    common::cbindgen_header(
        "cbindgen_fmi3.toml",
        &[
            "src/abi/fmi3.rs",
            "src/abi/fmi3_refused.rs",
            "src/abi/fmi3_types.rs",
        ],
    )
}

#[test]
fn header_is_the_checked_in_one() {
    common::check_artefact(&root().join("include/flexjoint_fmi3.h"), &cbindgen_header());
}
fn official_headers() -> PathBuf {
    common::official_headers("fmi-standard3/headers")
}

#[test]
fn header_compiles_against_the_official_fmi3_headers() {
    let dir = std::env::temp_dir().join(unique_name("flexjoint-header3"));
    std::fs::create_dir_all(&dir).unwrap();
    // Every function of fmi3Functions.h, through its standard TYPE: a missing prototype is an
    // undeclared identifier, a drifting one a conflicting type.
    let functions = fmi3_functions();
    let mut c = String::from(
        "#include \"fmi3Functions.h\"\n#include \"flexjoint_fmi3.h\"\n\nint main(void) {\n",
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
        "gcc rejects include/flexjoint_fmi3.h with fmi3Functions.h:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let header = std::fs::read_to_string(root().join("include/flexjoint_fmi3.h")).unwrap();
    for f in &functions {
        assert!(
            header.contains(&format!("{f}(")),
            "{f} is not in the header"
        );
    }
    assert!(!header.contains("fmi2"), "FMI 2.0 prototypes leaked in");
}

#[test]
fn the_library_exports_exactly_the_fmi_functions_and_each_header_its_version() {
    // The C ABI: the 34 common and Co-Simulation functions of FMI 2.0, the 75 of FMI 3.0, and
    // `callback_log` (the FMI 2.0 importer's logger trampoline, which the runner links); nothing
    // for tests only.
    let mut want: Vec<String> = common::fmi2_functions()
        .into_iter()
        .chain(fmi3_functions())
        .chain(["callback_log".to_owned()])
        .collect();
    want.sort();
    assert_eq!(common::exported_symbols(), want);
    let h2 = std::fs::read_to_string(root().join("include/flexjoint_fmi2.h")).unwrap();
    for f in fmi3_functions() {
        assert!(
            !h2.contains(&format!("{f}(")),
            "{f} is in the FMI 2.0 header"
        );
    }
}

#[test]
fn library_exports_every_fmi3_function_beside_the_fmi2_ones() {
    for f in fmi3_functions().iter().map(String::as_str).chain([
        "fmi2Instantiate",
        "fmi2DoStep",
        "fmi2GetReal",
    ]) {
        // SAFETY: only the symbol's presence is checked; nothing is called.
        let sym = unsafe { api().lib.get::<*const c_void>(format!("{f}\0").as_bytes()) };
        assert!(sym.is_ok(), "{f} is not exported");
    }
    // SAFETY: fmi3GetVersion takes nothing and returns a static string.
    let version = unsafe {
        let f: libloading::Symbol<unsafe extern "C" fn() -> *const c_char> =
            api().lib.get(b"fmi3GetVersion\0").unwrap();
        CStr::from_ptr(f()).to_str().unwrap().to_owned()
    };
    assert_eq!(version, "3.0");
}

// ---------------------------------------------------------------------------------------------
// Model descriptions and packaging
// ---------------------------------------------------------------------------------------------

/// The value of attribute `name` in an XML element's text.
fn attr<'a>(element: &'a str, name: &str) -> Option<&'a str> {
    let key = format!(" {name}=\"");
    let start = element.find(&key)? + key.len();
    Some(&element[start..start + element[start..].find('"')?])
}

#[test]
fn fmi3_descriptions_declare_the_fmi2_variables_by_the_same_names_and_references() {
    for entry in fmus::MODELS {
        let d = (entry.description)();
        let md = xml::fmi3_model_description(d);
        assert!(md.contains("fmiVersion=\"3.0\""));
        assert_eq!(attr(&md, "instantiationToken"), Some(d.guid.as_str()));
        assert!(md.contains(&format!("modelIdentifier=\"{}\"", d.model_identifier)));
        assert!(md.contains(
            "<DefaultExperiment startTime=\"0.0\" stopTime=\"5.0\" stepSize=\"0.001\"/>"
        ));
        // The variable elements, in table order after `time`.
        let vars: Vec<&str> = md
            .lines()
            .map(str::trim)
            .filter(|l| {
                ["<Float64 ", "<Int32 ", "<Boolean ", "<String "]
                    .iter()
                    .any(|p| l.starts_with(p))
            })
            .collect();
        assert_eq!(vars.len(), d.variables.len() + 1, "{}", d.model_name);
        assert_eq!(attr(vars[0], "name"), Some("time"));
        assert_eq!(attr(vars[0], "causality"), Some("independent"));
        assert_eq!(attr(vars[0], "valueReference"), Some("0"));
        for (v, line) in d.variables.iter().zip(&vars[1..]) {
            assert_eq!(attr(line, "name"), Some(xml::escape(&v.name).as_str()));
            assert_eq!(
                attr(line, "valueReference"),
                Some(v.vr.to_string().as_str())
            );
            assert!(attr(line, "description").is_some_and(|s| !s.is_empty()));
            assert_eq!(
                attr(line, "causality"),
                Some(xml::causality_name(v.causality))
            );
            assert_eq!(attr(line, "unit"), v.unit);
            if let Some(u) = v.unit {
                assert!(md.contains(&format!("<Unit name=\"{u}\">")));
            }
        }
        // ModelStructure: one Output per output, with the table's dependencies (by reference).
        for v in d.outputs() {
            let line = md
                .lines()
                .find(|l| l.contains(&format!("<Output valueReference=\"{}\"", v.vr)))
                .unwrap_or_else(|| panic!("no Output for {}", v.name));
            let want = v.depends_on.as_ref().map(|d| {
                d.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            });
            assert_eq!(
                attr(line, "dependencies").map(str::to_owned),
                want,
                "{}",
                v.name
            );
        }
        // Capability flags as declared.
        let c = &d.capabilities;
        assert_eq!(
            md.contains("canGetAndSetFMUState=\"true\""),
            c.can_get_and_set_fmu_state
        );
        assert_eq!(
            md.contains("providesDirectionalDerivative=\"true\""),
            c.provides_directional_derivative
        );
        assert_eq!(
            md.contains("canBeInstantiatedOnlyOncePerProcess=\"true\""),
            c.can_be_instantiated_only_once_per_process
        );
        assert!(
            !md.contains("fmi2"),
            "{}: FMI 2.0 names in the FMI 3.0 description",
            d.model_name
        );
    }
}

#[test]
fn packaging_writes_the_fmi3_layout_and_leaves_fmi2_as_it_was() {
    let dir = std::env::temp_dir().join(unique_name("flexjoint-fmu3"));
    for entry in fmus::MODELS {
        let d = (entry.description)();
        let path = flexjoint::fmi::package::write_fmu3(entry, &library_path(), &dir).unwrap();
        assert_eq!(path, dir.join(format!("{}.fmu", d.model_identifier)));
        let mut zip = zip::ZipArchive::new(std::fs::File::open(&path).unwrap()).unwrap();
        let so = format!("binaries/x86_64-linux/{}.so", d.model_identifier);
        let names: Vec<String> = zip.file_names().map(str::to_owned).collect();
        for n in [
            "modelDescription.xml",
            so.as_str(),
            "documentation/index.html",
        ] {
            assert!(names.iter().any(|m| m == n), "{n} missing from {names:?}");
        }
        assert!(!names.iter().any(|n| n.contains("linux64")), "{names:?}");
        let mut md = String::new();
        std::io::Read::read_to_string(&mut zip.by_name("modelDescription.xml").unwrap(), &mut md)
            .unwrap();
        assert_eq!(md, xml::fmi3_model_description(d));
        let mut doc = String::new();
        std::io::Read::read_to_string(
            &mut zip.by_name("documentation/index.html").unwrap(),
            &mut doc,
        )
        .unwrap();
        assert!(doc.contains("FMI 3.0 Co-Simulation") && doc.contains("Float64"));
        assert!(
            !doc.contains("fmi2"),
            "{}: FMI 2.0 names in the FMI 3.0 page",
            d.model_name
        );
        assert_eq!(
            zip.by_name(&so).unwrap().size(),
            std::fs::metadata(library_path()).unwrap().len()
        );
    }
    // The FMI 2.0 documentation keeps its FMI 2.0 wording (its FMU is byte-identical to before).
    let doc2 = xml::documentation_html(ctl::description());
    assert!(doc2.contains("FMI 2.0 Co-Simulation") && doc2.contains("GUID <code>"));
    assert!(!doc2.contains("Float64"));
}

// ---------------------------------------------------------------------------------------------
// Instantiation
// ---------------------------------------------------------------------------------------------

#[test]
fn every_registered_model_instantiates_by_its_token() {
    for entry in fmus::MODELS {
        let d = (entry.description)();
        let f = Fmu::with_token(&d.guid);
        // The independent variable reads the start time.
        assert_eq!(
            f.enter_init(0.25),
            OK,
            "{}: {:?}",
            d.model_name,
            f.logs.lock()
        );
        assert_eq!(f.get_ok(&[0]), [0.25]);
    }
}

#[test]
fn wrong_token_null_name_event_mode_and_model_exchange_get_null_and_a_log_line() {
    let logs = LogBuffer::default();
    let c = instantiate_raw(
        Some("bad"),
        Some("{00000000-0000-0000-0000-000000000000}"),
        false,
        &logs,
    );
    assert!(c.is_null());
    let msg = logs.lock().unwrap().last().cloned().unwrap();
    assert_eq!(msg.0, ERROR);
    assert!(
        msg.2.contains("instantiationToken") && msg.2.contains("ImpedanceController"),
        "{msg:?}"
    );

    let g = ctl::description().guid.clone();
    for (name, tok, event, want) in [
        (None, Some(g.as_str()), false, "instanceName"),
        (Some(""), Some(g.as_str()), false, "instanceName"),
        (Some("x"), None, false, "instantiationToken is NULL"),
        (Some("x"), Some(g.as_str()), true, "eventModeUsed"),
    ] {
        let logs = LogBuffer::default();
        assert!(instantiate_raw(name, tok, event, &logs).is_null(), "{want}");
        let l = logs.lock().unwrap();
        assert!(
            l.last().is_some_and(|m| m.2.contains(want)),
            "{want}: {l:?}"
        );
    }

    // No callback at all: still NULL, and no crash.
    let n = CString::new("nolog").unwrap();
    // SAFETY: valid strings; a NULL logger is allowed.
    let c = unsafe {
        (api().instantiate)(
            n.as_ptr(),
            n.as_ptr(),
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
        )
    };
    assert!(c.is_null());

    // Model Exchange is not provided.
    let logs = LogBuffer::default();
    let t = token();
    // SAFETY: valid strings and environment.
    let c = unsafe {
        (api().instantiate_me)(
            n.as_ptr(),
            t.as_ptr(),
            std::ptr::null(),
            false,
            false,
            (&logs as *const LogBuffer).cast_mut().cast(),
            Some(log_message),
        )
    };
    assert!(c.is_null());
    assert!(logs
        .lock()
        .unwrap()
        .last()
        .unwrap()
        .2
        .contains("Co-Simulation FMU only"));
    // Freeing NULL is a no-op.
    // SAFETY: NULL is allowed.
    unsafe { (api().free)(std::ptr::null_mut()) };
}

// ---------------------------------------------------------------------------------------------
// Arguments
// ---------------------------------------------------------------------------------------------

#[test]
fn null_instance_and_null_arrays_are_refused() {
    // SAFETY: NULL instance is checked first.
    assert_eq!(unsafe { (api().exit_init)(std::ptr::null_mut()) }, ERROR);
    let f = Fmu::ready(0.0);
    let mut out = [0.0; 2];
    let vrs = [ctl::U, ctl::U + 1];
    // SAFETY: NULL arrays with a nonzero length are refused before use.
    unsafe {
        assert_eq!(
            (api().get_f64)(f.c, std::ptr::null(), 2, out.as_mut_ptr(), 2),
            ERROR
        );
        assert!(f.last_log().contains("NULL"));
        assert_eq!(
            (api().get_f64)(f.c, vrs.as_ptr(), 2, std::ptr::null_mut(), 2),
            ERROR
        );
        assert_eq!(
            (api().set_f64)(f.c, vrs.as_ptr(), 2, std::ptr::null(), 2),
            ERROR
        );
        // nValues must equal the number of scalar references.
        assert_eq!(
            (api().get_f64)(f.c, vrs.as_ptr(), 2, out.as_mut_ptr(), 1),
            ERROR
        );
        assert!(f.last_log().contains("nValues"), "{}", f.last_log());
        // Zero-length requests are fine with NULL.
        assert_eq!(
            (api().get_f64)(f.c, std::ptr::null(), 0, std::ptr::null_mut(), 0),
            OK
        );
        let mut s: fmi3FMUState = std::ptr::null_mut();
        assert_eq!((api().get_state)(f.c, std::ptr::null_mut()), ERROR);
        assert_eq!((api().state_size)(f.c, s, std::ptr::null_mut()), ERROR);
        assert_eq!(f.get_state(&mut s), OK);
        assert_eq!((api().state_size)(f.c, s, std::ptr::null_mut()), ERROR);
        assert_eq!(f.free_state(&mut s), OK);
        let mut n = 0;
        assert_eq!((api().get_n_deps)(f.c, ctl::U, std::ptr::null_mut()), ERROR);
        assert_eq!((api().get_n_deps)(f.c, ctl::U, &mut n), OK);
        assert_eq!(
            (api().get_deps)(
                f.c,
                ctl::U,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                n
            ),
            ERROR
        );
    }
}

#[test]
fn unknown_references_other_types_and_time_are_handled() {
    let f = Fmu::ready(0.5);
    let n = ctl::description().variables.len() as Vr;
    assert_eq!(f.get(&[n + 1]).0, ERROR);
    assert!(f.last_log().contains("unknown"), "{}", f.last_log());
    assert_eq!(f.set(&[n + 1], &[1.0]), ERROR);
    // A Boolean read as Float64.
    assert_eq!(f.get(&[ctl::SATURATED]).0, ERROR);
    assert!(f.last_log().contains("fmi3GetBoolean"), "{}", f.last_log());
    let mut b = [true];
    // SAFETY: arrays of one element.
    assert_eq!(
        unsafe { (api().get_boolean)(f.c, &ctl::SATURATED, 1, b.as_mut_ptr(), 1) },
        OK
    );
    assert!(!b[0]);
    // SAFETY: arrays of one element; Booleans are outputs here, not writable.
    assert_eq!(
        unsafe { (api().set_boolean)(f.c, &ctl::SATURATED, 1, [true].as_ptr(), 1) },
        ERROR
    );
    // The types no variable has: an error with a log line for any reference, OK for none.
    let mut x32 = [0f32];
    // SAFETY: arrays of the given lengths.
    unsafe {
        assert_eq!((api().get_f32)(f.c, &ctl::U, 1, x32.as_mut_ptr(), 1), ERROR);
        assert!(
            f.last_log().contains("no Float32 variables"),
            "{}",
            f.last_log()
        );
        assert_eq!((api().set_i64)(f.c, &ctl::K, 1, [1i64].as_ptr(), 1), ERROR);
        assert!(
            f.last_log().contains("no Int64 variables"),
            "{}",
            f.last_log()
        );
        assert_eq!(
            (api().get_f32)(f.c, std::ptr::null(), 0, x32.as_mut_ptr(), 0),
            OK
        );
        let mut i = [0i32];
        assert_eq!((api().get_i32)(f.c, &ctl::U, 1, i.as_mut_ptr(), 1), ERROR);
    }
    // Value reference 0 is `time`: readable, never writable.
    assert_eq!(f.get_ok(&[0, ctl::T_F]), [0.5, 5.0]);
    assert_eq!(f.set(&[0], &[1.0]), ERROR);
    assert!(f.last_log().contains("time"));
    assert_eq!(
        f.step(0.5, 0.25).status,
        OK,
        "the sampled-data caution of a 0.25 s step is logged, and the step is OK"
    );
    assert!(
        f.last_log()
            .contains("sampled motor loop of joint 2 is unstable"),
        "{}",
        f.last_log()
    );
    assert_eq!(f.get_ok(&[0]), [0.75]);
}

#[test]
fn writes_to_outputs_and_fixed_parameters_after_initialization_are_refused() {
    let f = Fmu::new();
    assert_eq!(f.set(&[ctl::U], &[1.0]), ERROR, "an output");
    assert!(f.last_log().contains("computed by the FMU"));
    assert_eq!(
        f.set(&[ctl::K], &[1000.0]),
        OK,
        "fixed, before initialization"
    );
    assert_eq!(f.enter_init(0.0), OK);
    assert_eq!(f.exit_init(), OK);
    assert_eq!(
        f.set(&[ctl::K], &[900.0]),
        ERROR,
        "fixed, after initialization"
    );
    assert!(f.last_log().contains("fixed parameter"), "{}", f.last_log());
    assert_eq!(f.get_ok(&[ctl::K]), [1000.0]);
    assert_eq!(f.set(&[ctl::K_D], &[40.0]), OK, "tunable");
    assert_eq!(
        f.set(&[ctl::U_MAX, ctl::U], &[1.0, 1.0]),
        ERROR,
        "all or nothing"
    );
    assert_ne!(f.get_ok(&[ctl::U_MAX]), [1.0]);
}

#[test]
fn calls_in_the_wrong_state_are_refused_and_unsupported_modes_say_why() {
    let f = Fmu::new();
    assert_eq!(
        f.step(0.0, 0.001).status,
        ERROR,
        "doStep before initialization"
    );
    assert!(
        f.last_log().contains("not allowed in state Instantiated"),
        "{}",
        f.last_log()
    );
    assert_eq!(f.exit_init(), ERROR);
    assert_eq!(
        f.get(&[ctl::U]).0,
        ERROR,
        "outputs are not readable before initialization"
    );
    // SAFETY: live instance.
    unsafe {
        assert_eq!((api().enter_config)(f.c), ERROR);
        assert!(
            f.last_log().contains("structural parameters"),
            "{}",
            f.last_log()
        );
        assert_eq!((api().enter_event)(f.c), ERROR);
        assert!(f.last_log().contains("Event Mode"), "{}", f.last_log());
        assert_eq!((api().enter_step)(f.c), ERROR);
        assert_eq!((api().terminate)(f.c), ERROR, "terminate before stepping");
    }
    assert_eq!(f.enter_init(0.0), OK);
    assert_eq!(f.enter_init(0.0), ERROR, "twice");
    assert_eq!(
        f.step(0.0, 0.001).status,
        ERROR,
        "doStep in initialization mode"
    );
    assert_eq!(f.exit_init(), OK);
    assert_ne!(f.step(0.0, 0.001).status, ERROR);
    // SAFETY: live instance.
    unsafe {
        assert_eq!((api().terminate)(f.c), OK);
        assert_eq!(f.step(0.001, 0.001).status, ERROR, "doStep after terminate");
        assert_eq!(
            f.get(&[ctl::U]).0,
            OK,
            "outputs stay readable when terminated"
        );
        assert_eq!((api().reset)(f.c), OK);
    }
    assert_eq!(f.enter_init(0.0), OK, "reset returns to Instantiated");
    // Adjoint derivatives are declared unsupported (providesAdjointDerivatives is false).
    assert_eq!(f.exit_init(), OK);
    let mut out = [0.0];
    // SAFETY: arrays of one element.
    let s = unsafe {
        (api().adjoint)(
            f.c,
            &ctl::U,
            1,
            &ctl::THETA,
            1,
            [1.0].as_ptr(),
            1,
            out.as_mut_ptr(),
            1,
        )
    };
    assert_eq!(s, ERROR);
    assert!(f.last_log().contains("providesAdjointDerivatives"));
}

#[test]
fn do_step_at_the_wrong_point_or_with_a_bad_size_is_refused_and_sizes_may_vary() {
    let f = Fmu::ready(1.0);
    for h in [0.0, -0.001, f64::NAN, f64::INFINITY] {
        let s = f.step(1.0, h);
        assert_eq!(s.status, ERROR, "h = {h}");
        assert!(f.last_log().contains("positive and finite"));
        assert_eq!(s.last, 1.0, "lastSuccessfulTime is the current point");
        assert!(!s.terminate && !s.event && !s.early);
    }
    for t in [0.999, 1.001, f64::NAN] {
        assert_eq!(f.step(t, 0.001).status, ERROR, "t = {t}");
    }
    assert!(
        f.last_log().contains("the FMU is at t = 1"),
        "{}",
        f.last_log()
    );
    let mut t = 1.0;
    for h in [0.001, 0.0005, 0.002, 0.001] {
        let s = f.step(t, h);
        assert_ne!(s.status, ERROR);
        t += h;
        assert_eq!(s.last, t);
        assert!(!s.event && !s.terminate && !s.early);
    }
    // t0 + n h within the tolerance is accepted.
    assert_ne!(f.step(1.0 + 0.0045 + 1e-13, 0.001).status, ERROR);
    // NULL out-arguments are refused.
    // SAFETY: NULL out-pointers are checked.
    let s = unsafe {
        (api().do_step)(
            f.c,
            1.0055,
            0.001,
            true,
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
        )
    };
    assert_eq!(s, ERROR);
    assert!(f.last_log().contains("out-argument"));
    // A stop time passed at initialization is enforced.
    let g = Fmu::new();
    // SAFETY: live instance.
    assert_eq!(
        unsafe { (api().enter_init)(g.c, false, 0.0, 0.0, true, 0.002) },
        OK
    );
    assert_eq!(g.exit_init(), OK);
    assert_ne!(g.step(0.0, 0.002).status, ERROR);
    assert_eq!(g.step(0.002, 0.001).status, ERROR);
    assert!(g.last_log().contains("stopTime"));
}

#[test]
fn non_finite_inputs_get_an_error_and_never_a_non_finite_torque() {
    let f = Fmu::ready(0.0);
    let x = Rng(7).inputs();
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
    assert_eq!(f.set(&[ctl::K_D], &[f64::NAN]), ERROR);
    assert_eq!(
        f.directional(&[ctl::U], &[ctl::THETA], &[f64::NAN]).0,
        ERROR
    );
    // Finite but absurd inputs: a finite u or a refusal, never a non-finite u.
    assert_eq!(f.set(&[ctl::DTHETA], &[1e300]), OK);
    let (s, v) = f.get(&[ctl::U, ctl::U + 1]);
    if s == OK {
        assert!(v.iter().all(|u| u.is_finite()), "{v:?}");
    } else {
        assert_eq!(s, ERROR);
    }
}

#[test]
fn debug_logging_filters_categories_but_not_errors() {
    let f = Fmu::new();
    let cats = [CString::new("logCalls").unwrap()];
    let ptrs: Vec<fmi3String> = cats.iter().map(|c| c.as_ptr()).collect();
    // SAFETY: an array of one string.
    assert_eq!(
        unsafe { (api().set_debug_logging)(f.c, true, 1, ptrs.as_ptr()) },
        OK
    );
    assert_eq!(f.enter_init(0.0), OK);
    assert!(
        f.last_log().contains("fmi3EnterInitializationMode: Ok"),
        "{}",
        f.last_log()
    );
    let bad = [CString::new("logNothing").unwrap()];
    let ptrs: Vec<fmi3String> = bad.iter().map(|c| c.as_ptr()).collect();
    // SAFETY: an array of one string.
    assert_eq!(
        unsafe { (api().set_debug_logging)(f.c, false, 1, ptrs.as_ptr()) },
        ERROR
    );
    assert!(f.last_log().contains("not declared"));
    // SAFETY: no categories.
    assert_eq!(
        unsafe { (api().set_debug_logging)(f.c, false, 0, std::ptr::null()) },
        OK
    );
    let n = f.logs.lock().unwrap().len();
    assert_eq!(f.exit_init(), OK);
    assert_eq!(f.logs.lock().unwrap().len(), n, "logging off: no call log");
    assert_eq!(f.set(&[ctl::U], &[0.0]), ERROR);
    assert_eq!(
        f.logs.lock().unwrap().len(),
        n + 1,
        "errors are logged anyway"
    );
}

// ---------------------------------------------------------------------------------------------
// Values: the same u as the FMI 2.0 controller, instances, state, derivatives
// ---------------------------------------------------------------------------------------------

/// The FMI 2.0 controller of the same library, for the comparison.
struct Fmi2 {
    c: *mut c_void,
    lib: &'static Library,
}

impl Fmi2 {
    fn ready(t0: f64) -> Fmi2 {
        use fmi_sys::fmi2::*;
        let lib = &api().lib;
        let name = CString::new(unique_name("fmi2")).unwrap();
        let g = token();
        static CB: OnceLock<usize> = OnceLock::new();
        // The callbacks must outlive the instance: one leaked struct for the process.
        let cb = *CB.get_or_init(|| {
            Box::into_raw(Box::new(fmi2CallbackFunctions {
                logger: None,
                allocateMemory: None,
                freeMemory: None,
                stepFinished: None,
                componentEnvironment: std::ptr::null_mut(),
            })) as usize
        }) as *const fmi2CallbackFunctions;
        // SAFETY: FMI 2.0 functions of this library with their standard signatures; valid
        // arguments.
        unsafe {
            let inst: libloading::Symbol<
                unsafe extern "C" fn(
                    fmi2String,
                    fmi2Type,
                    fmi2String,
                    fmi2String,
                    *const fmi2CallbackFunctions,
                    fmi2Boolean,
                    fmi2Boolean,
                ) -> fmi2Component,
            > = lib.get(b"fmi2Instantiate\0").unwrap();
            let c = inst(
                name.as_ptr(),
                fmi2Type_fmi2CoSimulation,
                g.as_ptr(),
                std::ptr::null(),
                cb,
                0,
                0,
            );
            assert!(!c.is_null());
            let setup: libloading::Symbol<
                unsafe extern "C" fn(fmi2Component, i32, f64, f64, i32, f64) -> fmi2Status,
            > = lib.get(b"fmi2SetupExperiment\0").unwrap();
            assert_eq!(setup(c, 0, 0.0, t0, 0, 0.0), 0);
            let call: libloading::Symbol<unsafe extern "C" fn(fmi2Component) -> fmi2Status> =
                lib.get(b"fmi2EnterInitializationMode\0").unwrap();
            assert_eq!(call(c), 0);
            let call: libloading::Symbol<unsafe extern "C" fn(fmi2Component) -> fmi2Status> =
                lib.get(b"fmi2ExitInitializationMode\0").unwrap();
            assert_eq!(call(c), 0);
            Fmi2 { c, lib }
        }
    }

    fn set(&self, vrs: &[Vr], xs: &[f64]) {
        // SAFETY: fmi2SetReal with arrays of the given length.
        unsafe {
            let f: libloading::Symbol<
                unsafe extern "C" fn(*mut c_void, *const u32, usize, *const f64) -> i32,
            > = self.lib.get(b"fmi2SetReal\0").unwrap();
            assert_eq!(f(self.c, vrs.as_ptr(), vrs.len(), xs.as_ptr()), 0);
        }
    }

    fn get(&self, vrs: &[Vr]) -> Vec<f64> {
        let mut out = vec![f64::NAN; vrs.len()];
        // SAFETY: fmi2GetReal with arrays of the given length.
        unsafe {
            let f: libloading::Symbol<
                unsafe extern "C" fn(*mut c_void, *const u32, usize, *mut f64) -> i32,
            > = self.lib.get(b"fmi2GetReal\0").unwrap();
            assert_eq!(f(self.c, vrs.as_ptr(), vrs.len(), out.as_mut_ptr()), 0);
        }
        out
    }

    fn step(&self, t: f64, h: f64) -> i32 {
        // SAFETY: fmi2DoStep on a live instance.
        unsafe {
            let f: libloading::Symbol<unsafe extern "C" fn(*mut c_void, f64, f64, i32) -> i32> =
                self.lib.get(b"fmi2DoStep\0").unwrap();
            f(self.c, t, h, 1)
        }
    }
}

impl Drop for Fmi2 {
    fn drop(&mut self) {
        // SAFETY: freed once.
        unsafe {
            let f: libloading::Symbol<unsafe extern "C" fn(*mut c_void)> =
                self.lib.get(b"fmi2FreeInstance\0").unwrap();
            f(self.c);
        }
    }
}

#[test]
fn fmi3_controller_gives_the_fmi2_controllers_outputs_at_random_inputs() {
    let outs = real_outputs();
    let inputs: Vec<Vr> = ctl::INPUTS.collect();
    let mut rng = Rng(42);
    let mut compared = 0;
    for _ in 0..100 {
        let t0 = rng.range(0.0, 6.0);
        let (a, b) = (Fmu::ready(t0), Fmi2::ready(t0));
        let mut t = t0;
        // A few steps too, so that the internal time and any state advance alike.
        for _ in 0..3 {
            let x = rng.inputs().to_array();
            assert_eq!(a.set(&inputs, &x), OK);
            b.set(&inputs, &x);
            let (u3, u2) = (a.get_ok(&outs), b.get(&outs));
            for (p, q) in u3.iter().zip(&u2) {
                assert_eq!(p.to_bits(), q.to_bits(), "FMI 3.0 {u3:?} vs FMI 2.0 {u2:?}");
            }
            compared += 1;
            let h = rng.range(1e-4, 2e-3);
            assert_ne!(a.step(t, h).status, ERROR);
            assert!(b.step(t, h) <= 1, "fmi2DoStep");
            t += h;
        }
    }
    println!("FMI 3.0 vs FMI 2.0 controller: {compared} points, every output bit-identical");
}

#[test]
fn two_instances_do_not_interfere() {
    let a = Fmu::ready(0.0);
    let b = Fmu::ready(2.0);
    let mut rng = Rng(3);
    let (xa, xb) = (rng.inputs(), rng.inputs());
    assert_eq!(a.set_inputs(&xa), OK);
    let ua = a.u();
    assert_eq!(b.set_inputs(&xb), OK);
    assert_eq!(b.set(&[ctl::K_D], &[10.0]), OK);
    assert_ne!(b.step(2.0, 0.001).status, ERROR);
    assert_eq!(a.u(), ua, "b's inputs, parameters and steps do not reach a");
    assert_eq!(a.get_ok(&[ctl::K_D, 0]), [35.0, 0.0]);
    assert_eq!(b.get_ok(&[0]), [2.001]);
    // Each logs into its own environment.
    assert_eq!(a.set(&[ctl::U], &[0.0]), ERROR);
    assert!(b
        .logs
        .lock()
        .unwrap()
        .iter()
        .all(|(_, _, m)| !m.contains("cannot set `u[1]`")));
}

fn run(f: &Fmu, t: &mut f64, n: usize, rng: &mut Rng) -> Vec<u64> {
    let outs = real_outputs();
    let mut trace = Vec::new();
    for _ in 0..n {
        assert_eq!(f.set_inputs(&rng.inputs()), OK);
        trace.extend(f.get_ok(&outs).iter().map(|x| x.to_bits()));
        assert_ne!(f.step(*t, 0.0005).status, ERROR);
        *t += 0.0005;
    }
    trace
}

#[test]
fn fmu_state_get_set_and_serialization_restore_exactly() {
    let a = Fmu::ready(0.0);
    let mut t = 0.0;
    run(&a, &mut t, 40, &mut Rng(1));
    assert_eq!(a.set(&[ctl::K_D], &[40.0]), OK);
    let t_saved = t;
    let mut s: fmi3FMUState = std::ptr::null_mut();
    assert_eq!(a.get_state(&mut s), OK);
    assert!(!s.is_null());
    let first = run(&a, &mut t, 30, &mut Rng(2));
    assert_eq!(a.set(&[ctl::K_D], &[30.0]), OK);
    assert_eq!(a.set_state(s), OK);
    assert_eq!(
        a.get_ok(&[ctl::K_D, 0]),
        [40.0, t_saved],
        "parameters and time restored"
    );
    let mut t = t_saved;
    assert_eq!(run(&a, &mut t, 30, &mut Rng(2)), first);

    // Serialized into another instance.
    let mut size = 0;
    // SAFETY: valid state and buffers of the sizes given.
    let bytes = unsafe {
        assert_eq!((api().state_size)(a.c, s, &mut size), OK);
        let mut bytes = vec![0u8; size];
        assert_eq!(
            (api().serialize)(a.c, s, bytes.as_mut_ptr(), size - 1),
            ERROR
        );
        assert_eq!((api().serialize)(a.c, s, bytes.as_mut_ptr(), size), OK);
        bytes
    };
    let b = Fmu::ready(0.0);
    let mut sb: fmi3FMUState = std::ptr::null_mut();
    // SAFETY: a buffer of `size` bytes.
    assert_eq!(
        unsafe { (api().deserialize)(b.c, bytes.as_ptr(), size, &mut sb) },
        OK
    );
    assert_eq!(b.set_state(sb), OK);
    assert_eq!(a.set_state(s), OK);
    let (mut ta, mut tb) = (t_saved, t_saved);
    assert_eq!(
        run(&a, &mut ta, 30, &mut Rng(9)),
        run(&b, &mut tb, 30, &mut Rng(9))
    );
    // Corrupt, truncated, foreign or FMI 2.0 images are refused, the instance untouched.
    let before = b.get_ok(&[ctl::V, 0]);
    let mut fmi2_image = bytes.clone();
    fmi2_image[..8].copy_from_slice(b"FJFMU2S1");
    for bad in [
        fmi2_image,
        bytes[..size / 2].to_vec(),
        [bytes.as_slice(), &[0]].concat(),
        {
            let mut x = bytes.clone();
            x[15] ^= 0x20; // inside the token
            x
        },
    ] {
        let mut sx: fmi3FMUState = std::ptr::null_mut();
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
    assert_eq!(b.get_ok(&[ctl::V, 0]), before);
    assert_eq!(a.free_state(&mut s), OK);
    assert!(s.is_null());
    assert_eq!(b.free_state(&mut sb), OK);
    let mut null: fmi3FMUState = std::ptr::null_mut();
    assert_eq!(a.free_state(&mut null), OK, "freeing NULL is a no-op");
}

/// An instance pointer is used only while this library's instantiation of the same FMI version
/// made it and it has not been freed: a call after fmi3FreeInstance, a second free, an FMI 2.0
/// instance in an FMI 3.0 call, and a pointer that is no instance get Error (a free does
/// nothing), never a crash.
#[test]
fn freed_foreign_and_other_version_instances_are_refused() {
    let f = Fmu::ready(0.0);
    // SAFETY: the library checks instance pointers before it uses them: that is what is tested.
    unsafe { (api().free)(f.c) };
    assert_eq!(f.step(0.0, 0.001).status, ERROR, "a call after the free");
    assert_eq!(f.exit_init(), ERROR);
    // SAFETY: as above; `f`'s drop frees it a third time.
    unsafe { (api().free)(f.c) };

    let two = Fmi2::ready(0.0);
    let mut local = [0u64; 16];
    let foreign = local.as_mut_ptr().cast::<c_void>();
    for c in [two.c, foreign] {
        let (mut event, mut terminate, mut early, mut last) = (false, false, false, 0.0);
        // SAFETY: as above; four valid out-pointers.
        unsafe {
            assert_eq!(
                (api().do_step)(
                    c,
                    0.0,
                    0.001,
                    true,
                    &mut event,
                    &mut terminate,
                    &mut early,
                    &mut last
                ),
                ERROR
            );
            (api().free)(c);
        }
    }
    assert_eq!(
        local, [0; 16],
        "nothing was written through the foreign pointer"
    );
    assert_eq!(two.step(0.0, 0.001), 0, "the FMI 2.0 instance is untouched");
}

/// As in FMI 2.0: the state where the address of its variable belongs, a pointer that is no
/// state, and a freed state get an error and a log line, and are never dereferenced.
#[test]
fn misused_fmu_states_get_an_error_and_never_a_crash() {
    let f = Fmu::ready(0.0);
    let mut s: fmi3FMUState = std::ptr::null_mut();
    assert_eq!(f.get_state(&mut s), OK);
    let as_slot = s.cast::<fmi3FMUState>();
    // SAFETY: the library checks these pointers before it uses them: that is what is tested.
    assert_eq!(unsafe { (api().get_state)(f.c, as_slot) }, ERROR);
    assert!(
        f.last_log().contains("not to the variable holding one"),
        "{}",
        f.last_log()
    );
    assert_eq!(f.set_state(s), OK, "the state is still alive and whole");

    let mut local = [0u64; 8];
    let foreign: fmi3FMUState = local.as_mut_ptr().cast::<c_void>();
    assert_eq!(f.set_state(foreign), ERROR);
    assert!(f.last_log().contains("still alive"), "{}", f.last_log());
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
    assert_eq!(f.step(0.0, 0.001).status, OK, "and the instance goes on");
}

#[test]
fn fmu_state_is_refused_where_the_capability_is_not_declared() {
    let hil = fmus::by_identifier("FlexibleJointArmHIL").unwrap();
    let d = (hil.description)();
    assert!(!d.capabilities.can_get_and_set_fmu_state);
    let f = Fmu::with_token(&d.guid);
    let mut s: fmi3FMUState = std::ptr::null_mut();
    assert_eq!(f.get_state(&mut s), ERROR);
    assert!(
        f.last_log().contains("canGetAndSetFMUState"),
        "{}",
        f.last_log()
    );
    assert!(s.is_null());
}

#[test]
fn a_failed_initialization_says_where_the_instance_is_in_fmi3_words() {
    // FlexibleJointArmHIL with its default, empty key_file: refused at the exit from
    // initialization, which leaves the instance initializing; the master hears so, in FMI 3.0's
    // calls, and hears why its Terminate that follows is refused.
    let hil = fmus::by_identifier("FlexibleJointArmHIL").unwrap();
    let f = Fmu::with_token(&(hil.description)().guid);
    assert_eq!(f.enter_init(0.0), OK);
    assert_eq!(f.exit_init(), ERROR);
    let why = f.last_log();
    for words in [
        "key_file is empty",
        "stays in initialization mode",
        "fmi3Reset",
    ] {
        assert!(why.contains(words), "{why}");
    }
    assert!(!why.contains("fmi2"), "{why}");
    // SAFETY: live instance.
    assert_eq!(unsafe { (api().terminate)(f.c) }, ERROR);
    let why = f.last_log();
    assert!(
        why.contains("fmi3Terminate")
            && why.contains("still initializing")
            && !why.contains("fmi2"),
        "{why}"
    );
}

#[test]
fn directional_derivatives_equal_finite_differences_and_the_declared_dependencies() {
    let desc = ctl::description();
    let outs = real_outputs();
    let inputs: Vec<Vr> = ctl::INPUTS.collect();
    let mut rng = Rng(11);
    let mut worst: f64 = 0.0;
    for _ in 0..10 {
        let f = Fmu::ready(rng.range(0.0, 5.0));
        let x = rng.inputs();
        assert_eq!(f.set_inputs(&x), OK);
        let base = x.to_array();
        for (k, &known) in inputs.iter().enumerate() {
            let (s, ad) = f.directional(&outs, &[known], &[1.0]);
            assert_eq!(s, OK);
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
                let name = |vr| &desc.variable(vr).unwrap().name;
                assert!(
                    err < 1e-5,
                    "d {} / d {}: AD {} vs FD {fd}",
                    name(out),
                    name(known),
                    ad[j]
                );
                let deps = desc.variable(out).unwrap().depends_on.as_ref().unwrap();
                if !deps.contains(&known) {
                    assert_eq!(
                        ad[j],
                        0.0,
                        "{} must not depend on {}",
                        name(out),
                        name(known)
                    );
                }
            }
        }
        // The dependencies the C API reports are the model description's.
        for &out in &outs {
            let mut n = usize::MAX;
            // SAFETY: live instance and out pointer.
            assert_eq!(unsafe { (api().get_n_deps)(f.c, out, &mut n) }, OK);
            let (mut ed, mut ind, mut ei) = (vec![9; n], vec![0; n], vec![9; n]);
            let mut kinds = vec![0; n];
            // SAFETY: four arrays of n elements.
            let s = unsafe {
                (api().get_deps)(
                    f.c,
                    out,
                    ed.as_mut_ptr(),
                    ind.as_mut_ptr(),
                    ei.as_mut_ptr(),
                    kinds.as_mut_ptr(),
                    n,
                )
            };
            assert_eq!(s, OK);
            assert_eq!(
                &ind,
                desc.variable(out).unwrap().depends_on.as_ref().unwrap()
            );
            assert!(ed.iter().chain(&ei).all(|&e| e == 0));
            assert!(kinds.iter().all(|&k| k == fmi3DependencyKind_fmi3Dependent));
        }
    }
    println!(
        "FMI 3.0 directional derivatives vs central differences: worst relative error {worst:e}"
    );
    let f = Fmu::ready(0.0);
    assert_eq!(
        f.directional(&[ctl::U], &[ctl::K], &[1.0]).0,
        ERROR,
        "a parameter as known"
    );
    assert_eq!(
        f.directional(&[ctl::THETA], &[ctl::THETA], &[1.0]).0,
        ERROR,
        "an input as unknown"
    );
    let mut out = [0.0];
    // SAFETY: arrays of the given sizes; nSeed must equal nKnowns.
    let s = unsafe {
        (api().directional)(
            f.c,
            &ctl::U,
            1,
            &ctl::THETA,
            1,
            [1.0, 2.0].as_ptr(),
            2,
            out.as_mut_ptr(),
            1,
        )
    };
    assert_eq!(s, ERROR);
    // Not an output: no dependencies to ask for.
    let mut n = 0;
    // SAFETY: live instance and out pointer.
    assert_eq!(
        unsafe { (api().get_n_deps)(f.c, ctl::THETA, &mut n) },
        ERROR
    );
    let plant = fmus::by_identifier("FlexibleJointArm").unwrap();
    let g = Fmu::with_token(&(plant.description)().guid);
    assert_eq!(g.enter_init(0.0), OK);
    assert_eq!(
        g.directional(&[1], &[1], &[1.0]).0,
        ERROR,
        "the plant declares none"
    );
    assert!(
        g.last_log().contains("providesDirectionalDerivative"),
        "{}",
        g.last_log()
    );
}

/// A refused fmi3SetFMUState changes nothing (docs/status-policy.md): an image with a valid header
/// and a corrupt model part is refused, and the instance goes on exactly as its twin that never
/// saw it.
#[test]
fn a_refused_fmu_state_leaves_the_plant_as_it_was() {
    let plant = fmus::by_identifier("FlexibleJointArm").unwrap();
    let token = (plant.description)().guid.clone();
    let [a, b] = [0, 1].map(|_| {
        let f = Fmu::with_token(&token);
        assert_eq!(f.enter_init(0.0), OK);
        assert_eq!(f.exit_init(), OK, "{:?}", f.logs.lock());
        f
    });
    let u = fmus::plant::U;
    let outputs: Vec<Vr> = (plant.description)().outputs().map(|v| v.vr).collect();
    let run = |n: usize, t: &mut f64| {
        for k in 0..n {
            let x = [0.3 * (k as f64 * 0.01).sin(), 0.1];
            for f in [&a, &b] {
                assert_eq!(f.set(&[u, u + 1], &x), OK);
                assert_eq!(f.step(*t, 0.001).status, OK);
            }
            *t += 0.001;
        }
    };
    let mut t = 0.0;
    run(40, &mut t);
    let mut s: fmi3FMUState = std::ptr::null_mut();
    assert_eq!(a.get_state(&mut s), OK);
    let mut size = 0;
    // SAFETY: a state of this instance and an out pointer.
    assert_eq!(unsafe { (api().state_size)(a.c, s, &mut size) }, OK);
    let mut bytes = vec![0u8; size];
    // SAFETY: a buffer of `size` bytes.
    assert_eq!(
        unsafe { (api().serialize)(a.c, s, bytes.as_mut_ptr(), size) },
        OK
    );
    run(10, &mut t);
    for x in bytes.iter_mut().rev().take(16) {
        *x = 0xff;
    }
    let mut bad: fmi3FMUState = std::ptr::null_mut();
    // SAFETY: a buffer of its length.
    let des = unsafe { (api().deserialize)(a.c, bytes.as_ptr(), size, &mut bad) };
    if des == OK {
        assert_eq!(a.set_state(bad), ERROR, "a corrupt plant state is refused");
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
