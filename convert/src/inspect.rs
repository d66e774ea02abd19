//! Summaries of recordings: topics, types, counts, rates, and a suggested profile.
