//! Throughput of the synthetic recorder: frames rendered (two cameras) and written per second,
//! and the size of a set. `cargo bench -p tracekit-synth` (set `SYNTH_BENCH_EPISODES=100` for
//! the full 100-episode set; the default, 10, extrapolates).

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::time::Instant;

use tracekit_synth::{Format, SynthOptions, generate};

fn main() {
    let episodes: usize = std::env::var("SYNTH_BENCH_EPISODES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let threads = rayon::current_num_threads();
    for format in [Format::Mcap, Format::Ros1] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("rec");
        let options = SynthOptions::new()
            .episodes(episodes)
            .seed(1)
            .fail_rate(0.1)
            .format(format);
        let started = Instant::now();
        let summary = generate(&out, &options, &()).unwrap();
        let secs = started.elapsed().as_secs_f64();
        let mb = summary.bytes as f64 / 1e6;
        println!(
            "{format:?}: {} episodes, {} frames (320x240, 2 cameras) in {secs:.1} s on {threads} threads: \
             {:.0} frames/s ({:.0} per thread), {mb:.1} MB, {:.1} MB per 100 episodes",
            summary.episodes,
            summary.frames,
            summary.frames as f64 / secs,
            summary.frames as f64 / secs / threads as f64,
            mb * 100.0 / summary.episodes as f64,
        );
    }
}
