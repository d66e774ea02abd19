//! The embedded Python interpreter (pyo3): finding the project venv and importing from it.
//!
//! An embedded interpreter ignores virtual environments, so before the first import this module
//! adds the project's `.venv` site-packages to `sys.path` (ahead of the interpreter's own). The
//! venv is looked for, in order:
//!
//! 1. `$TRACEKIT_VENV` (a venv folder), when set: it must exist;
//! 2. `$VIRTUAL_ENV` (an activated venv);
//! 3. `.venv` in the folder of the running executable or any folder above it (a binary in
//!    `target/debug/` of a checkout finds the checkout's `.venv`);
//! 4. `.venv` of the checkout the crate was built from (a path fixed at build time).
//!
//! ```no_run
//! use pyo3::prelude::*;
//! use tracekit_convert::python;
//! let version: String = python::attach(|py| {
//!     let sys = py.import("sys")?;
//!     sys.getattr("version")?.extract()
//! })
//! .unwrap();
//! ```

use std::ffi::CStr;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use pyo3::sync::OnceLockExt;

use pyo3::prelude::*;
use pyo3::types::{PyList, PyModule};

/// Failures of the embedded interpreter.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum PythonError {
    /// `$TRACEKIT_VENV` names a folder that is not a venv.
    #[error("TRACEKIT_VENV={} has no lib/python3.*/site-packages: run scripts/setup.sh or point it at the project's .venv", venv.display())]
    BadVenv {
        /// The folder `TRACEKIT_VENV` names.
        venv: PathBuf,
    },

    /// A Python module could not be imported.
    #[error(
        "cannot import Python module {module} ({message}); looked for the project venv in: {looked}; run scripts/setup.sh or set TRACEKIT_VENV"
    )]
    Import {
        /// The module.
        module: String,
        /// The text of Python's `ImportError`.
        message: String,
        /// The venvs searched, comma-separated.
        looked: String,
    },

    /// Python raised an exception.
    #[error("{0}")]
    Exception(String),
}

/// Result alias of this module.
pub type PyBridgeResult<T> = std::result::Result<T, PythonError>;

/// Where the venv search looked and what it found; computed once per process.
struct VenvSearch {
    site_packages: Option<PathBuf>,
    looked: Vec<PathBuf>,
}

static SEARCH: OnceLock<std::result::Result<VenvSearch, PythonError>> = OnceLock::new();
static SITE_ADDED: OnceLock<std::result::Result<(), String>> = OnceLock::new();

/// The venv folders tried, in order (see the module docs).
pub fn venv_candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(v) = std::env::var_os("TRACEKIT_VENV") {
        out.push(PathBuf::from(v));
        return out;
    }
    if let Some(v) = std::env::var_os("VIRTUAL_ENV") {
        out.push(PathBuf::from(v));
    }
    if let Ok(exe) = std::env::current_exe() {
        let exe = exe.canonicalize().unwrap_or(exe);
        for dir in exe.ancestors().skip(1) {
            out.push(dir.join(".venv"));
        }
    }
    let baked = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv");
    out.push(baked.canonicalize().unwrap_or(baked));
    out.dedup();
    out
}

/// `VENV/lib/pythonX.Y/site-packages`, preferring the interpreter's own `X.Y`.
pub fn site_packages(venv: &Path, version: (u8, u8)) -> Option<PathBuf> {
    let lib = venv.join("lib");
    let exact = lib
        .join(format!("python{}.{}", version.0, version.1))
        .join("site-packages");
    if exact.is_dir() {
        return Some(exact);
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(&lib)
        .ok()?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("python3"))
        .map(|e| e.path().join("site-packages"))
        .filter(|p| p.is_dir())
        .collect();
    found.sort();
    found.into_iter().next()
}

fn search(version: (u8, u8)) -> std::result::Result<VenvSearch, PythonError> {
    let candidates = venv_candidates();
    if let Some(v) = std::env::var_os("TRACEKIT_VENV") {
        let venv = PathBuf::from(v);
        return match site_packages(&venv, version) {
            Some(sp) => Ok(VenvSearch {
                site_packages: Some(sp),
                looked: candidates,
            }),
            None => Err(PythonError::BadVenv { venv }),
        };
    }
    let site_packages = candidates
        .iter()
        .find_map(|venv| site_packages(venv, version));
    Ok(VenvSearch {
        site_packages,
        looked: candidates,
    })
}

/// The site-packages folder the interpreter imports from (None: no venv found, only the
/// interpreter's own packages).
pub fn venv_site_packages() -> PyBridgeResult<Option<PathBuf>> {
    let search = Python::attach(|py| {
        let v = py.version_info();
        SEARCH.get_or_init_py_attached(py, || search((v.major, v.minor)))
    });
    match search {
        Ok(s) => Ok(s.site_packages.clone()),
        Err(e) => Err(e.clone()),
    }
}

fn add_site(py: Python<'_>, dir: &Path) -> PyResult<()> {
    let sys = py.import("sys")?;
    let path = sys.getattr("path")?.cast_into::<PyList>()?;
    let before: Vec<String> = path.extract()?;
    py.import("site")?
        .call_method1("addsitedir", (dir.to_string_lossy().as_ref(),))?;
    let after: Vec<String> = path.extract()?;
    // addsitedir appends; the venv must win over packages of the interpreter's own prefix.
    let mut ordered: Vec<String> = after
        .iter()
        .filter(|p| !before.contains(p))
        .cloned()
        .collect();
    ordered.extend(before);
    let new = PyList::new(py, ordered)?;
    sys.setattr("path", new)?;
    Ok(())
}

fn ensure_site(py: Python<'_>) -> PyBridgeResult<()> {
    let v = py.version_info();
    // `_py_attached`: a thread that waits here lets go of the interpreter, so the thread
    // initialising (which runs Python code that may switch threads) can finish.
    let search = SEARCH.get_or_init_py_attached(py, || search((v.major, v.minor)));
    let search = search.as_ref().map_err(Clone::clone)?;
    let added = SITE_ADDED.get_or_init_py_attached(py, || match &search.site_packages {
        Some(dir) => {
            tracing::debug!(site_packages = %dir.display(), "adding the project venv to the embedded Python");
            add_site(py, dir).map_err(|e| e.to_string())
        }
        None => {
            tracing::warn!("no project venv found; the embedded Python uses its own packages only");
            Ok(())
        }
    });
    added.clone().map_err(PythonError::Exception)
}

/// Run `f` with the interpreter attached and the venv on `sys.path`; Python exceptions become
/// [`PythonError::Exception`] with the exception's type and message.
pub fn attach<R>(f: impl for<'py> FnOnce(Python<'py>) -> PyResult<R>) -> PyBridgeResult<R> {
    Python::attach(|py| {
        ensure_site(py)?;
        f(py).map_err(|e| PythonError::Exception(describe(py, &e)))
    })
}

/// `Type: message` of a Python exception.
pub fn describe(py: Python<'_>, err: &PyErr) -> String {
    let ty = err
        .get_type(py)
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "Exception".to_string());
    let value = err.value(py).to_string();
    if value.is_empty() {
        ty
    } else {
        format!("{ty}: {value}")
    }
}

/// Import `module` (a package from the venv), with an error that says where the venv was looked for.
pub fn import<'py>(py: Python<'py>, module: &str) -> PyBridgeResult<Bound<'py, PyModule>> {
    ensure_site(py)?;
    py.import(module).map_err(|e| import_error(py, module, &e))
}

fn import_error(py: Python<'_>, module: &str, err: &PyErr) -> PythonError {
    let looked = SEARCH
        .get()
        .and_then(|s| s.as_ref().ok())
        .map(|s| {
            let mut l: Vec<String> = s.looked.iter().map(|p| p.display().to_string()).collect();
            if let Some(sp) = &s.site_packages {
                l.insert(0, format!("using {}", sp.display()));
            }
            l.join(", ")
        })
        .unwrap_or_default();
    PythonError::Import {
        module: module.to_string(),
        message: describe(py, err),
        looked,
    }
}

/// Compile a module from source shipped inside the binary (after checking that `requires`
/// imports, so a missing package gets the venv error rather than a traceback).
pub fn module_from_source<'py>(
    py: Python<'py>,
    code: &CStr,
    file_name: &CStr,
    module_name: &CStr,
    requires: &str,
) -> PyBridgeResult<Bound<'py, PyModule>> {
    import(py, requires)?;
    PyModule::from_code(py, code, file_name, module_name)
        .map_err(|e| PythonError::Exception(describe(py, &e)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn site_packages_prefers_the_interpreter_version() {
        let dir = tempfile::tempdir().unwrap();
        for v in ["python3.10", "python3.11"] {
            std::fs::create_dir_all(dir.path().join("lib").join(v).join("site-packages")).unwrap();
        }
        let sp = site_packages(dir.path(), (3, 11)).unwrap();
        assert!(sp.ends_with("python3.11/site-packages"));
        let sp = site_packages(dir.path(), (3, 12)).unwrap();
        assert!(sp.ends_with("python3.10/site-packages"));
        assert!(site_packages(&dir.path().join("nope"), (3, 11)).is_none());
    }

    #[test]
    fn the_project_venv_provides_rosbags() {
        let version: String = attach(|py| {
            let m = py.import("rosbags.rosbag1")?;
            let file: String = m.getattr("__file__")?.extract()?;
            Ok(file)
        })
        .unwrap();
        assert!(version.contains(".venv"), "{version}");
    }
}
