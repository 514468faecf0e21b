//! The rapier3d simulation of the robot (section 2, "The Simulated Robot").
//!
//! 27 rigid bodies: three sections (frame tubes, legs and feet as capsules
//! and spheres) and 24 rods. Each rod is ball-jointed to a section; the two
//! rods of an actuator are joined by a prismatic joint along the actuator.
//! Only the robot's colliders and the ground interact (and, in the
//! emulator's world, the cage's walls).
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
//!
//! The world is built in three parts, in this order (the order bodies,
//! colliders and joints are inserted is part of what makes a run
//! reproducible): the ground ([`ground`]), the three sections with their
//! frames, legs and feet ([`sections`]), and the twelve actuators with their
//! rods, joints, motors and end stops ([`actuators`]); [`world`] steps it and
//! samples it.

mod actuators;
mod ground;
mod sections;
mod world;

use std::sync::Arc;

use nonaped_schemas::contract::{
    FOOT_COUNT, Fitness, Observation, RobotGeometry, StepSample, TRIAL_STEPS, Trial, ValvePair,
    ValveSchedule,
};
use nonaped_schemas::proto;

use crate::model::RobotModel;
use crate::robot::{Robot, RobotError};
use nonaped_schemas::params::{ParamsError, RobotParams};
use world::SimWorld;

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct SimRobot {
    model: Arc<RobotModel>,
    /// Its trials observed as this robot observes them (a replay of a
    /// robot's record); `None`: the simulation's own view.
    observation: Option<Observation>,
}

impl SimRobot {
    /// A simulated robot with a validated parameter set.
    pub fn new(params: RobotParams) -> Result<SimRobot, ParamsError> {
        params.validate()?;
        Ok(SimRobot {
            model: Arc::new(RobotModel::new(&params)),
            observation: None,
        })
    }

    /// The same robot, its trials ([`Robot::run_trial`]) observed
    /// `observation`'s way ([`SimRobot::simulate_observed`]).
    pub fn observed_as(self, observation: Observation) -> SimRobot {
        SimRobot {
            observation: Some(observation),
            ..self
        }
    }

    /// The geometry it simulates.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Runs one trial in a fresh world; its fitness is the centre of mass's
    /// forward displacement over the gait (section 2).
    pub fn simulate(&self, schedule: &ValveSchedule) -> Result<Trial, RobotError> {
        let mut world = SimWorld::build(&self.model, None);
        let samples = run_schedule(&mut world, schedule, |_| {})?;
        let fitness = gait_fitness(&samples)?;
        Ok(Trial {
            samples,
            fitness,
            evidence: None,
        })
    }

    /// Runs one trial in a fresh world as a robot observing it `observation`'s
    /// way would: its contacts read by that robot's sensors (a foot's lowest
    /// point within their range, on the feet it senses), and, after the
    /// gait, the actuators retracted for the robot's settle, so that the
    /// fitness's `settled_marker_displacement_m` is the marker's from at
    /// rest before the trial to at rest after it in the ground plane, what
    /// that robot's camera measures. Poses, centre of mass and fitness are
    /// the simulation's own.
    ///
    /// The robot starts at rest as built, placed as `start` says.
    pub fn simulate_observed(
        &self,
        schedule: &ValveSchedule,
        observation: &Observation,
        start: Start,
    ) -> Result<Trial, RobotError> {
        self.observed_in(schedule, observation, start, None)
    }

    /// [`SimRobot::simulate_observed`] in a cage of `cage_m` (length along
    /// x, width along y, metres, centred on the world's origin, the
    /// emulator's walls): a trial of a robot that may have met its cage's
    /// walls, simulated with them, `start` placing it where it started
    /// ([`Start::marker_at`]).
    pub fn simulate_observed_in_cage(
        &self,
        schedule: &ValveSchedule,
        observation: &Observation,
        start: Start,
        cage_m: [f64; 2],
    ) -> Result<Trial, RobotError> {
        self.observed_in(schedule, observation, start, Some(cage_m))
    }

    /// The marker's positions at the end of each of the first `steps`
    /// control steps of a trial from `start` without walls: the same as the
    /// samples' of [`SimRobot::simulate_observed`]'s trial from `start`
    /// (sensing moves nothing), for the cost of those steps alone (where a
    /// trial's gait began to take it, [`path_at`](nonaped_schemas::contract::path_at)).
    /// A step the physics does not hold is the divergence it is; what the
    /// steps after these would do is not simulated.
    pub fn marker_path(
        &self,
        schedule: &ValveSchedule,
        start: Start,
        steps: usize,
    ) -> Result<Vec<glam::DVec3>, RobotError> {
        let mut world = self.world_at(start, None);
        let words = &schedule.steps()[..steps.min(schedule.steps().len())];
        let samples = run_steps(&mut world, words, |_| {})?;
        Ok(samples.into_iter().map(|s| s.marker_m).collect())
    }

    /// Where the marker is in the rest pose as built, in the ground plane,
    /// metres.
    pub fn rest_marker_m(&self) -> glam::DVec2 {
        SimWorld::build(&self.model, None)
            .sample(0)
            .marker_m
            .truncate()
    }

    /// A fresh world, in a cage of `cage_m` if given, the robot at rest
    /// as built placed as `start` says.
    fn world_at(&self, start: Start, cage_m: Option<[f64; 2]>) -> SimWorld {
        let mut world = SimWorld::build(&self.model, cage_m);
        if start != Start::REST {
            world.place(start.yaw_rad, start.shift_m);
        }
        world
    }

    fn observed_in(
        &self,
        schedule: &ValveSchedule,
        observation: &Observation,
        start: Start,
        cage_m: Option<[f64; 2]>,
    ) -> Result<Trial, RobotError> {
        let sensors = FootSensors::new(&self.model);
        let mut world = self.world_at(start, cage_m);
        let rest = world.sample(0).marker_m;
        let samples = run_schedule(&mut world, schedule, |sample| {
            let read =
                sensors.within(sample, observation.contact_threshold_m) & observation.sensed_feet;
            sample.foot_contact = std::array::from_fn(|foot| read >> foot & 1 == 1);
            sample.sensed_feet = observation.sensed_feet;
        })?;
        world.set_valves(ValvePair::Pull.everywhere());
        for _ in 0..observation.settle_steps() {
            world.step();
        }
        let at_rest = world.sample(TRIAL_STEPS);
        let settled = at_rest.marker_m;
        if !world.physics_held(&at_rest) {
            return Err(RobotError::Diverged { step: TRIAL_STEPS });
        }
        let mut fitness = gait_fitness(&samples)?;
        let moved = settled - rest;
        fitness.settled_marker_displacement_m = Some(glam::DVec3::new(moved.x, moved.y, 0.0));
        Ok(Trial {
            samples,
            fitness,
            evidence: None,
        })
    }
}

/// Drives `world` through `schedule`, a control step a word, and samples
/// the end of each step (`sensed` sees each sample first); a step whose
/// state is not finite, or has an actuator through its end stop, is the
/// divergence it is.
fn run_schedule(
    world: &mut SimWorld,
    schedule: &ValveSchedule,
    sensed: impl FnMut(&mut StepSample),
) -> Result<Vec<StepSample>, RobotError> {
    run_steps(world, schedule.steps(), sensed)
}

/// [`run_schedule`] over `words`, a schedule's first steps.
fn run_steps(
    world: &mut SimWorld,
    words: &[u32],
    mut sensed: impl FnMut(&mut StepSample),
) -> Result<Vec<StepSample>, RobotError> {
    let mut samples = Vec::with_capacity(words.len());
    for (step, &valves) in words.iter().enumerate() {
        let step = step as u32;
        world.set_valves(valves);
        world.step();
        let mut sample = world.sample(step);
        if !world.physics_held(&sample) {
            return Err(RobotError::Diverged { step });
        }
        sensed(&mut sample);
        samples.push(sample);
    }
    Ok(samples)
}

/// The simulation's fitness of a trial's samples (section 2).
fn gait_fitness(samples: &[StepSample]) -> Result<Fitness, RobotError> {
    Fitness::center_of_mass_displacement(samples).ok_or_else(|| {
        RobotError::Failure(format!(
            "a trial of {} steps has no gait to measure",
            samples.len()
        ))
    })
}

/// Where a trial starts: the rest pose turned by `yaw_rad` about the
/// vertical through the world's origin, then moved by `shift_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    pub yaw_rad: f64,
    pub shift_m: [f64; 2],
}

impl Start {
    /// The rest pose as built, in the middle.
    pub const REST: Start = Start {
        yaw_rad: 0.0,
        shift_m: [0.0, 0.0],
    };

    /// Turned by `yaw_rad`, in the middle.
    pub fn turned(yaw_rad: f64) -> Start {
        Start {
            yaw_rad,
            shift_m: [0.0, 0.0],
        }
    }

    /// Turned by `yaw_rad` and moved so that the marker, at `rest_marker_m`
    /// in the rest pose ([`SimRobot::rest_marker_m`]), is at `marker_m`.
    pub fn marker_at(yaw_rad: f64, rest_marker_m: glam::DVec2, marker_m: glam::DVec2) -> Start {
        let turned = glam::DVec2::from_angle(yaw_rad).rotate(rest_marker_m);
        let shift = marker_m - turned;
        Start {
            yaw_rad,
            shift_m: [shift.x, shift.y],
        }
    }
}

/// The robot's contact sensors as the physical robot's read (section 3):
/// a foot touches when its lowest point is within the sensors' range of
/// the ground, whatever the physics' contacts.
struct FootSensors {
    geometry: RobotGeometry,
    radii_m: Vec<f64>,
}

impl FootSensors {
    fn new(model: &RobotModel) -> FootSensors {
        let description = model.description();
        FootSensors {
            geometry: RobotGeometry::new(&description),
            radii_m: description.feet.iter().map(|f| f.radius_m).collect(),
        }
    }

    /// Bit i set when foot i's lowest point is within `threshold_m` of the
    /// ground.
    fn within(&self, sample: &StepSample, threshold_m: f64) -> u16 {
        (0..FOOT_COUNT).fold(0, |bits, i| {
            let low = self
                .geometry
                .foot(&sample.body_poses, i)
                .map_or(f64::INFINITY, |c| c.z - self.radii_m[i]);
            bits | (u16::from(low <= threshold_m) << i)
        })
    }
}

/// A world that lasts from trial to trial, as the physical robot does: the
/// emulator's robot, which stays where its last trial left it.
pub struct LiveWorld {
    model: Arc<RobotModel>,
    world: SimWorld,
    sensors: FootSensors,
    cage_m: Option<[f64; 2]>,
    steps: u64,
}

impl std::fmt::Debug for LiveWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveWorld")
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

impl LiveWorld {
    /// The robot at rest in the middle of a cage of `cage_m` (length along
    /// x, width along y, metres), whose walls it cannot leave.
    pub fn new(robot: &SimRobot, cage_m: [f64; 2]) -> LiveWorld {
        LiveWorld::build(robot, Some(cage_m))
    }

    fn build(robot: &SimRobot, cage_m: Option<[f64; 2]>) -> LiveWorld {
        let model = Arc::clone(&robot.model);
        LiveWorld {
            world: SimWorld::build(&model, cage_m),
            cage_m,
            sensors: FootSensors::new(&model),
            model,
            steps: 0,
        }
    }

    /// Back at rest in the middle of the cage.
    pub fn return_to_start(&mut self) {
        self.world = SimWorld::build(&self.model, self.cage_m);
    }

    /// The ground's friction from now on (a floor that is not the same
    /// everywhere, or from day to day).
    pub fn set_ground_friction(&mut self, friction: f64) {
        self.world.set_ground_friction(friction);
    }

    /// The robot turned by `yaw_rad` about its centre of mass and moved by
    /// `shift_m`, as it stands (a start that is never quite the last
    /// trial's end).
    pub fn nudge(&mut self, yaw_rad: f64, shift_m: [f64; 2]) {
        self.world.nudge(yaw_rad, shift_m);
    }

    /// Sets the valves for the steps that follow.
    pub fn set_valves(&mut self, valves: u32) {
        self.world.set_valves(valves);
    }

    /// One control step (25 ms) of physics.
    pub fn step(&mut self) {
        self.world.step();
        self.steps += 1;
    }

    /// The state now (its `step` field is a running count).
    pub fn sample(&self) -> StepSample {
        self.world.sample(self.steps as u32)
    }

    /// The physics held in `sample`, as a simulated trial's is checked
    /// after each step: the state finite and every actuator within its
    /// stroke, give or take the solver's slack.
    pub fn physics_held(&self, sample: &StepSample) -> bool {
        self.world.physics_held(sample)
    }

    /// Bit i set when foot i's lowest point is within `threshold_m` of the
    /// ground, as the robot's optical proximity sensors read (section 3).
    pub fn feet_within(&self, sample: &StepSample, threshold_m: f64) -> u16 {
        self.sensors.within(sample, threshold_m)
    }
}

impl Robot for SimRobot {
    fn kind(&self) -> proto::RobotKind {
        proto::RobotKind::Sim
    }

    fn fitness_kind(&self) -> proto::FitnessKind {
        proto::FitnessKind::ComDisplacementM
    }

    fn description(&self) -> proto::RobotDescription {
        self.model.description()
    }

    fn observation(&self) -> Option<Observation> {
        self.observation
    }

    fn run_trial(&mut self, schedule: &ValveSchedule) -> Result<Trial, RobotError> {
        match &self.observation {
            None => self.simulate(schedule),
            Some(observation) => self.simulate_observed(schedule, observation, Start::REST),
        }
    }

    fn try_clone(&self) -> Option<Box<dyn Robot>> {
        Some(Box::new(self.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nonaped_schemas::contract::{
        ACTUATOR_COUNT, GAIT_STEPS, INIT_STEPS, LOWER_FEET, ValvePair, contact_bits,
    };
    use rand::{Rng, SeedableRng};

    fn robot() -> SimRobot {
        SimRobot::new(RobotParams::default()).expect("defaults valid")
    }

    fn constant(valves: u32) -> ValveSchedule {
        ValveSchedule::constant(valves).expect("valid")
    }

    /// Every actuator in the same valve-pair state.
    fn all(pair: ValvePair) -> u32 {
        pair.everywhere()
    }

    /// How far the marker moves in 10 s while the robot holds `valves`,
    /// after 2 s to get there, in a world that lives on (the emulator's).
    fn creep_m(params: RobotParams, valves: u32) -> f64 {
        let robot = SimRobot::new(params).expect("valid");
        let mut world = LiveWorld::new(&robot, [3.05, 1.22]);
        world.set_valves(valves);
        for _ in 0..80 {
            world.step();
        }
        let before = world.sample().marker_m;
        for _ in 0..400 {
            world.step();
        }
        (world.sample().marker_m - before).length()
    }

    /// A genome-like schedule: actuators pushed and pulled in turn on
    /// periods of their own, from `seed`.
    fn gait(seed: u64) -> ValveSchedule {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let periods: Vec<usize> = (0..ACTUATOR_COUNT)
            .map(|_| rng.random_range(8..40))
            .collect();
        let words: Vec<u32> = (0..TRIAL_STEPS as usize)
            .map(|step| {
                (0..ACTUATOR_COUNT).fold(0, |word, k| {
                    let pair = if (step / periods[k]).is_multiple_of(2) {
                        ValvePair::Push
                    } else {
                        ValvePair::Pull
                    };
                    word | (pair.everywhere() & (0b11 << (2 * k)))
                })
            })
            .collect();
        ValveSchedule::new(words).expect("210 words")
    }

    #[test]
    fn a_trial_whose_actuators_go_through_their_end_stops_is_a_divergence_not_a_walk() {
        // A model step's candidate of a model-assisted run (a light centre
        // section, a fast pull) and the gait its GA sent: in that
        // candidate the rods passed their stops by 69 mm at step 32, and
        // from step 110 on the robot flew, 55 m up and 109 m forward,
        // every value finite. Its GA took that for a walk of 135 m.
        let params = RobotParams::from_toml_str(
            "[contact]\nground_friction = 0.5477263772788931\n\
             [actuator]\npush_force_n = 50.208963179388995\n\
             pull_force_n = 31.116274443933506\n\
             max_speed_m_per_s = 0.9667419926813948\n\
             pull_speed_m_per_s = 1.483943863519271\n\
             valve_delay_s = 0.012548164022042375\n\
             passive_friction_n = 4.411346106474653\n\
             [mass]\ncenter_section_kg = 4.29581\nedge_section_kg = 1.134115\n",
        )
        .expect("parameters");
        let genome = nonaped_schemas::contract::Genome::from_json_str(
            r#"{"init": [1, 1, 1, 0, 1, 0, 0, 1, 0, 1, 0, 1, 0, 1, 1, 0, 1, 0, 1, 1, 1, 1, 1, 0],
                "switch_a": [14, 8, 2, 3, 8, 11, 12, 10, 13, 8, 1, 9, 1, 8, 8, 11, 1, 7, 8, 4, 11, 1, 11, 4],
                "switch_b": [1, 7, 13, 12, 7, 4, 3, 5, 2, 7, 14, 6, 14, 7, 7, 4, 14, 8, 7, 11, 4, 14, 4, 11]}"#,
        )
        .expect("genome");
        let mut robot = SimRobot::new(params).expect("valid");
        let schedule = genome.expand();
        match robot.run_trial(&schedule) {
            Err(RobotError::Diverged { step }) => assert!(step <= 110, "at step {step}"),
            other => panic!("not a divergence: {:?}", other.map(|t| t.fitness.value)),
        }
        let observed = robot.simulate_observed(&schedule, &Observation::DEFAULT, Start::REST);
        assert!(
            matches!(observed, Err(RobotError::Diverged { .. })),
            "{:?}",
            observed.map(|t| t.fitness.settled_marker_displacement_m)
        );
        // The nominal robot walks the same gait within its strokes.
        let walked = self::robot().run_trial(&schedule).expect("a walk");
        assert!(walked.fitness.value.abs() < 3.0, "{}", walked.fitness.value);
    }

    #[test]
    fn a_marker_path_is_the_start_of_the_observed_trials_to_the_bit() {
        // What a caged calibration's heading is told from: the first steps
        // of the trial without walls, not simulated past them.
        let robot = robot();
        let start = Start::turned(2.1);
        let schedule = gait(4);
        let trial = robot
            .simulate_observed(&schedule, &Observation::DEFAULT, start)
            .expect("a walk");
        let full: Vec<glam::DVec3> = trial.samples.iter().map(|s| s.marker_m).collect();
        for steps in [0, 1, 7, 60, full.len(), full.len() + 5] {
            let path = robot.marker_path(&schedule, start, steps).expect("a path");
            assert_eq!(path.len(), steps.min(full.len()));
            for (k, (a, b)) in path.iter().zip(&full).enumerate() {
                assert_eq!(
                    a.to_array().map(f64::to_bits),
                    b.to_array().map(f64::to_bits),
                    "step {k}"
                );
            }
        }
        // It moved: the comparison is of a gait, not of a robot at rest.
        assert!((full[full.len() - 1] - full[0]).truncate().length() > 0.01);
    }

    #[test]
    fn an_observed_trial_is_what_the_emulated_robot_and_its_camera_see() {
        // The emulator's world (the daemon's loop applying each word and
        // reading the sensors, then retracting and settling) is a second
        // way to the same numbers.
        let observation = Observation::DEFAULT;
        let robot = robot();
        for seed in 0..3 {
            let schedule = gait(seed);
            let observed = robot
                .simulate_observed(&schedule, &observation, Start::REST)
                .expect("a trial");
            let plain = robot.simulate(&schedule).expect("a trial");
            assert_eq!(
                observed.fitness.value, plain.fitness.value,
                "the same physics"
            );
            // Without walls: with them, however far, the floats differ in
            // their last bits and the gaits part after a hundred steps.
            let mut world = LiveWorld::build(&robot, None);
            let before = world.sample().marker_m;
            let mut differ = 0;
            for (step, &valves) in schedule.steps().iter().enumerate() {
                world.set_valves(valves);
                world.step();
                let sample = world.sample();
                let read = world.feet_within(&sample, observation.contact_threshold_m) & LOWER_FEET;
                let got = contact_bits(&observed.samples[step].foot_contact);
                differ += (got ^ read).count_ones();
                assert_eq!(got & !LOWER_FEET, 0, "upper feet are not read");
                assert_eq!(observed.samples[step].sensed_feet, LOWER_FEET);
            }
            assert_eq!(differ, 0, "gait {seed}: {differ} of 1260 readings differ");
            world.set_valves(ValvePair::Pull.everywhere());
            for _ in 0..20 {
                world.step();
            }
            let moved = world.sample().marker_m - before;
            let settled = observed
                .fitness
                .settled_marker_displacement_m
                .expect("measured");
            assert!(
                (settled.x - moved.x).abs() < 1e-9 && (settled.y - moved.y).abs() < 1e-9,
                "gait {seed}: {settled} against {moved}"
            );
            assert_eq!(settled.z, 0.0, "in the ground plane, as a camera sees it");
            // The settle matters: the marker at the end of the gait is not
            // where it comes to rest.
            let end = observed.samples.last().expect("samples").marker_m - before;
            assert!(
                (end.truncate() - moved.truncate()).length() > 1e-3,
                "gait {seed}"
            );
        }
    }

    #[test]
    fn a_robot_held_retracted_rests_on_its_six_lower_feet_and_goes_nowhere() {
        let observed = robot()
            .simulate_observed(
                &constant(all(ValvePair::Pull)),
                &Observation::DEFAULT,
                Start::REST,
            )
            .expect("a trial");
        let moved = observed
            .fitness
            .settled_marker_displacement_m
            .expect("measured");
        assert!(moved.length() < 1e-3, "{moved}");
        for sample in &observed.samples[INIT_STEPS as usize..] {
            assert_eq!(
                contact_bits(&sample.foot_contact),
                LOWER_FEET,
                "step {}",
                sample.step
            );
        }
        // An upper foot is not read, however close: a sensor range of a
        // metre reads every lower foot and still no upper one.
        let far = Observation {
            contact_threshold_m: 1.0,
            ..Observation::DEFAULT
        };
        let observed = robot()
            .simulate_observed(&constant(all(ValvePair::Pull)), &far, Start::REST)
            .expect("a trial");
        assert_eq!(
            contact_bits(&observed.samples[100].foot_contact),
            LOWER_FEET
        );
    }

    #[test]
    fn a_robot_holding_its_valves_stays_where_it_is() {
        // Push, pull and lock pairs only (a passive actuator sags under
        // load, as the real one does): nothing drives the robot, so it
        // must not slide. With rapier's stabilization iteration it crept
        // 5 to 211 mm in these 10 s (all-push 211, all-pull 52).
        let words = [
            all(ValvePair::Push),
            all(ValvePair::Pull),
            all(ValvePair::Lock),
            0xA5_A5A5,
            0x5A_5A5A,
            0xFE_DCBA,
        ];
        for valves in words {
            let creep = creep_m(RobotParams::default(), valves);
            assert!(creep < 0.001, "{valves:#08x}: crept {:.2} mm", creep * 1e3);
        }
        let mut stabilized = RobotParams::default();
        stabilized.solver.stabilization_iterations = 1;
        let creep = creep_m(stabilized, all(ValvePair::Push));
        assert!(
            creep > 0.05,
            "with the stabilization iteration: {:.2} mm",
            creep * 1e3
        );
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
            let d = sample.center_of_mass_m.distance(start);
            worst = worst.max(d);
        }
        let last = &trial.samples[trial.samples.len() - 1];
        let late = &trial.samples[trial.samples.len() - 41];
        let drift = last.center_of_mass_m.distance(late.center_of_mass_m);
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

    /// Actuator 1's extension at the end of each step of a trial that
    /// pushes it from step 10 on, on a robot of `params`.
    fn pushed_from_step_10(params: RobotParams) -> Vec<f64> {
        let robot = SimRobot::new(params).expect("valid");
        let mut steps = vec![0u32; INIT_STEPS as usize];
        steps.extend(vec![0b01; GAIT_STEPS as usize]);
        let trial = robot
            .simulate(&ValveSchedule::new(steps).expect("valid"))
            .expect("trial");
        trial
            .samples
            .iter()
            .map(|s| s.actuator_extension_m[0])
            .collect()
    }

    #[test]
    fn the_piston_moves_less_in_its_first_step_the_longer_the_valve_delay_even_within_a_substep() {
        // A push commanded at step 10 acts for 25 ms less the delay of that
        // step: the stroke by its end shrinks with every delay, 2.5 ms
        // (a fifth of a 12.5 ms substep) and 18.75 ms (one and a half)
        // included, and is nothing at 25 ms.
        let first_step = |delay_s: f64| {
            let mut params = RobotParams::default();
            params.actuator.valve_delay_s = delay_s;
            let e = pushed_from_step_10(params);
            e[10] - e[9]
        };
        let strokes: Vec<f64> = [0.0, 0.0025, 0.00625, 0.0125, 0.01875, 0.025]
            .into_iter()
            .map(first_step)
            .collect();
        for pair in strokes.windows(2) {
            assert!(pair[1] < pair[0] - 1e-4, "{strokes:?}");
        }
        assert!(strokes[5].abs() < 1e-3, "{strokes:?}");
    }

    #[test]
    fn a_valve_delay_holds_the_air_back_as_long() {
        let nominal = pushed_from_step_10(RobotParams::default());
        let mut delayed = RobotParams::default();
        // Two control steps.
        delayed.actuator.valve_delay_s = 0.050;
        let delayed = pushed_from_step_10(delayed);
        // (The first steps differ by a fraction of a millimetre: the
        // passive word of step 0 reaches the pistons late too.)
        let (before, before_delayed) = (nominal[9], delayed[9]);
        assert!((before - before_delayed).abs() < 1e-3);
        // At once, the piston moves in the first step of the push; with the
        // delay, not in the two steps the valve takes to open.
        assert!(nominal[10] > before + 5e-3, "{} → {}", before, nominal[10]);
        for step in [10, 11] {
            assert!(
                (delayed[step] - before_delayed).abs() < 1e-3,
                "step {step}: {} → {}",
                before_delayed,
                delayed[step]
            );
        }
        assert!(
            delayed[12] > before_delayed + 5e-3,
            "{} → {}",
            before_delayed,
            delayed[12]
        );
        // The same stroke in the end.
        assert!((delayed[60] - nominal[60]).abs() < 3e-3);
    }

    #[test]
    fn pulling_goes_no_faster_than_the_pull_speed() {
        let stroke = RobotParams::default().actuator.stroke_m;
        let mut steps = vec![all(ValvePair::Push); 100];
        steps.extend(vec![all(ValvePair::Pull); 110]);
        let schedule = ValveSchedule::new(steps).expect("valid");
        // The largest drop of any actuator's extension in one step.
        let fastest_pull = |params: RobotParams| {
            let trial = SimRobot::new(params)
                .expect("valid")
                .simulate(&schedule)
                .expect("trial");
            let drops = trial.samples.windows(2).skip(99).flat_map(|w| {
                (0..ACTUATOR_COUNT)
                    .map(move |k| w[0].actuator_extension_m[k] - w[1].actuator_extension_m[k])
            });
            let last = trial.samples.last().expect("samples").actuator_extension_m;
            (drops.fold(0.0, f64::max), last)
        };
        let (nominal, _) = fastest_pull(RobotParams::default());
        let mut slow = RobotParams::default();
        slow.actuator.pull_speed_m_per_s = Some(0.2);
        let (limited, end) = fastest_pull(slow);
        // 0.2 m/s is 5 mm a step; the default 1 m/s lets it go faster.
        println!(
            "fastest pull: {:.1} mm a step at 1 m/s, {:.1} at 0.2 m/s",
            nominal * 1e3,
            limited * 1e3
        );
        assert!(nominal > 6e-3, "{nominal}");
        assert!(limited <= 5.5e-3, "{limited}");
        // Slower, but all the way: 0.1 m in 20 steps of the 110.
        for (k, e) in end.iter().enumerate() {
            assert!(
                e.abs() < 5e-3,
                "actuator {k} at {e} of {stroke} m after pulling"
            );
        }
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
                let [x, y, z] = sample.center_of_mass_m.to_array();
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
    fn a_trial_started_facing_a_near_wall_of_its_cage_ends_at_the_wall() {
        // The gait of four that walks furthest without walls, then turned
        // to head for the cage's +x wall, its marker 0.8 m from it.
        let robot = robot();
        let observation = Observation::DEFAULT;
        let walked = |seed| {
            let schedule = gait(seed);
            let trial = robot
                .simulate_observed(&schedule, &observation, Start::REST)
                .expect("a trial");
            let moved = trial
                .fitness
                .settled_marker_displacement_m
                .expect("measured")
                .truncate();
            (schedule, moved)
        };
        let (schedule, moved) = (0..4)
            .map(walked)
            .max_by(|a, b| a.1.length().total_cmp(&b.1.length()))
            .expect("four gaits");
        assert!(moved.length() > 0.7, "the furthest walks {moved}");
        let cage_m = [3.0, 3.0];
        let start_m = glam::DVec2::new(0.7, 0.0);
        let yaw = -moved.y.atan2(moved.x);
        let rest = robot.rest_marker_m();
        let start = Start::marker_at(yaw, rest, start_m);
        // Free, the turned gait goes most of the way there (the robot's
        // front feet reach past its marker, so it would meet the wall).
        let free = robot
            .simulate_observed(&schedule, &observation, start)
            .expect("a trial");
        let free_moved = free
            .fitness
            .settled_marker_displacement_m
            .expect("measured");
        assert!(free_moved.x > 0.6, "{free_moved}");
        let caged = robot
            .simulate_observed_in_cage(&schedule, &observation, start, cage_m)
            .expect("a trial");
        // Placed where asked: held retracted, its marker stays there.
        let held = robot
            .simulate_observed_in_cage(&constant(all(ValvePair::Pull)), &observation, start, cage_m)
            .expect("a trial");
        for sample in [&held.samples[0], held.samples.last().expect("samples")] {
            let at = sample.marker_m.truncate();
            assert!(
                (at - start_m).length() < 0.005,
                "step {}: {at}",
                sample.step
            );
        }
        // The wall holds it: its marker ends inside the cage, 20 cm or
        // more short of where it would have gone.
        let caged_moved = caged
            .fitness
            .settled_marker_displacement_m
            .expect("measured");
        let end_x = start_m.x + caged_moved.x;
        assert!(end_x < cage_m[0] / 2.0, "the marker ends at x = {end_x}");
        assert!(
            caged_moved.x < free_moved.x - 0.2,
            "{caged_moved} against {free_moved}"
        );
        for sample in &caged.samples {
            let x = sample.marker_m.x;
            assert!(x < cage_m[0] / 2.0, "step {}: x = {x}", sample.step);
        }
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
