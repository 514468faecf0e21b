//! The ground: the half-space z ≤ 0. A half-space has no far side, so
//! nothing tunnels through it however fast it moves (the world runs without
//! continuous collision detection), and its contacts with the feet's balls
//! and the rods' capsules are rapier's cheapest.

use rapier3d::prelude::*;

use super::world::{GROUND_GROUP, ROBOT_GROUP};
use nonaped_schemas::params::ContactParams;

/// Inserts the ground; its collider is the one the feet's contacts are
/// read against.
pub(super) fn insert(physics: &mut PhysicsWorld, contact: &ContactParams) -> ColliderHandle {
    let body = physics.bodies.insert(RigidBodyBuilder::fixed());
    physics.colliders.insert_with_parent(
        ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z))
            .friction(contact.ground_friction as f32)
            .restitution(contact.restitution as f32)
            .collision_groups(InteractionGroups::new(
                GROUND_GROUP,
                ROBOT_GROUP,
                InteractionTestMode::And,
            )),
        body,
        &mut physics.bodies,
    )
}
