//! Model cards: how to feed a pointing model and read its output.
