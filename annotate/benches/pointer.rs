//! Throughput of the ONNX pointer (default model) at batch 1, 8 and 32, split into JPEG
//! decoding and inference, beside plain onnxruntime in Python on the same decoded frames;
//! and the time of a camera fit.
//!
//! `cargo bench -p tracekit-annotate --bench pointer` (set `POINTER_BENCH_FRAMES=N` for more
//! or fewer frames, default 192; `POINTER_BENCH_MODEL=PATH` for another model with a card,
//! such as one from `tracekit pointer train`: Python then gets the frames as the card prepares
//! them, at the card's input size).

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::io::Write;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use tracekit_annotate::{FitOptions, fit_camera, fit_extrinsic};
use tracekit_annotate::{PointerMethod, PointerOptions};
use tracekit_schema::{Camera, Pose};

/// A tabletop-like 320x240 frame: a wood-toned gradient with noise, a few boxes, and the
/// magenta gripper (palm and two fingers) at a moving position.
fn frame(k: usize) -> Vec<u8> {
    let mut img = RgbImage::new(320, 240);
    let mut seed = 0x9E37_79B9u32.wrapping_mul(k as u32 + 1);
    for (x, y, p) in img.enumerate_pixels_mut() {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        let n = (seed % 12) as i32 - 6;
        let v = |b: i32| (b + n).clamp(0, 255) as u8;
        *p = if y < 60 {
            Rgb([v(120), v(120), v(130)])
        } else {
            Rgb([v(150 + (x as i32 % 40) / 4), v(105), v(70)])
        };
    }
    let (cx, cy) = (60 + (k * 7) % 200, 70 + (k * 5) % 130);
    let mut fill = |x0: usize, y0: usize, w: usize, h: usize, c: [u8; 3]| {
        for y in y0..(y0 + h).min(240) {
            for x in x0..(x0 + w).min(320) {
                img.put_pixel(x as u32, y as u32, Rgb(c));
            }
        }
    };
    fill(40, 150, 40, 30, [160, 30, 30]);
    fill(230, 170, 50, 25, [40, 120, 50]);
    fill(cx - 10, cy - 6, 20, 12, [230, 40, 210]);
    fill(cx - 9, cy + 6, 4, 12, [190, 33, 174]);
    fill(cx + 5, cy + 6, 4, 12, [190, 33, 174]);
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&img)
        .unwrap();
    out
}

/// The frames as the card prepares them (resized, normalised; NCHW float32) in a .npy file.
fn write_npy(path: &Path, frames: &[RgbImage], card: &tracekit_annotate::ModelCard) {
    let (fw, fh) = frames[0].dimensions();
    let (w, h) = card.input_size(fw, fh);
    let header = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, 3, {h}, {w}), }}",
        frames.len()
    );
    let mut header = header.into_bytes();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(b' ');
    }
    header.push(b'\n');
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    f.write_all(b"\x93NUMPY\x01\x00").unwrap();
    f.write_all(&(header.len() as u16).to_le_bytes()).unwrap();
    f.write_all(&header).unwrap();
    let mut buf = vec![0.0f32; 3 * (w * h) as usize];
    for img in frames {
        card.prepare_into(img, &mut buf);
        for v in &buf {
            f.write_all(&v.to_le_bytes()).unwrap();
        }
    }
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let model = std::env::var_os("POINTER_BENCH_MODEL")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| root.join("models/gripper_pointer.onnx"));
    let n: usize = std::env::var("POINTER_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(192);
    let threads = 2;
    let jpegs: Vec<Vec<u8>> = (0..n).map(frame).collect();
    let t = Instant::now();
    let decoded: Vec<RgbImage> = jpegs
        .iter()
        .map(|j| image::load_from_memory(j).unwrap().to_rgb8())
        .collect();
    let decode_1t = t.elapsed().as_secs_f64();
    println!(
        "pointer bench: {} on {n} frames 320x240, {threads} inference workers (one intra-op thread each); JPEG decode on one thread {:.0} frames/s",
        model.display(),
        n as f64 / decode_1t
    );
    let mut rust_infer = Vec::new();
    let mut card = None;
    for batch in [1usize, 8, 32] {
        let pointer =
            PointerMethod::load(&model, &PointerOptions::new().batch(batch).threads(threads))
                .unwrap();
        card.get_or_insert_with(|| pointer.card().clone());
        pointer.point_images(&jpegs[..batch.min(n)]).unwrap(); // warm-up
        let (_, timings) = pointer.point_images_timed(&jpegs).unwrap();
        let t = Instant::now();
        pointer.point_frames(decoded.clone()).unwrap();
        let frames_only = t.elapsed().as_secs_f64();
        rust_infer.push(n as f64 / frames_only);
        println!(
            "batch {batch:>2}: pipeline {:.1} frames/s (wall {:.2} s; decoding {:.2} s, inference {:.2} s, summed over the workers); decoded frames in: {:.1} frames/s",
            n as f64 / timings.wall.as_secs_f64(),
            timings.wall.as_secs_f64(),
            timings.decode.as_secs_f64(),
            timings.inference.as_secs_f64(),
            n as f64 / frames_only
        );
    }
    // Plain onnxruntime in Python on the same decoded frames.
    let python = root.join(".venv/bin/python");
    let npy = std::env::temp_dir().join(format!("pointer_bench_{}.npy", std::process::id()));
    write_npy(&npy, &decoded, card.as_ref().unwrap());
    let out = Command::new(&python)
        .arg(root.join("scripts/bench_pointer.py"))
        .arg(&model)
        .arg(&npy)
        .args(["--threads", &threads.to_string()])
        .output();
    let _ = std::fs::remove_file(&npy);
    match out {
        Ok(out) if out.status.success() => {
            let text = String::from_utf8_lossy(&out.stdout);
            for (line, rust) in text.lines().zip(&rust_infer) {
                let py: f64 = line
                    .split_whitespace()
                    .nth(2)
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(f64::NAN);
                println!(
                    "python onnxruntime {line} (tracekit on decoded frames / python = {:.2})",
                    rust / py
                );
            }
        }
        Ok(out) => println!(
            "python bench failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) => println!("python bench not run ({}): {e}", python.display()),
    }
    // Camera fit: 1000 correspondences, 2 px noise, 30 % outliers.
    let eye = Vector3::new(1.2, 0.0, 0.9);
    let z = (Vector3::new(0.45, 0.0, 0.05) - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, z.cross(&x), z]));
    let cam = Camera::pinhole(320, 240, 260.0, 255.0, 161.0, 118.5)
        .with_base_from_camera(Pose::new(eye, UnitQuaternion::from_rotation_matrix(&rot)));
    let mut s = 12345u64;
    let mut u = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut pts, mut px) = (Vec::new(), Vec::new());
    while pts.len() < 1000 {
        let p = Vector3::new(0.25 + 0.45 * u(), -0.3 + 0.6 * u(), 0.02 + 0.3 * u());
        let q = cam.project(&p).unwrap();
        let q = if u() < 0.3 {
            [u() * 320.0, u() * 240.0]
        } else {
            [q.x + 4.0 * (u() - 0.5), q.y + 4.0 * (u() - 0.5)]
        };
        pts.push(p);
        px.push(q);
    }
    for n in [30, 100, 1000] {
        let t = Instant::now();
        let fit = fit_camera(&pts[..n], &px[..n], 320, 240, &FitOptions::new()).unwrap();
        println!(
            "fit (full camera, DLT): {n} correspondences in {:.1} ms (inliers {:.2}, rmse {:.2} px)",
            t.elapsed().as_secs_f64() * 1e3,
            fit.inlier_ratio,
            fit.rmse_px
        );
        let t = Instant::now();
        let fit = fit_extrinsic(&pts[..n], &px[..n], &cam, &FitOptions::new()).unwrap();
        println!(
            "fit (pose, intrinsics known, P3P): {n} correspondences in {:.1} ms (inliers {:.2}, rmse {:.2} px)",
            t.elapsed().as_secs_f64() * 1e3,
            fit.inlier_ratio,
            fit.rmse_px
        );
    }
}
