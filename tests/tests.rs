//! End-to-end tests of the `tracekit` CLI and the crates, on real and synthetic recordings.
//! One test binary, one module per topic.

// All of this crate is test code: helpers outside `#[test]` functions may unwrap too.
#![allow(clippy::unwrap_used, clippy::type_complexity)]

mod common;

mod annotate;
mod convert_bags;
mod convert_mcap;
mod convert_rig;
mod fit;
mod layers;
mod lerobot;
mod pointer;
mod rig_pointer;
mod scale;
mod schema;
mod sim;
mod split_export;
mod synth;
mod trainer;
mod viewer;
