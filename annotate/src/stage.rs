//! The annotation stage: episodes in parallel, resumable, sharded, merged.
