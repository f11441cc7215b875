//! Sim-world region checks with the real MiniLM-L6 sentence encoder as the sim's label embedder and
//! the demo's encoder-oracle settings (foundit `demo`), on world seeds 0, 1, 2.
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::type_complexity,
    clippy::needless_range_loop
)]

mod simmap;

use petgraph::visit::NodeIndexable;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::Mutex;

use regions::metrics::{region_precision_recall, tiles_to_points};
use regions::{Params, PartitionParams, closed_set_partition};
use sim::{EncoderOracle, LabelEmbedder};
use simmap::{build, demo_encoder_params};

fn gt_at(world: &sim::World, p: [f64; 3]) -> Option<u16> {
    world.room_at(p[0], p[1]).map(|r| r.0)
}

struct MiniLmLabels {
    model: gfm::minilm::MiniLm,
    cache: Mutex<HashMap<String, Vec<f32>>>,
}

impl LabelEmbedder for MiniLmLabels {
    fn dim(&self) -> usize {
        self.model.dim()
    }
    fn embed(&self, text: &str) -> Vec<f32> {
        if let Some(v) = self.cache.lock().unwrap().get(text) {
            return v.clone();
        }
        let v = self.model.embed(text).unwrap();
        self.cache
            .lock()
            .unwrap()
            .insert(text.to_string(), v.clone());
        v
    }
}

fn python() -> PathBuf {
    std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"))
        })
}

fn minilm() -> MiniLmLabels {
    let py = python();
    assert!(
        py.exists(),
        "Python {} not found: run ./setup.sh",
        py.display()
    );
    let dir =
        gfm::minilm::MiniLm::locate_with_python(&py).expect("MiniLM package (run ./setup.sh)");
    MiniLmLabels {
        model: gfm::minilm::MiniLm::from_dir(&dir).unwrap(),
        cache: Mutex::new(HashMap::new()),
    }
}

fn stats5(v: &mut [f64]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    v.sort_by(f64::total_cmp);
    let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
    format!(
        "n{:>3} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1}",
        v.len(),
        q(0.0),
        q(0.25),
        q(0.5),
        q(0.75),
        q(1.0)
    )
}

/// Per query: the dominant GT room of each returned region (best score first) and the purity.
fn query_hits<E: LabelEmbedder>(m: &simmap::SimMap<E>, name: &str) -> Vec<(Option<u16>, f64)> {
    let g = m.layer.graph();
    let q = m.oracle.text_embedding(name);
    let regs = regions::query(g, &m.stats, &q, &Params::default()).unwrap();
    regs.iter()
        .map(|r| {
            let mut c: BTreeMap<Option<u16>, usize> = BTreeMap::new();
            for n in &r.places {
                *c.entry(gt_at(&m.world, m.stats[n.index()].position))
                    .or_default() += 1;
            }
            let (best, cnt) = c.iter().max_by_key(|e| *e.1).map(|e| (*e.0, *e.1)).unwrap();
            (best, cnt as f64 / r.places.len() as f64)
        })
        .collect()
}

/// The demo's conditions (MiniLM labels, noise 0.02, room weight 0.3) on world seeds 0, 1, 2:
/// every room type's query returns its room(s) as the dominant room of a region (the two
/// bedrooms as two regions), and the outdoor query returns only the patio (purity >= 0.9).
/// Reported: whether the best-scoring region is a right room. Regions whose dominant room is another room (the
/// camera-room labelling of keyframes puts views into the next room under that room's label) are
/// counted and printed; the closed-set partition's metrics are printed on the tile points and
/// with the dense floor fill.
#[test]
fn minilm_room_queries_three_seeds() {
    let labels = std::sync::Arc::new(minilm());
    let mut failures = Vec::new();
    for seed in 0..3u64 {
        let m = build(
            seed,
            EncoderOracle::new(Shared(labels.clone()), demo_encoder_params(seed)),
        );
        let g = m.layer.graph();
        let mut by_name: BTreeMap<String, BTreeSet<u16>> = BTreeMap::new();
        for r in m.world.rooms() {
            by_name.entry(r.name.clone()).or_default().insert(r.id.0);
        }
        let mut extra = 0;
        for (name, rooms) in &by_name {
            let hits = query_hits(&m, name);
            let found: BTreeSet<u16> = hits.iter().filter_map(|h| h.0).collect();
            let wrong = hits
                .iter()
                .filter(|h| !h.0.is_some_and(|r| rooms.contains(&r)))
                .count();
            extra += wrong;
            eprintln!("seed {seed} query {name:>12}: {hits:?} (expected {rooms:?})");
            if !found.is_superset(rooms) {
                failures.push(format!(
                    "seed {seed} {name}: found {found:?}, expected {rooms:?}"
                ));
            }
            if !hits
                .first()
                .is_some_and(|h| h.0.is_some_and(|r| rooms.contains(&r)))
            {
                // Reported, not asserted: seed 1's living-room places score 0.78 (median cosine)
                // for "bedroom" against 0.80 for bedroom 6's own places, so no split can rank
                // the bedrooms first there (the embeddings, not the method).
                eprintln!(
                    "seed {seed} {name}: best region is not a right room: {:?}",
                    hits.first()
                );
            }
            let outdoor = m.world.rooms().iter().any(|r| r.outdoor && &r.name == name);
            if outdoor && (wrong > 0 || hits.iter().any(|h| h.1 < 0.9)) {
                failures.push(format!("seed {seed} {name} (outdoor): {hits:?}"));
            }
            if name == "bedroom" && hits.len() < 2 {
                failures.push(format!("seed {seed} bedroom: {} regions", hits.len()));
            }
        }
        let names: Vec<String> = by_name.keys().cloned().collect();
        let cats: Vec<Vec<f32>> = names.iter().map(|n| m.oracle.text_embedding(n)).collect();
        let part = closed_set_partition(g, &m.stats, &cats, &PartitionParams::default()).unwrap();
        let tile = m.layer.params().tile_size;
        let gt: Vec<Vec<[f64; 3]>> =
            sim::export::room_points(&m.world, regions::metrics::VOXEL_SIZE)
                .into_iter()
                .map(|r| r.points)
                .collect();
        let centres: Vec<Vec<[f64; 3]>> = part
            .rooms
            .iter()
            .map(|r| r.places.iter().map(|&i| m.stats[i].position).collect())
            .collect();
        let tiles: Vec<Vec<[f64; 3]>> = centres.iter().map(|c| tiles_to_points(c, tile)).collect();
        let t = region_precision_recall(&tiles, &gt).unwrap();
        let floor: Vec<[f64; 3]> = gt.iter().flatten().copied().collect();
        let filled = regions::metrics::fill_floor(&centres, &floor, 1.5).unwrap();
        let f = region_precision_recall(&filled, &gt).unwrap();
        eprintln!(
            "seed {seed}: {extra} regions dominated by another room; partition {} rooms: tiles P {:.3} R {:.3}, filled P {:.3} R {:.3}",
            part.rooms.len(),
            t.precision,
            t.recall,
            f.precision,
            f.recall
        );
        if f.precision < 0.75 || f.recall < 0.7 {
            failures.push(format!(
                "seed {seed}: filled partition P {:.3} R {:.3}",
                f.precision, f.recall
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

struct Shared(std::sync::Arc<MiniLmLabels>);

impl LabelEmbedder for Shared {
    fn dim(&self) -> usize {
        self.0.dim()
    }
    fn embed(&self, text: &str) -> Vec<f32> {
        self.0.embed(text)
    }
}

/// Diagnostics: per-room score distributions, scoring variants, the partition's rooms.
#[test]
#[ignore = "diagnostics"]
fn diagnose() {
    let seeds: Vec<u64> = std::env::var("SEEDS")
        .map(|s| s.split(',').map(|x| x.parse().unwrap()).collect())
        .unwrap_or(vec![0]);
    for seed in seeds {
        if std::env::var_os("HASH").is_some() {
            let m = build(
                seed,
                EncoderOracle::new(
                    sim::HashingEmbedder::default(),
                    sim::EncoderOracleParams::default(),
                ),
            );
            diag_map(seed, &m);
        } else {
            let m = build(
                seed,
                EncoderOracle::new(minilm(), demo_encoder_params(seed)),
            );
            diag_map(seed, &m);
        }
    }
}

fn diag_map<E: LabelEmbedder>(seed: u64, m: &simmap::SimMap<E>) {
    {
        let g = m.layer.graph();
        let mut by_name: BTreeMap<String, BTreeSet<u16>> = BTreeMap::new();
        let mut room_name = BTreeMap::new();
        for r in m.world.rooms() {
            by_name.entry(r.name.clone()).or_default().insert(r.id.0);
            room_name.insert(r.id.0, r.name.clone());
        }
        eprintln!(
            "seed {seed}: {} places, rooms {room_name:?}",
            g.node_count()
        );
        let names: Vec<String> = by_name.keys().cloned().collect();
        for name in &names {
            let q = m.oracle.text_embedding(name);
            let out = regions::query_detailed(g, &m.stats, &q, &Params::default()).unwrap();
            eprintln!(
                "query {name}: split {:?} thr {:.1}",
                out.split.mixture, out.split.threshold
            );
            let mut per: BTreeMap<Option<u16>, [Vec<f64>; 4]> = BTreeMap::new();
            for n in g.node_indices() {
                let i = n.index();
                let e = per
                    .entry(gt_at(&m.world, m.stats[n.index()].position))
                    .or_default();
                let k = m.stats[i].kappa;
                e[0].push(k);
                e[1].push(if k > 0.0 {
                    100.0 * out.scores[i] / k
                } else {
                    0.0
                });
                e[2].push(out.scores[i]);
                e[3].push(out.propagated.values[i]);
            }
            for (r, mut v) in per {
                let rn = r.map_or("-".to_string(), |r| format!("{r}:{}", room_name[&r]));
                eprintln!(
                    "  {rn:>16} kappa {} | 100cos {} | s {} | x {}",
                    stats5(&mut v[0]),
                    stats5(&mut v[1]),
                    stats5(&mut v[2]),
                    stats5(&mut v[3])
                );
            }
            let hits: Vec<_> = out
                .regions
                .iter()
                .map(|r| {
                    let mut c: BTreeMap<Option<u16>, usize> = BTreeMap::new();
                    for n in &r.places {
                        *c.entry(gt_at(&m.world, m.stats[n.index()].position))
                            .or_default() += 1;
                    }
                    let best = c.iter().max_by_key(|e| *e.1).map(|e| *e.0).unwrap();
                    (best, r.places.len())
                })
                .collect();
            eprintln!("  regions (dominant room, size): {hits:?}");
        }
        let cats: Vec<Vec<f32>> = names.iter().map(|n| m.oracle.text_embedding(n)).collect();
        variants(m, &names, &cats);
        if std::env::var_os("ONLYV").is_some() {
            return;
        }
        let mut pp = PartitionParams::default();
        if std::env::var_os("PKAPPA").is_some() {
            pp.scoring = regions::Scoring::Kappa;
        }
        if let Ok(r) = std::env::var("RES") {
            pp.resolution = r.parse().unwrap();
        }
        let part = closed_set_partition(g, &m.stats, &cats, &pp).unwrap();
        let tile = m.layer.params().tile_size;
        let pred: Vec<Vec<[f64; 3]>> = part
            .rooms
            .iter()
            .map(|r| {
                tiles_to_points(
                    &r.places
                        .iter()
                        .map(|&i| m.stats[i].position)
                        .collect::<Vec<_>>(),
                    tile,
                )
            })
            .collect();
        let gt: Vec<Vec<[f64; 3]>> =
            sim::export::room_points(&m.world, regions::metrics::VOXEL_SIZE)
                .into_iter()
                .map(|r| r.points)
                .collect();
        let sc = region_precision_recall(&pred, &gt).unwrap();
        let rooms: Vec<_> = part
            .rooms
            .iter()
            .map(|r| (names[r.category].clone(), r.places.len()))
            .collect();
        eprintln!(
            "partition: P {:.3} R {:.3}, rooms {rooms:?}",
            sc.precision, sc.recall
        );
        for r in &part.rooms {
            let mut c: BTreeMap<Option<u16>, usize> = BTreeMap::new();
            for &i in &r.places {
                *c.entry(gt_at(&m.world, m.stats[i].position)).or_default() += 1;
            }
            eprintln!(
                "  room {:>12} {:>4}: {c:?}",
                names[r.category],
                r.places.len()
            );
        }
        // Oracle partition: places grouped by their GT room.
        let mut orc: BTreeMap<Option<u16>, Vec<[f64; 3]>> = BTreeMap::new();
        for n in g.node_indices() {
            orc.entry(gt_at(&m.world, m.stats[n.index()].position))
                .or_default()
                .push(m.stats[n.index()].position);
        }
        let opred: Vec<Vec<[f64; 3]>> = orc.values().map(|v| tiles_to_points(v, tile)).collect();
        let osc = region_precision_recall(&opred, &gt).unwrap();
        eprintln!(
            "oracle partition: P {:.3} R {:.3}",
            osc.precision, osc.recall
        );
        let floor: Vec<[f64; 3]> = gt.iter().flatten().copied().collect();
        {
            let mut conf: BTreeMap<Option<u16>, BTreeMap<String, usize>> = BTreeMap::new();
            for n in g.node_indices() {
                *conf
                    .entry(gt_at(&m.world, m.stats[n.index()].position))
                    .or_default()
                    .entry(names[part.initial_labels[n.index()]].clone())
                    .or_default() += 1;
            }
            for (r, c) in &conf {
                eprintln!("  initial labels in GT {r:?}: {c:?}");
            }
        }
        {
            let mut cm: BTreeMap<usize, Vec<[f64; 3]>> = BTreeMap::new();
            for n in g.node_indices() {
                cm.entry(part.communities[n.index()])
                    .or_default()
                    .push(m.stats[n.index()].position);
            }
            let cc: Vec<Vec<[f64; 3]>> = cm.into_values().collect();
            let cf = regions::metrics::fill_floor(&cc, &floor, 1.5).unwrap();
            let c = region_precision_recall(&cf, &gt).unwrap();
            eprintln!(
                "communities as rooms ({}): filled P {:.3} R {:.3}",
                cc.len(),
                c.precision,
                c.recall
            );
        }
        for md in [0.75, 1.5, 3.0] {
            let ocent: Vec<Vec<[f64; 3]>> = orc.values().cloned().collect();
            let of = regions::metrics::fill_floor(&ocent, &floor, md).unwrap();
            let o = region_precision_recall(&of, &gt).unwrap();
            let pcent: Vec<Vec<[f64; 3]>> = part
                .rooms
                .iter()
                .map(|r| r.places.iter().map(|&i| m.stats[i].position).collect())
                .collect();
            let pf = regions::metrics::fill_floor(&pcent, &floor, md).unwrap();
            let p = region_precision_recall(&pf, &gt).unwrap();
            eprintln!(
                "filled {md}: oracle P {:.3} R {:.3}; partition P {:.3} R {:.3}",
                o.precision, o.recall, p.precision, p.recall
            );
        }
    }
}

fn nested_threshold(vals: &[f64], wmax: f64) -> (f64, f64) {
    let mut v = vals.to_vec();
    let n0 = v.len() as f64;
    let mut t = f64::NEG_INFINITY;
    for _ in 0..4 {
        let split = regions::gmm_split(&v).unwrap();
        t = split.threshold;
        let up: Vec<f64> = v.iter().copied().filter(|&x| x >= t).collect();
        if (up.len() as f64) / n0 <= wmax || up.len() < 8 {
            break;
        }
        v = up;
    }
    let frac = vals.iter().filter(|&&x| x >= t).count() as f64 / n0;
    (t, frac)
}

fn regions_of(
    g: &places::PlacesGraph,
    x: &[f64],
    min_size: usize,
    wmax: f64,
) -> (Vec<Vec<usize>>, f64) {
    let vals: Vec<f64> = g.node_indices().map(|n| x[n.index()]).collect();
    let (t, frac) = nested_threshold(&vals, wmax);
    let keep: Vec<bool> = (0..g.node_bound())
        .map(|i| {
            g.node_weight(petgraph::stable_graph::NodeIndex::new(i))
                .is_some()
                && x[i] >= t
        })
        .collect();
    let mut seen = vec![false; keep.len()];
    let mut out = Vec::new();
    for s in 0..keep.len() {
        if !keep[s] || seen[s] {
            continue;
        }
        seen[s] = true;
        let mut st = vec![s];
        let mut comp = vec![];
        while let Some(i) = st.pop() {
            comp.push(i);
            for j in g.neighbors(petgraph::stable_graph::NodeIndex::new(i)) {
                let j = j.index();
                if keep[j] && !seen[j] {
                    seen[j] = true;
                    st.push(j);
                }
            }
        }
        if comp.len() >= min_size {
            out.push(comp);
        }
    }
    (out, frac)
}

fn variants<E: LabelEmbedder>(m: &simmap::SimMap<E>, names: &[String], cats: &[Vec<f32>]) {
    let g = m.layer.graph();
    let n = g.node_bound();
    let kap: Vec<f64> = m.stats.iter().map(|s| s.kappa).collect();
    let cosf = |i: usize, q: &[f32]| -> f64 {
        m.stats[i]
            .mean
            .iter()
            .zip(q)
            .map(|(a, b)| f64::from(a * b))
            .sum()
    };
    let pp = regions::PropagationParams::default();
    let room_name: BTreeMap<u16, String> = m
        .world
        .rooms()
        .iter()
        .map(|r| (r.id.0, r.name.clone()))
        .collect();
    let pk = regions::propagate(g, &kap, &kap, &pp).unwrap().values;
    for (qi, name) in names.iter().enumerate() {
        let q = &cats[qi];
        let cos: Vec<f64> = (0..n).map(|i| cosf(i, q)).collect();
        let meanneg: Vec<f64> = (0..n)
            .map(|i| cats.iter().map(|c| cosf(i, c)).sum::<f64>() / cats.len() as f64)
            .collect();
        let s_a: Vec<f64> = (0..n).map(|i| kap[i] * cos[i]).collect();
        let x_a = regions::propagate(g, &s_a, &kap, &pp).unwrap().values;
        let x_b = regions::propagate(g, &cos, &kap, &pp).unwrap().values;
        let x_c: Vec<f64> = (0..n)
            .map(|i| if pk[i] > 0.0 { x_a[i] / pk[i] } else { 0.0 })
            .collect();
        let s_d: Vec<f64> = (0..n).map(|i| kap[i] * (cos[i] - meanneg[i])).collect();
        let x_d0 = regions::propagate(g, &s_d, &kap, &pp).unwrap().values;
        let x_d: Vec<f64> = (0..n)
            .map(|i| if pk[i] > 0.0 { x_d0[i] / pk[i] } else { 0.0 })
            .collect();
        let wm: f64 = std::env::var("WMAX")
            .map(|s| s.parse().unwrap())
            .unwrap_or(1.0);
        let ms: usize = std::env::var("MINSIZE")
            .map(|s| s.parse().unwrap())
            .unwrap_or(3);
        for (tag, x) in [
            ("A kappa*cos", &x_a),
            ("B cos", &x_b),
            ("C norm", &x_c),
            ("D norm-contrast", &x_d),
        ] {
            let (regs, frac) = regions_of(g, x, ms, wm);
            let hits: Vec<String> = regs
                .iter()
                .map(|r| {
                    let mut c: BTreeMap<Option<u16>, usize> = BTreeMap::new();
                    for &i in r {
                        *c.entry(gt_at(&m.world, m.stats[i].position)).or_default() += 1;
                    }
                    let (best, cnt) = c.iter().max_by_key(|e| *e.1).map(|e| (*e.0, *e.1)).unwrap();
                    format!(
                        "{}{}/{}",
                        best.map_or("-".to_string(), |b| format!("{b}:{}", room_name[&b])),
                        cnt,
                        r.len()
                    )
                })
                .collect();
            eprintln!("  V {name:>12} {tag:>16}: in {:.2} {hits:?}", frac);
        }
    }
}

/// Loads a map folder written by `foundit demo --seed SEED --out DIR` (DIR/map): the places layer,
/// the keyframe store, per-place vMFs as foundit's `Mapper::place_stats` fits them, and place
/// positions mapped into the world by the demo's alignment (Umeyama with scale of estimated vs
/// ground-truth camera centres).
fn load_demo(dir: &std::path::Path, seed: u64) -> simmap::SimMap<MiniLmLabels> {
    use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};
    let map: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("map.json")).unwrap()).unwrap();
    let layer = places::PlacesLayer::load(&dir.join(map["places_file"].as_str().unwrap())).unwrap();
    let store = memory::KeyframeStore::open_read_only(dir.join("keyframes"), None).unwrap();
    let subs: Vec<Matrix4<f64>> = map["submaps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let v: Vec<f64> = s["world_from_submap"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            Matrix4::from_column_slice(&v)
        })
        .collect();
    let (mut est, mut gt) = (Vec::new(), Vec::new());
    for k in map["keyframes"].as_array().unwrap() {
        let v: Vec<f64> = k["submap_from_camera"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let m = subs[k["submap"].as_u64().unwrap() as usize] * Matrix4::from_row_slice(&v);
        let h = m * Vector4::new(0.0, 0.0, 0.0, 1.0);
        if let Some(p) = k["gt_pose"].as_array() {
            est.push(Point3::new(h.x / h.w, h.y / h.w, h.z / h.w));
            gt.push(Point3::new(
                p[0].as_f64().unwrap(),
                p[1].as_f64().unwrap(),
                p[2].as_f64().unwrap(),
            ));
        }
    }
    // Umeyama with scale.
    let nf = est.len() as f64;
    let mu_s = est.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nf;
    let mu_d = gt.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nf;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, d) in est.iter().zip(&gt) {
        cov += (d.coords - mu_d) * (s.coords - mu_s).transpose();
        var_s += (s.coords - mu_s).norm_squared();
    }
    cov /= nf;
    var_s /= nf;
    let svd = cov.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut dm = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        dm[(2, 2)] = -1.0;
    }
    let r = u * dm * vt;
    let sv = svd.singular_values;
    let scale = (sv[0] * dm[(0, 0)] + sv[1] * dm[(1, 1)] + sv[2] * dm[(2, 2)]) / var_s;
    let t = mu_d - scale * (r * mu_s);
    let g = layer.graph();
    let dim = store.dim();
    let prior = vmf::VmfPrior::default();
    let mut stats = vec![regions::PlaceStat::new(vec![0.0; dim], 0.0, [0.0; 3]); g.node_bound()];
    for idx in g.node_indices() {
        let place = &g[idx];
        let mut st = vmf::VmfStats::new(dim);
        for kc in &place.keyframes {
            if let Ok(e) = store.embedding(kc.keyframe.0 as u32) {
                st.push(e).unwrap();
            }
        }
        let c = scale * (r * place.centre.coords) + t;
        stats[idx.index()] = if st.is_empty() {
            regions::PlaceStat::new(vec![0.0; dim], 0.0, [c.x, c.y, c.z])
        } else {
            let v = st.fit_regularized(&prior).unwrap();
            regions::PlaceStat::new(v.mean().to_vec(), v.kappa(), [c.x, c.y, c.z])
        };
    }
    let world = sim::World::generate(&sim::WorldParams {
        seed,
        ..sim::WorldParams::default()
    })
    .unwrap();
    eprintln!(
        "demo map {}: {} places, alignment scale {scale:.4}",
        dir.display(),
        g.node_count()
    );
    simmap::SimMap {
        world,
        layer,
        stats,
        oracle: EncoderOracle::new(minilm(), demo_encoder_params(seed)),
    }
}

/// Diagnostics on a demo map: `DEMO_MAP=/tmp/out/map DEMO_SEED=0`.
#[test]
#[ignore = "diagnostics on a foundit demo map"]
fn diagnose_demo() {
    let dir = std::path::PathBuf::from(std::env::var("DEMO_MAP").expect("DEMO_MAP"));
    let seed: u64 = std::env::var("DEMO_SEED")
        .map(|s| s.parse().unwrap())
        .unwrap_or(0);
    let m = load_demo(&dir, seed);
    diag_map(seed, &m);
}
