//! The procedural world generator behind [`World::generate`].
//!
//! Layout: a hallway running along x with a row of rooms on each side (south: kitchen, living room,
//! ...; north: bedrooms, bathroom, ...), every room opening onto the hallway through a doorway, the
//! kitchen also opening into the living room, and the outdoor area (patio or parking lot) south of the
//! living room behind an outside door. Room sizes, door positions, furniture placement and clutter are
//! drawn from a ChaCha8 stream seeded by `WorldParams::seed`, in a fixed order, so a seed gives the
//! same world bit for bit.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::SimError;
use crate::floor::FootprintIndex;
use crate::geometry::{
    Footprint, Material, OrientedBox, Primitive, Rect, Shape, Surface, Texture, pose_xyz_yaw,
};
use crate::ids::{ClassId, InstanceId, RoomId};
use crate::render::{Scene, primitive_labels};
use crate::world::{
    DOOR_HEIGHT, Doorway, FLOOR_Z, Object, Outdoor, Room, RoomKind, TERRAIN_Z, WALL_SKIN, World,
    WorldParams,
};

const SLAB: f64 = 0.05;
const KINDS: [RoomKind; 12] = [
    RoomKind::Hallway,
    RoomKind::Kitchen,
    RoomKind::LivingRoom,
    RoomKind::Bedroom,
    RoomKind::Bathroom,
    RoomKind::Bedroom,
    RoomKind::Office,
    RoomKind::DiningRoom,
    RoomKind::Bedroom,
    RoomKind::Bathroom,
    RoomKind::Office,
    RoomKind::Bedroom,
];

fn base_width(k: RoomKind) -> f64 {
    match k {
        RoomKind::Kitchen => 4.2,
        RoomKind::LivingRoom => 6.0,
        RoomKind::Bedroom => 3.8,
        RoomKind::Bathroom => 2.8,
        RoomKind::Office => 3.4,
        RoomKind::DiningRoom => 3.8,
        _ => 4.0,
    }
}

fn floor_material(k: RoomKind) -> Material {
    match k {
        RoomKind::Kitchen => Material::new(Texture::Tiles, [205, 200, 190]),
        RoomKind::Bathroom => Material::new(Texture::SmallTiles, [170, 200, 215]),
        RoomKind::LivingRoom => Material::new(Texture::Planks, [175, 122, 75]),
        RoomKind::Bedroom => Material::new(Texture::Planks, [140, 96, 62]),
        RoomKind::Hallway => Material::new(Texture::Planks, [190, 145, 95]),
        RoomKind::Office => Material::new(Texture::Noise, [110, 116, 135]),
        RoomKind::DiningRoom => Material::new(Texture::Planks, [160, 110, 70]),
        RoomKind::Patio => Material::new(Texture::Paving, [180, 168, 150]),
        RoomKind::ParkingLot => Material::new(Texture::Asphalt, [85, 85, 92]),
    }
}

fn wall_material(k: RoomKind) -> Material {
    match k {
        RoomKind::Kitchen => Material::new(Texture::Noise, [235, 222, 175]),
        RoomKind::LivingRoom => Material::new(Texture::Stripes, [228, 212, 185]),
        RoomKind::Bedroom => Material::new(Texture::Noise, [185, 205, 232]),
        RoomKind::Bathroom => Material::new(Texture::Tiles, [222, 236, 242]),
        RoomKind::Hallway => Material::new(Texture::Noise, [212, 214, 200]),
        RoomKind::Office => Material::new(Texture::Noise, [236, 236, 228]),
        RoomKind::DiningRoom => Material::new(Texture::Stripes, [222, 198, 198]),
        _ => Material::new(Texture::Brick, [165, 82, 62]),
    }
}

const CEILING: Material = Material::new(Texture::Noise, [246, 245, 238]);
const EXTERIOR: Material = Material::new(Texture::Brick, [165, 82, 62]);
const GRASS: Material = Material::new(Texture::Grass, [82, 142, 60]);
const HEDGE: Material = Material::new(Texture::Grass, [52, 112, 44]);
const CURB: Material = Material::new(Texture::Noise, [175, 175, 170]);
const WOOD: Material = Material::new(Texture::Wood, [150, 100, 60]);
const DARK_WOOD: Material = Material::new(Texture::Wood, [95, 62, 40]);
const METAL: Material = Material::new(Texture::Noise, [170, 172, 178]);
const BLACK: Material = Material::new(Texture::Noise, [40, 40, 45]);
const WHITE: Material = Material::new(Texture::Noise, [238, 238, 235]);

#[derive(Clone, Copy, PartialEq, Eq)]
enum Side {
    South,
    North,
    West,
    East,
}

#[derive(Clone, Copy)]
enum Axis {
    Y,
    Z,
}

struct Draft {
    label: String,
    class: ClassId,
    part_of: Option<InstanceId>,
    frame: Isometry3<f64>,
    prims: Vec<usize>,
    blocks_floor: bool,
}

struct TopSurface {
    room: RoomId,
    /// Pose of the top's centre (z = top height), x/y along the top's sides.
    pose: Isometry3<f64>,
    half: Vector2<f64>,
    used: Vec<Rect>,
}

struct Builder {
    params: WorldParams,
    rng: ChaCha8Rng,
    rooms: Vec<Room>,
    doors: Vec<Doorway>,
    prims: Vec<Primitive>,
    drafts: Vec<Draft>,
    classes: Vec<String>,
    obstacles: Vec<Footprint>,
    occupied: Vec<Vec<Rect>>,
    surfaces: Vec<TopSurface>,
    outline: Rect,
    outdoor_door: Option<usize>,
}

pub(crate) fn generate(params: &WorldParams) -> Result<World, SimError> {
    params.validate()?;
    let mut b = Builder {
        params: params.clone(),
        rng: ChaCha8Rng::seed_from_u64(params.seed),
        rooms: Vec::new(),
        doors: Vec::new(),
        prims: Vec::new(),
        drafts: Vec::new(),
        classes: Vec::new(),
        obstacles: Vec::new(),
        occupied: Vec::new(),
        surfaces: Vec::new(),
        outline: Rect::new(0.0, 0.0, 1.0, 1.0),
        outdoor_door: None,
    };
    b.layout();
    b.structure();
    b.furnish();
    Ok(b.finish())
}

fn quat_axis(axis: Axis) -> UnitQuaternion<f64> {
    match axis {
        Axis::Z => UnitQuaternion::identity(),
        Axis::Y => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2),
    }
}

impl Builder {
    fn u(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.rng.random::<f64>()
    }

    fn rid(&self, i: usize) -> RoomId {
        RoomId(i as u16 + 1)
    }

    // ----------------------------------------------------------------------------------------------
    // Layout: rooms and doorways.
    // ----------------------------------------------------------------------------------------------
    fn layout(&mut self) {
        let p = self.params.clone();
        let s = p.scale;
        let n = p.room_count;
        let dw = p.door_width;
        let host: Option<usize>;
        if n == 1 {
            let w = 6.0 * s * self.u(0.95, 1.05);
            let d = 4.6 * s * self.u(0.95, 1.05);
            self.push_room(RoomKind::LivingRoom, Rect::new(0.0, 0.0, w, d));
            self.outline = Rect::new(0.0, 0.0, w, d);
            host = Some(0);
        } else {
            let others: Vec<RoomKind> = KINDS[1..n].to_vec();
            let mut south = Vec::new();
            let mut north = Vec::new();
            for (i, &k) in others.iter().enumerate() {
                if i < 2 || (i >= 5 && i % 2 == 1) {
                    south.push(k);
                } else {
                    north.push(k);
                }
            }
            let sw: Vec<f64> = south.iter().map(|&k| base_width(k) * s).collect();
            let nw: Vec<f64> = north.iter().map(|&k| base_width(k) * s).collect();
            let sw: Vec<f64> = sw.iter().map(|w| w * self.u(0.92, 1.08)).collect();
            let nw: Vec<f64> = nw.iter().map(|w| w * self.u(0.92, 1.08)).collect();
            let len = sw.iter().sum::<f64>().max(nw.iter().sum::<f64>());
            let ds = 4.6 * s * self.u(0.95, 1.05);
            let wh = (1.6 * s).max(1.5);
            let dn = if north.is_empty() {
                0.0
            } else {
                4.2 * s * self.u(0.95, 1.05)
            };
            let hall = self.push_room(RoomKind::Hallway, Rect::new(0.0, ds, len, ds + wh));
            let fit = |ws: &[f64]| -> Vec<f64> {
                let t: f64 = ws.iter().sum();
                ws.iter().map(|w| w * len / t).collect()
            };
            // Rooms in KINDS order for stable ids.
            let sw = fit(&sw);
            let nw = fit(&nw);
            let (mut si, mut ni) = (0usize, 0usize);
            let (mut sx, mut nx) = (0.0, 0.0);
            let mut south_rooms = Vec::new();
            for (i, &k) in others.iter().enumerate() {
                let is_south = i < 2 || (i >= 5 && i % 2 == 1);
                if is_south {
                    let r = Rect::new(sx, 0.0, sx + sw[si], ds);
                    sx += sw[si];
                    si += 1;
                    let id = self.push_room(k, r);
                    south_rooms.push(id);
                    let x = self.door_pos(r.x0, r.x1, dw);
                    self.push_door(Point2::new(x, ds), true, hall, id);
                } else {
                    let r = Rect::new(nx, ds + wh, nx + nw[ni], ds + wh + dn);
                    nx += nw[ni];
                    ni += 1;
                    let id = self.push_room(k, r);
                    let x = self.door_pos(r.x0, r.x1, dw);
                    self.push_door(Point2::new(x, ds + wh), true, hall, id);
                }
            }
            // Kitchen opens into the adjacent living or dining room too.
            for w in south_rooms.windows(2) {
                let (a, b) = (w[0], w[1]);
                let ka = self.rooms[a].kind;
                let kb = self.rooms[b].kind;
                let pair = |x: RoomKind, y: RoomKind| {
                    x == RoomKind::Kitchen
                        && matches!(y, RoomKind::LivingRoom | RoomKind::DiningRoom)
                };
                if pair(ka, kb) || pair(kb, ka) {
                    let x = self.rooms[a].footprint.x1;
                    let y = self.u(0.3, 0.45) * ds;
                    let y = y.clamp(dw / 2.0 + 0.3, ds - dw / 2.0 - 0.3);
                    self.push_door(Point2::new(x, y), false, a, b);
                }
            }
            self.outline = Rect::new(0.0, 0.0, len, ds + wh + dn);
            host = south_rooms
                .iter()
                .copied()
                .find(|&r| self.rooms[r].kind == RoomKind::LivingRoom)
                .or_else(|| south_rooms.first().copied());
        }
        if let (Some(h), false) = (host, p.outdoor == Outdoor::None) {
            let hr = self.rooms[h].footprint;
            let (kind, rect) = match p.outdoor {
                Outdoor::ParkingLot => (
                    RoomKind::ParkingLot,
                    Rect::new(hr.x0 - 1.5, -7.0 * s.max(1.0), hr.x1 + 1.5, 0.0),
                ),
                _ => (
                    RoomKind::Patio,
                    Rect::new(hr.x0 - 0.5, -4.2 * s * self.u(0.95, 1.05), hr.x1 + 0.5, 0.0),
                ),
            };
            let out = self.push_room(kind, rect);
            let x = self.door_pos(hr.x0, hr.x1, dw);
            self.push_door(Point2::new(x, 0.0), true, h, out);
            self.outdoor_door = Some(self.doors.len() - 1);
        }
        self.occupied = vec![Vec::new(); self.rooms.len()];
        // Keep the floor in front of every doorway free.
        for d in self.doors.clone() {
            for &r in &[d.rooms.0, d.rooms.1] {
                let zone = if d.along_x {
                    Rect::new(
                        d.center.x - d.width / 2.0 - 0.3,
                        d.center.y - 0.95,
                        d.center.x + d.width / 2.0 + 0.3,
                        d.center.y + 0.95,
                    )
                } else {
                    Rect::new(
                        d.center.x - 0.95,
                        d.center.y - d.width / 2.0 - 0.3,
                        d.center.x + 0.95,
                        d.center.y + d.width / 2.0 + 0.3,
                    )
                };
                self.occupied[r.index()].push(zone);
            }
        }
    }

    fn door_pos(&mut self, x0: f64, x1: f64, dw: f64) -> f64 {
        let lo = x0 + dw / 2.0 + 0.35;
        let hi = x1 - dw / 2.0 - 0.35;
        if hi <= lo {
            return 0.5 * (x0 + x1);
        }
        let c = 0.5 * (lo + hi);
        let half = 0.3 * (hi - lo);
        self.u(c - half, c + half)
    }

    fn push_room(&mut self, kind: RoomKind, footprint: Rect) -> usize {
        let id = self.rid(self.rooms.len());
        self.rooms.push(Room {
            id,
            kind,
            name: kind.label().to_string(),
            footprint,
            floor_z: FLOOR_Z,
            outdoor: kind.is_outdoor(),
        });
        self.rooms.len() - 1
    }

    fn push_door(&mut self, center: Point2<f64>, along_x: bool, a: usize, b: usize) {
        self.doors.push(Doorway {
            center,
            width: self.params.door_width,
            along_x,
            rooms: (self.rid(a), self.rid(b)),
        });
    }

    // ----------------------------------------------------------------------------------------------
    // Structure: floors, ceilings, wall skins, terrain, hedges, scenery.
    // ----------------------------------------------------------------------------------------------
    fn prim(
        &mut self,
        shape: Shape,
        pose: Isometry3<f64>,
        material: Material,
        surface: Surface,
    ) -> usize {
        self.prims.push(Primitive {
            shape,
            world_from_local: pose,
            material,
            surface,
        });
        self.prims.len() - 1
    }

    fn aabox(&mut self, lo: [f64; 3], hi: [f64; 3], material: Material, surface: Surface) -> usize {
        let c = Vector3::new(
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        );
        let h = Vector3::new(
            0.5 * (hi[0] - lo[0]),
            0.5 * (hi[1] - lo[1]),
            0.5 * (hi[2] - lo[2]),
        );
        self.prim(
            Shape::Cuboid { half_extents: h },
            Isometry3::from_parts(Translation3::from(c), UnitQuaternion::identity()),
            material,
            surface,
        )
    }

    /// A wall skin band between `lo` and `hi` on the floor, full height, minus door openings (with
    /// lintels). `along_x`: the band runs along x.
    fn skin(
        &mut self,
        lo: [f64; 2],
        hi: [f64; 2],
        along_x: bool,
        openings: &[(f64, f64)],
        mat: Material,
        obstacle: bool,
    ) {
        let wh = self.params.wall_height;
        let (a0, a1) = if along_x {
            (lo[0], hi[0])
        } else {
            (lo[1], hi[1])
        };
        let mut cuts: Vec<(f64, f64)> = openings
            .iter()
            .map(|&(c, w)| (c - w / 2.0, c + w / 2.0))
            .filter(|&(x0, x1)| x1 > a0 && x0 < a1)
            .collect();
        cuts.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut pieces = Vec::new();
        let mut cur = a0;
        for &(c0, c1) in &cuts {
            if c0 > cur {
                pieces.push((cur, c0, 0.0));
            }
            pieces.push((c0.max(a0), c1.min(a1), DOOR_HEIGHT));
            cur = cur.max(c1);
        }
        if cur < a1 {
            pieces.push((cur, a1, 0.0));
        }
        for (p0, p1, z0) in pieces {
            if p1 - p0 < 1e-6 {
                continue;
            }
            let (blo, bhi) = if along_x {
                ([p0, lo[1], z0], [p1, hi[1], wh])
            } else {
                ([lo[0], p0, z0], [hi[0], p1, wh])
            };
            self.aabox(blo, bhi, mat, Surface::Wall);
            if z0 == 0.0 && obstacle {
                let r = Rect::new(blo[0], blo[1], bhi[0], bhi[1]);
                self.obstacles.push(rect_footprint(&r));
            }
        }
    }

    fn openings_on(&self, along_x: bool, coord: f64, range: (f64, f64)) -> Vec<(f64, f64)> {
        self.doors
            .iter()
            .filter(|d| d.along_x == along_x)
            .filter(|d| {
                let (c, a) = if along_x {
                    (d.center.y, d.center.x)
                } else {
                    (d.center.x, d.center.y)
                };
                (c - coord).abs() < 1e-9 && a > range.0 && a < range.1
            })
            .map(|d| (if along_x { d.center.x } else { d.center.y }, d.width))
            .collect()
    }

    fn structure(&mut self) {
        let wh = self.params.wall_height;
        let t = WALL_SKIN;
        for i in 0..self.rooms.len() {
            let r = self.rooms[i].clone();
            let f = r.footprint;
            self.aabox(
                [f.x0, f.y0, FLOOR_Z - SLAB],
                [f.x1, f.y1, FLOOR_Z],
                floor_material(r.kind),
                Surface::Floor(Some(r.id)),
            );
            if r.outdoor {
                continue;
            }
            self.aabox(
                [f.x0, f.y0, wh],
                [f.x1, f.y1, wh + SLAB],
                CEILING,
                Surface::Ceiling,
            );
            let m = wall_material(r.kind);
            let o = self.openings_on(true, f.y0, (f.x0, f.x1));
            self.skin([f.x0, f.y0], [f.x1, f.y0 + t], true, &o, m, true);
            let o = self.openings_on(true, f.y1, (f.x0, f.x1));
            self.skin([f.x0, f.y1 - t], [f.x1, f.y1], true, &o, m, true);
            let o = self.openings_on(false, f.x0, (f.y0, f.y1));
            self.skin([f.x0, f.y0 + t], [f.x0 + t, f.y1 - t], false, &o, m, true);
            let o = self.openings_on(false, f.x1, (f.y0, f.y1));
            self.skin([f.x1 - t, f.y0 + t], [f.x1, f.y1 - t], false, &o, m, true);
        }
        // Exterior skins around the building outline.
        let b = self.outline;
        let o = self.openings_on(true, b.y0, (b.x0, b.x1));
        self.skin(
            [b.x0 - t, b.y0 - t],
            [b.x1 + t, b.y0],
            true,
            &o,
            EXTERIOR,
            true,
        );
        self.skin(
            [b.x0 - t, b.y1],
            [b.x1 + t, b.y1 + t],
            true,
            &[],
            EXTERIOR,
            true,
        );
        self.skin([b.x0 - t, b.y0], [b.x0, b.y1], false, &[], EXTERIOR, true);
        self.skin([b.x1, b.y0], [b.x1 + t, b.y1], false, &[], EXTERIOR, true);
        // Roof slab over the building (seen from outside).
        self.aabox(
            [b.x0 - t, b.y0 - t, wh + SLAB],
            [b.x1 + t, b.y1 + t, wh + 0.3],
            Material::new(Texture::Noise, [120, 110, 105]),
            Surface::Scenery,
        );
        // Terrain.
        let terr = self.terrain();
        self.aabox(
            [terr.x0, terr.y0, TERRAIN_Z - SLAB],
            [terr.x1, terr.y1, TERRAIN_Z],
            GRASS,
            Surface::Floor(None),
        );
        // Outdoor boundary (hedges or curbs) and scenery.
        if let Some(out) = self.rooms.iter().position(|r| r.outdoor) {
            let f = self.rooms[out].footprint;
            let (th, ht, mat) = if self.rooms[out].kind == RoomKind::ParkingLot {
                (0.25, 0.18, CURB)
            } else {
                (0.35, 0.9, HEDGE)
            };
            let lo_hi = [
                ([f.x0, f.y0, 0.0], [f.x1, f.y0 + th, ht]),
                ([f.x0, f.y0 + th, 0.0], [f.x0 + th, f.y1, ht]),
                ([f.x1 - th, f.y0 + th, 0.0], [f.x1, f.y1, ht]),
            ];
            for (lo, hi) in lo_hi {
                self.aabox(lo, hi, mat, Surface::Wall);
                let r = Rect::new(lo[0], lo[1], hi[0], hi[1]);
                self.obstacles.push(rect_footprint(&r));
                self.occupied[out].push(r);
            }
            // A neighbouring building and trees beyond the outdoor area.
            let ny = f.y0 - 9.0;
            self.aabox(
                [f.x0 - 6.0, ny - 6.0, TERRAIN_Z],
                [f.x1 + 6.0, ny, 7.0],
                Material::new(Texture::Brick, [150, 140, 125]),
                Surface::Scenery,
            );
            let trees = 6;
            for k in 0..trees {
                let x =
                    f.x0 - 3.0 + (f.width() + 6.0) * (k as f64 + self.u(0.2, 0.8)) / trees as f64;
                let y = f.y0 - self.u(2.5, 5.5);
                let hgt = self.u(2.5, 4.0);
                self.prim(
                    Shape::Cylinder {
                        radius: 0.15,
                        half_height: hgt / 2.0,
                    },
                    pose_xyz_yaw(x, y, TERRAIN_Z + hgt / 2.0, 0.0),
                    Material::new(Texture::Wood, [100, 70, 45]),
                    Surface::Scenery,
                );
                let rc = self.u(1.0, 1.6);
                self.prim(
                    Shape::Sphere { radius: rc },
                    pose_xyz_yaw(x, y, TERRAIN_Z + hgt + rc * 0.6, 0.0),
                    Material::new(Texture::Grass, [60, 120, 50]),
                    Surface::Scenery,
                );
            }
        }
    }

    fn terrain(&self) -> Rect {
        let mut b = self.outline;
        for r in &self.rooms {
            b = union(&b, &r.footprint);
        }
        b.grow(25.0)
    }

    // ----------------------------------------------------------------------------------------------
    // Objects.
    // ----------------------------------------------------------------------------------------------
    fn class(&mut self, label: &str) -> ClassId {
        if let Some(i) = self.classes.iter().position(|c| c == label) {
            return ClassId(i as u16 + 1);
        }
        self.classes.push(label.to_string());
        ClassId(self.classes.len() as u16)
    }

    fn object(
        &mut self,
        label: &str,
        part_of: Option<InstanceId>,
        frame: Isometry3<f64>,
        blocks_floor: bool,
    ) -> InstanceId {
        let class = self.class(label);
        self.drafts.push(Draft {
            label: label.to_string(),
            class,
            part_of,
            frame,
            prims: Vec::new(),
            blocks_floor,
        });
        InstanceId(self.drafts.len() as u32)
    }

    fn add(&mut self, id: InstanceId, shape: Shape, local: Isometry3<f64>, mat: Material) {
        let pose = self.drafts[id.index()].frame * local;
        let k = self.prim(shape, pose, mat, Surface::Object(id));
        self.drafts[id.index()].prims.push(k);
    }

    /// Box in the object frame: centre `c`, full size `s`.
    fn bx(&mut self, id: InstanceId, c: [f64; 3], s: [f64; 3], mat: Material) {
        self.add(
            id,
            Shape::Cuboid {
                half_extents: Vector3::new(s[0] / 2.0, s[1] / 2.0, s[2] / 2.0),
            },
            Isometry3::translation(c[0], c[1], c[2]),
            mat,
        );
    }

    fn cyl(&mut self, id: InstanceId, c: [f64; 3], r: f64, h: f64, axis: Axis, mat: Material) {
        self.add(
            id,
            Shape::Cylinder {
                radius: r,
                half_height: h / 2.0,
            },
            Isometry3::from_parts(Translation3::new(c[0], c[1], c[2]), quat_axis(axis)),
            mat,
        );
    }

    fn sph(&mut self, id: InstanceId, c: [f64; 3], r: f64, mat: Material) {
        self.add(
            id,
            Shape::Sphere { radius: r },
            Isometry3::translation(c[0], c[1], c[2]),
            mat,
        );
    }

    /// Rectangular footprint (object frame centre, full size) into the obstacle list.
    fn foot(&mut self, id: InstanceId, c: [f64; 2], s: [f64; 2]) {
        let fr = self.drafts[id.index()].frame;
        let p = fr * Point3::new(c[0], c[1], 0.0);
        let yaw = fr.rotation.euler_angles().2;
        self.obstacles.push(Footprint::Rect {
            center: Point2::new(p.x, p.y),
            half: Vector2::new(s[0] / 2.0, s[1] / 2.0),
            yaw,
        });
    }

    fn foot_circle(&mut self, id: InstanceId, c: [f64; 2], r: f64) {
        let fr = self.drafts[id.index()].frame;
        let p = fr * Point3::new(c[0], c[1], 0.0);
        self.obstacles.push(Footprint::Circle {
            center: Point2::new(p.x, p.y),
            radius: r,
        });
    }

    fn tinted(&mut self, m: Material) -> Material {
        let k = self.u(0.85, 1.15);
        let c = m.color.map(|v| ((v as f64) * k).clamp(0.0, 255.0) as u8);
        Material::new(m.texture, c)
    }

    // ---- placement ----

    /// A spot against a wall of room `ri` for a `w` (along the wall) x `d` (into the room) footprint.
    /// Returns the frame (origin at the footprint centre on the floor, local +y into the room).
    fn place_wall(&mut self, ri: usize, w: f64, d: f64, sides: &[Side]) -> Option<Isometry3<f64>> {
        let inner = self.rooms[ri].footprint.grow(-(WALL_SKIN + 0.02));
        for _ in 0..60 {
            let side = sides[self.rng.random_range(0..sides.len())];
            let (along_len, lo, hi) = match side {
                Side::South | Side::North => (w, inner.x0, inner.x1),
                Side::West | Side::East => (w, inner.y0, inner.y1),
            };
            if hi - lo < along_len {
                continue;
            }
            let a = self.u(lo + along_len / 2.0, hi - along_len / 2.0);
            let (cx, cy, yaw, rect) = match side {
                Side::South => (
                    a,
                    inner.y0 + d / 2.0,
                    0.0,
                    Rect::new(a - w / 2.0, inner.y0, a + w / 2.0, inner.y0 + d),
                ),
                Side::North => (
                    a,
                    inner.y1 - d / 2.0,
                    PI,
                    Rect::new(a - w / 2.0, inner.y1 - d, a + w / 2.0, inner.y1),
                ),
                Side::West => (
                    inner.x0 + d / 2.0,
                    a,
                    -FRAC_PI_2,
                    Rect::new(inner.x0, a - w / 2.0, inner.x0 + d, a + w / 2.0),
                ),
                Side::East => (
                    inner.x1 - d / 2.0,
                    a,
                    FRAC_PI_2,
                    Rect::new(inner.x1 - d, a - w / 2.0, inner.x1, a + w / 2.0),
                ),
            };
            if self.free(ri, &rect, 0.05) {
                self.occupied[ri].push(rect);
                return Some(pose_xyz_yaw(cx, cy, FLOOR_Z, yaw));
            }
        }
        None
    }

    /// A spot away from the walls with `margin` of free floor around it.
    fn place_center(&mut self, ri: usize, w: f64, d: f64, margin: f64) -> Option<Isometry3<f64>> {
        let inner = self.rooms[ri].footprint.grow(-(WALL_SKIN + margin));
        for _ in 0..80 {
            let rot = self.rng.random_range(0..2) == 1;
            let (ew, ed) = if rot { (d, w) } else { (w, d) };
            if inner.width() < ew || inner.depth() < ed {
                continue;
            }
            let cx = self.u(inner.x0 + ew / 2.0, inner.x1 - ew / 2.0);
            let cy = self.u(inner.y0 + ed / 2.0, inner.y1 - ed / 2.0);
            let rect = Rect::new(cx - ew / 2.0, cy - ed / 2.0, cx + ew / 2.0, cy + ed / 2.0);
            if self.free(ri, &rect, margin) {
                self.occupied[ri].push(rect);
                return Some(pose_xyz_yaw(
                    cx,
                    cy,
                    FLOOR_Z,
                    if rot { FRAC_PI_2 } else { 0.0 },
                ));
            }
        }
        None
    }

    fn free(&self, ri: usize, rect: &Rect, margin: f64) -> bool {
        let g = rect.grow(margin);
        !self.occupied[ri].iter().any(|o| o.overlaps(&g))
    }

    fn add_surface(
        &mut self,
        room: RoomId,
        frame: &Isometry3<f64>,
        c: [f64; 2],
        w: f64,
        d: f64,
        top: f64,
    ) {
        let pose = frame * Isometry3::translation(c[0], c[1], top);
        self.surfaces.push(TopSurface {
            room,
            pose,
            half: Vector2::new(w / 2.0, d / 2.0),
            used: Vec::new(),
        });
    }

    /// Frame on top of surface `si` for an item of footprint `w x d` (random spot, random yaw if
    /// `spin`), or at the fixed local spot `at`.
    fn on_surface(
        &mut self,
        si: usize,
        w: f64,
        d: f64,
        at: Option<[f64; 2]>,
        spin: bool,
    ) -> Option<Isometry3<f64>> {
        let half = self.surfaces[si].half;
        for _ in 0..40 {
            let (x, y) = match at {
                Some(a) => (a[0], a[1]),
                None => {
                    let mx = half.x - w / 2.0 - 0.03;
                    let my = half.y - d / 2.0 - 0.03;
                    if mx <= 0.0 || my <= 0.0 {
                        return None;
                    }
                    (self.u(-mx, mx), self.u(-my, my))
                }
            };
            let r = Rect::new(x - w / 2.0, y - d / 2.0, x + w / 2.0, y + d / 2.0);
            let ok = !self.surfaces[si]
                .used
                .iter()
                .any(|u| u.overlaps(&r.grow(0.02)));
            if ok {
                self.surfaces[si].used.push(r);
                let yaw = if spin { self.u(-PI, PI) } else { 0.0 };
                return Some(self.surfaces[si].pose * pose_xyz_yaw(x, y, 0.0, yaw));
            }
            if at.is_some() {
                return None;
            }
        }
        None
    }

    // ---- furniture ----

    #[allow(clippy::too_many_arguments)]
    fn table(
        &mut self,
        label: &str,
        ri: usize,
        frame: Isometry3<f64>,
        w: f64,
        d: f64,
        h: f64,
        mat: Material,
    ) -> InstanceId {
        let id = self.object(label, None, frame, true);
        self.bx(id, [0.0, 0.0, h - 0.02], [w, d, 0.04], mat);
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            self.bx(
                id,
                [
                    sx * (w / 2.0 - 0.05),
                    sy * (d / 2.0 - 0.05),
                    (h - 0.04) / 2.0,
                ],
                [0.05, 0.05, h - 0.04],
                mat,
            );
        }
        self.foot(id, [0.0, 0.0], [w, d]);
        let room = self.rid(ri);
        self.add_surface(room, &frame, [0.0, 0.0], w, d, h);
        id
    }

    fn chair(&mut self, frame: Isometry3<f64>, mat: Material) -> InstanceId {
        let id = self.object("chair", None, frame, true);
        self.bx(id, [0.0, 0.0, 0.45], [0.44, 0.44, 0.04], mat);
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            self.bx(id, [sx * 0.19, sy * 0.19, 0.215], [0.035, 0.035, 0.43], mat);
        }
        self.bx(id, [0.0, -0.2, 0.7], [0.44, 0.04, 0.46], mat);
        self.foot(id, [0.0, 0.0], [0.46, 0.46]);
        id
    }

    fn small_item(&mut self, si: usize, label: &str) -> Option<InstanceId> {
        let (w, d) = match label {
            "mug" => (0.09, 0.09),
            "bowl" => (0.17, 0.17),
            "plate" => (0.25, 0.25),
            "bottle" => (0.08, 0.08),
            "vase" => (0.13, 0.13),
            "book" => (0.18, 0.25),
            "kettle" => (0.2, 0.2),
            _ => (0.1, 0.1),
        };
        let frame = self.on_surface(si, w, d, None, true)?;
        let id = self.object(label, None, frame, false);
        let col = [
            self.rng.random_range(40..230u8),
            self.rng.random_range(40..230u8),
            self.rng.random_range(40..230u8),
        ];
        let m = Material::new(Texture::Checker, col);
        match label {
            "mug" => {
                self.cyl(id, [0.0, 0.0, 0.05], 0.04, 0.1, Axis::Z, m);
                self.bx(id, [0.05, 0.0, 0.05], [0.02, 0.015, 0.06], m);
            }
            "bowl" => self.cyl(id, [0.0, 0.0, 0.03], 0.08, 0.06, Axis::Z, m),
            "plate" => self.cyl(id, [0.0, 0.0, 0.008], 0.12, 0.016, Axis::Z, WHITE),
            "bottle" => {
                self.cyl(id, [0.0, 0.0, 0.09], 0.035, 0.18, Axis::Z, m);
                self.cyl(id, [0.0, 0.0, 0.21], 0.014, 0.06, Axis::Z, m);
            }
            "vase" => {
                self.cyl(id, [0.0, 0.0, 0.1], 0.06, 0.2, Axis::Z, m);
                self.sph(
                    id,
                    [0.0, 0.0, 0.26],
                    0.08,
                    Material::new(Texture::Grass, [200, 60, 90]),
                );
            }
            "book" => self.bx(id, [0.0, 0.0, 0.02], [0.17, 0.24, 0.04], m),
            "kettle" => {
                self.cyl(id, [0.0, 0.0, 0.1], 0.09, 0.2, Axis::Z, METAL);
                self.bx(id, [0.0, 0.1, 0.12], [0.03, 0.05, 0.12], BLACK);
            }
            _ => self.bx(id, [0.0, 0.0, 0.05], [w, d, 0.1], m),
        }
        Some(id)
    }

    fn keyboard(&mut self, si: usize, at: [f64; 2]) -> Option<InstanceId> {
        let frame = self.on_surface(si, 0.44, 0.15, Some(at), false)?;
        let id = self.object("keyboard", None, frame, false);
        self.bx(
            id,
            [0.0, 0.0, 0.0125],
            [0.44, 0.14, 0.025],
            Material::new(Texture::Checker, [70, 70, 78]),
        );
        Some(id)
    }

    fn monitor(&mut self, si: usize, at: [f64; 2]) -> Option<InstanceId> {
        let frame = self.on_surface(si, 0.56, 0.18, Some(at), false)?;
        let id = self.object("monitor", None, frame, false);
        self.bx(id, [0.0, 0.0, 0.01], [0.22, 0.16, 0.02], BLACK);
        self.bx(id, [0.0, -0.03, 0.12], [0.04, 0.03, 0.22], BLACK);
        self.bx(
            id,
            [0.0, 0.0, 0.36],
            [0.56, 0.03, 0.34],
            Material::new(Texture::Noise, [30, 45, 80]),
        );
        Some(id)
    }

    fn plant(&mut self, frame: Isometry3<f64>) -> InstanceId {
        let id = self.object("plant", None, frame, true);
        let pot = self.tinted(Material::new(Texture::Noise, [170, 90, 60]));
        self.cyl(id, [0.0, 0.0, 0.17], 0.17, 0.34, Axis::Z, pot);
        let leaf = self.tinted(Material::new(Texture::Grass, [55, 130, 50]));
        self.sph(id, [0.0, 0.0, 0.65], 0.3, leaf);
        self.foot_circle(id, [0.0, 0.0], 0.3);
        id
    }

    fn floor_lamp(&mut self, frame: Isometry3<f64>) -> InstanceId {
        let id = self.object("lamp", None, frame, true);
        self.cyl(id, [0.0, 0.0, 0.015], 0.16, 0.03, Axis::Z, BLACK);
        self.cyl(id, [0.0, 0.0, 0.78], 0.015, 1.5, Axis::Z, METAL);
        self.cyl(
            id,
            [0.0, 0.0, 1.55],
            0.2,
            0.3,
            Axis::Z,
            Material::new(Texture::Fabric, [235, 225, 190]),
        );
        self.foot_circle(id, [0.0, 0.0], 0.2);
        id
    }

    fn bookshelf(&mut self, frame: Isometry3<f64>, books: usize) -> InstanceId {
        let (w, d, h) = (0.9, 0.32, 1.8);
        let id = self.object("bookshelf", None, frame, true);
        let m = self.tinted(WOOD);
        self.bx(id, [-w / 2.0 + 0.01, 0.0, h / 2.0], [0.02, d, h], m);
        self.bx(id, [w / 2.0 - 0.01, 0.0, h / 2.0], [0.02, d, h], m);
        self.bx(id, [0.0, -d / 2.0 + 0.01, h / 2.0], [w, 0.02, h], m);
        let shelves = [0.05, 0.45, 0.85, 1.25, 1.78];
        for z in shelves {
            self.bx(id, [0.0, 0.0, z], [w - 0.04, d, 0.02], m);
        }
        self.foot(id, [0.0, 0.0], [w, d]);
        let mut used: Vec<(usize, f64, f64)> = Vec::new();
        let mut made = 0;
        let mut tries = 0;
        while made < books && tries < 60 {
            tries += 1;
            let level = self.rng.random_range(1..3usize);
            let bw = self.u(0.04, 0.07);
            let bh = self.u(0.2, 0.28);
            let x = self.u(-w / 2.0 + 0.05 + bw / 2.0, w / 2.0 - 0.05 - bw / 2.0);
            if used
                .iter()
                .any(|&(l, x0, w0)| l == level && (x - x0).abs() < (bw + w0) / 2.0 + 0.01)
            {
                continue;
            }
            used.push((level, x, bw));
            let z0 = shelves[level] + 0.01;
            let local = frame * Isometry3::translation(x, 0.0, z0);
            let b = self.object("book", None, local, false);
            let col = [
                self.rng.random_range(40..220u8),
                self.rng.random_range(40..220u8),
                self.rng.random_range(40..220u8),
            ];
            self.bx(
                b,
                [0.0, 0.02, bh / 2.0],
                [bw, 0.22, bh],
                Material::new(Texture::Stripes, col),
            );
            made += 1;
        }
        id
    }

    fn sofa(&mut self, label: &str, frame: Isometry3<f64>, w: f64, d: f64) -> InstanceId {
        let id = self.object(label, None, frame, true);
        let m = self.tinted(Material::new(Texture::Fabric, [120, 60, 70]));
        self.bx(id, [0.0, 0.05, 0.22], [w - 0.3, d - 0.1, 0.44], m);
        self.bx(id, [0.0, -d / 2.0 + 0.1, 0.45], [w, 0.2, 0.9], m);
        self.bx(id, [-w / 2.0 + 0.1, 0.0, 0.31], [0.2, d, 0.62], m);
        self.bx(id, [w / 2.0 - 0.1, 0.0, 0.31], [0.2, d, 0.62], m);
        self.foot(id, [0.0, 0.0], [w, d]);
        id
    }

    fn bed(&mut self, ri: usize, frame: Isometry3<f64>, w: f64, l: f64) -> InstanceId {
        let id = self.object("bed", None, frame, true);
        let m = self.tinted(DARK_WOOD);
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            self.bx(
                id,
                [sx * (w / 2.0 - 0.05), sy * (l / 2.0 - 0.05), 0.11],
                [0.06, 0.06, 0.22],
                m,
            );
        }
        self.bx(id, [0.0, 0.0, 0.26], [w, l, 0.08], m);
        let sheet = self.tinted(Material::new(Texture::Fabric, [200, 200, 225]));
        self.bx(id, [0.0, 0.0, 0.41], [w - 0.04, l - 0.04, 0.22], sheet);
        self.bx(id, [0.0, -l / 2.0 + 0.03, 0.55], [w, 0.06, 1.1], m);
        self.foot(id, [0.0, 0.0], [w, l]);
        // Pillows near the head end.
        let n = if w > 1.2 { 2 } else { 1 };
        for k in 0..n {
            let x = if n == 1 {
                0.0
            } else {
                (k as f64 - 0.5) * w / 2.0
            };
            let pf = frame * Isometry3::translation(x, -l / 2.0 + 0.3, 0.52);
            let p = self.object("pillow", None, pf, false);
            self.bx(
                p,
                [0.0, 0.0, 0.06],
                [0.5, 0.32, 0.12],
                Material::new(Texture::Fabric, [240, 240, 230]),
            );
        }
        let _ = ri;
        id
    }

    fn desk_set(&mut self, ri: usize, keyboards: usize) {
        let (w, d) = (1.4, 0.65);
        let Some(frame) = self.place_wall(
            ri,
            w,
            d + 0.7,
            &[Side::South, Side::North, Side::West, Side::East],
        ) else {
            return;
        };
        // The placed rect includes room for the chair: shift the desk to the wall.
        let desk_frame = frame * Isometry3::translation(0.0, -0.35, 0.0);
        let dm = self.tinted(WOOD);
        self.table("desk", ri, desk_frame, w, d, 0.75, dm);
        let si = self.surfaces.len() - 1;
        let n = keyboards.clamp(1, 2);
        for k in 0..n {
            let x = if n == 1 { 0.0 } else { (k as f64 - 0.5) * 0.66 };
            self.monitor(si, [x, -0.18]);
            self.keyboard(si, [x, 0.12]);
        }
        let chair_frame = desk_frame * pose_xyz_yaw(0.0, d / 2.0 + 0.28, 0.0, PI);
        let cm = self.tinted(BLACK);
        self.chair(chair_frame, cm);
    }

    fn kitchen_unit(&mut self, ri: usize) {
        let counter_len = 1.6;
        let total = 0.75 + 0.62 + counter_len;
        let sides = [Side::South, Side::North, Side::West, Side::East];
        let Some(frame) = self.place_wall(ri, total, 0.72, &sides) else {
            return;
        };
        let x0 = -total / 2.0;
        // Fridge.
        let ff = frame * Isometry3::translation(x0 + 0.36, -0.01, 0.0);
        let fr = self.object("fridge", None, ff, true);
        self.bx(fr, [0.0, 0.0, 0.9], [0.72, 0.7, 1.8], WHITE);
        self.bx(fr, [0.28, 0.36, 1.1], [0.03, 0.03, 0.5], METAL);
        self.foot(fr, [0.0, 0.0], [0.72, 0.7]);
        // Stove with four knobs on its front panel.
        let sf = frame * Isometry3::translation(x0 + 0.75 + 0.31, -0.06, 0.0);
        let st = self.object("stove", None, sf, true);
        self.bx(
            st,
            [0.0, 0.0, 0.43],
            [0.6, 0.6, 0.86],
            Material::new(Texture::Noise, [210, 210, 215]),
        );
        self.bx(st, [0.0, 0.0, 0.865], [0.6, 0.6, 0.01], BLACK);
        for (bx_, by) in [(-0.14, -0.12), (0.14, -0.12), (-0.14, 0.14), (0.14, 0.14)] {
            self.cyl(
                st,
                [bx_, by, 0.875],
                0.08,
                0.012,
                Axis::Z,
                Material::new(Texture::Checker, [90, 90, 95]),
            );
        }
        self.foot(st, [0.0, 0.0], [0.6, 0.6]);
        for k in 0..4 {
            let x = -0.21 + 0.14 * k as f64;
            let kf = sf * Isometry3::translation(x, 0.3, 0.78);
            let kn = self.object("knob", Some(st), kf, false);
            self.cyl(
                kn,
                [0.0, 0.013, 0.0],
                0.024,
                0.026,
                Axis::Y,
                Material::new(Texture::Checker, [25, 25, 25]),
            );
        }
        // Counter: cabinets with an overhanging top.
        let cx = x0 + 0.75 + 0.62 + counter_len / 2.0;
        let cf = frame * Isometry3::translation(cx, 0.0, 0.0);
        let co = self.object("counter", None, cf, true);
        let cab = self.tinted(Material::new(Texture::Wood, [220, 215, 200]));
        self.bx(co, [0.0, -0.09, 0.42], [counter_len, 0.54, 0.84], cab);
        self.bx(
            co,
            [0.0, 0.0, 0.88],
            [counter_len, 0.72, 0.04],
            Material::new(Texture::Noise, [90, 85, 80]),
        );
        self.foot(co, [0.0, 0.0], [counter_len, 0.72]);
        let room = self.rid(ri);
        self.add_surface(room, &cf, [0.0, 0.0], counter_len, 0.72, 0.9);
        let si = self.surfaces.len() - 1;
        if let Some(f) = self.on_surface(
            si,
            0.5,
            0.4,
            Some([-counter_len / 2.0 + 0.35, -0.05]),
            false,
        ) {
            let sk = self.object("sink", None, f, false);
            self.bx(sk, [0.0, 0.0, 0.01], [0.5, 0.4, 0.02], METAL);
            self.bx(sk, [0.0, -0.17, 0.12], [0.03, 0.03, 0.22], METAL);
        }
        self.small_item(si, "kettle");
        self.small_item(si, "mug");
    }

    fn dining_set(&mut self, ri: usize, label: &str, chairs: usize) {
        let (w, d) = (1.3, 0.85);
        let Some(frame) = self.place_center(ri, w + 0.2, d + 1.0, 0.6) else {
            return;
        };
        let tm = self.tinted(WOOD);
        self.table(label, ri, frame, w, d, 0.75, tm);
        let si = self.surfaces.len() - 1;
        let cm = self.tinted(DARK_WOOD);
        let spots = [(-0.32, 1.0), (0.32, 1.0), (-0.32, -1.0), (0.32, -1.0)];
        for &(x, s) in spots.iter().take(chairs) {
            let cf =
                frame * pose_xyz_yaw(x, s * (d / 2.0 + 0.2), 0.0, if s > 0.0 { PI } else { 0.0 });
            self.chair(cf, cm);
        }
        self.small_item(si, "mug");
        self.small_item(si, "bowl");
        self.small_item(si, "plate");
    }

    fn heart(&mut self, ri: usize) {
        let sides = [Side::South, Side::North, Side::West, Side::East];
        let Some(frame) = self.place_wall(ri, 1.1, 0.9, &sides) else {
            return;
        };
        // Mount the heart on the wall behind the reserved floor strip.
        let wall = frame * Isometry3::translation(0.0, -0.45, 0.0);
        let heart = self.object("heart", None, wall, false);
        // Heart curve x = 16 sin^3 t, y = 13 cos t - 5 cos 2t - 2 cos 3t - cos 4t, resampled to 45 points
        // of equal arc length, scaled to 0.75 m height, centred 1.0 m above the floor.
        let samples = 2000;
        let pts: Vec<(f64, f64)> = (0..=samples)
            .map(|i| {
                let t = 2.0 * PI * i as f64 / samples as f64;
                let x = 16.0 * t.sin().powi(3);
                let y = 13.0 * t.cos()
                    - 5.0 * (2.0 * t).cos()
                    - 2.0 * (3.0 * t).cos()
                    - (4.0 * t).cos();
                (x, y)
            })
            .collect();
        let mut cum = vec![0.0];
        for w in pts.windows(2) {
            let l = ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt();
            cum.push(cum[cum.len() - 1] + l);
        }
        let total = cum[cum.len() - 1];
        let scale = 0.75 / 29.0;
        let mut k = 0;
        for i in 0..45 {
            let target = total * i as f64 / 45.0;
            while k + 1 < cum.len() && cum[k + 1] < target {
                k += 1;
            }
            let (x, y) = pts[k];
            let wf = wall * Isometry3::translation(x * scale, 0.02, 1.0 + (y + 2.0) * scale);
            let wsh = self.object("washer", Some(heart), wf, false);
            self.cyl(
                wsh,
                [0.0, 0.005, 0.0],
                0.027,
                0.01,
                Axis::Y,
                Material::new(Texture::Checker, [185, 185, 192]),
            );
        }
    }

    fn furnish(&mut self) {
        let all = [Side::South, Side::North, Side::West, Side::East];
        let clutter = self.params.clutter;
        for ri in 0..self.rooms.len() {
            let kind = self.rooms[ri].kind;
            match kind {
                RoomKind::Kitchen => {
                    self.kitchen_unit(ri);
                    self.dining_set(ri, "dining table", 4);
                }
                RoomKind::DiningRoom => {
                    self.dining_set(ri, "dining table", 4);
                }
                RoomKind::LivingRoom => {
                    self.heart(ri);
                    // Sofa facing a coffee table.
                    if let Some(f) = self.place_wall(ri, 2.1, 0.9 + 0.45 + 0.6, &all) {
                        let sf = f * Isometry3::translation(0.0, -0.525, 0.0);
                        self.sofa("sofa", sf, 2.1, 0.9);
                        let tf = f * Isometry3::translation(0.0, 0.675, 0.0);
                        let tm = self.tinted(WOOD);
                        self.table("coffee table", ri, tf, 1.1, 0.6, 0.45, tm);
                        let si = self.surfaces.len() - 1;
                        self.keyboard(si, [0.2, 0.0]);
                        self.small_item(si, "vase");
                    }
                    if let Some(f) = self.place_wall(ri, 1.6, 0.45, &all) {
                        let st = self.object("tv stand", None, f, true);
                        let m = self.tinted(DARK_WOOD);
                        self.bx(st, [0.0, 0.0, 0.25], [1.6, 0.45, 0.5], m);
                        self.foot(st, [0.0, 0.0], [1.6, 0.45]);
                        let tvf = f * Isometry3::translation(0.0, -0.05, 0.5);
                        let tv = self.object("tv", None, tvf, false);
                        self.bx(tv, [0.0, 0.0, 0.02], [0.3, 0.2, 0.04], BLACK);
                        self.bx(
                            tv,
                            [0.0, 0.0, 0.45],
                            [1.2, 0.05, 0.7],
                            Material::new(Texture::Noise, [25, 25, 35]),
                        );
                    }
                    if let Some(f) = self.place_wall(ri, 0.9, 0.32, &all) {
                        let n = 3 + (clutter * 3.0).round() as usize;
                        self.bookshelf(f, n);
                    }
                    if let Some(f) = self.place_wall(ri, 0.9, 0.9, &all) {
                        self.sofa("armchair", f, 0.9, 0.9);
                    }
                    if let Some(f) = self.place_wall(ri, 0.42, 0.42, &all) {
                        self.floor_lamp(f);
                    }
                }
                RoomKind::Bedroom => {
                    // Bed with a nightstand and lamp beside its head end.
                    let (bw, bl) = (self.u(1.2, 1.6), 2.0);
                    let ns_w = 0.45;
                    if let Some(f) = self.place_wall(ri, bw + ns_w + 0.05, bl, &all) {
                        let side = if self.rng.random_range(0..2) == 0 {
                            -1.0
                        } else {
                            1.0
                        };
                        let bf = f * Isometry3::translation(-side * (ns_w + 0.05) / 2.0, 0.0, 0.0);
                        self.bed(ri, bf, bw, bl);
                        let nf = f * Isometry3::translation(
                            side * (bw + 0.05) / 2.0,
                            -bl / 2.0 + 0.2,
                            0.0,
                        );
                        let ns = self.object("nightstand", None, nf, true);
                        let m = self.tinted(DARK_WOOD);
                        self.bx(ns, [0.0, 0.0, 0.25], [0.45, 0.4, 0.5], m);
                        self.foot(ns, [0.0, 0.0], [0.45, 0.4]);
                        let lf = nf * Isometry3::translation(0.0, 0.0, 0.5);
                        let lamp = self.object("lamp", None, lf, false);
                        self.cyl(lamp, [0.0, 0.0, 0.12], 0.02, 0.24, Axis::Z, METAL);
                        self.cyl(
                            lamp,
                            [0.0, 0.0, 0.3],
                            0.12,
                            0.16,
                            Axis::Z,
                            Material::new(Texture::Fabric, [240, 220, 170]),
                        );
                    }
                    self.desk_set(ri, 2);
                    if let Some(f) = self.place_wall(ri, 1.0, 0.6, &all) {
                        let wd = self.object("wardrobe", None, f, true);
                        let m = self.tinted(WOOD);
                        self.bx(wd, [0.0, 0.0, 1.0], [1.0, 0.6, 2.0], m);
                        self.bx(wd, [0.0, 0.302, 1.0], [0.01, 0.005, 1.9], BLACK);
                        self.foot(wd, [0.0, 0.0], [1.0, 0.6]);
                    }
                }
                RoomKind::Office => {
                    self.desk_set(ri, 1);
                    if let Some(f) = self.place_wall(ri, 0.9, 0.32, &all) {
                        self.bookshelf(f, 4);
                    }
                }
                RoomKind::Bathroom => {
                    if let Some(f) = self.place_wall(ri, 1.7, 0.75, &all) {
                        let bt = self.object("bathtub", None, f, true);
                        self.bx(bt, [0.0, 0.0, 0.275], [1.7, 0.75, 0.55], WHITE);
                        self.bx(
                            bt,
                            [0.0, 0.0, 0.551],
                            [1.5, 0.55, 0.002],
                            Material::new(Texture::Noise, [150, 190, 215]),
                        );
                        self.foot(bt, [0.0, 0.0], [1.7, 0.75]);
                    }
                    if let Some(f) = self.place_wall(ri, 0.45, 0.7, &all) {
                        let tl = self.object("toilet", None, f, true);
                        self.bx(tl, [0.0, 0.08, 0.2], [0.4, 0.5, 0.4], WHITE);
                        self.bx(tl, [0.0, -0.25, 0.6], [0.42, 0.2, 0.4], WHITE);
                        self.bx(
                            tl,
                            [0.0, 0.08, 0.41],
                            [0.4, 0.5, 0.02],
                            Material::new(Texture::Checker, [200, 200, 205]),
                        );
                        self.foot(tl, [0.0, 0.0], [0.45, 0.7]);
                    }
                    if let Some(f) = self.place_wall(ri, 0.65, 0.48, &all) {
                        let sk = self.object("sink", None, f, true);
                        let m = self.tinted(WOOD);
                        self.bx(sk, [0.0, 0.0, 0.4], [0.65, 0.48, 0.8], m);
                        self.cyl(sk, [0.0, 0.03, 0.85], 0.2, 0.1, Axis::Z, WHITE);
                        self.foot(sk, [0.0, 0.0], [0.65, 0.48]);
                        let mf = f * Isometry3::translation(0.0, -0.23, 0.0);
                        let mi = self.object("mirror", None, mf, false);
                        self.bx(
                            mi,
                            [0.0, 0.0, 1.45],
                            [0.6, 0.02, 0.7],
                            Material::new(Texture::Noise, [190, 215, 230]),
                        );
                    }
                    if let Some(f) = self.place_wall(ri, 0.6, 0.12, &all) {
                        let tw = self.object("towel", None, f, true);
                        let m = self.tinted(Material::new(Texture::Fabric, [80, 140, 200]));
                        self.bx(tw, [0.0, 0.0, 1.15], [0.5, 0.05, 0.6], m);
                        self.foot(tw, [0.0, 0.0], [0.6, 0.12]);
                    }
                }
                RoomKind::Hallway => {
                    if let Some(f) = self.place_wall(ri, 0.8, 0.32, &[Side::West, Side::East]) {
                        let sr = self.object("shoe rack", None, f, true);
                        let m = self.tinted(WOOD);
                        self.bx(sr, [0.0, 0.0, 0.25], [0.8, 0.32, 0.5], m);
                        self.foot(sr, [0.0, 0.0], [0.8, 0.32]);
                    }
                    if let Some(f) = self.place_wall(ri, 0.6, 0.6, &[Side::West, Side::East]) {
                        self.plant(f);
                    }
                }
                RoomKind::Patio => {
                    if let Some(f) = self.place_center(ri, 1.0, 2.0, 0.8) {
                        let id = self.object("patio table", None, f, true);
                        let m = Material::new(Texture::Checker, [230, 230, 225]);
                        self.cyl(id, [0.0, 0.0, 0.725], 0.5, 0.03, Axis::Z, m);
                        self.cyl(id, [0.0, 0.0, 0.36], 0.03, 0.7, Axis::Z, METAL);
                        self.cyl(id, [0.0, 0.0, 0.015], 0.25, 0.03, Axis::Z, METAL);
                        self.foot_circle(id, [0.0, 0.0], 0.5);
                        let cm = Material::new(Texture::Checker, [60, 90, 140]);
                        let c1 = f * pose_xyz_yaw(0.0, 0.75, 0.0, PI);
                        self.chair(c1, cm);
                        let c2 = f * pose_xyz_yaw(0.0, -0.75, 0.0, 0.0);
                        self.chair(c2, cm);
                        let room = self.rid(ri);
                        self.add_surface(room, &f, [0.0, 0.0], 0.6, 0.6, 0.74);
                        let si = self.surfaces.len() - 1;
                        self.small_item(si, "bottle");
                    }
                    if let Some(f) = self.place_wall(ri, 0.7, 0.55, &all) {
                        let g = self.object("grill", None, f, true);
                        self.bx(g, [0.0, 0.0, 0.8], [0.65, 0.5, 0.35], BLACK);
                        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                            self.bx(g, [sx * 0.28, sy * 0.2, 0.31], [0.04, 0.04, 0.62], METAL);
                        }
                        self.foot(g, [0.0, 0.0], [0.7, 0.55]);
                    }
                    for _ in 0..2 {
                        if let Some(f) = self.place_wall(ri, 0.6, 0.6, &all) {
                            self.plant(f);
                        }
                    }
                }
                RoomKind::ParkingLot => {
                    for _ in 0..2 {
                        if let Some(f) = self.place_center(ri, 4.3, 1.9, 0.8) {
                            let c = self.object("car", None, f, true);
                            let m = self.tinted(Material::new(Texture::Noise, [160, 30, 40]));
                            self.bx(c, [0.0, 0.0, 0.65], [4.2, 1.8, 0.7], m);
                            self.bx(
                                c,
                                [-0.2, 0.0, 1.25],
                                [2.2, 1.6, 0.5],
                                Material::new(Texture::Noise, [60, 70, 90]),
                            );
                            for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                                self.cyl(
                                    c,
                                    [sx * 1.35, sy * 0.8, 0.32],
                                    0.32,
                                    0.22,
                                    Axis::Y,
                                    BLACK,
                                );
                            }
                            self.foot(c, [0.0, 0.0], [4.3, 1.9]);
                        }
                    }
                }
            }
        }
        // Clutter: extra items on every surface and plants on indoor floors.
        let items = ["mug", "book", "bowl", "bottle", "vase", "plate"];
        for si in 0..self.surfaces.len() {
            let n = (clutter * 2.0 * self.u(0.5, 1.5)).round() as usize;
            for _ in 0..n {
                let it = items[self.rng.random_range(0..items.len())];
                self.small_item(si, it);
            }
            let _ = self.surfaces[si].room;
        }
        for ri in 0..self.rooms.len() {
            if self.rooms[ri].kind == RoomKind::Hallway || self.rooms[ri].outdoor {
                continue;
            }
            let n = (clutter * 1.6).round() as usize;
            for _ in 0..n {
                if let Some(f) = self.place_wall(ri, 0.6, 0.6, &all) {
                    self.plant(f);
                }
            }
        }
    }

    fn finish(self) -> World {
        let n = self.drafts.len();
        let mut points: Vec<Vec<Point3<f64>>> = vec![Vec::new(); n];
        for (i, d) in self.drafts.iter().enumerate() {
            for &k in &d.prims {
                points[i].extend(self.prims[k].corners());
            }
        }
        // Parents enclose their parts.
        for i in 0..n {
            let mut p = self.drafts[i].part_of;
            let own = points[i].clone();
            while let Some(pid) = p {
                points[pid.index()].extend(own.iter().copied());
                p = self.drafts[pid.index()].part_of;
            }
        }
        let mut objects: Vec<Object> = self
            .drafts
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let obb = OrientedBox::enclosing(d.frame.rotation, &points[i]);
                Object {
                    id: InstanceId(i as u32 + 1),
                    class: d.class,
                    label: d.label.clone(),
                    part_of: d.part_of,
                    parts: Vec::new(),
                    room: None,
                    obb,
                    primitives: d.prims.clone(),
                    blocks_floor: d.blocks_floor,
                }
            })
            .collect();
        for i in 0..n {
            if let Some(p) = objects[i].part_of {
                let id = objects[i].id;
                objects[p.index()].parts.push(id);
            }
        }
        let rooms = self.rooms;
        for o in &mut objects {
            let c = o.obb.center;
            o.room = rooms
                .iter()
                .find(|r| r.footprint.contains(c.x, c.y))
                .map(|r| r.id);
        }
        let mut bounds = self.outline;
        for r in &rooms {
            bounds = union(&bounds, &r.footprint);
        }
        let bounds = bounds.grow(0.3);
        let terrain = {
            let mut b = self.outline;
            for r in &rooms {
                b = union(&b, &r.footprint);
            }
            b.grow(25.0)
        };
        let index = FootprintIndex::build(bounds, &self.obstacles);
        let class_of: Vec<u16> = objects.iter().map(|o| o.class.0).collect();
        let prims = self.prims;
        let scene = Scene::build(&prims, |i| {
            primitive_labels(prims[i].surface, |inst| {
                class_of.get(inst as usize - 1).copied().unwrap_or(0)
            })
        });
        World {
            params: self.params,
            rooms,
            doorways: self.doors,
            objects,
            classes: self.classes,
            primitives: prims,
            obstacles: self.obstacles,
            obstacle_index: index,
            bounds,
            terrain,
            scene,
        }
    }
}

fn union(a: &Rect, b: &Rect) -> Rect {
    Rect::new(
        a.x0.min(b.x0),
        a.y0.min(b.y0),
        a.x1.max(b.x1),
        a.y1.max(b.y1),
    )
}

fn rect_footprint(r: &Rect) -> Footprint {
    Footprint::Rect {
        center: r.center(),
        half: Vector2::new(r.width() / 2.0, r.depth() / 2.0),
        yaw: 0.0,
    }
}
