//! A small 3-D renderer for the tabletop: perspective projection with the schema's pinhole
//! [`Camera`], near-plane clipping, a painter's algorithm over items (far to near, the
//! gripper last), flat-shaded faces with a directional light, soft blob shadows, a textured
//! wooden table, vignetting and sensor noise. Edges are anti-aliased by coverage.

use nalgebra::{Isometry3, Point2, Vector3};
use tracekit_schema::{Camera, ImageFlip, Pose};

use crate::Rng;
use crate::motion::gripper;
use crate::scene::{Pattern, Placed, Shape};

/// The gripper's colour (sRGB): a saturated magenta no other item has.
pub const GRIPPER_RGB: [f32; 3] = [230.0, 40.0, 210.0];
const ARM_RGB: [f32; 3] = [70.0, 72.0, 78.0];
const NEAR: f64 = 0.01;

/// Scene lighting: a directional light plus ambient, varied per episode and per frame.
#[derive(Debug, Clone, Copy)]
pub struct Light {
    /// Unit vector towards the light, base frame.
    pub dir: Vector3<f64>,
    /// Ambient term of the shading.
    pub ambient: f32,
    /// Diffuse term of the shading.
    pub diffuse: f32,
    /// Overall brightness factor (exposure).
    pub exposure: f32,
    /// Colour temperature as a per-channel gain.
    pub tint: [f32; 3],
}

impl Light {
    /// A light for one episode.
    pub fn random(rng: &mut Rng) -> Light {
        let az = rng.range(-2.6, -1.2);
        let el = rng.range(0.9, 1.25);
        let warm = rng.range(-0.04, 0.04) as f32;
        Light {
            dir: Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()).normalize(),
            ambient: rng.range(0.48, 0.58) as f32,
            diffuse: rng.range(0.42, 0.55) as f32,
            exposure: rng.range(0.92, 1.06) as f32,
            tint: [1.0 + warm, 1.0, 1.0 - warm],
        }
    }

    /// A light drawn from much wider ranges (`--lighting varied`): from grazing to overhead,
    /// dim to bright, warm to cold, for recordings under another room's lights.
    pub fn varied(rng: &mut Rng) -> Light {
        let az = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
        let el = rng.range(0.45, 1.45);
        let warm = rng.range(-0.14, 0.14) as f32;
        let green = rng.range(-0.04, 0.04) as f32;
        Light {
            dir: Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()).normalize(),
            ambient: rng.range(0.3, 0.65) as f32,
            diffuse: rng.range(0.3, 0.75) as f32,
            exposure: rng.range(0.7, 1.25) as f32,
            tint: [1.0 + warm, 1.0 + green, 1.0 - warm],
        }
    }

    fn shade(&self, normal: &Vector3<f64>) -> f32 {
        self.ambient + self.diffuse * (normal.dot(&self.dir).max(0.0) as f32)
    }
}

/// A drawable item at a pose for one frame.
#[derive(Debug, Clone)]
pub struct Item<'a> {
    /// The item.
    pub placed: &'a Placed,
    /// Footprint centre on its support (base frame) and yaw.
    pub position: Vector3<f64>,
    /// Yaw, radians.
    pub yaw: f64,
    /// Items resting inside this receptacle (drawn between its inner and outer walls).
    pub contents: Vec<Item<'a>>,
}

/// What the gripper looks like in a frame.
#[derive(Debug, Clone, Copy)]
pub struct GripperPose {
    /// The tool point's pose, base frame.
    pub pose: Pose,
    /// Finger joint position, metres.
    pub finger_m: f64,
    /// Its shape and colours.
    pub look: GripperLook,
}

/// The gripper's shape and colours. The tool point (the ground truth) is the palm centre in
/// every look.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum GripperLook {
    /// The default: a saturated magenta palm with two block fingers.
    #[default]
    Magenta,
    /// A two-finger parallel gripper: a slim body on a wide rail, two long thin fingers with
    /// lighter pads at the tips; `body` and `fingers` are sRGB colours.
    Parallel {
        /// Colour of the body, sRGB.
        body: [u8; 3],
        /// Colour of the fingers, sRGB.
        fingers: [u8; 3],
    },
}

impl GripperLook {
    /// A parallel gripper in a saturated colour (fingers of brushed aluminium).
    pub fn parallel(body: [u8; 3]) -> GripperLook {
        GripperLook::Parallel {
            body,
            fingers: [178, 182, 188],
        }
    }

    /// A dark, anodised parallel gripper (what colour thresholds cannot separate from shadow).
    pub fn dark() -> GripperLook {
        GripperLook::Parallel {
            body: [38, 40, 44],
            fingers: [62, 64, 70],
        }
    }

    /// The parts in the tool frame: (centre, extents, colour), palm first.
    fn parts(&self, opening: f64) -> Vec<(Vector3<f64>, [f64; 3], [f32; 3])> {
        let palm_z = gripper::PALM[2] / 2.0;
        match *self {
            GripperLook::Magenta => {
                let finger_x = opening + gripper::FINGER[0] / 2.0;
                let finger_z = palm_z + gripper::FINGER[2] / 2.0;
                vec![
                    (Vector3::zeros(), gripper::PALM, GRIPPER_RGB),
                    (
                        Vector3::new(finger_x, 0.0, finger_z),
                        gripper::FINGER,
                        GRIPPER_RGB,
                    ),
                    (
                        Vector3::new(-finger_x, 0.0, finger_z),
                        gripper::FINGER,
                        GRIPPER_RGB,
                    ),
                ]
            }
            GripperLook::Parallel { body, fingers } => {
                let body = scale(body, 1.0);
                let fingers = scale(fingers, 1.0);
                let pads = scale_f(fingers, 1.2);
                let finger = [0.008, 0.018, 0.058];
                let rail = [0.11, 0.02, 0.012];
                let finger_x = opening + finger[0] / 2.0;
                let finger_z = palm_z + finger[2] / 2.0;
                let pad = [0.009, 0.019, 0.014];
                let pad_z = palm_z + finger[2] - pad[2] / 2.0;
                vec![
                    (Vector3::zeros(), [0.05, 0.04, 0.034], body),
                    (Vector3::new(0.0, 0.0, palm_z), rail, body),
                    (Vector3::new(finger_x, 0.0, finger_z), finger, fingers),
                    (Vector3::new(-finger_x, 0.0, finger_z), finger, fingers),
                    (Vector3::new(finger_x, 0.0, pad_z), pad, pads),
                    (Vector3::new(-finger_x, 0.0, pad_z), pad, pads),
                ]
            }
        }
    }
}

/// A float RGB image being drawn (values 0..255, sRGB).
#[derive(Debug, Clone)]
pub struct Canvas {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Pixels, row-major from the top-left.
    pub rgb: Vec<[f32; 3]>,
}

impl Canvas {
    /// A black canvas.
    pub fn new(width: usize, height: usize) -> Canvas {
        Canvas {
            width,
            height,
            rgb: vec![[0.0; 3]; width * height],
        }
    }

    /// Fills a convex polygon (any winding) with a colour function of the pixel, blending by
    /// coverage (`feather` pixels of soft edge) and `alpha`.
    pub fn fill_convex(
        &mut self,
        pts: &[Point2<f64>],
        alpha: f32,
        feather: f64,
        mut colour: impl FnMut(f64, f64) -> [f32; 3],
    ) {
        if pts.len() < 3 {
            return;
        }
        let area: f64 = (0..pts.len())
            .map(|i| {
                let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                a.x * b.y - b.x * a.y
            })
            .sum();
        if area.abs() < 1e-9 || !area.is_finite() {
            return;
        }
        let sign = area.signum();
        // Edge lines as (nx, ny, c): signed distance n.p + c, positive inside.
        let edges: Vec<(f64, f64, f64)> = (0..pts.len())
            .filter_map(|i| {
                let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                let (dx, dy) = (b.x - a.x, b.y - a.y);
                let len = dx.hypot(dy);
                if len < 1e-12 {
                    return None;
                }
                let (nx, ny) = (-dy * sign / len, dx * sign / len);
                Some((nx, ny, -(nx * a.x + ny * a.y)))
            })
            .collect();
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in pts {
            x0 = x0.min(p.x);
            y0 = y0.min(p.y);
            x1 = x1.max(p.x);
            y1 = y1.max(p.y);
        }
        let pad = feather + 1.0;
        let xs = (x0 - pad).floor().max(0.0) as usize;
        let ys = (y0 - pad).floor().max(0.0) as usize;
        let xe = ((x1 + pad).ceil().min(self.width as f64 - 1.0)).max(-1.0);
        let ye = ((y1 + pad).ceil().min(self.height as f64 - 1.0)).max(-1.0);
        if xe < 0.0 || ye < 0.0 {
            return;
        }
        let (xe, ye) = (xe as usize, ye as usize);
        for y in ys..=ye {
            let fy = y as f64;
            for x in xs..=xe {
                let fx = x as f64;
                let mut d = f64::MAX;
                for &(nx, ny, c) in &edges {
                    d = d.min(nx * fx + ny * fy + c);
                }
                let cover = (d / feather + 0.5).clamp(0.0, 1.0) as f32 * alpha;
                if cover <= 0.0 {
                    continue;
                }
                let c = colour(fx, fy);
                let px = &mut self.rgb[y * self.width + x];
                for k in 0..3 {
                    px[k] += (c[k] - px[k]) * cover;
                }
            }
        }
    }

    /// Sensor effects and quantisation: exposure, vignetting, noise, 8-bit RGB.
    pub fn finish(
        &self,
        exposure: f32,
        tint: [f32; 3],
        noise_sigma: f32,
        rng: &mut Rng,
    ) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.width * self.height * 3);
        let (cx, cy) = (self.width as f32 / 2.0, self.height as f32 / 2.0);
        let norm = 0.22 / (cx * cx + cy * cy);
        // Vignetting is separable: 1 - a(x) - b(y).
        let ax: Vec<f32> = (0..self.width)
            .map(|x| (x as f32 - cx).powi(2) * norm)
            .collect();
        let gain = [exposure * tint[0], exposure * tint[1], exposure * tint[2]];
        // Triangular noise from two bytes: sd of (a + b - 255) / 255 is 0.408.
        let amp = 2.45 * noise_sigma / 255.0;
        for y in 0..self.height {
            let by = (y as f32 - cy).powi(2) * norm;
            let row = &self.rgb[y * self.width..(y + 1) * self.width];
            for (px, a) in row.iter().zip(&ax) {
                let vignette = 1.0 - a - by;
                let bits = rng.next_u32();
                for k in 0..3 {
                    let n1 = ((bits >> (k * 8)) & 0xff) as f32;
                    let n2 = ((bits >> ((k * 8 + 4) % 32)) & 0xff) as f32;
                    let v = px[k] * gain[k] * vignette + (n1 + n2 - 255.0) * amp + 0.5;
                    out.push(v.clamp(0.0, 255.0) as u8);
                }
            }
        }
        out
    }
}

/// A camera placed for one frame.
pub struct View<'a> {
    /// The camera.
    pub camera: &'a Camera,
    camera_from_base: Isometry3<f64>,
    eye: Vector3<f64>,
    /// Pixel-direction signs of the stored image relative to the camera's x and y.
    flip: (f64, f64),
}

impl<'a> View<'a> {
    /// `camera` with its `base_from_camera` (identity when absent).
    pub fn new(camera: &'a Camera) -> View<'a> {
        let base_from_camera = camera
            .base_from_camera
            .map(|p| p.to_isometry())
            .unwrap_or_else(Isometry3::identity);
        let flip = match camera.flip {
            ImageFlip::None => (1.0, 1.0),
            ImageFlip::Vertical => (1.0, -1.0),
            ImageFlip::Horizontal => (-1.0, 1.0),
            ImageFlip::Both => (-1.0, -1.0),
        };
        View {
            camera,
            camera_from_base: base_from_camera.inverse(),
            eye: base_from_camera.translation.vector,
            flip,
        }
    }

    fn to_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.camera_from_base.transform_vector(p) + self.camera_from_base.translation.vector
    }

    /// Projects a planar polygon (base frame), clipped at the near plane.
    fn polygon(&self, pts: &[Vector3<f64>]) -> Vec<Point2<f64>> {
        let cam: Vec<Vector3<f64>> = pts.iter().map(|p| self.to_camera(p)).collect();
        let mut clipped = Vec::with_capacity(cam.len() + 2);
        for i in 0..cam.len() {
            let (a, b) = (cam[i], cam[(i + 1) % cam.len()]);
            let (ina, inb) = (a.z >= NEAR, b.z >= NEAR);
            if ina {
                clipped.push(a);
            }
            if ina != inb {
                let t = (NEAR - a.z) / (b.z - a.z);
                clipped.push(a + (b - a) * t);
            }
        }
        clipped
            .iter()
            .filter_map(|p| self.camera.project_camera(p))
            .collect()
    }

    /// Whether the outside of a face with `normal` through `point` faces the camera.
    fn faces_camera(&self, point: &Vector3<f64>, normal: &Vector3<f64>) -> bool {
        normal.dot(&(point - self.eye)) < 0.0
    }

    fn depth(&self, p: &Vector3<f64>) -> f64 {
        self.to_camera(p).z
    }
}

/// Deterministic value noise in [0, 1).
fn hash2(x: i64, y: i64, salt: u64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn value_noise(x: f64, y: f64, salt: u64) -> f64 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i64, yi as i64);
    let a = hash2(xi, yi, salt);
    let b = hash2(xi + 1, yi, salt);
    let c = hash2(xi, yi + 1, salt);
    let d = hash2(xi + 1, yi + 1, salt);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Table top extents in the base frame (z = 0).
const TABLE_X: (f64, f64) = (-0.15, 1.2);
const TABLE_Y: (f64, f64) = (-0.75, 0.75);
const FLOOR_Z: f64 = -0.76;

/// Texel size of the table texture, metres.
const TEXEL_M: f64 = 0.0015;

/// The table's wood texture, computed once per run and sampled per pixel.
pub struct TableTexture {
    nx: usize,
    ny: usize,
    texels: Vec<[f32; 3]>,
}

impl TableTexture {
    /// The table's wood texture for `salt`.
    pub fn new(salt: u64) -> TableTexture {
        let nx = ((TABLE_X.1 - TABLE_X.0) / TEXEL_M).ceil() as usize;
        let ny = ((TABLE_Y.1 - TABLE_Y.0) / TEXEL_M).ceil() as usize;
        let mut texels = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            let y = TABLE_Y.0 + (j as f64 + 0.5) * TEXEL_M;
            for i in 0..nx {
                let x = TABLE_X.0 + (i as f64 + 0.5) * TEXEL_M;
                texels.push(wood(x, y, salt));
            }
        }
        TableTexture { nx, ny, texels }
    }

    /// A cluttered table: the wood under a litter of flat things (papers, cloths, tape, cables,
    /// printed patterns in any colour, magenta and dark ones included), different per salt.
    pub fn cluttered(salt: u64) -> TableTexture {
        let mut t = TableTexture::new(salt);
        let mut rng = Rng::pcg32(salt, 0xC1_0773);
        let n = 40 + rng.below(30);
        for _ in 0..n {
            let colour = [
                rng.range(10.0, 250.0) as f32,
                rng.range(10.0, 250.0) as f32,
                rng.range(10.0, 250.0) as f32,
            ];
            let second = [
                rng.range(10.0, 250.0) as f32,
                rng.range(10.0, 250.0) as f32,
                rng.range(10.0, 250.0) as f32,
            ];
            let (cx, cy) = (
                rng.range(TABLE_X.0, TABLE_X.1),
                rng.range(TABLE_Y.0, TABLE_Y.1),
            );
            let thin = rng.chance(0.3);
            let (hw, hh) = if thin {
                (rng.range(0.05, 0.25), rng.range(0.002, 0.008))
            } else {
                (rng.range(0.015, 0.12), rng.range(0.015, 0.12))
            };
            let yaw = rng.range(0.0, std::f64::consts::PI);
            let round = !thin && rng.chance(0.3);
            let pattern = rng.below(3);
            let (s, c) = yaw.sin_cos();
            let reach = hw.hypot(hh);
            let i0 = (((cx - reach - TABLE_X.0) / TEXEL_M).floor().max(0.0)) as usize;
            let i1 = ((((cx + reach - TABLE_X.0) / TEXEL_M).ceil().max(0.0)) as usize).min(t.nx);
            let j0 = (((cy - reach - TABLE_Y.0) / TEXEL_M).floor().max(0.0)) as usize;
            let j1 = ((((cy + reach - TABLE_Y.0) / TEXEL_M).ceil().max(0.0)) as usize).min(t.ny);
            for j in j0..j1 {
                let y = TABLE_Y.0 + (j as f64 + 0.5) * TEXEL_M - cy;
                for i in i0..i1 {
                    let x = TABLE_X.0 + (i as f64 + 0.5) * TEXEL_M - cx;
                    let (u, v) = (c * x + s * y, -s * x + c * y);
                    let inside = if round {
                        (u / hw).powi(2) + (v / hh).powi(2) <= 1.0
                    } else {
                        u.abs() <= hw && v.abs() <= hh
                    };
                    if !inside {
                        continue;
                    }
                    let alt = match pattern {
                        0 => false,
                        1 => (u * 60.0).rem_euclid(1.0) < 0.5,
                        _ => ((u * 40.0).floor() + (v * 40.0).floor()).rem_euclid(2.0) < 1.0,
                    };
                    t.texels[j * t.nx + i] = if alt { second } else { colour };
                }
            }
        }
        t
    }

    fn at(&self, x: f64, y: f64) -> Option<[f32; 3]> {
        let i = ((x - TABLE_X.0) / TEXEL_M).floor();
        let j = ((y - TABLE_Y.0) / TEXEL_M).floor();
        if i < 0.0 || j < 0.0 {
            return None;
        }
        let (i, j) = (i as usize, j as usize);
        (i < self.nx && j < self.ny).then(|| self.texels[j * self.nx + i])
    }
}

/// Unit ray directions of every pixel in the camera frame (they depend on the intrinsics
/// only, so a moving camera reuses them).
pub struct Rays {
    width: usize,
    dirs: Vec<Vector3<f64>>,
}

impl Rays {
    /// The ray through every pixel centre of `camera`, in its frame.
    pub fn new(camera: &Camera) -> Rays {
        let mut cam = *camera;
        cam.base_from_camera = None;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let mut dirs = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                dirs.push(cam.unproject(&Point2::new(x as f64, y as f64)).direction);
            }
        }
        Rays { width: w, dirs }
    }
}

/// The wooden table, floor and wall behind every item, one ray per pixel.
pub fn background(
    view: &View,
    light: &Light,
    canvas: &mut Canvas,
    table: &TableTexture,
    rays: &Rays,
) {
    let w = canvas.width;
    let up_shade = light.shade(&Vector3::z());
    let rotation = view.camera_from_base.rotation.inverse();
    let o = view.eye;
    for (idx, dir) in rays.dirs.iter().enumerate().take(canvas.rgb.len()) {
        let (x, y) = (idx % rays.width, idx / rays.width);
        let d = rotation * dir;
        let mut colour = [196.0, 194.0, 188.0];
        let mut shade = 0.85 + 0.1 * d.z.clamp(-1.0, 1.0) as f32;
        if d.z < -1e-9 {
            let s = -o.z / d.z;
            let p = o + d * s;
            if let Some(c) = table.at(p.x, p.y).filter(|_| s > 0.0) {
                colour = c;
                let r2 = (p.x - 0.5).powi(2) + p.y.powi(2);
                shade = up_shade * (1.0 - 0.3 * r2 as f32).max(0.6);
            } else {
                let s = (FLOOR_Z - o.z) / d.z;
                let p = o + d * s;
                if p.x.abs() < 3.0 && p.y.abs() < 3.0 {
                    let n = hash2((p.x * 300.0) as i64, (p.y * 300.0) as i64, 7) as f32;
                    colour = [88.0 + 8.0 * n, 90.0 + 8.0 * n, 98.0 + 8.0 * n];
                    shade = 0.75;
                }
            }
        }
        canvas.rgb[y * w + x] = [colour[0] * shade, colour[1] * shade, colour[2] * shade];
    }
}

/// Planks along the base y axis with grain and seams.
fn wood(x: f64, y: f64, salt: u64) -> [f32; 3] {
    let plank_w = 0.14;
    let plank = (x / plank_w).floor();
    let within = x / plank_w - plank;
    let tone = hash2(plank as i64, 0, salt) as f32;
    let grain_n = value_noise(x * 25.0, y * 3.0, salt ^ 0x51);
    let grain = (0.5 + 0.5 * ((x * 220.0 + grain_n * 9.0).sin())) as f32;
    let fine = value_noise(x * 300.0, y * 40.0, salt ^ 0x77) as f32;
    let seam = if !(0.012..=0.988).contains(&within) {
        0.55
    } else {
        1.0
    };
    let k = (0.82 + 0.12 * tone + 0.08 * grain + 0.06 * fine) * seam;
    [182.0 * k, 138.0 * k, 96.0 * k]
}

fn scale(c: [u8; 3], s: f32) -> [f32; 3] {
    [
        f32::from(c[0]) * s,
        f32::from(c[1]) * s,
        f32::from(c[2]) * s,
    ]
}

fn scale_f(c: [f32; 3], s: f32) -> [f32; 3] {
    [c[0] * s, c[1] * s, c[2] * s]
}

/// Corners of an oriented box: footprint centre `c` (bottom face at c.z), yaw, size.
fn box_corners(c: &Vector3<f64>, yaw: f64, size: [f64; 3]) -> [Vector3<f64>; 8] {
    let (s, co) = yaw.sin_cos();
    let ex = Vector3::new(co, s, 0.0) * (size[0] / 2.0);
    let ey = Vector3::new(-s, co, 0.0) * (size[1] / 2.0);
    let ez = Vector3::new(0.0, 0.0, size[2]);
    let b = c;
    [
        b - ex - ey,
        b + ex - ey,
        b + ex + ey,
        b - ex + ey,
        b - ex - ey + ez,
        b + ex - ey + ez,
        b + ex + ey + ez,
        b - ex + ey + ez,
    ]
}

/// Faces of a box from its corners (as `box_corners` orders them), outward winding.
const BOX_FACES: [[usize; 4]; 6] = [
    [0, 1, 2, 3], // bottom
    [4, 5, 6, 7], // top
    [0, 1, 5, 4], // -y
    [1, 2, 6, 5], // +x
    [2, 3, 7, 6], // +y
    [3, 0, 4, 7], // -x
];

fn face_normal(p: &[Vector3<f64>]) -> Vector3<f64> {
    let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
    n.try_normalize(1e-12).unwrap_or_else(Vector3::z)
}

/// Draws a solid convex mesh given as faces (outward normals computed from the centroid).
fn draw_solid(
    view: &View,
    light: &Light,
    canvas: &mut Canvas,
    faces: &[Vec<Vector3<f64>>],
    centroid: &Vector3<f64>,
    mut colour: impl FnMut(usize, &[Point2<f64>], f64, f64) -> [f32; 3],
    base: [f32; 3],
) {
    for (i, f) in faces.iter().enumerate() {
        let centre = f.iter().sum::<Vector3<f64>>() / f.len() as f64;
        let mut n = face_normal(f);
        if n.dot(&(centre - centroid)) < 0.0 {
            n = -n;
        }
        if !view.faces_camera(&centre, &n) {
            continue;
        }
        let shade = light.shade(&n);
        let pts = view.polygon(f);
        let pts2 = pts.clone();
        let c = scale_f(base, shade);
        canvas.fill_convex(&pts, 1.0, 1.0, |x, y| {
            let pattern = colour(i, &pts2, x, y);
            if pattern[0] < 0.0 {
                c
            } else {
                scale_f(pattern, shade)
            }
        });
    }
}

fn ring(c: &Vector3<f64>, radius: f64, z: f64, n: usize) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            Vector3::new(c.x + radius * a.cos(), c.y + radius * a.sin(), c.z + z)
        })
        .collect()
}

/// Blob shadows of items and the gripper on the table.
pub fn shadows(
    view: &View,
    light: &Light,
    canvas: &mut Canvas,
    items: &[Item],
    hand: &GripperPose,
) {
    let shift = Vector3::new(-light.dir.x, -light.dir.y, 0.0) / light.dir.z.max(0.3);
    let mut blob = |c: Vector3<f64>, radius: f64, height: f64, darkness: f32| {
        let centre = Vector3::new(c.x, c.y, 0.0005) + shift * (height * 0.5);
        let pts = view.polygon(&ring(&centre, radius, 0.0, 20));
        let feather = 1.5 + 12.0 * height;
        canvas.fill_convex(&pts, darkness, feather, |_, _| [20.0, 16.0, 12.0]);
    };
    for it in items {
        if it.position.z < 0.002 {
            blob(
                it.position,
                it.placed.radius() * 0.95,
                it.placed.height(),
                0.32,
            );
        }
    }
    let h = hand.pose.position.z.max(0.0);
    let darkness = (0.4 * (-h / 0.25).exp()) as f32;
    blob(hand.pose.position, 0.045 + 0.05 * h, h, darkness);
}

/// Draws one item (and what rests inside it).
pub fn draw_item(view: &View, light: &Light, canvas: &mut Canvas, item: &Item) {
    let p = item.placed;
    let c = item.position;
    match p.shape {
        Shape::Box => {
            let corners = box_corners(&c, item.yaw, p.size);
            let faces: Vec<Vec<Vector3<f64>>> = BOX_FACES
                .iter()
                .map(|f| f.iter().map(|&i| corners[i]).collect())
                .collect();
            let centroid = c + Vector3::new(0.0, 0.0, p.size[2] / 2.0);
            let second = scale(p.second_colour, 1.0);
            let pattern = p.pattern;
            let salt = p.name.len() as u64;
            draw_solid(
                view,
                light,
                canvas,
                &faces,
                &centroid,
                |_face, pts, x, y| pattern_colour(pattern, pts, x, y, second, salt),
                scale(p.colour, 1.0),
            );
        }
        Shape::Cylinder => {
            let n = 18;
            let r = p.size[0] / 2.0;
            let bottom = ring(&c, r, 0.0, n);
            let top = ring(&c, r, p.size[2], n);
            let mut faces: Vec<Vec<Vector3<f64>>> = (0..n)
                .map(|i| vec![bottom[i], bottom[(i + 1) % n], top[(i + 1) % n], top[i]])
                .collect();
            faces.push(top);
            let centroid = c + Vector3::new(0.0, 0.0, p.size[2] / 2.0);
            draw_solid(
                view,
                light,
                canvas,
                &faces,
                &centroid,
                |_, _, _, _| [-1.0; 3],
                scale(p.colour, 1.0),
            );
        }
        Shape::Sphere => draw_sphere(view, light, canvas, p, &c),
        Shape::OpenBox | Shape::Bowl => draw_receptacle(view, light, canvas, item),
    }
}

/// A pattern colour at a pixel of a face, or a negative colour for the plain base colour.
fn pattern_colour(
    pattern: Pattern,
    pts: &[Point2<f64>],
    x: f64,
    y: f64,
    second: [f32; 3],
    salt: u64,
) -> [f32; 3] {
    if pattern == Pattern::Plain || pts.len() < 3 {
        return [-1.0; 3];
    }
    // Affine face coordinates from the first three projected corners.
    let (o, a, b) = (pts[0], pts[1], pts[pts.len() - 1]);
    let (ax, ay, bx, by) = (a.x - o.x, a.y - o.y, b.x - o.x, b.y - o.y);
    let det = ax * by - ay * bx;
    if det.abs() < 1e-9 {
        return [-1.0; 3];
    }
    let (px, py) = (x - o.x, y - o.y);
    let u = (px * by - py * bx) / det;
    let v = (ax * py - ay * px) / det;
    match pattern {
        Pattern::Stripes => {
            if (u * 7.0).rem_euclid(1.0) < 0.42 {
                second
            } else {
                [-1.0; 3]
            }
        }
        Pattern::Spots => {
            if value_noise(u * 6.0, v * 6.0, salt) > 0.72 {
                second
            } else {
                [-1.0; 3]
            }
        }
        Pattern::Plain => [-1.0; 3],
    }
}

fn draw_sphere(view: &View, light: &Light, canvas: &mut Canvas, p: &Placed, c: &Vector3<f64>) {
    let r = p.size[0] / 2.0;
    let centre = c + Vector3::new(0.0, 0.0, r);
    let cam_c = view.to_camera(&centre);
    if cam_c.z < r + NEAR {
        return;
    }
    let Some(px) = view.camera.project_camera(&cam_c) else {
        return;
    };
    let f = view.camera.intrinsics.fy;
    let r_px = f * r / (cam_c.norm_squared() - r * r).max(1e-12).sqrt();
    let light_cam = view.camera_from_base.rotation * light.dir;
    let base = scale(p.colour, 1.0);
    let second = scale(p.second_colour, 1.0);
    let spots = p.pattern == Pattern::Spots;
    let outline: Vec<Point2<f64>> = (0..28)
        .map(|i| {
            let a = std::f64::consts::TAU * f64::from(i) / 28.0;
            Point2::new(px.x + r_px * a.cos(), px.y + r_px * a.sin())
        })
        .collect();
    let (sx, sy) = view.flip;
    let salt = p.name.len() as u64;
    canvas.fill_convex(&outline, 1.0, 1.0, |x, y| {
        let (dx, dy) = ((x - px.x) / r_px, (y - px.y) / r_px);
        let d2 = (dx * dx + dy * dy).min(1.0);
        let n = Vector3::new(dx * sx, dy * sy, -(1.0 - d2).sqrt());
        let shade = light.ambient + light.diffuse * (n.dot(&light_cam).max(0.0) as f32);
        // A little specular highlight sells the roundness.
        let h = (light_cam - Vector3::new(0.0, 0.0, 1.0)).normalize();
        let spec = (n.dot(&h).max(0.0).powi(24) * 60.0) as f32;
        let mut c = base;
        if spots && value_noise(dx * 3.0 + 9.0, dy * 3.0 + 9.0, salt) > 0.7 {
            c = second;
        }
        [
            c[0] * shade + spec,
            c[1] * shade + spec,
            c[2] * shade + spec,
        ]
    });
}

/// Open boxes and bowls: inner walls, floor, contents, then the outer walls that face the
/// camera.
fn draw_receptacle(view: &View, light: &Light, canvas: &mut Canvas, item: &Item) {
    let p = item.placed;
    let c = item.position;
    let (bottom, top): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = match p.shape {
        Shape::OpenBox => {
            let k = box_corners(&c, item.yaw, p.size);
            (k[0..4].to_vec(), k[4..8].to_vec())
        }
        _ => (
            ring(&c, p.size[1] / 2.0, 0.0, 22),
            ring(&c, p.size[0] / 2.0, p.size[2], 22),
        ),
    };
    let n = bottom.len();
    let centroid = c + Vector3::new(0.0, 0.0, p.size[2] / 2.0);
    let base = scale(p.colour, 1.0);
    let walls: Vec<Vec<Vector3<f64>>> = (0..n)
        .map(|i| vec![bottom[i], bottom[(i + 1) % n], top[(i + 1) % n], top[i]])
        .collect();
    let mut outer_visible = Vec::new();
    for (i, f) in walls.iter().enumerate() {
        let centre = f.iter().sum::<Vector3<f64>>() / 4.0;
        let mut normal = face_normal(f);
        if normal.dot(&(centre - centroid)) < 0.0 {
            normal = -normal;
        }
        if view.faces_camera(&centre, &normal) {
            outer_visible.push((i, normal));
        } else {
            // Seen from inside: lit from the opposite side, a little darker.
            let shade = light.shade(&-normal) * 0.82;
            let pts = view.polygon(f);
            canvas.fill_convex(&pts, 1.0, 1.0, |_, _| scale_f(base, shade));
        }
    }
    // Floor, slightly above the table to stay in front of the shadow.
    let floor: Vec<Vector3<f64>> = bottom
        .iter()
        .map(|v| v + Vector3::new(0.0, 0.0, 0.003))
        .collect();
    let pts = view.polygon(&floor);
    let shade = light.shade(&Vector3::z()) * 0.78;
    canvas.fill_convex(&pts, 1.0, 1.0, |_, _| scale_f(base, shade));
    let mut contents: Vec<&Item> = item.contents.iter().collect();
    contents.sort_by(|a, b| view.depth(&b.position).total_cmp(&view.depth(&a.position)));
    for it in contents {
        draw_item(view, light, canvas, it);
    }
    for (i, normal) in outer_visible {
        let shade = light.shade(&normal);
        let pts = view.polygon(&walls[i]);
        canvas.fill_convex(&pts, 1.0, 1.0, |_, _| scale_f(base, shade));
    }
    // The rim: a lighter band along the top edge.
    let rim_shade = light.shade(&Vector3::z()) * 1.05;
    for i in 0..n {
        let (a, b) = (top[i], top[(i + 1) % n]);
        let inward_a = (centroid - a).normalize() * 0.006;
        let inward_b = (centroid - b).normalize() * 0.006;
        let band = [
            a,
            b,
            b + Vector3::new(inward_b.x, inward_b.y, 0.0),
            a + Vector3::new(inward_a.x, inward_a.y, 0.0),
        ];
        let pts = view.polygon(&band);
        canvas.fill_convex(&pts, 1.0, 0.8, |_, _| scale_f(base, rim_shade));
    }
}

/// The gripper: a dark arm link, then the magenta palm and fingers (drawn last, so the tool
/// point always shows gripper colour where it is in view).
pub fn draw_gripper(view: &View, light: &Light, canvas: &mut Canvas, hand: &GripperPose) {
    let pose = &hand.pose;
    let to_base = |v: Vector3<f64>| pose.transform_point(&v);
    // Arm link: a cylinder from the palm's back up along -z of the tool frame.
    let n = 14;
    let r = 0.028;
    let ring_at = |z: f64| -> Vec<Vector3<f64>> {
        (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                to_base(Vector3::new(r * a.cos(), r * a.sin(), z))
            })
            .collect()
    };
    let near = ring_at(-gripper::PALM[2] / 2.0);
    let far = ring_at(-0.35);
    let mut faces: Vec<Vec<Vector3<f64>>> = (0..n)
        .map(|i| vec![near[i], near[(i + 1) % n], far[(i + 1) % n], far[i]])
        .collect();
    faces.push(far.clone());
    let centroid = to_base(Vector3::new(0.0, 0.0, -0.18));
    draw_solid(
        view,
        light,
        canvas,
        &faces,
        &centroid,
        |_, _, _, _| [-1.0; 3],
        ARM_RGB,
    );

    // Palm and fingers, farthest part first.
    let opening = hand.finger_m.clamp(0.0, gripper::FINGER_OPEN_M);
    let mut parts = hand.look.parts(opening);
    parts.sort_by(|a, b| {
        view.depth(&to_base(b.0))
            .total_cmp(&view.depth(&to_base(a.0)))
    });
    // Make sure the palm is drawn after the fingers when it is nearer or equal: the palm
    // centre is the tool point the ground truth refers to.
    for (centre, size, rgb) in parts {
        let h = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
        let local = [
            Vector3::new(-h[0], -h[1], -h[2]),
            Vector3::new(h[0], -h[1], -h[2]),
            Vector3::new(h[0], h[1], -h[2]),
            Vector3::new(-h[0], h[1], -h[2]),
            Vector3::new(-h[0], -h[1], h[2]),
            Vector3::new(h[0], -h[1], h[2]),
            Vector3::new(h[0], h[1], h[2]),
            Vector3::new(-h[0], h[1], h[2]),
        ];
        let corners: Vec<Vector3<f64>> = local.iter().map(|v| to_base(centre + v)).collect();
        let faces: Vec<Vec<Vector3<f64>>> = BOX_FACES
            .iter()
            .map(|f| f.iter().map(|&i| corners[i]).collect())
            .collect();
        let centroid = to_base(centre);
        // The magenta stays saturated: a high ambient term, gentle diffuse.
        for f in &faces {
            let fc = f.iter().sum::<Vector3<f64>>() / 4.0;
            let mut nrm = face_normal(f);
            if nrm.dot(&(fc - centroid)) < 0.0 {
                nrm = -nrm;
            }
            if !view.faces_camera(&fc, &nrm) {
                continue;
            }
            let shade = 0.78 + 0.22 * (nrm.dot(&light.dir).max(0.0) as f32);
            let pts = view.polygon(f);
            canvas.fill_convex(&pts, 1.0, 1.0, |_, _| scale_f(rgb, shade));
        }
    }
}

/// Renders one frame: background (reused if given), shadows, items far to near, gripper.
pub fn render(
    view: &View,
    light: &Light,
    background_canvas: &Canvas,
    items: &[Item],
    held: Option<&Item>,
    hand: &GripperPose,
) -> Canvas {
    let mut canvas = background_canvas.clone();
    shadows(view, light, &mut canvas, items, hand);
    let mut order: Vec<&Item> = items.iter().collect();
    order.sort_by(|a, b| {
        let centre = |it: &Item| it.position + Vector3::new(0.0, 0.0, it.placed.height() / 2.0);
        view.depth(&centre(b)).total_cmp(&view.depth(&centre(a)))
    });
    for it in order {
        draw_item(view, light, &mut canvas, it);
    }
    if let Some(it) = held {
        draw_item(view, light, &mut canvas, it);
    }
    draw_gripper(view, light, &mut canvas, hand);
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn convex_fill_covers_the_inside_only() {
        let mut c = Canvas::new(20, 20);
        let sq = [
            Point2::new(5.0, 5.0),
            Point2::new(14.0, 5.0),
            Point2::new(14.0, 14.0),
            Point2::new(5.0, 14.0),
        ];
        c.fill_convex(&sq, 1.0, 1.0, |_, _| [255.0, 0.0, 0.0]);
        assert_eq!(c.rgb[10 * 20 + 10], [255.0, 0.0, 0.0]);
        assert_eq!(c.rgb[2 * 20 + 2], [0.0, 0.0, 0.0]);
        // Edge pixels are half covered.
        assert!((c.rgb[10 * 20 + 5][0] - 127.5).abs() < 1.0);
        // Reverse winding fills the same pixels.
        let mut d = Canvas::new(20, 20);
        let rev: Vec<_> = sq.iter().rev().copied().collect();
        d.fill_convex(&rev, 1.0, 1.0, |_, _| [255.0, 0.0, 0.0]);
        assert_eq!(c.rgb, d.rgb);
    }

    #[test]
    fn value_noise_is_deterministic_and_bounded() {
        for i in 0..100 {
            let v = value_noise(f64::from(i) * 0.37, f64::from(i) * 0.11, 3);
            assert!((0.0..1.0).contains(&v));
            assert_eq!(v, value_noise(f64::from(i) * 0.37, f64::from(i) * 0.11, 3));
        }
    }
}
