//! Centre crop and resize of training images, done once at export: decode, crop a square,
//! resize with a triangle filter, re-encode.

use crate::error::ImageError;

/// JPEG quality of images re-encoded by [`crop_resize`].
pub const JPEG_QUALITY: u8 = 92;

/// Decodes an encoded image, crops the square `[x0, y0, side]`, resizes it to `size` x `size`
/// (triangle filter) and re-encodes it (PNG when `png`, else JPEG at [`JPEG_QUALITY`]).
pub fn crop_resize(
    bytes: &[u8],
    crop: [u32; 3],
    size: u32,
    png: bool,
) -> Result<Vec<u8>, ImageError> {
    use image::GenericImageView;
    let [x0, y0, side] = crop;
    let img = image::load_from_memory(bytes).map_err(ImageError::Decode)?;
    let (w, h) = img.dimensions();
    if x0 + side > w || y0 + side > h || side == 0 || size == 0 {
        return Err(ImageError::CropOutside {
            image: (w, h),
            origin: (x0, y0),
            side,
        });
    }
    let img = match img {
        image::DynamicImage::ImageRgb8(rgb) => {
            image::DynamicImage::ImageRgb8(resize_rgb8(&rgb, [x0, y0, side], size))
        }
        other => other.crop_imm(x0, y0, side, side).resize_exact(
            size,
            size,
            image::imageops::FilterType::Triangle,
        ),
    };
    let mut out = Vec::new();
    if png {
        img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .map_err(|source| ImageError::Encode {
                format: "PNG",
                source,
            })?;
    } else {
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY)
            .encode_image(&img.to_rgb8())
            .map_err(|source| ImageError::Encode {
                format: "JPEG",
                source,
            })?;
    }
    Ok(out)
}

/// The source pixels and weights (summing to 1 in 16.16 fixed point) of each output pixel of a
/// triangle (linear) filter from `from` pixels to `to`, widened by the scale when shrinking
/// (as `image`'s `FilterType::Triangle`), pixel centres at integers.
fn triangle_taps(from: u32, to: u32) -> Vec<(usize, Vec<i32>)> {
    let scale = from as f64 / to as f64;
    let support = scale.max(1.0);
    (0..to)
        .map(|u| {
            let centre = (u as f64 + 0.5) * scale - 0.5;
            let first = (centre - support).ceil().max(0.0) as usize;
            let last = ((centre + support).floor() as usize).min(from as usize - 1);
            let weights: Vec<f64> = (first..=last)
                .map(|i| (1.0 - (i as f64 - centre).abs() / support).max(0.0))
                .collect();
            let total: f64 = weights.iter().sum();
            let mut fixed: Vec<i32> = weights
                .iter()
                .map(|w| (w / total * 65536.0).round() as i32)
                .collect();
            // Rounding: put the remainder on the largest weight so a flat image stays flat.
            let rest = 65536 - fixed.iter().sum::<i32>();
            if let Some(m) = fixed.iter_mut().max() {
                *m += rest;
            }
            (first, fixed)
        })
        .collect()
}

/// Crop `[x0, y0, side]` out of an RGB image and resize it to `size` x `size` with a triangle
/// filter: two separable integer passes (the generic `image` resize works per pixel in floats
/// and was most of the time of `export --resize`).
fn resize_rgb8(img: &image::RgbImage, crop: [u32; 3], size: u32) -> image::RgbImage {
    let [x0, y0, side] = crop;
    let taps = triangle_taps(side, size);
    let (w, n, side_u) = (img.width() as usize, size as usize, side as usize);
    let raw = img.as_raw();
    // Horizontal pass over the crop's rows: side rows of n pixels, 16.16 fixed point.
    let mut mid = vec![0i32; side_u * n * 3];
    for y in 0..side_u {
        let row = &raw[((y0 as usize + y) * w + x0 as usize) * 3..][..side_u * 3];
        for (u, (first, weights)) in taps.iter().enumerate() {
            let mut acc = [0i32; 3];
            for (k, wt) in weights.iter().enumerate() {
                let p = &row[(first + k) * 3..(first + k) * 3 + 3];
                for c in 0..3 {
                    acc[c] += wt * p[c] as i32;
                }
            }
            // Keep 8 fractional bits: at most 255 * 2^8 per value, so the next pass fits in i32
            // with weights up to 2^16.
            for c in 0..3 {
                mid[(y * n + u) * 3 + c] = (acc[c] + (1 << 7)) >> 8;
            }
        }
    }
    let mut out = vec![0u8; n * n * 3];
    for (v, (first, weights)) in taps.iter().enumerate() {
        for u in 0..n {
            let mut acc = [0i64; 3];
            for (k, wt) in weights.iter().enumerate() {
                let at = ((first + k) * n + u) * 3;
                for c in 0..3 {
                    acc[c] += *wt as i64 * mid[at + c] as i64;
                }
            }
            for c in 0..3 {
                out[(v * n + u) * 3 + c] = ((acc[c] + (1 << 23)) >> 24).clamp(0, 255) as u8;
            }
        }
    }
    image::RgbImage::from_raw(size, size, out).unwrap_or_else(|| image::RgbImage::new(size, size))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_integer_resize_matches_the_image_crates_triangle_filter() {
        // A busy image: gradients plus a hash pattern.
        let img = image::RgbImage::from_fn(40, 30, |x, y| {
            let h = (x * 7 + y * 13).wrapping_mul(2_654_435_761) >> 24;
            image::Rgb([(x * 6) as u8, (y * 8) as u8, h as u8])
        });
        for (crop, size) in [([5, 0, 30], 24), ([0, 0, 30], 30), ([3, 2, 20], 37)] {
            let ours = resize_rgb8(&img, crop, size);
            let theirs = image::DynamicImage::ImageRgb8(img.clone())
                .crop_imm(crop[0], crop[1], crop[2], crop[2])
                .resize_exact(size, size, image::imageops::FilterType::Triangle)
                .to_rgb8();
            let worst = ours
                .as_raw()
                .iter()
                .zip(theirs.as_raw())
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap_or(0);
            assert!(worst <= 2, "crop {crop:?} -> {size}: differs by {worst}");
        }
        // A flat image stays flat; the same size is a copy.
        let flat = image::RgbImage::from_pixel(50, 40, image::Rgb([200, 17, 3]));
        assert!(
            resize_rgb8(&flat, [4, 0, 40], 23)
                .pixels()
                .all(|p| p.0 == [200, 17, 3])
        );
        let same = resize_rgb8(&img, [5, 0, 30], 30);
        assert_eq!(
            same,
            image::imageops::crop_imm(&img, 5, 0, 30, 30).to_image()
        );
    }
}
