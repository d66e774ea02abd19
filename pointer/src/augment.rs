//! Training crops: a window of the resized frame that keeps the label (most of the time),
//! under a small random affine warp (shift, scale, rotation), colour jitter, blur, sensor
//! noise and JPEG re-encoding, with the Gaussian heatmap target of its label.

use image::RgbImage;

use crate::net::STRIDE;
use tracekit_schema::Rng;

/// Standard deviation of the target blob, in input pixels.
pub(crate) const TARGET_SIGMA_PX: f32 = 4.0;

/// One crop: `3 * size * size` values (CHW, 0..1) and the target heatmap
/// (`(size / 4)^2` values).
pub(crate) struct Crop {
    pub pixels: Vec<f32>,
    pub target: Vec<f32>,
}

/// The target heatmap for a point at `p` (input pixels of a `size` x `size` window), cell
/// (i, j) centred on input pixel (4 j, 4 i). None: no point in the window.
pub(crate) fn target(p: Option<[f32; 2]>, size: usize) -> Vec<f32> {
    let cells = size / STRIDE;
    let mut t = vec![0.0; cells * cells];
    if let Some([x, y]) = p {
        let s2 = 2.0 * TARGET_SIGMA_PX * TARGET_SIGMA_PX;
        for i in 0..cells {
            for j in 0..cells {
                let dx = (j * STRIDE) as f32 - x;
                let dy = (i * STRIDE) as f32 - y;
                let v = (-(dx * dx + dy * dy) / s2).exp();
                t[i * cells + j] = if v < 1e-3 { 0.0 } else { v };
            }
        }
    }
    t
}

/// A random training crop of `image` (label `point`) of `size` x `size` pixels.
pub(crate) fn crop(image: &RgbImage, point: [f32; 2], size: usize, rng: &mut Rng) -> Crop {
    let (w, h) = (image.width() as f64, image.height() as f64);
    let s = size as f64;
    let margin = 10.0;
    let (px, py) = (f64::from(point[0]), f64::from(point[1]));
    let max_x = (w - s).max(0.0);
    let max_y = (h - s).max(0.0);
    // Mostly windows around the label, sometimes anywhere (the background must stay cold).
    let (ox, oy) = if rng.chance(0.85) {
        let lo_x = (px - (s - margin)).clamp(0.0, max_x);
        let hi_x = (px - margin).clamp(0.0, max_x);
        let lo_y = (py - (s - margin)).clamp(0.0, max_y);
        let hi_y = (py - margin).clamp(0.0, max_y);
        (
            rng.range(lo_x, hi_x.max(lo_x)),
            rng.range(lo_y, hi_y.max(lo_y)),
        )
    } else {
        (rng.range(0.0, max_x), rng.range(0.0, max_y))
    };
    // src = A (d - c) + c + o, A = scale * rotation.
    let scale = rng.range(0.9, 1.1);
    let angle = rng.range(-0.08, 0.08);
    let (sn, cs) = angle.sin_cos();
    let a = [scale * cs, -scale * sn, scale * sn, scale * cs];
    let c = (s - 1.0) / 2.0;
    let det = a[0] * a[3] - a[1] * a[2];
    let inv = [a[3] / det, -a[1] / det, -a[2] / det, a[0] / det];
    let (qx, qy) = (px - ox - c, py - oy - c);
    let label = [inv[0] * qx + inv[1] * qy + c, inv[2] * qx + inv[3] * qy + c];
    let inside = label.iter().all(|v| (-2.0..s + 1.0).contains(v));
    // Colour: brightness, per-channel gain, contrast, offset.
    let bright = rng.range(0.65, 1.35);
    let gain = [
        bright * rng.range(0.88, 1.12),
        bright * rng.range(0.88, 1.12),
        bright * rng.range(0.88, 1.12),
    ];
    let contrast = rng.range(0.75, 1.25);
    let offset = rng.range(-18.0, 18.0);
    let noise = rng.range(0.0, 5.0);
    let blur = rng.chance(0.3);
    let jpeg = rng.chance(0.35).then(|| 25 + rng.below(66) as u8);
    let raw = image.as_raw();
    let stride = image.width() as usize * 3;
    let sample = |x: f64, y: f64, k: usize| -> f64 {
        let x = x.clamp(0.0, w - 1.0);
        let y = y.clamp(0.0, h - 1.0);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w as usize - 1), (y0 + 1).min(h as usize - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |xx: usize, yy: usize| f64::from(raw[yy * stride + xx * 3 + k]);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        top * (1.0 - fy) + bottom * fy
    };
    let mut rgb = vec![0.0f64; size * size * 3];
    for v in 0..size {
        for u in 0..size {
            let (du, dv) = (u as f64 - c, v as f64 - c);
            let sx = a[0] * du + a[1] * dv + c + ox;
            let sy = a[2] * du + a[3] * dv + c + oy;
            for k in 0..3 {
                let val = sample(sx, sy, k);
                let val =
                    ((val * gain[k] - 128.0) * contrast + 128.0 + offset + rng.normal() * noise)
                        .clamp(0.0, 255.0);
                rgb[(v * size + u) * 3 + k] = val;
            }
        }
    }
    if blur {
        let src = rgb.clone();
        for v in 0..size {
            for u in 0..size {
                for k in 0..3 {
                    let mut acc = 0.0;
                    let mut wsum = 0.0;
                    for (dy, wy) in [(-1i64, 1.0), (0, 2.0), (1, 1.0)] {
                        for (dx, wx) in [(-1i64, 1.0), (0, 2.0), (1, 1.0)] {
                            let yy = (v as i64 + dy).clamp(0, size as i64 - 1) as usize;
                            let xx = (u as i64 + dx).clamp(0, size as i64 - 1) as usize;
                            acc += src[(yy * size + xx) * 3 + k] * wx * wy;
                            wsum += wx * wy;
                        }
                    }
                    rgb[(v * size + u) * 3 + k] = acc / wsum;
                }
            }
        }
    }
    let mut bytes: Vec<u8> = rgb.iter().map(|v| (v + 0.5) as u8).collect();
    if let Some(q) = jpeg {
        let mut out = Vec::new();
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q);
        if enc
            .encode(
                &bytes,
                size as u32,
                size as u32,
                image::ExtendedColorType::Rgb8,
            )
            .is_ok()
            && let Ok(img) = image::load_from_memory(&out)
        {
            let img = img.to_rgb8();
            if img.as_raw().len() == bytes.len() {
                bytes = img.into_raw();
            }
        }
    }
    let plane = size * size;
    let mut pixels = vec![0.0f32; 3 * plane];
    for (i, px) in bytes.chunks_exact(3).enumerate() {
        for k in 0..3 {
            pixels[k * plane + i] = f32::from(px[k]) / 255.0;
        }
    }
    let label = inside.then_some([label[0] as f32, label[1] as f32]);
    Crop {
        pixels,
        target: target(label, size),
    }
}

/// A whole image as network input (CHW, 0..1), as the model card's normalisation gives it.
pub(crate) fn chw(image: &RgbImage) -> Vec<f32> {
    let plane = (image.width() * image.height()) as usize;
    let mut out = vec![0.0f32; 3 * plane];
    for (i, px) in image.pixels().enumerate() {
        for k in 0..3 {
            out[k * plane + i] = f32::from(px.0[k]) / 255.0;
        }
    }
    out
}
