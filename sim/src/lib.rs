//! # sim: procedural worlds with full ground truth
//!
//! No real dataset or model weights can be had where this toolkit is developed, so every test, bench
//! and the demo run in worlds made here: a seeded apartment (kitchen, living room, two bedrooms,
//! bathroom, hallway, joined by doorways, plus an outdoor patio or parking lot through a door),
//! rendered by a CPU ray caster, with ground truth for every layer of the scene graph, and **oracles**
//! that stand in for the foundation models (GFM, image/text encoder, segmenter).
//!
//! ## Conventions
//! - World frame z-up, metres; indoor floors at [`world::FLOOR_Z`] = 0, terrain outside the rooms at
//!   [`world::TERRAIN_Z`] = -0.03 m.
//! - Poses are `nalgebra::Isometry3<f64>` named `a_from_b`; cameras are `world_from_camera` with OpenCV
//!   axes (x right, y down, z forward), see [`camera_pose`].
//! - [`Intrinsics`] use the **integer pixel-centre** convention: pixel `(u, v)` is centred at `(u, v)`,
//!   its ray is `((u - cx)/fx, (v - cy)/fy, 1)`. Default 518 x 294 with a 75 degree horizontal FOV;
//!   [`Intrinsics::from_hfov`] accepts 60 to 90 degrees and returns [`SimError::FovOutOfRange`]
//!   otherwise.
//! - Ids are 1-based newtypes ([`RoomId`], [`InstanceId`], [`ClassId`]); `0` in a per-pixel buffer
//!   means "none".
//! - Depth is z-depth along the optical axis in metres, `f32::INFINITY` where a ray hits nothing.
//!
//! ## World ([`World::generate`])
//! [`WorldParams`] (seed, room count, size scale, clutter, outdoor kind, wall height, door width);
//! bad values give a typed [`SimError`]. The same parameters give the same world bit for bit. A world
//! has [`Room`]s (kind, name such as `"kitchen"`, floor footprint), [`Doorway`]s, wall skins, floors
//! and ceilings, furniture with overhangs (tables, desks, beds, counters: the floor under them is free
//! but not traversable), and labelled [`Object`]s (class label, instance id, primitives, oriented box
//! with full extents and a unit-quaternion rotation, `part_of`). The default world has more than 100
//! instances, 5 keyboards, several chairs, and two granularity pairs: a `stove` with 4 `knob` parts
//! and a `heart` made of 45 `washer` parts.
//!
//! ## Ground-truth queries
//! - [`World::is_traversable`]`(x, y)`: floor inside a room or the outdoor area, outside every obstacle
//!   footprint (point robot);
//! - [`World::room_at`], [`World::floor_height`], [`World::traversable_area`] (m^2),
//!   [`World::floor_grid`] (sampled grid with per-cell traversability and room);
//! - [`World::shortest_floor_path`]`(a, b, resolution)`: any-angle (Theta*) shortest path length for
//!   a point robot on the ground-truth occupancy grid.
//!
//! ## Camera path and rendering
//! [`World::trajectory`] drives a robot camera (0.9 m high, 0.6 m/s, 40 deg/s, 10 Hz by default)
//! through every room and outside and back to the start, turning a full circle at each viewpoint.
//! [`render()`] casts one ray per pixel through a SAH BVH (rayon over pixels) and returns a [`Frame`]:
//! RGB (procedural textures), depth, instance id, class id, ground mask, traversable-ground mask and
//! the room id under each ground pixel.
//!
//! ## Ground truth export ([`export`])
//! Clio `tasks_<scene>.yaml` ([`export::clio_tasks`], [`export::write_clio_tasks`],
//! [`export::read_clio_tasks`]: one task per class label, boxes with `center`, full `extents` and
//! `rotation {w, x, y, z}`), HOV-SG-style room point sets ([`export::room_points`], 0.05 m grid),
//! traversable-area PNG with a georeference sidecar, TUM trajectories (`t tx ty tz qx qy qz qw`),
//! PNG frames (RGB, 16-bit depth in mm, label colours) and a top-down map; all written atomically
//! (temporary file + rename).
//!
//! ## Oracles ([`oracle`]): stand-ins for the foundation models
//! - [`LabelEmbedder`] (text -> unit vector); [`HashingEmbedder`] is deterministic feature hashing
//!   of words and character trigrams, for tests. A real sentence encoder plugs in behind the trait.
//! - [`EncoderOracle`] (CLIP stand-in): image embedding `normalize(sum_c a_c e(c) + w a_s e(room) +
//!   noise)` over the pixel areas `a_c` of the visible classes (parts count for their wholes too) and
//!   the structure pixels `a_s`, labelled with the rooms whose floor is in view by their share of it
//!   ([`RoomLabel::Visible`], default; [`RoomLabel::Camera`]: the camera's room); text embedding
//!   `e(text)`.
//! - [`SegmenterOracle`] (SAM3 stand-in): prompt -> masks with scores of visible instances whose
//!   class embedding has cosine >= threshold with the prompt; empty when nothing matches.
//! - [`GfmOracle`] (VGGT stand-in): per submap, noisy scaled depth with confidence that is low at
//!   depth edges, camera poses in the submap frame with random-walk drift, a per-submap SL(4)
//!   distortion `H = expm(A)`, `tr A = 0`, of the point maps, and the ground-truth
//!   `world_from_submap` (det 1) that undoes it; see [`GfmSubmap`].
//!
//! ## Example
//! ```
//! use sim::{Intrinsics, TrajectoryParams, World, WorldParams, render};
//!
//! let world = World::generate(&WorldParams::default())?;
//! assert!(world.objects().len() >= 40);
//! let kitchen = world.rooms().iter().find(|r| r.name == "kitchen").unwrap();
//! let c = kitchen.footprint.center();
//! assert_eq!(world.room_at(c.x, c.y), Some(kitchen.id));
//!
//! let poses = world.trajectory(&TrajectoryParams::default())?;
//! let k = Intrinsics::default().scaled(0.25);
//! let frame = render(&world, &k, &poses[0].world_from_camera);
//! assert_eq!(frame.depth.len(), (k.width * k.height) as usize);
//!
//! // Ground truth for the places layer: traversability and shortest paths on the floor.
//! let hall = world.rooms().iter().find(|r| r.name == "hallway").unwrap();
//! let (y, x0, x1) = (hall.footprint.center().y, hall.footprint.x0 + 1.5, hall.footprint.x1 - 1.5);
//! let len = world
//!     .shortest_floor_path(nalgebra::Point2::new(x0, y), nalgebra::Point2::new(x1, y), 0.05)
//!     .unwrap();
//! assert!((len - (x1 - x0)).abs() < 0.05);
//!
//! // Oracles: "not present" for an absent class, masks for a present one.
//! let seg = sim::SegmenterOracle::new(sim::HashingEmbedder::default(), Default::default());
//! assert!(seg.segment(&world, &frame, "giraffe").is_empty());
//! # Ok::<(), sim::SimError>(())
//! ```

#![allow(clippy::needless_range_loop)]

pub mod camera;
mod error;
pub mod export;
pub mod floor;
mod generate;
pub mod geometry;
pub mod ids;
pub mod oracle;
pub mod render;
pub mod trajectory;
pub mod world;

pub use camera::{Intrinsics, camera_pose, yaw_pitch};
pub use error::SimError;
pub use floor::FloorGrid;
pub use geometry::{Footprint, Material, OrientedBox, Primitive, Rect, Shape, Surface, Texture};
pub use ids::{ClassId, InstanceId, RoomId};
pub use oracle::{
    EncoderOracle, EncoderOracleParams, GfmOracle, GfmParams, GfmSubmap, HashingEmbedder,
    LabelEmbedder, RoomLabel, Segment, SegmenterOracle, SegmenterParams,
};
pub use render::{Frame, RayHit, cast_ray, instance_at_pixel, render};
pub use trajectory::{TrajectoryParams, TrajectoryPose};
pub use world::{Doorway, Object, Outdoor, Room, RoomKind, World, WorldParams};
