//! Link the embedded Python so that the binary finds the same libpython it was built against.
fn main() {
    pyo3_build_config::add_libpython_rpath_link_args();
}
