//! Generates a few episodes: `cargo run -p tracekit-synth --example quick -- OUT [EPISODES] [SEED]`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args.next().ok_or("usage: quick OUT [EPISODES] [SEED]")?;
    let episodes: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(4);
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(0);
    let started = std::time::Instant::now();
    let summary = tracekit_synth::generate(
        std::path::Path::new(&out),
        &tracekit_synth::SynthOptions::new()
            .episodes(episodes)
            .seed(seed)
            .fail_rate(0.25),
        &(),
    )?;
    let secs = started.elapsed().as_secs_f64();
    #[allow(clippy::print_stdout)]
    {
        println!(
            "{} episodes, {} frames, {} bytes, {:.2} s, {:.0} frames/s",
            summary.episodes,
            summary.frames,
            summary.bytes,
            secs,
            summary.frames as f64 / secs
        );
    }
    Ok(())
}
