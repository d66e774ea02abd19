//! The command line's advice for library errors: a library says what is wrong, the command
//! adds which flag or command fixes it, by matching the error's variant.

use std::fmt;

/// What a user can do about a dataset-model error, when the command line knows a flag or a
/// command that fixes it.
pub fn schema(error: &tracekit_schema::Error) -> Option<String> {
    use tracekit_schema::{AnnotationsProblem, Error, MergeProblem};
    match error {
        Error::ShardNotFinished { shard, .. } => {
            Some(format!("run (or resume) it with --shard {shard}"))
        }
        Error::UnseenTaskTooSmall { min_demos, .. } => Some(format!(
            "--min-demos is {min_demos}: lower it or choose another unseen task"
        )),
        Error::Annotations {
            problem: AnnotationsProblem::Unlisted { .. } | AnnotationsProblem::Size { .. },
            ..
        } => Some("re-run `tracekit annotate`".to_string()),
        Error::Splits { .. } => Some("re-run `tracekit split`".to_string()),
        Error::Merge { problem, .. } => match problem.as_ref() {
            MergeProblem::AnnotationOrder { .. } | MergeProblem::AnnotationSettings { .. } => {
                Some("annotate the merged dataset instead".to_string())
            }
            MergeProblem::PartlyAnnotatedRun { .. } => {
                Some("annotate every shard's dataset, or none".to_string())
            }
            MergeProblem::PartlyAnnotatedShard { .. } => Some("annotate all of them".to_string()),
            MergeProblem::UnreadableAnnotations { error, .. } => schema(error),
            _ => None,
        },
        _ => None,
    }
}

/// The advice for the first dataset-model error in `error`'s chain that has one (an error of
/// another crate that keeps a dataset-model error as its source).
pub fn schema_in(error: &(dyn std::error::Error + 'static)) -> Option<String> {
    let mut next = Some(error);
    while let Some(e) = next {
        if let Some(hint) = e.downcast_ref::<tracekit_schema::Error>().and_then(schema) {
            return Some(hint);
        }
        next = e.source();
    }
    None
}

/// What a user can do about a viewer error.
pub fn viewer(error: &tracekit_viewer::Error) -> Option<String> {
    use tracekit_viewer::Error;
    match error {
        Error::Dataset(e) => schema(e),
        Error::NoAnnotations { .. } => {
            Some("run `tracekit annotate` first, or drop --flagged".to_string())
        }
        _ => schema_in(error),
    }
}

/// `error` with `hint` after its message and its sources (`MESSAGE: SOURCE; HINT`, as `{:#}`
/// prints a chain), so that the advice comes last.
pub fn with(
    error: impl std::error::Error + Send + Sync + 'static,
    hint: Option<String>,
) -> anyhow::Error {
    match hint {
        Some(hint) => anyhow::Error::new(Hinted {
            error: Box::new(error),
            hint,
        }),
        None => anyhow::Error::new(error),
    }
}

/// A dataset-model error with the command line's advice.
pub fn schema_error(error: tracekit_schema::Error) -> anyhow::Error {
    let hint = schema(&error);
    with(error, hint)
}

/// A viewer error with the command line's advice.
pub fn viewer_error(error: tracekit_viewer::Error) -> anyhow::Error {
    let hint = viewer(&error);
    with(error, hint)
}

#[derive(Debug)]
struct Hinted {
    error: Box<dyn std::error::Error + Send + Sync>,
    hint: String,
}

impl fmt::Display for Hinted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}; {}", chain(self.error.as_ref()), self.hint)
    }
}

// The sources are part of the message: a chained source would print after the hint.
impl std::error::Error for Hinted {}

/// The error and its sources, as the command line prints them.
pub use tracekit_schema::error_chain as chain;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hint_follows_the_message_and_its_sources() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let err = with(
            tracekit_schema::Error::Io {
                path: "d/x".into(),
                action: "reading",
                source: io,
            },
            Some("try again".into()),
        );
        assert_eq!(format!("{err:#}"), "d/x: reading: gone; try again");
        let shard = tracekit_schema::Shard::parse("3/4").unwrap();
        let err = tracekit_schema::Error::ShardNotFinished {
            dir: "out".into(),
            shard,
            shard_dir: "out/shards/x".into(),
        };
        assert_eq!(
            schema(&err).as_deref(),
            Some("run (or resume) it with --shard 3/4")
        );
        assert!(
            viewer(&tracekit_viewer::Error::NoAnnotations { path: "d".into() })
                .is_some_and(|h| h.contains("--flagged"))
        );
        // Found through the sources of another crate's error, too.
        let stale = tracekit_schema::Error::Splits {
            path: "d/splits.json".into(),
            problem: tracekit_schema::SplitsProblem::ListsDiffer,
        };
        let wrapped = tracekit_export::Error::Read {
            path: "d/splits.json".into(),
            source: stale,
        };
        assert_eq!(
            schema_in(&wrapped).as_deref(),
            Some("re-run `tracekit split`")
        );
    }
}
