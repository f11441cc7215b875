//! PLY point clouds (binary little-endian, `x y z` as `float`, `red green blue` as `uchar`), the
//! layout open3d, MeshLab and CloudCompare read.

use std::path::Path;

use super::{MapPoint, Result, SceneGraph, palette, write_bytes};

/// What goes into [`write_ply_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyContent {
    /// The sparse map and every object's points (object `i` in [`super::palette`] colour `i`).
    #[default]
    All,
    /// The sparse map only.
    Map,
    /// The objects' points only.
    Objects,
}

/// The points of `content`, coloured.
pub fn ply_points(graph: &SceneGraph, content: PlyContent) -> Vec<MapPoint> {
    let mut out = Vec::new();
    if matches!(content, PlyContent::All | PlyContent::Map) {
        out.extend_from_slice(&graph.points);
    }
    if matches!(content, PlyContent::All | PlyContent::Objects) {
        for (i, o) in graph.objects.iter().enumerate() {
            out.extend(o.points.iter().map(|p| MapPoint {
                position: *p,
                color: palette(i),
            }));
        }
    }
    out
}

/// Encodes points as a binary little-endian PLY.
pub fn encode_ply(points: &[MapPoint]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment foundit export ({} schema v{})\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        super::SCHEMA,
        super::SCHEMA_VERSION,
        points.len()
    );
    let mut out = Vec::with_capacity(header.len() + points.len() * 15);
    out.extend_from_slice(header.as_bytes());
    for p in points {
        for c in p.position {
            out.extend_from_slice(&(c as f32).to_le_bytes());
        }
        out.extend_from_slice(&p.color);
    }
    out
}

/// Writes the sparse map and the objects' points as one PLY (atomically); returns the point count.
///
/// # Errors
/// I/O errors.
pub fn write_ply(graph: &SceneGraph, path: &Path) -> Result<usize> {
    write_ply_with(graph, path, PlyContent::All)
}

/// Writes the chosen points as a PLY (atomically); returns the point count.
///
/// # Errors
/// I/O errors.
pub fn write_ply_with(graph: &SceneGraph, path: &Path, content: PlyContent) -> Result<usize> {
    let pts = ply_points(graph, content);
    write_bytes(path, &encode_ply(&pts))?;
    Ok(pts.len())
}
