//! Tests: convert_bags.
