//! Raw FMI 2.0 and 3.0 bindings, API-compatible with the crates.io `fmi-sys` 0.6.0 that the `fmi`
//! importer crate depends on. The root `Cargo.toml` puts this crate in its place through
//! `[patch.crates-io]`.
//!
//! Why: `fmi-sys` runs bindgen in its build script, and bindgen needs libclang, which a new
//! machine does not have. The bindings here are the very output of that build script (the same
//! bindgen version, options and official FMI headers), generated once by `tools/fmi-bindgen` and
//! checked in; CI regenerates them and fails on any difference. So the official headers stay the
//! source of truth, and a user's build needs only a C compiler (for the FMI 2.0 logger).
//!
//! Regenerate after a header or bindgen change: `cargo run --manifest-path tools/fmi-bindgen/Cargo.toml`.

#[cfg(feature = "fmi2")]
pub mod fmi2;
#[cfg(feature = "fmi3")]
pub mod fmi3;
#[cfg(feature = "ls-bus")]
pub mod ls_bus;
