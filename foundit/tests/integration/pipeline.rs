//! The pipeline on the start of the simulated trajectory: SL(4) chaining of GFM-oracle submaps,
//! the visual memory with the segmenter oracle in the loop, places and per-place vMF statistics,
//! all checked against the simulator's ground truth.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

use std::collections::BTreeMap;

use foundit::geometry::{rmse, umeyama};
use foundit::sim_source::{PoseBook, SimRun, SimSegmenter, SimTextEncoder};
use foundit::{Anchoring, Config, Mapper};
use nalgebra::Point3;
use sim::{
    EncoderOracle, EncoderOracleParams, GfmOracle, GfmParams, HashingEmbedder, Intrinsics,
    LabelEmbedder, SegmenterOracle, SegmenterParams, TrajectoryParams, World, WorldParams,
};

#[test]
fn maps_the_first_rooms_against_ground_truth() {
    let world = World::generate(&WorldParams::default()).unwrap();
    let traj = TrajectoryParams::default();
    let all = world.trajectory(&traj).unwrap();
    // About 40 s of the robot's path: ~6 submaps.
    let poses = &all[..400];
    let k = Intrinsics::default();
    let labels = HashingEmbedder::new(HashingEmbedder::DEFAULT_DIM).unwrap();
    let gfm = GfmOracle::new(GfmParams::default()).unwrap();
    let encoder = EncoderOracle::new(labels.clone(), EncoderOracleParams::default());
    let mut config = Config::default();
    config.mapping.camera_height_m = traj.camera_height;
    let dir = tempfile::tempdir().unwrap();
    let mut mapper = Mapper::create(
        config.clone(),
        Anchoring::Projective,
        dir.path(),
        labels.dim(),
    )
    .unwrap();
    let book = PoseBook::default();
    let run = SimRun {
        world: &world,
        intrinsics: k,
        poses,
        gfm: Some(&gfm),
        encoder: &encoder,
        pose_book: book.clone(),
    };
    let stats = run.run(&mut mapper, |_, _| {}).unwrap();
    assert!(stats.submaps >= 3, "{stats:?}");
    assert_eq!(mapper.submap_count(), stats.submaps);
    assert_eq!(mapper.memory().store().len(), mapper.keyframes().len());

    // Trajectory: the SL(4) chain with a metric, gravity-aligned anchor is close to the truth after
    // a similarity alignment (ATE < 0.15 m), and the anchor got the scale within 10 %.
    let (mut est, mut gt) = (Vec::new(), Vec::new());
    for kf in mapper.keyframes() {
        let p = kf.gt_pose.unwrap();
        est.push(mapper.camera_centre(kf).unwrap());
        gt.push(Point3::new(p[0], p[1], p[2]));
    }
    let align = umeyama(&est, &gt, true).unwrap();
    let moved: Vec<Point3<f64>> = est.iter().map(|p| align.apply(p)).collect();
    let ate = rmse(&moved, &gt);
    assert!(ate < 0.15, "ATE {ate}");
    assert!((align.scale - 1.0).abs() < 0.1, "scale {}", align.scale);
    // Gravity: the map's z axis is the world's up (within 5 degrees).
    let up = align.rotation * nalgebra::Vector3::z();
    assert!(up.z > 5f64.to_radians().cos(), "up {up:?}");

    // Places: some exist, on traversable floor in the ground-truth world.
    let places = mapper.places();
    assert!(places.len() > 20, "{} places", places.len());
    let on_floor = places
        .places()
        .filter(|p| {
            let c = align.apply(&p.centre);
            world.is_traversable(c.x, c.y) || world.floor_height(c.x, c.y).is_some()
        })
        .count();
    assert!(
        on_floor as f64 >= 0.95 * places.len() as f64,
        "{on_floor}/{}",
        places.len()
    );

    // Per-place vMF statistics: one per node slot, finite kappa, unit means where observed.
    let stats = mapper.place_stats().unwrap();
    use petgraph::visit::NodeIndexable;
    assert_eq!(stats.len(), places.graph().node_bound());
    let observed: Vec<_> = stats.iter().filter(|s| s.kappa > 0.0).collect();
    assert!(observed.len() > 20);
    for s in observed {
        assert!(s.kappa.is_finite());
        let n: f32 = s.mean.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((n - 1.0).abs() < 1e-4);
    }

    // Objects: the instance seen in most keyframe pixels is found where it is.
    let mut pixels: BTreeMap<u32, usize> = BTreeMap::new();
    for kf in mapper.keyframes() {
        let f = sim::render(&world, &k, &all[kf.frame_index].world_from_camera);
        for &i in &f.instance {
            if i != 0 {
                *pixels.entry(i).or_default() += 1;
            }
        }
    }
    let (&best, _) = pixels.iter().max_by_key(|(_, n)| **n).unwrap();
    let object = world.object(sim::InstanceId(best)).unwrap().clone();
    let text = SimTextEncoder(&encoder);
    let seg = SimSegmenter {
        world: &world,
        intrinsics: k,
        oracle: SegmenterOracle::new(labels.clone(), SegmenterParams::default()),
        poses: book,
    };
    let out = mapper.query_objects(&object.label, &text, &seg).unwrap();
    let found = out.result.instances();
    assert!(!found.is_empty(), "'{}' should be found", object.label);
    let nearest = found
        .iter()
        .map(|o| (align.apply(&o.bbox.center) - object.obb.center).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(
        nearest < 0.5,
        "'{}' found {nearest} m from its true centre",
        object.label
    );
    // A second ask is a cache hit with the same answer.
    let again = mapper.query_objects(&object.label, &text, &seg).unwrap();
    assert!(again.from_cache);
    assert_eq!(again.result, out.result);
    // Something that is not in the world is "not present".
    let none = mapper.query_objects("surfboard", &text, &seg).unwrap();
    assert!(matches!(none.result, memory::QueryResult::NotPresent));

    // Region queries of two rooms, one-shot on the mapper: the scene's prepared index must give
    // the same regions (place centres, scores, centroids).
    let room_names: Vec<String> = world
        .rooms()
        .iter()
        .take(2)
        .map(|r| r.name.clone())
        .collect();
    type Found = Vec<([f64; 3], f64, Vec<[f64; 3]>)>;
    let expected: Vec<Found> = room_names
        .iter()
        .map(|name| {
            let q = memory::normalize_query(name);
            let e = memory::TextEncoder::encode_text(&text, &q).unwrap();
            let g = mapper.places().graph();
            mapper
                .query_regions(&stats, &e)
                .unwrap()
                .iter()
                .map(|r| {
                    let c = r.places.iter().map(|n| {
                        let p = g.node_weight(*n).unwrap().centre;
                        [p.x, p.y, p.z]
                    });
                    (r.centroid, r.score, c.collect())
                })
                .collect()
        })
        .collect();
    assert!(expected.iter().any(|r| !r.is_empty()), "some room is found");

    // The agent's tools over the map: the baseline grounds a step to that object, answers "none"
    // for an absent one, and the task's scene graph holds exactly what it queried.
    let mut scene = foundit::scene::MapScene::new(&mut mapper, &text, &seg).unwrap();
    {
        use agent::SceneGraph;
        for (name, want) in room_names
            .iter()
            .zip(&expected)
            .chain(room_names.iter().zip(&expected))
        {
            let got: Found = scene
                .find_regions(name)
                .unwrap()
                .into_iter()
                .map(|r| (r.centroid, r.score, r.places))
                .collect();
            assert_eq!(&got, want, "{name}");
        }
    }
    let task = agent::Task {
        id: "t".into(),
        description: "tidy up".into(),
        steps: vec![
            format!("pick up the {}", object.label),
            "bring me the surfboard".into(),
        ],
    };
    let out = agent::BaselineAgent.run(&task, &mut scene);
    let id = out.answers[0].clone().expect("grounded");
    let info = out.graph.objects.get(&id).expect("in the task graph");
    let c = align.apply(&Point3::from(info.center));
    assert!((c - object.obb.center).norm() < 0.5);
    assert_eq!(out.answers[1], None);
    assert!(out.graph.absent.contains("surfboard"));
    assert!(out.graph.objects.values().all(|o| o.label == object.label));
    use agent::SceneGraph;
    let cached: Vec<String> = scene.list_cached().into_iter().map(|c| c.query).collect();
    assert!(cached.contains(&object.label) && cached.contains(&"surfboard".to_string()));
}

#[test]
fn sim_tasks_have_unique_existing_targets() {
    let world = World::generate(&WorldParams::default()).unwrap();
    let tasks = foundit::sim_tasks::sim_tasks(&world, "apartment");
    assert!(tasks.len() >= 5, "one task per room with objects");
    let mut none = 0;
    for t in &tasks {
        for s in &t.action_steps {
            match &s.target_id {
                None => none += 1,
                Some(id) => {
                    let o = world.object(sim::InstanceId(id.parse().unwrap())).unwrap();
                    assert!(
                        s.action.contains(&o.label),
                        "{} names {}",
                        s.action,
                        o.label
                    );
                    assert_eq!(Some(o.label.clone()), s.label);
                }
            }
        }
    }
    assert_eq!(none, 1, "one absent-object step");
    // The SG3D reader takes what we write.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tasks.json");
    agent::sg3d::write_sg3d(&path, &tasks).unwrap();
    assert_eq!(agent::read_sg3d(&path).unwrap(), tasks);
}

/// A configuration built in code with a setting out of range is refused by `Mapper::create` as a
/// typed configuration error naming the setting, and no map folder is left behind.
#[test]
fn a_map_is_not_made_with_a_setting_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("map");
    let mut config = Config::default();
    config.submap.keyframes = 0;
    match Mapper::create(config, Anchoring::Posed, &out, 8) {
        Err(foundit::PipelineError::Config(foundit::config::ConfigError::Invalid {
            key, ..
        })) => {
            assert_eq!(key, "submap.keyframes");
        }
        Err(e) => panic!("expected a configuration error, got {e:?}"),
        Ok(_) => panic!("a map was made with submap.keyframes = 0"),
    }
    assert!(!out.join("map.json").exists());
    Mapper::create(Config::default(), Anchoring::Posed, &out, 8).expect("valid settings");
}
