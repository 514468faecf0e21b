//! The twelve actuators: per actuator two rods, their ball joints to the
//! sections and the prismatic joint between them, the distance joint
//! between the anchors that carries the valve pair's force and the far end
//! stop, and the pair of spheres that is the near end stop (see the
//! module documentation of `sim`).

use nonaped_schemas::contract::{ACTUATOR_COUNT, ValvePair};
use rapier3d::prelude::*;

use super::world::robot_groups;
use crate::model::{ActuatorModel, RobotModel};
use nonaped_schemas::params::ActuatorParams;

/// Radius of the small sphere at anchor b of an end stop.
const STOP_TIP_RADIUS_M: f64 = 0.005;

/// Velocity gain of the push, pull and passive motors, N s/m: large, so
/// that the force cap is what limits them.
const MOTOR_GAIN_N_S_PER_M: f32 = 1.0e4;

/// Collision group of actuator `k`'s end-stop pair: one bit each, after the
/// robot and ground bits.
fn stop_group(k: usize) -> Group {
    Group::from_bits_retain(1 << (k + 2))
}

/// Inserts every actuator between the sections in `bodies` and appends its
/// rods to `bodies`; returns each actuator's distance joint.
pub(super) fn insert(
    physics: &mut PhysicsWorld,
    model: &RobotModel,
    bodies: &mut Vec<RigidBodyHandle>,
) -> Vec<ImpulseJointHandle> {
    let mut strokes = Vec::with_capacity(ACTUATOR_COUNT);
    for (k, actuator) in model.actuators.iter().enumerate() {
        let (rod_a, rod_b) = insert_rods(physics, model, k, actuator);
        debug_assert_eq!(bodies.len(), actuator.rod_a);
        bodies.push(rod_a);
        bodies.push(rod_b);
        let section_a = bodies[actuator.section_a];
        let section_b = bodies[actuator.section_b];
        insert_joints(physics, actuator, [section_a, section_b], [rod_a, rod_b]);
        strokes.push(insert_stroke(
            physics,
            actuator,
            model.params.actuator.stroke_m,
            [section_a, section_b],
        ));
        insert_end_stop(physics, k, actuator, [section_a, section_b]);
    }
    strokes
}

/// The cylinder at anchor a and the piston rod at anchor b, along the
/// actuator's rest axis.
fn insert_rods(
    physics: &mut PhysicsWorld,
    model: &RobotModel,
    k: usize,
    actuator: &ActuatorModel,
) -> (RigidBodyHandle, RigidBodyHandle) {
    let p = &model.params;
    let rotation = model.rod_rest_rotation(k).as_quat();
    let length = actuator.rod_length_m as f32;
    let mut rod = |origin: glam::DVec3, tip: f32| {
        let body = physics.bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(rapier3d::math::Pose::from_parts(origin.as_vec3(), rotation))
                .angular_damping(p.solver.rod_angular_damping as f32)
                .can_sleep(false),
        );
        physics.colliders.insert_with_parent(
            ColliderBuilder::capsule_from_endpoints(
                Vector::ZERO,
                Vector::new(tip, 0.0, 0.0),
                p.geometry.rod_radius_m as f32,
            )
            .mass(model.rod_mass_kg() as f32)
            .friction(p.contact.ground_friction as f32)
            .restitution(p.contact.restitution as f32)
            .collision_groups(robot_groups()),
            body,
            &mut physics.bodies,
        );
        body
    };
    let rod_a = rod(actuator.rest_anchor_a_m, length);
    let rod_b = rod(actuator.rest_anchor_b_m, -length);
    (rod_a, rod_b)
}

/// Ball joints of the rods to their sections, and the prismatic joint
/// between the rods whose coordinate is the extension.
fn insert_joints(
    physics: &mut PhysicsWorld,
    actuator: &ActuatorModel,
    [section_a, section_b]: [RigidBodyHandle; 2],
    [rod_a, rod_b]: [RigidBodyHandle; 2],
) {
    for (section, rod, anchor) in [
        (section_a, rod_a, actuator.anchor_a_m),
        (section_b, rod_b, actuator.anchor_b_m),
    ] {
        physics.impulse_joints.insert(
            section,
            rod,
            SphericalJointBuilder::new()
                .local_anchor1(anchor.as_vec3())
                .local_anchor2(Vector::ZERO),
            true,
        );
    }
    // Anchor 1 is where rod b's origin sits when fully contracted.
    let prismatic = PrismaticJointBuilder::new(Vector::X)
        .local_anchor1(Vector::new(actuator.contracted_length_m as f32, 0.0, 0.0))
        .local_anchor2(Vector::ZERO);
    physics.impulse_joints.insert(rod_a, rod_b, prismatic, true);
}

/// The distance joint between the anchors (rapier's coupled linear axes, as
/// in its rope joint): its motor is the valve pair, its upper limit the far
/// end stop.
fn insert_stroke(
    physics: &mut PhysicsWorld,
    actuator: &ActuatorModel,
    stroke_m: f64,
    [section_a, section_b]: [RigidBodyHandle; 2],
) -> ImpulseJointHandle {
    let contracted = actuator.contracted_length_m;
    let stroke = GenericJointBuilder::new(JointAxesMask::empty())
        .coupled_axes(JointAxesMask::LIN_AXES)
        .local_anchor1(actuator.anchor_a_m.as_vec3())
        .local_anchor2(actuator.anchor_b_m.as_vec3())
        .limits(
            JointAxis::LinX,
            [contracted as f32, (contracted + stroke_m) as f32],
        )
        .motor_model(JointAxis::LinX, MotorModel::ForceBased);
    physics
        .impulse_joints
        .insert(section_a, section_b, stroke, true)
}

/// The near end stop: a sphere on section a centred on anchor a touches a
/// small sphere on section b at anchor b exactly at the contracted length.
/// The pair has a collision group of its own, so it touches nothing else.
fn insert_end_stop(
    physics: &mut PhysicsWorld,
    k: usize,
    actuator: &ActuatorModel,
    [section_a, section_b]: [RigidBodyHandle; 2],
) {
    let groups = InteractionGroups::new(stop_group(k), stop_group(k), InteractionTestMode::And);
    for (body, anchor, radius) in [
        (
            section_a,
            actuator.anchor_a_m,
            actuator.contracted_length_m - STOP_TIP_RADIUS_M,
        ),
        (section_b, actuator.anchor_b_m, STOP_TIP_RADIUS_M),
    ] {
        physics.colliders.insert_with_parent(
            ColliderBuilder::ball(radius as f32)
                .translation(anchor.as_vec3())
                .density(0.0)
                .friction(0.0)
                .friction_combine_rule(CoefficientCombineRule::Min)
                .restitution(0.0)
                .collision_groups(groups),
            body,
            &mut physics.bodies,
        );
    }
}

/// Sets an actuator's motor for its valve pair: push and pull are velocity
/// motors towards the air flow's top speed (each its own) capped at their
/// force; lock a
/// capped position motor at the extension it has now; passive a
/// zero-velocity motor capped at the seal friction.
pub(super) fn set_motor(
    joint: &mut GenericJoint,
    pair: ValvePair,
    params: &ActuatorParams,
    contracted_length_m: f64,
    extension_m: f64,
) {
    let (target_velocity, max_force) = match pair {
        ValvePair::Push => (params.max_speed_m_per_s as f32, params.push_force_n),
        ValvePair::Pull => (-(params.pull_speed() as f32), params.pull_force_n),
        ValvePair::Passive => (0.0, params.passive_friction_n),
        ValvePair::Lock => {
            // Section 2: "the joint stays locked at the current extension".
            let target = contracted_length_m + extension_m.clamp(0.0, params.stroke_m);
            joint.set_motor_position(
                JointAxis::LinX,
                target as f32,
                params.lock_stiffness_n_per_m as f32,
                params.lock_damping_n_s_per_m as f32,
            );
            joint.set_motor_max_force(JointAxis::LinX, params.lock_max_force_n as f32);
            return;
        }
    };
    joint.set_motor_velocity(JointAxis::LinX, target_velocity, MOTOR_GAIN_N_S_PER_M);
    joint.set_motor_max_force(JointAxis::LinX, max_force as f32);
}
