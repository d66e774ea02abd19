//! Tests: convert_mcap.
