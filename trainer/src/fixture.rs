//! Test fixture: small shard directories (manifest.json, stats.json,
//! <split>/shard-00000.parquet) of rendered JPEG frames, written by the exporter's own
//! `tracekit_export::ShardWriter`, so the trainer's tests read exactly what an export writes.
//! Each task sends the gripper to its own goal on the table, so a prompt of the right task
//! tells the model where the target episode goes.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{ArrayRef, BinaryArray, StringArray};
use image::{Rgb, RgbImage};
use tracekit_export::{EpisodeData, ShardOptions, ShardWriter, ShardsSource};
use tracekit_schema::annotations::EpisodeTraces;
use tracekit_schema::image_array;
use tracekit_schema::shards::{ManifestTask, ShardCamera, SplitName};

use tracekit_schema::Rng;

pub const K: usize = 5;
pub const W: u32 = 64;
pub const H: u32 = 48;

pub struct FixtureEpisode {
    pub episode_index: i64,
    pub task_index: i64,
    pub split: &'static str,
    pub state: Vec<[f32; 8]>,
    pub action: Vec<[f32; 7]>,
    pub point_px: Vec<[f32; 2]>,
    pub third: Vec<Vec<u8>>,
    pub wrist: Vec<Vec<u8>>,
}

fn px_of(x: f32, y: f32) -> [f32; 2] {
    [(x + 0.5) * W as f32, (y + 0.5) * H as f32]
}

fn jpeg(img: &RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

fn square(img: &mut RgbImage, c: [f32; 2], half: i32, colour: [u8; 3]) {
    for dy in -half..=half {
        for dx in -half..=half {
            let (x, y) = (c[0] as i32 + dx, c[1] as i32 + dy);
            if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

/// Episodes of `tasks` tasks; the last `unseen` tasks are unseen, and of the others the last
/// episode of each task goes to `val` when `val` is set.
pub fn episodes(
    tasks: usize,
    per_task: usize,
    unseen: usize,
    val: bool,
    seed: u64,
) -> Vec<FixtureEpisode> {
    let mut rng = Rng::new(seed);
    let mut out = Vec::new();
    let colours = [
        [200u8, 40, 40],
        [40, 60, 200],
        [40, 170, 60],
        [220, 200, 40],
    ];
    for t in 0..tasks {
        let angle = 2.0 * std::f32::consts::PI * t as f32 / tasks as f32;
        let goal = [0.3 * angle.cos(), 0.3 * angle.sin()];
        for e in 0..per_task {
            let split = if t >= tasks - unseen {
                "unseen"
            } else if val && e + 1 == per_task {
                "val"
            } else {
                "train"
            };
            let len = 40 + rng.below(20);
            let start = [
                (rng.f64() as f32 - 0.5) * 0.2,
                (rng.f64() as f32 - 0.5) * 0.2,
            ];
            let objects: Vec<([f32; 2], [u8; 3])> = (0..2)
                .map(|i| {
                    (
                        px_of(
                            (rng.f64() as f32 - 0.5) * 0.8,
                            (rng.f64() as f32 - 0.5) * 0.8,
                        ),
                        colours[(t + i) % colours.len()],
                    )
                })
                .collect();
            let reach = (len as f32 * 0.7) as usize;
            let pos: Vec<[f32; 2]> = (0..len)
                .map(|i| {
                    let s = (i as f32 / reach as f32).min(1.0);
                    let m = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
                    [
                        start[0] + (goal[0] - start[0]) * m,
                        start[1] + (goal[1] - start[1]) * m,
                    ]
                })
                .collect();
            let grip: Vec<f32> = (0..len)
                .map(|i| if i >= reach { 1.0 } else { 0.0 })
                .collect();
            let mut ep = FixtureEpisode {
                episode_index: out.len() as i64,
                task_index: t as i64,
                split,
                state: Vec::new(),
                action: Vec::new(),
                point_px: Vec::new(),
                third: Vec::new(),
                wrist: Vec::new(),
            };
            for i in 0..len {
                let p = pos[i];
                ep.state
                    .push([p[0], p[1], 0.1, 0.0, 0.0, 0.0, 1.0, grip[i]]);
                let next = pos[(i + 1).min(len - 1)];
                let g = grip[(i + 1).min(len - 1)];
                ep.action
                    .push([next[0] - p[0], next[1] - p[1], 0.0, 0.0, 0.0, 0.0, g]);
                let px = px_of(p[0], p[1]);
                ep.point_px.push(px);
                let shade = 110 + rng.below(10) as u8;
                let mut third = RgbImage::from_pixel(W, H, Rgb([shade, shade, shade - 10]));
                for (c, colour) in &objects {
                    square(&mut third, *c, 3, *colour);
                }
                square(&mut third, px, 2, [230, 40, 210]);
                ep.third.push(jpeg(&third));
                let tint = (128.0 + p[0] * 200.0) as u8;
                let wrist = RgbImage::from_pixel(
                    W,
                    H,
                    Rgb([tint, (128.0 + p[1] * 200.0) as u8, (grip[i] * 200.0) as u8]),
                );
                ep.wrist.push(jpeg(&wrist));
            }
            out.push(ep);
        }
    }
    out
}

/// MolmoAct trace frames of step t of an episode of `len` steps.
pub fn trace_frames(t: usize, len: usize) -> Vec<usize> {
    (0..K).map(|k| t + k * (len - 1 - t) / (K - 1)).collect()
}

/// The split of a fixture episode.
fn split_of(ep: &FixtureEpisode) -> SplitName {
    match ep.split {
        "val" => SplitName::Val,
        "unseen" => SplitName::Unseen,
        _ => SplitName::Train,
    }
}

/// One fixture episode as the exporter's episode: traces from the gripper pixels, frames as
/// struct{bytes, path} image columns.
fn episode_data(ep: &FixtureEpisode) -> EpisodeData {
    let len = ep.state.len();
    let (mut px, mut norm, mut frames, mut valid) = (vec![], vec![], vec![], vec![]);
    for t in 0..len {
        for f in trace_frames(t, len) {
            px.extend_from_slice(&ep.point_px[f]);
            norm.push(ep.point_px[f][0] / W as f32);
            norm.push(ep.point_px[f][1] / H as f32);
            frames.push(f as i32);
            valid.push(true);
        }
    }
    let names: Vec<String> = (0..len)
        .map(|t| format!("{}_{t}.jpg", ep.episode_index))
        .collect();
    let images = |frames: &[Vec<u8>]| -> ArrayRef {
        let bytes: ArrayRef = Arc::new(BinaryArray::from_iter_values(frames.iter()));
        let paths: ArrayRef = Arc::new(StringArray::from(names.clone()));
        Arc::new(image_array(bytes, paths))
    };
    EpisodeData {
        split: split_of(ep),
        episode_index: ep.episode_index,
        task_index: ep.task_index,
        frame_index: (0..len as i64).collect(),
        timestamp: (0..len).map(|t| t as f64 / 30.0).collect(),
        time_ns: (0..len as i64).map(|t| t * 33_333_333).collect(),
        images: vec![images(&ep.third), images(&ep.wrist)],
        state: ep.state.iter().flatten().copied().collect(),
        action: ep.action.iter().flatten().copied().collect(),
        traces: Some(EpisodeTraces {
            episode_index: ep.episode_index,
            k: K,
            px,
            norm,
            frames,
            valid,
        }),
        outside: 0,
    }
}

/// Write the episodes as a shard directory, through the exporter's own shard writer.
pub fn write(dir: &Path, eps: &[FixtureEpisode], tasks: usize) {
    let camera = |name: &str| ShardCamera {
        name: name.to_string(),
        role: name.to_string(),
        width: W,
        height: H,
        encoding: "jpeg".to_string(),
        source_width: W,
        source_height: H,
        crop: None,
    };
    let cameras = [camera("third_view"), camera("wrist")];
    let mut writer = ShardWriter::new(dir, &cameras, K, ShardOptions::new(u64::MAX));
    for split in SplitName::ALL {
        for ep in eps.iter().filter(|e| split_of(e) == split) {
            writer.write(&episode_data(ep)).unwrap();
        }
    }
    let task_list: Vec<ManifestTask> = (0..tasks)
        .map(|t| ManifestTask {
            task_index: t as i64,
            task: format!("go to goal {t}"),
            group: "table".to_string(),
            unseen: eps
                .iter()
                .any(|e| e.task_index == t as i64 && e.split == "unseen"),
        })
        .collect();
    let names = |n: &[&str]| n.iter().map(|s| s.to_string()).collect();
    writer
        .finish(ShardsSource {
            fps: 30.0,
            state_names: names(&[
                "ee_x", "ee_y", "ee_z", "ee_qx", "ee_qy", "ee_qz", "ee_qw", "gripper",
            ]),
            action_names: names(&["d_x", "d_y", "d_z", "d_rx", "d_ry", "d_rz", "gripper_cmd"]),
            source: "fixture".to_string(),
            split_seed: 0,
            tasks: task_list,
            trace_camera: Some("third_view".to_string()),
        })
        .unwrap();
}

/// A whole fixture directory: 8 tasks of 4 episodes, 2 unseen, with a `val` hold-out.
pub fn shards(dir: &Path) {
    let eps = episodes(8, 4, 2, true, 11);
    write(dir, &eps, 8);
}
