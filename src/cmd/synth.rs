//! `tracekit synth`.

use std::process::ExitCode;

/// Arguments of `tracekit synth`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    super::not_implemented("synth")
}
