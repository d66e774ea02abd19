//! Tests: trainer.
