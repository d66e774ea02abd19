//! Training throughput: optimiser steps per second of the default model on in-memory
//! episodes shaped like the demo's (two cameras, K = 5, 150-step episodes), and the time of
//! one closed-loop evaluation pass. Run with `cargo bench -p tracekit-trainer`.

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::time::Instant;

use tracekit_schema::Rng;
use tracekit_trainer::{
    EpisodeData, Normaliser, SequencePlan, Split, TrainOptions, TrainingData, Variant, evaluate,
    train,
};

fn data(episodes: usize, len: usize, k: usize) -> TrainingData {
    let mut rng = Rng::new(1);
    let feature_tokens = 96;
    let feature_dim = 32;
    let frames = 32;
    let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal() as f32).collect() };
    let eps = (0..episodes)
        .map(|e| EpisodeData {
            episode_index: e as i64,
            task_index: (e % 6) as i64,
            split: Split::Train,
            len,
            state: r(len * 8),
            action: r(len * 7),
            trace: r(len * 2 * k),
            trace_valid: vec![true; len * k],
            feature_frames: (0..frames).map(|i| i * len / frames).collect(),
            features: r(frames * feature_tokens * feature_dim)
                .iter()
                .map(|v| v.max(0.0))
                .collect(),
        })
        .collect();
    TrainingData {
        source: "memory".into(),
        k,
        feature_tokens,
        feature_dim,
        episodes: eps,
        tasks: BTreeMap::new(),
        trace_normaliser: Normaliser::identity(2 * k),
        trace_image_size: Some((320, 240)),
        state_normaliser: Normaliser::identity(8),
        action_normaliser: Normaliser::identity(7),
        // Features are given directly; no encoder runs here.
        cameras: Vec::new(),
    }
}

fn main() {
    let data = data(36, 150, 5);
    let pool: Vec<usize> = (0..data.episodes.len()).collect();
    for variant in [Variant::Ours, Variant::Icrt] {
        for prompts in [1, 2] {
            let opts = TrainOptions::new()
                .variant(variant)
                .steps(40)
                .prompts(prompts);
            let start = Instant::now();
            let trained = train(&data, &pool, &opts, &mut |_| {}).unwrap();
            let secs = start.elapsed().as_secs_f64();
            println!(
                "train {variant:>5}, {prompts} prompt(s), batch {}, {} steps/episode: {:.1} steps/s ({} params)",
                opts.batch,
                opts.steps_per_episode,
                opts.steps as f64 / secs,
                trained.policy.params().count()
            );
            let plans: Vec<SequencePlan> = (0..16)
                .map(|i| SequencePlan {
                    prompts: (1..=prompts).map(|p| (i + p * 6) % 36).collect(),
                    target: i,
                    target_start: Some(0),
                })
                .collect();
            let shape = opts.shape();
            let start = Instant::now();
            evaluate(&trained.policy, &data, &plans, variant, shape).unwrap();
            println!(
                "eval  {variant:>5}, {prompts} prompt(s): {:.1} sequences/s (closed-loop traces)",
                16.0 / start.elapsed().as_secs_f64()
            );
        }
    }
}
