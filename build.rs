//! Link the embedded Python so that the binary finds the same libpython it was built against,
//! and pack the binary's relative relocations where the C library can load them packed.
fn main() {
    pyo3_build_config::add_libpython_rpath_link_args();
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=TRACEKIT_NO_PACKED_RELOCS");
    if std::env::var_os("TRACEKIT_NO_PACKED_RELOCS").is_none() && packed_relocations_load() {
        // The binary has some 140,000 relative relocations (it links Rerun, Arrow, ONNX
        // Runtime's bindings, ...), which the dynamic loader applies at every start: 9.6 ms of
        // a `tracekit --version`, 6.6 ms packed (DT_RELR), a tenth of a short conversion.
        println!("cargo:rustc-link-arg-bins=-Wl,-z,pack-relative-relocs");
    }
}

/// Whether a binary with packed relative relocations (DT_RELR) runs where it is built: a
/// native build for GNU/Linux with glibc 2.36 or later (older ones refuse to load it). The
/// answer is kept until `build.rs` changes: a target folder shared with an older system needs
/// `TRACEKIT_NO_PACKED_RELOCS=1`.
fn packed_relocations_load() -> bool {
    let var = |name: &str| std::env::var(name).unwrap_or_default();
    if var("CARGO_CFG_TARGET_OS") != "linux"
        || var("CARGO_CFG_TARGET_ENV") != "gnu"
        || var("HOST") != var("TARGET")
    {
        return false;
    }
    let Ok(out) = std::process::Command::new("getconf")
        .arg("GNU_LIBC_VERSION")
        .output()
    else {
        return false;
    };
    // "glibc 2.36"
    let text = String::from_utf8_lossy(&out.stdout);
    let mut version = text
        .trim()
        .strip_prefix("glibc ")
        .unwrap_or("")
        .split('.')
        .map(|n| n.parse::<u32>().ok());
    matches!(
        (version.next(), version.next()),
        (Some(Some(major)), Some(Some(minor))) if (major, minor) >= (2, 36)
    )
}
