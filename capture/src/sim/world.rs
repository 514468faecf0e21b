//! One trial's rapier3d world: built in the rest pose, driven a control
//! step at a time, sampled at the end of each.

use std::sync::Arc;

use glam::DVec3;
use nonaped_schemas::contract::{
    ACTUATOR_COUNT, CONTROL_STEP_NS, FOOT_COUNT, Pose, StepSample, ValvePair,
};
use rapier3d::prelude::*;

use super::{actuators, ground, sections};
use crate::model::{self, BODY_COUNT, RobotModel};

/// The robot's colliders touch the ground (and the emulator's cage walls)
/// and nothing else of the robot.
pub(super) const ROBOT_GROUP: Group = Group::GROUP_1;
pub(super) const GROUND_GROUP: Group = Group::GROUP_2;

/// A valve delay in physics substeps of a 25 ms step: whole ones and the
/// fraction of one more.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ValveDelay {
    pub(super) whole: usize,
    /// In [0, 1); 0 within a billionth of a substep of a whole number.
    pub(super) fraction: f32,
}

impl ValveDelay {
    /// `delay_s` in substeps of a 25 ms step cut into `substeps`.
    pub(super) fn of(delay_s: f64, substeps: f64) -> ValveDelay {
        let substep_s = CONTROL_STEP_NS as f64 * 1e-9 / substeps;
        let exact = (delay_s / substep_s).max(0.0);
        let nearest = exact.round();
        if (exact - nearest).abs() < 1e-9 {
            return ValveDelay {
                whole: nearest as usize,
                fraction: 0.0,
            };
        }
        ValveDelay {
            whole: exact.floor() as usize,
            fraction: exact.fract() as f32,
        }
    }

    fn is_zero(&self) -> bool {
        self.whole == 0 && self.fraction == 0.0
    }
}

/// Collision groups of the robot's colliders: ground only.
pub(super) fn robot_groups() -> InteractionGroups {
    InteractionGroups::new(ROBOT_GROUP, GROUND_GROUP, InteractionTestMode::And)
}

pub(super) struct SimWorld {
    model: Arc<RobotModel>,
    physics: PhysicsWorld,
    /// Every body, in `/robot` order: sections, then each actuator's rods.
    bodies: Vec<RigidBodyHandle>,
    /// Per actuator, the distance joint between its anchors.
    strokes: Vec<ImpulseJointHandle>,
    feet: [ColliderHandle; FOOT_COUNT],
    ground: ColliderHandle,
    /// Per actuator, the valve pair its motor was last set for.
    pairs: [Option<ValvePair>; ACTUATOR_COUNT],
    /// With a valve delay: the words commanded in the last substeps, oldest
    /// first (the newest this substep's), as many as the delay reaches
    /// back; the word commanded now.
    delayed: std::collections::VecDeque<u32>,
    commanded: Option<u32>,
    /// The valve delay (zero: valves act at once).
    delay: ValveDelay,
    /// The friction of the ground's contacts now.
    ground_friction: f32,
}

impl SimWorld {
    /// A world with the robot at rest on the ground, in the middle of a
    /// cage of `cage_m` (length, width) if given; the GA's trials have none,
    /// as in the paper's simulation.
    pub(super) fn build(model: &Arc<RobotModel>, cage_m: Option<[f64; 2]>) -> SimWorld {
        let solver = &model.params.solver;
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -(solver.gravity_m_per_s2 as f32));
        let parameters = &mut physics.integration_parameters;
        parameters.dt = (CONTROL_STEP_NS as f64 * 1e-9 / f64::from(solver.substeps)) as f32;
        parameters.num_solver_iterations = solver.solver_iterations as usize;
        parameters.num_internal_pgs_iterations = solver.pgs_iterations as usize;
        parameters.num_internal_stabilization_iterations = solver.stabilization_iterations as usize;
        parameters.warmstart_joints = solver.warmstart_joints;
        parameters.normalized_allowed_linear_error = solver.allowed_penetration_m as f32;
        parameters.contact_softness.natural_frequency = solver.contact_natural_frequency_hz as f32;
        // No continuous collision detection: the robot's colliders touch the
        // ground, a half-space that nothing passes through between steps, and
        // the end stops' spheres, held together by the distance joint's
        // limit. rapier would otherwise sweep every fast body, the thin rods
        // always among them: 8 % of a trial's instructions.
        parameters.max_ccd_substeps = 0;

        let ground = ground::insert(&mut physics, &model.params.contact);
        let (mut bodies, feet) = sections::insert(&mut physics, model);
        let strokes = actuators::insert(&mut physics, model, &mut bodies);
        // After the robot, so that its handles are those of a world without.
        if let Some(cage_m) = cage_m {
            ground::insert_walls(&mut physics, &model.params.contact, cage_m);
        }
        debug_assert_eq!(bodies.len(), BODY_COUNT);
        SimWorld {
            model: Arc::clone(model),
            physics,
            bodies,
            strokes,
            feet,
            ground,
            pairs: [None; ACTUATOR_COUNT],
            delayed: std::collections::VecDeque::new(),
            commanded: None,
            delay: ValveDelay::of(
                model.params.actuator.valve_delay_s,
                f64::from(solver.substeps),
            ),
            ground_friction: model.params.contact.ground_friction as f32,
        }
    }

    /// The robot, at rest as built, turned by `yaw_rad` about the vertical
    /// through the world's origin and then moved by `shift_m` along the
    /// ground: where a trial that does not start from the rest pose starts.
    pub(super) fn place(&mut self, yaw_rad: f64, shift_m: [f64; 2]) {
        let turn = rapier3d::math::Pose::from_parts(
            Vector::new(shift_m[0] as f32, shift_m[1] as f32, 0.0),
            rapier3d::math::Rotation::from_rotation_z(yaw_rad as f32),
        );
        self.carry(turn);
    }

    /// Every body of the robot moved by `motion` (a rigid motion of the
    /// world), as it is.
    fn carry(&mut self, motion: rapier3d::math::Pose) {
        for &handle in &self.bodies {
            if let Some(body) = self.physics.bodies.get_mut(handle) {
                let pose = motion * *body.position();
                body.set_position(pose, true);
            }
        }
    }

    /// The friction of the ground and of the robot's colliders that touch
    /// it set to `friction` (the coefficient every contact with the ground
    /// then has); the end stops keep theirs.
    pub(super) fn set_ground_friction(&mut self, friction: f64) {
        let now = self.ground_friction;
        for (_, collider) in self.physics.colliders.iter_mut() {
            if collider.friction() == now {
                collider.set_friction(friction as f32);
            }
        }
        self.ground_friction = friction as f32;
    }

    /// The robot turned by `yaw_rad` about the vertical through its centre
    /// of mass and moved by `shift_m`, as it is (a nudge between trials).
    pub(super) fn nudge(&mut self, yaw_rad: f64, shift_m: [f64; 2]) {
        let centre = self.sample(0).center_of_mass_m;
        let to = |x: f64, y: f64| Vector::new(x as f32, y as f32, 0.0);
        let turn = rapier3d::math::Pose::from_translation(to(
            centre.x + shift_m[0],
            centre.y + shift_m[1],
        )) * rapier3d::math::Pose::from_rotation(
            rapier3d::math::Rotation::from_rotation_z(yaw_rad as f32),
        ) * rapier3d::math::Pose::from_translation(to(-centre.x, -centre.y));
        self.carry(turn);
        // Put down at rest.
        for &handle in &self.bodies {
            if let Some(body) = self.physics.bodies.get_mut(handle) {
                body.set_linvel(Vector::ZERO, true);
                body.set_angvel(Vector::ZERO, true);
            }
        }
    }

    /// Commands the valves for the steps that follow: at once, or, with a
    /// valve delay, as the air follows them that much later.
    pub(super) fn set_valves(&mut self, valves: u32) {
        if self.delay.is_zero() {
            self.apply_valves(valves);
        } else {
            self.commanded = Some(valves);
        }
    }

    /// Sets every actuator's motor from its valve pair.
    fn apply_valves(&mut self, valves: u32) {
        for k in 0..ACTUATOR_COUNT {
            let pair = ValvePair::of(valves, k);
            if self.pairs[k] == Some(pair) {
                continue;
            }
            let extension = self.extension(k);
            if let Some(joint) = self.physics.impulse_joints.get_mut(self.strokes[k], true) {
                actuators::set_motor(
                    &mut joint.data,
                    pair,
                    &self.model.params.actuator,
                    self.model.actuators[k].contracted_length_m,
                    extension,
                );
                self.pairs[k] = Some(pair);
            }
        }
    }

    /// One control step: the physics substeps of 25 ms.
    ///
    /// With a valve delay of w whole substeps and a fraction f, the air
    /// in substep j follows the word commanded in substep j − w − 1 for
    /// the first f of it and then the one of substep j − w: where the two
    /// differ, the substep is stepped in two, f and 1 − f of it long, so
    /// that the delay is continuous and not rounded to a substep.
    pub(super) fn step(&mut self) {
        for _ in 0..self.model.params.solver.substeps {
            let Some(commanded) = self.commanded else {
                self.physics.step();
                continue;
            };
            let ValveDelay { whole, fraction } = self.delay;
            self.delayed.push_back(commanded);
            while self.delayed.len() > whole + 2 {
                self.delayed.pop_front();
            }
            let n = self.delayed.len();
            let current = (n > whole).then(|| self.delayed[n - 1 - whole]);
            let earlier = (n > whole + 1).then(|| self.delayed[n - 2 - whole]);
            match current {
                // Nothing commanded has reached the pistons yet.
                None => self.physics.step(),
                Some(word) if fraction == 0.0 || earlier == Some(word) => {
                    self.apply_valves(word);
                    self.physics.step();
                }
                Some(word) => {
                    let dt = self.physics.integration_parameters.dt;
                    self.physics.integration_parameters.dt = dt * fraction;
                    self.physics.step();
                    self.apply_valves(word);
                    self.physics.integration_parameters.dt = dt * (1.0 - fraction);
                    self.physics.step();
                    self.physics.integration_parameters.dt = dt;
                }
            }
        }
    }

    /// World anchor points of actuator `k`.
    fn anchors(&self, k: usize) -> [Vector; 2] {
        let actuator = &self.model.actuators[k];
        [
            (actuator.section_a, actuator.anchor_a_m),
            (actuator.section_b, actuator.anchor_b_m),
        ]
        .map(|(section, anchor)| self.pose(section).transform_point(anchor.as_vec3()))
    }

    fn pose(&self, body: usize) -> &rapier3d::math::Pose {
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

    /// The state at the end of control step `step`.
    pub(super) fn sample(&self, step: u32) -> StepSample {
        let mut mass = 0.0f64;
        let mut weighted = DVec3::ZERO;
        let mut body_poses = Vec::with_capacity(BODY_COUNT);
        for &handle in &self.bodies {
            let body = &self.physics.bodies[handle];
            let m = f64::from(body.mass());
            weighted += body.center_of_mass().as_dvec3() * m;
            mass += m;
            let pose = body.position();
            body_poses.push(Some(Pose {
                translation_m: pose.translation.as_dvec3(),
                rotation: pose.rotation.as_dquat(),
            }));
        }
        let marker = self
            .pose(model::FRONT)
            .transform_point(self.model.marker_m.as_vec3());
        StepSample {
            step,
            time_ns: u64::from(step + 1) * CONTROL_STEP_NS,
            foot_contact: std::array::from_fn(|foot| self.foot_touches(foot)),
            actuator_extension_m: std::array::from_fn(|k| self.extension(k)),
            center_of_mass_m: weighted / mass,
            marker_m: marker.as_dvec3(),
            body_poses,
            sensed_feet: 0,
            contacts_missing: false,
            applied_valves: None,
            timing: None,
        }
    }
}

/// How far past either end of its stroke, as a share of the stroke, an
/// actuator may be before its joint is taken as broken. The solver lets an
/// end stop be passed by millimetres (2.4 mm at most over the committed
/// fixture's 1,260 samples); rods that have gone a quarter of the stroke
/// through their stop are no longer physics, and such a state goes on to
/// throw the robot tens of metres (docs/design.md, "The simulation").
const STROKE_OVERRUN: f64 = 0.25;

/// The least overrun taken as broken, whatever the stroke: the solver's
/// millimetres past a stop do not shrink with a shorter stroke (a robot
/// whose pistons have a stroke of 1 mm is not broken by them). The
/// nominal stroke's quarter, so that a robot of the nominal stroke or a
/// longer one is checked as before.
const MIN_OVERRUN_M: f64 = 0.025;

impl SimWorld {
    /// The physics held in `sample`: no NaN or infinity anywhere, and every
    /// actuator within its stroke, give or take [`STROKE_OVERRUN`] of it
    /// and at least [`MIN_OVERRUN_M`] (its joint held).
    pub(super) fn physics_held(&self, sample: &StepSample) -> bool {
        let stroke = self.model.params.actuator.stroke_m;
        let slack = (STROKE_OVERRUN * stroke).max(MIN_OVERRUN_M);
        sample.center_of_mass_m.is_finite()
            && sample
                .actuator_extension_m
                .iter()
                .all(|&e| (-slack..=stroke + slack).contains(&e))
            && sample
                .body_poses
                .iter()
                .flatten()
                .all(|p| p.translation_m.is_finite() && p.rotation.is_finite())
    }
}
