//! A robot camera path through every room and outside, with revisits.

use nalgebra::{Isometry3, Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::camera::camera_pose;
use crate::floor::shortest_path_on_grid;
use crate::ids::RoomId;
use crate::world::{RoomKind, World};

/// Parameters of [`World::trajectory`]. Defaults describe a small ground robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryParams {
    /// Frame rate (Hz), `(0, 60]`. Default 10.
    pub rate_hz: f64,
    /// Forward speed (m/s), `(0, 1.5]`. Default 0.6.
    pub speed: f64,
    /// Turn rate (rad/s), `(0, 2]`. Default 0.7 (40 deg/s).
    pub turn_rate: f64,
    /// Camera height above the floor (m), `[0.3, 1.5]`. Default 0.9.
    pub camera_height: f64,
    /// Downward tilt of the optical axis (degrees), `[-20, 40]`. Default 10.
    pub pitch_down_deg: f64,
    /// Minimum distance (m) from the camera's floor point to any obstacle, `[0.1, 1]`. Default 0.3.
    pub clearance: f64,
    /// Cell side (m) of the planning grid, `[0.02, 0.2]`. Default 0.05.
    pub grid_resolution: f64,
    /// Turn a full circle at every viewpoint (so every wall of every room is seen). Default true.
    pub spin: bool,
    /// Visit the outdoor area. Default true.
    pub outdoor: bool,
}

impl Default for TrajectoryParams {
    fn default() -> Self {
        TrajectoryParams {
            rate_hz: 10.0,
            speed: 0.6,
            turn_rate: 0.7,
            camera_height: 0.9,
            pitch_down_deg: 10.0,
            clearance: 0.3,
            grid_resolution: 0.05,
            spin: true,
            outdoor: true,
        }
    }
}

impl TrajectoryParams {
    /// Checks the ranges documented on each field.
    pub fn validate(&self) -> Result<(), SimError> {
        let check = |name: &'static str, v: f64, lo: f64, hi: f64, open_lo: bool| {
            let ok = v.is_finite() && v <= hi && if open_lo { v > lo } else { v >= lo };
            if ok {
                Ok(())
            } else {
                Err(SimError::BadParameter {
                    name,
                    value: v,
                    reason: "out of the documented range",
                })
            }
        };
        check("rate_hz", self.rate_hz, 0.0, 60.0, true)?;
        check("speed", self.speed, 0.0, 1.5, true)?;
        check("turn_rate", self.turn_rate, 0.0, 2.0, true)?;
        check("camera_height", self.camera_height, 0.3, 1.5, false)?;
        check("pitch_down_deg", self.pitch_down_deg, -20.0, 40.0, false)?;
        check("clearance", self.clearance, 0.1, 1.0, false)?;
        check("grid_resolution", self.grid_resolution, 0.02, 0.2, false)?;
        Ok(())
    }
}

/// One camera pose of a trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPose {
    /// Time (s) from the start.
    pub t: f64,
    /// Camera pose (OpenCV camera axes, world z-up).
    pub world_from_camera: Isometry3<f64>,
    /// Room the camera is in.
    pub room: Option<RoomId>,
}

#[derive(Clone, Copy)]
struct Knot {
    t: f64,
    p: Point2<f64>,
    yaw: f64,
}

fn wrap(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let mut x = (a + std::f64::consts::PI) % tau;
    if x < 0.0 {
        x += tau;
    }
    x - std::f64::consts::PI
}

impl World {
    /// Viewpoints: per room the traversable cells farthest from obstacles (1 to 3 by room area).
    fn viewpoints(
        &self,
        grid: &crate::floor::FloorGrid,
        clear: &[f64],
        min_clear: f64,
    ) -> Vec<(RoomId, Vec<Point2<f64>>)> {
        let mut out = Vec::new();
        for room in &self.rooms {
            let c = room.footprint.center();
            let count = if room.footprint.area() > 26.0 {
                3
            } else if room.footprint.area() > 13.0 {
                2
            } else {
                1
            };
            let mut chosen: Vec<Point2<f64>> = Vec::new();
            for _ in 0..count {
                let mut best: Option<(f64, Point2<f64>)> = None;
                for j in 0..grid.height {
                    for i in 0..grid.width {
                        let k = j * grid.width + i;
                        if grid.room[k] != Some(room.id) || clear[k] < min_clear {
                            continue;
                        }
                        let p = grid.cell_center(i, j);
                        if chosen.iter().any(|q| (q - p).norm() < 2.0) {
                            continue;
                        }
                        // Prefer clearance, then closeness to the room centre.
                        let score = clear[k].min(1.2) - 0.05 * (p - c).norm();
                        if best.is_none_or(|(s, _)| score > s) {
                            best = Some((score, p));
                        }
                    }
                }
                if let Some((_, p)) = best {
                    chosen.push(p);
                }
            }
            out.push((room.id, chosen));
        }
        out
    }

    /// A camera path through every room and the outdoor area and back to the start (loop closure),
    /// at `camera_height` above the floor, moving at `speed` and turning at `turn_rate`, sampled at
    /// `rate_hz`. The robot turns in place towards each straight segment and then drives it; at every
    /// viewpoint it turns a full circle. The floor point under the camera always keeps at least
    /// `clearance` from every obstacle footprint (planned with Theta* on the ground-truth grid).
    pub fn trajectory(&self, params: &TrajectoryParams) -> Result<Vec<TrajectoryPose>, SimError> {
        params.validate()?;
        let grid = self.floor_grid(params.grid_resolution);
        let clear = grid.clearance();
        let mut free: Vec<bool> = clear.iter().map(|&c| c >= params.clearance).collect();
        // Keep only the connected free region with the most clearance-free cells of the hallway (or
        // of the first room): viewpoints elsewhere could not be reached.
        let anchor_room = self
            .rooms
            .iter()
            .find(|r| r.kind == RoomKind::Hallway)
            .or_else(|| self.rooms.first())
            .map(|r| r.id);
        let comp = components(&free, grid.width, grid.height);
        let mut votes: std::collections::BTreeMap<u32, usize> = std::collections::BTreeMap::new();
        for (k, c) in comp.iter().enumerate() {
            if *c != u32::MAX && grid.room[k] == anchor_room {
                *votes.entry(*c).or_insert(0) += 1;
            }
        }
        if let Some((&main, _)) = votes
            .iter()
            .max_by_key(|(c, n)| (**n, std::cmp::Reverse(**c)))
        {
            for (f, c) in free.iter_mut().zip(&comp) {
                *f = *f && *c == main;
            }
        }
        let clear: Vec<f64> = clear
            .iter()
            .zip(&free)
            .map(|(&c, &f)| if f { c } else { 0.0 })
            .collect();
        let vps = self.viewpoints(&grid, &clear, params.clearance);
        let vp_of = |id: RoomId| -> &[Point2<f64>] {
            vps.iter()
                .find(|(r, _)| *r == id)
                .map(|(_, v)| v.as_slice())
                .unwrap_or(&[])
        };
        // Visit order: hallway; north row west to east; south row east to west (outdoor area right
        // after the room its door opens from); back to the start.
        let hall = self.rooms.iter().find(|r| r.kind == RoomKind::Hallway);
        let mid_y = hall
            .map(|h| h.footprint.center().y)
            .unwrap_or(f64::NEG_INFINITY);
        let mut north: Vec<&crate::world::Room> = self
            .rooms
            .iter()
            .filter(|r| !r.outdoor && r.kind != RoomKind::Hallway && r.footprint.center().y > mid_y)
            .collect();
        let mut south: Vec<&crate::world::Room> = self
            .rooms
            .iter()
            .filter(|r| {
                !r.outdoor && r.kind != RoomKind::Hallway && r.footprint.center().y <= mid_y
            })
            .collect();
        north.sort_by(|a, b| a.footprint.x0.total_cmp(&b.footprint.x0));
        south.sort_by(|a, b| b.footprint.x0.total_cmp(&a.footprint.x0));
        let outdoor = self.rooms.iter().find(|r| r.outdoor);
        let host = outdoor.and_then(|o| {
            self.doorways.iter().find_map(|d| {
                if d.rooms.1 == o.id {
                    Some(d.rooms.0)
                } else if d.rooms.0 == o.id {
                    Some(d.rooms.1)
                } else {
                    None
                }
            })
        });
        let mut order: Vec<RoomId> = Vec::new();
        if let Some(h) = hall {
            order.push(h.id);
        }
        for r in north.iter().chain(south.iter()) {
            order.push(r.id);
            if let (true, Some(o)) = (params.outdoor && Some(r.id) == host, outdoor) {
                order.push(o.id);
                order.push(r.id);
            }
        }
        let mut targets: Vec<(Point2<f64>, bool, String)> = Vec::new();
        let mut seen_room: Vec<RoomId> = Vec::new();
        for id in &order {
            let vp = vp_of(*id);
            let name = self.room(*id).map(|r| r.name.clone()).unwrap_or_default();
            if vp.is_empty() {
                return Err(SimError::Unreachable {
                    from: "the floor".into(),
                    to: format!(
                        "any point of room {} ({name}) with the required clearance",
                        id.0
                    ),
                });
            }
            if seen_room.contains(id) {
                // Pass through a revisited room at its first viewpoint without turning.
                targets.push((vp[0], false, name));
                continue;
            }
            seen_room.push(*id);
            for &p in vp {
                targets.push((p, params.spin, name.clone()));
            }
        }
        let Some(&(start, _, _)) = targets.first() else {
            return Err(SimError::Unreachable {
                from: "nowhere".into(),
                to: "no rooms".into(),
            });
        };
        targets.push((start, false, "start".into()));
        let start_yaw = 0.0;
        let mut knots = vec![Knot {
            t: 0.0,
            p: start,
            yaw: start_yaw,
        }];
        let turn = |knots: &mut Vec<Knot>, to_yaw: f64| {
            let Some(&k) = knots.last() else { return };
            let d = wrap(to_yaw - k.yaw);
            if d.abs() > 1e-9 {
                knots.push(Knot {
                    t: k.t + d.abs() / params.turn_rate,
                    p: k.p,
                    yaw: k.yaw + d,
                });
            }
        };
        let mut cur = start;
        for (idx, (target, spin, name)) in targets.iter().enumerate() {
            if idx > 0 {
                let path =
                    shortest_path_on_grid(&free, grid.width, grid.height, &grid, cur, *target)
                        .ok_or_else(|| SimError::Unreachable {
                            from: format!("({:.2}, {:.2})", cur.x, cur.y),
                            to: format!("({:.2}, {:.2}) in {name}", target.x, target.y),
                        })?;
                for w in path.windows(2) {
                    let d = w[1] - w[0];
                    let len = d.norm();
                    if len < 1e-9 {
                        continue;
                    }
                    turn(&mut knots, d.y.atan2(d.x));
                    let Some(&k) = knots.last() else { break };
                    knots.push(Knot {
                        t: k.t + len / params.speed,
                        p: w[1],
                        yaw: k.yaw,
                    });
                }
                cur = *target;
            }
            if *spin {
                let Some(&k) = knots.last() else { break };
                let full = std::f64::consts::TAU;
                knots.push(Knot {
                    t: k.t + full / params.turn_rate,
                    p: k.p,
                    yaw: k.yaw + full,
                });
            }
        }
        // Face the start heading again: the last frames repeat the first view (a loop closure).
        let Some(&last) = knots.last() else {
            return Ok(Vec::new());
        };
        let d = wrap(start_yaw - last.yaw);
        if d.abs() > 1e-9 {
            knots.push(Knot {
                t: last.t + d.abs() / params.turn_rate,
                p: last.p,
                yaw: last.yaw + d,
            });
        }
        // Sample uniformly in time.
        let dt = 1.0 / params.rate_hz;
        let end = knots.last().map(|k| k.t).unwrap_or(0.0);
        let n = (end / dt).floor() as usize + 1;
        let pitch = params.pitch_down_deg.to_radians();
        let mut out = Vec::with_capacity(n + 1);
        let mut seg = 0usize;
        for i in 0..n {
            let t = i as f64 * dt;
            while seg + 1 < knots.len() - 1 && knots[seg + 1].t < t {
                seg += 1;
            }
            let (a, b) = if knots.len() == 1 {
                (knots[0], knots[0])
            } else {
                (knots[seg], knots[seg + 1])
            };
            let s = if b.t > a.t {
                ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let p = a.p + (b.p - a.p) * s;
            let yaw = a.yaw + (b.yaw - a.yaw) * s;
            let z = self.floor_height(p.x, p.y).unwrap_or(0.0) + params.camera_height;
            out.push(TrajectoryPose {
                t,
                world_from_camera: camera_pose(Point3::new(p.x, p.y, z), wrap(yaw), pitch),
                room: self.room_at(p.x, p.y),
            });
        }
        // Make sure the exact final knot is included.
        if let Some(k) = knots.last().filter(|_| end - (n - 1) as f64 * dt > 1e-9) {
            {
                let z = self.floor_height(k.p.x, k.p.y).unwrap_or(0.0) + params.camera_height;
                out.push(TrajectoryPose {
                    t: n as f64 * dt,
                    world_from_camera: camera_pose(
                        Point3::new(k.p.x, k.p.y, z),
                        wrap(k.yaw),
                        pitch,
                    ),
                    room: self.room_at(k.p.x, k.p.y),
                });
            }
        }
        Ok(out)
    }
}

/// 4-connected components of `free` cells (`u32::MAX` for blocked cells).
fn components(free: &[bool], w: usize, h: usize) -> Vec<u32> {
    let mut label = vec![u32::MAX; w * h];
    let mut next = 0u32;
    let mut stack = Vec::new();
    for s in 0..w * h {
        if !free[s] || label[s] != u32::MAX {
            continue;
        }
        label[s] = next;
        stack.push(s);
        while let Some(c) = stack.pop() {
            let (x, y) = (c % w, c / w);
            let mut visit = |n: usize| {
                if free[n] && label[n] == u32::MAX {
                    label[n] = next;
                    stack.push(n);
                }
            };
            if x > 0 {
                visit(c - 1);
            }
            if x + 1 < w {
                visit(c + 1);
            }
            if y > 0 {
                visit(c - w);
            }
            if y + 1 < h {
                visit(c + w);
            }
        }
        next += 1;
    }
    label
}
