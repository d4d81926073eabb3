fn main() {
    // Only the FMI 2.0 logger needs C; the bindings are checked in (see src/lib.rs).
    if std::env::var_os("CARGO_FEATURE_FMI2").is_some() {
        println!("cargo:rerun-if-changed=src/fmi2/logger.c");
        cc::Build::new()
            .file("src/fmi2/logger.c")
            .warnings(true)
            .compile("flexjoint_fmi2_logger");
    }
}
