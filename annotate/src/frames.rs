//! Frames out to a pointing model: the chosen third-view frames of a dataset as image files
//! (the stored bytes, not re-encoded) and a `frames.jsonl` index that `--import-points` reads
//! back once a model's answers are added to its rows.
//!
//! The default choice takes N frames per episode by farthest-point sampling on the end-effector
//! position: each pick is the frame farthest from every frame picked so far, in this episode
//! (position and time) and in the episodes before it (position), so a few frames cover both
//! the episode and the workspace, which is what conditions a camera fit from few points.
//!
//! ```text
//! DIR/frames.jsonl     {"episode": 3, "frame": 41, "source": "episode_0003", "time_ns": ...,
//!                       "file": "images/ep000003_f000041.jpg", "width": 320, "height": 240}
//! DIR/images/ep000003_f000041.jpg
//! ```

use std::path::{Path, PathBuf};

use serde::Serialize;
use tracekit_schema::{DatasetReader, Progress, StepProjection};

use crate::error::{Error, ImageProblem, Result};

/// Which frames of each episode to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameChoice {
    /// N frames per episode, spread over the episode and the workspace.
    PerEpisode(usize),
    /// Every Nth frame (0, N, 2N, ...).
    Every(usize),
}

/// Options of [`write_frames`].
#[derive(Clone, Debug)]
pub struct FramesOptions {
    /// The camera's name; default: the first third-view camera.
    pub camera: Option<String>,
    /// Which frames of each episode.
    pub choice: FrameChoice,
    /// Episode indices (default: all).
    pub episodes: Option<Vec<i64>>,
}

impl Default for FramesOptions {
    fn default() -> Self {
        FramesOptions::new()
    }
}

impl FramesOptions {
    /// Five frames per episode of the first third-view camera.
    pub fn new() -> FramesOptions {
        FramesOptions {
            camera: None,
            choice: FrameChoice::PerEpisode(5),
            episodes: None,
        }
    }
    /// The camera's name (`None`: the first third-view camera).
    pub fn camera(mut self, camera: Option<String>) -> Self {
        self.camera = camera;
        self
    }
    /// Which frames of each episode.
    pub fn choice(mut self, choice: FrameChoice) -> Self {
        self.choice = choice;
        self
    }
    /// Episode indices (`None`: all).
    pub fn episodes(mut self, episodes: Option<Vec<i64>>) -> Self {
        self.episodes = episodes;
        self
    }
}

/// One row of `frames.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub(crate) struct FrameRow {
    pub episode: i64,
    pub frame: i64,
    /// The file stem of the episode's source recording.
    pub source: String,
    pub time_ns: i64,
    /// The image, relative to the output folder.
    pub file: String,
    pub width: u32,
    pub height: u32,
}

/// What [`write_frames`] wrote.
#[derive(Clone, Debug, Serialize)]
pub struct FramesSummary {
    /// The camera's name.
    pub camera: String,
    /// Episodes written.
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
    /// Bytes of the images written.
    pub bytes: u64,
    /// The output folder.
    pub out: PathBuf,
}

/// The file name of `frames.jsonl` inside the output folder.
pub const FRAMES_JSONL: &str = "frames.jsonl";

/// In-episode weight of time against position: a whole episode apart counts as this many
/// metres, so that a pause (many frames at one position) is not sampled twice.
const TIME_WEIGHT_M: f64 = 0.05;

/// Farthest-point sampling: `n` indices of `positions` (an episode's end-effector positions in
/// frame order), each the farthest from the picks so far and from `earlier` (positions picked
/// in other episodes). The first pick without `earlier` is the frame farthest from the episode's
/// mean position. Returned in frame order.
pub(crate) fn farthest_frames(
    positions: &[[f64; 3]],
    n: usize,
    earlier: &[[f64; 3]],
) -> Vec<usize> {
    let len = positions.len();
    if n >= len {
        return (0..len).collect();
    }
    let d2 = |a: &[f64; 3], b: &[f64; 3]| {
        (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
    };
    let span = (len.max(2) - 1) as f64;
    let mut nearest: Vec<f64> = positions
        .iter()
        .map(|p| {
            earlier
                .iter()
                .map(|q| d2(p, q))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let mut picks: Vec<usize> = Vec::with_capacity(n);
    let take = |best: usize, nearest: &mut Vec<f64>, picks: &mut Vec<usize>| {
        picks.push(best);
        for (i, p) in positions.iter().enumerate() {
            let dt = TIME_WEIGHT_M * (i as f64 - best as f64) / span;
            nearest[i] = nearest[i].min(d2(p, &positions[best]) + dt * dt);
        }
    };
    if earlier.is_empty() {
        let m = positions
            .iter()
            .fold([0.0; 3], |a, p| [a[0] + p[0], a[1] + p[1], a[2] + p[2]])
            .map(|v| v / len as f64);
        let first = (0..len)
            .max_by(|&a, &b| {
                d2(&positions[a], &m)
                    .total_cmp(&d2(&positions[b], &m))
                    .then(b.cmp(&a))
            })
            .unwrap_or(0);
        take(first, &mut nearest, &mut picks);
    }
    while picks.len() < n {
        let best = (0..len)
            .filter(|i| !picks.contains(i))
            .max_by(|&a, &b| nearest[a].total_cmp(&nearest[b]).then(b.cmp(&a)));
        let Some(best) = best else { break };
        take(best, &mut nearest, &mut picks);
    }
    picks.sort_unstable();
    picks
}

fn extension(encoding: &str) -> &'static str {
    match encoding.to_ascii_lowercase().as_str() {
        "png" => "png",
        _ => "jpg",
    }
}

/// Write the chosen frames of `reader`'s dataset into `out` (which must not exist or be
/// empty): built in a hidden sibling folder and renamed into place when complete. `progress`
/// advances by one after each episode.
pub fn write_frames(
    reader: &DatasetReader,
    out: &Path,
    opts: &FramesOptions,
    progress: &dyn Progress,
) -> Result<FramesSummary> {
    let (camera_index, camera) = crate::stage::pick_camera(reader, opts.camera.as_deref())?;
    match opts.choice {
        FrameChoice::PerEpisode(0) | FrameChoice::Every(0) => {
            return Err(Error::ZeroFrames);
        }
        _ => {}
    }
    // The stage's selection: every episode once, sorted, each checked to exist.
    let episodes = crate::stage::select(reader, opts.episodes.as_deref())?;
    if out.exists() {
        let empty = std::fs::read_dir(out)
            .map_err(|e| Error::io(out, e))?
            .next()
            .is_none();
        if !empty {
            return Err(Error::OutputNotEmpty {
                path: out.to_path_buf(),
            });
        }
    }
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "frames".into());
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let result = (|| -> Result<FramesSummary> {
        let images = tmp.join("images");
        std::fs::create_dir_all(&images).map_err(|e| Error::io(&images, e))?;
        let ext = extension(&camera.encoding);
        let mut rows = Vec::new();
        let mut earlier: Vec<[f64; 3]> = Vec::new();
        let mut bytes = 0u64;
        for &ep in &episodes {
            let record = reader.episode(ep)?;
            let steps = reader.read_steps(ep, &StepProjection::cameras(&[camera.name.as_str()]))?;
            let positions: Vec<[f64; 3]> = steps
                .iter()
                .map(|s| [s.state[0], s.state[1], s.state[2]].map(f64::from))
                .collect();
            let picks: Vec<usize> = match opts.choice {
                FrameChoice::PerEpisode(n) => {
                    let finite: Vec<bool> = positions
                        .iter()
                        .map(|p| p.iter().all(|v| v.is_finite()))
                        .collect();
                    let usable: Vec<usize> = (0..steps.len()).filter(|&i| finite[i]).collect();
                    let pos: Vec<[f64; 3]> = usable.iter().map(|&i| positions[i]).collect();
                    farthest_frames(&pos, n, &earlier)
                        .into_iter()
                        .map(|j| usable[j])
                        .collect()
                }
                FrameChoice::Every(n) => (0..steps.len()).step_by(n).collect(),
            };
            let source = Path::new(&record.source)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| record.source.clone());
            for &i in &picks {
                let image = steps[i]
                    .images
                    .get(camera_index)
                    .filter(|im| !im.bytes.is_empty());
                let Some(image) = image else {
                    return Err(Error::Image {
                        episode: ep,
                        frame: i as i64,
                        camera: camera.name.clone(),
                        source: ImageProblem::Missing,
                    });
                };
                let file = format!("images/ep{ep:06}_f{i:06}.{ext}");
                let path = tmp.join(&file);
                std::fs::write(&path, &image.bytes).map_err(|e| Error::io(&path, e))?;
                bytes += image.bytes.len() as u64;
                rows.push(FrameRow {
                    episode: ep,
                    frame: i as i64,
                    source: source.clone(),
                    time_ns: steps[i].time_ns,
                    file,
                    width: camera.width,
                    height: camera.height,
                });
                if positions[i].iter().all(|v| v.is_finite()) {
                    earlier.push(positions[i]);
                }
            }
            progress.advance(1);
        }
        let mut text = String::new();
        for row in &rows {
            let line = serde_json::to_string(row).map_err(|source| Error::Json {
                path: out.join(FRAMES_JSONL),
                source,
            })?;
            text.push_str(&line);
            text.push('\n');
        }
        let index = tmp.join(FRAMES_JSONL);
        std::fs::write(&index, text).map_err(|e| Error::io(&index, e))?;
        Ok(FramesSummary {
            camera: camera.name.clone(),
            episodes: episodes.len(),
            frames: rows.len(),
            bytes,
            out: out.to_path_buf(),
        })
    })();
    match result {
        Ok(summary) => {
            if out.exists() {
                std::fs::remove_dir(out).map_err(|e| Error::io(out, e))?;
            }
            std::fs::rename(&tmp, out).map_err(|e| Error::io(out, e))?;
            Ok(summary)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn farthest_frames_spread_over_the_path() {
        // Out along x, a long pause at the far end, back: the picks cover both ends and the
        // middle, not the pause.
        let mut path: Vec<[f64; 3]> = (0..50).map(|i| [i as f64 * 0.01, 0.0, 0.1]).collect();
        path.extend(std::iter::repeat_n([0.49, 0.0, 0.1], 100));
        path.extend((0..50).map(|i| [0.49 - i as f64 * 0.01, 0.0, 0.2]));
        let picks = farthest_frames(&path, 4, &[]);
        assert_eq!(picks.len(), 4);
        let in_pause = picks.iter().filter(|&&i| (50..150).contains(&i)).count();
        assert!(in_pause <= 1, "{picks:?}");
        let xs: Vec<f64> = picks.iter().map(|&i| path[i][0]).collect();
        assert!(
            xs.iter().any(|x| *x < 0.1) && xs.iter().any(|x| *x > 0.4),
            "{xs:?}"
        );
        // Everything when asking for more frames than there are.
        assert_eq!(farthest_frames(&path[..3], 5, &[]), vec![0, 1, 2]);
        // Earlier picks push new ones away from them.
        let picks = farthest_frames(&path[..50], 1, &[[0.0, 0.0, 0.1]]);
        assert_eq!(picks, vec![49]);
    }
}
