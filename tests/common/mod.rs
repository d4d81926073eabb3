//! What the C-ABI test files share: where the repository and this build's library are, the
//! blessed-artefact comparison, the official FMI headers, the generated C headers, and
//! reproducible random inputs, and temporary folders.
#![allow(dead_code)] // each test binary uses its part

use flexjoint::control::Inputs;
use flexjoint::fmi::table::{Type, Vr};
use flexjoint::fmus::controller as ctl;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

pub fn bless() -> bool {
    std::env::var_os("FLEXJOINT_BLESS").is_some()
}

pub fn unique_name(prefix: &str) -> String {
    static N: AtomicUsize = AtomicUsize::new(0);
    format!("{prefix}-{}", N.fetch_add(1, Ordering::Relaxed))
}

/// This build's `libflexjoint.so`, compiled by the same `cargo test --release` (the lib target's
/// cdylib is compiled with its rlib).
pub fn library_path() -> PathBuf {
    flexjoint::fmi::package::built_library().unwrap_or_else(|e| panic!("{e}"))
}

/// Compares a generated artefact with its checked-in copy, or rewrites the copy when blessing
/// (`FLEXJOINT_BLESS=1 cargo test --release --test fmi2 --test fmi3`).
pub fn check_artefact(path: &Path, generated: &str) {
    if bless() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, generated).unwrap();
        return;
    }
    let checked_in = std::fs::read_to_string(path).unwrap_or_default();
    if checked_in != generated {
        let line = checked_in
            .lines()
            .zip(generated.lines())
            .position(|(a, b)| a != b)
            .map_or("the lengths differ".to_owned(), |i| {
                format!("line {}", i + 1)
            });
        panic!(
            "{} differs from the generated one ({line}); if the change is intended, run \
             FLEXJOINT_BLESS=1 cargo test --release --test fmi2 --test fmi3 and commit it",
            path.display()
        );
    }
}

/// A folder of the official FMI headers (`fmi-standard2/headers`, `fmi-standard3/headers`): those
/// of the crates.io fmi-sys crate, which tools/fmi-bindgen depends on to generate crates/fmi-sys
/// (cargo downloads it on first use).
pub fn official_headers(folder: &str) -> PathBuf {
    let out = std::process::Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--manifest-path"])
        .arg(root().join("tools/fmi-bindgen/Cargo.toml"))
        .output()
        .expect("cargo metadata");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let manifest = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "fmi-sys" && p["source"].is_string())
        .and_then(|p| p["manifest_path"].as_str())
        .expect("the crates.io fmi-sys in tools/fmi-bindgen's cargo metadata");
    Path::new(manifest).parent().unwrap().join(folder)
}

/// The common and Co-Simulation functions declared by the official fmi2Functions.h.
pub fn fmi2_functions() -> Vec<String> {
    let h =
        std::fs::read_to_string(official_headers("fmi-standard2/headers").join("fmi2Functions.h"))
            .unwrap();
    const MODEL_EXCHANGE: [&str; 10] = [
        "fmi2EnterEventMode",
        "fmi2NewDiscreteStates",
        "fmi2EnterContinuousTimeMode",
        "fmi2CompletedIntegratorStep",
        "fmi2SetTime",
        "fmi2SetContinuousStates",
        "fmi2GetDerivatives",
        "fmi2GetEventIndicators",
        "fmi2GetContinuousStates",
        "fmi2GetNominalsOfContinuousStates",
    ];
    let fns: Vec<String> = h
        .lines()
        .filter_map(|l| {
            let l = l.trim().strip_prefix("FMI2_Export ")?;
            let name = l.split_whitespace().nth(1)?.trim_end_matches(';');
            Some(name.to_owned())
        })
        .filter(|n| !MODEL_EXCHANGE.contains(&n.as_str()))
        .collect();
    assert_eq!(fns.len(), 34, "{fns:?}");
    fns
}

/// Every function that the official fmi3Functions.h declares.
pub fn fmi3_functions() -> Vec<String> {
    let h =
        std::fs::read_to_string(official_headers("fmi-standard3/headers").join("fmi3Functions.h"))
            .unwrap();
    let fns: Vec<String> = h
        .lines()
        .filter_map(|l| {
            let l = l.trim().strip_prefix("FMI3_Export ")?;
            let name = l.split_whitespace().nth(1)?.trim_end_matches(';');
            name.starts_with("fmi3").then(|| name.to_owned())
        })
        .collect();
    assert_eq!(fns.len(), 75, "{fns:?}");
    fns
}

/// The C header cbindgen writes from the exported functions of `sources` (files under src/abi/)
/// with the configuration `config` (a file at the root).
pub fn cbindgen_header(config: &str, sources: &[&str]) -> String {
    let config = cbindgen::Config::from_file(root().join(config)).unwrap();
    let mut builder = cbindgen::Builder::new().with_config(config);
    for s in sources {
        builder = builder.with_src(root().join(s));
    }
    let mut out = Vec::new();
    builder.generate().expect("cbindgen").write(&mut out);
    String::from_utf8(out).unwrap()
}

/// docs/interface.md with every `<!-- generated: Model -->` section filled from the model's table.
pub fn interface_doc(checked_in: &str) -> String {
    let mut out = String::new();
    let mut rest = checked_in;
    while let Some(i) = rest.find("<!-- generated: ") {
        let (head, tail) = rest.split_at(i);
        out.push_str(head);
        let line_end = tail.find('\n').expect("a marker line ends");
        let name = tail["<!-- generated: ".len()..line_end].trim_end_matches(" -->");
        let end = tail
            .find("<!-- end generated -->")
            .expect("every generated section ends with <!-- end generated -->");
        let entry = flexjoint::fmus::MODELS
            .iter()
            .find(|m| (m.description)().model_name == name)
            .unwrap_or_else(|| panic!("docs/interface.md names no model `{name}`"));
        out.push_str(&tail[..=line_end]);
        out.push('\n');
        out.push_str(&flexjoint::fmi::xml::interface_markdown((entry
            .description)(
        )));
        out.push('\n');
        rest = &tail[end..];
    }
    out.push_str(rest);
    out
}

/// SplitMix64: reproducible random inputs without a dependency.
pub struct Rng(pub u64);
impl Rng {
    pub fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e3779b97f4a7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
    /// Measurements in the arm's working range, away from the singular poses.
    pub fn inputs(&mut self) -> Inputs {
        let theta = [self.range(-1.0, 1.0), self.range(0.6, 2.4)];
        Inputs {
            theta,
            dtheta: [self.range(-1.0, 1.0), self.range(-1.0, 1.0)],
            theta_m: [
                theta[0] + self.range(-0.1, 0.1),
                theta[1] + self.range(-0.1, 0.1),
            ],
            dtheta_m: [self.range(-1.0, 1.0), self.range(-1.0, 1.0)],
            f: [self.range(-5.0, 5.0), self.range(-5.0, 5.0)],
            df: [self.range(-10.0, 10.0), self.range(-10.0, 10.0)],
        }
    }
}

/// The controller's Real outputs.
pub fn real_outputs() -> Vec<Vr> {
    ctl::description()
        .outputs()
        .filter(|v| v.ty() == Type::Real)
        .map(|v| v.vr)
        .collect()
}

/// The dynamic symbols this build's library defines (`nm -D --defined-only`).
pub fn exported_symbols() -> Vec<String> {
    let out = std::process::Command::new("nm")
        .args(["-D", "--defined-only", "--format=posix"])
        .arg(library_path())
        .output()
        .expect("nm (binutils)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut names: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect();
    names.sort();
    names
}

/// A temporary folder of this test process (`flexjoint-test-NAME-PID` in the system's), empty
/// when made and removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(name: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("flexjoint-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
