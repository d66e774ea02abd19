//! Frames/s of `tracekit view` logging a synthetic annotated dataset to an `.rrd` file, and
//! the file's size against the image bytes it carries.
//!
//! `cargo bench -p tracekit-viewer --bench log_rate [-- EPISODES FRAMES WIDTH HEIGHT]`
//! (default 20 episodes of 150 frames, third view 320x240 and wrist 160x120 JPEG).

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::path::Path;
use std::time::Instant;

use tracekit_schema::annotations::{
    AnnotationMeta, AnnotationsWriter, EpisodePoints, EpisodeQuality, EpisodeTraces,
};
use tracekit_schema::{
    Camera, CameraMeta, CameraRole, DatasetMeta, DatasetWriter, EncodedImage, Episode, Pose, Step,
    WriterOptions,
};
use tracekit_viewer::{Output, Selection, ViewOptions, view};

const K: usize = 5;

/// A JPEG with texture (a moving gradient plus a pseudo-random speckle), so its size is
/// like a camera frame's rather than a flat colour's.
fn jpeg(width: u32, height: u32, frame: u32, seed: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(width, height, |x, y| {
        let h = (x.wrapping_mul(73856093)
            ^ y.wrapping_mul(19349663)
            ^ (frame + seed).wrapping_mul(83492791))
            % 48;
        image::Rgb([
            ((x + frame) % 256) as u8 / 2 + h as u8,
            ((y * 2 + seed) % 256) as u8 / 2 + h as u8,
            ((x + y) % 256) as u8 / 2,
        ])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

fn build(dir: &Path, episodes: usize, frames: usize, width: u32, height: u32) {
    let camera = Camera::pinhole(
        width,
        height,
        300.0,
        300.0,
        (width - 1) as f64 / 2.0,
        (height - 1) as f64 / 2.0,
    )
    .with_base_from_camera(Pose::from_xyz_xyzw([0.5, -0.6, 0.4], [0.0, 0.0, 0.0, 1.0]).unwrap());
    let meta = DatasetMeta::new(
        30.0,
        vec![
            CameraMeta {
                name: "third_view".into(),
                role: CameraRole::ThirdView,
                width,
                height,
                encoding: "jpeg".into(),
                calibration: Some(camera),
            },
            CameraMeta {
                name: "wrist".into(),
                role: CameraRole::Wrist,
                width: width / 2,
                height: height / 2,
                encoding: "jpeg".into(),
                calibration: None,
            },
        ],
    );
    let mut writer = DatasetWriter::create(dir, meta, WriterOptions::new()).unwrap();
    for e in 0..episodes {
        let steps = (0..frames)
            .map(|f| Step {
                timestamp: f as f64 / 30.0,
                time_ns: f as i64 * 33_333_333,
                images: vec![
                    EncodedImage {
                        bytes: jpeg(width, height, f as u32, e as u32),
                        path: None,
                    },
                    EncodedImage {
                        bytes: jpeg(width / 2, height / 2, f as u32, 7 + e as u32),
                        path: None,
                    },
                ],
                state: [0.4 + 0.001 * f as f32, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0, 0.0],
                action: [0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                joints: None,
            })
            .collect();
        writer
            .write_episode(&Episode {
                task: format!("task {}", e % 3),
                group: String::new(),
                success: true,
                source: format!("episode_{e:04}"),
                start_time_ns: 0,
                steps,
            })
            .unwrap();
    }
    writer.finish().unwrap();

    let meta = AnnotationMeta::new("projection", K, "third_view", width, height);
    let mut writer = AnnotationsWriter::create(&dir.join("annotations"), meta).unwrap();
    let px = |f: i64| [20.0 + f as f32, 30.0 + 0.5 * f as f32];
    for e in 0..episodes as i64 {
        let len = frames as i64;
        let points = EpisodePoints {
            episode_index: e,
            point_px: (0..len).map(|f| Some(px(f))).collect(),
            confidence: vec![0.9; frames],
            filled: vec![false; frames],
        };
        let mut traces = EpisodeTraces {
            episode_index: e,
            k: K,
            ..EpisodeTraces::default()
        };
        for f in 0..len {
            for k in 0..K as i64 {
                let src = f + k * (len - 1 - f) / (K as i64 - 1);
                let p = px(src);
                traces.px.extend(p);
                traces
                    .norm
                    .extend([p[0] / width as f32, p[1] / height as f32]);
                traces.frames.push(src as i32);
                traces.valid.push(true);
            }
        }
        let quality = EpisodeQuality {
            episode_index: e,
            frames: len,
            valid: len,
            ..EpisodeQuality::default()
        };
        writer.write_episode(&points, &traces, quality).unwrap();
    }
    writer.finish().unwrap();
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let episodes = args.first().copied().unwrap_or(20);
    let frames = args.get(1).copied().unwrap_or(150);
    let width = args.get(2).copied().unwrap_or(320) as u32;
    let height = args.get(3).copied().unwrap_or(240) as u32;
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let t = Instant::now();
    build(&ds, episodes, frames, width, height);
    println!(
        "dataset: {episodes} episodes x {frames} frames, third view {width}x{height} + wrist {}x{} JPEG, built in {:.1} s",
        width / 2,
        height / 2,
        t.elapsed().as_secs_f64()
    );
    let rrd = tmp.path().join("bench.rrd");
    let options = ViewOptions::new().selection(Selection::new());
    // Warm-up on one episode (page cache, allocator), then the measured run.
    let warm = ViewOptions::new().selection(Selection::new().episodes("0".parse().unwrap()));
    view(&ds, &warm, &Output::Save(rrd.clone()), &()).unwrap();
    let t = Instant::now();
    let summary = view(&ds, &options, &Output::Save(rrd.clone()), &()).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let rrd_bytes = summary.rrd_bytes.unwrap_or(0);
    println!(
        "view --save: {} frames ({} images, {} traces) in {:.2} s = {:.0} frames/s, {:.1} MB/s of images",
        summary.frames,
        summary.images,
        summary.traces,
        secs,
        summary.frames as f64 / secs,
        summary.image_bytes as f64 / 1e6 / secs
    );
    println!(
        ".rrd {:.2} MB for {:.2} MB of encoded images: {:.3}x ({:+.1} kB per frame of overhead)",
        rrd_bytes as f64 / 1e6,
        summary.image_bytes as f64 / 1e6,
        rrd_bytes as f64 / summary.image_bytes.max(1) as f64,
        (rrd_bytes as f64 - summary.image_bytes as f64) / 1e3 / summary.frames.max(1) as f64
    );
}
