//! Points computed elsewhere: CSV, JSONL, and raw Molmo / Molmo2 answers.
//!
//! Each row names an episode (its `episode_index`, or its source recording's name such as
//! `episode_0003`), a frame (`frame_index`), and either a point or a model's raw answer:
//!
//! ```text
//! episode,frame,x,y,score                     # CSV with a header; score optional
//! 0,12,161.5,80.25,0.9
//! {"episode": 0, "frame": 13, "x": 0.51, "y": 0.33}             # JSONL
//! {"episode": 0, "frame": 14, "answer": "<point x=\"61.5\" y=\"40.4\" alt=\"gripper\">gripper</point>"}
//! ```
//!
//! Plain `x`, `y` are pixels of the stored image or normalised to 0..1 (divided by width and
//! height), as [`ImportOptions::units`] says. Answers (a column or key named `answer`, `text`,
//! `output` or `response`) are parsed in Molmo's formats whatever the units: `<point x=".." y="..">`
//! and `<points x1=".." y1=".." ...>` are percent of width/height; Molmo2's
//! `<points coords="[frame] idx x y [idx x y ...]">` is on a 0..1000 scale. An answer with no
//! point ("There are none.") is a frame where the model found no gripper. The first point of an
//! answer is used.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use regex::Regex;
use tracekit_schema::{DatasetReader, EpisodeRecord, format};

use crate::error::{AnswerProblem, Error, FileProblem, ImportProblem, Result, RowProblem};
use crate::method::{EpisodeInput, FramePoint, PointMethod};

/// How plain `x`, `y` values are expressed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PointUnits {
    /// Pixels of the stored image.
    #[default]
    Pixels,
    /// 0..1 of the image width and height.
    Normalized,
}

/// File formats of imported points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ImportFormat {
    /// Comma-separated values with a header row.
    Csv,
    /// One JSON object per line.
    Jsonl,
}

/// Options of [`ImportedPoints::load`].
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    /// Units of plain x, y values.
    pub units: PointUnits,
    /// The format; by default from the extension (`.csv`; `.jsonl`, `.ndjson`, `.json`).
    pub format: Option<ImportFormat>,
}

impl ImportOptions {
    /// Pixels, the format from the extension.
    pub fn new() -> ImportOptions {
        ImportOptions::default()
    }
    /// Units of plain x, y values.
    pub fn units(mut self, units: PointUnits) -> Self {
        self.units = units;
        self
    }
    /// Force a format instead of guessing it from the extension.
    pub fn format(mut self, format: Option<ImportFormat>) -> Self {
        self.format = format;
        self
    }
}

/// Which episode a row names.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum EpisodeKey {
    /// The dataset's episode index.
    Index(i64),
    /// A source recording's name (its path, file name or file stem).
    Name(String),
}

impl std::fmt::Display for EpisodeKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EpisodeKey::Index(i) => write!(f, "{i}"),
            EpisodeKey::Name(n) => write!(f, "{n:?}"),
        }
    }
}

/// The scale a coordinate is expressed in: value / scale * image size = pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    /// Pixels of the stored image.
    Pixels,
    /// Fraction of the image size (1 = normalised, 100 = percent, 1000 = Molmo2).
    Of(f64),
}

/// One imported row.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedRow {
    /// 1-based line in the file.
    pub line: usize,
    /// The episode it names.
    pub episode: EpisodeKey,
    /// The frame within the episode.
    pub frame: i64,
    /// None: the row says the gripper is not in this frame.
    pub point: Option<[f64; 2]>,
    /// What the coordinates are expressed in.
    pub scale: Scale,
    /// The score given, if any (0..1).
    pub score: Option<f32>,
}

impl ImportedRow {
    /// The point in pixels of an image `w` x `h`.
    pub fn point_px(&self, w: u32, h: u32) -> Option<[f64; 2]> {
        self.point.map(|[x, y]| match self.scale {
            Scale::Pixels => [x, y],
            Scale::Of(s) => [x / s * f64::from(w), y / s * f64::from(h)],
        })
    }
}

/// Rows that refer to nothing in a dataset, and rows that repeat a frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct ImportReport {
    /// Rows read.
    pub rows: usize,
    /// Rows matched to a frame of the dataset.
    pub matched: usize,
    /// (line, episode as written) of rows naming no episode of the dataset.
    pub unknown_episodes: Vec<(usize, String)>,
    /// (line, episode index, frame) of rows naming a frame the episode does not have.
    pub unknown_frames: Vec<(usize, i64, i64)>,
    /// Lines of rows for a frame an earlier row already gave (the first one is used).
    pub duplicates: Vec<usize>,
    /// Matched rows that hold a point (the others say "no gripper in this frame").
    pub with_point: usize,
}

impl ImportReport {
    /// Rows that refer to nothing.
    pub fn unmatched(&self) -> usize {
        self.unknown_episodes.len() + self.unknown_frames.len()
    }

    /// The counts in words, with the first rows of each kind.
    pub fn describe(&self) -> String {
        let mut parts = vec![format!(
            "{} of {} rows match a frame ({} with a point)",
            self.matched, self.rows, self.with_point
        )];
        if !self.unknown_episodes.is_empty() {
            let first: Vec<String> = self
                .unknown_episodes
                .iter()
                .take(3)
                .map(|(l, e)| format!("line {l}: {e}"))
                .collect();
            parts.push(format!(
                "{} name no episode of the dataset ({})",
                self.unknown_episodes.len(),
                first.join(", ")
            ));
        }
        if !self.unknown_frames.is_empty() {
            let first: Vec<String> = self
                .unknown_frames
                .iter()
                .take(3)
                .map(|(l, e, f)| format!("line {l}: episode {e} frame {f}"))
                .collect();
            parts.push(format!(
                "{} name a frame the episode does not have ({})",
                self.unknown_frames.len(),
                first.join(", ")
            ));
        }
        if !self.duplicates.is_empty() {
            parts.push(format!(
                "{} repeat a frame (the first row is used)",
                self.duplicates.len()
            ));
        }
        parts.join("; ")
    }

    /// An error when the file gives the dataset nothing: no row matches a frame (a file for
    /// another dataset) or no matched row holds a point.
    pub fn check(&self, file: &Path, dataset: &Path) -> Result<()> {
        let problem = if self.matched == 0 {
            ImportProblem::NoMatch {
                dataset: dataset.to_path_buf(),
                report: Box::new(self.clone()),
            }
        } else if self.with_point == 0 {
            ImportProblem::NoPoint {
                report: Box::new(self.clone()),
            }
        } else {
            return Ok(());
        };
        Err(Error::Import {
            file: file.to_path_buf(),
            line: None,
            problem,
        })
    }
}

/// Points read from a file, served as a [`PointMethod`].
#[derive(Clone, Debug)]
pub struct ImportedPoints {
    file: PathBuf,
    units: PointUnits,
    rows: Vec<ImportedRow>,
    /// (episode key, frame) -> row index (first row wins).
    by_key: HashMap<(EpisodeKey, i64), usize>,
    duplicates: Vec<usize>,
}

impl ImportedPoints {
    /// Read and parse a points file. Malformed rows are errors naming the line; rows are
    /// matched against a dataset later ([`ImportedPoints::report`], [`PointMethod::points`]).
    pub fn load(path: &Path, opts: &ImportOptions) -> Result<ImportedPoints> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let format = match opts.format {
            Some(f) => f,
            None => match path
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase())
                .as_deref()
            {
                Some("csv") => ImportFormat::Csv,
                Some("jsonl" | "ndjson" | "json") => ImportFormat::Jsonl,
                _ => {
                    return Err(Error::Import {
                        file: path.to_path_buf(),
                        line: None,
                        problem: ImportProblem::UnknownFormat,
                    });
                }
            },
        };
        let (rows, bad) = match format {
            ImportFormat::Csv => parse_csv_rows(&text, opts.units),
            ImportFormat::Jsonl => parse_jsonl_rows(&text, opts.units),
        }
        .map_err(|(line, problem)| Error::Import {
            file: path.to_path_buf(),
            line,
            problem: ImportProblem::Unreadable(problem),
        })?;
        if let Some((line, first)) = bad.first() {
            return Err(Error::Import {
                file: path.to_path_buf(),
                line: Some(*line),
                problem: ImportProblem::Malformed {
                    first: Box::new(first.clone()),
                    bad: bad.len(),
                    total: bad.len() + rows.len(),
                    also: bad.iter().skip(1).take(4).cloned().collect(),
                    more: bad.len().saturating_sub(5),
                },
            });
        }
        ImportedPoints::from_rows(path, opts.units, rows)
    }

    /// Points from rows already parsed (`file` names them in errors).
    pub fn from_rows(
        file: &Path,
        units: PointUnits,
        rows: Vec<ImportedRow>,
    ) -> Result<ImportedPoints> {
        if rows.is_empty() {
            return Err(Error::Import {
                file: file.to_path_buf(),
                line: None,
                problem: ImportProblem::NoRows,
            });
        }
        let mut by_key = HashMap::new();
        let mut duplicates = Vec::new();
        for (i, row) in rows.iter().enumerate() {
            match by_key.entry((row.episode.clone(), row.frame)) {
                std::collections::hash_map::Entry::Occupied(_) => duplicates.push(row.line),
                std::collections::hash_map::Entry::Vacant(v) => {
                    v.insert(i);
                }
            }
        }
        if !duplicates.is_empty() {
            tracing::warn!(file = %file.display(), rows = duplicates.len(), "rows repeat a frame; the first is used");
        }
        Ok(ImportedPoints {
            file: file.to_path_buf(),
            units,
            rows,
            by_key,
            duplicates,
        })
    }

    /// The rows, in file order.
    pub fn rows(&self) -> &[ImportedRow] {
        &self.rows
    }

    /// The file the points came from.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Match every row against `reader`'s episodes and frames.
    pub fn report(&self, reader: &DatasetReader) -> Result<ImportReport> {
        let mut frames: BTreeMap<i64, std::collections::BTreeSet<i64>> = BTreeMap::new();
        let mut report = ImportReport {
            rows: self.rows.len(),
            duplicates: self.duplicates.clone(),
            ..ImportReport::default()
        };
        let records = reader.episodes();
        for row in &self.rows {
            let Some(ep) = records.iter().find(|r| key_matches(&row.episode, r)) else {
                report
                    .unknown_episodes
                    .push((row.line, row.episode.to_string()));
                continue;
            };
            let idx = ep.episode_index;
            if let std::collections::btree_map::Entry::Vacant(v) = frames.entry(idx) {
                v.insert(frame_indices(reader, idx)?);
            }
            if frames.get(&idx).is_some_and(|f| f.contains(&row.frame)) {
                report.matched += 1;
                if row.point.is_some() {
                    report.with_point += 1;
                }
            } else {
                report.unknown_frames.push((row.line, idx, row.frame));
            }
        }
        Ok(report)
    }
}

fn key_matches(key: &EpisodeKey, record: &EpisodeRecord) -> bool {
    match key {
        EpisodeKey::Index(i) => record.episode_index == *i,
        EpisodeKey::Name(name) => source_matches(name, &record.source),
    }
}

/// A name matches a source path, its file name or its file stem.
fn source_matches(name: &str, source: &str) -> bool {
    let p = Path::new(source);
    source == name
        || p.file_name().is_some_and(|f| f.to_string_lossy() == name)
        || p.file_stem().is_some_and(|f| f.to_string_lossy() == name)
}

fn frame_indices(reader: &DatasetReader, episode: i64) -> Result<std::collections::BTreeSet<i64>> {
    use arrow::array::{Array, Int64Array};
    let mut out = std::collections::BTreeSet::new();
    for batch in reader.read_batches(episode, Some(&[format::FRAME_INDEX]))? {
        let col = batch
            .column_by_name(format::FRAME_INDEX)
            .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned());
        if let Some(col) = col {
            out.extend(
                (0..col.len())
                    .filter(|&i| col.is_valid(i))
                    .map(|i| col.value(i)),
            );
        }
    }
    Ok(out)
}

impl PointMethod for ImportedPoints {
    fn name(&self) -> &str {
        "import"
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn points(&self, episode: &EpisodeInput<'_>) -> Result<Vec<FramePoint>> {
        let record = episode.record;
        let (w, h) = (episode.camera.width, episode.camera.height);
        let by_index = EpisodeKey::Index(record.episode_index);
        let path = Path::new(&record.source);
        let names: Vec<EpisodeKey> = [
            Some(record.source.clone()),
            path.file_name().map(|f| f.to_string_lossy().into_owned()),
            path.file_stem().map(|f| f.to_string_lossy().into_owned()),
        ]
        .into_iter()
        .flatten()
        .map(EpisodeKey::Name)
        .collect();
        Ok(episode
            .frame_indices
            .iter()
            .map(|&frame| {
                let row = std::iter::once(&by_index)
                    .chain(names.iter())
                    .find_map(|k| self.by_key.get(&(k.clone(), frame)))
                    .map(|&i| &self.rows[i]);
                match row {
                    Some(row) => match row.point_px(w, h) {
                        Some(p) => FramePoint::found(p, row.score.unwrap_or(1.0).clamp(0.0, 1.0)),
                        None => FramePoint::missing(),
                    },
                    None => FramePoint::missing(),
                }
            })
            .collect())
    }

    fn info(&self) -> serde_json::Value {
        serde_json::json!({
            "file": self.file.file_name().map(|f| f.to_string_lossy().into_owned()),
            "units": self.units,
            "rows": self.rows.len(),
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Molmo answers

/// A point parsed from a Molmo / Molmo2 answer, in its own scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct AnswerPoint {
    pub x: f64,
    pub y: f64,
    pub scale: Scale,
}

fn re(cell: &'static OnceLock<Regex>, pattern: &str) -> &'static Regex {
    cell.get_or_init(|| Regex::new(pattern).expect("the pattern is a valid regex"))
}

/// Parse the first point of a raw Molmo (`<point x y>`, `<points x1 y1 ...>`, percent) or
/// Molmo2 (`<points coords="...">`, 0..1000) answer. `Ok(None)`: the answer has no point.
pub(crate) fn parse_answer(text: &str) -> Result<Option<AnswerPoint>, AnswerProblem> {
    static TAG: OnceLock<Regex> = OnceLock::new();
    static ATTR: OnceLock<Regex> = OnceLock::new();
    let tag = re(&TAG, r#"(?s)<(points?|tracks?)\b([^>]*)>"#);
    let attr = re(&ATTR, r#"([A-Za-z_][A-Za-z0-9_]*)\s*=\s*"([^"]*)""#);
    let Some(m) = tag.captures(text) else {
        return Ok(None);
    };
    let attrs: HashMap<String, String> = attr
        .captures_iter(&m[2])
        .map(|c| (c[1].to_ascii_lowercase(), c[2].to_string()))
        .collect();
    let num = |k: &'static str| -> Result<Option<f64>, AnswerProblem> {
        match attrs.get(k) {
            None => Ok(None),
            Some(v) => v
                .trim()
                .parse::<f64>()
                .map(Some)
                .map_err(|_| AnswerProblem::Attribute {
                    name: k,
                    value: v.clone(),
                }),
        }
    };
    if let Some(coords) = attrs.get("coords") {
        return parse_coords(coords).map(|p| {
            p.map(|(x, y)| AnswerPoint {
                x,
                y,
                scale: Scale::Of(1000.0),
            })
        });
    }
    let pair = match (num("x")?, num("y")?) {
        (Some(x), Some(y)) => Some((x, y)),
        _ => match (num("x1")?, num("y1")?) {
            (Some(x), Some(y)) => Some((x, y)),
            _ => None,
        },
    };
    match pair {
        Some((x, y)) if x.is_finite() && y.is_finite() => Ok(Some(AnswerPoint {
            x,
            y,
            scale: Scale::Of(100.0),
        })),
        Some(_) => Err(AnswerProblem::NotFinite),
        None => Err(AnswerProblem::NoCoordinates {
            tag: m[1].to_string(),
        }),
    }
}

/// Molmo2 coords: groups separated by `;` (frames of a video), each `[frame] idx x y [idx x y..]`
/// (a leading frame id or timestamp when the count is 1 more than a multiple of 3).
fn parse_coords(coords: &str) -> Result<Option<(f64, f64)>, AnswerProblem> {
    let Some(group) = coords.split(';').map(str::trim).find(|g| !g.is_empty()) else {
        return Ok(None);
    };
    let nums: Vec<f64> = group
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>().map_err(|_| AnswerProblem::CoordsValue {
                text: t.to_string(),
            })
        })
        .collect::<Result<_, _>>()?;
    let start = match nums.len() % 3 {
        0 => 0,
        1 => 1,
        _ => {
            return Err(AnswerProblem::CoordsShape {
                group: group.to_string(),
            });
        }
    };
    if nums.len() < start + 3 {
        return Ok(None);
    }
    let (x, y) = (nums[start + 1], nums[start + 2]);
    if !(0.0..=1000.0).contains(&x) || !(0.0..=1000.0).contains(&y) {
        return Err(AnswerProblem::CoordsRange { x, y });
    }
    Ok(Some((x, y)))
}

// ---------------------------------------------------------------------------------------------
// Files

/// A file-level failure with the line it is at, when it is at one.
type ParseResult<T> = std::result::Result<T, (Option<usize>, FileProblem)>;

const ANSWER_KEYS: [&str; 4] = ["answer", "text", "output", "response"];
const SCORE_KEYS: [&str; 2] = ["score", "confidence"];

/// One row's fields by name, before interpretation.
struct Fields<'a> {
    get: &'a dyn Fn(&str) -> Option<Field>,
}

enum Field {
    Int(i64),
    Num(f64),
    Text(String),
    Null,
}

fn row_from(
    fields: &Fields<'_>,
    line: usize,
    units: PointUnits,
) -> std::result::Result<ImportedRow, RowProblem> {
    let episode = match (fields.get)("episode").or_else(|| (fields.get)("episode_index")) {
        Some(Field::Int(i)) => EpisodeKey::Index(i),
        Some(Field::Num(v)) if v.fract() == 0.0 => EpisodeKey::Index(v as i64),
        Some(Field::Text(t)) if !t.is_empty() => match t.trim().parse::<i64>() {
            Ok(i) => EpisodeKey::Index(i),
            Err(_) => EpisodeKey::Name(t.trim().to_string()),
        },
        _ => return Err(RowProblem::NoEpisode),
    };
    let frame = match (fields.get)("frame").or_else(|| (fields.get)("frame_index")) {
        Some(Field::Int(i)) => i,
        Some(Field::Num(v)) if v.fract() == 0.0 => v as i64,
        Some(Field::Text(t)) => t
            .trim()
            .parse::<i64>()
            .map_err(|_| RowProblem::Frame { text: t.clone() })?,
        _ => return Err(RowProblem::NoFrame),
    };
    let number = |name: &'static str| -> std::result::Result<Option<f64>, RowProblem> {
        match (fields.get)(name) {
            None | Some(Field::Null) => Ok(None),
            Some(Field::Int(i)) => Ok(Some(i as f64)),
            Some(Field::Num(v)) => Ok(Some(v)),
            Some(Field::Text(t)) if t.trim().is_empty() => Ok(None),
            Some(Field::Text(t)) => {
                t.trim()
                    .parse::<f64>()
                    .map(Some)
                    .map_err(|_| RowProblem::Number {
                        field: name,
                        text: t,
                    })
            }
        }
    };
    let score = match SCORE_KEYS.iter().find_map(|k| number(k).transpose()) {
        Some(s) => Some(s? as f32),
        None => None,
    };
    let answer = ANSWER_KEYS.iter().find_map(|k| match (fields.get)(k) {
        Some(Field::Text(t)) if !t.trim().is_empty() => Some(t),
        _ => None,
    });
    let (x, y) = (number("x")?, number("y")?);
    let (point, scale) = match (x, y, answer) {
        (Some(x), Some(y), _) => {
            if !x.is_finite() || !y.is_finite() {
                return Err(RowProblem::NotFinite);
            }
            let scale = match units {
                PointUnits::Pixels => Scale::Pixels,
                PointUnits::Normalized => Scale::Of(1.0),
            };
            (Some([x, y]), scale)
        }
        (None, None, Some(text)) => match parse_answer(&text).map_err(RowProblem::Answer)? {
            Some(p) => (Some([p.x, p.y]), p.scale),
            None => (None, Scale::Pixels),
        },
        (None, None, None) => (None, Scale::Pixels),
        _ => return Err(RowProblem::HalfPoint),
    };
    if let Some(s) = score
        && !s.is_finite()
    {
        return Err(RowProblem::Score);
    }
    Ok(ImportedRow {
        line,
        episode,
        frame,
        point,
        scale,
        score,
    })
}

/// Rows that parsed, and (line, problem) of those that did not.
type Parsed = (Vec<ImportedRow>, Vec<(usize, RowProblem)>);

/// The line and the message of the first failure.
#[cfg(test)]
type Strict<T> = std::result::Result<T, (Option<usize>, String)>;

#[cfg(test)]
/// The first malformed row as the error.
fn strict(parsed: ParseResult<Parsed>) -> Strict<Vec<ImportedRow>> {
    let (rows, bad) = parsed.map_err(|(line, p)| (line, p.to_string()))?;
    match bad.into_iter().next() {
        Some((line, problem)) => Err((Some(line), problem.to_string())),
        None => Ok(rows),
    }
}

#[cfg(test)]
fn parse_jsonl(text: &str, units: PointUnits) -> Strict<Vec<ImportedRow>> {
    strict(parse_jsonl_rows(text, units))
}

#[cfg(test)]
fn parse_csv(text: &str, units: PointUnits) -> Strict<Vec<ImportedRow>> {
    strict(parse_csv_rows(text, units))
}

fn parse_jsonl_rows(text: &str, units: PointUnits) -> ParseResult<Parsed> {
    let mut rows = Vec::new();
    let mut bad = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let value: serde_json::Value = match serde_json::from_str(raw) {
            Ok(v) => v,
            Err(e) => {
                bad.push((line, RowProblem::NotJson(std::sync::Arc::new(e))));
                continue;
            }
        };
        let Some(obj) = value.as_object() else {
            bad.push((line, RowProblem::NotObject));
            continue;
        };
        let get = |k: &str| -> Option<Field> {
            obj.get(k).map(|v| match v {
                serde_json::Value::Number(n) => match n.as_i64() {
                    Some(i) => Field::Int(i),
                    None => Field::Num(n.as_f64().unwrap_or(f64::NAN)),
                },
                serde_json::Value::String(s) => Field::Text(s.clone()),
                serde_json::Value::Null => Field::Null,
                other => Field::Text(other.to_string()),
            })
        };
        match row_from(&Fields { get: &get }, line, units) {
            Ok(row) => rows.push(row),
            Err(problem) => bad.push((line, problem)),
        }
    }
    Ok((rows, bad))
}

fn parse_csv_rows(text: &str, units: PointUnits) -> ParseResult<Parsed> {
    let records = csv_records(text)?;
    let Some((_, header)) = records.first() else {
        return Err((None, FileProblem::Empty));
    };
    let header: Vec<String> = header
        .iter()
        .map(|h| h.trim().trim_start_matches('\u{feff}').to_ascii_lowercase())
        .collect();
    for need in ["frame", "episode"] {
        if !header
            .iter()
            .any(|h| h == need || *h == format!("{need}_index"))
        {
            return Err((
                Some(1),
                FileProblem::NoColumn {
                    column: need,
                    header,
                },
            ));
        }
    }
    let mut rows = Vec::new();
    let mut bad = Vec::new();
    for (line, rec) in records.iter().skip(1) {
        if rec.iter().all(|f| f.trim().is_empty()) {
            continue;
        }
        if rec.len() != header.len() {
            bad.push((
                *line,
                RowProblem::FieldCount {
                    fields: rec.len(),
                    header: header.len(),
                },
            ));
            continue;
        }
        let get = |k: &str| -> Option<Field> {
            header
                .iter()
                .position(|h| h == k)
                .map(|i| Field::Text(rec[i].clone()))
        };
        match row_from(&Fields { get: &get }, *line, units) {
            Ok(row) => rows.push(row),
            Err(problem) => bad.push((*line, problem)),
        }
    }
    Ok((rows, bad))
}

/// RFC 4180 records (quoted fields may hold commas, doubled quotes and newlines), each with
/// the 1-based line it starts on.
fn csv_records(text: &str) -> ParseResult<Vec<(usize, Vec<String>)>> {
    let mut out = Vec::new();
    let mut fields = Vec::new();
    let mut field = String::new();
    let mut quoted = false;
    let mut line = 1;
    let mut start = 1;
    let mut chars = text.chars().peekable();
    let mut any = false;
    while let Some(c) = chars.next() {
        any = true;
        if quoted {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    field.push('"');
                }
                '"' => quoted = false,
                '\n' => {
                    line += 1;
                    field.push(c);
                }
                _ => field.push(c),
            }
            continue;
        }
        match c {
            '"' if field.trim().is_empty() => {
                field.clear();
                quoted = true;
            }
            ',' => fields.push(std::mem::take(&mut field)),
            '\r' => {}
            '\n' => {
                fields.push(std::mem::take(&mut field));
                out.push((start, std::mem::take(&mut fields)));
                line += 1;
                start = line;
                any = false;
            }
            _ => field.push(c),
        }
    }
    if quoted {
        return Err((Some(start), FileProblem::UnterminatedQuote));
    }
    if any {
        fields.push(field);
        out.push((start, fields));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn molmo_answers() {
        let p =
            parse_answer(r#"<point x="61.5" y="40.4" alt="robot gripper">robot gripper</point>"#)
                .unwrap()
                .unwrap();
        assert_eq!((p.x, p.y, p.scale), (61.5, 40.4, Scale::Of(100.0)));
        let p =
            parse_answer(r#"<points x1="9.1" y1="11.7" x2="17.2" y2="41.3" alt="g">g</points>"#)
                .unwrap()
                .unwrap();
        assert_eq!((p.x, p.y), (9.1, 11.7));
        // Molmo2: image/frame id, then (index, x, y) triples on 0..1000.
        let p = parse_answer(
            r#"The gripper: <points coords="1 1 512 384" alt="gripper">gripper</points>"#,
        )
        .unwrap()
        .unwrap();
        assert_eq!((p.x, p.y, p.scale), (512.0, 384.0, Scale::Of(1000.0)));
        let p = parse_answer(r#"<points coords="1 073 160 2 173 600">boats</points>"#)
            .unwrap()
            .unwrap();
        assert_eq!((p.x, p.y), (73.0, 160.0));
        let p = parse_answer(r#"<points coords="0.5 1 250 750; 1.0 1 260 740"/>"#)
            .unwrap()
            .unwrap();
        assert_eq!((p.x, p.y), (250.0, 750.0));
        assert_eq!(parse_answer("There are none.").unwrap(), None);
        assert!(parse_answer(r#"<point x="abc" y="1">"#).is_err());
        assert!(parse_answer(r#"<points coords="1 2 3 4 5">"#).is_err());
        assert!(parse_answer(r#"<points coords="1 1 1500 20">"#).is_err());
    }

    #[test]
    fn csv_with_quotes_and_scales() {
        let text = "episode,frame,x,y,score\n0,1,10.5,20,0.9\n\"episode_0003\",2,0.5,0.25,\n";
        let rows = parse_csv(text, PointUnits::Normalized).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].episode, EpisodeKey::Index(0));
        assert_eq!(rows[0].score, Some(0.9));
        assert_eq!(rows[1].episode, EpisodeKey::Name("episode_0003".into()));
        assert_eq!(rows[1].score, None);
        assert_eq!(rows[1].point_px(320, 240), Some([160.0, 60.0]));
        // Raw answers in a quoted column with doubled quotes and a comma.
        let text = "episode,frame,answer\n1,5,\"<point x=\"\"50\"\" y=\"\"25\"\" alt=\"\"a, b\"\">g</point>\"\n1,6,There are none.\n";
        let rows = parse_csv(text, PointUnits::Pixels).unwrap();
        assert_eq!(rows[0].point_px(200, 100), Some([100.0, 25.0]));
        assert_eq!(rows[1].point, None);
        assert_eq!(rows[1].line, 3);
        let e = parse_csv("episode,frame,x,y\n0,1,2\n", PointUnits::Pixels).unwrap_err();
        assert_eq!(e.0, Some(2));
        let e = parse_csv("ep,frame,x,y\n", PointUnits::Pixels).unwrap_err();
        assert!(e.1.contains("episode"), "{e:?}");
        let e = parse_csv("episode,frame,x,y\n0,one,2,3\n", PointUnits::Pixels).unwrap_err();
        assert!(e.1.contains("one"), "{e:?}");
    }

    #[test]
    fn jsonl_rows() {
        let text = concat!(
            "{\"episode\": 2, \"frame\": 7, \"x\": 100, \"y\": 50.5, \"confidence\": 0.5}\n",
            "\n",
            "{\"episode\": \"episode_0001\", \"frame\": 3, \"answer\": \"<points coords=\\\"1 1 500 250\\\">g</points>\"}\n",
        );
        let rows = parse_jsonl(text, PointUnits::Pixels).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].point_px(320, 240), Some([100.0, 50.5]));
        assert_eq!(rows[0].score, Some(0.5));
        assert_eq!(rows[1].line, 3);
        assert_eq!(rows[1].point_px(320, 240), Some([160.0, 60.0]));
        let e = parse_jsonl("{\"episode\": 1}\n", PointUnits::Pixels).unwrap_err();
        assert_eq!(e.0, Some(1));
        assert!(parse_jsonl("[1,2]\n", PointUnits::Pixels).is_err());
        assert!(parse_jsonl("{\"episode\":1,\"frame\":2,\"x\":1}\n", PointUnits::Pixels).is_err());
    }
}
