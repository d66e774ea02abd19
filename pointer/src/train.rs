//! The training loop (AdamW, cosine schedule, weighted binary cross-entropy against Gaussian
//! heatmaps on augmented crops), the held-out evaluation and the report.

use std::time::Instant;

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rayon::prelude::*;
use serde::Serialize;

use crate::augment;
use crate::data::Labelled;
use crate::error::{Error, Result};
use crate::net::{self, Net, STRIDE};
use tracekit_schema::Progress;
use tracekit_schema::Rng;

/// Settings of a training run.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Optimiser steps.
    pub steps: usize,
    /// Crops per step.
    pub batch: usize,
    /// Side of the training crops (input pixels, a multiple of 4).
    pub crop: usize,
    /// Peak learning rate of AdamW (warm-up over a twentieth of the steps, then cosine decay
    /// to 3 % of it).
    pub lr: f64,
    /// Seed of initialisation and augmentation.
    pub seed: u64,
    /// Episodes held out for the report's error (the last ones); 0 = none.
    pub holdout_episodes: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            steps: 600,
            batch: 16,
            crop: 96,
            lr: 3e-3,
            seed: 0,
            holdout_episodes: 1,
        }
    }
}

/// Pixel errors of a model against labels.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Labelled frames measured (found points and misses).
    pub frames: usize,
    /// Median distance of the found points to the labels, in frame pixels (NaN without any).
    pub median_px: f64,
    /// 95th percentile of the distance, in frame pixels.
    pub p95_px: f64,
    /// Largest distance, in frame pixels.
    pub max_px: f64,
    /// Frames with a label and no point (peak below the card's `min_score`).
    pub misses: usize,
    /// `misses / frames`.
    pub miss_rate: f64,
}

impl ErrorStats {
    /// Errors (px) of the found points and the number of labelled frames without one.
    pub fn from_errors(mut errors: Vec<f64>, misses: usize) -> ErrorStats {
        errors.sort_by(f64::total_cmp);
        let pick = |q: f64| {
            if errors.is_empty() {
                f64::NAN
            } else {
                errors[((errors.len() - 1) as f64 * q).round() as usize]
            }
        };
        let frames = errors.len() + misses;
        ErrorStats {
            frames,
            median_px: pick(0.5),
            p95_px: pick(0.95),
            max_px: errors.last().copied().unwrap_or(f64::NAN),
            misses,
            miss_rate: misses as f64 / frames.max(1) as f64,
        }
    }
}

/// What `tracekit pointer train` writes beside the model.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The dataset folder.
    pub dataset: String,
    /// The camera trained on.
    pub camera: String,
    /// Where the labels come from (the annotation method).
    pub label_method: String,
    /// Side of the square network input, in pixels.
    pub input_size: u32,
    /// Width of the camera's frames, in pixels.
    pub frame_width: u32,
    /// Height of the camera's frames, in pixels.
    pub frame_height: u32,
    /// Optimiser steps.
    pub steps: usize,
    /// Crops per step.
    pub batch: usize,
    /// Side of the training crops, in input pixels.
    pub crop: usize,
    /// Seed of initialisation and augmentation.
    pub seed: u64,
    /// Scalar parameters of the network.
    pub parameters: usize,
    /// Episodes trained on.
    pub train_episodes: Vec<i64>,
    /// Episodes held out for the error.
    pub holdout_episodes: Vec<i64>,
    /// Frames trained on.
    pub train_frames: usize,
    /// Annotated frames left out for want of a trustworthy point.
    pub left_out_frames: usize,
    /// (step, mean loss over the steps since the previous entry).
    pub loss: Vec<(usize, f32)>,
    /// Frame-pixel error on the held-out episodes (None without any).
    pub holdout: Option<ErrorStats>,
    /// Frame-pixel error on (unaugmented) training frames.
    pub train: ErrorStats,
    /// Seconds of training.
    pub train_seconds: f64,
}

/// A trained network and its report.
pub struct Trained {
    pub(crate) net: Net,
    /// What training measured.
    pub report: Report,
}

/// Trains on `data`. `progress` advances by one after every step, with the step's loss as the
/// message every 20 steps.
pub fn train(data: &Labelled, opts: &TrainOptions, progress: &dyn Progress) -> Result<Trained> {
    if !opts.crop.is_multiple_of(STRIDE) || opts.crop < 32 || opts.crop as u32 > data.input {
        return Err(Error::Crop {
            crop: opts.crop,
            stride: STRIDE,
            input: data.input,
        });
    }
    if opts.steps == 0 || opts.batch == 0 {
        return Err(Error::NoSteps);
    }
    let mut episodes: Vec<i64> = data.samples.iter().map(|s| s.episode).collect();
    episodes.sort_unstable();
    episodes.dedup();
    let n_hold = if episodes.len() > opts.holdout_episodes {
        opts.holdout_episodes
    } else {
        0
    };
    let holdout_eps: Vec<i64> = episodes[episodes.len() - n_hold..].to_vec();
    let train_eps: Vec<i64> = episodes[..episodes.len() - n_hold].to_vec();
    let (train_set, hold_set): (Vec<_>, Vec<_>) = data
        .samples
        .iter()
        .partition(|s| !holdout_eps.contains(&s.episode));
    if train_set.len() < crate::data::MIN_FRAMES {
        return Err(Error::TooFewTrainingFrames {
            dataset: data.dataset.clone(),
            valid: train_set.len(),
            needed: crate::data::MIN_FRAMES,
            held_out: holdout_eps,
        });
    }
    let started = Instant::now();
    let net = Net::new(opts.seed)?;
    let params = ParamsAdamW {
        lr: opts.lr,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 1e-4,
    };
    let mut opt = AdamW::new(net.vars(), params)?;
    let size = opts.crop;
    let cells = size / STRIDE;
    let mut loss_curve = Vec::new();
    let (mut acc, mut acc_n) = (0.0f32, 0usize);
    let every = (opts.steps / 50).max(1);
    let warmup = (opts.steps / 20).max(1);
    for step in 0..opts.steps {
        let lr = if step < warmup {
            opts.lr * (step + 1) as f64 / warmup as f64
        } else {
            let t = (step - warmup) as f64 / (opts.steps - warmup).max(1) as f64;
            opts.lr * (0.03 + 0.97 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
        };
        opt.set_learning_rate(lr);
        let crops: Vec<augment::Crop> = (0..opts.batch)
            .into_par_iter()
            .map(|i| {
                let mut rng = Rng::new(opts.seed ^ ((step as u64) << 20) ^ i as u64);
                let s = train_set[rng.below(train_set.len())];
                augment::crop(&s.image, s.point, size, &mut rng)
            })
            .collect();
        let mut pixels = Vec::with_capacity(opts.batch * 3 * size * size);
        let mut target = Vec::with_capacity(opts.batch * cells * cells);
        for c in &crops {
            pixels.extend_from_slice(&c.pixels);
            target.extend_from_slice(&c.target);
        }
        let x = Tensor::from_vec(pixels, (opts.batch, 3, size, size), &Device::Cpu)?;
        let t = Tensor::from_vec(target, (opts.batch, 1, cells, cells), &Device::Cpu)?;
        let z = net.forward(&x)?;
        // Binary cross-entropy with logits, the cells near the label weighted up.
        let bce = (z.relu()? - (&z * &t)? + z.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?)?;
        let w = t.affine(20.0, 1.0)?;
        let loss = ((&bce * &w)?.sum_all()? / w.sum_all()?)?;
        opt.backward_step(&loss)?;
        let l = loss.to_scalar::<f32>()?;
        if !l.is_finite() {
            return Err(Error::Diverged { step, loss: l });
        }
        acc += l;
        acc_n += 1;
        if (step + 1) % every == 0 || step + 1 == opts.steps {
            loss_curve.push((step + 1, acc / acc_n as f32));
            tracing::debug!(
                step = step + 1,
                loss = acc / acc_n as f32,
                lr,
                "pointer training"
            );
            (acc, acc_n) = (0.0, 0);
        }
        progress.advance(1);
        if step % 20 == 0 {
            progress.message(&format!("loss {l:.4}"));
        }
    }
    let train_seconds = started.elapsed().as_secs_f64();
    let holdout = (!hold_set.is_empty())
        .then(|| evaluate(&net, data, &hold_set))
        .transpose()?;
    // Training error on at most 200 evenly spaced frames.
    let stride = (train_set.len() / 200).max(1);
    let some: Vec<&crate::data::Sample> = train_set.iter().step_by(stride).copied().collect();
    let train_err = evaluate(&net, data, &some)?;
    let parameters = net
        .layers
        .iter()
        .map(|l| l.output * (l.input * l.kernel * l.kernel + 1))
        .sum();
    let report = Report {
        dataset: data.dataset.display().to_string(),
        camera: data.camera.clone(),
        label_method: data.method.clone(),
        input_size: data.input,
        frame_width: data.frame_width,
        frame_height: data.frame_height,
        steps: opts.steps,
        batch: opts.batch,
        crop: opts.crop,
        seed: opts.seed,
        parameters,
        train_episodes: train_eps,
        holdout_episodes: holdout_eps,
        train_frames: train_set.len(),
        left_out_frames: data.left_out,
        loss: loss_curve,
        holdout,
        train: train_err,
        train_seconds,
    };
    Ok(Trained { net, report })
}

/// The network's points on whole frames, in frame pixels: (point or None, peak).
pub(crate) fn predict(
    net: &Net,
    data: &Labelled,
    images: &[&image::RgbImage],
) -> Result<Vec<(Option<[f64; 2]>, f32)>> {
    let size = data.input as usize;
    let cells = size / STRIDE;
    let mut out = Vec::with_capacity(images.len());
    for chunk in images.chunks(16) {
        let mut pixels = Vec::with_capacity(chunk.len() * 3 * size * size);
        for img in chunk {
            pixels.extend(augment::chw(img));
        }
        let x = Tensor::from_vec(pixels, (chunk.len(), 3, size, size), &Device::Cpu)?;
        let heat = candle_nn::ops::sigmoid(&net.forward(&x)?)?;
        let heat: Vec<f32> = heat.flatten_all()?.to_vec1()?;
        for h in heat.chunks(cells * cells) {
            let (c, peak) = net::decode(h, cells, cells);
            let p = (peak >= net::MIN_SCORE)
                .then(|| data.to_frame([c[0] * STRIDE as f64, c[1] * STRIDE as f64]));
            out.push((p, peak));
        }
    }
    Ok(out)
}

fn evaluate(net: &Net, data: &Labelled, samples: &[&crate::data::Sample]) -> Result<ErrorStats> {
    let images: Vec<&image::RgbImage> = samples.iter().map(|s| &s.image).collect();
    let found = predict(net, data, &images)?;
    let mut errors = Vec::new();
    let mut misses = 0;
    for (s, (p, _)) in samples.iter().zip(found) {
        let truth = data.to_frame([f64::from(s.point[0]), f64::from(s.point[1])]);
        match p {
            Some(p) => errors.push((p[0] - truth[0]).hypot(p[1] - truth[1])),
            None => misses += 1,
        }
    }
    Ok(ErrorStats::from_errors(errors, misses))
}
