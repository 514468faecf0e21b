//! The three sections: each a rigid body whose frame tubes, legs and feet
//! are capsules and spheres, and the centre section's payload.

use nonaped_schemas::contract::FOOT_COUNT;
use rapier3d::prelude::*;

use super::world::robot_groups;
use crate::model::{RobotModel, SectionModel};

/// Inserts the sections, front to back; returns their bodies and the
/// colliders of the nine feet (in record order, LF RF LC RC LB RB UF UC UB).
pub(super) fn insert(
    physics: &mut PhysicsWorld,
    model: &RobotModel,
) -> (Vec<RigidBodyHandle>, [ColliderHandle; FOOT_COUNT]) {
    let mut bodies = Vec::with_capacity(crate::model::BODY_COUNT);
    let mut feet = [ColliderHandle::invalid(); FOOT_COUNT];
    for (s, section) in model.sections.iter().enumerate() {
        let body = physics.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(section.rest_position_m.as_vec3())
                .can_sleep(false),
        );
        insert_frame(physics, model, s, section, body, &mut feet);
        if section.payload_kg > 0.0 {
            physics.colliders.insert_with_parent(
                ColliderBuilder::ball(model.params.geometry.payload_radius_m as f32)
                    .mass(section.payload_kg as f32)
                    .collision_groups(InteractionGroups::none()),
                body,
                &mut physics.bodies,
            );
        }
        bodies.push(body);
    }
    debug_assert!(feet.iter().all(|h| *h != ColliderHandle::invalid()));
    (bodies, feet)
}

/// A section's frame: per corner the tube to the next corner, the leg and
/// the foot. The frame's mass (the section's less its payload) is spread
/// over them by volume, so its inertia is a frame's.
fn insert_frame(
    physics: &mut PhysicsWorld,
    model: &RobotModel,
    s: usize,
    section: &SectionModel,
    body: RigidBodyHandle,
    feet: &mut [ColliderHandle; FOOT_COUNT],
) {
    let g = &model.params.geometry;
    let contact = &model.params.contact;
    let tube = g.frame_tube_radius_m;
    let mut parts: Vec<(ColliderBuilder, f64, Option<usize>)> = Vec::new();
    for i in 0..3 {
        let a = section.corners_m[i];
        let b = section.corners_m[(i + 1) % 3];
        let foot = section.feet_m[i];
        parts.push((
            ColliderBuilder::capsule_from_endpoints(a.as_vec3(), b.as_vec3(), tube as f32),
            capsule_volume(a.distance(b), tube),
            None,
        ));
        parts.push((
            ColliderBuilder::capsule_from_endpoints(a.as_vec3(), foot.as_vec3(), tube as f32),
            capsule_volume(a.distance(foot), tube),
            None,
        ));
        // Lower left and right feet of section s are feet 2s and 2s + 1,
        // its upper foot is foot 6 + s.
        let foot_index = match i {
            0 => 2 * s,
            1 => 2 * s + 1,
            _ => 6 + s,
        };
        parts.push((
            ColliderBuilder::ball(g.foot_radius_m as f32).translation(foot.as_vec3()),
            sphere_volume(g.foot_radius_m),
            Some(foot_index),
        ));
    }
    let frame_mass = section.mass_kg - section.payload_kg;
    let frame_volume: f64 = parts.iter().map(|(_, volume, _)| volume).sum();
    for (builder, volume, foot_index) in parts {
        let handle = physics.colliders.insert_with_parent(
            builder
                .mass((frame_mass * volume / frame_volume) as f32)
                .friction(contact.ground_friction as f32)
                .restitution(contact.restitution as f32)
                .collision_groups(robot_groups()),
            body,
            &mut physics.bodies,
        );
        if let Some(foot) = foot_index {
            feet[foot] = handle;
        }
    }
}

fn capsule_volume(length: f64, radius: f64) -> f64 {
    std::f64::consts::PI * radius * radius * length + sphere_volume(radius)
}

fn sphere_volume(radius: f64) -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * radius.powi(3)
}
