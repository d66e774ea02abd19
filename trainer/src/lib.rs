//! tracekit-trainer: a small CPU implementation of the ICLR policy (a causal transformer over
//! state, reasoning and action tokens of prompt and target episodes) that trains on the shards
//! `tracekit export` writes and checks that the data trains.
