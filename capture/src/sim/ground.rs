//! The ground, and for the emulator the cage's walls. The ground: the
//! half-space z ≤ 0. A half-space has no far side, so
//! nothing tunnels through it however fast it moves (the world runs without
//! continuous collision detection), and its contacts with the feet's balls
//! and the rods' capsules are rapier's cheapest.

use rapier3d::prelude::*;

use super::world::{GROUND_GROUP, ROBOT_GROUP};
use nonaped_schemas::params::ContactParams;

/// A collider of the robot's surroundings (the ground, the cage's walls):
/// the ground's material, touching the robot's colliders only.
fn surroundings(collider: ColliderBuilder, contact: &ContactParams) -> ColliderBuilder {
    collider
        .friction(contact.ground_friction as f32)
        .restitution(contact.restitution as f32)
        .collision_groups(InteractionGroups::new(
            GROUND_GROUP,
            ROBOT_GROUP,
            InteractionTestMode::And,
        ))
}

/// Inserts the ground; its collider is the one the feet's contacts are
/// read against.
pub(super) fn insert(physics: &mut PhysicsWorld, contact: &ContactParams) -> ColliderHandle {
    let body = physics.bodies.insert(RigidBodyBuilder::fixed());
    physics.colliders.insert_with_parent(
        surroundings(
            ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z)),
            contact,
        ),
        body,
        &mut physics.bodies,
    )
}

/// The walls of the cage: `cage_m` (length along x, width along y) centred
/// on the origin, where the robot starts. The physical robot's cage keeps
/// it on the camera's image whatever its gait; the emulator's keeps the
/// emulated one there too. Walls 1 m high (above the robot's top, so it
/// cannot topple over one), 0.1 m thick outside the cage's edge, of the
/// ground's material.
pub(super) fn insert_walls(physics: &mut PhysicsWorld, contact: &ContactParams, cage_m: [f64; 2]) {
    const HEIGHT_M: f32 = 1.0;
    const THICKNESS_M: f32 = 0.1;
    let [length, width] = cage_m.map(|m| m as f32);
    let body = physics.bodies.insert(RigidBodyBuilder::fixed());
    let half = THICKNESS_M / 2.0;
    // Each wall: its centre and half extents. The long walls run the cage's
    // length and the thickness of both short walls, closing the corners.
    let walls = [
        (
            Vector::new(0.0, width / 2.0 + half, 0.0),
            Vector::new(length / 2.0 + THICKNESS_M, half, 0.0),
        ),
        (
            Vector::new(0.0, -width / 2.0 - half, 0.0),
            Vector::new(length / 2.0 + THICKNESS_M, half, 0.0),
        ),
        (
            Vector::new(length / 2.0 + half, 0.0, 0.0),
            Vector::new(half, width / 2.0, 0.0),
        ),
        (
            Vector::new(-length / 2.0 - half, 0.0, 0.0),
            Vector::new(half, width / 2.0, 0.0),
        ),
    ];
    for (centre, extents) in walls {
        physics.colliders.insert_with_parent(
            surroundings(
                ColliderBuilder::cuboid(extents.x, extents.y, HEIGHT_M / 2.0)
                    .translation(Vector::new(centre.x, centre.y, HEIGHT_M / 2.0)),
                contact,
            ),
            body,
            &mut physics.bodies,
        );
    }
}
