//! Typed errors of the conversion stage, each naming the file, topic and time.
