//! Packaging: `fmu/<modelIdentifier>.fmu` (FMI 2.0) and `fmu/fmi3/<modelIdentifier>.fmu`
//! (FMI 3.0) for every model of a list (`crate::fmus::MODELS`), each holding its `modelDescription.xml`, a copy of
//! the one shared library renamed to the model identifier (under the version's platform folder:
//! `binaries/linux64/` or `binaries/x86_64-linux/`), and `documentation/index.html`.

use super::model::ModelEntry;
use super::xml;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PackageError {
    #[error("{0}")]
    Library(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Zip {
        path: PathBuf,
        source: zip::result::ZipError,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PackageError + '_ {
    move |source| PackageError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The platform folder and library suffix of FMI 2.0 binaries for this build.
pub fn platform() -> (&'static str, &'static str) {
    if cfg!(all(target_os = "linux", target_pointer_width = "64")) {
        ("linux64", "so")
    } else if cfg!(all(target_os = "windows", target_pointer_width = "64")) {
        ("win64", "dll")
    } else if cfg!(target_os = "macos") {
        ("darwin64", "dylib")
    } else {
        ("linux32", "so")
    }
}

/// The shared library cargo built with the running executable, checked to be at least as new
/// as the Rust library it was compiled with.
///
/// cargo compiles the lib target's crate types (rlib for the binary, cdylib for the FMUs) in one
/// rustc run into `target/release/deps/`, and copies them up to `target/release/` only for
/// `cargo build` and `cargo run`, not for the dependencies of `cargo test`. So the newest of
/// `libflexjoint.so` beside the executable and in its `deps/` is this build's (a test or bench
/// executable lives in `deps/` itself). A missing or older cdylib means it came from another
/// command, and the message says how to rebuild it.
pub fn built_library() -> Result<PathBuf, PackageError> {
    let exe = std::env::current_exe().map_err(|e| PackageError::Library(e.to_string()))?;
    let dir = exe
        .parent()
        .ok_or_else(|| PackageError::Library("the executable has no folder".into()))?;
    let (_, ext) = platform();
    let name = format!("libflexjoint.{ext}");
    let fix = "run `cargo build --release --lib`, then `cargo run --release -- fmu` again";
    let modified = |p: &Path| fs::metadata(p).and_then(|m| m.modified()).ok();
    let (lib, lib_time) = [dir.join(&name), dir.join("deps").join(&name)]
        .into_iter()
        .filter_map(|p| modified(&p).map(|t| (p, t)))
        .max_by_key(|(_, t)| *t)
        .ok_or_else(|| PackageError::Library(format!("no {name} in {}; {fix}", dir.display())))?;
    let rlib = dir.join("libflexjoint.rlib");
    if let Some(rlib_time) = modified(&rlib) {
        if lib_time < rlib_time {
            return Err(PackageError::Library(format!(
                "{} is older than {}: it may not hold this build's models; {fix}",
                lib.display(),
                rlib.display()
            )));
        }
    }
    Ok(lib)
}

/// The platform tuple of FMI 3.0 binaries for this build (FMI 3.0 section 2.5.1.1:
/// `<architecture>-<operating system>`) and the library suffix.
pub fn fmi3_platform() -> (&'static str, &'static str) {
    let arch = if cfg!(target_arch = "x86_64") {
        "x86_64"
    } else if cfg!(target_arch = "aarch64") {
        "aarch64"
    } else if cfg!(target_arch = "x86") {
        "x86"
    } else {
        "unknown"
    };
    let (os, ext) = if cfg!(target_os = "windows") {
        ("windows", "dll")
    } else if cfg!(target_os = "macos") {
        ("darwin", "dylib")
    } else {
        ("linux", "so")
    };
    match (arch, os) {
        ("x86_64", "linux") => ("x86_64-linux", ext),
        ("aarch64", "linux") => ("aarch64-linux", ext),
        ("x86_64", "windows") => ("x86_64-windows", ext),
        ("x86_64", "darwin") => ("x86_64-darwin", ext),
        ("aarch64", "darwin") => ("aarch64-darwin", ext),
        ("x86", "linux") => ("x86-linux", ext),
        _ => ("unknown", ext),
    }
}

/// The FMI version an FMU is packaged for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiVersion {
    Fmi2,
    Fmi3,
}

/// Writes one model's FMI 2.0 FMU into `out_dir` from the shared library `lib`.
pub fn write_fmu(entry: &ModelEntry, lib: &Path, out_dir: &Path) -> Result<PathBuf, PackageError> {
    write_fmu_version(entry, lib, out_dir, FmiVersion::Fmi2)
}

/// Writes one model's FMI 3.0 FMU into `out_dir` (`fmu/fmi3/` for `write_all`).
pub fn write_fmu3(entry: &ModelEntry, lib: &Path, out_dir: &Path) -> Result<PathBuf, PackageError> {
    write_fmu_version(entry, lib, out_dir, FmiVersion::Fmi3)
}

fn write_fmu_version(
    entry: &ModelEntry,
    lib: &Path,
    out_dir: &Path,
    version: FmiVersion,
) -> Result<PathBuf, PackageError> {
    let desc = (entry.description)();
    fs::create_dir_all(out_dir).map_err(io(out_dir))?;
    let path = out_dir.join(format!("{}.fmu", desc.model_identifier));
    let binary = fs::read(lib).map_err(io(lib))?;
    let file = fs::File::create(&path).map_err(io(&path))?;
    let zip_err = |source| PackageError::Zip {
        path: path.clone(),
        source,
    };
    let mut zip = zip::ZipWriter::new(file);
    // A fixed timestamp keeps the archive reproducible.
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .last_modified_time(zip::DateTime::default());
    let (platform, ext, md, doc) = match version {
        FmiVersion::Fmi2 => {
            let (p, e) = platform();
            (
                p,
                e,
                xml::fmi2_model_description(desc),
                xml::documentation_html(desc),
            )
        }
        FmiVersion::Fmi3 => {
            let (p, e) = fmi3_platform();
            (
                p,
                e,
                xml::fmi3_model_description(desc),
                xml::fmi3_documentation_html(desc),
            )
        }
    };
    let files: [(String, &[u8]); 3] = [
        ("modelDescription.xml".into(), md.as_bytes()),
        (
            format!("binaries/{platform}/{}.{ext}", desc.model_identifier),
            &binary,
        ),
        ("documentation/index.html".into(), doc.as_bytes()),
    ];
    for (name, data) in files {
        let opts = if name.starts_with("binaries/") {
            // The binary is stored, not deflated (FMI allows both): an importer then unpacks it
            // by copying, which takes a few milliseconds against 20 to 30 for inflating it
            // (measured, issue 28), for an archive of 6.5 rather than 2.4 MB.
            opts.compression_method(zip::CompressionMethod::Stored)
                .unix_permissions(0o755)
        } else {
            opts.unix_permissions(0o644)
        };
        zip.start_file(name, opts).map_err(zip_err)?;
        zip.write_all(data).map_err(io(&path))?;
    }
    zip.finish().map_err(zip_err)?;
    Ok(path)
}

/// Every model of `models` into `out_dir` (`fmu/` for `cargo run --release -- fmu`): the FMI 2.0
/// FMUs there, the FMI 3.0 ones in `out_dir/fmi3/`.
pub fn write_all(models: &[ModelEntry], out_dir: &Path) -> Result<Vec<PathBuf>, PackageError> {
    let lib = built_library()?;
    let fmi3_dir = out_dir.join("fmi3");
    let mut written = Vec::with_capacity(2 * models.len());
    for m in models {
        written.push(write_fmu(m, &lib, out_dir)?);
    }
    for m in models {
        written.push(write_fmu3(m, &lib, &fmi3_dir)?);
    }
    Ok(written)
}
