//! The command line's advice for library errors: a library says what is wrong, the command
//! adds which flag or command fixes it, by matching the error's variant.

use std::fmt;

/// What a user can do about a dataset-model error, when the command line knows a flag or a
/// command that fixes it.
pub fn schema(error: &tracekit_schema::Error) -> Option<String> {
    use tracekit_schema::Error;
    match error {
        Error::ShardNotFinished { shard, .. } => {
            Some(format!("run (or resume) it with --shard {shard}"))
        }
        Error::UnseenTaskTooSmall { min_demos, .. } => Some(format!(
            "--min-demos is {min_demos}: lower it or choose another unseen task"
        )),
        _ => None,
    }
}

/// What a user can do about a viewer error.
pub fn viewer(error: &tracekit_viewer::Error) -> Option<String> {
    use tracekit_viewer::Error;
    match error {
        Error::Dataset(e) => schema(e),
        Error::NoAnnotations { .. } => {
            Some("run `tracekit annotate` first, or drop --flagged".to_string())
        }
        _ => None,
    }
}

/// `error` with `hint` after its message (`MESSAGE; HINT`), its sources kept.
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
        write!(f, "{}; {}", self.error, self.hint)
    }
}

impl std::error::Error for Hinted {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.error.source()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hint_follows_the_message_and_the_sources_stay() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        let err = with(
            tracekit_schema::Error::Io {
                path: "d/x".into(),
                source: io,
            },
            Some("try again".into()),
        );
        assert_eq!(format!("{err:#}"), "d/x: gone; try again: gone");
        assert_eq!(err.chain().count(), 2);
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
    }
}
