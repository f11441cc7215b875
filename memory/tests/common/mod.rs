//! Shared helpers of the integration tests: the peer interpreter and a tiny self-contained test
//! world (axis-aligned boxes over a floor, ray-cast depth, instance colours) with mock models.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::Command;

use memory::{FloatImage, Intrinsics, Mask, ModelError, PixelCentre, RgbImage, ScoredMask};
use memory::{ImageEncoder, Segmenter, TextEncoder};
use nalgebra::{Matrix3, Matrix4, Point3, Vector3};

/// The peer interpreter: `FOUNDIT_PYTHON`, else `<workspace>/.venv/bin/python`; panics (test
/// failure) with "run ./setup.sh" if missing.
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("FOUNDIT_PYTHON") {
        return PathBuf::from(p);
    }
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"));
    assert!(
        p.exists(),
        "peer interpreter {} missing: run ./setup.sh",
        p.display()
    );
    p
}

/// Runs a peer script from tests/peers with args and stdin; returns stdout.
pub fn run_peer(script: &str, args: &[&str], stdin: &str) -> String {
    use std::io::Write;
    let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers")).join(script);
    let mut child = Command::new(python())
        .arg(&path)
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("peer failed to start: run ./setup.sh");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "peer {script} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures")).join(name)
}

/// An axis-aligned labelled box of the test world.
#[derive(Clone, Debug)]
pub struct WorldBox {
    pub class: &'static str,
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

pub struct TestWorld {
    pub boxes: Vec<WorldBox>,
}

pub struct Frame {
    pub image: RgbImage,
    pub depth: FloatImage,
    pub intrinsics: Intrinsics,
    pub world_from_camera: Matrix4<f64>,
    /// instance index per pixel (None = floor / nothing)
    pub labels: Vec<Option<usize>>,
}

/// camera looking from `eye` at `target`, z-up world; camera frame x right, y down, z forward.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Matrix4<f64> {
    let f = (target - eye).normalize();
    let r = f.cross(&Vector3::z()).normalize();
    let d = f.cross(&r);
    let rot = Matrix3::from_columns(&[r, d, f]);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&eye.coords);
    m
}

fn ray_box(o: &Point3<f64>, d: &Vector3<f64>, b: &WorldBox) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if o[k] < b.min[k] || o[k] > b.max[k] {
                return None;
            }
            continue;
        }
        let a = (b.min[k] - o[k]) / d[k];
        let c = (b.max[k] - o[k]) / d[k];
        t0 = t0.max(a.min(c));
        t1 = t1.min(a.max(c));
    }
    (t0 <= t1 && t0 > 1e-9).then_some(t0)
}

impl TestWorld {
    pub fn render(&self, world_from_camera: &Matrix4<f64>, intr: &Intrinsics) -> Frame {
        let (w, h) = (intr.width, intr.height);
        let rot = world_from_camera.fixed_view::<3, 3>(0, 0).into_owned();
        let eye = Point3::from(world_from_camera.fixed_view::<3, 1>(0, 3).into_owned());
        let mut depth = vec![f32::NAN; (w * h) as usize];
        let mut labels = vec![None; (w * h) as usize];
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        for v in 0..h {
            for u in 0..w {
                let pc = intr.backproject(u, v, 1.0);
                let dir = rot * pc.coords; // not unit: t is then the camera z depth
                let mut best = f64::INFINITY;
                let mut lab = None;
                if dir.z < -1e-12 {
                    let t = -eye.z / dir.z;
                    best = t;
                }
                for (i, b) in self.boxes.iter().enumerate() {
                    if let Some(t) = ray_box(&eye, &dir, b)
                        && t < best
                    {
                        best = t;
                        lab = Some(i);
                    }
                }
                let k = (v * w + u) as usize;
                if best.is_finite() && best < 30.0 {
                    depth[k] = best as f32;
                }
                labels[k] = lab;
                let c = match lab {
                    Some(i) => [(i + 1) as u8, 200, 100],
                    None => [0, 80, 80],
                };
                rgb[k * 3..k * 3 + 3].copy_from_slice(&c);
            }
        }
        Frame {
            image: RgbImage::new(w, h, rgb).unwrap(),
            depth: FloatImage::new(w, h, depth).unwrap(),
            intrinsics: *intr,
            world_from_camera: *world_from_camera,
            labels,
        }
    }
}

pub fn intrinsics(w: u32, h: u32) -> Intrinsics {
    Intrinsics {
        fx: 0.9 * f64::from(w),
        fy: 0.9 * f64::from(w),
        cx: f64::from(w) / 2.0,
        cy: f64::from(h) / 2.0,
        width: w,
        height: h,
        pixel_centre: PixelCentre::Half,
    }
}

/// Hashing bag-of-words embedding (test-only stand-in for CLIP): each word picks a pseudo-random
/// unit direction; a phrase embeds as the normalized sum of its words.
pub fn word_vec(word: &str, dim: usize) -> Vec<f32> {
    let mut h: u64 = 1469598103934665603;
    for b in word.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(1099511628211);
    }
    (0..dim)
        .map(|_| {
            h ^= h << 13;
            h ^= h >> 7;
            h ^= h << 17;
            ((h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
        })
        .collect()
}

pub fn normalize(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter_mut().for_each(|x| *x /= n.max(1e-30));
    v
}

pub struct MockText {
    pub dim: usize,
}
impl TextEncoder for MockText {
    fn dim(&self) -> usize {
        self.dim
    }
    fn encode_text(&self, text: &str) -> Result<Vec<f32>, ModelError> {
        let mut acc = vec![0.0f32; self.dim];
        for w in text.split_whitespace() {
            for (a, b) in acc.iter_mut().zip(normalize(word_vec(w, self.dim))) {
                *a += b;
            }
        }
        Ok(normalize(acc))
    }
}

/// Image encoder that knows the world: sums class embeddings weighted by sqrt(pixel fraction).
pub struct MockImage<'a> {
    pub dim: usize,
    pub world: &'a TestWorld,
}
impl ImageEncoder for MockImage<'_> {
    fn dim(&self) -> usize {
        self.dim
    }
    fn encode_image(&self, image: &RgbImage) -> Result<Vec<f32>, ModelError> {
        let n = (image.width * image.height) as f64;
        let mut counts = vec![0usize; self.world.boxes.len()];
        for p in image.data.chunks_exact(3) {
            if p[1] == 200 && p[0] > 0 {
                counts[p[0] as usize - 1] += 1;
            }
        }
        let mut acc = normalize(word_vec("room", self.dim))
            .iter()
            .map(|x| x * 0.3)
            .collect::<Vec<f32>>();
        for (i, c) in counts.iter().enumerate() {
            if *c == 0 {
                continue;
            }
            let wgt = ((*c as f64) / n).sqrt() as f32;
            for (a, b) in acc
                .iter_mut()
                .zip(normalize(word_vec(self.world.boxes[i].class, self.dim)))
            {
                *a += wgt * b;
            }
        }
        Ok(normalize(acc))
    }
}

/// Segmenter oracle: every instance of the prompted class with at least `min_pixels` pixels.
pub struct MockSegmenter<'a> {
    pub world: &'a TestWorld,
    pub min_pixels: usize,
    pub calls: std::cell::Cell<usize>,
}
impl Segmenter for MockSegmenter<'_> {
    fn segment(&self, prompt: &str, image: &RgbImage) -> Result<Vec<ScoredMask>, ModelError> {
        self.calls.set(self.calls.get() + 1);
        let mut out = Vec::new();
        for (i, b) in self.world.boxes.iter().enumerate() {
            if b.class != prompt {
                continue;
            }
            let data: Vec<bool> = image
                .data
                .chunks_exact(3)
                .map(|p| p[1] == 200 && p[0] as usize == i + 1)
                .collect();
            if data.iter().filter(|&&x| x).count() >= self.min_pixels {
                out.push(ScoredMask {
                    mask: Mask::new(image.width, image.height, data)?,
                    score: 0.9,
                });
            }
        }
        Ok(out)
    }
}
