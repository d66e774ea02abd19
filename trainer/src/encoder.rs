//! The frozen image encoder: a fixed random-feature patch embedding.
//!
//! No pretrained vision transformer is available offline, so every image is shrunk by box
//! averaging (to 64x48 for the third view: 48 patches; to 32x24 for the wrist camera, whose
//! view needs less spatial detail: 12 patches), cut into 8x8-pixel patches, and each patch goes
//! through a fixed, seeded random projection followed by a ReLU. The encoder has no trainable
//! weights, so features are computed once per image when the shards are loaded; the
//! trainable part of the state encoder (patch projection, position embeddings, attention
//! pooling) sits on top. Any other frozen encoder with the same `encode` signature fits.

use image::RgbImage;

use tracekit_schema::Rng;

const PATCH: usize = 8;
const PATCH_VALUES: usize = PATCH * PATCH * 3;

/// A fixed random-feature patch encoder: an image becomes `patches` features of
/// `feature_dim` values each.
#[derive(Clone, Debug)]
pub struct PatchEncoder {
    feature_dim: usize,
    /// Width and height of the shrunk image (multiples of the patch size).
    grid: (usize, usize),
    /// [feature_dim, PATCH_VALUES]
    weights: Vec<f32>,
    bias: Vec<f32>,
}

impl PatchEncoder {
    /// The third-view encoder (48 patches) with `feature_dim` features per patch; the seed
    /// fixes the projection.
    pub(crate) fn new(feature_dim: usize, seed: u64) -> Self {
        Self::with_grid(feature_dim, (64, 48), seed)
    }

    /// The wrist-camera encoder (12 patches).
    pub(crate) fn coarse(feature_dim: usize, seed: u64) -> Self {
        Self::with_grid(feature_dim, (32, 24), seed)
    }

    /// An encoder shrinking images to `grid` (width, height; rounded to whole patches).
    pub(crate) fn with_grid(feature_dim: usize, grid: (usize, usize), seed: u64) -> Self {
        let grid = (
            (grid.0 / PATCH).max(1) * PATCH,
            (grid.1 / PATCH).max(1) * PATCH,
        );
        let mut rng = Rng::new(seed);
        let scale = 1.0 / (PATCH_VALUES as f64).sqrt();
        let weights = (0..feature_dim * PATCH_VALUES)
            .map(|_| (rng.normal() * scale) as f32)
            .collect();
        let bias = (0..feature_dim)
            .map(|_| (rng.normal() * 0.1) as f32)
            .collect();
        Self {
            feature_dim,
            grid,
            weights,
            bias,
        }
    }

    /// Patches per image.
    pub(crate) fn patches(&self) -> usize {
        (self.grid.0 / PATCH) * (self.grid.1 / PATCH)
    }

    /// Features of one image, [patches, feature_dim] row-major.
    pub(crate) fn encode(&self, image: &RgbImage) -> Vec<f32> {
        let (gw, gh) = self.grid;
        let grid = shrink(image, gw, gh);
        let (pw, ph) = (gw / PATCH, gh / PATCH);
        let mut out = Vec::with_capacity(self.patches() * self.feature_dim);
        let mut patch = [0f32; PATCH_VALUES];
        for py in 0..ph {
            for px in 0..pw {
                let mut i = 0;
                for y in 0..PATCH {
                    for x in 0..PATCH {
                        let base = ((py * PATCH + y) * gw + px * PATCH + x) * 3;
                        patch[i..i + 3].copy_from_slice(&grid[base..base + 3]);
                        i += 3;
                    }
                }
                for f in 0..self.feature_dim {
                    let w = &self.weights[f * PATCH_VALUES..(f + 1) * PATCH_VALUES];
                    let dot: f32 = w.iter().zip(&patch).map(|(a, b)| a * b).sum();
                    out.push((dot + self.bias[f]).max(0.0));
                }
            }
        }
        out
    }
}

/// Box-average the image to grid_w x grid_h, values in [-1, 1].
fn shrink(image: &RgbImage, grid_w: usize, grid_h: usize) -> Vec<f32> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let raw = image.as_raw();
    let mut out = vec![0f32; grid_w * grid_h * 3];
    if w == 0 || h == 0 {
        return out;
    }
    for gy in 0..grid_h {
        let y0 = gy * h / grid_h;
        let y1 = ((gy + 1) * h / grid_h).max(y0 + 1).min(h);
        for gx in 0..grid_w {
            let x0 = gx * w / grid_w;
            let x1 = ((gx + 1) * w / grid_w).max(x0 + 1).min(w);
            let mut sum = [0u32; 3];
            for y in y0..y1 {
                let row = &raw[(y * w + x0) * 3..(y * w + x1) * 3];
                for px in row.chunks_exact(3) {
                    sum[0] += u32::from(px[0]);
                    sum[1] += u32::from(px[1]);
                    sum[2] += u32::from(px[2]);
                }
            }
            let n = ((y1 - y0) * (x1 - x0)) as f32;
            let o = (gy * grid_w + gx) * 3;
            for c in 0..3 {
                out[o + c] = sum[c] as f32 / n / 127.5 - 1.0;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_are_fixed_and_local() {
        let enc = PatchEncoder::new(16, 1);
        assert_eq!(enc.patches(), 48);
        let mut img = RgbImage::from_pixel(320, 240, image::Rgb([40, 40, 40]));
        let a = enc.encode(&img);
        assert_eq!(a.len(), 48 * 16);
        assert_eq!(a, PatchEncoder::new(16, 1).encode(&img));
        assert_eq!(PatchEncoder::coarse(16, 1).encode(&img).len(), 12 * 16);
        // A bright blob in the top-left corner changes only the first patch's features.
        for y in 0..30 {
            for x in 0..30 {
                img.put_pixel(x, y, image::Rgb([230, 40, 210]));
            }
        }
        let b = enc.encode(&img);
        assert_ne!(a[..16], b[..16]);
        assert_eq!(a[16..], b[16..]);
    }
}
