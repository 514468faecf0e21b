//! The ground: a fixed slab whose top face is the plane z = 0.

use rapier3d::prelude::*;

use super::world::{GROUND_GROUP, ROBOT_GROUP};
use crate::params::ContactParams;

/// Inserts the ground; its collider is the one the feet's contacts are
/// read against.
pub(super) fn insert(physics: &mut PhysicsWorld, contact: &ContactParams) -> ColliderHandle {
    let body = physics.bodies.insert(RigidBodyBuilder::fixed());
    physics.colliders.insert_with_parent(
        ColliderBuilder::cuboid(50.0, 50.0, 0.5)
            .translation(Vector::new(0.0, 0.0, -0.5))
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
