//! `tracekit validate`: check a dataset and list every problem.

use std::path::PathBuf;
use std::process::ExitCode;

use tracekit_schema::validate::{ValidateOptions, validate};

/// Check a dataset: schema and format version, frame indices, time, NaNs, unit quaternions,
/// images (sampled), annotations and traces. Exit 0 when clean, 1 with the list of problems.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory.
    dataset: PathBuf,
    /// Decode this many sampled images per camera and episode.
    #[arg(long, default_value_t = 3)]
    sample_images: usize,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let options = ValidateOptions::new().images_per_episode(args.sample_images);
    let mut report = validate(&args.dataset, &options);
    // The library says what is wrong; the command adds what to run about it.
    for p in &mut report.problems {
        if let Some(hint) = p.cause.as_deref().and_then(super::hint::schema) {
            p.message = format!("{}; {hint}", p.message);
        }
    }
    if args.json {
        super::say(serde_json::to_string_pretty(&report)?);
    } else {
        for p in &report.problems {
            super::say(p);
        }
        let verdict = if report.is_clean() {
            "clean".to_string()
        } else {
            format!("{} problems", report.problems.len())
        };
        super::say(format!(
            "{}: {} episodes, {} steps, {} images decoded: {verdict}",
            args.dataset.display(),
            report.episodes,
            report.steps,
            report.images_decoded
        ));
    }
    Ok(if report.is_clean() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
