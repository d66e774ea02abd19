//! Test fixture: small shard directories written the way `tracekit export` lays them out
//! (manifest.json, stats.json, <split>/shard-00000.parquet), with rendered JPEG frames.
//! Each task sends the gripper to its own goal on the table, so a prompt of the right task
//! tells the model where the target episode goes.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow::datatypes::{DataType, Field, Fields};
use image::{Rgb, RgbImage};
use parquet::arrow::ArrowWriter;

use crate::rng::Rng;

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
                (rng.uniform() as f32 - 0.5) * 0.2,
                (rng.uniform() as f32 - 0.5) * 0.2,
            ];
            let objects: Vec<([f32; 2], [u8; 3])> = (0..2)
                .map(|i| {
                    (
                        px_of(
                            (rng.uniform() as f32 - 0.5) * 0.8,
                            (rng.uniform() as f32 - 0.5) * 0.8,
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

fn fsl_f32(values: Vec<f32>, width: usize) -> ArrayRef {
    let field = Arc::new(Field::new("item", DataType::Float32, true));
    Arc::new(FixedSizeListArray::new(
        field,
        width as i32,
        Arc::new(Float32Array::from(values)),
        None,
    ))
}

fn images(bytes: Vec<&[u8]>, names: Vec<String>) -> ArrayRef {
    let fields = Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ]);
    let b: ArrayRef = Arc::new(BinaryArray::from_vec(bytes));
    let p: ArrayRef = Arc::new(StringArray::from(names));
    Arc::new(StructArray::new(fields, vec![b, p], None))
}

fn stats_of(rows: &[Vec<f32>]) -> serde_json::Value {
    let dim = rows[0].len();
    let n = rows.len() as f64;
    let mean: Vec<f64> = (0..dim)
        .map(|d| rows.iter().map(|r| f64::from(r[d])).sum::<f64>() / n)
        .collect();
    let std: Vec<f64> = (0..dim)
        .map(|d| {
            (rows
                .iter()
                .map(|r| (f64::from(r[d]) - mean[d]).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        })
        .collect();
    let min: Vec<f64> = (0..dim)
        .map(|d| {
            rows.iter()
                .map(|r| f64::from(r[d]))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let max: Vec<f64> = (0..dim)
        .map(|d| {
            rows.iter()
                .map(|r| f64::from(r[d]))
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .collect();
    serde_json::json!({"count": vec![rows.len(); dim], "mean": mean, "std": std, "min": min, "max": max, "q01": min, "q99": max})
}

/// Write the episodes as a shard directory.
pub fn write(dir: &Path, eps: &[FixtureEpisode], tasks: usize) {
    let mut shards = Vec::new();
    let (mut st, mut ac, mut tp, mut tn) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for split in ["train", "val", "unseen"] {
        let chosen: Vec<&FixtureEpisode> = eps.iter().filter(|e| e.split == split).collect();
        if chosen.is_empty() {
            continue;
        }
        std::fs::create_dir_all(dir.join(split)).unwrap();
        let file = format!("{split}/shard-00000.parquet");
        let mut cols: [Vec<f32>; 4] = Default::default();
        let (mut epi, mut fri, mut tai, mut ts, mut valid) =
            (vec![], vec![], vec![], vec![], vec![]);
        let (mut third, mut wrist, mut names) = (vec![], vec![], vec![]);
        let mut entries = Vec::new();
        let mut row = 0usize;
        for ep in &chosen {
            let len = ep.state.len();
            entries.push(serde_json::json!({"episode_index": ep.episode_index, "task_index": ep.task_index, "row_start": row, "row_count": len}));
            row += len;
            for t in 0..len {
                epi.push(ep.episode_index);
                fri.push(t as i64);
                tai.push(ep.task_index);
                ts.push(t as f64 / 30.0);
                cols[0].extend_from_slice(&ep.state[t]);
                cols[1].extend_from_slice(&ep.action[t]);
                let mut px = Vec::new();
                let mut norm = Vec::new();
                for f in trace_frames(t, len) {
                    px.extend_from_slice(&ep.point_px[f]);
                    norm.push(ep.point_px[f][0] / W as f32);
                    norm.push(ep.point_px[f][1] / H as f32);
                    valid.push(true);
                }
                cols[2].extend_from_slice(&px);
                cols[3].extend_from_slice(&norm);
                third.push(ep.third[t].as_slice());
                wrist.push(ep.wrist[t].as_slice());
                names.push(format!("{}_{t}.jpg", ep.episode_index));
                if split == "train" {
                    st.push(ep.state[t].to_vec());
                    ac.push(ep.action[t].to_vec());
                    tp.push(px.clone());
                    tn.push(norm.clone());
                }
            }
        }
        let bool_field = Arc::new(Field::new("item", DataType::Boolean, true));
        let batch = RecordBatch::try_from_iter(vec![
            ("episode_index", Arc::new(Int64Array::from(epi)) as ArrayRef),
            ("frame_index", Arc::new(Int64Array::from(fri)) as ArrayRef),
            ("task_index", Arc::new(Int64Array::from(tai)) as ArrayRef),
            ("timestamp", Arc::new(Float64Array::from(ts)) as ArrayRef),
            (
                "observation.images.third_view",
                images(third, names.clone()),
            ),
            ("observation.images.wrist", images(wrist, names)),
            (
                "observation.state",
                fsl_f32(std::mem::take(&mut cols[0]), 8),
            ),
            ("action", fsl_f32(std::mem::take(&mut cols[1]), 7)),
            ("trace_px", fsl_f32(std::mem::take(&mut cols[2]), 2 * K)),
            ("trace_norm", fsl_f32(std::mem::take(&mut cols[3]), 2 * K)),
            (
                "trace_valid",
                Arc::new(FixedSizeListArray::new(
                    bool_field,
                    K as i32,
                    Arc::new(BooleanArray::from(valid)),
                    None,
                )) as ArrayRef,
            ),
        ])
        .unwrap();
        let f = std::fs::File::create(dir.join(&file)).unwrap();
        let mut w = ArrowWriter::try_new(f, batch.schema(), None).unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
        let bytes = std::fs::metadata(dir.join(&file)).unwrap().len();
        shards.push(serde_json::json!({"file": file, "split": split, "rows": row, "bytes": bytes, "episodes": entries}));
    }
    let task_list: Vec<serde_json::Value> = (0..tasks)
        .map(|t| {
            let unseen = eps.iter().any(|e| e.task_index == t as i64 && e.split == "unseen");
            serde_json::json!({"task_index": t, "task": format!("go to goal {t}"), "group": "table", "unseen": unseen})
        })
        .collect();
    let manifest = serde_json::json!({
        "format": "tracekit-shards", "version": 1, "k": K, "trace_camera": "third_view", "fps": 30.0,
        "cameras": [
            {"name": "third_view", "role": "third_view", "width": W, "height": H, "encoding": "jpeg", "source_width": W, "source_height": H},
            {"name": "wrist", "role": "wrist", "width": W, "height": H, "encoding": "jpeg", "source_width": W, "source_height": H},
        ],
        "state_names": ["ee_x", "ee_y", "ee_z", "ee_qx", "ee_qy", "ee_qz", "ee_qw", "gripper"],
        "action_names": ["d_x", "d_y", "d_z", "d_rx", "d_ry", "d_rz", "gripper_cmd"],
        "source": "fixture", "split_seed": 0,
        "tasks": task_list, "shards": shards,
    });
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    let stats = serde_json::json!({
        "observation.state": stats_of(&st), "action": stats_of(&ac),
        "trace_px": stats_of(&tp), "trace_norm": stats_of(&tn),
    });
    std::fs::write(
        dir.join("stats.json"),
        serde_json::to_string_pretty(&stats).unwrap(),
    )
    .unwrap();
}

/// A whole fixture directory: 8 tasks of 4 episodes, 2 unseen, with a `val` hold-out.
pub fn shards(dir: &Path) {
    let eps = episodes(8, 4, 2, true, 11);
    write(dir, &eps, 8);
}
