//! Ground truth of generated worlds: content, determinism, typed errors, traversability, paths.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::{Point2, Point3};
use proptest::prelude::*;
use sim::{Intrinsics, Outdoor, RoomKind, SimError, Surface, World, WorldParams};

fn default_world() -> World {
    World::generate(&WorldParams::default()).unwrap()
}

#[test]
fn default_world_has_the_required_rooms_and_objects() {
    let w = default_world();
    let kinds: Vec<RoomKind> = w.rooms().iter().map(|r| r.kind).collect();
    for k in [
        RoomKind::Kitchen,
        RoomKind::LivingRoom,
        RoomKind::Bathroom,
        RoomKind::Hallway,
        RoomKind::Patio,
    ] {
        assert!(kinds.contains(&k), "missing {k:?}");
    }
    assert_eq!(kinds.iter().filter(|&&k| k == RoomKind::Bedroom).count(), 2);
    assert!(w.indoor_rooms().count() >= 6);
    assert!(w.objects().len() >= 40, "{} objects", w.objects().len());
    assert_eq!(w.objects_of_class("keyboard").count(), 5);
    assert!(w.objects_of_class("chair").count() >= 4);
    // Granularity pairs.
    let stove = w.objects_of_class("stove").next().expect("a stove");
    let knobs: Vec<_> = w.objects_of_class("knob").collect();
    assert_eq!(knobs.len(), 4);
    assert!(knobs.iter().all(|k| k.part_of == Some(stove.id)));
    assert_eq!(stove.parts.len(), 4);
    let heart = w.objects_of_class("heart").next().expect("a heart");
    let washers: Vec<_> = w.objects_of_class("washer").collect();
    assert_eq!(washers.len(), 45);
    assert!(washers.iter().all(|x| x.part_of == Some(heart.id)));
    // Ids index the tables.
    for (i, o) in w.objects().iter().enumerate() {
        assert_eq!(o.id.index(), i);
        assert_eq!(w.class_name(o.class), Some(o.label.as_str()));
    }
    for (i, r) in w.rooms().iter().enumerate() {
        assert_eq!(r.id.index(), i);
        assert_eq!(r.name, r.kind.label());
    }
    // The outdoor ground looks different from every indoor floor.
    let outdoor = w.rooms().iter().find(|r| r.outdoor).unwrap();
    let floor_mat = |id| {
        w.primitives()
            .iter()
            .find(|p| p.surface == Surface::Floor(Some(id)))
            .map(|p| p.material)
            .unwrap()
    };
    let out_mat = floor_mat(outdoor.id);
    for r in w.indoor_rooms() {
        assert_ne!(floor_mat(r.id), out_mat);
    }
}

#[test]
fn boxes_enclose_their_geometry_and_rotations_are_unit() {
    let w = default_world();
    for o in w.objects() {
        assert!((o.obb.rotation.quaternion().norm() - 1.0).abs() < 1e-12);
        let grown = sim::OrientedBox {
            extents: o.obb.extents.add_scalar(1e-6),
            ..o.obb
        };
        for &k in &o.primitives {
            for c in w.primitives()[k].corners() {
                assert!(grown.contains(&c), "{} {:?}", o.label, o.id);
            }
        }
        for part in &o.parts {
            let p = w.object(*part).unwrap();
            for c in p.obb.corners() {
                assert!(grown.contains(&c), "parent {} must enclose part", o.label);
            }
        }
        assert!(o.obb.volume() > 0.0);
    }
}

#[test]
fn same_seed_same_world_other_seed_other_world() {
    let a = default_world();
    let b = default_world();
    assert!(a == b);
    let c = World::generate(&WorldParams {
        seed: 7,
        ..WorldParams::default()
    })
    .unwrap();
    assert!(a != c);
}

#[test]
fn bad_parameters_give_typed_errors() {
    let p = |f: fn(&mut WorldParams)| {
        let mut x = WorldParams::default();
        f(&mut x);
        World::generate(&x).err()
    };
    assert!(matches!(p(|x| x.room_count = 0), Some(SimError::ZeroRooms)));
    assert!(matches!(
        p(|x| x.room_count = 99),
        Some(SimError::TooManyRooms { .. })
    ));
    assert!(matches!(
        p(|x| x.scale = -1.0),
        Some(SimError::BadParameter { name: "scale", .. })
    ));
    assert!(matches!(
        p(|x| x.scale = f64::NAN),
        Some(SimError::BadParameter { name: "scale", .. })
    ));
    assert!(matches!(
        p(|x| x.clutter = 2.0),
        Some(SimError::BadParameter {
            name: "clutter",
            ..
        })
    ));
    assert!(matches!(
        p(|x| x.door_width = -0.5),
        Some(SimError::BadParameter { .. })
    ));
    for fov in [30.0, 59.9, 90.1, 120.0, f64::NAN] {
        assert!(matches!(
            Intrinsics::from_hfov(518, 294, fov),
            Err(SimError::FovOutOfRange { .. })
        ));
    }
    assert!(Intrinsics::new(0, 10, 100.0, 100.0, 0.0, 0.0).is_err());
    assert!(Intrinsics::new(10, 10, -1.0, 100.0, 0.0, 0.0).is_err());
    let k = Intrinsics::default();
    assert!((60.0..=90.0).contains(&k.hfov_deg()));
    assert_eq!((k.width, k.height), (518, 294));
}

#[test]
fn traversability_under_overhangs_doorways_and_walls() {
    let w = default_world();
    // Free but unusable space under tables, desks, beds and counters.
    for label in ["dining table", "desk", "bed", "counter", "coffee table"] {
        let mut found = false;
        for o in w.objects_of_class(label) {
            let c = o.obb.center;
            // Find a floor point under the object with no solid at 5 cm above the floor.
            let half = o.obb.extents * 0.45;
            for (sx, sy) in [
                (0.0, 0.0),
                (0.9, 0.9),
                (-0.9, 0.9),
                (0.9, -0.9),
                (-0.9, -0.9),
                (0.0, 0.9),
            ] {
                let p = c + o.obb.rotation * nalgebra::Vector3::new(sx * half.x, sy * half.y, 0.0);
                let low = Point3::new(p.x, p.y, 0.05);
                assert!(!w.is_traversable(p.x, p.y), "{label} footprint must block");
                if !w.point_in_solid(&low) {
                    found = true;
                }
            }
        }
        assert!(found, "no free space under any {label}");
    }
    for d in w.doorways() {
        assert!(w.is_traversable(d.center.x, d.center.y), "doorway {d:?}");
    }
    // Inside a wall skin is not traversable; points outside all rooms are not either.
    let hall = w
        .rooms()
        .iter()
        .find(|r| r.kind == RoomKind::Hallway)
        .unwrap();
    let f = hall.footprint;
    assert!(!w.is_traversable(f.x0 + 0.02, f.center().y));
    assert!(!w.is_traversable(-5.0, -20.0));
    assert!(w.room_at(-5.0, -20.0).is_none());
    assert_eq!(w.floor_height(-5.0, -20.0), Some(sim::world::TERRAIN_Z));
    assert_eq!(w.floor_height(f.center().x, f.center().y), Some(0.0));
    let area = w.traversable_area();
    let rooms: f64 = w.rooms().iter().map(|r| r.footprint.area()).sum();
    assert!(area > 0.5 * rooms && area < rooms, "area {area} of {rooms}");
    let g = w.floor_grid(0.1);
    assert!((g.traversable_area() - area).abs() < 0.05 * area);
}

#[test]
fn shortest_floor_path_is_euclidean_in_the_open_and_longer_through_doors() {
    let w = default_world();
    let hall = w
        .rooms()
        .iter()
        .find(|r| r.kind == RoomKind::Hallway)
        .unwrap();
    let y = hall.footprint.center().y;
    let a = Point2::new(hall.footprint.x0 + 1.5, y);
    let b = Point2::new(hall.footprint.x1 - 1.5, y);
    // Avoid the plant/shoe rack near the ends: both are traversable points.
    assert!(w.is_traversable(a.x, a.y) && w.is_traversable(b.x, b.y));
    let l = w.shortest_floor_path(a, b, 0.05).unwrap();
    let e = (b - a).norm();
    assert!((l - e).abs() < 0.01 * e, "straight corridor: {l} vs {e}");
    // A diagonal in the hallway: any-angle paths have no 8-connectivity bias.
    let c = Point2::new(a.x, y - 0.4);
    let d = Point2::new(b.x, y + 0.4);
    let l = w.shortest_floor_path(c, d, 0.05).unwrap();
    assert!((l - (d - c).norm()).abs() < 0.01 * (d - c).norm());
    // From a bedroom to the kitchen: through two doorways, longer than the straight line.
    let bed = w
        .rooms()
        .iter()
        .find(|r| r.kind == RoomKind::Bedroom)
        .unwrap();
    let kit = w
        .rooms()
        .iter()
        .find(|r| r.kind == RoomKind::Kitchen)
        .unwrap();
    let grid = w.floor_grid(0.05);
    let pick = |r: &sim::Room| {
        grid.traversable_points()
            .into_iter()
            .filter(|p| w.room_at(p.x, p.y) == Some(r.id))
            .min_by(|p, q| {
                (p - r.footprint.center())
                    .norm()
                    .total_cmp(&(q - r.footprint.center()).norm())
            })
            .unwrap()
    };
    let (p, q) = (pick(bed), pick(kit));
    let l = w.shortest_floor_path(p, q, 0.05).unwrap();
    assert!(l > (q - p).norm() * 1.05);
    // Symmetric, and None from inside furniture.
    let l2 = w.shortest_floor_path(q, p, 0.05).unwrap();
    assert!((l - l2).abs() < 0.05);
    let table = w
        .objects_of_class("dining table")
        .next()
        .unwrap()
        .obb
        .center;
    assert!(
        w.shortest_floor_path(p, Point2::new(table.x, table.y), 0.05)
            .is_none()
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// Any valid parameters generate a world whose rooms do not overlap and whose objects lie in
    /// the terrain; the same parameters give the same world.
    #[test]
    fn random_parameters_generate_valid_worlds(
        seed in 0u64..10_000,
        rooms in 1usize..=12,
        scale in 0.7f64..2.0,
        clutter in 0.0f64..1.0,
        outdoor in 0usize..3,
    ) {
        let p = WorldParams {
            seed,
            room_count: rooms,
            scale,
            clutter,
            outdoor: [Outdoor::Patio, Outdoor::ParkingLot, Outdoor::None][outdoor],
            ..WorldParams::default()
        };
        let w = World::generate(&p).unwrap();
        prop_assert_eq!(w.indoor_rooms().count(), rooms);
        for a in w.rooms() {
            for b in w.rooms() {
                if a.id < b.id {
                    prop_assert!(!a.footprint.overlaps(&b.footprint.grow(-1e-6)));
                }
            }
        }
        for o in w.objects() {
            prop_assert!(w.terrain().contains(o.obb.center.x, o.obb.center.y));
        }
        prop_assert!(w.traversable_area() > 0.0);
        prop_assert!(World::generate(&p).unwrap() == w);
    }
}
