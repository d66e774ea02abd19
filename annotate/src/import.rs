//! Points computed elsewhere: CSV, JSONL, and raw Molmo / Molmo2 answers.
