//! Throughput of the annotation stage: projection + quality + trace building over a synthetic
//! dataset of a few hundred episodes (320x240 third view, 80-200 steps, as the synthetic
//! recorder makes them), and the process's peak resident memory.
//!
//! `cargo bench -p tracekit-annotate --bench annotate [-- EPISODES]`

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::time::Instant;

use tracekit_annotate::StageOptions;
use tracekit_annotate::build_traces;
use tracekit_annotate::{EpisodeInput, PointMethod};
use tracekit_annotate::{Projection, ProjectionOptions};
use tracekit_schema::{
    Camera, CameraMeta, CameraRole, DatasetMeta, DatasetReader, DatasetWriter, EncodedImage,
    Episode, Pose, Step, StepProjection, WriterOptions,
};

fn jpeg() -> Vec<u8> {
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        image::Rgb([(x / 2) as u8, (y / 2) as u8, ((x + y) / 4) as u8])
    });
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 75)
        .encode_image(&img)
        .unwrap();
    out
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

fn main() {
    let episodes: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(300);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    let base_from_camera = Pose::from_xyz_xyzw([0.5, 0.0, 1.2], [1.0, 0.0, 0.0, 0.0]).unwrap();
    let camera = Camera::pinhole(320, 240, 280.0, 280.0, 159.5, 119.5)
        .with_base_from_camera(base_from_camera);
    let cameras = vec![
        CameraMeta {
            name: "third_view".into(),
            role: CameraRole::ThirdView,
            width: 320,
            height: 240,
            encoding: "jpeg".into(),
            calibration: Some(camera),
        },
        CameraMeta {
            name: "wrist".into(),
            role: CameraRole::Wrist,
            width: 320,
            height: 240,
            encoding: "jpeg".into(),
            calibration: None,
        },
    ];
    let image = jpeg();
    let t0 = Instant::now();
    let mut writer =
        DatasetWriter::create(&dir, DatasetMeta::new(30.0, cameras), WriterOptions::new()).unwrap();
    let mut frames = 0usize;
    for e in 0..episodes {
        let len = 80 + (e * 37) % 121;
        frames += len;
        let steps = (0..len)
            .map(|i| {
                let s = i as f32 / (len - 1) as f32;
                let a = s * std::f32::consts::TAU;
                Step {
                    timestamp: i as f64 / 30.0,
                    time_ns: i as i64 * 33_333_333,
                    images: vec![
                        EncodedImage {
                            bytes: image.clone(),
                            path: None,
                        },
                        EncodedImage {
                            bytes: image.clone(),
                            path: None,
                        },
                    ],
                    state: [
                        0.5 + 0.15 * a.cos(),
                        0.1 * a.sin(),
                        0.1 + 0.05 * s,
                        0.0,
                        0.0,
                        0.0,
                        1.0,
                        0.0,
                    ],
                    action: [0.0; 7],
                    joints: None,
                }
            })
            .collect();
        writer
            .write_episode(&Episode {
                task: format!("task {}", e % 10),
                group: String::new(),
                success: true,
                source: format!("ep{e}"),
                start_time_ns: 0,
                steps,
            })
            .unwrap();
    }
    writer.finish().unwrap();
    println!(
        "dataset: {episodes} episodes, {frames} frames (two 320x240 JPEG cameras), written in {:.1} s",
        t0.elapsed().as_secs_f64()
    );

    let reader = DatasetReader::open(&dir).unwrap();
    let cam = tracekit_annotate::camera_of(&reader, None).unwrap();
    let method = Projection::new(reader.dir(), cam, &ProjectionOptions::new()).unwrap();

    // The pure computations on steps already in memory.
    let t = Instant::now();
    let steps: Vec<Vec<Step>> = reader
        .episodes()
        .iter()
        .map(|r| {
            reader
                .read_steps(r.episode_index, &StepProjection::without_images())
                .unwrap()
        })
        .collect();
    println!(
        "reading steps without images: {:.0} frames/s",
        frames as f64 / t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let mut all_points = Vec::new();
    for (record, steps) in reader.episodes().iter().zip(&steps) {
        let idx: Vec<i64> = (0..steps.len() as i64).collect();
        let input = EpisodeInput {
            record,
            camera: cam,
            camera_index: 0,
            steps,
            frame_indices: &idx,
        };
        all_points.push(method.points(&input).unwrap());
    }
    let projection_secs = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut points_built = 0usize;
    for points in &all_points {
        let px: Vec<Option<[f32; 2]>> = points
            .iter()
            .map(|p| p.point_px.map(|[x, y]| [x as f32, y as f32]))
            .collect();
        points_built += build_traces(0, &px, 5, 320, 240).unwrap().frames.len();
    }
    let trace_secs = t.elapsed().as_secs_f64();
    println!(
        "in memory, one thread: projection {:.2} M frames/s, trace building (K=5) {:.2} M steps/s ({points_built} points)",
        frames as f64 / projection_secs / 1e6,
        frames as f64 / trace_secs / 1e6
    );
    drop(steps);

    // The whole stage: read steps, project, check, keep per-episode files, write the sidecar.
    for threads in [1, 2] {
        let _ = std::fs::remove_dir_all(dir.join("annotations"));
        let t = Instant::now();
        let summary = tracekit_annotate::annotate(
            &reader,
            &method,
            &StageOptions::new().threads(threads),
            &(),
        )
        .unwrap();
        let secs = t.elapsed().as_secs_f64();
        println!(
            "stage, {threads} thread(s): {} frames in {:.2} s = {:.0} frames/s ({:.1}% valid)",
            summary.frames,
            secs,
            summary.frames as f64 / secs,
            100.0 * summary.valid_fraction
        );
    }
    let sizes: Vec<String> = ["points.parquet", "traces.parquet", "annotation.json"]
        .iter()
        .map(|n| {
            let b = std::fs::metadata(dir.join("annotations").join(n))
                .map(|m| m.len())
                .unwrap_or(0);
            format!("{n} {:.1} KB", b as f64 / 1024.0)
        })
        .collect();
    println!("files: {}", sizes.join(", "));
    println!("peak RSS: {:.0} MB", peak_rss_mb());
}
