//! Export throughput: builds a synthetic annotated dataset of a few hundred episodes
//! (320x240 third view and wrist JPEGs), splits it, then times `tracekit export` as shards,
//! as shards with `--resize 224`, and as LeRobot v3.0, printing steps/s, MB/s (dataset bytes
//! read and shard bytes written) and the export process's peak RSS.
//!
//! `cargo bench --bench export --profile dev` (the dev profile optimises the hot crates);
//! `TRACEKIT_BENCH_EPISODES=N` changes the dataset size (default 300).

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use tracekit_schema::annotations::{
    AnnotationMeta, AnnotationsWriter, EpisodePoints, EpisodeQuality, EpisodeTraces,
};
use tracekit_schema::{
    CameraMeta, CameraRole, DatasetMeta, DatasetWriter, EncodedImage, Episode, Step, WriterOptions,
};

const W: u32 = 320;
const H: u32 = 240;
const K: usize = 5;

fn jpeg(seed: u32, w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let v = ((x / 8 + y / 8 + seed) % 2) as u8 * 120;
        image::Rgb([
            v + (x % 97) as u8,
            (y % 113) as u8 + v / 2,
            (seed * 37 % 255) as u8,
        ])
    });
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 85)
        .encode_image(&img)
        .unwrap();
    out
}

/// The JPEG with a comment segment (FF FE) naming `n` after its SOI marker: a distinct file
/// (as real frames are, so no encoder can deduplicate them) that decodes to the same image.
fn unique(jpeg: &[u8], n: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(jpeg.len() + 12);
    out.extend_from_slice(&jpeg[..2]);
    out.extend_from_slice(&[0xFF, 0xFE, 0x00, 0x0A]);
    out.extend_from_slice(&n.to_be_bytes());
    out.extend_from_slice(&jpeg[2..]);
    out
}

fn build(dir: &Path, episodes: usize) -> u64 {
    let camera = |name: &str, role| CameraMeta {
        name: name.into(),
        role,
        width: W,
        height: H,
        encoding: "jpeg".into(),
        calibration: None,
    };
    let meta = DatasetMeta::new(
        30.0,
        vec![
            camera("third_view", CameraRole::ThirdView),
            camera("wrist", CameraRole::Wrist),
        ],
    );
    // A pool of distinct frames, reused, so building the fixture does not dominate.
    let pool: Vec<Vec<u8>> = (0..48).map(|i| jpeg(i, W, H)).collect();
    let mut w = DatasetWriter::create(dir, meta, WriterOptions::new()).unwrap();
    let mut lengths = Vec::new();
    for e in 0..episodes {
        let n = 40 + e % 41;
        lengths.push(n);
        let steps = (0..n)
            .map(|i| {
                let a = (e * 100 + i) as f32 * 0.001;
                Step {
                    timestamp: i as f64 / 30.0,
                    time_ns: i as i64 * 33_333_333,
                    images: vec![
                        EncodedImage {
                            bytes: unique(&pool[(e + i) % pool.len()], (e * 1000 + i) as u64),
                            path: None,
                        },
                        EncodedImage {
                            bytes: unique(&pool[(e * 7 + i) % pool.len()], (e * 1000 + i) as u64),
                            path: None,
                        },
                    ],
                    state: [a, -a, 0.3, 0.0, 0.0, 0.0, 1.0, (i % 2) as f32],
                    action: [0.001, -0.001, 0.0, 0.0, 0.0, 0.0, (i % 2) as f32],
                    joints: None,
                }
            })
            .collect();
        w.write_episode(&Episode {
            task: format!("task {}", e % 20),
            group: format!("group {}", e % 3),
            success: true,
            source: format!("rec_{e}"),
            start_time_ns: 0,
            steps,
        })
        .unwrap();
    }
    let summary = w.finish().unwrap();
    let mut aw = AnnotationsWriter::create(
        &dir.join("annotations"),
        AnnotationMeta::new("projection", K, "third_view", W, H),
    )
    .unwrap();
    for (e, n) in lengths.iter().enumerate() {
        let point = |f: usize| [40.0 + f as f32 * 2.0, 30.0 + f as f32];
        let mut t = EpisodeTraces {
            episode_index: e as i64,
            k: K,
            ..Default::default()
        };
        for s in 0..*n {
            for i in 0..K {
                let f = s + i * (n - 1 - s) / (K - 1);
                let [x, y] = point(f);
                t.frames.push(f as i32);
                t.px.extend([x, y]);
                t.norm.extend([x / W as f32, y / H as f32]);
                t.valid.push(true);
            }
        }
        let points = EpisodePoints {
            episode_index: e as i64,
            point_px: (0..*n).map(|f| Some(point(f))).collect(),
            confidence: vec![1.0; *n],
            filled: vec![false; *n],
        };
        let quality = EpisodeQuality {
            episode_index: e as i64,
            frames: *n as i64,
            ..Default::default()
        };
        aw.write_episode(&points, &t, quality).unwrap();
    }
    aw.finish().unwrap();
    println!(
        "dataset: {} episodes, {} steps, {:.1} MB",
        summary.episodes,
        summary.steps,
        summary.bytes as f64 / 1e6
    );
    summary.bytes
}

fn peak_rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn run(exe: &Path, label: &str, args: &[&str], input_bytes: u64) {
    let start = Instant::now();
    let mut child = Command::new(exe)
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut peak = 0;
    while child.try_wait().unwrap().is_none() {
        if let Some(kb) = peak_rss_kb(child.id()) {
            peak = peak.max(kb);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{label} failed");
    let secs = start.elapsed().as_secs_f64();
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let steps = summary["steps"].as_f64().unwrap();
    let bytes = summary["bytes"].as_f64().unwrap();
    println!(
        "{label:<22} {steps:>7} steps in {secs:6.2} s: {:8.0} steps/s, read {:6.1} MB/s, wrote {:6.1} MB/s ({:.1} MB), peak RSS {:.0} MB",
        steps / secs,
        input_bytes as f64 / 1e6 / secs,
        bytes / 1e6 / secs,
        bytes / 1e6,
        peak as f64 / 1024.0
    );
}

fn main() {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_tracekit"));
    let episodes: usize = std::env::var("TRACEKIT_BENCH_EPISODES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("dataset");
    let t = Instant::now();
    let input = build(&dir, episodes);
    println!("fixture built in {:.1} s", t.elapsed().as_secs_f64());
    let d = dir.to_str().unwrap();
    let status = Command::new(&exe)
        .args(["split", d, "--unseen", "3", "--val-episodes", "1"])
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    for (label, extra) in [
        ("shards", vec![]),
        ("shards --resize 224", vec!["--resize", "224"]),
        ("lerobot", vec!["--format", "lerobot"]),
    ] {
        let out = tmp.path().join(label.replace([' ', '-'], "_"));
        let mut args = vec!["export", d, "--out", out.to_str().unwrap(), "--json"];
        args.extend(extra);
        run(&exe, label, &args, input);
    }
}
