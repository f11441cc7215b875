//! A PNG top-down map at a fixed scale: places coloured by region, place edges, object box
//! outlines, the keyframe trajectory and the planned paths.
//!
//! Projection: orthographic along `up`. With the horizontal basis `e1` (world x made orthogonal to
//! `up`, or world y if x is parallel to it) and `e2 = up x e1` (for `up = +z`: `e1 = x`, `e2 = y`),
//! a point `p` goes to the pixel
//! `col = (p . e1 - u_min) / mpp`, `row = (v_max - p . e2) / mpp`,
//! so `e1` points right and `e2` up in the image. The bounds `[u_min, u_max] x [v_min, v_max]` cover
//! the places (with their tiles), object boxes, trajectory and paths (the sparse map only when
//! there is nothing else), plus a margin. The scale and origin are stored in `tEXt` chunks
//! (`foundit:metres_per_pixel`, `foundit:origin_e1_e2`, `foundit:e1`, `foundit:e2`).
//!
//! Drawing order: background, sparse map points (grey), place tiles (region colour, or grey when
//! in no region) shrunk to 80 % so the grid shows, place edges, trajectory, object boxes (the 12
//! edges of each box projected: its footprint outline for a gravity-aligned box), paths last.

use std::path::Path;

use nalgebra::Vector3;

use super::{ExportError, Result, SceneGraph, palette, write_bytes};

/// Background colour.
pub const BACKGROUND: [u8; 3] = [255, 255, 255];
/// Colour of the sparse map points.
pub const MAP_POINT_COLOUR: [u8; 3] = [215, 215, 215];
/// Colour of places that belong to no region.
pub const UNASSIGNED_PLACE_COLOUR: [u8; 3] = [165, 165, 165];
/// Colour of place edges.
pub const PLACE_EDGE_COLOUR: [u8; 3] = [95, 95, 95];
/// Colour of object box outlines.
pub const OBJECT_COLOUR: [u8; 3] = [0, 0, 0];
/// Colour of the keyframe trajectory.
pub const TRAJECTORY_COLOUR: [u8; 3] = [0, 0, 139];
/// Colour of planned paths (not in [`super::PALETTE`]).
pub const PATH_COLOUR: [u8; 3] = [220, 20, 60];

/// Settings of the top-down map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopDownStyle {
    /// Scale (metres per pixel). Default 0.05: a 0.5 m tile is 10 px, a 20 m apartment 400 px.
    pub metres_per_pixel: f64,
    /// Margin around the content (m). Default 0.5.
    pub margin_m: f64,
    /// Largest side (px); a larger map is an error. Default 8192.
    pub max_side: u32,
    /// Draw the sparse map points. Default true.
    pub draw_points: bool,
    /// Draw the keyframe trajectory. Default true.
    pub draw_trajectory: bool,
    /// Half-width of path lines (px). Default 2 (5 px wide).
    pub path_half_width: i64,
}

impl Default for TopDownStyle {
    fn default() -> Self {
        Self {
            metres_per_pixel: 0.05,
            margin_m: 0.5,
            max_side: 8192,
            draw_points: true,
            draw_trajectory: true,
            path_half_width: 2,
        }
    }
}

/// An RGB raster (row-major, 3 bytes a pixel).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Raster {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Pixels.
    pub data: Vec<u8>,
}

impl Raster {
    fn new(width: u32, height: u32, fill: [u8; 3]) -> Self {
        let mut data = Vec::with_capacity(width as usize * height as usize * 3);
        for _ in 0..width as usize * height as usize {
            data.extend_from_slice(&fill);
        }
        Self {
            width,
            height,
            data,
        }
    }

    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return;
        }
        let i = 3 * (y as usize * self.width as usize + x as usize);
        self.data[i..i + 3].copy_from_slice(&c);
    }

    fn disc(&mut self, x: i64, y: i64, r: i64, c: [u8; 3]) {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r + r {
                    self.set(x + dx, y + dy, c);
                }
            }
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.set(x, y, c);
            }
        }
    }

    /// Bresenham line, stamped with a disc of radius `r`.
    fn line(&mut self, a: (i64, i64), b: (i64, i64), r: i64, c: [u8; 3]) {
        let (mut x, mut y) = a;
        let dx = (b.0 - x).abs();
        let dy = -(b.1 - y).abs();
        let sx = if x < b.0 { 1 } else { -1 };
        let sy = if y < b.1 { 1 } else { -1 };
        let mut err = dx + dy;
        // Guard against absurd lengths (clipped elsewhere; this bounds the loop).
        let limit = (dx - dy) as u64 + 1;
        for _ in 0..=limit {
            if r == 0 {
                self.set(x, y, c);
            } else {
                self.disc(x, y, r, c);
            }
            if x == b.0 && y == b.1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }
}

/// The projection of the map (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopDownFrame {
    /// Horizontal axis drawn to the right.
    pub e1: Vector3<f64>,
    /// Horizontal axis drawn up.
    pub e2: Vector3<f64>,
    /// `p . e1` at the left edge.
    pub u_min: f64,
    /// `p . e2` at the top edge.
    pub v_max: f64,
    /// Metres per pixel.
    pub mpp: f64,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
}

impl TopDownFrame {
    /// Pixel (column, row) of a world point (may be outside the image).
    pub fn pixel(&self, p: &[f64; 3]) -> (i64, i64) {
        let p = Vector3::from(*p);
        let col = ((p.dot(&self.e1) - self.u_min) / self.mpp).floor();
        let row = ((self.v_max - p.dot(&self.e2)) / self.mpp).floor();
        // Far-off points are clamped to a band around the image so lines stay bounded.
        let lim = 4.0 * f64::from(self.width.max(self.height)) + 16.0;
        (col.clamp(-lim, lim) as i64, row.clamp(-lim, lim) as i64)
    }
}

/// Horizontal basis for `up`.
fn basis(up: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let up = up.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    let x = Vector3::x();
    let e1 = (x - x.dot(&up) * up)
        .try_normalize(1e-6)
        .unwrap_or_else(|| {
            let y = Vector3::y();
            (y - y.dot(&up) * up).normalize()
        });
    (e1, up.cross(&e1))
}

/// The projection frame of `graph` at `style`'s scale.
///
/// # Errors
/// [`ExportError::Empty`] with nothing to draw, [`ExportError::ImageTooLarge`], and
/// [`ExportError::Invalid`] for a non-positive scale.
pub fn frame(graph: &SceneGraph, style: &TopDownStyle) -> Result<TopDownFrame> {
    if !(style.metres_per_pixel.is_finite() && style.metres_per_pixel > 0.0) {
        return Err(ExportError::Invalid(format!(
            "metres_per_pixel must be positive, got {}",
            style.metres_per_pixel
        )));
    }
    let (e1, e2) = basis(&Vector3::from(graph.up));
    let mut bounds: Option<(f64, f64, f64, f64)> = None;
    let mut grow = |p: &[f64; 3], pad: f64| {
        let p = Vector3::from(*p);
        let (u, v) = (p.dot(&e1), p.dot(&e2));
        let b = bounds.get_or_insert((u, u, v, v));
        b.0 = b.0.min(u - pad);
        b.1 = b.1.max(u + pad);
        b.2 = b.2.min(v - pad);
        b.3 = b.3.max(v + pad);
    };
    for p in &graph.places {
        grow(&p.centre, graph.tile_size / 2.0);
    }
    for o in &graph.objects {
        for c in SceneGraph::object_corners(o) {
            grow(&c, 0.0);
        }
    }
    for t in &graph.trajectory {
        grow(&t.position, 0.0);
    }
    for p in &graph.paths {
        for q in &p.points {
            grow(q, 0.0);
        }
    }
    let has_structure = !(graph.places.is_empty()
        && graph.objects.is_empty()
        && graph.trajectory.is_empty()
        && graph.paths.iter().all(|p| p.points.is_empty()));
    if !has_structure {
        for p in &graph.points {
            grow(&p.position, 0.0);
        }
    }
    let (u0, u1, v0, v1) =
        bounds.ok_or_else(|| ExportError::Empty("the scene graph has nothing to draw".into()))?;
    let m = style.margin_m.max(0.0);
    let (u_min, u_max, v_min, v_max) = (u0 - m, u1 + m, v0 - m, v1 + m);
    let mpp = style.metres_per_pixel;
    let width = ((u_max - u_min) / mpp).ceil().max(1.0);
    let height = ((v_max - v_min) / mpp).ceil().max(1.0);
    let max = f64::from(style.max_side);
    if width > max || height > max {
        return Err(ExportError::ImageTooLarge {
            width: width.min(u64::MAX as f64) as u64,
            height: height.min(u64::MAX as f64) as u64,
            max: style.max_side,
        });
    }
    Ok(TopDownFrame {
        e1,
        e2,
        u_min,
        v_max,
        mpp,
        width: width as u32,
        height: height as u32,
    })
}

/// Renders the top-down map.
///
/// # Errors
/// As [`frame`].
pub fn render(graph: &SceneGraph, style: &TopDownStyle) -> Result<(Raster, TopDownFrame)> {
    graph.validate()?;
    let f = frame(graph, style)?;
    let mut img = Raster::new(f.width, f.height, BACKGROUND);
    if style.draw_points {
        for p in &graph.points {
            let (x, y) = f.pixel(&p.position);
            img.set(x, y, MAP_POINT_COLOUR);
        }
    }
    let regions = graph.place_regions();
    let half = ((0.4 * graph.tile_size / f.mpp).round() as i64).max(0);
    for (p, r) in graph.places.iter().zip(&regions) {
        let c = r.map(palette).unwrap_or(UNASSIGNED_PLACE_COLOUR);
        let (x, y) = f.pixel(&p.centre);
        img.rect(x - half, y - half, x + half, y + half, c);
    }
    for e in &graph.place_edges {
        let (a, b) = (&graph.places[e.a as usize], &graph.places[e.b as usize]);
        img.line(f.pixel(&a.centre), f.pixel(&b.centre), 0, PLACE_EDGE_COLOUR);
    }
    if style.draw_trajectory {
        for w in graph.trajectory.windows(2) {
            img.line(
                f.pixel(&w[0].position),
                f.pixel(&w[1].position),
                0,
                TRAJECTORY_COLOUR,
            );
        }
    }
    for o in &graph.objects {
        let c = SceneGraph::object_corners(o);
        for (a, b) in BOX_EDGES {
            img.line(f.pixel(&c[a]), f.pixel(&c[b]), 1, OBJECT_COLOUR);
        }
    }
    for p in &graph.paths {
        for w in p.points.windows(2) {
            img.line(
                f.pixel(&w[0]),
                f.pixel(&w[1]),
                style.path_half_width.max(0),
                PATH_COLOUR,
            );
        }
        if let [only] = p.points.as_slice() {
            let (x, y) = f.pixel(only);
            img.disc(x, y, style.path_half_width.max(1), PATH_COLOUR);
        }
    }
    Ok((img, f))
}

/// The 12 edges of a box, as pairs of [`SceneGraph::object_corners`] indices (corners differ in
/// one bit).
const BOX_EDGES: [(usize, usize); 12] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// Encodes a raster as an 8-bit RGB PNG with the frame in `tEXt` chunks.
///
/// # Errors
/// [`ExportError::Png`].
pub fn encode_png(img: &Raster, f: &TopDownFrame, path: &Path) -> Result<Vec<u8>> {
    let perr = |source| ExportError::Png {
        path: path.to_path_buf(),
        source,
    };
    let mut buf = Vec::new();
    {
        let mut enc = ::png::Encoder::new(&mut buf, img.width, img.height);
        enc.set_color(::png::ColorType::Rgb);
        enc.set_depth(::png::BitDepth::Eight);
        let v = |v: &Vector3<f64>| format!("{} {} {}", v.x, v.y, v.z);
        for (k, t) in [
            ("foundit:metres_per_pixel", f.mpp.to_string()),
            ("foundit:origin_e1_e2", format!("{} {}", f.u_min, f.v_max)),
            ("foundit:e1", v(&f.e1)),
            ("foundit:e2", v(&f.e2)),
        ] {
            enc.add_text_chunk(k.to_string(), t).map_err(perr)?;
        }
        let mut w = enc.write_header().map_err(perr)?;
        w.write_image_data(&img.data).map_err(perr)?;
        w.finish().map_err(perr)?;
    }
    Ok(buf)
}

/// Writes the top-down map as a PNG (atomically); returns its size (width, height) in pixels.
///
/// # Errors
/// As [`render`] and [`encode_png`], and I/O errors.
pub fn write_png(graph: &SceneGraph, path: &Path, style: &TopDownStyle) -> Result<(u32, u32)> {
    let (img, f) = render(graph, style)?;
    let bytes = encode_png(&img, &f, path)?;
    write_bytes(path, &bytes)?;
    Ok((img.width, img.height))
}
