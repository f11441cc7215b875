//! Primitive geometry, oriented boxes, materials and 2-D footprints.

use nalgebra::{Isometry3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::ids::{InstanceId, RoomId};

/// Rays closer than this (metres) are ignored, so a surface does not shadow itself.
pub const RAY_T_MIN: f64 = 1e-4;

/// The shape of a primitive in its local frame (centred at the local origin).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// Box with half extents along local x, y, z.
    Cuboid {
        /// Half lengths (metres).
        half_extents: Vector3<f64>,
    },
    /// Solid cylinder around the local z axis.
    Cylinder {
        /// Radius (metres).
        radius: f64,
        /// Half of the length along local z (metres).
        half_height: f64,
    },
    /// Solid sphere.
    Sphere {
        /// Radius (metres).
        radius: f64,
    },
}

impl Shape {
    /// Half extents of the shape's local bounding box.
    pub fn local_half_extents(&self) -> Vector3<f64> {
        match *self {
            Shape::Cuboid { half_extents } => half_extents,
            Shape::Cylinder {
                radius,
                half_height,
            } => Vector3::new(radius, radius, half_height),
            Shape::Sphere { radius } => Vector3::repeat(radius),
        }
    }
}

/// Procedural texture families (see `render` for the formulas).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Texture {
    /// Base colour modulated by two octaves of value noise.
    Noise,
    /// Wooden floor planks (0.15 m wide) with seams and grain.
    Planks,
    /// Square tiles (0.3 m) with grout lines.
    Tiles,
    /// Small square tiles (0.15 m) with grout lines.
    SmallTiles,
    /// Paving stones (0.5 m) with a random tone per stone.
    Paving,
    /// Grass: high-frequency green noise.
    Grass,
    /// Bricks (0.25 x 0.08 m) with mortar.
    Brick,
    /// Asphalt with white parking lines every 2.7 m.
    Asphalt,
    /// 5 cm checkerboard of the base colour and a darker tone.
    Checker,
    /// Vertical stripes of 0.1 m.
    Stripes,
    /// Wood grain (furniture).
    Wood,
    /// Fabric weave (sofas, beds).
    Fabric,
}

/// A surface material: texture family and base colour (sRGB bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Material {
    /// Texture family.
    pub texture: Texture,
    /// Base colour.
    pub color: [u8; 3],
}

impl Material {
    /// Shorthand constructor.
    pub const fn new(texture: Texture, color: [u8; 3]) -> Self {
        Material { texture, color }
    }
}

/// What a primitive belongs to (drives per-pixel labels).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Surface {
    /// Part of a labelled object instance.
    Object(InstanceId),
    /// Floor or ground. `Some(room)` for floors of rooms (indoor or outdoor area), `None` for terrain
    /// outside every room (grass around the building).
    Floor(Option<RoomId>),
    /// A wall skin (or an outdoor hedge).
    Wall,
    /// A ceiling slab.
    Ceiling,
    /// Unlabelled scenery (trees, neighbouring buildings).
    Scenery,
}

/// One piece of solid geometry: a shape placed in the world, with a material and an owner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Primitive {
    /// Shape in the local frame.
    pub shape: Shape,
    /// Pose of the local frame in the world (`world_from_local`).
    pub world_from_local: Isometry3<f64>,
    /// Surface material.
    pub material: Material,
    /// Owner of the surface.
    pub surface: Surface,
}

impl Primitive {
    /// Corners of the local bounding box, in world coordinates.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let h = self.shape.local_half_extents();
        let mut out = [Point3::origin(); 8];
        for (i, c) in out.iter_mut().enumerate() {
            let sx = if i & 1 == 0 { -1.0 } else { 1.0 };
            let sy = if i & 2 == 0 { -1.0 } else { 1.0 };
            let sz = if i & 4 == 0 { -1.0 } else { 1.0 };
            *c = self.world_from_local * Point3::new(sx * h.x, sy * h.y, sz * h.z);
        }
        out
    }

    /// World-axis-aligned bounding box `(min, max)`.
    pub fn aabb(&self) -> (Point3<f64>, Point3<f64>) {
        if let Shape::Sphere { radius } = self.shape {
            let c = self.world_from_local.translation.vector;
            let r = Vector3::repeat(radius);
            return (Point3::from(c - r), Point3::from(c + r));
        }
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for c in self.corners() {
            lo = lo.inf(&c);
            hi = hi.sup(&c);
        }
        (lo, hi)
    }

    /// Whether a world point lies inside the solid (boundary counts as inside).
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let q = self.world_from_local.inverse_transform_point(p);
        match self.shape {
            Shape::Cuboid { half_extents: h } => {
                q.x.abs() <= h.x && q.y.abs() <= h.y && q.z.abs() <= h.z
            }
            Shape::Cylinder {
                radius,
                half_height,
            } => q.z.abs() <= half_height && q.x * q.x + q.y * q.y <= radius * radius,
            Shape::Sphere { radius } => q.coords.norm_squared() <= radius * radius,
        }
    }

    /// Exact ray intersection in `f64` (a reference independent of the renderer's BVH).
    ///
    /// Returns the smallest ray parameter `t > RAY_T_MIN` at which `origin + t * dir` enters the solid
    /// (hits from inside are not reported).
    pub fn intersect_ray(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let o = self.world_from_local.inverse_transform_point(origin);
        let d = self.world_from_local.inverse_transform_vector(dir);
        let t = match self.shape {
            Shape::Cuboid { half_extents: h } => {
                let mut t0 = f64::NEG_INFINITY;
                let mut t1 = f64::INFINITY;
                for a in 0..3 {
                    let inv = 1.0 / d[a];
                    let mut ta = (-h[a] - o[a]) * inv;
                    let mut tb = (h[a] - o[a]) * inv;
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                    }
                    if ta.is_nan() || tb.is_nan() {
                        // Ray parallel to the slab and on its boundary plane: treat as inside the slab.
                        if o[a].abs() > h[a] {
                            return None;
                        }
                        continue;
                    }
                    t0 = t0.max(ta);
                    t1 = t1.min(tb);
                }
                if t0 <= t1 { Some(t0) } else { None }
            }
            Shape::Cylinder {
                radius,
                half_height,
            } => {
                let mut best = f64::INFINITY;
                let a = d.x * d.x + d.y * d.y;
                if a > 0.0 {
                    let b = o.x * d.x + o.y * d.y;
                    let c = o.x * o.x + o.y * o.y - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        let z = o.z + t * d.z;
                        if t > RAY_T_MIN && z.abs() <= half_height {
                            best = best.min(t);
                        }
                    }
                }
                if d.z != 0.0 {
                    for s in [-1.0, 1.0] {
                        let t = (s * half_height - o.z) / d.z;
                        let x = o.x + t * d.x;
                        let y = o.y + t * d.y;
                        // Only the cap facing the ray can be an entry point.
                        if t > RAY_T_MIN && x * x + y * y <= radius * radius && s * d.z < 0.0 {
                            best = best.min(t);
                        }
                    }
                }
                if best.is_finite() { Some(best) } else { None }
            }
            Shape::Sphere { radius } => {
                let b = o.coords.dot(&d);
                let a = d.norm_squared();
                let c = o.coords.norm_squared() - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    None
                } else {
                    Some((-b - disc.sqrt()) / a)
                }
            }
        }?;
        if t > RAY_T_MIN { Some(t) } else { None }
    }
}

/// Oriented box ground truth (Clio convention: `extents` are full side lengths).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientedBox {
    /// Box centre (world, metres).
    pub center: Point3<f64>,
    /// Full side lengths along the box's local x, y, z axes.
    pub extents: Vector3<f64>,
    /// `world_from_box` rotation (unit quaternion).
    pub rotation: UnitQuaternion<f64>,
}

impl OrientedBox {
    /// The tightest box with the given orientation that encloses all `points`.
    ///
    /// Returns a zero-size box at the origin when `points` is empty.
    pub fn enclosing(rotation: UnitQuaternion<f64>, points: &[Point3<f64>]) -> Self {
        if points.is_empty() {
            return OrientedBox {
                center: Point3::origin(),
                extents: Vector3::zeros(),
                rotation,
            };
        }
        let inv = rotation.inverse();
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in points {
            let q = inv * p.coords;
            lo = lo.inf(&q);
            hi = hi.sup(&q);
        }
        OrientedBox {
            center: Point3::from(rotation * ((lo + hi) * 0.5)),
            extents: hi - lo,
            rotation,
        }
    }

    /// The 8 corners in world coordinates.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let h = self.extents * 0.5;
        let mut out = [Point3::origin(); 8];
        for (i, c) in out.iter_mut().enumerate() {
            let sx = if i & 1 == 0 { -1.0 } else { 1.0 };
            let sy = if i & 2 == 0 { -1.0 } else { 1.0 };
            let sz = if i & 4 == 0 { -1.0 } else { 1.0 };
            *c = self.center + self.rotation * Vector3::new(sx * h.x, sy * h.y, sz * h.z);
        }
        out
    }

    /// Whether a world point is inside the box.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let q = self.rotation.inverse() * (p - self.center);
        let h = self.extents * 0.5;
        q.x.abs() <= h.x && q.y.abs() <= h.y && q.z.abs() <= h.z
    }

    /// Volume in m^3.
    pub fn volume(&self) -> f64 {
        self.extents.x * self.extents.y * self.extents.z
    }
}

/// Axis-aligned rectangle on the floor plane (`x0 <= x1`, `y0 <= y1`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    /// Smallest x.
    pub x0: f64,
    /// Smallest y.
    pub y0: f64,
    /// Largest x.
    pub x1: f64,
    /// Largest y.
    pub y1: f64,
}

impl Rect {
    /// Constructor (sorts the bounds).
    pub fn new(x0: f64, y0: f64, x1: f64, y1: f64) -> Self {
        Rect {
            x0: x0.min(x1),
            y0: y0.min(y1),
            x1: x0.max(x1),
            y1: y0.max(y1),
        }
    }
    /// Whether `(x, y)` is inside (boundary included).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
    /// Width along x.
    pub fn width(&self) -> f64 {
        self.x1 - self.x0
    }
    /// Depth along y.
    pub fn depth(&self) -> f64 {
        self.y1 - self.y0
    }
    /// Area in m^2.
    pub fn area(&self) -> f64 {
        self.width() * self.depth()
    }
    /// Centre point.
    pub fn center(&self) -> Point2<f64> {
        Point2::new(0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))
    }
    /// Rectangle grown by `m` on every side (shrunk for negative `m`).
    pub fn grow(&self, m: f64) -> Rect {
        Rect {
            x0: self.x0 - m,
            y0: self.y0 - m,
            x1: self.x1 + m,
            y1: self.y1 + m,
        }
    }
    /// Whether two rectangles overlap with positive area.
    pub fn overlaps(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }
    /// Whether `o` lies completely inside `self`.
    pub fn contains_rect(&self, o: &Rect) -> bool {
        o.x0 >= self.x0 && o.x1 <= self.x1 && o.y0 >= self.y0 && o.y1 <= self.y1
    }
}

/// The floor area an obstacle takes away from the robot (its ground-plane projection).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Footprint {
    /// Oriented rectangle: centre, half extents and yaw (radians, about world z).
    Rect {
        /// Centre.
        center: Point2<f64>,
        /// Half lengths along the rectangle's own axes.
        half: nalgebra::Vector2<f64>,
        /// Rotation about z.
        yaw: f64,
    },
    /// Disc.
    Circle {
        /// Centre.
        center: Point2<f64>,
        /// Radius.
        radius: f64,
    },
}

impl Footprint {
    /// Whether `(x, y)` lies inside (boundary included).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        match *self {
            Footprint::Rect { center, half, yaw } => {
                let (s, c) = yaw.sin_cos();
                let dx = x - center.x;
                let dy = y - center.y;
                let lx = c * dx + s * dy;
                let ly = -s * dx + c * dy;
                lx.abs() <= half.x && ly.abs() <= half.y
            }
            Footprint::Circle { center, radius } => {
                let dx = x - center.x;
                let dy = y - center.y;
                dx * dx + dy * dy <= radius * radius
            }
        }
    }

    /// Axis-aligned bounding rectangle.
    pub fn bounds(&self) -> Rect {
        match *self {
            Footprint::Rect { center, half, yaw } => {
                let (s, c) = yaw.sin_cos();
                let ex = c.abs() * half.x + s.abs() * half.y;
                let ey = s.abs() * half.x + c.abs() * half.y;
                Rect::new(center.x - ex, center.y - ey, center.x + ex, center.y + ey)
            }
            Footprint::Circle { center, radius } => Rect::new(
                center.x - radius,
                center.y - radius,
                center.x + radius,
                center.y + radius,
            ),
        }
    }

    /// Area in m^2.
    pub fn area(&self) -> f64 {
        match *self {
            Footprint::Rect { half, .. } => 4.0 * half.x * half.y,
            Footprint::Circle { radius, .. } => std::f64::consts::PI * radius * radius,
        }
    }
}

/// `world_from_local` for a frame at `(x, y, z)` rotated by `yaw` about world z.
pub fn pose_xyz_yaw(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// `world_from_local` from a translation and a rotation matrix.
pub fn pose_from_rotation(t: Vector3<f64>, r: Rotation3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prim(shape: Shape, pose: Isometry3<f64>) -> Primitive {
        Primitive {
            shape,
            world_from_local: pose,
            material: Material::new(Texture::Noise, [0, 0, 0]),
            surface: Surface::Wall,
        }
    }

    #[test]
    fn analytic_ray_hits() {
        let o = Point3::new(0.0, 0.0, 0.0);
        let x = Vector3::x();
        // Unit cube centred at (5, 0, 0): entry at x = 4.5.
        let c = prim(
            Shape::Cuboid {
                half_extents: Vector3::repeat(0.5),
            },
            Isometry3::translation(5.0, 0.0, 0.0),
        );
        assert!((c.intersect_ray(&o, &x).unwrap() - 4.5).abs() < 1e-12);
        assert!(c.intersect_ray(&o, &-x).is_none());
        // Rotated 45 degrees about z: entry at the vertical edge, x = 5 - sqrt(0.5).
        let r = prim(
            Shape::Cuboid {
                half_extents: Vector3::repeat(0.5),
            },
            pose_xyz_yaw(5.0, 0.0, 0.0, std::f64::consts::FRAC_PI_4),
        );
        assert!((r.intersect_ray(&o, &x).unwrap() - (5.0 - 0.5f64.sqrt())).abs() < 1e-12);
        // Sphere radius 1 at (3, 0, 0): entry at 2; twice the direction length halves t.
        let s = prim(
            Shape::Sphere { radius: 1.0 },
            Isometry3::translation(3.0, 0.0, 0.0),
        );
        assert!((s.intersect_ray(&o, &x).unwrap() - 2.0).abs() < 1e-12);
        assert!((s.intersect_ray(&o, &(x * 2.0)).unwrap() - 1.0).abs() < 1e-12);
        // Vertical cylinder radius 0.5 at (4, 0, 0): side at 3.5; from above: cap at z = 1.
        let cy = prim(
            Shape::Cylinder {
                radius: 0.5,
                half_height: 1.0,
            },
            Isometry3::translation(4.0, 0.0, 0.0),
        );
        assert!((cy.intersect_ray(&o, &x).unwrap() - 3.5).abs() < 1e-12);
        let top = Point3::new(4.0, 0.0, 5.0);
        assert!((cy.intersect_ray(&top, &-Vector3::z()).unwrap() - 4.0).abs() < 1e-12);
        // A ray passing beside it misses.
        assert!(cy.intersect_ray(&Point3::new(0.0, 0.6, 0.0), &x).is_none());
        assert!(cy.contains(&Point3::new(4.0, 0.0, 0.9)));
        assert!(!cy.contains(&Point3::new(4.0, 0.0, 1.1)));
    }

    #[test]
    fn enclosing_box_and_footprints() {
        let pts = [Point3::new(0.0, 0.0, 0.0), Point3::new(2.0, 1.0, 3.0)];
        let b = OrientedBox::enclosing(UnitQuaternion::identity(), &pts);
        assert_eq!(b.center, Point3::new(1.0, 0.5, 1.5));
        assert_eq!(b.extents, Vector3::new(2.0, 1.0, 3.0));
        assert!((b.volume() - 6.0).abs() < 1e-12);
        let f = Footprint::Rect {
            center: Point2::new(0.0, 0.0),
            half: nalgebra::Vector2::new(1.0, 0.1),
            yaw: std::f64::consts::FRAC_PI_2,
        };
        assert!(f.contains(0.0, 0.9) && !f.contains(0.9, 0.0));
        let bb = f.bounds();
        assert!((bb.width() - 0.2).abs() < 1e-9 && (bb.depth() - 2.0).abs() < 1e-9);
    }
}
