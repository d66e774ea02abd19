//! The embedded Python interpreter (pyo3): finding the project venv and importing from it.
