//! Ground-truth export: Clio YAML round trip, TUM round trip, room point sets, PNGs, atomic writes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use sim::export::{
    ClioTasks, clio_tasks, read_clio_tasks, read_tum, room_points, write_clio_tasks,
    write_depth_png_mm, write_label_png, write_rgb_png, write_room_points, write_topdown_png,
    write_traversable_png, write_tum,
};
use sim::{Intrinsics, OrientedBox, SimError, TrajectoryParams, World, WorldParams, render};

#[test]
fn exported_yaml_parses_back_to_the_same_boxes() {
    let w = World::generate(&WorldParams::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tasks_apartment.yaml");
    let tasks = clio_tasks(&w);
    write_clio_tasks(&path, &tasks).unwrap();
    let back: ClioTasks = read_clio_tasks(&path).unwrap();
    assert_eq!(back, tasks);
    assert_eq!(back["keyboard"].len(), 5);
    assert_eq!(back["washer"].len(), 45);
    assert_eq!(back["knob"].len(), 4);
    assert_eq!(back["stove"].len(), 1);
    // And to the same oriented boxes as the world's objects.
    for o in w.objects() {
        let i = w
            .objects_of_class(&o.label)
            .position(|x| x.id == o.id)
            .unwrap();
        let b = OrientedBox::from(&back[&o.label][i]);
        assert!((b.center - o.obb.center).norm() < 1e-12);
        assert!((b.extents - o.obb.extents).norm() < 1e-12);
        assert!(b.rotation.angle_to(&o.obb.rotation) < 1e-9);
    }
    // The file looks like Clio's: query -> list of {center, extents, rotation {w, x, y, z}}.
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("keyboard:"));
    assert!(text.contains("center:") && text.contains("extents:") && text.contains("rotation:"));
    // No temporary files left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    // Malformed input is a typed error.
    std::fs::write(&path, "stove: [{center: [1, 2], extents: 3}]").unwrap();
    assert!(matches!(read_clio_tasks(&path), Err(SimError::Yaml(_))));
    assert!(matches!(
        read_clio_tasks(&dir.path().join("missing.yaml")),
        Err(SimError::Io { .. })
    ));
}

#[test]
fn tum_rooms_and_images_are_written() {
    let w = World::generate(&WorldParams::default()).unwrap();
    let traj = w.trajectory(&TrajectoryParams::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("trajectory.tum");
    write_tum(&p, &traj).unwrap();
    let back = read_tum(&p).unwrap();
    assert_eq!(back.len(), traj.len());
    for ((t, pose), q) in back.iter().zip(&traj) {
        assert!((t - q.t).abs() < 1e-6);
        assert!((pose.translation.vector - q.world_from_camera.translation.vector).norm() < 1e-8);
        assert!(pose.rotation.angle_to(&q.world_from_camera.rotation) < 1e-7);
    }
    std::fs::write(&p, "0 1 2 3\n").unwrap();
    assert!(matches!(read_tum(&p), Err(SimError::Parse { .. })));

    let rooms = room_points(&w, 0.05);
    assert_eq!(rooms.len(), w.rooms().len());
    for (r, gt) in rooms.iter().zip(w.rooms()) {
        assert_eq!(r.label, gt.name);
        let expect = gt.footprint.area() / 0.0025;
        assert!((r.points.len() as f64 - expect).abs() < 0.1 * expect + 200.0);
        assert!(
            r.points
                .iter()
                .all(|p| gt.footprint.grow(1e-9).contains(p[0], p[1]))
        );
    }
    write_room_points(&dir.path().join("rooms.json"), &rooms).unwrap();
    let text = std::fs::read_to_string(dir.path().join("rooms.json")).unwrap();
    let parsed: Vec<sim::export::RoomPoints> = serde_json::from_str(&text).unwrap();
    // serde_json's default float parsing may differ in the last ulp: compare with a tolerance.
    assert_eq!(parsed.len(), rooms.len());
    for (a, b) in parsed.iter().zip(&rooms) {
        assert!(a.label == b.label && a.id == b.id && a.points.len() == b.points.len());
        let worst = a
            .points
            .iter()
            .zip(&b.points)
            .flat_map(|(p, q)| (0..3).map(move |i| (p[i] - q[i]).abs()))
            .fold(0.0, f64::max);
        assert!(worst < 1e-12, "room {} differs by {worst}", a.label);
    }

    let grid = w.floor_grid(0.05);
    write_traversable_png(&dir.path().join("trav.png"), &grid).unwrap();
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(dir.path().join("trav.png")).unwrap(),
    ));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(
        (info.width as usize, info.height as usize),
        (grid.width, grid.height)
    );
    let white = buf[..info.buffer_size()]
        .iter()
        .filter(|&&b| b == 255)
        .count();
    assert_eq!(white, grid.traversable.iter().filter(|&&t| t).count());
    assert!(dir.path().join("trav.png.json").exists());

    let k = Intrinsics::default().scaled(0.5);
    let f = render(&w, &k, &traj[0].world_from_camera);
    write_rgb_png(&dir.path().join("rgb.png"), &f).unwrap();
    write_depth_png_mm(&dir.path().join("depth.png"), &f).unwrap();
    write_label_png(&dir.path().join("labels.png"), &f).unwrap();
    write_topdown_png(&dir.path().join("map.png"), &w, 0.05, &traj).unwrap();
    // 16-bit depth in millimetres.
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(dir.path().join("depth.png")).unwrap(),
    ));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
    let i = f.depth.iter().position(|d| d.is_finite()).unwrap();
    let mm = u16::from_be_bytes([buf[2 * i], buf[2 * i + 1]]);
    assert!((mm as f64 - f.depth[i] as f64 * 1000.0).abs() <= 0.5);
}
