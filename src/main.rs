//! The `tracekit` command line: one subcommand per pipeline stage.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cmd;

/// tracekit turns robot teleoperation recordings into training data for in-context imitation
/// learning with visual reasoning traces.
#[derive(Parser)]
#[command(name = "tracekit", version, about, long_about = None)]
struct Cli {
    /// Log more (-v: debug, -vv: trace). RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Synthetic recordings -> whole pipeline -> report.
    Demo(cmd::demo::Args),
    /// Synthetic teleop recordings with known calibration and ground truth.
    Synth(cmd::synth::Args),
    /// Topics, message types, rates and duration of a recording.
    Inspect(cmd::inspect::Args),
    /// Convert recordings into a tracekit dataset.
    Convert(cmd::convert::Args),
    /// Find the gripper pixel in every frame and build the visual reasoning traces.
    Annotate(cmd::annotate::Args),
    /// Train a gripper pointer for this rig from annotated frames, or measure one.
    Pointer(cmd::pointer::Args),
    /// Write chosen frames as images with an index, for a pointing model to answer.
    Frames(cmd::frames::Args),
    /// Check a dataset: schema, time sync, NaNs, annotations, traces.
    Validate(cmd::validate::Args),
    /// Group episodes into task subsets and hold out unseen tasks.
    Split(cmd::split::Args),
    /// Stream annotated episodes to Rerun or save them as an .rrd file.
    View(cmd::view::Args),
    /// Export training shards (tracekit shards, LeRobot v3.0, MolmoAct traces).
    Export(cmd::export::Args),
    /// Train the bundled ICLR-style policy on exported shards.
    Train(cmd::train::Args),
}

/// glibc's allocator returns freed memory to the system eagerly (a block over 128 KiB-32 MiB
/// is its own mapping, unmapped when freed; free memory at the heap's top over 128 KiB is
/// trimmed), so every buffer of a page, a chunk or a row group that a conversion allocates
/// again touches fresh pages: 35-45 thousand page faults for a 120 MB recording, taken under
/// the process's memory lock by all its threads at once. Keeping blocks up to 32 MiB in the
/// heap and trimming only past 512 MiB free reuses them instead: a third fewer faults, for a
/// few MB more peak RSS (docs/convert.md, "Since then").
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn tune_allocator() {
    const MMAP_THRESHOLD: libc::c_int = 32 << 20;
    const TRIM_THRESHOLD: libc::c_int = 512 << 20;
    // SAFETY: mallopt only sets parameters of glibc's allocator; it is called first thing in
    // main, before any thread exists, and an unknown or refused parameter is a no-op.
    #[allow(unsafe_code)]
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn tune_allocator() {}

fn main() -> ExitCode {
    tune_allocator();
    let cli = Cli::parse();
    cmd::init_logging(cli.verbose);
    let result = match cli.command {
        Command::Demo(args) => cmd::demo::run(args),
        Command::Synth(args) => cmd::synth::run(args),
        Command::Inspect(args) => cmd::inspect::run(args),
        Command::Convert(args) => cmd::convert::run(args),
        Command::Annotate(args) => cmd::annotate::run(args),
        Command::Frames(args) => cmd::frames::run(args),
        Command::Pointer(args) => cmd::pointer::run(args),
        Command::Validate(args) => cmd::validate::run(args),
        Command::Split(args) => cmd::split::run(args),
        Command::View(args) => cmd::view::run(args),
        Command::Export(args) => cmd::export::run(args),
        Command::Train(args) => cmd::train::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            #[allow(clippy::print_stderr)]
            {
                eprintln!("error: {}", tracekit_schema::error_chain(err.as_ref()));
            }
            ExitCode::FAILURE
        }
    }
}
