//! A rerun `.rrd` recording of the scene graph (feature `rerun`, rerun 0.36.3).
//!
//! Everything is logged as static data (the map at the end of mapping), under these entity paths:
//!
//! | entity | archetype | content |
//! |---|---|---|
//! | `world` | `ViewCoordinates` | right-handed, z up |
//! | `world/trajectory` | `LineStrips3D` | keyframe camera centres, in order |
//! | `world/trajectory/keyframes` | `Points3D` | the same centres, labelled with keyframe ids |
//! | `world/map` | `Points3D` | sparse coloured map |
//! | `world/places` | `Points3D` | place centres, coloured by region |
//! | `world/places/edges` | `LineStrips3D` | one two-point strip per place edge |
//! | `world/regions` | `Points3D` | region centroids, labelled with region ids |
//! | `world/regions/places` | `LineStrips3D` | region centroid -> member place ("region-place" edges) |
//! | `world/objects` | `Boxes3D` | oriented boxes (full sizes, quaternions), labelled with object ids |
//! | `world/objects/points` | `Points3D` | objects' points, coloured per object |
//! | `world/objects/places` | `LineStrips3D` | object centre -> its place ("object-place" edges) |
//! | `world/paths` | `LineStrips3D` | planned paths, labelled with their names |
//!
//! Entities with nothing to show (e.g. no paths) are not logged.

use std::path::Path;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use super::{ExportError, Result, SceneGraph, io_err, palette};

/// The application id of the recordings.
pub const APPLICATION_ID: &str = "foundit";

fn f32x3(p: &[f64; 3]) -> [f32; 3] {
    [p[0] as f32, p[1] as f32, p[2] as f32]
}

fn rgb(c: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(c[0], c[1], c[2])
}

/// Entity paths that [`write_rrd`] logs for this graph (see the module doc), in logging order.
pub fn entity_paths(graph: &SceneGraph) -> Vec<&'static str> {
    let mut v = vec!["world"];
    if !graph.trajectory.is_empty() {
        v.push("world/trajectory");
        v.push("world/trajectory/keyframes");
    }
    if !graph.points.is_empty() {
        v.push("world/map");
    }
    if !graph.places.is_empty() {
        v.push("world/places");
    }
    if !graph.place_edges.is_empty() {
        v.push("world/places/edges");
    }
    if !graph.regions.is_empty() {
        v.push("world/regions");
    }
    if !graph.region_place_edges.is_empty() {
        v.push("world/regions/places");
    }
    if !graph.objects.is_empty() {
        v.push("world/objects");
    }
    if graph.objects.iter().any(|o| !o.points.is_empty()) {
        v.push("world/objects/points");
    }
    if !graph.object_place_edges.is_empty() {
        v.push("world/objects/places");
    }
    if !graph.paths.is_empty() {
        v.push("world/paths");
    }
    v
}

fn log_all(rec: &rerun::RecordingStream, graph: &SceneGraph) -> rerun::RecordingStreamResult<()> {
    rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
    if !graph.trajectory.is_empty() {
        let pts: Vec<[f32; 3]> = graph
            .trajectory
            .iter()
            .map(|t| f32x3(&t.position))
            .collect();
        rec.log_static(
            "world/trajectory",
            &rerun::LineStrips3D::new([pts.clone()])
                .with_colors([rgb(super::png::TRAJECTORY_COLOUR)]),
        )?;
        rec.log_static(
            "world/trajectory/keyframes",
            &rerun::Points3D::new(pts)
                .with_radii([0.03f32])
                .with_colors([rgb(super::png::TRAJECTORY_COLOUR)])
                .with_labels(
                    graph
                        .trajectory
                        .iter()
                        .map(|t| format!("kf {}", t.keyframe)),
                ),
        )?;
    }
    if !graph.points.is_empty() {
        rec.log_static(
            "world/map",
            &rerun::Points3D::new(graph.points.iter().map(|p| f32x3(&p.position)))
                .with_colors(graph.points.iter().map(|p| rgb(p.color)))
                .with_radii([0.01f32]),
        )?;
    }
    let place_regions = graph.place_regions();
    if !graph.places.is_empty() {
        rec.log_static(
            "world/places",
            &rerun::Points3D::new(graph.places.iter().map(|p| f32x3(&p.centre)))
                .with_colors(place_regions.iter().map(|r| {
                    rgb(r
                        .map(palette)
                        .unwrap_or(super::png::UNASSIGNED_PLACE_COLOUR))
                }))
                .with_radii([(graph.tile_size * 0.15) as f32]),
        )?;
    }
    let centre = |i: u32| f32x3(&graph.places[i as usize].centre);
    if !graph.place_edges.is_empty() {
        rec.log_static(
            "world/places/edges",
            &rerun::LineStrips3D::new(
                graph
                    .place_edges
                    .iter()
                    .map(|e| vec![centre(e.a), centre(e.b)]),
            )
            .with_colors([rgb(super::png::PLACE_EDGE_COLOUR)]),
        )?;
    }
    if !graph.regions.is_empty() {
        rec.log_static(
            "world/regions",
            &rerun::Points3D::new(graph.regions.iter().map(|r| f32x3(&r.centroid)))
                .with_colors((0..graph.regions.len()).map(|i| rgb(palette(i))))
                .with_radii([0.1f32])
                .with_labels(graph.regions.iter().map(|r| r.id.clone())),
        )?;
    }
    if !graph.region_place_edges.is_empty() {
        let index: std::collections::HashMap<&str, usize> = graph
            .regions
            .iter()
            .enumerate()
            .map(|(i, r)| (r.id.as_str(), i))
            .collect();
        let strips: Vec<Vec<[f32; 3]>> = graph
            .region_place_edges
            .iter()
            .filter_map(|e| {
                let r = &graph.regions[*index.get(e.region.as_str())?];
                Some(vec![f32x3(&r.centroid), centre(e.place)])
            })
            .collect();
        let colors: Vec<rerun::Color> = graph
            .region_place_edges
            .iter()
            .filter_map(|e| index.get(e.region.as_str()).map(|&i| rgb(palette(i))))
            .collect();
        rec.log_static(
            "world/regions/places",
            &rerun::LineStrips3D::new(strips).with_colors(colors),
        )?;
    }
    if !graph.objects.is_empty() {
        let quats: Vec<rerun::Quaternion> = graph
            .objects
            .iter()
            .map(|o| {
                let r = Matrix3::from_fn(|a, b| o.rotation[a][b]);
                let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
                rerun::Quaternion::from([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
            })
            .collect();
        rec.log_static(
            "world/objects",
            &rerun::Boxes3D::from_centers_and_sizes(
                graph.objects.iter().map(|o| f32x3(&o.center)),
                graph.objects.iter().map(|o| f32x3(&o.extents)),
            )
            .with_quaternions(quats)
            .with_colors((0..graph.objects.len()).map(|i| rgb(palette(i))))
            .with_labels(graph.objects.iter().map(|o| o.id.clone())),
        )?;
    }
    if graph.objects.iter().any(|o| !o.points.is_empty()) {
        let (mut pts, mut colors) = (Vec::new(), Vec::new());
        for (i, o) in graph.objects.iter().enumerate() {
            for p in &o.points {
                pts.push(f32x3(p));
                colors.push(rgb(palette(i)));
            }
        }
        rec.log_static(
            "world/objects/points",
            &rerun::Points3D::new(pts)
                .with_colors(colors)
                .with_radii([0.01f32]),
        )?;
    }
    if !graph.object_place_edges.is_empty() {
        let index: std::collections::HashMap<&str, usize> = graph
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| (o.id.as_str(), i))
            .collect();
        let strips: Vec<Vec<[f32; 3]>> = graph
            .object_place_edges
            .iter()
            .filter_map(|e| {
                let o = &graph.objects[*index.get(e.object.as_str())?];
                Some(vec![f32x3(&o.center), centre(e.place)])
            })
            .collect();
        rec.log_static(
            "world/objects/places",
            &rerun::LineStrips3D::new(strips).with_colors([rgb(super::png::OBJECT_COLOUR)]),
        )?;
    }
    if !graph.paths.is_empty() {
        rec.log_static(
            "world/paths",
            &rerun::LineStrips3D::new(
                graph
                    .paths
                    .iter()
                    .map(|p| p.points.iter().map(f32x3).collect::<Vec<_>>()),
            )
            .with_colors([rgb(super::png::PATH_COLOUR)])
            .with_radii([0.04f32])
            .with_labels(graph.paths.iter().map(|p| p.name.clone())),
        )?;
    }
    Ok(())
}

/// Writes the scene graph as a rerun recording (atomically: a temporary `.rrd` in the same folder,
/// renamed once rerun has flushed and closed it). Open it with `rerun FILE.rrd` (viewer 0.36).
///
/// # Errors
/// [`ExportError::Invalid`] for an inconsistent graph, [`ExportError::Rerun`] when the SDK fails,
/// I/O errors.
pub fn write_rrd(graph: &SceneGraph, path: &Path) -> Result<()> {
    graph.validate()?;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "map.rrd".to_string());
    let tmp = dir.join(format!(".{name}.tmp.{}", std::process::id()));
    let rr_err = |e: &dyn std::fmt::Display| ExportError::Rerun {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let result = (|| {
        // An explicit export is always written: `enabled(true)` overrides the `RERUN=off`
        // environment variable, with which the SDK would hand back a disabled stream that
        // silently writes nothing.
        let rec = rerun::RecordingStreamBuilder::new(APPLICATION_ID)
            .enabled(true)
            .save(&tmp)
            .map_err(|e| rr_err(&e))?;
        log_all(&rec, graph).map_err(|e| rr_err(&e))?;
        rec.flush_blocking().map_err(|e| rr_err(&e))?;
        // Swapping the sink out drops the file sink, which joins its writer thread (footer written).
        rec.disconnect();
        drop(rec);
        let f = std::fs::File::open(&tmp).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
        std::fs::rename(&tmp, path).map_err(io_err(path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
