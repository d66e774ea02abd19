//! Tests: pointer.
