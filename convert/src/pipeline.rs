//! The conversion core: recordings in, dataset out, in parallel, resumable.
