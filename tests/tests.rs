//! End-to-end tests of the `tracekit` CLI and the crates, on real and synthetic recordings.
//! One test binary, one module per topic.

mod common;

mod annotate;
mod convert_bags;
mod convert_mcap;
mod layers;
mod pointer;
mod schema;
mod split_export;
mod synth;
mod trainer;
mod viewer;
