//! Sequential tasks with ground-truth targets generated from a simulated world (SG3D-style).
//!
//! Per room, up to three steps over objects that the step's words identify uniquely: "pick up the
//! mug" when the world has one mug, "pick up the mug in the kitchen" when the kitchen has exactly one
//! of the world's mugs (among all rooms of that name). The first task also asks for an object the
//! world does not contain, whose correct answer is "none". Targets are instance ids.

use agent::sg3d::{Sg3dStep, Sg3dTask};
use sim::World;

const VERBS: &[&str] = &["find the", "pick up the", "look at the"];

/// Absent objects for "none" steps (the first one not in the world's classes is used).
pub const ABSENT: &[&str] = &["guitar", "surfboard", "piano"];

/// Tasks for `world` (see the module doc); `scan_id` names the world.
pub fn sim_tasks(world: &World, scan_id: &str) -> Vec<Sg3dTask> {
    let mut tasks = Vec::new();
    for room in world.rooms() {
        let label = room.kind.label();
        let same_label: Vec<_> = world
            .rooms()
            .iter()
            .filter(|r| r.kind.label() == label)
            .map(|r| r.id)
            .collect();
        let mut steps = Vec::new();
        for o in world.objects() {
            if o.room != Some(room.id) || o.part_of.is_some() || steps.len() >= 3 {
                continue;
            }
            let in_world = world.objects_of_class(&o.label).count();
            let in_rooms = world
                .objects_of_class(&o.label)
                .filter(|x| x.room.is_some_and(|r| same_label.contains(&r)))
                .count();
            let verb = VERBS[steps.len() % VERBS.len()];
            let action = if in_world == 1 {
                format!("{verb} {}", o.label)
            } else if in_rooms == 1 {
                format!("{verb} {} in the {label}", o.label)
            } else {
                continue;
            };
            steps.push(Sg3dStep {
                action,
                target_id: Some(o.id.0.to_string()),
                label: Some(o.label.clone()),
            });
        }
        if steps.is_empty() {
            continue;
        }
        if tasks.is_empty()
            && let Some(absent) = ABSENT.iter().find(|a| world.class_id(a).is_none())
        {
            steps.push(Sg3dStep {
                action: format!("bring me the {absent}"),
                target_id: None,
                label: Some(absent.to_string()),
            });
        }
        tasks.push(Sg3dTask {
            scan_id: scan_id.to_string(),
            task_description: format!("tidy up the {label}"),
            action_steps: steps,
        });
    }
    tasks
}
