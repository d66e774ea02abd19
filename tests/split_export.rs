//! Tests: split_export.
