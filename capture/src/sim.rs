//! The rapier3d simulation of the robot (section 2, "The Simulated Robot").
//!
//! 27 rigid bodies: three sections (frame tubes, legs and feet as capsules
//! and spheres) and 24 rods. Each rod is ball-jointed to a section; the two
//! rods of an actuator are joined by a prismatic joint along the actuator.
//! Only the robot's colliders and the ground interact.
//!
//! The actuator's force (push 47.1 N, pull 39.6 N, the lock's hold, passive
//! seal friction) and the end stops of its 100 mm stroke act along the
//! prismatic joint's axis, which is the line between the actuator's two
//! anchors. We solve them where they end up, between the two sections'
//! anchors, so the rods follow through their ball and prismatic joints
//! without carrying the load: routing 47 N through 28 g rods as prismatic
//! motors and limits does not converge in rapier's iterative solver (with
//! every actuator locked the robot crept 2 cm in 5 s and the end stops gave
//! 17 mm).
//!
//! The valve pair is the motor, and the extended end stop the upper limit,
//! of a distance joint between the anchors (rapier's coupled linear axes, as
//! in its rope joint). That limit holds the far end only, so the contracted
//! end stop is a contact: a sphere on section a centred on anchor a touches a
//! small sphere on section b at anchor b exactly at the contracted length,
//! and the contact solver keeps them from coming closer. Each actuator's pair
//! has a collision group of its own, so a stop sphere touches nothing else.
//!
//! Valve pairs as motors on the anchor distance: push and pull are velocity
//! motors towards the air flow's top speed capped at their force; lock a
//! capped position motor at the extension it had when it locked; passive a
//! zero-velocity motor capped at the seal friction.
//!
//! Every trial builds a fresh world in the rest pose, so results depend on
//! the schedule alone, whatever thread runs it; `enhanced-determinism` makes
//! them bit-identical across runs.

use std::sync::Arc;

use nonaped_schemas::{ACTUATOR_COUNT, CONTROL_STEP_NS, FOOT_COUNT, TRIAL_STEPS, proto};
use rapier3d::prelude::*;

use crate::model::{self, BODY_COUNT, RobotModel, SECTION_COUNT, foot_location};
use crate::params::{ParamsError, RobotParams};
use crate::robot::{BodyPose, Robot, RobotError, StepSample, Trial, ValvePair, ValveSchedule};

const ROBOT_GROUP: Group = Group::GROUP_1;
const GROUND_GROUP: Group = Group::GROUP_2;
/// Radius of the small sphere at anchor b of an end stop.
const STOP_TIP_RADIUS_M: f64 = 0.005;

/// Collision group of actuator `k`'s end-stop pair: one bit each, after the
/// robot and ground bits.
fn stop_group(k: usize) -> Group {
    Group::from_bits_retain(1 << (k + 2))
}
/// Velocity gain of the push, pull and passive motors, N s/m: large, so
/// that the force cap is what limits them.
const MOTOR_GAIN_N_S_PER_M: f32 = 1.0e4;

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct SimRobot {
    model: Arc<RobotModel>,
}

impl SimRobot {
    /// A simulated robot with a validated parameter set.
    pub fn new(params: RobotParams) -> Result<SimRobot, ParamsError> {
        params.validate()?;
        Ok(SimRobot {
            model: Arc::new(RobotModel::new(&params)),
        })
    }

    /// The geometry it simulates.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Runs one trial in a fresh world.
    pub fn simulate(&self, schedule: &ValveSchedule) -> Result<Trial, RobotError> {
        let mut world = SimWorld::build(&self.model);
        let mut samples = Vec::with_capacity(TRIAL_STEPS as usize);
        for (step, &valves) in schedule.steps().iter().enumerate() {
            let step = step as u32;
            world.set_valves(valves);
            for _ in 0..self.model.params.solver.substeps {
                world.physics.step();
            }
            let sample = world.sample(step);
            if !sample_is_finite(&sample) {
                return Err(RobotError::Diverged { step });
            }
            samples.push(sample);
        }
        Ok(Trial { samples })
    }
}

impl Robot for SimRobot {
    fn kind(&self) -> proto::RobotKind {
        proto::RobotKind::Sim
    }

    fn description(&self) -> proto::RobotDescription {
        self.model.description()
    }

    fn run_trial(&mut self, schedule: &ValveSchedule) -> Result<Trial, RobotError> {
        self.simulate(schedule)
    }

    fn try_clone(&self) -> Option<Box<dyn Robot>> {
        Some(Box::new(self.clone()))
    }
}

fn sample_is_finite(sample: &StepSample) -> bool {
    sample.center_of_mass_m.iter().all(|v| v.is_finite())
        && sample.actuator_extension_m.iter().all(|v| v.is_finite())
        && sample.body_poses.iter().all(|p| {
            p.position_m
                .iter()
                .chain(&p.rotation)
                .all(|v| v.is_finite())
        })
}

/// Per-actuator state kept between control steps.
#[derive(Debug, Clone, Copy)]
struct ActuatorState {
    pair: Option<ValvePair>,
}

struct SimWorld<'m> {
    model: &'m RobotModel,
    physics: PhysicsWorld,
    bodies: Vec<RigidBodyHandle>,
    /// Per actuator, the distance joint between its anchors.
    strokes: Vec<ImpulseJointHandle>,
    feet: Vec<ColliderHandle>,
    ground: ColliderHandle,
    states: [ActuatorState; ACTUATOR_COUNT],
}

fn v3(p: model::Vec3) -> Vector {
    Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

impl<'m> SimWorld<'m> {
    fn build(model: &'m RobotModel) -> SimWorld<'m> {
        let p = &model.params;
        let g = &p.geometry;
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -(p.solver.gravity_m_per_s2 as f32));
        let dt = (CONTROL_STEP_NS as f64 * 1e-9 / f64::from(p.solver.substeps)) as f32;
        physics.integration_parameters.dt = dt;
        physics.integration_parameters.num_solver_iterations = p.solver.solver_iterations as usize;
        physics.integration_parameters.num_internal_pgs_iterations =
            p.solver.pgs_iterations as usize;
        physics.integration_parameters.warmstart_joints = p.solver.warmstart_joints;
        physics
            .integration_parameters
            .normalized_allowed_linear_error = p.solver.allowed_penetration_m as f32;
        physics
            .integration_parameters
            .contact_softness
            .natural_frequency = p.solver.contact_natural_frequency_hz as f32;

        let friction = p.contact.ground_friction as f32;
        let restitution = p.contact.restitution as f32;
        let robot_groups =
            InteractionGroups::new(ROBOT_GROUP, GROUND_GROUP, InteractionTestMode::And);
        let ground_body = physics.bodies.insert(RigidBodyBuilder::fixed());
        let ground = physics.colliders.insert_with_parent(
            ColliderBuilder::cuboid(50.0, 50.0, 0.5)
                .translation(Vector::new(0.0, 0.0, -0.5))
                .friction(friction)
                .restitution(restitution)
                .collision_groups(InteractionGroups::new(
                    GROUND_GROUP,
                    ROBOT_GROUP,
                    InteractionTestMode::And,
                )),
            ground_body,
            &mut physics.bodies,
        );

        let mut bodies = Vec::with_capacity(BODY_COUNT);
        let mut feet = vec![ColliderHandle::invalid(); FOOT_COUNT];
        for (s, section) in model.sections.iter().enumerate() {
            let body = physics.bodies.insert(
                RigidBodyBuilder::dynamic()
                    .translation(v3(section.rest_position_m))
                    .can_sleep(false),
            );
            // Mass spread over the frame's colliders by volume, so the
            // inertia is a frame's; the payload is a sphere at the centroid.
            let tube = g.frame_tube_radius_m;
            let mut parts: Vec<(ColliderBuilder, f64, Option<usize>)> = Vec::new();
            for i in 0..3 {
                let a = section.corners_m[i];
                let b = section.corners_m[(i + 1) % 3];
                let foot = section.feet_m[i];
                parts.push((
                    ColliderBuilder::capsule_from_endpoints(v3(a), v3(b), tube as f32),
                    capsule_volume(a, b, tube),
                    None,
                ));
                parts.push((
                    ColliderBuilder::capsule_from_endpoints(v3(a), v3(foot), tube as f32),
                    capsule_volume(a, foot, tube),
                    None,
                ));
                let foot_index = match i {
                    0 => 2 * s,
                    1 => 2 * s + 1,
                    _ => 6 + s,
                };
                parts.push((
                    ColliderBuilder::ball(g.foot_radius_m as f32).translation(v3(foot)),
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
                        .friction(friction)
                        .restitution(restitution)
                        .collision_groups(robot_groups),
                    body,
                    &mut physics.bodies,
                );
                if let Some(foot) = foot_index {
                    feet[foot] = handle;
                }
            }
            if section.payload_kg > 0.0 {
                physics.colliders.insert_with_parent(
                    ColliderBuilder::ball(g.payload_radius_m as f32)
                        .mass(section.payload_kg as f32)
                        .collision_groups(InteractionGroups::none()),
                    body,
                    &mut physics.bodies,
                );
            }
            bodies.push(body);
        }
        debug_assert!(feet.iter().enumerate().all(|(i, h)| {
            let (section, _) = foot_location(i);
            *h != ColliderHandle::invalid() && section < SECTION_COUNT
        }));

        let mut strokes = Vec::with_capacity(ACTUATOR_COUNT);
        let stroke_m = p.actuator.stroke_m;
        let rod_mass = model.rod_mass_kg() as f32;
        for (k, actuator) in model.actuators.iter().enumerate() {
            let [qx, qy, qz, qw] = model.rod_rest_rotation(k);
            let rotation = Rotation::from_xyzw(qx as f32, qy as f32, qz as f32, qw as f32);
            let length = actuator.rod_length_m as f32;
            let mut rod = |origin: model::Vec3, tip: f32| {
                let body = physics.bodies.insert(
                    RigidBodyBuilder::dynamic()
                        .pose(Pose::from_parts(v3(origin), rotation))
                        .angular_damping(p.solver.rod_angular_damping as f32)
                        .can_sleep(false),
                );
                physics.colliders.insert_with_parent(
                    ColliderBuilder::capsule_from_endpoints(
                        Vector::ZERO,
                        Vector::new(tip, 0.0, 0.0),
                        g.rod_radius_m as f32,
                    )
                    .mass(rod_mass)
                    .friction(friction)
                    .restitution(restitution)
                    .collision_groups(robot_groups),
                    body,
                    &mut physics.bodies,
                );
                body
            };
            let rod_a = rod(actuator.rest_anchor_a_m, length);
            let rod_b = rod(actuator.rest_anchor_b_m, -length);
            debug_assert_eq!(bodies.len(), actuator.rod_a);
            bodies.push(rod_a);
            bodies.push(rod_b);

            let section_a = bodies[actuator.section_a];
            let section_b = bodies[actuator.section_b];
            physics.impulse_joints.insert(
                section_a,
                rod_a,
                SphericalJointBuilder::new()
                    .local_anchor1(v3(actuator.anchor_a_m))
                    .local_anchor2(Vector::ZERO),
                true,
            );
            physics.impulse_joints.insert(
                section_b,
                rod_b,
                SphericalJointBuilder::new()
                    .local_anchor1(v3(actuator.anchor_b_m))
                    .local_anchor2(Vector::ZERO),
                true,
            );
            // Joint coordinate = extension: anchor 1 is where rod b's origin
            // sits when fully contracted.
            let prismatic = PrismaticJointBuilder::new(Vector::X)
                .local_anchor1(Vector::new(actuator.contracted_length_m as f32, 0.0, 0.0))
                .local_anchor2(Vector::ZERO);
            physics.impulse_joints.insert(rod_a, rod_b, prismatic, true);
            let contracted = actuator.contracted_length_m;
            let stroke = GenericJointBuilder::new(JointAxesMask::empty())
                .coupled_axes(JointAxesMask::LIN_AXES)
                .local_anchor1(v3(actuator.anchor_a_m))
                .local_anchor2(v3(actuator.anchor_b_m))
                .limits(
                    JointAxis::LinX,
                    [contracted as f32, (contracted + stroke_m) as f32],
                )
                .motor_model(JointAxis::LinX, MotorModel::ForceBased);
            strokes.push(
                physics
                    .impulse_joints
                    .insert(section_a, section_b, stroke, true),
            );
            let stop_groups =
                InteractionGroups::new(stop_group(k), stop_group(k), InteractionTestMode::And);
            for (body, anchor, radius) in [
                (
                    section_a,
                    actuator.anchor_a_m,
                    contracted - STOP_TIP_RADIUS_M,
                ),
                (section_b, actuator.anchor_b_m, STOP_TIP_RADIUS_M),
            ] {
                physics.colliders.insert_with_parent(
                    ColliderBuilder::ball(radius as f32)
                        .translation(v3(anchor))
                        .density(0.0)
                        .friction(0.0)
                        .friction_combine_rule(CoefficientCombineRule::Min)
                        .restitution(0.0)
                        .collision_groups(stop_groups),
                    body,
                    &mut physics.bodies,
                );
            }
        }

        SimWorld {
            model,
            physics,
            bodies,
            feet,
            ground,
            strokes,
            states: [ActuatorState { pair: None }; ACTUATOR_COUNT],
        }
    }

    /// Sets every actuator's motor from its valve pair.
    fn set_valves(&mut self, valves: u32) {
        let a = &self.model.params.actuator;
        for k in 0..ACTUATOR_COUNT {
            let pair = ValvePair::of(valves, k);
            if self.states[k].pair == Some(pair) {
                continue;
            }
            let contracted = self.model.actuators[k].contracted_length_m;
            let extension = self.extension(k);
            let Some(joint) = self.physics.impulse_joints.get_mut(self.strokes[k], true) else {
                continue;
            };
            let data = &mut joint.data;
            let speed = a.max_speed_m_per_s as f32;
            let (target_velocity, max_force) = match pair {
                ValvePair::Push => (speed, a.push_force_n),
                ValvePair::Pull => (-speed, a.pull_force_n),
                ValvePair::Passive => (0.0, a.passive_friction_n),
                ValvePair::Lock => {
                    // Section 2: "the joint stays locked at the current extension".
                    let target = contracted + extension.clamp(0.0, a.stroke_m);
                    data.set_motor_position(
                        JointAxis::LinX,
                        target as f32,
                        a.lock_stiffness_n_per_m as f32,
                        a.lock_damping_n_s_per_m as f32,
                    );
                    data.set_motor_max_force(JointAxis::LinX, a.lock_max_force_n as f32);
                    self.states[k].pair = Some(pair);
                    continue;
                }
            };
            data.set_motor_velocity(JointAxis::LinX, target_velocity, MOTOR_GAIN_N_S_PER_M);
            data.set_motor_max_force(JointAxis::LinX, max_force as f32);
            self.states[k].pair = Some(pair);
        }
    }

    /// World anchor points of actuator `k`.
    fn anchors(&self, k: usize) -> [Vector; 2] {
        let actuator = &self.model.actuators[k];
        [
            (actuator.section_a, actuator.anchor_a_m),
            (actuator.section_b, actuator.anchor_b_m),
        ]
        .map(|(section, anchor)| self.pose(section).transform_point(v3(anchor)))
    }

    fn pose(&self, body: usize) -> &Pose {
        self.physics.bodies[self.bodies[body]].position()
    }

    /// Actuator `k`'s extension from fully contracted: anchor distance less
    /// the contracted length.
    fn extension(&self, k: usize) -> f64 {
        let [point_a, point_b] = self.anchors(k);
        f64::from((point_b - point_a).length()) - self.model.actuators[k].contracted_length_m
    }

    fn foot_touches(&self, foot: usize) -> bool {
        let threshold = self.model.params.contact.contact_threshold_m as f32;
        self.physics
            .narrow_phase
            .contact_pair(self.ground, self.feet[foot])
            .is_some_and(|pair| {
                pair.manifolds()
                    .iter()
                    .flat_map(|manifold| manifold.points.iter())
                    .any(|point| point.dist <= threshold)
            })
    }

    fn sample(&self, step: u32) -> StepSample {
        let mut mass = 0.0f64;
        let mut weighted = [0.0f64; 3];
        let mut body_poses = Vec::with_capacity(BODY_COUNT);
        for &handle in &self.bodies {
            let body = &self.physics.bodies[handle];
            let m = f64::from(body.mass());
            let com = body.center_of_mass();
            weighted[0] += m * f64::from(com.x);
            weighted[1] += m * f64::from(com.y);
            weighted[2] += m * f64::from(com.z);
            mass += m;
            let pose = body.position();
            let q = pose.rotation;
            body_poses.push(BodyPose {
                position_m: [
                    f64::from(pose.translation.x),
                    f64::from(pose.translation.y),
                    f64::from(pose.translation.z),
                ],
                rotation: [
                    f64::from(q.x),
                    f64::from(q.y),
                    f64::from(q.z),
                    f64::from(q.w),
                ],
            });
        }
        let marker = self
            .pose(model::FRONT)
            .transform_point(v3(self.model.marker_m));
        StepSample {
            step,
            time_ns: u64::from(step + 1) * CONTROL_STEP_NS,
            foot_contact: std::array::from_fn(|foot| self.foot_touches(foot)),
            actuator_extension_m: std::array::from_fn(|k| self.extension(k)),
            center_of_mass_m: weighted.map(|w| w / mass),
            marker_m: [
                f64::from(marker.x),
                f64::from(marker.y),
                f64::from(marker.z),
            ],
            body_poses,
        }
    }
}

fn capsule_volume(a: model::Vec3, b: model::Vec3, radius: f64) -> f64 {
    let length = model::norm(model::sub(b, a));
    std::f64::consts::PI * radius * radius * length + sphere_volume(radius)
}

fn sphere_volume(radius: f64) -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * radius.powi(3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nonaped_schemas::{GAIT_STEPS, INIT_STEPS};
    use rand::{Rng, SeedableRng};

    fn robot() -> SimRobot {
        SimRobot::new(RobotParams::default()).expect("defaults valid")
    }

    fn constant(valves: u32) -> ValveSchedule {
        ValveSchedule::new(vec![valves; TRIAL_STEPS as usize]).expect("valid")
    }

    /// Every actuator in the same valve-pair state.
    fn all(pair: ValvePair) -> u32 {
        let bits = match pair {
            ValvePair::Passive => 0b00,
            ValvePair::Push => 0b01,
            ValvePair::Pull => 0b10,
            ValvePair::Lock => 0b11,
        };
        (0..ACTUATOR_COUNT).fold(0, |word, k| word | bits << (2 * k))
    }

    fn worst_overrun_m(trial: &Trial, stroke_m: f64) -> f64 {
        trial
            .samples
            .iter()
            .flat_map(|s| s.actuator_extension_m)
            .map(|e| (-e).max(e - stroke_m).max(0.0))
            .fold(0.0, f64::max)
    }

    #[test]
    fn passive_robot_settles_and_stays_put_within_2_mm_and_half_a_mm_a_second() {
        let trial = robot().simulate(&constant(0)).expect("trial runs");
        let start = trial.samples[0].center_of_mass_m;
        let mut worst = 0.0f64;
        for sample in &trial.samples {
            let d = model::norm(model::sub(sample.center_of_mass_m, start));
            worst = worst.max(d);
        }
        let last = &trial.samples[trial.samples.len() - 1];
        let late = &trial.samples[trial.samples.len() - 41];
        let drift = model::norm(model::sub(last.center_of_mass_m, late.center_of_mass_m));
        println!(
            "passive: worst centre-of-mass excursion {:.3} mm, last second drift {:.4} mm",
            worst * 1e3,
            drift * 1e3
        );
        assert!(worst < 2e-3, "centre of mass moved {worst} m");
        assert!(drift < 5e-4, "still moving: {drift} m over the last second");
        // Resting on its six lower feet, none of the upper ones.
        assert_eq!(&last.foot_contact[..6], &[true; 6]);
        assert_eq!(&last.foot_contact[6..], &[false; 3]);
    }

    #[test]
    fn pushing_extends_to_the_end_stop_and_pulling_retracts_to_it() {
        let robot = robot();
        let stroke = robot.model().params.actuator.stroke_m;
        let push = robot
            .simulate(&constant(all(ValvePair::Push)))
            .expect("push");
        let pushed = push.samples.last().expect("samples").actuator_extension_m;
        let overrun_push = worst_overrun_m(&push, stroke);
        for (k, e) in pushed.iter().enumerate() {
            assert!(
                (e - stroke).abs() < 5e-3,
                "actuator {k} at {e} m after pushing"
            );
        }
        // Push for 100 steps, then pull.
        let mut steps = vec![all(ValvePair::Push); 100];
        steps.extend(vec![all(ValvePair::Pull); 110]);
        let pull = robot
            .simulate(&ValveSchedule::new(steps).expect("valid"))
            .expect("pull");
        let overrun_pull = worst_overrun_m(&pull, stroke);
        let pulled = pull.samples.last().expect("samples").actuator_extension_m;
        for (k, e) in pulled.iter().enumerate() {
            assert!(e.abs() < 5e-3, "actuator {k} at {e} m after pulling");
        }
        println!(
            "end stops: worst overrun {:.2} mm pushing, {:.2} mm pulling",
            overrun_push * 1e3,
            overrun_pull * 1e3
        );
        assert!(overrun_push.max(overrun_pull) < 5e-3);
    }

    #[test]
    fn one_actuator_pushing_extends_only_it_beyond_the_others() {
        let robot = robot();
        let mut steps = vec![0u32; INIT_STEPS as usize];
        steps.extend(vec![0b01; GAIT_STEPS as usize]);
        let trial = robot
            .simulate(&ValveSchedule::new(steps).expect("valid"))
            .expect("trial");
        let before = trial.samples[INIT_STEPS as usize - 1].actuator_extension_m[0];
        let after = trial.samples[(INIT_STEPS + 20) as usize].actuator_extension_m[0];
        assert!(
            after > before + 0.02,
            "actuator 1 went from {before} to {after}"
        );
    }

    #[test]
    fn locked_actuators_hold_their_extension() {
        let robot = robot();
        // Push for 8 steps to mid-stroke, then lock everything.
        let mut steps = vec![all(ValvePair::Push); 4];
        steps.extend(vec![all(ValvePair::Lock); 206]);
        let trial = robot
            .simulate(&ValveSchedule::new(steps).expect("valid"))
            .expect("trial");
        let at_lock = trial.samples[5].actuator_extension_m;
        let end = trial.samples[209].actuator_extension_m;
        for k in 0..ACTUATOR_COUNT {
            assert!(
                (end[k] - at_lock[k]).abs() < 3e-3,
                "actuator {k}: {} m at lock, {} m at the end",
                at_lock[k],
                end[k]
            );
        }
    }

    #[test]
    fn long_random_schedules_stay_finite_and_within_bounds() {
        let robot = robot();
        let stroke = robot.model().params.actuator.stroke_m;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut worst = 0.0f64;
        for _ in 0..4 {
            // Valves change every step: the harshest schedule there is.
            let steps = (0..TRIAL_STEPS)
                .map(|_| rng.random_range(0..1u32 << 24))
                .collect();
            let trial = robot
                .simulate(&ValveSchedule::new(steps).expect("valid"))
                .expect("no divergence");
            worst = worst.max(worst_overrun_m(&trial, stroke));
            for sample in &trial.samples {
                let [x, y, z] = sample.center_of_mass_m;
                assert!(
                    x.abs() < 5.0 && y.abs() < 5.0 && (0.0..2.0).contains(&z),
                    "{x} {y} {z}"
                );
            }
        }
        // Every valve drawn anew every step: harsher than any genome, whose
        // valves switch twice a cycle of at least 10 steps (tested in
        // nonaped-evolve).
        println!(
            "every-step random valves: worst end-stop overrun {:.2} mm",
            worst * 1e3
        );
        assert!(worst < 5e-3, "overrun {worst} m");
    }

    #[test]
    fn the_same_schedule_gives_bit_identical_samples() {
        let robot = robot();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let steps: Vec<u32> = (0..TRIAL_STEPS)
            .map(|_| rng.random_range(0..1u32 << 24))
            .collect();
        let schedule = ValveSchedule::new(steps).expect("valid");
        let a = robot.simulate(&schedule).expect("a");
        let b = robot.clone().simulate(&schedule).expect("b");
        assert_eq!(a, b);
    }
}
