//! System identification from a record (`evolve calibrate`): the robot
//! parameters under which the simulation, observing each recorded trial
//! as the record's robot did ([`crate::replay`]), best reproduces what the
//! robot measured.
//!
//! The disagreement of a parameter set with the record is, averaged over
//! the trials it is fitted to,
//!
//! ```text
//! ((|d_sim| − |d_robot|) / 5 cm)² + 10 · (1 − contact agreement) + (e_track / 5 cm)²
//! ```
//!
//! where d is the marker's displacement as the record measures it (from
//! at rest before the trial to at rest after it for a robot's record:
//! the camera's) and the agreement is the share of gait steps, over the
//! feet the robot senses, whose contact reads the same; e_track, where the
//! camera followed the marker during the trial (`--camera-track`), is the
//! track error (the distances from the start during the trial apart, RMS:
//! `nonaped_schemas::contract::track_distance_error_m`), 0 elsewhere. The distance, not
//! the displacement vector: a robot's trial starts where the last one left
//! it, turned by an angle nobody measured. Each parameter is searched in a
//! box (half to one and a half times its nominal value by default; the
//! valve delay 0 to 50 ms), scaled to [−1, 1] and clamped there, by CMA-ES
//! restarted from the nominal set and from random points in the box; the
//! best restart's set may be polished by a few Levenberg–Marquardt rounds
//! ([`polish`]; none by default), and the estimate is where they end. Which parameters the data pins down
//! comes of their standard errors there (Gauss–Newton, the residuals'
//! Jacobian by finite differences; by the loss's curvature and clustered
//! by trial, [`Covariance`]) and of the restarts' spread. Where no
//! parameter is pinned down alone, a product of powers of them may be
//! (forces over masses): [`combinations`], the principal axes of the
//! estimates' covariance in logarithms. Every fourth trial (by
//! default) is held out of the fit and only measured, before and after.
//!
//! A trial whose marker came within the robot's reach of its cage's walls
//! is censored ([`WallTrials`]): the simulation has no walls, so its
//! distance is a lower bound, the first term `min(0, |d_sim| − |d_robot|)`,
//! and its contacts and track count up to where its track first came
//! within the reach. Or it is simulated with the cage's walls, from where
//! it started and turned to head where it went ([`InCage`]), and fitted
//! as the others.
//!
//! A [`Prior`] may pull the estimate towards values believed beforehand
//! (the start's): the search then minimises the loss plus its penalty,
//! and every loss reported is the trials' alone.

use std::time::Instant;

use cmaes::{CMAESOptions, DVector};
use nonaped_capture::robot::Robot;
use nonaped_capture::sim::{SimRobot, Start};
use nonaped_schemas::contract::{
    CONTROL_STEP_NS, FOOT_COUNT, INIT_STEPS, Observation, camera_image, camera_track, contact_bits,
    marker_displacement_xy, path_at, path_samples_read, root_mean_square, track_distance_errors_m,
};
use nonaped_schemas::params::{ParamsError, RobotParams};
use nonaped_schemas::proto;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::replay::{RecordedTrial, RecordedTrials};
use crate::run_loop::{RunError, Stop};

/// The parameters calibrated when none are named: those a pneumatic robot
/// and its floor are least known by.
pub const DEFAULT_KEYS: [&str; 9] = [
    "contact.ground_friction",
    "actuator.push_force_n",
    "actuator.pull_force_n",
    "actuator.max_speed_m_per_s",
    "actuator.pull_speed_m_per_s",
    "actuator.valve_delay_s",
    "actuator.passive_friction_n",
    "mass.center_section_kg",
    "mass.edge_section_kg",
];

/// The displacement error that weighs as much as a 10 % contact
/// disagreement, metres.
const DISTANCE_SCALE_M: f64 = 0.05;
const CONTACT_WEIGHT: f64 = 10.0;
/// The loss of a parameter set that is not one (outside a parameter's
/// physical range): worse than any set whose trials all fail.
const INVALID_PARAMS_LOSS: f64 = 1000.0;
/// A parameter is pinned down when its tolerance (two standard errors,
/// or half the restarts' range) is within this share of its box.
pub const PINNED_SPREAD: f64 = 0.05;

/// One parameter searched, in its box.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Knob {
    pub key: String,
    pub low: f64,
    pub high: f64,
}

impl Knob {
    /// `key` in the default box around `nominal`: half to one and a half
    /// times it; the valve delay, whose nominal is 0, 0 to 50 ms.
    pub fn around(key: &str, nominal: f64) -> Knob {
        let (low, high) = if key == "actuator.valve_delay_s" {
            (0.0, 0.05)
        } else {
            (0.5 * nominal, 1.5 * nominal)
        };
        Knob {
            key: key.to_owned(),
            low,
            high,
        }
    }

    /// The value at `x` of [−1, 1] (clamped).
    pub fn value(&self, x: f64) -> f64 {
        self.low + (x.clamp(-1.0, 1.0) + 1.0) / 2.0 * (self.high - self.low)
    }

    /// Where `value` lies in [−1, 1].
    pub fn scaled(&self, value: f64) -> f64 {
        if self.high > self.low {
            ((value - self.low) / (self.high - self.low) * 2.0 - 1.0).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }
}

/// What a calibration searches and how long.
#[derive(Debug, Clone)]
pub struct CalibrationPlan {
    pub knobs: Vec<Knob>,
    /// CMA-ES runs: the first from the nominal set, the others from random
    /// points of the box.
    pub restarts: usize,
    /// Parameter sets tried in all, shared among the restarts.
    pub evaluations: usize,
    /// Every `holdout_every`-th trial (the 4th, 8th, …) is held out; 0:
    /// none.
    pub holdout_every: usize,
    /// A robot's trial is simulated from this many starts, turned evenly
    /// about the vertical, and the mean taken.
    pub replicas: usize,
    pub seed: u64,
    pub threads: usize,
    /// Compute the estimates' standard errors (2p + 1 more fits); without,
    /// the tolerance is the restarts' spread alone.
    pub uncertainty: bool,
    /// CMA-ES's initial step, in the boxes' scaled units (a box is 2 wide):
    /// [`SEARCH_STEP`] for a search of the whole box; less to refine a
    /// start known to be near.
    pub step_size: f64,
    /// Levenberg–Marquardt rounds after the search, from its best set
    /// ([`polish`]): each a Jacobian (2p sets) and up to
    /// [`POLISH_TRIES`] steps (a set each); 0 for none.
    pub polish_rounds: usize,
    /// On a robot's record, the search's best sets re-simulated from
    /// starts turned half a step ([`Draw::Fresh`]), with each restart's
    /// final mean, before choosing the estimate ([`Choice`]); 0 chooses on
    /// the search's own draw alone.
    pub rechecks: usize,
    /// A pull towards values believed beforehand; `None` for none.
    pub prior: Option<Prior>,
    /// What is made of the trials that came within the robot's reach of
    /// its cage's walls.
    pub walls: WallTrials,
    /// Fit a tracked trial's points only up to this long after step 0's
    /// deadline, nanoseconds, each a residual of its own
    /// ([`TrialFit::residuals`]); `None`: every point, their root mean
    /// square one residual. A chaotic gait's two starts part after about a
    /// hundred steps, where a parameter's change still moves the marker
    /// several times as far early in the trial (docs/design.md, "The
    /// reality gap", finding 20).
    pub track_window_ns: Option<u64>,
}

/// What a calibration makes of a trial whose marker came within the
/// robot's reach of its cage's walls ([`RecordedTrials::near_walls`]),
/// where a wall may have stopped or turned the robot, which the simulation
/// has none of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum WallTrials {
    /// Fitted as censored: its distance a lower bound (a simulation that
    /// goes as far or further agrees with it; one that falls short is off
    /// by as much), its contacts and track kept up to the first tracked
    /// point within the reach (all dropped where the camera did not track
    /// it, or the reach was met before it did).
    #[default]
    Censor,
    /// Fitted as every other trial, as if the walls were not there.
    Fit,
    /// Simulated with the cage's walls, the robot placed with its marker
    /// where the before image saw it, turned so that, free, its marker
    /// would head where the robot's went (towards the first tracked point
    /// within the reach, or the after image's), and fitted as every other
    /// trial ([`InCage`]).
    Simulate,
}

impl WallTrials {
    /// Its name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            WallTrials::Censor => "censor",
            WallTrials::Fit => "fit",
            WallTrials::Simulate => "simulate",
        }
    }
}

/// A pull of the estimate towards values believed beforehand (as a rule
/// the search's start, the record's or the given parameters): the search
/// minimises the trials' loss plus
///
/// ```text
/// weight · Σ ((value − centre) / (half the box))²
/// ```
///
/// so a parameter moved by half its box (from the middle of a default box
/// to its edge: ±50 %) adds `weight`, by a quarter of it (±25 %) a
/// quarter of that. The trials of a chaotic gait are fitted too closely
/// by many parameters (docs/design.md, "The reality gap", findings 7 and
/// 12); the penalty keeps a parameter the trials say little about near
/// the centre. The tolerances stay the trials' own: the prior narrows
/// none.
#[derive(Debug, Clone, PartialEq)]
pub struct Prior {
    /// The penalty of half a box; finite, and above 0.
    pub weight: f64,
    /// The values pulled towards, in the plan's knobs' order.
    pub centre: Vec<f64>,
}

impl Prior {
    /// Each knob's distance from the centre at `values` (in the knobs'
    /// order), in half boxes.
    fn distances<'a>(
        &'a self,
        knobs: &'a [Knob],
        values: &'a [f64],
    ) -> impl Iterator<Item = f64> + 'a {
        knobs
            .iter()
            .zip(values)
            .zip(&self.centre)
            .map(|((knob, value), centre)| (value - centre) / ((knob.high - knob.low) / 2.0))
    }

    /// The penalty at `values`.
    pub fn penalty(&self, knobs: &[Knob], values: &[f64]) -> f64 {
        self.weight * self.distances(knobs, values).map(|d| d * d).sum::<f64>()
    }

    /// The penalty as residuals beside `trials` trials' (whose squares'
    /// sum, over the trials, is their loss): the squares of these, over
    /// the trials, add up to it.
    fn residuals(&self, knobs: &[Knob], values: &[f64], trials: usize) -> Vec<f64> {
        let scale = (self.weight * trials as f64).sqrt();
        self.distances(knobs, values).map(|d| scale * d).collect()
    }
}

/// The initial step of a search of the whole box.
pub const SEARCH_STEP: f64 = 0.3;

/// The record's measure of one trial, and which parameters it fits.
#[derive(Debug, Clone)]
struct Target {
    /// The trial's evaluation: a bootstrap resample holds some trials more
    /// than once, and each is simulated once.
    evaluation_id: u64,
    schedule: nonaped_schemas::contract::ValveSchedule,
    distance_m: f64,
    /// Per gait step, the contacts read, on `sensed` feet.
    contacts: Vec<Option<u16>>,
    sensed: u16,
    held_out: bool,
    /// The camera's track of the marker, where it followed it.
    track: Vec<(u64, glam::DVec2)>,
    /// The distance a lower bound: a censored trial near a wall
    /// ([`WallTrials::Censor`]; its contacts and track cut where it came
    /// near).
    censored: bool,
    /// Simulated in its cage: a trial near a wall
    /// ([`WallTrials::Simulate`]).
    in_cage: Option<InCage>,
    /// The same trial censored, for a start whose simulation in the cage
    /// broke (pressed against a wall, an actuator through its end stop:
    /// [`simulated_in_cage`]).
    fallback: Option<Box<Target>>,
}

/// How a trial near a wall is simulated in its cage
/// ([`WallTrials::Simulate`]). A robot's heading is not measured, but
/// where its marker went is: each start's heading is turned by the angle
/// between where its marker goes in a simulation without walls and where
/// the robot's went, then the trial simulated again with the walls. A
/// gait's way relative to the robot is the model's; the turn is one
/// simulation's, so a chaotic gait's way is met only roughly.
#[derive(Debug, Clone, Copy, PartialEq)]
struct InCage {
    /// The cage, length along x and width along y, metres.
    cage_m: [f64; 2],
    /// The marker where the before image saw it, cage metres.
    start_m: glam::DVec2,
    /// Where the robot's marker went from there: the first tracked point
    /// [`HEADING_MIN_M`] or more from the start that is within the reach
    /// (time after step 0's deadline, ns; and the way, metres), or else the
    /// after image's (no time: at rest after the trial); `None` where it
    /// moved too little to tell.
    went: Option<(Option<u64>, glam::DVec2)>,
}

/// The least way the marker must have gone to tell a heading by, metres.
const HEADING_MIN_M: f64 = 0.05;

impl InCage {
    /// A trial's, from its before image, its `track` and its
    /// `displacement`: `None` without a before image.
    fn of(
        trial: &RecordedTrial,
        track: &[(u64, glam::DVec2)],
        displacement: glam::DVec2,
        reach_m: f64,
        cage: &proto::Cage,
    ) -> Option<InCage> {
        let start_m = camera_image(&trial.markers, proto::CameraPhase::Before)?;
        let tracked = track.first().and_then(|&(_, first)| {
            track
                .iter()
                .find(|(_, p)| {
                    (*p - first).length() >= HEADING_MIN_M
                        && cage.wall_distance_m(p.x, p.y) < reach_m
                })
                .map(|&(t, p)| (Some(t), p - first))
        });
        let went = tracked
            .or_else(|| (displacement.length() >= HEADING_MIN_M).then_some((None, displacement)));
        Some(InCage {
            cage_m: [cage.length_m, cage.width_m],
            start_m,
            went,
        })
    }
}

/// How far a parameter set is from the record's trials.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disagreement {
    /// The loss (module docs), over the trials fitted.
    pub loss: f64,
    /// The mean |distance error|, metres, over the trials fitted.
    pub fit_error_m: f64,
    /// The same over the held-out trials, where there are any.
    pub held_out_error_m: Option<f64>,
    /// The mean contact agreement over the trials fitted that have
    /// contacts read (1 where none has).
    pub contact_agreement: f64,
    /// The mean track error over the trials fitted that were tracked,
    /// metres.
    pub track_error_m: Option<f64>,
}

/// One parameter's estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub knob: Knob,
    pub nominal: f64,
    /// The best restart's value.
    pub value: f64,
    /// Each restart's best value.
    pub restarts: Vec<f64>,
    /// Its standard error by the Gauss–Newton approximation at the
    /// estimate; `None` where the data does not constrain it at all.
    pub standard_error: Option<f64>,
    /// Its standard error by the covariance clustered by trial
    /// ([`Covariance::of_trials`]); `None` where there is none.
    pub trial_error: Option<f64>,
    /// Its value refitted to each bootstrap resample of the fitted trials
    /// ([`bootstrap`]); empty without.
    pub bootstrap: Vec<f64>,
}

impl Estimate {
    /// The restarts' spread as a share of the box.
    pub fn spread(&self) -> f64 {
        let (lo, hi) = self
            .restarts
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        let width = self.knob.high - self.knob.low;
        if width > 0.0 { (hi - lo) / width } else { 0.0 }
    }

    /// How far from the estimate the parameter may be, as this
    /// calibration can tell: two standard errors (the whole box where the
    /// data does not constrain it), two by the covariance clustered by
    /// trial, half the restarts' range, or two standard deviations over the
    /// bootstrap's refits, whichever is most.
    pub fn tolerance(&self) -> f64 {
        let width = self.knob.high - self.knob.low;
        let errors = self
            .standard_error
            .map_or(width, |e| 2.0 * e)
            .max(self.trial_error.map_or(0.0, |e| 2.0 * e));
        let resampled = standard_deviation(&self.bootstrap).map_or(0.0, |sd| 2.0 * sd);
        errors.max(self.spread() * width / 2.0).max(resampled)
    }

    /// The data pins it down: its tolerance is within [`PINNED_SPREAD`] of
    /// its box, and it is not at the box's edge (there the bound holds it,
    /// not the data).
    pub fn pinned(&self) -> bool {
        !self.at_edge() && self.tolerance() <= PINNED_SPREAD * (self.knob.high - self.knob.low)
    }

    /// The estimate is at its box's edge: the fit pressed against the
    /// bound, and its standard errors, a quadratic's as if there were
    /// none, do not say how far inside the truth may be (of the eleven
    /// such estimates of findings 15 and 17, mostly the valve delay at 0,
    /// the tolerance held the truth on three; docs/design.md, "The reality
    /// gap", finding 18).
    pub fn at_edge(&self) -> bool {
        self.value <= self.knob.low || self.value >= self.knob.high
    }
}

/// A combination Πθⱼ^eⱼ of the estimates is pinned down when it is known
/// within this share of its value (two standard errors).
pub const PINNED_COMBINATION: f64 = 0.05;

/// A product of powers of the parameters, Πθⱼ^eⱼ, along one principal axis
/// of the estimates' covariance in logarithms ([`combinations`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Combination {
    /// Per knob, in the plan's order, its exponent: the largest 1 in
    /// magnitude, the first of a twentieth of that or more positive; 0 for
    /// a parameter left out (no residual moves it, or its estimate is not
    /// positive).
    pub exponents: Vec<f64>,
    /// The Gauss–Newton covariance's two standard errors of log Πθⱼ^eⱼ
    /// along the axis.
    pub curvature: f64,
    /// Two standard errors of log Πθⱼ^eⱼ by the covariance clustered by
    /// trial ([`Covariance::of_trials`]), where there is one.
    pub trials: Option<f64>,
    /// Half the range of log Πθⱼ^eⱼ over the restarts' best sets (0 of
    /// one restart): the restarts end in different places, as an
    /// estimate's do ([`Estimate::spread`]).
    pub restarts: f64,
    /// Two standard deviations of log Πθⱼ^eⱼ over the bootstrap's refits.
    pub bootstrap: Option<f64>,
}

impl Combination {
    /// The product at the parameter values `values` (the plan's order).
    pub fn value(&self, values: &[f64]) -> f64 {
        self.exponents
            .iter()
            .zip(values)
            .filter(|(e, _)| **e != 0.0)
            .map(|(e, v)| v.powf(*e))
            .product()
    }

    /// How well the calibration knows the product: within a factor of
    /// exp(±tolerance), about ± that share of it. The largest of
    /// `curvature`, `trials`, `restarts` and `bootstrap` (where there are).
    pub fn tolerance(&self) -> f64 {
        self.curvature
            .max(self.trials.unwrap_or(0.0))
            .max(self.restarts)
            .max(self.bootstrap.unwrap_or(0.0))
    }

    /// Half the range of the product's logarithm over `sets` (each the
    /// parameter values in the plan's order); sets where it has none (a
    /// parameter of the product at 0) are left out; 0 of fewer than two.
    pub fn restarts_spread(&self, sets: &[Vec<f64>]) -> f64 {
        let logs: Vec<f64> = sets
            .iter()
            .map(|values| self.value(values).ln())
            .filter(|l| l.is_finite())
            .collect();
        if logs.len() < 2 {
            return 0.0;
        }
        let (lo, hi) = logs
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), &l| (lo.min(l), hi.max(l)));
        (hi - lo) / 2.0
    }

    pub fn pinned(&self) -> bool {
        self.tolerance() <= PINNED_COMBINATION
    }
}

/// What a calibration found.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub params: RobotParams,
    pub estimates: Vec<Estimate>,
    /// The combinations of the estimates, best known first (empty without
    /// the standard errors).
    pub combinations: Vec<Combination>,
    pub before: Disagreement,
    pub after: Disagreement,
    /// Each restart's best loss (with a prior, plus its penalty: what the
    /// restart minimised).
    pub restart_losses: Vec<f64>,
    /// The loss where the search left it, before the polish.
    pub search_loss: f64,
    /// The prior's penalty at the estimate; 0 without one.
    pub penalty: f64,
    /// How the search's result was chosen.
    pub choice: Choice,
    /// The polish's steps kept (rounds that moved the estimate).
    pub polish_steps: usize,
    /// How the bootstrap refitted its resamples ([`Refit::name`]); `None`
    /// without one.
    pub bootstrap_refit: Option<&'static str>,
    /// The parameter sets the bootstrap's refits tried, and their time
    /// (not in `evaluations` and `seconds`, the search's); 0 without one.
    pub bootstrap_evaluations: usize,
    pub bootstrap_seconds: f64,
    pub fitted_trials: usize,
    pub held_out_trials: usize,
    /// Of the trials fitted and held out, those censored near the walls
    /// ([`WallTrials::Censor`], or [`WallTrials::Simulate`] without a before
    /// image).
    pub censored_trials: usize,
    /// Of the trials fitted and held out, those simulated in their cage
    /// ([`WallTrials::Simulate`]).
    pub caged_trials: usize,
    /// Each trial, fitted and held out, in record order.
    pub trials: Vec<TrialOutcome>,
    pub evaluations: usize,
    pub seconds: f64,
}

/// Where a candidate for the estimate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// The search's start, the record's (or the given) parameters as they
    /// are.
    Start,
    /// A set the search tried, by its rank on the search's draw (0 the
    /// best).
    Tried(usize),
    /// A restart's final mean, which CMA-ES never evaluates.
    Mean(usize),
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Origin::Start => write!(f, "the start"),
            Origin::Tried(0) => write!(f, "the best set tried"),
            Origin::Tried(rank) => write!(f, "the set tried {} best", ordinal(rank + 1)),
            Origin::Mean(restart) => write!(f, "restart {}'s mean", restart + 1),
        }
    }
}

/// `1st`, `2nd`, `3rd`, `4th`, …
fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

/// A candidate for the estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub origin: Origin,
    /// Where it lies in the scaled boxes.
    pub x: Vec<f64>,
    /// Its parameters' values, in the plan's order: the start's as they
    /// are, any other's at `x`.
    pub values: Vec<f64>,
    /// Its loss from the search's starts.
    pub searched_loss: f64,
    /// Its loss from starts turned half a step, where it was rechecked.
    pub fresh_loss: Option<f64>,
    /// The prior's penalty at it; 0 without one.
    pub penalty: f64,
}

impl Candidate {
    fn searched(
        origin: Origin,
        x: Vec<f64>,
        values: Vec<f64>,
        loss: f64,
        penalty: f64,
    ) -> Candidate {
        Candidate {
            origin,
            x,
            values,
            searched_loss: loss,
            fresh_loss: None,
            penalty,
        }
    }

    /// What it is chosen by: the mean of its losses on both draws, where
    /// it was rechecked, plus the prior's penalty.
    pub fn loss(&self) -> f64 {
        self.fresh_loss.map_or(self.searched_loss, |fresh| {
            (self.searched_loss + fresh) / 2.0
        }) + self.penalty
    }
}

/// How the search's result was chosen: the candidate of least
/// [`Candidate::loss`] (the first of equals, the start listed first).
#[derive(Debug, Clone, PartialEq)]
pub struct Choice {
    pub candidates: Vec<Candidate>,
    pub chosen: usize,
}

/// How a calibration is going.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationProgress {
    pub restart: usize,
    pub restarts: usize,
    /// The Levenberg–Marquardt round under way (from 0), once the restarts
    /// are done.
    pub polish_round: Option<usize>,
    /// The candidates are being rechecked ([`Choice`]).
    pub rechecking: bool,
    pub evaluations: usize,
    pub budget: usize,
    pub best_loss: f64,
}

/// Why a calibration cannot run.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("{0} is not a numeric robot parameter (docs/design.md lists them)")]
    Unknown(String),
    #[error("{key}: its box [{low}, {high}] is empty")]
    EmptyBox { key: String, low: f64, high: f64 },
    #[error(
        "the record holds {0} completed trials; a calibration needs at least 2 to fit (and more to hold some out)"
    )]
    TooFew(usize),
    #[error("trial {0} has no marker displacement to fit")]
    NoDisplacement(u64),
    #[error("the search could not start: {0}")]
    Search(String),
    #[error("the prior's weight must be a number above 0 and its centre one value a parameter")]
    BadPrior,
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Run(#[from] RunError),
}

/// A parameter measured on the robot rather than fitted
/// (`evolve calibrate --measured`).
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    pub key: String,
    /// The value measured, as the parameter set holds it.
    pub value: f64,
    /// The value it replaced: the record's, or the `--config`'s.
    pub replaced: f64,
}

/// The values of `knobs`' parameters in `params`, in their order (NaN for
/// a key it lacks, which [`calibrate`] refuses before).
pub fn values_of(knobs: &[Knob], params: &RobotParams) -> Vec<f64> {
    knobs
        .iter()
        .map(|k| params.value_of(&k.key).unwrap_or(f64::NAN))
        .collect()
}

/// The default knobs around `params`.
pub fn default_knobs(params: &RobotParams) -> Vec<Knob> {
    DEFAULT_KEYS
        .iter()
        .map(|key| Knob::around(key, params.value_of(key).unwrap_or(0.0)))
        .collect()
}

/// The record's trials as targets: distance, contacts, held out or not,
/// censored or not (`walls`).
fn targets(
    source: &RecordedTrials,
    holdout_every: usize,
    walls: WallTrials,
    track_window_ns: Option<u64>,
) -> Result<Vec<Target>, CalibrationError> {
    let settled = source.observation.is_some();
    // Where the walls are censored or simulated, the reach and the cage
    // to measure the track against.
    let near = match walls {
        WallTrials::Censor | WallTrials::Simulate => {
            source.near_walls().zip(source.run.cage.as_ref())
        }
        WallTrials::Fit => None,
    };
    source
        .trials
        .iter()
        .enumerate()
        .map(|(i, trial)| {
            let e = &trial.evaluation;
            let d =
                marker_displacement_xy(e, settled).ok_or(CalibrationError::NoDisplacement(e.id))?;
            let mut target = Target {
                evaluation_id: e.id,
                schedule: trial.schedule.clone(),
                distance_m: d.length(),
                contacts: gait_contacts(trial),
                sensed: source
                    .observation
                    .map_or((1 << FOOT_COUNT) - 1, |o| o.sensed_feet),
                held_out: held_out(i, holdout_every),
                track: camera_track(&trial.markers),
                censored: false,
                in_cage: None,
                fallback: None,
            };
            if let Some((near, cage)) = &near
                && near.trials.iter().any(|&(id, _)| id == e.id)
            {
                match walls {
                    WallTrials::Censor => target.censor(near.reach_m, cage),
                    WallTrials::Simulate => {
                        // A robot's trial (a simulation's record has no
                        // cage) with a before image: else where it started
                        // is not known, and it is censored.
                        let in_cage = InCage::of(trial, &target.track, d, near.reach_m, cage)
                            .filter(|_| settled);
                        let mut censored = target.clone();
                        censored.censor(near.reach_m, cage);
                        if in_cage.is_some() {
                            target.in_cage = in_cage;
                            target.fallback = Some(Box::new(censored));
                        } else {
                            target = censored;
                        }
                    }
                    WallTrials::Fit => {}
                }
            }
            // After the heading was told from the whole track.
            if let Some(window) = track_window_ns {
                target.cut_track(window);
            }
            Ok(target)
        })
        .collect()
}

impl Target {
    /// Keeps the track's points up to `window_ns` after step 0's deadline,
    /// and its fallback's.
    fn cut_track(&mut self, window_ns: u64) {
        self.track.retain(|&(t, _)| t <= window_ns);
        if let Some(fallback) = &mut self.fallback {
            fallback.cut_track(window_ns);
        }
    }

    /// Censors a trial that came within `reach_m` of `cage`'s walls: its
    /// distance a lower bound, its contacts and track kept only from
    /// before the first tracked point within the reach (none where there
    /// is no such point: the reach was met where the camera did not
    /// track, before or after).
    fn censor(&mut self, reach_m: f64, cage: &proto::Cage) {
        self.censored = true;
        let met = self
            .track
            .iter()
            .find(|(_, p)| cage.wall_distance_m(p.x, p.y) < reach_m)
            .map(|&(t_ns, _)| t_ns);
        let Some(met_ns) = met.filter(|&t| t > 0) else {
            self.track.clear();
            self.contacts.clear();
            return;
        };
        self.track.retain(|&(t, _)| t < met_ns);
        // Sample i is read at the end of step i, (i + 1) steps after step
        // 0's deadline (`track_distance_error_m`): those read before the
        // reach was met are kept.
        let read_before = met_ns.div_ceil(CONTROL_STEP_NS).saturating_sub(1) as usize;
        self.contacts
            .truncate(read_before.saturating_sub(INIT_STEPS as usize));
    }
}

/// Whether the trial at `index` (from 0) of a record is held out of a fit
/// that holds out every `holdout_every`-th (the 4th, 8th, …; 0: none).
fn held_out(index: usize, holdout_every: usize) -> bool {
    holdout_every > 0 && (index + 1).is_multiple_of(holdout_every)
}

/// A bootstrap resample of `trials`: as many, drawn with replacement.
pub(crate) fn resample(trials: &[RecordedTrial], rng: &mut impl Rng) -> Vec<RecordedTrial> {
    let n = trials.len();
    (0..n)
        .map(|_| trials[rng.random_range(0..n)].clone())
        .collect()
}

fn gait_contacts(trial: &RecordedTrial) -> Vec<Option<u16>> {
    trial
        .contacts
        .iter()
        .skip(INIT_STEPS as usize)
        .copied()
        .collect()
}

/// One simulation of a trial: the distance the marker moved, the contact
/// agreement with the target and the track error where it was tracked;
/// `None` where it failed.
fn simulated(
    robot: &SimRobot,
    target: &Target,
    observation: Option<&Observation>,
    start: Start,
) -> Option<Run> {
    let trial = match observation {
        Some(observation) => robot.simulate_observed(&target.schedule, observation, start),
        None => robot.clone().run_trial(&target.schedule),
    }
    .ok()?;
    scored(&trial, target, observation.is_some())
}

/// One simulation of a robot's trial near a wall in its cage ([`InCage`])
/// from the start turned by `yaw_rad`; `rest_marker_m` is the marker's
/// place in the rest pose ([`SimRobot::rest_marker_m`]). Where the caged
/// simulation breaks (a robot pressed against a wall can push an actuator
/// through its end stop in the solver, which a robot's trial never does),
/// the free one is scored as the trial censored (its `fallback`: the
/// distance a lower bound, so the run's distance counts as no more than
/// the recorded one), so that a parameter set is not judged by where the
/// solver gives way. Where the heading is told from a tracked point, the
/// free simulation stops there, and what it would have done after (a
/// divergence too) does not count.
fn simulated_in_cage(
    robot: &SimRobot,
    target: &Target,
    observation: &Observation,
    in_cage: &InCage,
    yaw_rad: f64,
    rest_marker_m: glam::DVec2,
) -> Option<Run> {
    let schedule = &target.schedule;
    let free_start = Start::turned(yaw_rad);
    let free = || robot.simulate_observed(schedule, observation, free_start);
    // The free trial simulated whole, where the heading was told from its
    // end.
    let mut first = None;
    let turn = match in_cage.went {
        None => 0.0,
        Some((when, went)) => {
            let way = match when {
                // Only as far as the track's point: the steps after it do
                // not move the marker there (a fifth of the trial on the
                // records of scripts/measure-walls).
                Some(t_ns) => {
                    let from = glam::DVec2::from_angle(yaw_rad).rotate(rest_marker_m);
                    let path = robot
                        .marker_path(schedule, free_start, path_samples_read(t_ns))
                        .ok()?;
                    path_at(&path, t_ns)? - from
                }
                None => first
                    .insert(free().ok()?)
                    .fitness
                    .settled_marker_displacement_m?
                    .truncate(),
            };
            if way.length() > 0.0 {
                way.angle_to(went)
            } else {
                0.0
            }
        }
    };
    let start = Start::marker_at(yaw_rad + turn, rest_marker_m, in_cage.start_m);
    match robot.simulate_observed_in_cage(schedule, observation, start, in_cage.cage_m) {
        Ok(trial) => scored(&trial, target, true),
        Err(_) => {
            let censored = target.fallback.as_deref()?;
            let free = match first {
                Some(trial) => trial,
                None => free().ok()?,
            };
            let run = scored(&free, censored, true)?;
            Some(Run {
                distance_m: run.distance_m.min(censored.distance_m),
                ..run
            })
        }
    }
}

/// How a simulated trial met `target`: its distance (over the gait, or at
/// rest to at rest where `at_rest`, as a robot's camera measures), contact
/// agreement and track error.
fn scored(trial: &nonaped_schemas::contract::Trial, target: &Target, at_rest: bool) -> Option<Run> {
    let d = if at_rest {
        trial.fitness.settled_marker_displacement_m
    } else {
        trial.fitness.marker_displacement_m
    }?;
    let (mut same, mut read) = (0u32, 0u32);
    for (sample, bits) in trial
        .samples
        .iter()
        .skip(INIT_STEPS as usize)
        .zip(&target.contacts)
    {
        let Some(bits) = bits else { continue };
        let sim = contact_bits(&sample.foot_contact);
        same += (!(sim ^ bits) & target.sensed).count_ones();
        read += target.sensed.count_ones();
    }
    let agreement = if read > 0 {
        f64::from(same) / f64::from(read)
    } else {
        1.0
    };
    let path: Vec<glam::DVec3> = trial.samples.iter().map(|s| s.marker_m).collect();
    Some(Run {
        distance_m: d.x.hypot(d.y),
        agreement,
        track_errors_m: track_distance_errors_m(&target.track, &path).unwrap_or_default(),
    })
}

/// How one trial's simulation met the record.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialFit {
    /// The simulated distance (the mean over the starts) less the recorded
    /// one, metres; a censored trial's no more than 0.
    pub error_m: f64,
    /// The share of contact readings that agree.
    pub agreement: f64,
    /// The track error, metres, where the trial was tracked: the mean over
    /// the starts of each one's
    /// ([`track_distance_error_m`](nonaped_schemas::contract::track_distance_error_m)),
    /// or, point by point, the root mean square of `track_points_m`.
    pub track_error_m: Option<f64>,
    /// Point by point ([`CalibrationPlan::track_window_ns`]), each track
    /// point's error, metres: the camera's distance from the start less
    /// the starts' mean; empty otherwise.
    pub track_points_m: Vec<f64>,
}

/// One trial of a calibration, and how the model met it before and
/// after.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialOutcome {
    pub evaluation_id: u64,
    /// The marker's recorded distance, metres.
    pub distance_m: f64,
    pub held_out: bool,
    /// Fitted as censored near a wall.
    pub censored: bool,
    /// Simulated in its cage.
    pub caged: bool,
    pub before: TrialFit,
    pub after: TrialFit,
}

impl TrialFit {
    /// A trial the simulation could not complete: as far off as a
    /// half-metre error with no contact right.
    const FAILED: TrialFit = TrialFit {
        error_m: 10.0 * DISTANCE_SCALE_M,
        agreement: 0.0,
        track_error_m: None,
        track_points_m: Vec::new(),
    };

    /// The residuals whose squares add up to its loss, `2 + track_rows` of
    /// them: the distance's, the contacts' and the track's, its root mean
    /// square (0 where it was not tracked), or point by point each point's
    /// error over 5 cm · √(its points), so that their squares add up to
    /// the same; the rest 0.
    fn residuals(&self, track_rows: usize) -> Vec<f64> {
        let [distance, contacts, track] = self.whole_residuals();
        let mut residuals = vec![distance, contacts];
        if self.track_points_m.is_empty() {
            residuals.push(track);
        } else {
            let scale = DISTANCE_SCALE_M * (self.track_points_m.len() as f64).sqrt();
            residuals.extend(self.track_points_m.iter().map(|e| e / scale));
        }
        residuals.resize(2 + track_rows.max(1), 0.0);
        residuals
    }

    /// The distance's, the contacts' and the whole track's residual (its
    /// root mean square; 0 where it was not tracked): their squares are
    /// the loss, point by point or not.
    fn whole_residuals(&self) -> [f64; 3] {
        [
            self.error_m / DISTANCE_SCALE_M,
            (CONTACT_WEIGHT * (1.0 - self.agreement).max(0.0)).sqrt(),
            self.track_error_m.unwrap_or(0.0) / DISTANCE_SCALE_M,
        ]
    }

    fn loss(&self) -> f64 {
        sum_of_squares(&self.whole_residuals())
    }
}

/// What one simulation of a trial gives ([`simulated`]).
#[derive(Debug, Clone, PartialEq)]
struct Run {
    /// How far the marker went, metres.
    distance_m: f64,
    /// The share of contact readings that agree.
    agreement: f64,
    /// Each track point's error ([`track_distance_errors_m`]); empty where
    /// the trial was not tracked.
    track_errors_m: Vec<f64>,
}

/// How many starts a trial is simulated from: a robot's trial from
/// `replicas` starts turned evenly about the vertical (where it started
/// facing is not known, and the gaits are chaotic: the mean over starts is
/// the model's prediction), a simulation's from its rest pose alone.
fn starts_of(observation: Option<&Observation>, replicas: usize) -> usize {
    if observation.is_some() {
        replicas.max(1)
    } else {
        1
    }
}

/// Which headings a robot's trial is simulated from: the search's, or
/// those between them. A chaotic gait's distance from a start is one draw
/// of its chaos; the best of hundreds of sets on the search's draw is in
/// part the set whose draw happened to fit (docs/design.md, "The reality
/// gap", finding 11), which the other draw does not share.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Draw {
    /// Starts turned evenly from the rest pose's heading.
    Searched,
    /// The same turned half a step more.
    Fresh,
}

impl Draw {
    /// The turn from the search's headings, in steps between starts.
    fn turn(self) -> f64 {
        match self {
            Draw::Searched => 0.0,
            Draw::Fresh => 0.5,
        }
    }
}

/// The heading of start `k` of `starts` on `draw`, radians.
fn start_yaw(k: usize, starts: usize, draw: Draw) -> f64 {
    std::f64::consts::TAU * (k as f64 + draw.turn()) / starts as f64
}

impl TrialFit {
    /// A trial's fit from its simulations from each start, in the starts'
    /// order: their mean against `target`, [`TrialFit::FAILED`] if any
    /// failed; the track point by point where `pointwise`.
    fn of_runs(target: &Target, runs: &[Option<Run>], pointwise: bool) -> TrialFit {
        let Some(runs) = runs
            .iter()
            .map(Option::as_ref)
            .collect::<Option<Vec<&Run>>>()
        else {
            return TrialFit::FAILED;
        };
        let n = runs.len() as f64;
        let error_m = runs.iter().map(|r| r.distance_m).sum::<f64>() / n - target.distance_m;
        let track_points_m = if pointwise {
            track_point_means(&runs)
        } else {
            Vec::new()
        };
        let track_error_m = if pointwise {
            root_mean_square(&track_points_m)
        } else {
            mean_of(
                runs.iter()
                    .filter_map(|r| root_mean_square(&r.track_errors_m)),
            )
        };
        TrialFit {
            // A censored trial's distance a lower bound: only falling
            // short of it is an error.
            error_m: if target.censored {
                error_m.min(0.0)
            } else {
                error_m
            },
            agreement: runs.iter().map(|r| r.agreement).sum::<f64>() / n,
            track_error_m,
            track_points_m,
        }
    }
}

/// Each track point's error over the starts: the mean of the runs that
/// reach it (a start scored from its free simulation as the trial censored
/// has the track's points before the reach alone: [`simulated_in_cage`]);
/// as many points as the longest run's.
fn track_point_means(runs: &[&Run]) -> Vec<f64> {
    let points = runs
        .iter()
        .map(|r| r.track_errors_m.len())
        .max()
        .unwrap_or(0);
    (0..points)
        .map(|k| {
            mean_of(runs.iter().filter_map(|r| r.track_errors_m.get(k).copied())).unwrap_or(0.0)
        })
        .collect()
}

/// The parameter set at `x` (scaled knobs) over `base`.
fn params_at(base: &RobotParams, knobs: &[Knob], x: &[f64]) -> Result<RobotParams, ParamsError> {
    knobs
        .iter()
        .zip(x)
        .try_fold(base.clone(), |p, (knob, &xi)| {
            p.with_value(&knob.key, knob.value(xi))
        })
}

/// Targets of a record simulated as a calibration does: each robot trial
/// from `replicas` starts, in parallel on `pool`.
struct Simulation<'a> {
    source: &'a RecordedTrials,
    targets: &'a [Target],
    replicas: usize,
    /// The track fitted point by point ([`CalibrationPlan::track_window_ns`]).
    pointwise: bool,
    pool: &'a rayon::ThreadPool,
}

impl Simulation<'_> {
    /// Every target's fit under `params` from `draw`'s starts: a trial
    /// that is there more than once (a bootstrap resample), once.
    fn fits(&self, params: RobotParams, draw: Draw) -> Result<Vec<TrialFit>, CalibrationError> {
        let (targets, replicas) = (self.targets, self.replicas);
        let robot = SimRobot::new(params)?;
        let observation = self.source.observation.as_ref();
        let ids: Vec<u64> = targets.iter().map(|t| t.evaluation_id).collect();
        let (first, of_target) = distinct(&ids);
        // Every start of every trial is a task of its own, so that the
        // threads' work comes in pieces of one simulation (measured on a
        // record: the two cores 96–98 % busy, 94–97 % with a trial's
        // starts as one task).
        let starts = starts_of(observation, replicas);
        // Only a robot's trials are caged ([`targets`]).
        let rest_marker_m = targets
            .iter()
            .any(|t| t.in_cage.is_some())
            .then(|| robot.rest_marker_m());
        let runs: Vec<Option<Run>> = self.pool.install(|| {
            (0..first.len() * starts)
                .into_par_iter()
                .map(|n| {
                    let target = &targets[first[n / starts]];
                    let yaw = start_yaw(n % starts, starts, draw);
                    match (target.in_cage.as_ref(), observation, rest_marker_m) {
                        (Some(in_cage), Some(observation), Some(rest)) => {
                            simulated_in_cage(&robot, target, observation, in_cage, yaw, rest)
                        }
                        _ => simulated(&robot, target, observation, Start::turned(yaw)),
                    }
                })
                .collect()
        });
        let simulated: Vec<TrialFit> = first
            .iter()
            .zip(runs.chunks(starts))
            .map(|(&i, runs)| TrialFit::of_runs(&targets[i], runs, self.pointwise))
            .collect();
        Ok(of_target.iter().map(|&k| simulated[k].clone()).collect())
    }

    /// The targets' disagreement with `params` from `draw`'s starts.
    fn disagreement(
        &self,
        params: RobotParams,
        draw: Draw,
    ) -> Result<Disagreement, CalibrationError> {
        Ok(disagreement(self.targets, &self.fits(params, draw)?))
    }
}

/// The first position of each distinct value of `ids`, and for each
/// position the index of its value's among those.
pub(crate) fn distinct(ids: &[u64]) -> (Vec<usize>, Vec<usize>) {
    let mut first: Vec<usize> = Vec::new();
    let of_position = ids
        .iter()
        .enumerate()
        .map(|(j, id)| {
            first
                .iter()
                .position(|&i| ids[i] == *id)
                .unwrap_or_else(|| {
                    first.push(j);
                    first.len() - 1
                })
        })
        .collect();
    (first, of_position)
}

/// The disagreement of `fits` (one a target, in order) with the targets.
fn disagreement(targets: &[Target], fits: &[TrialFit]) -> Disagreement {
    let of = |held_out: bool| {
        targets
            .iter()
            .zip(fits)
            .filter(move |(t, _)| t.held_out == held_out)
            .map(|(_, f)| f)
    };
    let mean = |held_out: bool, pick: fn(&TrialFit) -> f64| mean_of(of(held_out).map(pick));
    Disagreement {
        loss: mean(false, TrialFit::loss).unwrap_or(0.0),
        fit_error_m: mean(false, |f| f.error_m.abs()).unwrap_or(0.0),
        held_out_error_m: mean(true, |f| f.error_m.abs()),
        // Of the trials with contacts to agree with (a censored trial may
        // have none left): a FAILED one's none agree.
        contact_agreement: mean_of(
            targets
                .iter()
                .zip(fits)
                .filter(|(t, _)| !t.held_out && t.contacts.iter().any(Option::is_some))
                .map(|(_, f)| f.agreement),
        )
        .unwrap_or(1.0),
        track_error_m: mean_of(of(false).filter_map(|f| f.track_error_m)),
    }
}

/// The mean of `values`; `None` for none.
fn mean_of(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The step of the finite differences, in scaled units (15 % of a box).
/// A gait's distance is chaotic: any change of a parameter draws its
/// chaos anew, so a difference over a small step is mostly that draw, and
/// JᵀJ mostly the draws' variance, which the standard errors took for
/// curvature (at the 0.1 used before, they came out half as wide as at
/// this step: docs/design.md, "The reality gap", finding 10).
const DIFFERENCE_STEP: f64 = 0.3;

/// The residuals of every fitted trial at a point of the scaled boxes,
/// in trial order (three a trial: [`TrialFit::residuals`]).
type Residuals<'a> = dyn FnMut(&[f64]) -> Result<Vec<f64>, CalibrationError> + 'a;

/// The residuals' Jacobian at `x` (scaled units; `at` the residuals
/// there) by central differences of [`DIFFERENCE_STEP`], one-sided at a
/// box's edge: 2p more parameter sets.
fn jacobian(
    residuals: &mut Residuals<'_>,
    x: &[f64],
    at: &[f64],
) -> Result<Vec<Vec<f64>>, CalibrationError> {
    jacobian_by(residuals, x, at, DIFFERENCE_STEP)
}

/// [`jacobian`] by differences of `step`.
fn jacobian_by(
    residuals: &mut Residuals<'_>,
    x: &[f64],
    at: &[f64],
    step: f64,
) -> Result<Vec<Vec<f64>>, CalibrationError> {
    let (m, p) = (at.len(), x.len());
    let mut jacobian = vec![vec![0.0; p]; m];
    for j in 0..p {
        let (lo, hi) = ((x[j] - step).max(-1.0), (x[j] + step).min(1.0));
        let moved = |v: f64| {
            let mut y = x.to_vec();
            y[j] = v;
            y
        };
        let (r_lo, r_hi) = (residuals(&moved(lo))?, residuals(&moved(hi))?);
        for i in 0..m {
            jacobian[i][j] = (r_hi[i] - r_lo[i]) / (hi - lo);
        }
    }
    Ok(jacobian)
}

/// The steps a polishing round tries, the damping raised after each that
/// fits worse.
pub const POLISH_TRIES: usize = 5;

/// Where a polish ended: the point, its residuals and their Jacobian
/// there, and how many of its rounds moved it.
#[derive(Debug, Clone, PartialEq)]
struct Polished {
    x: Vec<f64>,
    residuals: Vec<f64>,
    jacobian: Vec<Vec<f64>>,
    moved: usize,
}

/// Levenberg–Marquardt from `x` (residuals `at`) in the box [−1, 1]ᵖ:
/// each round the Jacobian there ([`jacobian`]), then the step δ solving
/// (JᵀJ + λ·diag JᵀJ) δ = −Jᵀr, clamped to the box, kept if its residuals'
/// sum of squares is less (λ then falls threefold), else λ raised tenfold
/// and tried again, [`POLISH_TRIES`] times at most (from λ 0.01 a step
/// shortens toward the steepest descent's, so some step fits better
/// unless the point is the bottom, or the loss's noise hides the way). Ends after `rounds`
/// rounds, or a round that found nothing better; the Jacobian returned is
/// at the point returned. `between` runs before each round (progress, a
/// stop request). The search's best set lies in a valley CMA-ES narrows
/// slowly: forces and masses trade off, and a few gradient steps along it
/// cost less than the generations that would find the same.
fn polish(
    residuals: &mut Residuals<'_>,
    x: Vec<f64>,
    at: Vec<f64>,
    rounds: usize,
    between: &mut dyn FnMut(usize) -> Result<(), CalibrationError>,
) -> Result<Polished, CalibrationError> {
    between(0)?;
    let mut polished = Polished {
        jacobian: jacobian(residuals, &x, &at)?,
        x,
        residuals: at,
        moved: 0,
    };
    let mut damping = 1e-2;
    for round in 0..rounds {
        let mut better = None;
        for _ in 0..POLISH_TRIES {
            let Some(step) = damped_step(&polished.jacobian, &polished.residuals, damping) else {
                break;
            };
            let y: Vec<f64> = polished
                .x
                .iter()
                .zip(&step)
                .map(|(x, d)| (x + d).clamp(-1.0, 1.0))
                .collect();
            if y == polished.x {
                break;
            }
            let r = residuals(&y)?;
            if sum_of_squares(&r) < sum_of_squares(&polished.residuals) {
                damping /= 3.0;
                better = Some((y, r));
                break;
            }
            damping *= 10.0;
        }
        let Some((x, r)) = better else {
            break;
        };
        polished.moved += 1;
        if round + 1 < rounds {
            between(round + 1)?;
        }
        polished.jacobian = jacobian(residuals, &x, &r)?;
        polished.x = x;
        polished.residuals = r;
    }
    Ok(polished)
}

/// The most parameter sets a [`polish`] of `rounds` rounds of `p`
/// parameters simulates, with the residuals at its start: a Jacobian
/// (2p) at the start and after each kept step, and its tries.
fn polish_sets(p: usize, rounds: usize) -> usize {
    1 + (rounds + 1) * 2 * p + rounds * POLISH_TRIES
}

/// The sum of the squares of `residuals`.
fn sum_of_squares(residuals: &[f64]) -> f64 {
    residuals.iter().map(|r| r * r).sum()
}

/// The Levenberg–Marquardt step δ = −(JᵀJ + λ·diag JᵀJ)⁻¹ Jᵀr; 0 for a
/// parameter no residual moves; `None` if the rest is singular.
fn damped_step(jacobian: &[Vec<f64>], residuals: &[f64], damping: f64) -> Option<Vec<f64>> {
    let p = jacobian.first().map_or(0, Vec::len);
    let moved = moved_columns(jacobian);
    let mut normal = normal_matrix(jacobian, &moved);
    for (k, row) in normal.iter_mut().enumerate() {
        row[k] *= 1.0 + damping;
    }
    let inverse = invert(normal)?;
    let gradient: Vec<f64> = moved
        .iter()
        .map(|&j| {
            jacobian
                .iter()
                .zip(residuals)
                .map(|(row, r)| row[j] * r)
                .sum()
        })
        .collect();
    let mut step = vec![0.0; p];
    for (k, &j) in moved.iter().enumerate() {
        step[j] = -inverse[k]
            .iter()
            .zip(&gradient)
            .map(|(a, g)| a * g)
            .sum::<f64>();
    }
    Some(step)
}

/// The columns of `jacobian` some residual moves (not zero, relative to
/// the largest).
fn moved_columns(jacobian: &[Vec<f64>]) -> Vec<usize> {
    let p = jacobian.first().map_or(0, Vec::len);
    let column_norm = |j: usize| jacobian.iter().map(|row| row[j] * row[j]).sum::<f64>();
    let largest = (0..p).map(column_norm).fold(0.0f64, f64::max);
    (0..p)
        .filter(|&j| largest > 0.0 && column_norm(j) > 1e-18 * largest)
        .collect()
}

/// JᵀJ over the columns `moved`.
fn normal_matrix(jacobian: &[Vec<f64>], moved: &[usize]) -> Vec<Vec<f64>> {
    moved
        .iter()
        .map(|&a| {
            moved
                .iter()
                .map(|&b| jacobian.iter().map(|row| row[a] * row[b]).sum())
                .collect()
        })
        .collect()
}

/// The track's residuals a trial has ([`TrialFit::residuals`]): one, its
/// root mean square, or point by point as many as the most points of a
/// trial of `targets`' (at least one).
fn track_rows(targets: &[Target], pointwise: bool) -> usize {
    if pointwise {
        targets
            .iter()
            .map(|t| t.track.len())
            .max()
            .unwrap_or(0)
            .max(1)
    } else {
        1
    }
}

/// The estimates' covariance in scaled units, by a linearisation at the
/// estimate: over the columns of the residuals' Jacobian some residual
/// moves (a parameter no residual moves, its column zero, has none: a step
/// of the valve delay within one physics substep), as if the others were
/// fixed where they are.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Covariance {
    /// The parameters it is of, in the knobs' order.
    moved: Vec<usize>,
    /// Over `moved`.
    matrix: Vec<Vec<f64>>,
}

impl Covariance {
    /// The loss's curvature: s²(JᵀJ)⁻¹, s² = `rss` / (m − p), of a fit
    /// whose residuals' Jacobian is `jacobian` (m rows of p), as if every
    /// residual were an error of its own of one variance. `None` if JᵀJ is
    /// singular (two columns alike, or none moved).
    fn of_curvature(jacobian: &[Vec<f64>], rss: f64) -> Option<Covariance> {
        let (moved, inverse) = normal_inverse(jacobian)?;
        let variance = rss / (jacobian.len().saturating_sub(moved.len()).max(1)) as f64;
        Some(Covariance {
            matrix: scaled(&inverse, variance),
            moved,
        })
    }

    /// Clustered by trial, with Bell and McCaffrey's small-sample
    /// adjustment (CR2): (JᵀJ)⁻¹ (Σₜ gₜgₜᵀ) (JᵀJ)⁻¹, gₜ = Jₜᵀ (I −
    /// Hₜₜ)^−½ rₜ over trial t's `per_trial` residuals (rows in trial
    /// order), Hₜₜ = Jₜ (JᵀJ)⁻¹ Jₜᵀ the trial's block of the hat matrix. A
    /// trial's residuals come from one chaotic run, so they err together:
    /// the curvature counts them as three errors where there is about
    /// one, and is then too narrow; this one asks only that the trials err
    /// independently, of variances of their own. A fit of a few trials
    /// leans on each: a trial that alone moves a parameter pulls the fit
    /// to itself, and its residuals shrink by (I − Hₜₜ), so that the plain
    /// sandwich is too narrow (with 7 parameters and 16 trials the mean
    /// leverage is 7/16). Undoing that shrinkage makes the covariance
    /// exact in expectation where the residuals are independent and of one
    /// variance (the pseudo-inverse where a trial alone fixes a direction,
    /// its residual there 0). `None` as [`Covariance::of_curvature`], or
    /// for fewer than two trials.
    fn of_trials(jacobian: &[Vec<f64>], residuals: &[f64], per_trial: usize) -> Option<Covariance> {
        let (m, per_trial) = (jacobian.len(), per_trial.max(1));
        let trials = m / per_trial;
        if trials < 2 || residuals.len() != m {
            return None;
        }
        let (moved, inverse) = normal_inverse(jacobian)?;
        let k = moved.len();
        let mut meat = vec![vec![0.0; k]; k];
        for (rows, r) in jacobian.chunks(per_trial).zip(residuals.chunks(per_trial)) {
            // The trial's rows over the moved columns, and its leverage.
            let rows: Vec<Vec<f64>> = rows
                .iter()
                .map(|row| moved.iter().map(|&j| row[j]).collect())
                .collect();
            let columns = transposed(&rows);
            let hat = product(&product(&rows, &inverse), &columns);
            let unshrunk: Vec<Vec<f64>> = hat
                .iter()
                .enumerate()
                .map(|(a, row)| {
                    row.iter()
                        .enumerate()
                        .map(|(b, h)| f64::from(u8::from(a == b)) - h)
                        .collect()
                })
                .collect();
            let g = times(&columns, &times(&inverse_root(unshrunk), r));
            for a in 0..k {
                for b in 0..k {
                    meat[a][b] += g[a] * g[b];
                }
            }
        }
        Some(Covariance {
            matrix: product(&product(&inverse, &meat), &inverse),
            moved,
        })
    }

    /// Each parameter's standard error (`p` of them): `None` for one the
    /// covariance is not of.
    fn errors(&self, p: usize) -> Vec<Option<f64>> {
        let mut errors = vec![None; p];
        for (k, &j) in self.moved.iter().enumerate() {
            let e = self.matrix[k][k].sqrt();
            errors[j] = e.is_finite().then_some(e);
        }
        errors
    }
}

/// The columns of `jacobian` some residual moves, and (JᵀJ)⁻¹ over them;
/// `None` if that is singular.
fn normal_inverse(jacobian: &[Vec<f64>]) -> Option<(Vec<usize>, Vec<Vec<f64>>)> {
    let moved = moved_columns(jacobian);
    let inverse = invert(normal_matrix(jacobian, &moved))?;
    Some((moved, inverse))
}

/// Orders `combinations` best known first: by their tolerance, which
/// every part added to them (restarts, bootstrap) may change.
fn best_known_first(combinations: &mut [Combination]) {
    combinations.sort_by(|a, b| a.tolerance().total_cmp(&b.tolerance()));
}

/// Every element of `a` times `by`.
fn scaled(a: &[Vec<f64>], by: f64) -> Vec<Vec<f64>> {
    a.iter()
        .map(|row| row.iter().map(|x| x * by).collect())
        .collect()
}

/// The matrix product a·b.
fn product(a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let columns = b.first().map_or(0, Vec::len);
    a.iter()
        .map(|row| {
            (0..columns)
                .map(|j| row.iter().zip(b).map(|(x, b_row)| x * b_row[j]).sum())
                .collect()
        })
        .collect()
}

/// The transpose of a.
fn transposed(a: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let columns = a.first().map_or(0, Vec::len);
    (0..columns)
        .map(|j| a.iter().map(|row| row[j]).collect())
        .collect()
}

/// The matrix a times the vector v.
fn times(a: &[Vec<f64>], v: &[f64]) -> Vec<f64> {
    a.iter()
        .map(|row| row.iter().zip(v).map(|(x, y)| x * y).sum())
        .collect()
}

/// A^−½ of a symmetric positive semidefinite matrix, by its eigenvalues:
/// the pseudo-inverse's root, 0 along an eigenvalue within 1e-10 of 0
/// (relative to the largest, or to 1).
fn inverse_root(a: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    let n = a.len();
    let (values, vectors) = symmetric_eigen(a);
    let largest = values.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    let roots: Vec<f64> = values
        .iter()
        .map(|&v| {
            if v > 1e-10 * largest {
                v.sqrt().recip()
            } else {
                0.0
            }
        })
        .collect();
    (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    vectors
                        .iter()
                        .zip(&roots)
                        .map(|(v, root)| v[i] * v[j] * root)
                        .sum()
                })
                .collect()
        })
        .collect()
}

/// The standard errors of [`Covariance::of_curvature`]; all `None` where
/// it is singular.
#[cfg(test)]
fn gauss_newton_errors(jacobian: &[Vec<f64>], rss: f64) -> Vec<Option<f64>> {
    let p = jacobian.first().map_or(0, Vec::len);
    Covariance::of_curvature(jacobian, rss).map_or(vec![None; p], |c| c.errors(p))
}

/// The principal axes of the estimates' `curvature` covariance
/// ([`Covariance::of_curvature`]) in the logarithms of the parameters,
/// best known first: each a product Πθⱼ^eⱼ and how well the fit knows it,
/// by that covariance and by `trials` ([`Covariance::of_trials`], of the
/// same columns) where there is one. The scaled coordinate uⱼ of
/// [`Knob::value`] moves θⱼ by (high − low)/2 a unit, so d log θⱼ = duⱼ
/// (high − low) / (2θⱼ). Parameters whose estimate (`values`, the knobs'
/// order) is not positive have no logarithm and are left out;
/// marginalised, not held fixed: the others' covariance is taken as it is.
/// Where forces trade off against masses the trials pin down their ratio
/// better than either (the "sloppy" directions of a model's parameters are
/// the long axes).
pub(crate) fn combinations(
    curvature: &Covariance,
    trials: Option<&Covariance>,
    knobs: &[Knob],
    values: &[f64],
) -> Vec<Combination> {
    let moved = &curvature.moved;
    // Positions in `moved` of the parameters with a logarithm, and the
    // factor from scaled units to it.
    let logs: Vec<(usize, f64)> = moved
        .iter()
        .enumerate()
        .filter(|&(_, &j)| values[j] > 0.0)
        .map(|(k, &j)| (k, (knobs[j].high - knobs[j].low) / (2.0 * values[j])))
        .collect();
    let in_logs = |matrix: &[Vec<f64>]| -> Vec<Vec<f64>> {
        logs.iter()
            .map(|&(a, fa)| logs.iter().map(|&(b, fb)| matrix[a][b] * fa * fb).collect())
            .collect()
    };
    let trials = trials
        .filter(|t| t.moved == *moved)
        .map(|t| in_logs(&t.matrix));
    let (eigenvalues, eigenvectors) = symmetric_eigen(in_logs(&curvature.matrix));
    let mut out: Vec<Combination> = eigenvalues
        .iter()
        .zip(&eigenvectors)
        .filter_map(|(&lambda, axis)| {
            let largest = axis.iter().fold(0.0f64, |m, c| m.max(c.abs()));
            if largest == 0.0 || !lambda.is_finite() {
                return None;
            }
            // The first exponent of some weight positive.
            let first = axis.iter().find(|c| c.abs() >= 0.05 * largest)?;
            let scale = largest.copysign(*first);
            let mut exponents = vec![0.0; knobs.len()];
            for (&(k, _), component) in logs.iter().zip(axis) {
                exponents[moved[k]] = component / scale;
            }
            // The product's logarithm is axis · ℓ / scale.
            let trials = trials.as_ref().map(|t| {
                let variance: f64 = (0..axis.len())
                    .map(|a| {
                        (0..axis.len())
                            .map(|b| axis[a] * t[a][b] * axis[b])
                            .sum::<f64>()
                    })
                    .sum();
                2.0 * variance.max(0.0).sqrt() / scale.abs()
            });
            Some(Combination {
                exponents,
                curvature: 2.0 * lambda.max(0.0).sqrt() / scale.abs(),
                trials,
                restarts: 0.0,
                bootstrap: None,
            })
        })
        .collect();
    best_known_first(&mut out);
    out
}

/// The eigenvalues of a symmetric matrix and their unit eigenvectors (the
/// i-th vector the i-th value's), by cyclic Jacobi rotations.
fn symmetric_eigen(mut a: Vec<Vec<f64>>) -> (Vec<f64>, Vec<Vec<f64>>) {
    let n = a.len();
    let mut v: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    let total: f64 = a.iter().flatten().map(|x| x * x).sum();
    for _sweep in 0..64 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off <= 1e-30 * total {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if a[p][q] == 0.0 {
                    continue;
                }
                // The rotation J that zeroes a[p][q] in JᵀAJ.
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                let rotate = |x: f64, y: f64| (c * x - s * y, s * x + c * y);
                for row in a.iter_mut() {
                    (row[p], row[q]) = rotate(row[p], row[q]);
                }
                let (upper, lower) = a.split_at_mut(q);
                for (x, y) in upper[p].iter_mut().zip(lower[0].iter_mut()) {
                    (*x, *y) = rotate(*x, *y);
                }
                for row in v.iter_mut() {
                    (row[p], row[q]) = rotate(row[p], row[q]);
                }
            }
        }
    }
    let values = (0..n).map(|i| a[i][i]).collect();
    let vectors = (0..n).map(|i| (0..n).map(|k| v[k][i]).collect()).collect();
    (values, vectors)
}

/// The inverse of a symmetric positive definite matrix by Gauss–Jordan
/// elimination with partial pivoting; `None` when it is singular.
fn invert(mut a: Vec<Vec<f64>>) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let mut inverse: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    let scale = a
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(f64::MIN_POSITIVE);
    for col in 0..n {
        let pivot = (col..n).max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs()))?;
        if a[pivot][col].abs() <= 1e-12 * scale {
            return None;
        }
        a.swap(col, pivot);
        inverse.swap(col, pivot);
        let d = a[col][col];
        for k in 0..n {
            a[col][k] /= d;
            inverse[col][k] /= d;
        }
        for row in 0..n {
            if row != col {
                let f = a[row][col];
                for k in 0..n {
                    a[row][k] -= f * a[col][k];
                    inverse[row][k] -= f * inverse[col][k];
                }
            }
        }
    }
    Some(inverse)
}

/// Calibrates `plan.knobs` of `base` (the record's parameters, or others)
/// on `source`'s trials; `on_progress` hears after each CMA-ES generation.
/// A stop request ends it between generations with
/// [`RunError::Interrupted`].
pub fn calibrate(
    source: &RecordedTrials,
    base: &RobotParams,
    plan: &CalibrationPlan,
    stop: &Stop,
    on_progress: &mut dyn FnMut(&CalibrationProgress),
) -> Result<Calibration, CalibrationError> {
    let started = Instant::now();
    for knob in &plan.knobs {
        if base.value_of(&knob.key).is_none() {
            return Err(CalibrationError::Unknown(knob.key.clone()));
        }
        if knob.high <= knob.low || !knob.low.is_finite() || !knob.high.is_finite() {
            return Err(CalibrationError::EmptyBox {
                key: knob.key.clone(),
                low: knob.low,
                high: knob.high,
            });
        }
    }
    if let Some(prior) = &plan.prior
        && (prior.centre.len() != plan.knobs.len()
            || !(prior.weight.is_finite() && prior.weight > 0.0)
            || prior.centre.iter().any(|c| !c.is_finite()))
    {
        return Err(CalibrationError::BadPrior);
    }
    let targets = targets(source, plan.holdout_every, plan.walls, plan.track_window_ns)?;
    let fitted = targets.iter().filter(|t| !t.held_out).count();
    if fitted < 2 {
        return Err(CalibrationError::TooFew(source.trials.len()));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(plan.threads.max(1))
        .build()
        .map_err(|err| CalibrationError::Search(err.to_string()))?;
    let all = Simulation {
        source,
        targets: &targets,
        replicas: plan.replicas,
        pointwise: plan.track_window_ns.is_some(),
        pool: &pool,
    };
    let before_fits = all.fits(base.clone(), Draw::Searched)?;
    let before = disagreement(&targets, &before_fits);
    // The search sees the fitted trials only: the held-out ones are
    // simulated before and after, not for every parameter set tried.
    let fitted_targets: Vec<Target> = targets.iter().filter(|t| !t.held_out).cloned().collect();
    let search = Simulation {
        targets: &fitted_targets,
        ..all
    };
    let nominal_x: Vec<f64> = plan
        .knobs
        .iter()
        .map(|k| k.scaled(base.value_of(&k.key).unwrap_or(k.low)))
        .collect();
    let values_at = |x: &[f64]| -> Vec<f64> {
        plan.knobs
            .iter()
            .zip(x)
            .map(|(k, &xi)| k.value(xi))
            .collect()
    };
    let penalty = |values: &[f64]| {
        plan.prior
            .as_ref()
            .map_or(0.0, |prior| prior.penalty(&plan.knobs, values))
    };
    let restarts = plan.restarts.max(1);
    let per_restart = (plan.evaluations / restarts).max(8);
    let p = plan.knobs.len();
    let polish_budget = if plan.uncertainty || plan.polish_rounds > 0 {
        polish_sets(p, plan.polish_rounds)
    } else {
        0
    };
    // Each restart's mean on both draws, the best sets and the start on
    // the fresh one.
    let observed = source.observation.is_some();
    let rechecks = if observed { plan.rechecks } else { 0 };
    let recheck_budget = if rechecks > 0 {
        rechecks + 1 + 2 * restarts
    } else {
        0
    };
    let budget = per_restart * restarts + recheck_budget + polish_budget;
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed);
    let mut evaluations = 0usize;
    let mut best_overall = f64::INFINITY;
    let mut bests: Vec<(f64, Vec<f64>)> = Vec::with_capacity(restarts);
    // Every set the restarts tried, with what they minimised (the loss,
    // plus the prior's penalty) and its loss, and each one's final mean:
    // the candidates of the choice.
    let tried: std::cell::RefCell<Vec<(f64, f64, Vec<f64>)>> = Default::default();
    let mut means: Vec<Vec<f64>> = Vec::with_capacity(restarts);
    for restart in 0..restarts {
        let start: Vec<f64> = if restart == 0 {
            nominal_x.clone()
        } else {
            (0..plan.knobs.len())
                .map(|_| rng.random_range(-0.8..0.8))
                .collect()
        };
        let error = std::cell::RefCell::new(None);
        let objective = |x: &DVector<f64>| -> f64 {
            let params = match params_at(base, &plan.knobs, x.as_slice()) {
                Ok(p) => p,
                Err(_) => return INVALID_PARAMS_LOSS,
            };
            match search.disagreement(params, Draw::Searched) {
                Ok(d) => {
                    let x: Vec<f64> = x.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
                    let objective = d.loss + penalty(&values_at(&x));
                    tried.borrow_mut().push((objective, d.loss, x));
                    objective
                }
                Err(err) => {
                    error.borrow_mut().get_or_insert(err);
                    f64::NAN
                }
            }
        };
        let mut search = CMAESOptions::new(start, plan.step_size)
            .max_function_evals(per_restart)
            .tol_fun(1e-4)
            .seed(plan.seed.wrapping_add(restart as u64))
            .build(objective)
            .map_err(|err| CalibrationError::Search(format!("{err:?}")))?;
        let done_before = evaluations;
        loop {
            let ended = search.next();
            evaluations = done_before + search.function_evals();
            let best = search
                .overall_best_individual()
                .map_or(f64::INFINITY, |b| b.value);
            best_overall = best_overall.min(best);
            on_progress(&CalibrationProgress {
                restart,
                restarts,
                polish_round: None,
                rechecking: false,
                evaluations,
                budget,
                best_loss: best_overall,
            });
            if ended.is_some() {
                break;
            }
            if stop.requested() {
                return Err(RunError::Interrupted {
                    evaluations: evaluations as u64,
                }
                .into());
            }
        }
        let best = search.overall_best_individual().map(|b| {
            (
                b.value,
                b.point.iter().map(|v| v.clamp(-1.0, 1.0)).collect(),
            )
        });
        means.push(search.mean().iter().map(|v| v.clamp(-1.0, 1.0)).collect());
        drop(search);
        if let Some(err) = error.into_inner() {
            return Err(err);
        }
        if let Some(best) = best {
            bests.push(best);
        }
    }
    let (best_loss, best_x) = bests
        .iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .cloned()
        .ok_or_else(|| {
            CalibrationError::Search("no restart evaluated a parameter set".to_owned())
        })?;
    // The start (CMA-ES does not evaluate its mean) may fit better than
    // every set the search tried, as a short refit's can: then it stays,
    // as it is, where it lies in its boxes.
    let start_inside = plan.knobs.iter().all(|k| {
        base.value_of(&k.key)
            .is_some_and(|v| (k.low..=k.high).contains(&v))
    });
    let mut candidates: Vec<Candidate> = Vec::new();
    if start_inside {
        let values = values_of(&plan.knobs, base);
        let at = penalty(&values);
        candidates.push(Candidate::searched(
            Origin::Start,
            nominal_x.clone(),
            values,
            before.loss,
            at,
        ));
    }
    // The start as it is; any other candidate at its point of the boxes.
    let params_of = |k: &Candidate| match k.origin {
        Origin::Start => Ok(base.clone()),
        _ => params_at(base, &plan.knobs, &k.x),
    };
    // A candidate at `x` of the boxes, of loss `loss` as searched.
    let candidate_at = |origin: Origin, x: Vec<f64>, loss: f64| {
        let values = values_at(&x);
        let at = penalty(&values);
        Candidate::searched(origin, x, values, loss, at)
    };
    if rechecks == 0 {
        // What the search minimised, less the penalty.
        let loss = best_loss - penalty(&values_at(&best_x));
        candidates.push(candidate_at(Origin::Tried(0), best_x, loss));
    } else {
        let mut tried = tried.into_inner();
        tried.sort_by(|a, b| a.0.total_cmp(&b.0));
        tried.dedup_by(|a, b| a.2 == b.2);
        for (rank, (_, loss, x)) in tried.into_iter().take(rechecks).enumerate() {
            candidates.push(candidate_at(Origin::Tried(rank), x, loss));
        }
        let loss_of = |params: RobotParams, draw: Draw| -> Result<f64, CalibrationError> {
            Ok(search.disagreement(params, draw)?.loss)
        };
        // The means were never evaluated: on the search's draw first.
        for (restart, x) in means.into_iter().enumerate() {
            let loss = loss_of(params_at(base, &plan.knobs, &x)?, Draw::Searched)?;
            evaluations += 1;
            candidates.push(candidate_at(Origin::Mean(restart), x, loss));
        }
        for candidate in &mut candidates {
            candidate.fresh_loss = Some(loss_of(params_of(candidate)?, Draw::Fresh)?);
            evaluations += 1;
            best_overall = best_overall.min(candidate.searched_loss);
            on_progress(&CalibrationProgress {
                restart: restarts - 1,
                restarts,
                polish_round: None,
                rechecking: true,
                evaluations,
                budget,
                best_loss: best_overall,
            });
            if stop.requested() {
                return Err(RunError::Interrupted {
                    evaluations: evaluations as u64,
                }
                .into());
            }
        }
    }
    // The first of the least: the start where nothing fits better.
    let chosen = (0..candidates.len())
        .min_by(|&a, &b| candidates[a].loss().total_cmp(&candidates[b].loss()))
        .unwrap_or(0);
    let pick = &candidates[chosen];
    let (params, best_x, chosen_loss) = (params_of(pick)?, pick.x.clone(), pick.searched_loss);
    let chosen_penalty = pick.penalty;
    // The residuals the polish minimises: the trials', then the prior's.
    let track_rows = track_rows(&fitted_targets, plan.track_window_ns.is_some());
    let per_trial = 2 + track_rows;
    let data_rows = fitted * per_trial;
    let choice = Choice { candidates, chosen };
    let mut polish_steps = 0;
    let (params, best_x, errors, combinations) = if plan.uncertainty || plan.polish_rounds > 0 {
        let sets = std::cell::Cell::new(evaluations);
        let mut residuals = |x: &[f64]| -> Result<Vec<f64>, CalibrationError> {
            sets.set(sets.get() + 1);
            let params = params_at(base, &plan.knobs, x)?;
            let mut r: Vec<f64> = search
                .fits(params, Draw::Searched)?
                .iter()
                .flat_map(|fit| fit.residuals(track_rows))
                .collect();
            if let Some(prior) = &plan.prior {
                r.extend(prior.residuals(&plan.knobs, &values_at(x), fitted));
            }
            Ok(r)
        };
        let at = residuals(&best_x)?;
        // The loss plus the prior's penalty.
        let loss_of = |r: &[f64]| sum_of_squares(r) / fitted as f64;
        let chosen_objective = chosen_loss + chosen_penalty;
        let best_loss = chosen_objective.min(loss_of(&at));
        let mut between = |round: usize| -> Result<(), CalibrationError> {
            on_progress(&CalibrationProgress {
                restart: restarts - 1,
                restarts,
                polish_round: Some(round),
                rechecking: false,
                evaluations: sets.get(),
                budget,
                best_loss: best_overall.min(best_loss),
            });
            if stop.requested() {
                return Err(RunError::Interrupted {
                    evaluations: sets.get() as u64,
                }
                .into());
            }
            Ok(())
        };
        let polished = polish(
            &mut residuals,
            best_x.clone(),
            at,
            plan.polish_rounds,
            &mut between,
        )?;
        evaluations = sets.get();
        let polished_loss = loss_of(&polished.residuals);
        let (errors, combinations) = if plan.uncertainty {
            // The trials' own: the prior narrows no tolerance.
            let (jacobian, residuals) = (
                &polished.jacobian[..data_rows],
                &polished.residuals[..data_rows],
            );
            let rss = sum_of_squares(residuals);
            let at = values_at(&polished.x);
            let curvature = Covariance::of_curvature(jacobian, rss);
            let trials = Covariance::of_trials(jacobian, residuals, per_trial);
            // From scaled units to the parameter's own.
            let own = |c: &Option<Covariance>| -> Vec<Option<f64>> {
                c.as_ref()
                    .map_or(vec![None; p], |c| c.errors(p))
                    .iter()
                    .zip(&plan.knobs)
                    .map(|(e, knob)| e.map(|e| e * (knob.high - knob.low) / 2.0))
                    .collect()
            };
            (
                own(&curvature).into_iter().zip(own(&trials)).collect(),
                curvature.as_ref().map_or(Vec::new(), |c| {
                    combinations(c, trials.as_ref(), &plan.knobs, &at)
                }),
            )
        } else {
            (vec![(None, None); p], Vec::new())
        };
        // The record's own parameters, kept as they are, may fit a little
        // differently from their point in the boxes: a polish of that
        // point is kept only if it fits better than they do (the
        // tolerances then from the polish's end, close by).
        if polished.moved > 0 && polished_loss < chosen_objective {
            polish_steps = polished.moved;
            (
                params_at(base, &plan.knobs, &polished.x)?,
                polished.x,
                errors,
                combinations,
            )
        } else {
            (params, best_x, errors, combinations)
        }
    } else {
        (params, best_x, vec![(None, None); p], Vec::new())
    };
    let after_fits = all.fits(params.clone(), Draw::Searched)?;
    let after = disagreement(&targets, &after_fits);
    let trials = targets
        .iter()
        .zip(before_fits.into_iter().zip(after_fits))
        .map(|(t, (before, after))| TrialOutcome {
            evaluation_id: t.evaluation_id,
            distance_m: t.distance_m,
            held_out: t.held_out,
            censored: t.censored,
            caged: t.in_cage.is_some(),
            before,
            after,
        })
        .collect();
    let estimates = plan
        .knobs
        .iter()
        .enumerate()
        .map(|(i, knob)| Estimate {
            knob: knob.clone(),
            nominal: base.value_of(&knob.key).unwrap_or(f64::NAN),
            value: params
                .value_of(&knob.key)
                .unwrap_or_else(|| knob.value(best_x[i])),
            restarts: bests.iter().map(|(_, x)| knob.value(x[i])).collect(),
            standard_error: errors[i].0,
            trial_error: errors[i].1,
            bootstrap: Vec::new(),
        })
        .collect::<Vec<Estimate>>();
    // A combination's spread over the restarts, as an estimate's.
    let restart_values: Vec<Vec<f64>> = (0..bests.len())
        .map(|k| estimates.iter().map(|e| e.restarts[k]).collect())
        .collect();
    let mut combinations = combinations;
    for combination in &mut combinations {
        combination.restarts = combination.restarts_spread(&restart_values);
    }
    best_known_first(&mut combinations);
    let estimate_penalty = penalty(&estimates.iter().map(|e| e.value).collect::<Vec<f64>>());
    Ok(Calibration {
        params,
        estimates,
        combinations,
        before,
        after,
        restart_losses: bests.iter().map(|(loss, _)| *loss).collect(),
        search_loss: chosen_loss,
        penalty: estimate_penalty,
        choice,
        polish_steps,
        bootstrap_refit: None,
        bootstrap_evaluations: 0,
        bootstrap_seconds: 0.0,
        fitted_trials: fitted,
        held_out_trials: targets.len() - fitted,
        censored_trials: targets.iter().filter(|t| t.censored).count(),
        caged_trials: targets.iter().filter(|t| t.in_cage.is_some()).count(),
        trials,
        evaluations,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The (sample) standard deviation of `values`; `None` of fewer than two.
fn standard_deviation(values: &[f64]) -> Option<f64> {
    let n = values.len();
    if n < 2 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    Some((values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt())
}

/// The initial step of a refit from a start known to be near (a third of
/// [`SEARCH_STEP`]).
pub const REFIT_STEP: f64 = SEARCH_STEP / 3.0;

/// How a calibration's tolerances are checked by resampling.
#[derive(Debug, Clone, PartialEq)]
pub struct BootstrapPlan {
    /// Resamples of the fitted trials (drawn with replacement, as many as
    /// they are), each refitted.
    pub resamples: usize,
    /// How each resample is refitted.
    pub refit: Refit,
}

/// How a bootstrap resample is refitted.
#[derive(Debug, Clone, PartialEq)]
pub enum Refit {
    /// From the estimate: this many parameter sets of CMA-ES with
    /// [`REFIT_STEP`]. Cheap, but a refit that starts at the estimate
    /// moves little from it, so its spread is too narrow (docs/design.md,
    /// "The reality gap", finding 8).
    Local { evaluations: usize },
    /// The calibration's own search again from its own start, `start`
    /// (its restarts, parameter sets, step and rechecks; no polish): each
    /// refit as long as the calibration, and their spread that of the
    /// minimum itself as the trials vary.
    Search { start: Box<RobotParams> },
}

impl Refit {
    /// [`Refit::Local`]'s name in a report.
    pub const LOCAL: &'static str = "local";
    /// [`Refit::Search`]'s.
    pub const SEARCH: &'static str = "search";

    /// Its name in a report: [`Refit::LOCAL`] or [`Refit::SEARCH`].
    pub fn name(&self) -> &'static str {
        match self {
            Refit::Local { .. } => Refit::LOCAL,
            Refit::Search { .. } => Refit::SEARCH,
        }
    }
}

/// Refits `calibration`'s estimate to resamples of the trials it was
/// fitted to (`plan`'s held-out trials stay out), and widens its
/// tolerances to what they spread: each estimate's to two standard
/// deviations of its refits, each combination's to two of its product's
/// logarithm, where that is more. The Gauss–Newton errors are a local
/// curvature's: on chaotic gaits and a search that stops short of the
/// minimum they are too narrow (docs/design.md, "The reality gap", finding
/// 8), while a resample moves the minimum as other trials would.
/// `on_progress` hears (resample from 0, resamples, the refit's progress)
/// as each refit goes; a stop request ends it within one, the error
/// counting the parameter sets of every refit so far.
pub fn bootstrap(
    calibration: &mut Calibration,
    source: &RecordedTrials,
    plan: &CalibrationPlan,
    bootstrap: &BootstrapPlan,
    stop: &Stop,
    on_progress: &mut dyn FnMut(usize, usize, &CalibrationProgress),
) -> Result<(), CalibrationError> {
    let fitted: Vec<RecordedTrial> = source
        .trials
        .iter()
        .enumerate()
        .filter(|&(i, _)| !held_out(i, plan.holdout_every))
        .map(|(_, t)| t.clone())
        .collect();
    let started = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed ^ 0xb007_5742_u64);
    let mut refits: Vec<Vec<f64>> = Vec::with_capacity(bootstrap.resamples);
    let mut sets_before = 0u64;
    for k in 0..bootstrap.resamples {
        let mut sample = source.clone();
        sample.trials = resample(&fitted, &mut rng);
        let seed = rng.next_u64();
        let (start, refit_plan) = match &bootstrap.refit {
            Refit::Local { evaluations } => (
                &calibration.params,
                CalibrationPlan {
                    restarts: 1,
                    evaluations: *evaluations,
                    holdout_every: 0,
                    seed,
                    uncertainty: false,
                    step_size: REFIT_STEP,
                    polish_rounds: 0,
                    // A refit of a few sets each: a recheck would cost
                    // half as much again.
                    rechecks: 0,
                    ..plan.clone()
                },
            ),
            Refit::Search { start } => (
                &**start,
                CalibrationPlan {
                    holdout_every: 0,
                    seed,
                    uncertainty: false,
                    polish_rounds: 0,
                    ..plan.clone()
                },
            ),
        };
        let refit = calibrate(&sample, start, &refit_plan, stop, &mut |p| {
            on_progress(k, bootstrap.resamples, p)
        })
        .map_err(|err| match err {
            CalibrationError::Run(RunError::Interrupted { evaluations }) => {
                CalibrationError::Run(RunError::Interrupted {
                    evaluations: sets_before + evaluations,
                })
            }
            other => other,
        })?;
        sets_before += refit.evaluations as u64;
        refits.push(values_of(&plan.knobs, &refit.params));
    }
    calibration.bootstrap_refit = Some(bootstrap.refit.name());
    calibration.bootstrap_evaluations = sets_before as usize;
    calibration.bootstrap_seconds = started.elapsed().as_secs_f64();
    for (i, estimate) in calibration.estimates.iter_mut().enumerate() {
        estimate.bootstrap = refits.iter().map(|r| r[i]).collect();
    }
    for combination in &mut calibration.combinations {
        let logs: Vec<f64> = refits.iter().map(|r| combination.value(r).ln()).collect();
        combination.bootstrap = standard_deviation(&logs).map(|sd| 2.0 * sd);
    }
    best_known_first(&mut calibration.combinations);
    Ok(())
}

/// The calibrated parameter set as the file `evolve --config` reads, with
/// what it came from in its opening comments.
pub fn calibrated_toml(
    calibration: &Calibration,
    source: &str,
    measured: &[Measured],
    prior: Option<&Prior>,
) -> String {
    let mut text = format!(
        "# evolve calibrate {source}: {} trials fitted, {} held out; loss {:.4} -> {:.4}\n",
        calibration.fitted_trials,
        calibration.held_out_trials,
        calibration.before.loss,
        calibration.after.loss
    );
    for m in measured {
        text += &format!(
            "# {} = {:.6} measured, not fitted (it was {:.6})\n",
            m.key, m.value, m.replaced
        );
    }
    if let Some(prior) = prior {
        text += &format!(
            "# pulled towards the start's values: weight {}, penalty {:.4}\n",
            prior.weight, calibration.penalty
        );
    }
    for e in &calibration.estimates {
        text += &format!(
            "# {} = {:.6} ± {:.6} (nominal {:.6}; restarts' spread {:.1} % of its box{})\n",
            e.knob.key,
            e.value,
            e.tolerance(),
            e.nominal,
            100.0 * e.spread(),
            if e.pinned() { ", pinned down" } else { "" }
        );
    }
    text + "\n" + &calibration.params.to_toml_string()
}

/// The record's robot kind, in words, for reports.
pub fn robot_words(run: &proto::Run) -> &'static str {
    match run.robot_kind() {
        proto::RobotKind::Hardware => "robot",
        proto::RobotKind::Emulator => "emulated robot",
        proto::RobotKind::Sim | proto::RobotKind::Unspecified => "simulation",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A record of three trials in a 4 m by 4 m cage: one that kept 1.5 m
    /// from the walls, one tracked that came within 0.8 m of one at 0.8 s
    /// and within 0.5 m at its end, one untracked that ended 0.5 m from
    /// one.
    fn caged_trials() -> RecordedTrials {
        use proto::CameraPhase::{After, Before, During};
        let robot = SimRobot::new(RobotParams::default()).expect("the nominal robot");
        let seen = |phase: proto::CameraPhase, ms: u64, x_m: f64| proto::MarkerDetection {
            attempt: 1,
            phase: phase as i32,
            found: true,
            trial_time_ns: ms * 1_000_000,
            x_m,
            ..Default::default()
        };
        let trial = |id: u64, markers: Vec<proto::MarkerDetection>| RecordedTrial {
            genome: proto::Genome::default(),
            schedule: nonaped_schemas::contract::ValveSchedule::constant(0)
                .expect("all valves closed"),
            evaluation: proto::Evaluation {
                id,
                marker_displacement_m: Some(proto::Vector3 {
                    x: 0.3,
                    y: 0.4,
                    z: 0.0,
                }),
                ..Default::default()
            },
            contacts: (0..INIT_STEPS as usize + 100)
                .map(|i| (i % 7 != 3).then_some(i as u16 & 0x1ff))
                .collect(),
            markers,
        };
        RecordedTrials {
            run: proto::Run {
                cage: Some(proto::Cage {
                    length_m: 4.0,
                    width_m: 4.0,
                    edge_margin_m: 0.6,
                }),
                ..Default::default()
            },
            robot: Some(robot.description()),
            params: RobotParams::default(),
            observation: None,
            trials: vec![
                trial(
                    1,
                    vec![
                        seen(Before, 0, 0.0),
                        seen(During, 0, 0.0),
                        seen(During, 400, 0.5),
                        seen(After, 0, 0.5),
                    ],
                ),
                trial(
                    2,
                    vec![
                        seen(Before, 0, 0.0),
                        seen(During, 0, 0.0),
                        seen(During, 400, 0.5),
                        seen(During, 800, 1.2),
                        seen(During, 1200, 1.5),
                        seen(After, 0, 1.5),
                    ],
                ),
                trial(3, vec![seen(Before, 0, 0.0), seen(After, 0, 1.5)]),
            ],
            failed: 0,
            completion: nonaped_schemas::Completion::Finished,
            model_steps: Vec::new(),
        }
    }

    #[test]
    fn a_trial_near_a_wall_is_censored_from_the_first_tracked_point_within_the_reach() {
        let source = caged_trials();
        let near = source.near_walls().expect("a cage and a robot");
        assert_eq!(near.trials, [(2, 0.5), (3, 0.5)]);
        let reach = near.reach_m;
        // The nominal robot's reach, 0.98 m: the 0.8 m point within it,
        // the 1.5 m ones outside.
        assert!((0.9..1.1).contains(&reach), "reach {reach}");
        let censored = targets(&source, 0, WallTrials::Censor, None).unwrap();
        let fitted = targets(&source, 0, WallTrials::Fit, None).unwrap();
        assert_eq!(
            censored.iter().map(|t| t.censored).collect::<Vec<_>>(),
            [false, true, true]
        );
        assert!(fitted.iter().all(|t| !t.censored));
        // The far trial, and every trial fitted as the others, whole: 100
        // gait steps' contacts and its track.
        for t in [&censored[0], &fitted[1], &fitted[2]] {
            assert_eq!(t.contacts.len(), 100);
        }
        assert_eq!(fitted[1].track.len(), 4);
        // Met at 800 ms: the samples read before it are those of steps 0
        // to 30 (step i read at (i + 1) × 25 ms), 31 of them, of which the
        // first 10 are the init steps: 21 gait steps kept, the first 21.
        assert_eq!(censored[1].contacts, fitted[1].contacts[..21]);
        assert_eq!(
            censored[1].track.iter().map(|p| p.0).collect::<Vec<_>>(),
            [0, 400_000_000]
        );
        // Untracked: where it came near is not known, so nothing but its
        // distance is kept.
        assert!(censored[2].contacts.is_empty() && censored[2].track.is_empty());
        assert_eq!(censored[2].distance_m, 0.5);
    }

    #[test]
    fn a_trial_near_a_wall_is_simulated_in_its_cage_from_its_before_image_towards_where_it_went() {
        let mut source = caged_trials();
        source.observation = Some(Observation::DEFAULT);
        // Started 0.2 m off the middle; the untracked trial's way the after
        // image's.
        for trial in &mut source.trials {
            for m in &mut trial.markers {
                m.y_m = 0.2;
            }
            trial.evaluation.settled_marker_displacement_m = trial.evaluation.marker_displacement_m;
        }
        let targets = targets(&source, 0, WallTrials::Simulate, None).unwrap();
        assert_eq!(targets[0].in_cage, None, "far from the walls");
        let cage_m = [4.0, 4.0];
        let start_m = glam::DVec2::new(0.0, 0.2);
        // Tracked: the first point 5 cm or more from the first that is
        // within the reach (0.98 m) of a wall, at 1.2 m of 2 from the
        // middle, 800 ms in.
        assert_eq!(
            targets[1].in_cage,
            Some(InCage {
                cage_m,
                start_m,
                went: Some((Some(800_000_000), glam::DVec2::new(1.2, 0.0))),
            })
        );
        assert_eq!(
            targets[2].in_cage,
            Some(InCage {
                cage_m,
                start_m,
                went: Some((None, glam::DVec2::new(0.3, 0.4))),
            })
        );
        // Fitted whole, not censored.
        assert!(targets.iter().all(|t| !t.censored));
        assert_eq!(targets[1].contacts.len(), 100);
        assert_eq!(targets[1].track.len(), 4);
        // Without a before image it is not known where it started:
        // censored.
        source.trials[2].markers.remove(0);
        let targets = self::targets(&source, 0, WallTrials::Simulate, None).unwrap();
        assert!(targets[2].censored && targets[2].in_cage.is_none());
    }

    #[test]
    fn a_caged_start_is_turned_by_where_its_free_trial_was_at_the_tracked_point() {
        // A gait the nominal robot walks (capture's sim tests).
        let schedule = nonaped_schemas::contract::Genome::from_json_str(
            r#"{"init": [1, 1, 1, 0, 1, 0, 0, 1, 0, 1, 0, 1, 0, 1, 1, 0, 1, 0, 1, 1, 1, 1, 1, 0],
                "switch_a": [14, 8, 2, 3, 8, 11, 12, 10, 13, 8, 1, 9, 1, 8, 8, 11, 1, 7, 8, 4, 11, 1, 11, 4],
                "switch_b": [1, 7, 13, 12, 7, 4, 3, 5, 2, 7, 14, 6, 14, 7, 7, 4, 14, 8, 7, 11, 4, 14, 4, 11]}"#,
        )
        .expect("genome")
        .expand();
        let mut source = caged_trials();
        let observation = Observation::DEFAULT;
        source.observation = Some(observation);
        for trial in &mut source.trials {
            trial.schedule = schedule.clone();
            trial.evaluation.settled_marker_displacement_m = trial.evaluation.marker_displacement_m;
        }
        let targets = targets(&source, 0, WallTrials::Simulate, None).unwrap();
        let target = &targets[1];
        let mut in_cage = target.in_cage.expect("caged");
        let Some((Some(800_000_000), went)) = in_cage.went else {
            panic!("told from the track's point 800 ms in: {:?}", in_cage.went);
        };
        // Seen 12.5 ms later, half-way through step 32.
        in_cage.went = Some((Some(812_500_000), went));
        let robot = SimRobot::new(RobotParams::default()).expect("the nominal robot");
        let rest = robot.rest_marker_m();
        let yaw = 0.7;
        // By hand, from the whole free trial: half-way between the samples
        // of steps 31 and 32 (step i ends (i + 1) · 25 ms after step 0's
        // deadline).
        let free = robot
            .simulate_observed(&schedule, &observation, Start::turned(yaw))
            .expect("a free trial");
        let at = |i: usize| free.samples[i].marker_m.truncate();
        let way = (at(31) + at(32)) / 2.0 - glam::DVec2::from_angle(yaw).rotate(rest);
        let turn = way.angle_to(went);
        assert!(turn.abs() > 0.01, "a turn to tell: {turn}");
        let caged = robot
            .simulate_observed_in_cage(
                &schedule,
                &observation,
                Start::marker_at(yaw + turn, rest, in_cage.start_m),
                in_cage.cage_m,
            )
            .expect("a caged trial");
        assert_eq!(
            simulated_in_cage(&robot, target, &observation, &in_cage, yaw, rest),
            scored(&caged, target, true)
        );
    }

    #[test]
    fn a_start_whose_caged_simulation_breaks_is_scored_free_as_the_trial_censored() {
        use nonaped_schemas::contract::{ValvePair, ValveSchedule};
        let mut source = caged_trials();
        source.observation = Some(Observation::DEFAULT);
        let pushing = ValveSchedule::constant(ValvePair::Push.everywhere()).expect("valid");
        for trial in &mut source.trials {
            trial.schedule = pushing.clone();
            trial.evaluation.settled_marker_displacement_m = trial.evaluation.marker_displacement_m;
        }
        let targets = targets(&source, 0, WallTrials::Simulate, None).unwrap();
        let target = &targets[1];
        let fallback = target.fallback.as_deref().expect("a censored fallback");
        assert!(fallback.censored && fallback.in_cage.is_none());
        assert_eq!(fallback.contacts.len(), 21, "cut where it came near");
        let robot = SimRobot::new(RobotParams::default()).expect("the nominal robot");
        let observation = Observation::DEFAULT;
        let rest = robot.rest_marker_m();
        // Placed facing away from a wall 0.2 m behind its marker, the
        // robot half through it: the solver throws it out, through its
        // end stops.
        let yaw = std::f64::consts::PI;
        let mut in_wall = target.in_cage.expect("caged");
        in_wall.start_m = glam::DVec2::new(1.8, 0.0);
        in_wall.went = None;
        let start = Start::marker_at(yaw, rest, in_wall.start_m);
        assert!(
            robot
                .simulate_observed_in_cage(&pushing, &observation, start, in_wall.cage_m)
                .is_err(),
            "the caged simulation breaks"
        );
        let run = simulated_in_cage(&robot, target, &observation, &in_wall, yaw, rest)
            .expect("scored free");
        let free = robot
            .simulate_observed(&pushing, &observation, Start::turned(yaw))
            .expect("a free trial");
        let scored = scored(&free, fallback, true).expect("scored");
        assert_eq!(
            run,
            Run {
                distance_m: scored.distance_m.min(fallback.distance_m),
                ..scored
            }
        );
    }

    #[test]
    fn a_track_window_keeps_the_points_up_to_it_and_the_heading_is_told_from_the_whole() {
        let mut source = caged_trials();
        source.observation = Some(Observation::DEFAULT);
        for trial in &mut source.trials {
            trial.evaluation.settled_marker_displacement_m = trial.evaluation.marker_displacement_m;
        }
        let window = Some(400_000_000);
        let fitted = targets(&source, 0, WallTrials::Fit, window).unwrap();
        let times = |t: &Target| {
            t.track
                .iter()
                .map(|&(t, _)| t / 1_000_000)
                .collect::<Vec<_>>()
        };
        // Trial 2's points at 0, 400, 800 and 1200 ms: up to 400 ms, the
        // one at it kept.
        assert_eq!(times(&fitted[1]), [0, 400]);
        assert_eq!(times(&fitted[0]), [0, 400]);
        assert!(fitted[2].track.is_empty());
        // In the cage: told from the point at 800 ms, past the window; its
        // censored fallback cut at the reach (before 800 ms) and the window.
        let caged = targets(&source, 0, WallTrials::Simulate, window).unwrap();
        let in_cage = caged[1].in_cage.expect("caged");
        assert_eq!(in_cage.went.and_then(|(t, _)| t), Some(800_000_000));
        assert_eq!(times(&caged[1]), [0, 400]);
        let fallback = caged[1].fallback.as_deref().expect("a fallback");
        assert_eq!(times(fallback), [0, 400]);
        assert_eq!(track_rows(&fitted, true), 2);
        assert_eq!(track_rows(&fitted, false), 1);
        assert_eq!(track_rows(&fitted[2..], true), 1, "untracked: one 0");
    }

    #[test]
    fn a_track_fitted_point_by_point_is_the_starts_mean_and_adds_up_to_the_same_loss() {
        let source = caged_trials();
        let targets = targets(&source, 0, WallTrials::Fit, None).unwrap();
        let target = &targets[0];
        let run = |distance_m: f64, track_errors_m: Vec<f64>| {
            Some(Run {
                distance_m,
                agreement: 0.9,
                track_errors_m,
            })
        };
        // Two starts; the second, scored free as the trial censored, has
        // the first point alone.
        let runs = [
            run(0.4, vec![0.01, 0.02, 0.03]),
            run(0.6, vec![0.03, 0.0, -0.01]),
            run(0.5, vec![0.02]),
        ];
        let pointwise = TrialFit::of_runs(target, &runs, true);
        // Each point's mean over the starts that reach it.
        let means = [0.02, 0.01, 0.01];
        assert_eq!(pointwise.track_points_m.len(), 3);
        for (got, want) in pointwise.track_points_m.iter().zip(means) {
            assert!((got - want).abs() < 1e-15, "{:?}", pointwise.track_points_m);
        }
        let rms = (6e-4f64 / 3.0).sqrt();
        assert!((pointwise.track_error_m.unwrap() - rms).abs() < 1e-15);
        // The distance: the mean, 0.5 m, less the recorded 0.5 m.
        assert!(pointwise.error_m.abs() < 1e-15);
        let residuals = pointwise.residuals(5);
        assert_eq!(residuals.len(), 7);
        let point = |e: f64| e / (0.05 * 3f64.sqrt());
        for (got, want) in
            residuals[2..]
                .iter()
                .zip([point(0.02), point(0.01), point(0.01), 0.0, 0.0])
        {
            assert!((got - want).abs() < 1e-15, "{residuals:?}");
        }
        assert!((residuals[1] - (10.0f64 * 0.1).sqrt()).abs() < 1e-12);
        let squares: f64 = residuals.iter().map(|r| r * r).sum();
        assert!((squares - pointwise.loss()).abs() < 1e-12);
        // As one residual: the mean of each start's root mean square.
        let whole = TrialFit::of_runs(target, &runs, false);
        let rms_of = |e: &[f64]| (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
        let mean = (rms_of(&[0.01, 0.02, 0.03]) + rms_of(&[0.03, 0.0, -0.01]) + 0.02) / 3.0;
        assert!((whole.track_error_m.unwrap() - mean).abs() < 1e-15);
        assert!(whole.track_points_m.is_empty());
        let residuals = whole.residuals(1);
        assert_eq!(residuals.len(), 3);
        assert!((residuals[2] - mean / 0.05).abs() < 1e-12);
    }

    #[test]
    fn a_censored_trial_s_distance_is_a_lower_bound() {
        let source = caged_trials();
        let targets = targets(&source, 0, WallTrials::Censor, None).unwrap();
        let (free, walled) = (&targets[0], &targets[1]);
        // Recorded 0.5 m: a simulation 0.2 m further is off by that on a
        // free trial, not at all on a censored one; 0.2 m short, off by
        // -0.2 m on both.
        let run = |distance_m| {
            Some(Run {
                distance_m,
                agreement: 1.0,
                track_errors_m: Vec::new(),
            })
        };
        let further = [run(0.6), run(0.8)];
        let short = [run(0.2), run(0.4)];
        let error = |t: &Target, runs: &[Option<Run>]| TrialFit::of_runs(t, runs, false).error_m;
        assert!((error(free, &further) - 0.2).abs() < 1e-12);
        assert_eq!(error(walled, &further), 0.0);
        assert!((error(free, &short) + 0.2).abs() < 1e-12);
        assert!((error(walled, &short) + 0.2).abs() < 1e-12);
        assert_eq!(TrialFit::of_runs(walled, &further, false).loss(), 0.0);
    }

    #[test]
    fn a_prior_s_penalty_counts_each_shift_in_half_boxes() {
        let knobs = [
            Knob {
                key: "actuator.push_force_n".to_owned(),
                low: 10.0,
                high: 30.0,
            },
            Knob {
                key: "actuator.valve_delay_s".to_owned(),
                low: 0.0,
                high: 0.05,
            },
        ];
        let prior = Prior {
            weight: 2.0,
            centre: vec![20.0, 0.01],
        };
        // 5 N of a 10 N half box, 25 ms of a 25 ms one: 2 · (0.5² + 1²).
        let values = [25.0, 0.035];
        assert!((prior.penalty(&knobs, &values) - 2.5).abs() < 1e-12);
        assert_eq!(prior.penalty(&knobs, &[20.0, 0.01]), 0.0);
        // As residuals beside 8 trials': √(2 · 8) · (0.5, 1), whose squares
        // over the 8 trials are the penalty again.
        let r = prior.residuals(&knobs, &values, 8);
        assert!(
            (r[0] - 2.0).abs() < 1e-12 && (r[1] - 4.0).abs() < 1e-12,
            "{r:?}"
        );
        assert!((sum_of_squares(&r) / 8.0 - 2.5).abs() < 1e-12);
    }

    #[test]
    fn a_resample_s_repeated_trials_map_to_their_first_place() {
        // Evaluations 7, 3, 7, 9, 3: three distinct, at places 0, 1 and 3.
        let (first, of_position) = distinct(&[7, 3, 7, 9, 3]);
        assert_eq!(first, vec![0, 1, 3]);
        assert_eq!(of_position, vec![0, 1, 0, 2, 1]);
        assert_eq!(distinct(&[]), (vec![], vec![]));
    }

    #[test]
    fn an_undamped_step_of_a_linear_fit_lands_on_its_least_squares_solution() {
        // r(x) = A x − b, A = [[1, 0], [0, 2], [1, 1]], b = (1, 2, 3):
        // AᵀA = [[2, 1], [1, 5]], Aᵀb = (4, 7), so x* = (AᵀA)⁻¹ Aᵀb
        // = [[5, −1], [−1, 2]] (4, 7) / 9 = (13/9, 10/9). From x = 0 (r =
        // −b) the step without damping is x* itself.
        let a = vec![vec![1.0, 0.0], vec![0.0, 2.0], vec![1.0, 1.0]];
        let step = damped_step(&a, &[-1.0, -2.0, -3.0], 0.0).expect("a step");
        assert!((step[0] - 13.0 / 9.0).abs() < 1e-12, "{step:?}");
        assert!((step[1] - 10.0 / 9.0).abs() < 1e-12, "{step:?}");
        // Damping shortens it; a parameter no residual moves stays.
        let damped = damped_step(&a, &[-1.0, -2.0, -3.0], 1.0).expect("a step");
        assert!(damped[0].hypot(damped[1]) < step[0].hypot(step[1]));
        let with_a_dead_column = vec![
            vec![1.0, 0.0, 0.0],
            vec![0.0, 0.0, 2.0],
            vec![1.0, 0.0, 1.0],
        ];
        let step = damped_step(&with_a_dead_column, &[-1.0, -2.0, -3.0], 0.0).expect("a step");
        assert_eq!(step[1], 0.0);
        assert!((step[2] - 10.0 / 9.0).abs() < 1e-12, "{step:?}");
    }

    #[test]
    fn polishing_a_curved_valley_reaches_its_bottom_and_stops_there() {
        // Rosenbrock's valley as residuals, its bottom moved into the box:
        // r = (10 (y − x²), 0.5 − x), zero only at (0.5, 0.25). Central
        // differences of a quadratic are exact, so the Jacobian is too.
        let mut residuals = |x: &[f64]| -> Result<Vec<f64>, CalibrationError> {
            Ok(vec![10.0 * (x[1] - x[0] * x[0]), 0.5 - x[0]])
        };
        let start = vec![-0.5, 0.6];
        let at = residuals(&start).expect("residuals");
        let mut rounds_begun = Vec::new();
        let polished = polish(&mut residuals, start, at, 50, &mut |round| {
            rounds_begun.push(round);
            Ok(())
        })
        .expect("polished");
        assert!((polished.x[0] - 0.5).abs() < 1e-6, "{:?}", polished.x);
        assert!((polished.x[1] - 0.25).abs() < 1e-6, "{:?}", polished.x);
        assert!(polished.residuals.iter().all(|r| r.abs() < 1e-5));
        // It stopped once nothing was better, well before 50 rounds, and
        // its Jacobian is the one at its end: ∂r/∂x = (−20x, −1) at x = 0.5.
        assert!(polished.moved < 50, "{}", polished.moved);
        assert!((polished.jacobian[0][0] + 10.0).abs() < 1e-4);
        assert!((polished.jacobian[0][1] - 10.0).abs() < 1e-12);
        assert!((polished.jacobian[1][0] + 1.0).abs() < 1e-12);
        assert_eq!(rounds_begun[0], 0);
        // A stop request between rounds ends it with that error.
        let mut residuals = |x: &[f64]| -> Result<Vec<f64>, CalibrationError> {
            Ok(vec![10.0 * (x[1] - x[0] * x[0]), 0.5 - x[0]])
        };
        let at = residuals(&[-0.5, 0.6]).expect("residuals");
        let stopped = polish(&mut residuals, vec![-0.5, 0.6], at, 5, &mut |round| {
            if round == 1 {
                Err(CalibrationError::TooFew(0))
            } else {
                Ok(())
            }
        });
        assert!(matches!(stopped, Err(CalibrationError::TooFew(0))));
    }

    #[test]
    fn a_chaotic_jitter_in_the_residuals_is_not_taken_for_curvature() {
        // 36 residuals (twelve trials' three) of slope 1 in one parameter,
        // each with a jitter of ±0.49 drawn anew for any change of it:
        // about as large against the slope as the gaits' chaos against
        // the weaker parameters' effect. The exact slopes give JᵀJ = 36.
        // A central difference over ±h adds a noise of variance 0.49² /
        // (6h²) to each slope, so JᵀJ is about 36 (1 + 0.04 / h²): five
        // times too large at the earlier step of 0.1 (standard errors less
        // than half what they are), 1.4 times at 0.3.
        const AMPLITUDE: f64 = 0.49;
        // The jitters are drawn from the bits of x: any change of x, other
        // draws, as a chaotic gait's distance for any change of a parameter.
        let mut residuals = |x: &[f64]| -> Result<Vec<f64>, CalibrationError> {
            let mut draws = ChaCha8Rng::seed_from_u64(x[0].to_bits());
            Ok((0..36)
                .map(|_| x[0] - 0.2 + AMPLITUDE * draws.random_range(-1.0..1.0))
                .collect())
        };
        let x = [0.2];
        let at = residuals(&x).expect("residuals");
        let rss = sum_of_squares(&at);
        let exact = gauss_newton_errors(&vec![vec![1.0]; 36], rss)[0].expect("an error");
        let by = |step: f64, residuals: &mut Residuals<'_>| {
            let jacobian = jacobian_by(residuals, &x, &at, step).expect("a jacobian");
            gauss_newton_errors(&jacobian, rss)[0].expect("an error") / exact
        };
        let now = by(DIFFERENCE_STEP, &mut residuals);
        let before = by(0.1, &mut residuals);
        assert!(now > 0.75 && now < 1.05, "{now}");
        assert!(before < 0.6, "{before}");
    }

    #[test]
    fn a_parameter_no_residual_moves_has_no_error_and_the_others_keep_theirs() {
        // Four residuals, three parameters; the second moves none. JᵀJ of
        // the other two: [[2, 1], [1, 2]], inverse [[2, −1], [−1, 2]] / 3;
        // s² = RSS / (4 − 2) = 6 / 2 = 3; each error √(3 · 2/3) = √2.
        let jacobian = vec![
            vec![1.0, 0.0, 0.0],
            vec![0.0, 0.0, 1.0],
            vec![1.0, 0.0, 1.0],
            vec![0.0, 0.0, 0.0],
        ];
        let errors = gauss_newton_errors(&jacobian, 6.0);
        assert_eq!(errors[1], None);
        for e in [errors[0], errors[2]] {
            let e = e.expect("an error");
            assert!((e - 2f64.sqrt()).abs() < 1e-12, "{e}");
        }
        // Two equal columns cannot be told apart: none.
        let twins = vec![vec![1.0, 1.0], vec![2.0, 2.0], vec![0.5, 0.5]];
        assert_eq!(gauss_newton_errors(&twins, 1.0), vec![None, None]);
        // Nothing moves at all: none.
        assert_eq!(
            gauss_newton_errors(&[vec![0.0], vec![0.0]], 1.0),
            vec![None]
        );
    }

    #[test]
    fn residuals_that_err_together_within_a_trial_widen_the_trial_clustered_errors() {
        // One parameter, four trials of three residuals, each moving with
        // it by 1 (J a column of twelve 1s); the residuals (1, 1, 1), (−1,
        // −1, −1), (1, 1, 1), (−1, −1, −1). JᵀJ = 12, RSS = 12, s² = 12 /
        // (12 − 1): the curvature's variance s²/12 = 1/11. By trial: each
        // trial's leverage Hₜₜ is 1/12 in every entry, of eigenvalue 1/4
        // along (1, 1, 1)/√3 and 0 across it, so (I − Hₜₜ)^−½ stretches
        // (1, 1, 1) by 2/√3: gₜ = ±3 · 2/√3, gₜ² = 12, Σ gₜ² = 48, and
        // (JᵀJ)⁻¹ 48 (JᵀJ)⁻¹ = 1/3, three times the curvature's (11/33), as
        // three residuals that err together are one error, not three.
        let jacobian = vec![vec![1.0]; 12];
        let residuals: Vec<f64> = [1.0, -1.0, 1.0, -1.0]
            .iter()
            .flat_map(|&r| [r; 3])
            .collect();
        let rss = sum_of_squares(&residuals);
        let curvature = Covariance::of_curvature(&jacobian, rss).expect("not singular");
        let trials = Covariance::of_trials(&jacobian, &residuals, 3).expect("four trials");
        assert!((curvature.errors(1)[0].unwrap() - (1.0f64 / 11.0).sqrt()).abs() < 1e-12);
        assert!((trials.errors(1)[0].unwrap() - (1.0f64 / 3.0).sqrt()).abs() < 1e-12);
        // Residuals that alternate within each trial, (1, −1, 1) and (−1,
        // 1, −1): their part along (1, 1, 1)/√3 is ±1/√3, stretched to
        // ±2/3, and Jₜ sees only that part: gₜ = ±√3 · 2/3, Σ gₜ² = 16/3,
        // 16/3/144 = 1/27, narrower than the curvature's 1/11. (Every
        // trial alike, the adjustment is the usual G/(G − 1), here 4/3.)
        let alternating: Vec<f64> = [1.0, -1.0, 1.0, -1.0]
            .iter()
            .flat_map(|&r| [r, -r, r])
            .collect();
        let trials = Covariance::of_trials(&jacobian, &alternating, 3).expect("four trials");
        assert!((trials.errors(1)[0].unwrap() - (1.0f64 / 27.0).sqrt()).abs() < 1e-12);
        // One trial is no sample of trials.
        assert_eq!(
            Covariance::of_trials(&jacobian[..3], &residuals[..3], 3),
            None
        );
        // The combination of the one parameter θ = 1 in a box (0, 2) (d log
        // θ = du): itself, with both tolerances two of those errors.
        let knobs = [Knob {
            key: "actuator.push_force_n".to_owned(),
            low: 0.0,
            high: 2.0,
        }];
        let trials = Covariance::of_trials(&jacobian, &residuals, 3).expect("four trials");
        let found = combinations(&curvature, Some(&trials), &knobs, &[1.0]);
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].exponents, vec![1.0]);
        assert!((found[0].curvature - 2.0 * (1.0f64 / 11.0).sqrt()).abs() < 1e-12);
        let by_trial = found[0].trials.expect("by trial");
        assert!((by_trial - 2.0 * (1.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(found[0].tolerance(), by_trial);
        // Restarts that ended at θ = e^1, e^−1.5 and e^0.5: half the range
        // of the logarithm, 1.25, more than the 2/√3 = 1.155 by trial.
        let mut combination = found[0].clone();
        let ends = [1.0f64, -1.5, 0.5].map(|l| vec![l.exp()]);
        combination.restarts = combination.restarts_spread(&ends);
        assert!((combination.restarts - 1.25).abs() < 1e-12);
        assert!((combination.tolerance() - 1.25).abs() < 1e-12);
        // A restart at 0 has no logarithm, and one alone no range.
        assert_eq!(combination.restarts_spread(&[vec![0.0], vec![2.0]]), 0.0);
    }

    #[test]
    fn the_trial_clustered_covariance_is_exact_in_expectation_however_unequal_the_trials_leverage()
    {
        // Bell and McCaffrey's theorem: with residuals r = (I − H)ε of
        // independent errors ε of variance 1, E[r rᵀ] = I − H, and the CR2
        // sandwich, a quadratic form in r, has E = (JᵀJ)⁻¹ exactly. The
        // expectation of a quadratic form Σ over the columns cᵢ of I − H
        // of the form at cᵢ, since Σᵢ cᵢcᵢᵀ = (I − H)(I − H)ᵀ = I − H. Five
        // trials of three residuals, two parameters; the fifth trial moves
        // the second far more than the others do, so that it leans on it.
        let jacobian: Vec<Vec<f64>> = (0..15)
            .map(|i| {
                let x = f64::from(i);
                let lean = if i >= 12 { 6.0 } else { 1.0 };
                vec![1.0 + (0.7 * x).sin(), lean * (0.3 + (1.3 * x).cos())]
            })
            .collect();
        let (_, inverse) = normal_inverse(&jacobian).expect("not singular");
        let hat = product(&product(&jacobian, &inverse), &transposed(&jacobian));
        let columns: Vec<Vec<f64>> = (0..15)
            .map(|i| {
                (0..15)
                    .map(|k| f64::from(u8::from(i == k)) - hat[k][i])
                    .collect()
            })
            .collect();
        let mut expected = vec![vec![0.0; 2]; 2];
        // The same without the adjustment (and its usual factor G/(G − 1)
        // · (m − 1)/(m − p)), which the leaning trial makes too narrow.
        let mut plain = vec![vec![0.0; 2]; 2];
        for c in &columns {
            let cr2 = Covariance::of_trials(&jacobian, c, 3).expect("five trials");
            let mut meat = vec![vec![0.0; 2]; 2];
            for (rows, r) in jacobian.chunks(3).zip(c.chunks(3)) {
                let g: Vec<f64> = (0..2)
                    .map(|j| rows.iter().zip(r).map(|(row, r)| row[j] * r).sum())
                    .collect();
                for a in 0..2 {
                    for b in 0..2 {
                        meat[a][b] += g[a] * g[b];
                    }
                }
            }
            let sandwich = product(&product(&inverse, &meat), &inverse);
            for a in 0..2 {
                for b in 0..2 {
                    expected[a][b] += cr2.matrix[a][b];
                    plain[a][b] += sandwich[a][b] * 5.0 / 4.0 * 14.0 / 13.0;
                }
            }
        }
        for a in 0..2 {
            for b in 0..2 {
                assert!(
                    (expected[a][b] - inverse[a][b]).abs() < 1e-9 * inverse[a][a].abs(),
                    "E[V] {expected:?} against (JᵀJ)⁻¹ {inverse:?}"
                );
            }
        }
        assert!(
            plain[1][1] < 0.9 * inverse[1][1],
            "the plain sandwich {plain:?} against (JᵀJ)⁻¹ {inverse:?}"
        );
    }

    #[test]
    fn jacobi_rotations_find_the_eigenvalues_and_eigenvectors() {
        // [[2, 1], [1, 2]]: 1 along (1, −1)/√2, 3 along (1, 1)/√2.
        let (values, vectors) = symmetric_eigen(vec![vec![2.0, 1.0], vec![1.0, 2.0]]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let mut pairs: Vec<(f64, Vec<f64>)> = values.into_iter().zip(vectors).collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert!((pairs[0].0 - 1.0).abs() < 1e-12 && (pairs[1].0 - 3.0).abs() < 1e-12);
        let sign = |v: &[f64]| v[0].signum();
        let first: Vec<f64> = pairs[0].1.iter().map(|x| x * sign(&pairs[0].1)).collect();
        let second: Vec<f64> = pairs[1].1.iter().map(|x| x * sign(&pairs[1].1)).collect();
        assert!((first[0] - h).abs() < 1e-12 && (first[1] + h).abs() < 1e-12);
        assert!((second[0] - h).abs() < 1e-12 && (second[1] - h).abs() < 1e-12);
        // A 5 × 5 without structure: A v = λ v, the vectors orthonormal,
        // and the values summing to the trace.
        let a: Vec<Vec<f64>> = (0..5)
            .map(|i| {
                (0..5)
                    .map(|j| {
                        let (i, j) = (i.min(j) as f64, i.max(j) as f64);
                        (1.0 + i * 0.7 + j * j * 0.3).sin() + if i == j { 2.0 } else { 0.0 }
                    })
                    .collect()
            })
            .collect();
        let (values, vectors) = symmetric_eigen(a.clone());
        for (lambda, v) in values.iter().zip(&vectors) {
            for (row, vi) in a.iter().zip(v) {
                let av: f64 = row.iter().zip(v).map(|(x, y)| x * y).sum();
                assert!(
                    (av - lambda * vi).abs() < 1e-10,
                    "{av} against {}",
                    lambda * vi
                );
            }
        }
        for (i, u) in vectors.iter().enumerate() {
            for (j, w) in vectors.iter().enumerate() {
                let dot: f64 = u.iter().zip(w).map(|(x, y)| x * y).sum();
                assert!((dot - f64::from(u8::from(i == j))).abs() < 1e-10);
            }
        }
        let trace: f64 = (0..5).map(|i| a[i][i]).sum();
        assert!((values.iter().sum::<f64>() - trace).abs() < 1e-10);
    }

    #[test]
    fn an_estimate_at_its_box_s_edge_is_never_pinned_down_however_narrow_its_errors() {
        let at = |value: f64| Estimate {
            knob: Knob {
                key: "actuator.valve_delay_s".to_owned(),
                low: 0.0,
                high: 0.05,
            },
            nominal: 0.0,
            value,
            restarts: vec![value],
            // Two of them 1 % of the box.
            standard_error: Some(0.00025),
            trial_error: Some(0.0002),
            bootstrap: Vec::new(),
        };
        for (value, edge) in [(0.0, true), (0.05, true), (0.02, false), (1e-9, false)] {
            let e = at(value);
            assert!((e.tolerance() - 0.0005).abs() < 1e-15, "{value}");
            assert_eq!(e.at_edge(), edge, "{value}");
            assert_eq!(e.pinned(), !edge, "{value}");
        }
    }

    #[test]
    fn a_ratio_the_residuals_see_is_pinned_down_and_the_scale_they_hardly_see_is_not() {
        // In logarithms ℓ = log θ the residuals move with a·(ℓ₁ − ℓ₂) +
        // ε·b·(ℓ₁ + ℓ₂), a = (10, 10, 0, 0), b = (0, 0, 1, 1), ε = 0.01:
        // the ratio θ₁/θ₂ strongly, the product faintly. JᵀJ in ℓ has 2|a|²
        // = 400 along (1, −1)/√2 and 2ε²|b|² = 4·10⁻⁴ along (1, 1)/√2; with
        // s² = 1 the covariance 1/400 and 2500 there. Normalised to an
        // exponent of 1, the ratio's log has a standard error √(1/400)·√2,
        // the product's √2500·√2: tolerances (two of them) 0.1·√2 and
        // 100·√2. A third parameter at 0 (the valve delay) has no
        // logarithm: left out.
        let knobs = [
            Knob {
                key: "actuator.push_force_n".to_owned(),
                low: 20.0,
                high: 60.0,
            },
            Knob {
                key: "mass.center_section_kg".to_owned(),
                low: 2.0,
                high: 10.0,
            },
            Knob {
                key: "actuator.valve_delay_s".to_owned(),
                low: 0.0,
                high: 0.05,
            },
        ];
        let values = [40.0, 4.0, 0.0];
        // dℓ/du = (high − low) / (2θ): 0.5 and 1, so dr/du = dr/dℓ · that.
        let (a, b, e) = ([10.0, 10.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], 0.01);
        let third = [0.0, 0.0, 1.0, -1.0];
        let jacobian: Vec<Vec<f64>> = (0..4)
            .map(|i| vec![(a[i] + e * b[i]) * 0.5, (-a[i] + e * b[i]) * 1.0, third[i]])
            .collect();
        // s² = rss / (m − p) = 1.
        let curvature = Covariance::of_curvature(&jacobian, 1.0).expect("not singular");
        let found = combinations(&curvature, None, &knobs, &values);
        assert_eq!(found.len(), 2, "{found:#?}");
        let ratio = &found[0];
        assert!((ratio.exponents[0] - 1.0).abs() < 1e-9, "{ratio:?}");
        assert!((ratio.exponents[1] + 1.0).abs() < 1e-9, "{ratio:?}");
        assert_eq!(ratio.exponents[2], 0.0);
        assert!(
            (ratio.tolerance() - 0.1 * 2f64.sqrt()).abs() < 1e-9,
            "{ratio:?}"
        );
        assert!(!ratio.pinned());
        assert!((ratio.value(&values) - 10.0).abs() < 1e-12);
        let product = &found[1];
        assert!((product.exponents[0] - 1.0).abs() < 1e-9, "{product:?}");
        assert!((product.exponents[1] - 1.0).abs() < 1e-9, "{product:?}");
        assert!((product.tolerance() - 100.0 * 2f64.sqrt()).abs() < 1e-6);
        // Ten times the residuals' pull, a tenth of the tolerance: pinned.
        let strong: Vec<Vec<f64>> = jacobian
            .iter()
            .map(|row| row.iter().map(|x| x * 10.0).collect())
            .collect();
        let curvature = Covariance::of_curvature(&strong, 1.0).expect("not singular");
        let found = combinations(&curvature, None, &knobs, &values);
        assert!((found[0].tolerance() - 0.01 * 2f64.sqrt()).abs() < 1e-9);
        assert!(found[0].pinned());
    }
}
