//! Logging one episode into a Rerun recording: entity paths, timelines, what is drawn how.
//!
//! Every episode uses the same entity paths, so one blueprint lays out all of them and the
//! viewer's recording list steps from episode to episode.
//!
//! Pixel convention: the dataset puts integer coordinates at pixel centres (OpenCV); Rerun's
//! 2-D space puts the image's top-left *corner* at (0, 0), so pixel centres sit at +0.5.
//! Every 2-D coordinate and the pinhole's principal point are shifted by [`PIXEL_CENTRE`].

use rerun::components::MediaType;
use rerun::datatypes::{Quaternion, Rgba32};
use rerun::{
    Boxes2D, Color, EncodedImage, LineStrips2D, LineStrips3D, Pinhole, Points2D, Points3D,
    RecordingStream, Scalars, SeriesLines, TextDocument, TimeColumn, Transform3D, ViewCoordinates,
};
use tracekit_schema::format::{ACTION_DIM, STATE_DIM};
use tracekit_schema::{Camera, CameraMeta, DatasetMeta, EpisodeRecord, ImageFlip};

use crate::annotations::{AnnotationInfo, EpisodeAnnotations, EpisodeFlags, FramePoint, StepTrace};
use crate::error::{Error, Result};
use crate::frames::EpisodeFrames;

/// Offset from dataset pixel coordinates (centres at integers) to Rerun's 2-D space.
pub const PIXEL_CENTRE: f32 = 0.5;

/// Timeline of the step number within the episode.
pub const TIMELINE_FRAME: &str = "frame_index";
/// Timeline of seconds from the episode start.
pub const TIMELINE_TIMESTAMP: &str = "timestamp";
/// Timeline of the recording clock (`time_ns`).
pub const TIMELINE_CLOCK: &str = "recording_clock";

/// Entity paths shared by every episode.
pub mod paths {
    /// The robot base frame (3-D, z up).
    pub const WORLD: &str = "world";
    /// End-effector path over the whole episode (3-D line strip).
    pub const EE_PATH: &str = "world/ee_path";
    /// End-effector position of the current step (3-D point).
    pub const EE: &str = "world/ee";
    /// The third-view camera's pose in the base frame (when calibrated).
    pub const THIRD_VIEW: &str = "world/third_view";
    /// The stored third-view image's 2-D space (the pinhole, when calibrated).
    pub const THIRD_VIEW_IMAGE: &str = "world/third_view/image";
    /// The third-view image as stored (JPEG/PNG bytes).
    pub const THIRD_VIEW_RGB: &str = "world/third_view/image/rgb";
    /// The step's trace: the valid points joined as line strips.
    pub const TRACE: &str = "world/third_view/image/trace";
    /// The step's trace points, coloured from now (k = 0) to the episode end (k = K-1).
    pub const TRACE_POINTS: &str = "world/third_view/image/trace_points";
    /// The annotated gripper point, coloured by its flags.
    pub const GRIPPER: &str = "world/third_view/image/gripper";
    /// A thin box around the gripper point carrying its confidence and flags as a label.
    pub const GRIPPER_LABEL: &str = "world/third_view/image/gripper_label";
    /// State components (position, orientation) as scalar series.
    pub const STATE: &str = "state";
    /// Action components as scalar series.
    pub const ACTION: &str = "action";
    /// Gripper state and command.
    pub const GRIPPER_SERIES: &str = "gripper";
    /// Annotation confidence per frame.
    pub const CONFIDENCE: &str = "annotation/confidence";
    /// Task label, outcome, flags (markdown).
    pub const EPISODE: &str = "episode";

    /// The image of a camera other than the third view.
    pub fn camera_image(camera: &str) -> String {
        format!("cameras/{}/image", super::entity_name(camera))
    }
}

/// An entity path part from a user-given name (dataset.json names are free text).
pub(crate) fn entity_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "_".to_string() } else { s }
}

const fn rgb(r: u8, g: u8, b: u8) -> Color {
    Color(Rgba32::from_rgb(r, g, b))
}

/// The trace line (cyan: rare in table-top scenes, apart from the trace-point ramp's hues).
pub(crate) const TRACE_COLOR: Color = rgb(0, 200, 255);
/// Trace point k = 0 (now) ...
pub(crate) const TRACE_START_COLOR: Color = rgb(255, 230, 40);
/// ... to k = K-1 (the episode end): yellow to red.
pub(crate) const TRACE_END_COLOR: Color = rgb(255, 30, 20);
const GRIPPER_OK: Color = rgb(40, 230, 60);
const GRIPPER_FILLED: Color = rgb(255, 210, 0);
const GRIPPER_FLAGGED: Color = rgb(255, 60, 40);
/// The label box: near-white text (the label takes the box's colour) on the viewer's dark
/// label background, readable over any image and apart from the flag colours.
const GRIPPER_LABEL_COLOR: Color = rgb(240, 240, 240);
const EE_COLOR: Color = rgb(230, 40, 210);
/// Gripper state and command: a solid blue and a thinner orange, apart where they overlap.
const GRIPPER_STATE_COLOR: Color = rgb(60, 140, 255);
const GRIPPER_COMMAND_COLOR: Color = rgb(255, 150, 30);
/// Colours of the components of one plot (x, y, z, then rotations), told apart in a legend.
const SERIES_PALETTE: [Color; 7] = [
    rgb(235, 80, 70),
    rgb(90, 200, 90),
    rgb(80, 140, 255),
    rgb(240, 190, 40),
    rgb(200, 110, 230),
    rgb(60, 210, 210),
    rgb(200, 200, 200),
];

/// Sizes in image pixels scale with the image, so marks look alike on any camera
/// resolution (they are given for a 480-pixel-high image).
fn image_scale(height: u32) -> f32 {
    (height as f32 / 480.0).max(0.1)
}

/// Sizes of the marks drawn over the third view, in its image pixels.
#[derive(Debug, Clone, Copy)]
struct Marks {
    line: f32,
    point: f32,
    gripper: f32,
}

impl Marks {
    fn for_height(height: u32) -> Marks {
        let s = image_scale(height);
        Marks {
            line: 3.0 * s,
            point: 6.0 * s,
            gripper: 10.0 * s,
        }
    }
}

/// Everything about one episode that gets logged.
pub(crate) struct EpisodeView<'a> {
    pub meta: &'a DatasetMeta,
    pub record: &'a EpisodeRecord,
    pub task: &'a str,
    pub frames: &'a EpisodeFrames,
    /// Cameras whose images are in `frames.images`, in that order.
    pub cameras: &'a [&'a CameraMeta],
    pub annotations: Option<&'a EpisodeAnnotations>,
    pub annotation_info: Option<&'a AnnotationInfo>,
    /// The third-view calibration to draw (dataset's, else the annotation's camera fit).
    pub calibration: Option<&'a Camera>,
}

/// Counts of what was logged for one episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoggedEpisode {
    /// Steps logged.
    pub frames: usize,
    /// Images logged, over every camera.
    pub images: usize,
    /// Bytes of the encoded images logged.
    pub image_bytes: u64,
    /// Steps whose trace was drawn.
    pub traces: usize,
}

/// Where the episode's clock is: a wall clock (nanoseconds since 1970) or a simulation clock.
fn clock_column(time_ns: &[i64]) -> TimeColumn {
    // Anything after 1980 is taken as a wall clock; simulators count from 0.
    const WALL_CLOCK_MIN_NS: i64 = 315_532_800_000_000_000;
    if time_ns.first().is_some_and(|&t| t >= WALL_CLOCK_MIN_NS) {
        TimeColumn::new_timestamp_nanos_since_epoch(TIMELINE_CLOCK, time_ns.iter().copied())
    } else {
        TimeColumn::new_duration_nanos(TIMELINE_CLOCK, time_ns.iter().copied())
    }
}

fn media_type(encoding: &str) -> Option<MediaType> {
    match encoding.to_ascii_lowercase().as_str() {
        "jpeg" | "jpg" => Some(MediaType::jpeg()),
        "png" => Some(MediaType::png()),
        _ => None,
    }
}

fn stored_px(p: [f32; 2]) -> [f32; 2] {
    [p[0] + PIXEL_CENTRE, p[1] + PIXEL_CENTRE]
}

/// The trace's valid points as strips: an invalid point breaks the strip rather than being
/// bridged, so a gap in the annotation stays visible.
pub(crate) fn trace_strips(trace: &StepTrace) -> Vec<Vec<[f32; 2]>> {
    let mut strips = Vec::new();
    let mut current: Vec<[f32; 2]> = Vec::new();
    for (p, &valid) in trace.points_px.iter().zip(&trace.valid) {
        if valid && p[0].is_finite() && p[1].is_finite() {
            current.push(stored_px(*p));
        } else if !current.is_empty() {
            strips.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        strips.push(current);
    }
    strips
}

/// Colour of trace point k of K: from yellow (now) to red (the episode end).
pub(crate) fn ramp(k: usize, count: usize) -> Color {
    let t = if count > 1 {
        k as f32 / (count - 1) as f32
    } else {
        0.0
    };
    let [r0, g0, b0, _] = TRACE_START_COLOR.0.to_array();
    let [r1, g1, b1, _] = TRACE_END_COLOR.0.to_array();
    let lerp = |a: u8, b: u8| (f32::from(a) + (f32::from(b) - f32::from(a)) * t).round() as u8;
    Color::from_rgb(lerp(r0, r1), lerp(g0, g1), lerp(b0, b1))
}

fn gripper_label(point: &FramePoint) -> String {
    let mut label = format!("{:.2}", point.confidence);
    for flag in &point.flags {
        label.push(' ');
        label.push_str(flag);
    }
    label
}

fn gripper_color(point: &FramePoint) -> Color {
    if point.flags.iter().any(|f| f != "filled") {
        GRIPPER_FLAGGED
    } else if point.flags.is_empty() {
        GRIPPER_OK
    } else {
        GRIPPER_FILLED
    }
}

impl EpisodeView<'_> {
    /// Logs the episode into `rec`.
    pub fn log(&self, rec: &RecordingStream) -> Result<LoggedEpisode> {
        let frames = self.frames;
        let n = frames.len();
        let mut logged = LoggedEpisode {
            frames: n,
            ..LoggedEpisode::default()
        };
        // The time of logging means nothing to an audit; the episode's own clocks do.
        rec.set_log_time_enabled(false);
        self.log_static(rec)?;
        self.log_series(rec)?;

        for (camera_slot, camera) in self.cameras.iter().enumerate() {
            let Some(images) = frames.images.get(camera_slot) else {
                continue;
            };
            let media = media_type(&camera.encoding);
            let entity =
                if Some(camera.name.as_str()) == self.meta.third_view().map(|c| c.name.as_str()) {
                    paths::THIRD_VIEW_RGB.to_string()
                } else {
                    paths::camera_image(&camera.name)
                };
            for (row, image) in images.iter().enumerate() {
                let Some(bytes) = image else { continue };
                self.set_time(rec, row);
                logged.images += 1;
                logged.image_bytes += bytes.len() as u64;
                let mut archetype = EncodedImage::from_file_contents(bytes.clone());
                if let Some(media) = &media {
                    archetype = archetype.with_media_type(media.clone());
                }
                rec.log(entity.as_str(), &archetype)?;
            }
        }

        if let Some(annotations) = self.annotations {
            let marks = Marks::for_height(self.annotation_height());
            for row in 0..n {
                let frame = frames.frame_index[row];
                self.set_time(rec, row);
                if let Some(trace) = annotations.traces.get(&frame) {
                    logged.traces += 1;
                    let strips = trace_strips(trace);
                    rec.log(
                        paths::TRACE,
                        &LineStrips2D::new(strips)
                            .with_colors([TRACE_COLOR])
                            .with_radii([marks.line]),
                    )?;
                    let k = trace.points_px.len();
                    let (points, colors): (Vec<[f32; 2]>, Vec<Color>) = trace
                        .points_px
                        .iter()
                        .zip(&trace.valid)
                        .enumerate()
                        .filter(|(_, (p, valid))| **valid && p[0].is_finite() && p[1].is_finite())
                        .map(|(i, (p, _))| (stored_px(*p), ramp(i, k)))
                        .unzip();
                    rec.log(
                        paths::TRACE_POINTS,
                        &Points2D::new(points)
                            .with_colors(colors)
                            .with_radii([marks.point]),
                    )?;
                } else {
                    rec.log(
                        paths::TRACE,
                        &LineStrips2D::new(Vec::<Vec<[f32; 2]>>::new()),
                    )?;
                    rec.log(paths::TRACE_POINTS, &Points2D::new(Vec::<[f32; 2]>::new()))?;
                }
                match annotations.points.get(&frame) {
                    Some(
                        point @ FramePoint {
                            point_px: Some(px), ..
                        },
                    ) => {
                        let at = stored_px(*px);
                        rec.log(
                            paths::GRIPPER,
                            &Points2D::new([at])
                                .with_colors([gripper_color(point)])
                                .with_radii([marks.gripper]),
                        )?;
                        // The label hangs below the box, clear of the point; a label takes
                        // its entity's colour, so it lives on its own near-white entity.
                        let half = marks.gripper + marks.line;
                        rec.log(
                            paths::GRIPPER_LABEL,
                            &Boxes2D::from_centers_and_half_sizes([at], [(half, half)])
                                .with_colors([GRIPPER_LABEL_COLOR])
                                .with_radii([0.25 * marks.line])
                                .with_labels([gripper_label(point)])
                                .with_show_labels(true),
                        )?;
                    }
                    _ => {
                        rec.log(paths::GRIPPER, &Points2D::new(Vec::<[f32; 2]>::new()))?;
                        rec.log(paths::GRIPPER_LABEL, &Boxes2D::clear_fields())?;
                    }
                }
            }
            self.log_confidence(rec, annotations)?;
        }
        rec.reset_time();
        Ok(logged)
    }

    /// Height of the image the annotation's pixels refer to (the third view's).
    fn annotation_height(&self) -> u32 {
        self.meta
            .third_view()
            .map(|c| c.height)
            .or_else(|| self.calibration.map(|c| c.height))
            .unwrap_or(480)
    }

    fn set_time(&self, rec: &RecordingStream, row: usize) {
        let frames = self.frames;
        rec.set_time_sequence(TIMELINE_FRAME, frames.frame_index[row]);
        rec.set_duration_secs(TIMELINE_TIMESTAMP, frames.timestamp[row]);
        let t = frames.time_ns[row];
        const WALL_CLOCK_MIN_NS: i64 = 315_532_800_000_000_000;
        if frames
            .time_ns
            .first()
            .is_some_and(|&t0| t0 >= WALL_CLOCK_MIN_NS)
        {
            rec.set_timestamp_nanos_since_epoch(TIMELINE_CLOCK, t);
        } else {
            rec.set_time(
                TIMELINE_CLOCK,
                std::time::Duration::from_nanos(t.max(0) as u64),
            );
        }
    }

    fn time_columns(&self) -> [TimeColumn; 3] {
        let frames = self.frames;
        [
            TimeColumn::new_sequence(TIMELINE_FRAME, frames.frame_index.iter().copied()),
            TimeColumn::new_duration_secs(TIMELINE_TIMESTAMP, frames.timestamp.iter().copied()),
            clock_column(&frames.time_ns),
        ]
    }

    fn log_static(&self, rec: &RecordingStream) -> Result<()> {
        rec.log_static(
            paths::EPISODE,
            &TextDocument::from_markdown(self.markdown()),
        )?;
        rec.log_static(paths::WORLD, &ViewCoordinates::RIGHT_HAND_Z_UP())?;
        if let Some(camera) = self.calibration {
            log_camera(rec, camera)?;
        }
        let path: Vec<[f32; 3]> = self
            .frames
            .state
            .iter()
            .map(|s| [s[0], s[1], s[2]])
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        rec.log_static(
            paths::EE_PATH,
            &LineStrips3D::new([path])
                .with_colors([EE_COLOR])
                .with_radii([0.002]),
        )?;
        Ok(())
    }

    /// State, action, gripper and the end-effector point as columns: one chunk per series.
    fn log_series(&self, rec: &RecordingStream) -> Result<()> {
        let meta = self.meta;
        let frames = self.frames;
        let name = |names: &[String], i: usize, fallback: &str| -> String {
            names
                .get(i)
                .cloned()
                .unwrap_or_else(|| format!("{fallback}{i}"))
        };
        // (entity, legend name, colour, line width, values)
        let mut series: Vec<(String, String, Color, f32, Vec<f64>)> = Vec::new();
        for i in 0..STATE_DIM {
            let label = name(&meta.state_names, i, "state_");
            let (entity, color, width) = match i {
                0..=2 => (
                    format!("{}/position/{}", paths::STATE, entity_name(&label)),
                    SERIES_PALETTE[i],
                    1.5,
                ),
                3..=6 => (
                    format!("{}/orientation/{}", paths::STATE, entity_name(&label)),
                    SERIES_PALETTE[i - 3],
                    1.5,
                ),
                _ => (
                    format!("{}/state", paths::GRIPPER_SERIES),
                    GRIPPER_STATE_COLOR,
                    3.0,
                ),
            };
            let values = frames.state.iter().map(|s| f64::from(s[i])).collect();
            series.push((entity, label, color, width, values));
        }
        for i in 0..ACTION_DIM {
            let label = name(&meta.action_names, i, "action_");
            let (entity, color, width) = if i + 1 == ACTION_DIM {
                (
                    format!("{}/command", paths::GRIPPER_SERIES),
                    GRIPPER_COMMAND_COLOR,
                    1.5,
                )
            } else {
                (
                    format!("{}/{}", paths::ACTION, entity_name(&label)),
                    SERIES_PALETTE[i % SERIES_PALETTE.len()],
                    1.5,
                )
            };
            let values = frames.action.iter().map(|a| f64::from(a[i])).collect();
            series.push((entity, label, color, width, values));
        }
        for (entity, label, color, width, values) in series {
            rec.log_static(
                entity.as_str(),
                &SeriesLines::new()
                    .with_names([label])
                    .with_colors([color])
                    .with_widths([width]),
            )?;
            rec.send_columns(
                entity.as_str(),
                self.time_columns(),
                Scalars::new(values).columns_of_unit_batches()?,
            )?;
        }
        let ee: Vec<[f32; 3]> = frames.state.iter().map(|s| [s[0], s[1], s[2]]).collect();
        rec.send_columns(
            paths::EE,
            self.time_columns(),
            Points3D::update_fields()
                .with_positions(ee)
                .with_radii(vec![0.01f32; frames.len()])
                .with_colors(vec![EE_COLOR; frames.len()])
                .columns_of_unit_batches()?,
        )?;
        Ok(())
    }

    fn log_confidence(
        &self,
        rec: &RecordingStream,
        annotations: &EpisodeAnnotations,
    ) -> Result<()> {
        let frames = self.frames;
        let rows: Vec<usize> = (0..frames.len())
            .filter(|&r| annotations.points.contains_key(&frames.frame_index[r]))
            .collect();
        if rows.is_empty() {
            return Ok(());
        }
        let confidence: Vec<f64> = rows
            .iter()
            .filter_map(|&r| annotations.points.get(&frames.frame_index[r]))
            .map(|p| {
                if p.point_px.is_some() {
                    f64::from(p.confidence)
                } else {
                    0.0
                }
            })
            .collect();
        let times = [
            TimeColumn::new_sequence(TIMELINE_FRAME, rows.iter().map(|&r| frames.frame_index[r])),
            TimeColumn::new_duration_secs(
                TIMELINE_TIMESTAMP,
                rows.iter().map(|&r| frames.timestamp[r]),
            ),
            clock_column(&rows.iter().map(|&r| frames.time_ns[r]).collect::<Vec<_>>()),
        ];
        rec.log_static(
            paths::CONFIDENCE,
            &SeriesLines::new()
                .with_names(["confidence"])
                .with_colors([GRIPPER_OK]),
        )?;
        rec.send_columns(
            paths::CONFIDENCE,
            times,
            Scalars::new(confidence).columns_of_unit_batches()?,
        )?;
        Ok(())
    }

    /// The episode card: one short line per fact, so all of it fits the card's panel.
    fn markdown(&self) -> String {
        let r = self.record;
        let frames = self.frames;
        let duration = frames.timestamp.last().copied().unwrap_or(0.0);
        let mut md = format!(
            "### Episode {} · {}\n\n- **task:** {}\n- **frames:** {} ({:.2} s at {} fps)\n- **source:** `{}`\n",
            r.episode_index,
            if r.success { "success" } else { "failure" },
            self.task,
            frames.len(),
            duration,
            self.meta.fps,
            r.source,
        );
        match (self.annotation_info, self.annotations) {
            (Some(info), Some(ann)) => {
                let flags = info
                    .episodes
                    .get(&r.episode_index)
                    .cloned()
                    .unwrap_or_default();
                let valid = ann.points.values().filter(|p| p.point_px.is_some()).count();
                md.push_str(&format!(
                    "- **annotation:** {}, K = {}, gripper found in {} of {} frames\n{}",
                    info.method.as_deref().unwrap_or("unknown"),
                    info.k.map_or_else(|| "?".to_string(), |k| k.to_string()),
                    valid,
                    ann.points.len(),
                    flag_lines(&flags),
                ));
                md.push_str(
                    "- **gripper point:** green = confident, yellow = filled by interpolation, red = flagged; its label: confidence and flags\n- **trace:** cyan line; points from yellow (now) to red (episode end); an invalid point is left out and breaks the line\n",
                );
            }
            _ => md.push_str("- _no annotations: run `tracekit annotate` to see traces_\n"),
        }
        if self.calibration.is_none() {
            md.push_str(
                "- _no third-view calibration: the 3-D view shows the end-effector path only_\n",
            );
        }
        md
    }
}

fn flag_lines(flags: &EpisodeFlags) -> String {
    format!(
        "- **flagged:** {}\n- **frames:** {} low confidence · {} jumps · {} outside · {} rejected · {} in gaps · {} filled\n",
        if flags.is_flagged() {
            format!("yes ({})", flags.names.join(", "))
        } else {
            "no".to_string()
        },
        flags.low_confidence,
        flags.jump,
        flags.outside,
        flags.rejected,
        flags.gap,
        flags.filled
    )
}

/// The camera's pose in the base frame and its pinhole, such that the stored image (flipped
/// or not) lands on the frustum the way the calibration projects points into it.
fn log_camera(rec: &RecordingStream, camera: &Camera) -> Result<()> {
    let k = &camera.intrinsics;
    let (w, h) = (camera.width as f32, camera.height as f32);
    // The stored image is the pinhole image mirrored: mirror the camera frame's axis and the
    // principal point the same way (in Rerun's corner-origin pixel space).
    let (sx, sy) = match camera.flip {
        ImageFlip::None => (1.0, 1.0),
        ImageFlip::Vertical => (1.0, -1.0),
        ImageFlip::Horizontal => (-1.0, 1.0),
        ImageFlip::Both => (-1.0, -1.0),
    };
    let mut cx = k.cx as f32 + PIXEL_CENTRE;
    let mut cy = k.cy as f32 + PIXEL_CENTRE;
    if sx < 0.0 {
        cx = w - cx;
    }
    if sy < 0.0 {
        cy = h - cy;
    }
    let (fx, fy) = (k.fx as f32, k.fy as f32);
    if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
        return Err(Error::FocalLength { fx, fy });
    }
    let mut transform = Transform3D::new().with_scale([sx, sy, 1.0]);
    if let Some(pose) = &camera.base_from_camera {
        let t = pose.xyz();
        let q = pose.xyzw();
        transform = transform
            .with_translation([t[0] as f32, t[1] as f32, t[2] as f32])
            .with_quaternion(Quaternion::from_xyzw([
                q[0] as f32,
                q[1] as f32,
                q[2] as f32,
                q[3] as f32,
            ]));
    }
    rec.log_static(paths::THIRD_VIEW, &transform)?;
    rec.log_static(
        paths::THIRD_VIEW_IMAGE,
        &Pinhole::new([[fx, 0.0, 0.0], [0.0, fy, 0.0], [cx, cy, 1.0]])
            .with_resolution([w, h])
            .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
            .with_image_plane_distance(0.1),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_points_break_the_trace() {
        let trace = StepTrace {
            points_px: vec![
                [1.0, 1.0],
                [2.0, 2.0],
                [9.0, 9.0],
                [3.0, 3.0],
                [f32::NAN, 0.0],
            ],
            frames: vec![0, 1, 2, 3, 4],
            valid: vec![true, true, false, true, true],
        };
        let strips = trace_strips(&trace);
        assert_eq!(strips, vec![vec![[1.5, 1.5], [2.5, 2.5]], vec![[3.5, 3.5]]]);
    }

    #[test]
    fn names_become_entity_parts() {
        assert_eq!(entity_name("ee x/1"), "ee_x_1");
        assert_eq!(paths::camera_image("wrist"), "cameras/wrist/image");
    }
}
