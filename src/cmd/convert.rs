//! `tracekit convert`.

use std::process::ExitCode;

/// Arguments of `tracekit convert`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    super::not_implemented("convert")
}
