//! Nothing to build: this script exists so that cargo counts the root manifest's
//! [build-dependencies] (syn's features shared with the Python extension; see Cargo.toml).
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
}
