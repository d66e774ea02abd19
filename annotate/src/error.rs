//! Typed errors of the annotation stage.
