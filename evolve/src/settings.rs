//! Everything that decides a run: seed, generations, the GA's settings,
//! the robot's parameters and how finely the record keeps poses, as one
//! value that is written to and read from TOML or JSON (a study manifest's
//! runs are these) and recorded on `/run`.
//!
//! How many threads evaluate is not among them: results do not depend on it.

use std::collections::BTreeMap;
use std::path::Path;

use nonaped_schemas::contract::{
    ACTUATOR_COUNT, CONTROL_STEP_NS, DEFAULT_POSE_GRID_BITS, GAIT_STEPS, GaConfig, GaConfigError,
    INIT_STEPS, POSE_GRID_BITS, PoseGrid, SCHEMA_VERSION, VALVE_COUNT,
};
use nonaped_schemas::params::{ParamsError, RobotParams};
use nonaped_schemas::proto;
use serde::{Deserialize, Serialize};

use crate::calibrate::Knob;

/// Default number of generations (section 3: the simulated runs).
pub const DEFAULT_GENERATIONS: u32 = 30;

/// Everything that decides a run besides the robot it runs on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// Seed of the run's generator; a seed reproduces a run bit for bit.
    pub seed: u64,
    /// Generations to evaluate, the initial one included.
    #[serde(default = "default_generations")]
    pub generations: u32,
    #[serde(default)]
    pub ga: GaConfig,
    /// The simulated robot's parameters (docs/design.md, "Parameters").
    #[serde(default)]
    pub robot: RobotParams,
    /// What the record keeps, beyond what the run computes with.
    #[serde(default)]
    pub record: RecordSettings,
    /// A model-assisted run (estimation–exploration): each generation is
    /// one hardware trial, of the genome the models chose (`generations`
    /// is the hardware budget); `None`: the paper's GA.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelSettings>,
}

/// How a model-assisted run chooses its trials (see [`crate::assisted`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSettings {
    /// Random genomes tried before the first model is fitted.
    #[serde(default = "default_initial_trials")]
    pub initial_trials: u32,
    /// Candidate models fitted at each step (the first to every trial so
    /// far, the others to bootstrap resamples of them).
    #[serde(default = "default_ensemble")]
    pub ensemble: u32,
    /// The robot parameters the candidates are fitted in, in their boxes.
    pub parameters: Vec<Knob>,
    /// Parameter sets each candidate's CMA-ES tries.
    #[serde(default = "default_calibration_evaluations")]
    pub calibration_evaluations: u32,
    /// Parameter sets each candidate's CMA-ES tries at a later model step,
    /// started from the same candidate of the step before with a third of
    /// the first search's step; 0: each step searches afresh from the
    /// record's parameters with `calibration_evaluations`.
    #[serde(default = "default_refit_evaluations")]
    pub refit_evaluations: u32,
    /// Generations of the GA (the run's `ga` settings) run in the models
    /// at each step.
    #[serde(default = "default_model_generations")]
    pub model_generations: u32,
    /// The weight of the models' disagreement at the first model step,
    /// falling linearly to its negative at the last.
    #[serde(default = "default_kappa")]
    pub kappa: f64,
    /// Robot parameters measured on the robot (a section weighed, say):
    /// set in every candidate and never fitted.
    #[serde(default)]
    pub measured: Vec<MeasuredParam>,
    /// Each step's GA in the models starts from the step before's last
    /// generation (on the record, `ModelStep.population`) as well as from
    /// the genomes tried, so that the search goes on from step to step;
    /// false: each step's GA starts afresh from the genomes tried and
    /// random ones (records from before the setting read as false).
    #[serde(default = "default_carry_population")]
    pub carry_population: bool,
    /// Fit the trials that came within the robot's reach of the cage's
    /// walls as censored ([`crate::calibrate::WallTrials::Censor`]); false:
    /// as the others (records from before the setting read as false).
    #[serde(default = "default_censor_near_walls")]
    pub censor_near_walls: bool,
    /// Simulate them with the cage's walls instead
    /// ([`crate::calibrate::WallTrials::Simulate`]; records from before the
    /// setting read as false).
    #[serde(default)]
    pub simulate_near_walls: bool,
}

/// A robot parameter measured rather than fitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasuredParam {
    pub key: String,
    pub value: f64,
}

fn default_initial_trials() -> u32 {
    4
}
fn default_ensemble() -> u32 {
    4
}
fn default_calibration_evaluations() -> u32 {
    120
}
fn default_refit_evaluations() -> u32 {
    40
}
fn default_model_generations() -> u32 {
    10
}
fn default_kappa() -> f64 {
    1.0
}
fn default_carry_population() -> bool {
    true
}
fn default_censor_near_walls() -> bool {
    true
}

impl ModelSettings {
    /// What the models make of the trials near the walls.
    pub fn near_walls(&self) -> crate::calibrate::WallTrials {
        use crate::calibrate::WallTrials;
        match (self.simulate_near_walls, self.censor_near_walls) {
            (true, _) => WallTrials::Simulate,
            (false, true) => WallTrials::Censor,
            (false, false) => WallTrials::Fit,
        }
    }

    /// The defaults, fitting `parameters`.
    pub fn new(parameters: Vec<Knob>) -> ModelSettings {
        ModelSettings {
            initial_trials: default_initial_trials(),
            ensemble: default_ensemble(),
            parameters,
            calibration_evaluations: default_calibration_evaluations(),
            refit_evaluations: default_refit_evaluations(),
            model_generations: default_model_generations(),
            kappa: default_kappa(),
            measured: Vec::new(),
            carry_population: default_carry_population(),
            censor_near_walls: default_censor_near_walls(),
            simulate_near_walls: false,
        }
    }

    /// `robot` with the measured parameters set: where the candidates'
    /// first search starts.
    pub fn measured_robot(&self, robot: &RobotParams) -> Result<RobotParams, SettingsError> {
        self.measured.iter().try_fold(robot.clone(), |params, m| {
            params
                .with_value(&m.key, m.value)
                .map_err(|err| SettingsError::Model(format!("measured {}: {err}", m.key)))
        })
    }

    /// Checks them against a budget of `budget` hardware trials and the
    /// robot parameters `robot`.
    pub fn validate(&self, budget: u32, robot: &RobotParams) -> Result<(), SettingsError> {
        let fail = |why: String| Err(SettingsError::Model(why));
        if self.initial_trials < 2 {
            return fail(format!(
                "initial_trials must be at least 2 (a model is fitted to two trials or more), not {}",
                self.initial_trials
            ));
        }
        if budget <= self.initial_trials {
            return fail(format!(
                "a hardware budget of {budget} trials leaves none for the models after the {} initial ones",
                self.initial_trials
            ));
        }
        if self.ensemble == 0 || self.model_generations == 0 || self.calibration_evaluations < 8 {
            return fail(format!(
                "ensemble and model_generations must be at least 1 and calibration_evaluations at least 8 (they are {}, {}, {})",
                self.ensemble, self.model_generations, self.calibration_evaluations
            ));
        }
        if (1..8).contains(&self.refit_evaluations) {
            return fail(format!(
                "refit_evaluations must be 0 (no refits) or at least 8, not {}",
                self.refit_evaluations
            ));
        }
        if !(self.kappa.is_finite() && self.kappa >= 0.0) {
            return fail(format!("kappa must be 0 or more, not {}", self.kappa));
        }
        if self.parameters.is_empty() {
            return fail("no robot parameter to fit".to_owned());
        }
        for (i, m) in self.measured.iter().enumerate() {
            if robot.value_of(&m.key).is_none() {
                return fail(format!(
                    "measured {} is not a numeric robot parameter",
                    m.key
                ));
            }
            if self.measured[..i].iter().any(|other| other.key == m.key) {
                return fail(format!("measured {} is given twice", m.key));
            }
            if self.parameters.iter().any(|k| k.key == m.key) {
                return fail(format!(
                    "{} is both measured and fitted: a measured parameter is not fitted",
                    m.key
                ));
            }
        }
        self.measured_robot(robot)?;
        for knob in &self.parameters {
            if robot.value_of(&knob.key).is_none() {
                return fail(format!("{} is not a robot parameter", knob.key));
            }
            if !(knob.low.is_finite() && knob.high.is_finite() && knob.low < knob.high) {
                return fail(format!(
                    "the box of {} is empty ({} to {})",
                    knob.key, knob.low, knob.high
                ));
            }
        }
        Ok(())
    }

    fn to_proto(&self, budget: u32) -> proto::ModelAssisted {
        proto::ModelAssisted {
            hardware_budget: budget,
            initial_trials: self.initial_trials,
            ensemble: self.ensemble,
            parameters: self
                .parameters
                .iter()
                .map(|k| proto::ModelParameterBox {
                    key: k.key.clone(),
                    low: k.low,
                    high: k.high,
                })
                .collect(),
            calibration_evaluations: self.calibration_evaluations,
            model_generations: self.model_generations,
            kappa: self.kappa,
            refit_evaluations: self.refit_evaluations,
            measured: self
                .measured
                .iter()
                .map(|m| proto::ModelParameterValue {
                    key: m.key.clone(),
                    value: m.value,
                })
                .collect(),
            carry_population: self.carry_population,
            censor_near_walls: self.censor_near_walls,
            simulate_near_walls: self.simulate_near_walls,
        }
    }

    fn from_proto(message: &proto::ModelAssisted) -> ModelSettings {
        ModelSettings {
            initial_trials: message.initial_trials,
            ensemble: message.ensemble,
            parameters: message
                .parameters
                .iter()
                .map(|p| Knob {
                    key: p.key.clone(),
                    low: p.low,
                    high: p.high,
                })
                .collect(),
            calibration_evaluations: message.calibration_evaluations,
            refit_evaluations: message.refit_evaluations,
            model_generations: message.model_generations,
            kappa: message.kappa,
            measured: message
                .measured
                .iter()
                .map(|m| MeasuredParam {
                    key: m.key.clone(),
                    value: m.value,
                })
                .collect(),
            carry_population: message.carry_population,
            censor_near_walls: message.censor_near_walls,
            simulate_near_walls: message.simulate_near_walls,
        }
    }
}

fn default_generations() -> u32 {
    DEFAULT_GENERATIONS
}

impl Default for RunSettings {
    fn default() -> Self {
        RunSettings {
            seed: 1,
            generations: DEFAULT_GENERATIONS,
            ga: GaConfig::default(),
            robot: RobotParams::default(),
            record: RecordSettings::default(),
            model: None,
        }
    }
}

/// How the record keeps what the run computes: nothing here changes the
/// evolution or any fitness.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordSettings {
    /// `/tf` poses and `/robot/points` rounded to multiples of 2^-bits m
    /// (quaternion components to 2^-(bits + 2)); 0 keeps the simulation's
    /// f32 values. 16 (15 µm) makes a record about a sixth smaller
    /// (docs/record.md, "Size").
    #[serde(default = "default_pose_grid_bits")]
    pub pose_grid_bits: u32,
}

fn default_pose_grid_bits() -> u32 {
    DEFAULT_POSE_GRID_BITS
}

impl Default for RecordSettings {
    fn default() -> Self {
        RecordSettings {
            pose_grid_bits: DEFAULT_POSE_GRID_BITS,
        }
    }
}

impl RecordSettings {
    /// The grid of the record's poses.
    pub fn pose_grid(self) -> PoseGrid {
        PoseGrid::from_bits(self.pose_grid_bits)
    }
}

/// Settings that cannot be read or cannot work.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("cannot read {path}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Parse(String),
    #[error("invalid GA settings")]
    Ga(#[from] GaConfigError),
    #[error("invalid robot parameters")]
    Robot(#[from] ParamsError),
    #[error("generations must be at least 1")]
    Generations,
    #[error(
        "pose_grid_bits must be 0 (the simulation's values) or {lo} to {hi}, not {0}",
        lo = POSE_GRID_BITS.start(),
        hi = POSE_GRID_BITS.end()
    )]
    PoseGridBits(u32),
    #[error("the record's /run has no GA settings")]
    NoGa,
    #[error("seed {0} is larger than TOML's integers hold (2^63 - 1); write the settings as JSON")]
    TomlSeed(u64),
    #[error("cannot write the settings as TOML: {0}")]
    Toml(String),
    #[error("invalid model-assisted settings: {0}")]
    Model(String),
}

/// What a run does, as `/run` records it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A run from its first generation.
    Evolve,
    /// A run continued from a checkpoint of another record.
    Resume,
    /// One given genome.
    Replay,
}

impl Mode {
    /// The name on `/run`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Evolve => "evolve",
            Mode::Resume => "resume",
            Mode::Replay => "replay",
        }
    }
}

impl RunSettings {
    /// Checks that the run can work.
    pub fn validate(&self) -> Result<(), SettingsError> {
        if self.generations == 0 {
            return Err(SettingsError::Generations);
        }
        let bits = self.record.pose_grid_bits;
        if bits != 0 && !POSE_GRID_BITS.contains(&bits) {
            return Err(SettingsError::PoseGridBits(bits));
        }
        self.ga.validate()?;
        self.robot.validate()?;
        if let Some(model) = &self.model {
            model.validate(self.generations, &self.robot)?;
        }
        Ok(())
    }

    /// Genomes the run evaluates a generation: the population, or one (a
    /// model-assisted run's trial).
    pub fn slots(&self) -> usize {
        if self.model.is_some() {
            1
        } else {
            self.ga.population_size
        }
    }

    /// The settings as TOML. TOML's integers are signed 64-bit: a seed
    /// above 2^63 − 1 is written only as JSON.
    pub fn to_toml_string(&self) -> Result<String, SettingsError> {
        if i64::try_from(self.seed).is_err() {
            return Err(SettingsError::TomlSeed(self.seed));
        }
        toml::to_string(self).map_err(|err| SettingsError::Toml(err.to_string()))
    }

    /// Settings from TOML text: `seed` is required, everything else
    /// defaults to the paper's values; unknown keys are refused.
    pub fn from_toml_str(text: &str) -> Result<RunSettings, SettingsError> {
        let settings: RunSettings =
            toml::from_str(text).map_err(|err| SettingsError::Parse(err.message().to_owned()))?;
        settings.validate()?;
        Ok(settings)
    }

    /// The settings as JSON.
    pub fn to_json_string(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Settings from JSON text, as from TOML.
    pub fn from_json_str(text: &str) -> Result<RunSettings, SettingsError> {
        let settings: RunSettings =
            serde_json::from_str(text).map_err(|err| SettingsError::Parse(err.to_string()))?;
        settings.validate()?;
        Ok(settings)
    }

    /// Reads a settings file: JSON when its name ends in `.json`, else TOML.
    pub fn from_file(path: &Path) -> Result<RunSettings, SettingsError> {
        let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Read {
            path: path.to_owned(),
            source,
        })?;
        if path.extension().is_some_and(|e| e == "json") {
            RunSettings::from_json_str(&text)
        } else {
            RunSettings::from_toml_str(&text)
        }
    }

    /// The settings a recorded `/run` was made with.
    pub fn from_run(run: &proto::Run) -> Result<RunSettings, SettingsError> {
        let (ga, generations) = GaConfig::from_proto(run.ga.as_ref().ok_or(SettingsError::NoGa)?)?;
        let robot = RobotParams::from_toml_str(&run.robot_parameters_toml)?;
        Ok(RunSettings {
            seed: run.seed,
            generations,
            ga,
            robot,
            // Absent (0) on records before 0.3.0: they kept exact poses.
            record: RecordSettings {
                pose_grid_bits: run.pose_grid_bits,
            },
            model: run.model_assisted.as_ref().map(ModelSettings::from_proto),
        })
    }

    /// The `/run` message of a run with these settings.
    pub fn run_message(&self, robot_kind: proto::RobotKind, mode: Mode) -> proto::Run {
        proto::Run {
            schema_version: SCHEMA_VERSION,
            software_version: env!("CARGO_PKG_VERSION").to_owned(),
            seed: self.seed,
            robot_kind: robot_kind as i32,
            mode: mode.name().to_owned(),
            ga: Some(self.ga.to_proto(self.generations)),
            robot_parameters_toml: self.robot.to_toml_string(),
            control_step_ns: CONTROL_STEP_NS,
            init_steps: INIT_STEPS,
            gait_steps: GAIT_STEPS,
            valve_count: VALVE_COUNT as u32,
            actuator_count: ACTUATOR_COUNT as u32,
            pose_grid_bits: self.record.pose_grid_bits,
            // A robot's observation and cage, which the session adds.
            settle_ns: 0,
            contact_threshold_m: 0.0,
            cage: None,
            model_assisted: self.model.as_ref().map(|m| m.to_proto(self.generations)),
        }
    }
}

/// The metadata record of a run: configuration, seed, version, robot kind,
/// and the command that made it.
pub fn run_metadata(run: &proto::Run, command: &str) -> BTreeMap<String, String> {
    let kind = match run.robot_kind() {
        proto::RobotKind::Sim => "sim",
        proto::RobotKind::Emulator => "emulator",
        proto::RobotKind::Hardware => "hardware",
        proto::RobotKind::Unspecified => "unspecified",
    };
    let mut metadata = BTreeMap::new();
    metadata.insert("seed".to_owned(), run.seed.to_string());
    metadata.insert("software_version".to_owned(), run.software_version.clone());
    metadata.insert("robot_kind".to_owned(), kind.to_owned());
    metadata.insert("mode".to_owned(), run.mode.clone());
    metadata.insert("schema_version".to_owned(), run.schema_version.to_string());
    if let Some(ga) = &run.ga {
        metadata.insert("generations".to_owned(), ga.generations.to_string());
        metadata.insert("population_size".to_owned(), ga.population_size.to_string());
        metadata.insert(
            "pairs_per_generation".to_owned(),
            ga.pairs_per_generation.to_string(),
        );
        metadata.insert("shielded".to_owned(), ga.shielded.to_string());
        metadata.insert(
            "crossover_probability".to_owned(),
            ga.crossover_probability.to_string(),
        );
        metadata.insert(
            "mutations".to_owned(),
            format!("{}..={}", ga.min_mutations, ga.max_mutations),
        );
    }
    metadata.insert(
        "robot_parameters".to_owned(),
        run.robot_parameters_toml.clone(),
    );
    metadata.insert("pose_grid_bits".to_owned(), run.pose_grid_bits.to_string());
    metadata.insert("command".to_owned(), command.to_owned());
    metadata
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn arb_settings() -> impl Strategy<Value = RunSettings> {
        (
            0..=i64::MAX as u64,
            1u32..10_000,
            (2usize..200, 0usize..200, 0.0f64..=1.0, 1u32..4, 0u32..4),
            (0.1f64..5.0, 1u32..20, 0.0f64..2.0, 0.0f64..10.0),
            prop_oneof![Just(0u32), POSE_GRID_BITS],
        )
            .prop_map(
                |(
                    seed,
                    generations,
                    (population, pairs, crossover, min, extra),
                    (friction, substeps, stroke_scale, push),
                    pose_grid_bits,
                )| {
                    let mut robot = RobotParams::default();
                    robot.contact.ground_friction = friction;
                    robot.solver.substeps = substeps;
                    robot.actuator.stroke_m = 0.05 + 0.05 * stroke_scale;
                    robot.actuator.push_force_n = push * 10.0;
                    RunSettings {
                        seed,
                        generations,
                        ga: GaConfig {
                            population_size: population,
                            pairs_per_generation: pairs,
                            shielded: population / 3,
                            crossover_probability: crossover,
                            min_mutations: min,
                            max_mutations: min + extra,
                        },
                        robot,
                        record: RecordSettings { pose_grid_bits },
                        model: None,
                    }
                },
            )
    }

    proptest! {
        #[test]
        fn settings_round_trip_through_toml_json_and_the_run_message(settings in arb_settings()) {
            let toml = settings.to_toml_string().expect("writes");
            prop_assert_eq!(RunSettings::from_toml_str(&toml).expect("TOML"), settings.clone());
            prop_assert_eq!(RunSettings::from_json_str(&settings.to_json_string()).expect("JSON"), settings.clone());
            let run = settings.run_message(proto::RobotKind::Sim, Mode::Evolve);
            prop_assert_eq!(RunSettings::from_run(&run).expect("from /run"), settings);
        }
    }

    #[test]
    fn a_model_s_measured_parameters_are_set_checked_and_kept_on_the_record() {
        let robot = RobotParams::default();
        let measured = |key: &str, value: f64| MeasuredParam {
            key: key.to_owned(),
            value,
        };
        let model = ModelSettings {
            measured: vec![measured("mass.edge_section_kg", 1.4)],
            ..ModelSettings::new(vec![Knob::around("actuator.push_force_n", 47.1)])
        };
        model.validate(10, &robot).expect("valid");
        let start = model.measured_robot(&robot).expect("set");
        assert_eq!(start.value_of("mass.edge_section_kg"), Some(1.4));
        assert_eq!(
            start.value_of("actuator.push_force_n"),
            robot.value_of("actuator.push_force_n")
        );
        // On the record, through TOML and JSON.
        let settings = RunSettings {
            generations: 10,
            model: Some(model.clone()),
            ..RunSettings::default()
        };
        let run = settings.run_message(proto::RobotKind::Emulator, Mode::Evolve);
        let on_record = &run
            .model_assisted
            .as_ref()
            .expect("model-assisted")
            .measured;
        assert_eq!(on_record.len(), 1);
        assert_eq!(
            (on_record[0].key.as_str(), on_record[0].value),
            ("mass.edge_section_kg", 1.4)
        );
        assert_eq!(RunSettings::from_run(&run).expect("from /run"), settings);
        let toml = settings.to_toml_string().expect("writes");
        assert_eq!(RunSettings::from_toml_str(&toml).expect("TOML"), settings);
        // A record from before the field measured nothing.
        let mut old = run.clone();
        old.model_assisted
            .as_mut()
            .expect("model-assisted")
            .measured
            .clear();
        let read = RunSettings::from_run(&old).expect("from /run");
        assert!(read.model.expect("a model").measured.is_empty());
        // Refused: fitted and measured, twice, not a parameter.
        let refused = |measured: Vec<MeasuredParam>| {
            ModelSettings {
                measured,
                ..model.clone()
            }
            .validate(10, &robot)
            .expect_err("refused")
            .to_string()
        };
        let both = refused(vec![measured("actuator.push_force_n", 40.0)]);
        assert!(both.contains("both measured and fitted"), "{both}");
        let twice = refused(vec![
            measured("mass.edge_section_kg", 1.4),
            measured("mass.edge_section_kg", 1.5),
        ]);
        assert!(twice.contains("twice"), "{twice}");
        let unknown = refused(vec![measured("mass.tail_kg", 1.0)]);
        assert!(unknown.contains("mass.tail_kg"), "{unknown}");
    }

    #[test]
    fn what_the_models_make_of_the_trials_near_the_walls_is_kept_on_the_record() {
        use crate::calibrate::WallTrials;
        let model = ModelSettings::new(vec![Knob::around("actuator.push_force_n", 47.1)]);
        assert_eq!(model.near_walls(), WallTrials::Censor, "by default");
        for (censor, simulate, how) in [
            (true, false, WallTrials::Censor),
            (false, false, WallTrials::Fit),
            (false, true, WallTrials::Simulate),
        ] {
            let settings = RunSettings {
                generations: 10,
                model: Some(ModelSettings {
                    censor_near_walls: censor,
                    simulate_near_walls: simulate,
                    ..model.clone()
                }),
                ..RunSettings::default()
            };
            let run = settings.run_message(proto::RobotKind::Emulator, Mode::Evolve);
            let message = run.model_assisted.as_ref().expect("model-assisted");
            assert_eq!(
                (message.censor_near_walls, message.simulate_near_walls),
                (censor, simulate)
            );
            let read = RunSettings::from_run(&run).expect("from /run");
            assert_eq!(read.model.expect("a model").near_walls(), how);
            let toml = settings.to_toml_string().expect("writes");
            assert_eq!(RunSettings::from_toml_str(&toml).expect("TOML"), settings);
        }
        // A record from before either field fitted them as the others.
        let mut old = RunSettings {
            generations: 10,
            model: Some(model),
            ..RunSettings::default()
        }
        .run_message(proto::RobotKind::Emulator, Mode::Evolve);
        let message = old.model_assisted.as_mut().expect("model-assisted");
        message.censor_near_walls = false;
        message.simulate_near_walls = false;
        let read = RunSettings::from_run(&old).expect("from /run");
        assert_eq!(read.model.expect("a model").near_walls(), WallTrials::Fit);
    }

    #[test]
    fn a_file_names_what_it_sets_and_defaults_the_rest() {
        let settings = RunSettings::from_toml_str(
            "seed = 9\n[ga]\npopulation_size = 12\n[robot.contact]\nground_friction = 0.5\n",
        )
        .expect("parses");
        assert_eq!(settings.seed, 9);
        assert_eq!(settings.generations, DEFAULT_GENERATIONS);
        assert_eq!(settings.ga.population_size, 12);
        assert_eq!(settings.ga.pairs_per_generation, 22);
        assert_eq!(settings.robot.contact.ground_friction, 0.5);
        assert_eq!(settings.robot.actuator, RobotParams::default().actuator);
        assert_eq!(settings.record.pose_grid_bits, 16);
        assert_eq!(settings.record.pose_grid(), PoseGrid::Bits(16));
        let exact =
            RunSettings::from_toml_str("seed = 9\n[record]\npose_grid_bits = 0\n").expect("parses");
        assert_eq!(exact.record.pose_grid(), PoseGrid::Exact);
    }

    #[test]
    fn a_record_from_before_the_pose_grid_kept_exact_poses() {
        let mut run = RunSettings::default().run_message(proto::RobotKind::Sim, Mode::Evolve);
        run.pose_grid_bits = 0;
        let settings = RunSettings::from_run(&run).expect("from /run");
        assert_eq!(settings.record.pose_grid(), PoseGrid::Exact);
    }

    #[test]
    fn bad_settings_are_refused_naming_what_is_wrong() {
        let unknown = RunSettings::from_toml_str("seed = 1\nsede = 2\n").unwrap_err();
        assert!(unknown.to_string().contains("sede"), "{unknown}");
        let missing = RunSettings::from_toml_str("generations = 3\n").unwrap_err();
        assert!(missing.to_string().contains("seed"), "{missing}");
        let shielded =
            RunSettings::from_toml_str("seed = 1\n[ga]\npopulation_size = 4\nshielded = 4\n")
                .unwrap_err();
        assert!(matches!(
            shielded,
            SettingsError::Ga(GaConfigError::Shielded { .. })
        ));
        let robot =
            RunSettings::from_toml_str("seed = 1\n[robot.solver]\nsubsteps = 0\n").unwrap_err();
        assert!(matches!(robot, SettingsError::Robot(_)), "{robot}");
        for bits in [1, 7, 31] {
            let grid = RunSettings::from_toml_str(&format!(
                "seed = 1\n[record]\npose_grid_bits = {bits}\n"
            ))
            .unwrap_err();
            assert!(
                matches!(grid, SettingsError::PoseGridBits(b) if b == bits),
                "{grid}"
            );
            assert!(grid.to_string().contains("8 to 30"), "{grid}");
        }
        let zero = RunSettings::from_json_str(r#"{"seed": 1, "generations": 0}"#).unwrap_err();
        assert!(matches!(zero, SettingsError::Generations));
        // The largest seeds fit JSON, not TOML.
        let huge = RunSettings {
            seed: u64::MAX,
            ..RunSettings::default()
        };
        assert!(matches!(
            huge.to_toml_string(),
            Err(SettingsError::TomlSeed(u64::MAX))
        ));
        assert_eq!(
            RunSettings::from_json_str(&huge.to_json_string()).expect("JSON"),
            huge
        );
    }
}
