//! Per-episode quality checks: low confidence, implausible jumps, gaps (filled or left invalid).
