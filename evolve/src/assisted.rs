//! Estimation–exploration (`evolve --robot … --model-assisted`): a run
//! whose every generation is one hardware trial, of a genome chosen by
//! models of the robot fitted to the trials before it.
//!
//! A step, before trial k (k from 0):
//!
//! - the first `initial_trials` are random genomes (there is nothing to
//!   fit a model to yet);
//! - then **estimation**: `ensemble` candidate parameter sets are fitted to
//!   the completed trials on the record ([`crate::calibrate`], one CMA-ES
//!   run each, no trials held out), the first to all of them, the others
//!   to bootstrap resamples, so that where the trials do not pin a
//!   parameter down the candidates disagree. The first model step searches
//!   each candidate's whole box from the record's parameters
//!   (`calibration_evaluations` sets); a later one refines each candidate
//!   of the step before on its new sample (`refit_evaluations` sets from
//!   its parameters, a third of the step), which the trial just added
//!   moves little — unless `refit_evaluations` is 0;
//! - **exploration**: the run's GA evolves genomes for `model_generations`
//!   generations, seeded with the genomes tried so far (fittest first) and
//!   random ones, each genome simulated in every candidate, as the robot
//!   observes a trial, and scored mean + κ · spread of the candidates'
//!   predicted distances (the marker's, at rest before to at rest after:
//!   the camera's measure), κ falling linearly from `kappa` at the first
//!   model step to −`kappa` at the last. The genome sent is the best
//!   scored of all the GA evaluated that the robot has not tried: early,
//!   one the models rate highly and dispute, whose trial may win and
//!   teaches them most; at the end, the best they agree on.
//!
//! Each step is written to `/model` before its trial (the candidates,
//! their predictions for the genome sent, why it was chosen), and the
//! chosen genome is the slot the run's checkpoint holds, so a run killed
//! at any moment resumes like any other: a step whose checkpoint reached
//! the disk is not taken again; one that did not is taken again, from the
//! same trials and the same draw of the run's generator, to the same
//! choice.

use std::path::Path;
use std::time::Instant;

use nonaped_capture::sim::{SimRobot, Start};
use nonaped_schemas::contract::{Genome, Observation};
use nonaped_schemas::params::RobotParams;
use nonaped_schemas::proto;
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::calibrate::{
    CalibrationError, CalibrationPlan, REFIT_STEP, SEARCH_STEP, calibrate, distinct, resample,
};
use crate::ga::{self, Slot, SlotEvaluation};
use crate::replay::{RecordedTrial, RecordedTrials};
use crate::run_loop::{RunError, Stop};
use crate::settings::{ModelSettings, RunSettings};

/// How a model step is going.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelProgress {
    /// Candidate `candidate` (from 0) of `candidates` is being fitted: its
    /// CMA-ES has tried `evaluations` of `budget` parameter sets.
    Fitting {
        step: u32,
        candidate: usize,
        candidates: usize,
        evaluations: usize,
        budget: usize,
    },
    /// The GA in the models has evaluated `generation` of `generations`.
    Evolving {
        step: u32,
        generation: u32,
        generations: u32,
    },
    /// The step chose its genome (its `/model` message).
    Chosen(Box<proto::ModelStep>),
}

/// A step's choice: the genome to try and its `/model` message.
#[derive(Debug, Clone)]
pub struct Choice {
    pub genome: Genome,
    pub origin: proto::GenomeOrigin,
    pub message: proto::ModelStep,
}

/// What a model step is given.
#[derive(Debug)]
pub struct StepInput<'a> {
    pub settings: &'a RunSettings,
    pub model: &'a ModelSettings,
    /// The run's record, holding every trial so far.
    pub record: &'a Path,
    /// The trial to choose (the run's generation index).
    pub step: u32,
    /// The evaluation id that trial will have.
    pub evaluation_id: u64,
    pub threads: usize,
    pub stop: &'a Stop,
}

/// The κ of `step`: `kappa` at the first model step, falling linearly to
/// −`kappa` at the last (`budget` − 1).
pub fn kappa_at(model: &ModelSettings, budget: u32, step: u32) -> f64 {
    let first = model.initial_trials;
    let last = budget.saturating_sub(1).max(first);
    if last == first {
        return 0.0;
    }
    let t = f64::from(step.saturating_sub(first)) / f64::from(last - first);
    model.kappa * (1.0 - 2.0 * t.min(1.0))
}

/// The `/model` message of an initial trial: a random genome.
pub fn initial_step(input: &StepInput<'_>, best_fitness: f64) -> proto::ModelStep {
    proto::ModelStep {
        step: input.step,
        evaluation_id: input.evaluation_id,
        choice: proto::ModelChoice::Initial as i32,
        reason: format!(
            "initial trial {} of {}: a random genome, before any model",
            input.step + 1,
            input.model.initial_trials
        ),
        best_fitness,
        ..proto::ModelStep::default()
    }
}

/// Chooses the genome of trial `input.step`, drawing on `rng` (the run's
/// generator) only: one `u64` for a model step, a random genome for an
/// initial trial.
pub fn choose(
    input: &StepInput<'_>,
    rng: &mut ChaCha8Rng,
    on_progress: &mut dyn FnMut(&ModelProgress),
) -> Result<Choice, RunError> {
    let started = Instant::now();
    if input.step < input.model.initial_trials {
        let genome = ga::random_genome(rng);
        let best = best_fitness(&RecordedTrials::read(input.record)?.trials);
        let message = initial_step(input, best);
        on_progress(&ModelProgress::Chosen(Box::new(message.clone())));
        return Ok(Choice {
            genome,
            origin: proto::GenomeOrigin::Random,
            message,
        });
    }
    let seed = rng.next_u64();
    let trials = RecordedTrials::read(input.record)?;
    let observation = trials.observation.ok_or_else(|| {
        RunError::Resume(format!(
            "{} is not a robot's record: a model-assisted run evolves on a robot",
            input.record.display()
        ))
    })?;
    if trials.trials.len() < 2 {
        return Err(RunError::Robot(format!(
            "{} completed trial(s) on the record after {} tried: too few to fit a model to (they failed)",
            trials.trials.len(),
            input.step
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // A stop during the step ends the run after the trials on the record
    // (not the fit's parameter sets, nor the GA's simulations).
    let evaluations = trials.trials.len() as u64;
    let stopped = |err: RunError| match err {
        RunError::Interrupted { .. } => RunError::Interrupted { evaluations },
        other => other,
    };
    let candidates = fit_ensemble(input, &trials, &mut rng, on_progress).map_err(stopped)?;
    let kappa = kappa_at(input.model, input.settings.generations, input.step);
    let models: Vec<SimRobot> = candidates
        .iter()
        .map(|c| SimRobot::new(c.params.clone()))
        .collect::<Result<_, _>>()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(input.threads.max(1))
        .build()
        .map_err(|source| RunError::Threads {
            threads: input.threads,
            source,
        })?;
    let tried: Vec<Genome> = trials
        .trials
        .iter()
        .filter_map(|t| Genome::from_proto(&t.genome).ok())
        .collect();
    let carried = if input.model.carry_population {
        previous_population(&trials.model_steps, input.step)?
    } else {
        Vec::new()
    };
    let explored = explore(
        input,
        &trials.trials,
        &carried,
        &models,
        &observation,
        kappa,
        &pool,
        &mut rng,
        on_progress,
    )
    .map_err(stopped)?;
    let best = explored
        .scored
        .iter()
        .filter(|s| !tried.contains(&s.genome))
        .max_by(|a, b| a.score.total_cmp(&b.score).then(b.order.cmp(&a.order)));
    let (genome, predictions, origin, acquisition) = match best {
        Some(s) => (
            s.genome.clone(),
            s.predictions.clone(),
            proto::GenomeOrigin::Model,
            s.score,
        ),
        // Every genome the GA evaluated was tried already: a random one.
        None => {
            let genome = ga::random_genome(&mut rng);
            let predictions = predict(&genome, &models, &observation);
            let (mean, spread) = mean_and_spread(&predictions);
            (
                genome,
                predictions,
                proto::GenomeOrigin::Random,
                mean + kappa * spread,
            )
        }
    };
    let (mean, spread) = mean_and_spread(&predictions);
    let choice = if kappa > 0.0 {
        proto::ModelChoice::Explore
    } else {
        proto::ModelChoice::Exploit
    };
    let reason = match choice {
        proto::ModelChoice::Explore => format!(
            "explore (kappa {kappa:+.2}): the {} models predict {:.3} ± {:.3} m for it, the highest mean + kappa·spread of {} genomes the GA evolved in them that the robot has not tried",
            models.len(),
            mean,
            spread,
            explored.scored.len()
        ),
        _ => format!(
            "exploit (kappa {kappa:+.2}): the {} models agree best on it, {:.3} ± {:.3} m, the highest mean + kappa·spread of {} genomes the GA evolved in them that the robot has not tried",
            models.len(),
            mean,
            spread,
            explored.scored.len()
        ),
    };
    let message = proto::ModelStep {
        step: input.step,
        evaluation_id: input.evaluation_id,
        fitted_trials: trials.trials.len() as u32,
        candidates: candidates
            .iter()
            .zip(&predictions)
            .map(|(c, &predicted)| proto::CandidateModel {
                parameters: input
                    .model
                    .parameters
                    .iter()
                    .map(|k| proto::ModelParameterValue {
                        key: k.key.clone(),
                        value: c.params.value_of(&k.key).unwrap_or(f64::NAN),
                    })
                    .collect(),
                loss: c.loss,
                predicted_distance_m: predicted,
                fit_error_m: c.fit_error_m,
            })
            .collect(),
        choice: choice as i32,
        reason,
        kappa,
        predicted_mean_m: mean,
        predicted_spread_m: spread,
        acquisition,
        simulations: candidates.iter().map(|c| c.simulations).sum::<u64>() + explored.simulations,
        seconds: started.elapsed().as_secs_f64(),
        best_fitness: best_fitness(&trials.trials),
        population: explored.population.iter().map(Genome::to_proto).collect(),
    };
    on_progress(&ModelProgress::Chosen(Box::new(message.clone())));
    Ok(Choice {
        genome,
        origin,
        message,
    })
}

/// The best fitness the robot measured among `trials` (0 for none).
fn best_fitness(trials: &[RecordedTrial]) -> f64 {
    trials
        .iter()
        .map(|t| t.evaluation.fitness)
        .fold(0.0, f64::max)
}

/// One candidate model: its parameters and how it met the trials it was
/// fitted to.
struct Candidate {
    params: RobotParams,
    loss: f64,
    fit_error_m: f64,
    simulations: u64,
}

/// The latest of `model_steps` before `step` that `holds` what is asked
/// for.
fn latest_before(
    model_steps: &[proto::ModelStep],
    step: u32,
    holds: impl Fn(&proto::ModelStep) -> bool,
) -> Option<&proto::ModelStep> {
    model_steps
        .iter()
        .filter(|m| m.step < step && holds(m))
        .max_by_key(|m| m.step)
}

/// The parameters each candidate of the latest model step of
/// `model_steps` before `step` had, in candidate order: its fitted values
/// (all a step records) over `base`, the parameters its first search
/// started from; none before the first model step.
fn previous_candidates(
    model_steps: &[proto::ModelStep],
    base: &RobotParams,
    step: u32,
) -> Result<Vec<RobotParams>, RunError> {
    let Some(previous) = latest_before(model_steps, step, |m| !m.candidates.is_empty()) else {
        return Ok(Vec::new());
    };
    previous
        .candidates
        .iter()
        .map(|c| {
            c.parameters.iter().try_fold(base.clone(), |p, v| {
                p.with_value(&v.key, v.value).map_err(|err| {
                    RunError::Resume(format!(
                        "model step {}: candidate parameter {}: {err}",
                        previous.step, v.key
                    ))
                })
            })
        })
        .collect()
}

/// Fits the ensemble: candidate 0 to every trial, the others to bootstrap
/// resamples of them; each refining the same candidate of the step before
/// where there is one and refits are on, else searching the whole box from
/// the record's parameters.
fn fit_ensemble(
    input: &StepInput<'_>,
    trials: &RecordedTrials,
    rng: &mut ChaCha8Rng,
    on_progress: &mut dyn FnMut(&ModelProgress),
) -> Result<Vec<Candidate>, RunError> {
    let count = input.model.ensemble.max(1) as usize;
    // A first search starts from the record's parameters with the measured
    // ones set; a refit from a candidate of the step before, rebuilt on
    // the same (a step records only the fitted values).
    let start = input
        .model
        .measured_robot(&trials.params)
        .map_err(|err| RunError::Robot(format!("fitting the models: {err}")))?;
    let previous = if input.model.refit_evaluations > 0 {
        previous_candidates(&trials.model_steps, &start, input.step)?
    } else {
        Vec::new()
    };
    let mut candidates = Vec::with_capacity(count);
    for candidate in 0..count {
        let mut sample = trials.clone();
        if candidate > 0 {
            sample.trials = resample(&trials.trials, rng);
        }
        let (base, evaluations, step_size) = match previous.get(candidate) {
            Some(params) => (params, input.model.refit_evaluations, REFIT_STEP),
            None => (&start, input.model.calibration_evaluations, SEARCH_STEP),
        };
        let plan = CalibrationPlan {
            knobs: input.model.parameters.clone(),
            restarts: 1,
            evaluations: evaluations as usize,
            holdout_every: 0,
            replicas: 1,
            seed: rng.next_u64(),
            threads: input.threads,
            uncertainty: false,
            step_size,
            polish_rounds: 0,
            // A candidate is fitted from one start a trial, refitted in a
            // few sets a step: its recheck would cost as much as its refit.
            rechecks: 0,
            prior: None,
            walls: input.model.near_walls(),
            // The whole track, its root mean square one residual, as
            // `evolve calibrate` by default.
            track_window_ns: None,
        };
        let distinct_trials = distinct_evaluations(&sample.trials);
        let calibration = calibrate(&sample, base, &plan, input.stop, &mut |p| {
            on_progress(&ModelProgress::Fitting {
                step: input.step,
                candidate,
                candidates: count,
                evaluations: p.evaluations,
                budget: p.budget,
            })
        })
        .map_err(|err| match err {
            CalibrationError::Run(run) => run,
            other => RunError::Robot(format!("fitting candidate model {candidate}: {other}")),
        })?;
        candidates.push(Candidate {
            params: calibration.params,
            loss: calibration.after.loss,
            fit_error_m: calibration.after.fit_error_m,
            // The search's, and the fits before and after, of each trial
            // of the sample once.
            simulations: (calibration.evaluations as u64 + 2) * distinct_trials as u64,
        });
    }
    Ok(candidates)
}

/// How many distinct evaluations `trials` holds.
fn distinct_evaluations(trials: &[RecordedTrial]) -> usize {
    let ids: Vec<u64> = trials.iter().map(|t| t.evaluation.id).collect();
    distinct(&ids).0.len()
}

/// A genome the GA in the models evaluated.
struct Scored {
    genome: Genome,
    predictions: Vec<f64>,
    score: f64,
    /// When it was first evaluated: ties go to the earlier.
    order: usize,
}

struct Explored {
    scored: Vec<Scored>,
    /// The last generation, best scored first.
    population: Vec<Genome>,
    simulations: u64,
}

/// The last generation of the GA in the models of the latest model step of
/// `model_steps` before `step` that recorded one; none before the first.
fn previous_population(
    model_steps: &[proto::ModelStep],
    step: u32,
) -> Result<Vec<Genome>, RunError> {
    let Some(previous) = latest_before(model_steps, step, |m| !m.population.is_empty()) else {
        return Ok(Vec::new());
    };
    previous
        .population
        .iter()
        .map(|g| {
            Genome::from_proto(g).map_err(|err| {
                RunError::Resume(format!(
                    "model step {}: a genome of its population: {err}",
                    previous.step
                ))
            })
        })
        .collect()
}

/// The first generation of a step's GA in the models, of `size` genomes:
/// the genomes `tried` on the robot (fittest first), up to half of it; then
/// the step before's last generation, `carried`, in its order; then random
/// ones. Each genome once.
fn first_generation(
    tried: &[RecordedTrial],
    carried: &[Genome],
    size: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Slot> {
    let mut fittest: Vec<&RecordedTrial> = tried.iter().collect();
    fittest.sort_by(|a, b| b.evaluation.fitness.total_cmp(&a.evaluation.fitness));
    let mut slots: Vec<Slot> = Vec::with_capacity(size);
    let add = |slots: &mut Vec<Slot>, genome: Genome, origin: proto::GenomeOrigin| {
        if !slots.iter().any(|s| s.genome == genome) {
            slots.push(Slot::new(genome, origin));
        }
    };
    for genome in fittest
        .iter()
        .filter_map(|t| Genome::from_proto(&t.genome).ok())
    {
        if slots.len() >= size / 2 {
            break;
        }
        add(&mut slots, genome, proto::GenomeOrigin::Given);
    }
    for genome in carried {
        if slots.len() >= size {
            break;
        }
        add(&mut slots, genome.clone(), proto::GenomeOrigin::Model);
    }
    while slots.len() < size {
        slots.push(Slot::new(
            ga::random_genome(rng),
            proto::GenomeOrigin::Random,
        ));
    }
    slots
}

/// Each model's predicted distance for `genome` (0 where its simulation
/// fails: a diverging model predicts no walk).
fn predict(genome: &Genome, models: &[SimRobot], observation: &Observation) -> Vec<f64> {
    let schedule = genome.expand();
    models
        .iter()
        .map(|m| {
            m.simulate_observed(&schedule, observation, Start::REST)
                .ok()
                .and_then(|t| t.fitness.settled_marker_displacement_m)
                .map_or(0.0, |d| d.x.hypot(d.y))
        })
        .collect()
}

/// Mean and (population) standard deviation.
fn mean_and_spread(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, variance.sqrt())
}

/// The GA in the models: a population of the run's size seeded with the
/// genomes tried (fittest first, up to half of it), the step before's last
/// generation (`carried`) and random ones ([`first_generation`]), bred by
/// the run's operators on mean + κ · spread for `model_generations`
/// generations; every genome it evaluated, scored, and its last generation.
#[allow(clippy::too_many_arguments)]
fn explore(
    input: &StepInput<'_>,
    trials: &[RecordedTrial],
    carried: &[Genome],
    models: &[SimRobot],
    observation: &Observation,
    kappa: f64,
    pool: &rayon::ThreadPool,
    rng: &mut ChaCha8Rng,
    on_progress: &mut dyn FnMut(&ModelProgress),
) -> Result<Explored, RunError> {
    let config = &input.settings.ga;
    let mut slots = first_generation(trials, carried, config.population_size, rng);
    let generations = input.model.model_generations;
    let mut scored: Vec<Scored> = Vec::new();
    let mut simulations = 0u64;
    for generation in 0..=generations {
        if input.stop.requested() {
            return Err(RunError::Interrupted { evaluations: 0 });
        }
        let pending: Vec<usize> = (0..slots.len())
            .filter(|&i| slots[i].evaluation.is_none())
            .collect();
        let predictions: Vec<Vec<f64>> = pool.install(|| {
            pending
                .par_iter()
                .map(|&i| predict(&slots[i].genome, models, observation))
                .collect()
        });
        simulations += (pending.len() * models.len()) as u64;
        for (&i, predictions) in pending.iter().zip(predictions) {
            let (mean, spread) = mean_and_spread(&predictions);
            let score = mean + kappa * spread;
            slots[i].evaluation = Some(SlotEvaluation {
                genome_id: 0,
                evaluation_id: 0,
                fitness: score,
            });
            if !scored.iter().any(|s| s.genome == slots[i].genome) {
                scored.push(Scored {
                    genome: slots[i].genome.clone(),
                    predictions,
                    score,
                    order: scored.len(),
                });
            }
        }
        on_progress(&ModelProgress::Evolving {
            step: input.step,
            generation,
            generations,
        });
        if generation < generations {
            ga::breed(&mut slots, config, rng);
        }
    }
    let mut last: Vec<(f64, Genome)> = slots
        .into_iter()
        .map(|s| {
            (
                s.evaluation.map_or(f64::NEG_INFINITY, |e| e.fitness),
                s.genome,
            )
        })
        .collect();
    // Stable: equal scores keep their slots' order.
    last.sort_by(|a, b| b.0.total_cmp(&a.0));
    Ok(Explored {
        scored,
        population: last.into_iter().map(|(_, g)| g).collect(),
        simulations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::Knob;

    fn settings(initial: u32, kappa: f64) -> ModelSettings {
        ModelSettings {
            initial_trials: initial,
            kappa,
            ..ModelSettings::new(vec![Knob::around("actuator.push_force_n", 47.1)])
        }
    }

    #[test]
    fn a_step_s_ga_starts_from_the_fittest_tried_then_the_step_before_s_last_generation_then_random()
     {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let g: Vec<Genome> = (0..8).map(|_| ga::random_genome(&mut rng)).collect();
        let trial = |genome: &Genome, fitness: f64| RecordedTrial {
            genome: genome.to_proto(),
            schedule: genome.expand(),
            evaluation: proto::Evaluation {
                fitness,
                ..Default::default()
            },
            contacts: Vec::new(),
            markers: Vec::new(),
        };
        let tried = [
            trial(&g[0], 10.0),
            trial(&g[1], 30.0),
            trial(&g[2], 20.0),
            trial(&g[3], 5.0),
        ];
        // The step before's last generation holds g1, tried already.
        let carried = [
            g[4].clone(),
            g[1].clone(),
            g[5].clone(),
            g[6].clone(),
            g[7].clone(),
        ];
        let genomes =
            |slots: &[Slot]| -> Vec<Genome> { slots.iter().map(|s| s.genome.clone()).collect() };
        let origins = |slots: &[Slot]| -> Vec<proto::GenomeOrigin> {
            slots.iter().map(|s| s.origin).collect()
        };
        use proto::GenomeOrigin::{Given, Model, Random};
        // Of 6: three tried (half), fittest first, then the carried in
        // their order, g1 once, no room for g7.
        let six = first_generation(&tried, &carried, 6, &mut rng);
        let expected: Vec<Genome> = [1, 2, 0, 4, 5, 6].iter().map(|&i| g[i].clone()).collect();
        assert_eq!(genomes(&six), expected);
        assert_eq!(origins(&six), [Given, Given, Given, Model, Model, Model]);
        // Of 12: all four tried, the four carried not tried, four random.
        let twelve = first_generation(&tried, &carried, 12, &mut rng);
        let expected: Vec<Genome> = [1, 2, 0, 3, 4, 5, 6, 7]
            .iter()
            .map(|&i| g[i].clone())
            .collect();
        assert_eq!(genomes(&twelve)[..8], expected[..]);
        assert_eq!(origins(&twelve)[8..], [Random; 4]);
        // Nothing carried (the first model step, or a fresh GA): the tried
        // and random ones.
        let fresh = first_generation(&tried, &[], 6, &mut rng);
        assert_eq!(
            genomes(&fresh)[..3],
            [g[1].clone(), g[2].clone(), g[0].clone()]
        );
        assert_eq!(origins(&fresh)[3..], [Random; 3]);
        for slots in [&six, &twelve, &fresh] {
            assert!(slots.iter().all(|s| s.evaluation.is_none()));
        }
    }

    #[test]
    fn kappa_falls_from_plus_to_minus_kappa_over_the_model_steps() {
        let model = settings(4, 1.5);
        // A budget of 10: model steps 4 to 9.
        let kappas: Vec<f64> = (4..10).map(|s| kappa_at(&model, 10, s)).collect();
        let expected = [1.5, 0.9, 0.3, -0.3, -0.9, -1.5];
        for (k, e) in kappas.iter().zip(expected) {
            assert!((k - e).abs() < 1e-12, "{kappas:?}");
        }
        // One model step only: neither explores nor exploits.
        assert_eq!(kappa_at(&model, 5, 4), 0.0);
    }

    #[test]
    fn a_refit_starts_from_the_step_before_s_values_over_the_measured_start() {
        // Step 4 fitted the push force of two candidates; the edge section
        // was weighed at 1.3 kg, which no step records.
        let candidate = |push: f64| proto::CandidateModel {
            parameters: vec![proto::ModelParameterValue {
                key: "actuator.push_force_n".to_owned(),
                value: push,
            }],
            ..proto::CandidateModel::default()
        };
        let steps = [
            proto::ModelStep {
                step: 3,
                ..proto::ModelStep::default()
            },
            proto::ModelStep {
                step: 4,
                candidates: vec![candidate(40.0), candidate(44.0)],
                ..proto::ModelStep::default()
            },
        ];
        let start = RobotParams::default()
            .with_value("mass.edge_section_kg", 1.3)
            .expect("a mass");
        let previous = previous_candidates(&steps, &start, 5).expect("candidates");
        assert_eq!(previous.len(), 2);
        for (params, push) in previous.iter().zip([40.0, 44.0]) {
            assert_eq!(params.value_of("actuator.push_force_n"), Some(push));
            assert_eq!(params.value_of("mass.edge_section_kg"), Some(1.3));
        }
        // Before the first model step, and at it, nothing to refine.
        assert!(
            previous_candidates(&steps, &start, 4)
                .expect("none")
                .is_empty()
        );
    }

    #[test]
    fn mean_and_spread_by_hand() {
        let (mean, spread) = mean_and_spread(&[1.0, 3.0]);
        assert_eq!((mean, spread), (2.0, 1.0));
        assert_eq!(mean_and_spread(&[]), (0.0, 0.0));
    }
}
