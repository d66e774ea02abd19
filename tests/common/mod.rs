//! Helpers shared by the end-to-end tests: the built binary, the shared data folder, the venv.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `tracekit` binary cargo built for these tests.
pub fn tracekit() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tracekit"))
}

/// Run `tracekit ARGS...` and return its output.
pub fn run(args: &[&str]) -> Output {
    tracekit().args(args).output().expect("tracekit runs")
}

/// Run `tracekit ARGS...`, panic with its stderr unless it succeeds, return its stdout.
pub fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Third-party sample recordings (`../shared/data` beside the checkout).
pub fn shared_data() -> PathBuf {
    let dir = repo().join("../shared/data");
    assert!(
        dir.is_dir(),
        "the shared sample data is expected at {}",
        dir.display()
    );
    dir
}

/// The project's virtual environment's Python (made by `scripts/setup.sh`).
pub fn venv_python() -> PathBuf {
    let py = repo().join(".venv/bin/python");
    assert!(
        py.exists(),
        "{} is missing: run scripts/setup.sh first",
        py.display()
    );
    py
}

/// Run a Python snippet with the venv's interpreter; panics with its stderr on failure.
pub fn python(code: &str, args: &[&Path]) -> String {
    let out = Command::new(venv_python())
        .arg("-c")
        .arg(code)
        .args(args)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "python failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A small JPEG whose pixels depend on `seed`.
pub fn jpeg(seed: u32, w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 7 + seed) as u8,
            (y * 5 + seed * 3) as u8,
            (seed * 11) as u8,
        ])
    });
    encode_jpeg(&img, 80)
}

/// `img` as JPEG bytes at `quality`.
pub fn encode_jpeg(img: &image::RgbImage, quality: u8) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
        .encode_image(img)
        .unwrap();
    out
}

/// Cuts the file at `path` to `1 / divisor` of its length (what a power cut can leave of a
/// file that was not synced).
pub fn cut_short(path: &std::path::Path, divisor: u64) {
    let len = std::fs::metadata(path).unwrap().len();
    std::fs::File::options()
        .write(true)
        .open(path)
        .unwrap()
        .set_len(len / divisor)
        .unwrap();
}
