//! One module per subcommand; shared CLI plumbing (logging, progress bars, summaries) here.

pub mod annotate;
pub mod convert;
pub mod demo;
pub mod export;
pub mod frames;
pub mod hint;
pub mod inspect;
pub mod pointer;
pub mod split;
pub mod synth;
pub mod train;
pub mod validate;
pub mod view;

use std::path::Path;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use tracekit_schema::EpisodeRanges;

/// Log to stderr; `-v` raises the level, `RUST_LOG` overrides it.
pub fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => "warn,tracekit=info",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .without_time()
        .try_init();
}

/// A progress bar on a terminal, hidden otherwise (and when `--json` output is asked for).
pub fn progress(len: u64, what: &str, hidden: bool) -> ProgressBar {
    if hidden || !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{msg:>10} [{bar:30}] {pos}/{len} {per_sec} eta {eta}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(what.to_string());
    bar
}

/// A progress bar as the observer of a library's run: `start` sets its length and position,
/// `advance` moves it, `message` replaces its label.
#[derive(Clone)]
pub struct Bar(pub ProgressBar);

impl tracekit_schema::Progress for Bar {
    fn start(&self, total: u64, done: u64) {
        self.0.set_length(total);
        self.0.set_position(done);
    }
    fn advance(&self, n: u64) {
        self.0.inc(n);
    }
    fn message(&self, text: &str) {
        self.0.set_message(text.to_string());
    }
}

/// Print one line (or a JSON document) on stdout: the summary a command ends with.
///
/// When the reader of stdout has gone (`tracekit inspect FILE | head -1`), the process ends
/// quietly with success, as other command-line tools do; any other write error ends it with
/// a message and a failure code. Either way without a panic.
pub fn say(line: impl std::fmt::Display) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}").and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        #[allow(clippy::print_stderr)]
        {
            eprintln!("error: writing to stdout: {e}");
        }
        std::process::exit(1);
    }
}

/// The episodes `--episodes SPEC` selects in `dataset` (README: "Choosing episodes").
pub fn episode_list(dataset: &Path, spec: &str) -> anyhow::Result<Vec<i64>> {
    let ranges: EpisodeRanges = spec.parse().context("--episodes")?;
    let reader = tracekit_schema::DatasetReader::open(dataset)
        .with_context(|| format!("opening dataset {}", dataset.display()))?;
    ranges
        .resolve(reader.episodes().len())
        .with_context(|| format!("--episodes {spec} in {}", dataset.display()))
}
