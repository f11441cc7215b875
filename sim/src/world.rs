//! The world: parameters, rooms, doorways, objects, and ground-truth queries.

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::floor::FootprintIndex;
use crate::geometry::{Footprint, OrientedBox, Primitive, Rect};
use crate::ids::{ClassId, InstanceId, RoomId};
use crate::render::Scene;

/// Height (m) of indoor floors and of the outdoor area's paving. World is z-up.
pub const FLOOR_Z: f64 = 0.0;
/// Height (m) of the terrain (grass or verge) outside every room: 3 cm below the floors.
pub const TERRAIN_Z: f64 = -0.03;
/// Thickness (m) of one wall skin; a wall between two rooms is two skins (0.1 m).
pub const WALL_SKIN: f64 = 0.05;
/// Height (m) of door openings.
pub const DOOR_HEIGHT: f64 = 2.1;
/// Largest supported indoor room count (hallway included).
pub const MAX_ROOMS: usize = 12;

/// What lies outside the building's door.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outdoor {
    /// A paved patio bounded by hedges, with grass around it.
    Patio,
    /// An asphalt parking lot with painted bays and cars, bounded by curbs.
    ParkingLot,
    /// No outdoor area (no outside door).
    None,
}

/// Parameters of the procedural world. `Default` is the built-in apartment (kitchen, living room, two
/// bedrooms, bathroom, hallway, and a patio through the living room's door).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldParams {
    /// Seed of every random choice (room sizes, door positions, furniture placement, clutter).
    pub seed: u64,
    /// Number of indoor rooms including the hallway (1..=12). Kinds in order: hallway, kitchen, living
    /// room, bedroom, bathroom, bedroom, office, dining room, bedroom, bathroom, office, bedroom; a single
    /// room is a living room.
    pub room_count: usize,
    /// Multiplier of all room widths and depths (0.7..=3). Furniture keeps its size.
    pub scale: f64,
    /// Amount of extra small objects on surfaces and plants on floors (0..=1).
    pub clutter: f64,
    /// The outdoor area.
    pub outdoor: Outdoor,
    /// Ceiling height (m), 2.2..=4.
    pub wall_height: f64,
    /// Width (m) of doorways, 0.8..=1.6.
    pub door_width: f64,
}

impl Default for WorldParams {
    fn default() -> Self {
        WorldParams {
            seed: 0,
            room_count: 6,
            scale: 1.0,
            clutter: 0.5,
            outdoor: Outdoor::Patio,
            wall_height: 2.6,
            door_width: 1.0,
        }
    }
}

impl WorldParams {
    /// Checks every parameter; the error names the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.room_count == 0 {
            return Err(SimError::ZeroRooms);
        }
        if self.room_count > MAX_ROOMS {
            return Err(SimError::TooManyRooms {
                got: self.room_count,
                max: MAX_ROOMS,
            });
        }
        let check = |name: &'static str, v: f64, lo: f64, hi: f64, reason: &'static str| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(SimError::BadParameter {
                    name,
                    value: v,
                    reason,
                })
            }
        };
        check(
            "scale",
            self.scale,
            0.7,
            3.0,
            "must be finite and in [0.7, 3]",
        )?;
        check("clutter", self.clutter, 0.0, 1.0, "must be in [0, 1]")?;
        check(
            "wall_height",
            self.wall_height,
            2.2,
            4.0,
            "must be in [2.2, 4] m",
        )?;
        check(
            "door_width",
            self.door_width,
            0.8,
            1.6,
            "must be in [0.8, 1.6] m",
        )?;
        Ok(())
    }
}

/// Room types.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum RoomKind {
    /// Kitchen.
    Kitchen,
    /// Living room.
    LivingRoom,
    /// Bedroom.
    Bedroom,
    /// Bathroom.
    Bathroom,
    /// Hallway.
    Hallway,
    /// Office.
    Office,
    /// Dining room.
    DiningRoom,
    /// Outdoor patio.
    Patio,
    /// Outdoor parking lot.
    ParkingLot,
}

impl RoomKind {
    /// The label used in ground truth and queries ("kitchen", "living room", ...).
    pub fn label(self) -> &'static str {
        match self {
            RoomKind::Kitchen => "kitchen",
            RoomKind::LivingRoom => "living room",
            RoomKind::Bedroom => "bedroom",
            RoomKind::Bathroom => "bathroom",
            RoomKind::Hallway => "hallway",
            RoomKind::Office => "office",
            RoomKind::DiningRoom => "dining room",
            RoomKind::Patio => "patio",
            RoomKind::ParkingLot => "parking lot",
        }
    }
    /// Whether the area is outdoors.
    pub fn is_outdoor(self) -> bool {
        matches!(self, RoomKind::Patio | RoomKind::ParkingLot)
    }
}

/// A room or outdoor area.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Room {
    /// Id (1-based).
    pub id: RoomId,
    /// Type.
    pub kind: RoomKind,
    /// Label, `kind.label()` ("kitchen", "bedroom", ...). Two bedrooms share the name.
    pub name: String,
    /// Floor footprint: the rectangle between wall centre lines (walls take [`WALL_SKIN`] inside it).
    pub footprint: Rect,
    /// Floor height (m).
    pub floor_z: f64,
    /// Outdoors (no walls or ceiling).
    pub outdoor: bool,
}

/// An opening joining two rooms (or a room and the outdoor area).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Doorway {
    /// Centre of the opening on the floor (on the wall centre line).
    pub center: Point2<f64>,
    /// Width (m).
    pub width: f64,
    /// Whether the wall runs along x (opening spans x) or along y.
    pub along_x: bool,
    /// The two rooms it joins.
    pub rooms: (RoomId, RoomId),
}

/// A labelled object instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Object {
    /// Instance id (1-based).
    pub id: InstanceId,
    /// Class id.
    pub class: ClassId,
    /// Class label ("keyboard", "knob", ...).
    pub label: String,
    /// The object this is a part of (a knob of a stove, a washer of the heart).
    pub part_of: Option<InstanceId>,
    /// Direct parts.
    pub parts: Vec<InstanceId>,
    /// Room containing the object's centre.
    pub room: Option<RoomId>,
    /// Oriented-box ground truth (encloses the object's primitives and all its parts).
    pub obb: OrientedBox,
    /// Indices into `world.primitives()` of the object's own geometry (not its parts').
    pub primitives: Vec<usize>,
    /// Whether the object stands on the floor and removes its footprint from the traversable area
    /// (tables remove the free space under their top too).
    pub blocks_floor: bool,
}

/// A generated world. Immutable; build it with [`World::generate`].
#[derive(Clone, Debug)]
pub struct World {
    pub(crate) params: WorldParams,
    pub(crate) rooms: Vec<Room>,
    pub(crate) doorways: Vec<Doorway>,
    pub(crate) objects: Vec<Object>,
    pub(crate) classes: Vec<String>,
    pub(crate) primitives: Vec<Primitive>,
    pub(crate) obstacles: Vec<Footprint>,
    pub(crate) obstacle_index: FootprintIndex,
    pub(crate) bounds: Rect,
    pub(crate) terrain: Rect,
    pub(crate) scene: Scene,
}

impl PartialEq for World {
    fn eq(&self, o: &Self) -> bool {
        self.params == o.params
            && self.rooms == o.rooms
            && self.doorways == o.doorways
            && self.objects == o.objects
            && self.classes == o.classes
            && self.primitives == o.primitives
            && self.obstacles == o.obstacles
    }
}

impl World {
    /// Generates the world for `params` (deterministic: same params, same world bit for bit).
    pub fn generate(params: &WorldParams) -> Result<World, SimError> {
        crate::generate::generate(params)
    }

    /// The parameters this world was made from.
    pub fn params(&self) -> &WorldParams {
        &self.params
    }
    /// All rooms; `rooms()[k-1].id == RoomId(k)`. Outdoor areas are rooms with `outdoor == true`.
    pub fn rooms(&self) -> &[Room] {
        &self.rooms
    }
    /// Room by id.
    pub fn room(&self, id: RoomId) -> Option<&Room> {
        self.rooms.get(id.index())
    }
    /// All doorways.
    pub fn doorways(&self) -> &[Doorway] {
        &self.doorways
    }
    /// All labelled objects (parts included); `objects()[k-1].id == InstanceId(k)`.
    pub fn objects(&self) -> &[Object] {
        &self.objects
    }
    /// Object by id.
    pub fn object(&self, id: InstanceId) -> Option<&Object> {
        self.objects.get(id.index())
    }
    /// Class labels; `classes()[k-1]` is the label of `ClassId(k)`.
    pub fn classes(&self) -> &[String] {
        &self.classes
    }
    /// Label of a class.
    pub fn class_name(&self, id: ClassId) -> Option<&str> {
        self.classes.get(id.index()).map(String::as_str)
    }
    /// Class id of a label (exact match).
    pub fn class_id(&self, label: &str) -> Option<ClassId> {
        self.classes
            .iter()
            .position(|c| c == label)
            .map(|i| ClassId(i as u16 + 1))
    }
    /// Objects of a class.
    pub fn objects_of_class<'a>(&'a self, label: &'a str) -> impl Iterator<Item = &'a Object> + 'a {
        self.objects.iter().filter(move |o| o.label == label)
    }
    /// Every primitive (structure, scenery and objects).
    pub fn primitives(&self) -> &[Primitive] {
        &self.primitives
    }
    /// Floor-plane footprints of every obstacle (wall skins, hedges, floor-standing objects).
    pub fn obstacles(&self) -> &[Footprint] {
        &self.obstacles
    }
    /// Rectangle containing every room (the area a floor grid covers).
    pub fn bounds(&self) -> Rect {
        self.bounds
    }
    /// Rectangle of the terrain around the building.
    pub fn terrain(&self) -> Rect {
        self.terrain
    }

    /// Room (or outdoor area) whose footprint contains `(x, y)`; the first in id order on a shared
    /// boundary line.
    pub fn room_at(&self, x: f64, y: f64) -> Option<RoomId> {
        self.rooms
            .iter()
            .find(|r| r.footprint.contains(x, y))
            .map(|r| r.id)
    }

    /// Height of the floor or terrain at `(x, y)`: [`FLOOR_Z`] in rooms, [`TERRAIN_Z`] on the terrain,
    /// `None` beyond it.
    pub fn floor_height(&self, x: f64, y: f64) -> Option<f64> {
        if let Some(r) = self.room_at(x, y) {
            return self.room(r).map(|r| r.floor_z);
        }
        if self.terrain.contains(x, y) {
            Some(TERRAIN_Z)
        } else {
            None
        }
    }

    /// Ground-truth traversability of the floor point `(x, y)` for a point robot (radius 0):
    /// inside some room or outdoor area and outside every obstacle footprint. Footprints of tables, beds,
    /// desks and counters include the free space under their tops, which a robot cannot use; doorways
    /// are traversable (no wall skin there).
    pub fn is_traversable(&self, x: f64, y: f64) -> bool {
        self.room_at(x, y).is_some() && !self.obstacle_index.hits(&self.obstacles, x, y)
    }

    /// Whether a 3-D point lies inside any solid primitive (walls, furniture, objects, floors).
    pub fn point_in_solid(&self, p: &Point3<f64>) -> bool {
        self.primitives.iter().any(|q| q.contains(p))
    }

    /// Rooms whose floor the robot can stand on (indoor rooms and outdoor areas).
    pub fn indoor_rooms(&self) -> impl Iterator<Item = &Room> {
        self.rooms.iter().filter(|r| !r.outdoor)
    }
}
