//! `evolve calibrate RUN.mcap -o calibrated.toml`: robot parameters fitted
//! to a record's trials.

use std::io::Write;
use std::process::ExitCode;

use anyhow::Context;
use nonaped_evolve::calibrate::{
    BootstrapPlan, Calibration, CalibrationError, CalibrationPlan, Combination, Disagreement,
    Estimate, Knob, Measured, Origin, PINNED_COMBINATION, PINNED_SPREAD, Prior, Refit, SEARCH_STEP,
    TrialFit, WallTrials, bootstrap, calibrate, calibrated_toml, default_knobs, robot_words,
    values_of,
};
use nonaped_evolve::replay::{NearWalls, RecordedTrials};
use nonaped_evolve::run_loop::{RunError, Stop};
use nonaped_evolve::signals;
use nonaped_schemas::Completion;
use nonaped_schemas::contract::camera_track;
use nonaped_schemas::params::RobotParams;
use nonaped_schemas::proto;
use serde_json::json;

use super::report::WorkProgress;
use crate::cli::CalibrateArgs;

/// `s` as a finite number; else an error saying which option's `s` it is.
fn number(s: &str, option: impl FnOnce() -> String) -> anyhow::Result<f64> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .with_context(|| format!("{}: {s:?} is not a number", option()))
}

/// `KEY` or `KEY=LOW:HIGH`, its default box around the base's value.
pub(super) fn knob(text: &str, base: &RobotParams) -> anyhow::Result<Knob> {
    let (key, range) = match text.split_once('=') {
        Some((key, range)) => (key.trim(), Some(range)),
        None => (text.trim(), None),
    };
    let Some(value) = base.value_of(key) else {
        anyhow::bail!("--param {key}: not a numeric robot parameter (docs/design.md lists them)");
    };
    let Some(range) = range else {
        return Ok(Knob::around(key, value));
    };
    let (low, high) = range
        .split_once(':')
        .with_context(|| format!("--param {text}: the box is LOW:HIGH"))?;
    let parse = |s: &str| number(s, || format!("--param {text}"));
    let (low, high) = (parse(low)?, parse(high)?);
    if high <= low {
        anyhow::bail!("--param {text}: LOW must be below HIGH");
    }
    Ok(Knob {
        key: key.to_owned(),
        low,
        high,
    })
}

/// `--cage-m LENGTH:WIDTH`: a cage of those sides, metres, both positive
/// (its carry-back margin not known: 0).
fn cage(text: &str) -> anyhow::Result<proto::Cage> {
    let (length, width) = text
        .split_once(':')
        .with_context(|| format!("--cage-m {text}: the cage is LENGTH:WIDTH, in metres"))?;
    let parse = |s: &str| number(s, || format!("--cage-m {text}"));
    let (length_m, width_m) = (parse(length)?, parse(width)?);
    if length_m <= 0.0 || width_m <= 0.0 {
        anyhow::bail!("--cage-m {text}: both sides must be more than 0");
    }
    Ok(proto::Cage {
        length_m,
        width_m,
        edge_margin_m: 0.0,
    })
}

/// `KEY=VALUE` of `flag` (`--measured`, `--model-measured`): the
/// parameter set to it in `base`.
fn measure(flag: &str, text: &str, base: &RobotParams) -> anyhow::Result<(RobotParams, Measured)> {
    let Some((key, value)) = text.split_once('=') else {
        anyhow::bail!("{flag} {text}: give KEY=VALUE, the value measured on the robot");
    };
    let key = key.trim();
    let Some(replaced) = base.value_of(key) else {
        anyhow::bail!("{flag} {key}: not a numeric robot parameter (docs/design.md lists them)");
    };
    let value = number(value, || format!("{flag} {text}"))?;
    let params = base
        .with_value(key, value)
        .with_context(|| format!("{flag} {text}"))?;
    let measured = Measured {
        key: key.to_owned(),
        value: params.value_of(key).unwrap_or(value),
        replaced,
    };
    Ok((params, measured))
}

/// The start of the search, the parameters measured set in it, and the
/// knobs: those of `--param`, or the defaults less the measured.
fn search_start(
    args: &CalibrateArgs,
    source: &RecordedTrials,
) -> anyhow::Result<(RobotParams, Vec<Measured>, Vec<Knob>)> {
    let base = match &args.robot.config {
        Some(_) => super::robot_params(&args.robot)?,
        None => source.params.clone(),
    };
    measured_and_fitted(
        ["--measured", "--param"],
        &args.measured,
        &args.params,
        base,
    )
}

/// `base` with the parameters of `measured` (`flags[0]`'s KEY=VALUE) set,
/// those, and the knobs to fit: `params` (`flags[1]`'s KEY[=LOW:HIGH]), or
/// the defaults less the measured. A key measured twice, or measured and
/// fitted, is refused, and so is nothing left to fit.
pub(super) fn measured_and_fitted(
    flags: [&str; 2],
    measured: &[String],
    params: &[String],
    mut base: RobotParams,
) -> anyhow::Result<(RobotParams, Vec<Measured>, Vec<Knob>)> {
    let [measured_flag, param_flag] = flags;
    let mut set: Vec<Measured> = Vec::new();
    for text in measured {
        let (params, m) = measure(measured_flag, text, &base)?;
        if set.iter().any(|other| other.key == m.key) {
            anyhow::bail!("{measured_flag} {}: given twice", m.key);
        }
        base = params;
        set.push(m);
    }
    let is_measured = |key: &str| set.iter().any(|m| m.key == key);
    let knobs: Vec<Knob> = if params.is_empty() {
        default_knobs(&base)
            .into_iter()
            .filter(|k| !is_measured(&k.key))
            .collect()
    } else {
        params
            .iter()
            .map(|p| knob(p, &base))
            .collect::<anyhow::Result<_>>()?
    };
    if let Some(k) = knobs.iter().find(|k| is_measured(&k.key)) {
        anyhow::bail!(
            "{} is both {measured_flag} and {param_flag}: a measured parameter is not fitted",
            k.key
        );
    }
    if knobs.is_empty() {
        anyhow::bail!(
            "every parameter to fit is {measured_flag}: name one to fit with {param_flag}"
        );
    }
    Ok((base, set, knobs))
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    let threads = super::threads(args.threads)?;
    if args.restarts == 0 || args.evaluations == 0 {
        anyhow::bail!("--restarts and --evaluations must be at least 1");
    }
    if args.bootstrap == 1 {
        anyhow::bail!("--bootstrap needs at least 2 resamples to spread (or 0 for none)");
    }
    if !(args.prior_weight.is_finite() && args.prior_weight >= 0.0) {
        anyhow::bail!(
            "--prior-weight {}: give a weight of 0 (no pull) or more",
            args.prior_weight
        );
    }
    if args.bootstrap_search && args.bootstrap == 0 {
        anyhow::bail!(
            "--bootstrap-search refits the bootstrap's resamples: give --bootstrap N (2 or more)"
        );
    }
    if args.bootstrap > 0 && args.bootstrap_evaluations == 0 {
        anyhow::bail!("--bootstrap-evaluations must be at least 1");
    }
    if args.output.exists() && !args.force {
        anyhow::bail!(
            "{} already exists (pass --force to overwrite it)",
            args.output.display()
        );
    }
    let track_window_ns = args
        .track_window
        .map(|seconds| {
            if seconds.is_finite() && seconds > 0.0 && seconds <= 60.0 {
                Ok((seconds * 1e9).round() as u64)
            } else {
                Err(anyhow::anyhow!(
                    "--track-window {seconds}: give the seconds of each trial's track to fit, above 0 and at most 60 (a trial's gait lasts 5 s)"
                ))
            }
        })
        .transpose()?;
    if args.last.is_some_and(|n| n < 2) {
        anyhow::bail!("--last N fits the last N trials: give 2 or more");
    }
    let given_cage = args.cage_m.as_deref().map(cage).transpose()?;
    let mut source = RecordedTrials::read(&args.record)?;
    if let Some(n) = args.last {
        let all = source.trials.len();
        if n < all {
            source.trials.drain(..all - n);
            eprintln!(
                "fitting the last {n} of the {all} trials of {} (--last)",
                args.record.display()
            );
        }
    }
    if let Some(given) = given_cage {
        if let Some(kept) = &source.run.cage {
            anyhow::bail!(
                "{} keeps its cage ({} m by {} m): --cage-m is for records from before /run's cage",
                args.record.display(),
                kept.length_m,
                kept.width_m
            );
        }
        source.run.cage = Some(given);
    }
    if !matches!(source.completion, Completion::Finished) {
        eprintln!(
            "warning: {} is not whole ({}); fitting the trials it holds",
            args.record.display(),
            source.completion
        );
    }
    let walls = source.near_walls();
    if let Some(walls) = walls.as_ref().filter(|w| !w.trials.is_empty()) {
        eprintln!(
            "warning: {}",
            walls_words(walls, source.trials.len(), args.near_walls)
        );
    }
    if let Some(seconds) = args.track_window
        && source
            .trials
            .iter()
            .all(|t| camera_track(&t.markers).is_empty())
    {
        eprintln!(
            "warning: no trial of {} was tracked (evolve --camera-track): --track-window {seconds} has no track to fit",
            args.record.display()
        );
    }
    let (base, measured, knobs) = search_start(&args, &source)?;
    // Towards the start, where there is a pull.
    let prior = (args.prior_weight > 0.0).then(|| Prior {
        weight: args.prior_weight,
        centre: values_of(&knobs, &base),
    });
    let plan = CalibrationPlan {
        knobs,
        restarts: args.restarts,
        evaluations: args.evaluations,
        holdout_every: args.holdout_every,
        replicas: args.replicas,
        seed: args.seed,
        threads,
        uncertainty: true,
        step_size: SEARCH_STEP,
        polish_rounds: args.polish_rounds,
        rechecks: args.rechecks,
        prior,
        walls: args.near_walls,
        track_window_ns,
    };
    eprintln!(
        "calibrating {} parameters on {} trials of {} ({}), {} restarts, {} parameter sets{}",
        plan.knobs.len(),
        source.trials.len(),
        args.record.display(),
        robot_words(&source.run),
        plan.restarts,
        plan.evaluations,
        if measured.is_empty() {
            String::new()
        } else {
            format!(", {} measured", measured.len())
        }
    );
    if let Some(prior) = &plan.prior {
        eprintln!(
            "pulled towards the start's values: a shift of half a box adds {} to the loss",
            prior.weight
        );
    }
    let stop = Stop::default();
    let watch = signals::watch()?;
    watch.arm(&stop, &super::command_line());
    let mut progress = WorkProgress::new("parameter sets", plan.evaluations as u64);
    let result = calibrate(&source, &base, &plan, &stop, &mut |p| {
        progress.set_total(p.budget as u64);
        let phase = match p.polish_round {
            Some(_) if plan.polish_rounds == 0 => "standard errors".to_owned(),
            Some(round) => format!("polish round {}/{}", round + 1, plan.polish_rounds),
            None if p.rechecking => "rechecking the best".to_owned(),
            None => format!("restart {}/{}", p.restart + 1, p.restarts),
        };
        progress.set(
            p.evaluations as u64,
            &format!("{phase}, best loss {:.4}", p.best_loss),
        );
    });
    let result = result.and_then(|mut c| {
        if args.bootstrap == 0 {
            return Ok(c);
        }
        let plan_b = BootstrapPlan {
            resamples: args.bootstrap,
            refit: if args.bootstrap_search {
                Refit::Search {
                    start: Box::new(base.clone()),
                }
            } else {
                Refit::Local {
                    evaluations: args.bootstrap_evaluations,
                }
            },
        };
        let searched = c.evaluations as u64;
        // Every refit has the same budget, its plan's.
        bootstrap(&mut c, &source, &plan, &plan_b, &stop, &mut |k, n, p| {
            let per_refit = p.budget as u64;
            progress.set_total(searched + n as u64 * per_refit);
            progress.set(
                searched + k as u64 * per_refit + p.evaluations as u64,
                &format!(
                    "bootstrap refit {}/{n}, best loss {:.4}",
                    k + 1,
                    p.best_loss
                ),
            );
        })
        .map(|()| c)
        .map_err(|err| match err {
            // Counted in parameter sets, as the search's.
            CalibrationError::Run(RunError::Interrupted { evaluations }) => {
                CalibrationError::Run(RunError::Interrupted {
                    evaluations: searched + evaluations,
                })
            }
            other => other,
        })
    });
    progress.clear();
    let calibration = match result {
        Ok(c) => c,
        Err(CalibrationError::Run(RunError::Interrupted { evaluations })) => {
            let signal = watch.first();
            eprintln!(
                "{}: stopped after {evaluations} parameter sets; nothing written",
                signals::signal_name(signal)
            );
            return Ok(signals::exit_code(signal));
        }
        Err(err) => return Err(err.into()),
    };
    let source_name = args.record.display().to_string();
    std::fs::write(
        &args.output,
        calibrated_toml(&calibration, &source_name, &measured, plan.prior.as_ref()),
    )
    .with_context(|| format!("cannot write {}", args.output.display()))?;
    let mut out = std::io::stdout().lock();
    print_report(&calibration, &measured, plan.prior.as_ref(), &mut out)?;
    if let Some(walls) = &walls {
        writeln!(
            out,
            "walls:      {}",
            walls_words(walls, source.trials.len(), args.near_walls)
        )?;
    }
    if let Some(seconds) = args.track_window {
        writeln!(
            out,
            "track:      each tracked trial's first {seconds} s fitted point by point (--track-window)"
        )?;
    }
    writeln!(out, "wrote:      {}", args.output.display())?;
    if let Some(path) = &args.report {
        let mut report = report_json(&calibration, &measured, plan.prior.as_ref(), &source_name);
        report["walls"] = walls.as_ref().map_or(serde_json::Value::Null, |w| {
            json!({
                "reach_m": w.reach_m,
                "near_walls": args.near_walls.name(),
                "trials": w.trials.iter().map(|&(id, near)| json!({
                    "evaluation_id": id,
                    "nearest_wall_m": near,
                })).collect::<Vec<_>>(),
            })
        });
        report["track_window_s"] = args
            .track_window
            .map_or(serde_json::Value::Null, |s| json!(s));
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        writeln!(out, "report:     {}", path.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// What a record's trials near its cage's walls are, and what the fit
/// makes of them, in words.
fn walls_words(walls: &NearWalls, trials: usize, how: WallTrials) -> String {
    if walls.trials.is_empty() {
        return format!(
            "no trial's marker came within the robot's reach ({:.2} m) of the cage's walls",
            walls.reach_m
        );
    }
    let ids: Vec<String> = walls.trials.iter().map(|(id, _)| id.to_string()).collect();
    format!(
        "{} of the {trials} trials came within the robot's reach ({:.2} m) of the cage's walls (evaluations {}): where a wall stopped the robot, the distance is the wall's; {}",
        walls.trials.len(),
        walls.reach_m,
        ids.join(", "),
        match how {
            WallTrials::Censor =>
                "censored (--near-walls censor): each distance a lower bound, contacts and track only from before the first tracked point within the reach",
            WallTrials::Fit =>
                "fitted as the others all the same (--near-walls fit), by a model simulated without walls",
            WallTrials::Simulate =>
                "simulated with the cage's walls (--near-walls simulate), from where the before image saw the marker, turned to head where it went, and fitted as the others",
        }
    )
}

fn print_report(
    c: &Calibration,
    measured: &[Measured],
    prior: Option<&Prior>,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<30} {:>12} {:>12} {:>10} {:>8} {:>10}  restarts",
        "parameter", "nominal", "estimate", "±", "change", "spread"
    )?;
    for e in &c.estimates {
        let change = if e.nominal != 0.0 {
            format!("{:+.1} %", 100.0 * (e.value / e.nominal - 1.0))
        } else {
            "-".to_owned()
        };
        let restarts: Vec<String> = e.restarts.iter().map(|v| format!("{v:.4}")).collect();
        writeln!(
            out,
            "{:<30} {:>12.5} {:>12.5} {:>10.5} {:>8} {:>8.1} %{}  {}",
            e.knob.key,
            e.nominal,
            e.value,
            e.tolerance(),
            change,
            100.0 * e.spread(),
            if e.pinned() {
                "*"
            } else if e.at_edge() {
                "|"
            } else {
                " "
            },
            restarts.join(" ")
        )?;
    }
    for m in measured {
        writeln!(
            out,
            "{:<30} {:>12.5} {:>12.5}  measured, not fitted",
            m.key, m.replaced, m.value
        )?;
    }
    let resampled = c.estimates.first().map_or(0, |e| e.bootstrap.len());
    let bootstrap_words = if resampled > 0 {
        format!(
            ", or two standard deviations over {resampled} bootstrap refits{}",
            if c.bootstrap_refit == Some(Refit::SEARCH) {
                " (each the whole search again)"
            } else {
                ""
            }
        )
    } else {
        String::new()
    };
    writeln!(
        out,
        "(±: two standard errors, by the loss's curvature or clustered by trial, or half the restarts' range{bootstrap_words}, whichever is most; * pinned down: ± within {:.0} % of its box)",
        100.0 * PINNED_SPREAD
    )?;
    if c.estimates.iter().any(Estimate::at_edge) {
        writeln!(
            out,
            "(| at its box's edge: the fit pressed against the bound, and its ± does not say how far inside the truth may be; widen the box if the bound is not physical, else suspect a parameter it trades off against)"
        )?;
    }
    if !c.combinations.is_empty() {
        writeln!(
            out,
            "combinations, best known first (principal axes of the estimates' covariance in logarithms):"
        )?;
        for combination in &c.combinations {
            let mut parts = vec![format!("curvature {:.1} %", 100.0 * combination.curvature)];
            if let Some(t) = combination.trials {
                parts.push(format!("by trial {:.1} %", 100.0 * t));
            }
            if combination.restarts > 0.0 {
                parts.push(format!("restarts {:.1} %", 100.0 * combination.restarts));
            }
            if let Some(b) = combination.bootstrap {
                parts.push(format!("bootstrap {:.1} %", 100.0 * b));
            }
            writeln!(
                out,
                "  ± {:>6.1} %{}  {} ({})",
                100.0 * combination.tolerance(),
                if combination.pinned() { "*" } else { " " },
                combination_words(c, combination),
                parts.join(", ")
            )?;
        }
        writeln!(
            out,
            "(±: two standard errors of the product's logarithm, by the loss's curvature or clustered by trial, or half its restarts' range{}, whichever is most, about that share of it; exponents under 0.1 not shown; * pinned down: within {:.0} %)",
            if resampled > 0 {
                ", or two standard deviations over the bootstrap refits"
            } else {
                ""
            },
            100.0 * PINNED_COMBINATION
        )?;
    }
    let line = |d: &Disagreement| {
        let track = d
            .track_error_m
            .map_or(String::new(), |t| format!(", track error {t:.4} m"));
        format!(
            "loss {:.4}, distance error {:.4} m, contact agreement {:.3}{track}",
            d.loss, d.fit_error_m, d.contact_agreement
        )
    };
    if let Some(prior) = prior {
        writeln!(
            out,
            "prior:      weight {}, penalty {:.4} at the estimate (searched: the loss plus it)",
            prior.weight, c.penalty
        )?;
    }
    writeln!(out, "before:     {}", line(&c.before))?;
    writeln!(out, "after:      {}", line(&c.after))?;
    if let (Some(before), Some(after)) = (c.before.held_out_error_m, c.after.held_out_error_m) {
        // No change of none is no share of it.
        let change = if before > 0.0 {
            format!("{:+.0} %", 100.0 * (after / before - 1.0))
        } else {
            "none before".to_owned()
        };
        writeln!(
            out,
            "held out:   {} trials, distance error {before:.4} m -> {after:.4} m ({change})",
            c.held_out_trials,
        )?;
    }
    writeln!(
        out,
        "search:     {} parameter sets on {} trials in {:.0} s; restarts' losses {}",
        c.evaluations,
        c.fitted_trials,
        c.seconds,
        c.restart_losses
            .iter()
            .map(|l| format!("{l:.4}"))
            .collect::<Vec<_>>()
            .join(" ")
    )?;
    if c.bootstrap_refit.is_some() {
        writeln!(
            out,
            "bootstrap:  {} refits, {} parameter sets in {:.0} s",
            c.estimates.first().map_or(0, |e| e.bootstrap.len()),
            c.bootstrap_evaluations,
            c.bootstrap_seconds
        )?;
    }
    let rechecked = c
        .choice
        .candidates
        .iter()
        .filter(|k| k.fresh_loss.is_some())
        .count();
    let pick = c.choice.candidates.get(c.choice.chosen);
    if let Some((pick, fresh)) = pick.and_then(|k| Some((k, k.fresh_loss?))) {
        writeln!(
            out,
            "chosen:     {} of {rechecked} rechecked from starts turned half a step: loss {:.4} as searched, {fresh:.4} rechecked",
            pick.origin, pick.searched_loss
        )?;
    }
    writeln!(
        out,
        "polish:     {} Levenberg–Marquardt steps kept, loss {:.4} -> {:.4}",
        c.polish_steps, c.search_loss, c.after.loss
    )
}

/// `push_force_n^1.00 · center_section_kg^-0.93`: the exponents of 0.1 or
/// more, by the parameters' short names.
fn combination_words(c: &Calibration, combination: &Combination) -> String {
    c.estimates
        .iter()
        .zip(&combination.exponents)
        .filter(|(_, e)| e.abs() >= 0.1)
        .map(|(estimate, e)| {
            let key = &estimate.knob.key;
            format!("{}^{e:.2}", key.rsplit('.').next().unwrap_or(key))
        })
        .collect::<Vec<_>>()
        .join(" · ")
}

fn report_json(
    c: &Calibration,
    measured: &[Measured],
    prior: Option<&Prior>,
    source: &str,
) -> serde_json::Value {
    let values: Vec<f64> = c.estimates.iter().map(|e| e.value).collect();
    let disagreement = |d: &Disagreement| {
        json!({
            "loss": d.loss,
            "distance_error_m": d.fit_error_m,
            "held_out_distance_error_m": d.held_out_error_m,
            "contact_agreement": d.contact_agreement,
            "track_error_m": d.track_error_m,
        })
    };
    json!({
        "record": source,
        "fitted_trials": c.fitted_trials,
        "held_out_trials": c.held_out_trials,
        "censored_trials": c.censored_trials,
        "caged_trials": c.caged_trials,
        "trials": c.trials.iter().map(|t| {
            let fit = |f: &TrialFit| json!({
                "distance_error_m": f.error_m,
                "contact_agreement": f.agreement,
                "track_error_m": f.track_error_m,
            });
            json!({
                "evaluation_id": t.evaluation_id,
                "distance_m": t.distance_m,
                "held_out": t.held_out,
                "censored": t.censored,
                "caged": t.caged,
                "before": fit(&t.before),
                "after": fit(&t.after),
            })
        }).collect::<Vec<_>>(),
        "evaluations": c.evaluations,
        "seconds": c.seconds,
        "before": disagreement(&c.before),
        "after": disagreement(&c.after),
        "restart_losses": c.restart_losses,
        "search_loss": c.search_loss,
        "choice": {
            "chosen": c.choice.chosen,
            "candidates": c.choice.candidates.iter().map(|k| {
                let (origin, index) = match k.origin {
                    Origin::Start => ("start", None),
                    Origin::Tried(rank) => ("tried", Some(rank)),
                    Origin::Mean(restart) => ("mean", Some(restart)),
                };
                json!({
                    "origin": origin,
                    "index": index,
                    "values": k.values,
                    "searched_loss": k.searched_loss,
                    "fresh_loss": k.fresh_loss,
                    "penalty": k.penalty,
                    "loss": k.loss(),
                })
            }).collect::<Vec<_>>(),
        },
        "polish_steps": c.polish_steps,
        "bootstrap_refit": c.bootstrap_refit,
        "bootstrap_evaluations": c.bootstrap_evaluations,
        "bootstrap_seconds": c.bootstrap_seconds,
        "pinned_spread": PINNED_SPREAD,
        "pinned_combination": PINNED_COMBINATION,
        "trial_adjustment": "CR2",
        "combinations": c.combinations.iter().map(|combination| {
            let exponents: serde_json::Map<String, serde_json::Value> = c
                .estimates
                .iter()
                .zip(&combination.exponents)
                .filter(|(_, e)| **e != 0.0)
                .map(|(estimate, e)| (estimate.knob.key.clone(), json!(e)))
                .collect();
            json!({
                "exponents": exponents,
                "value": combination.value(&values),
                "tolerance": combination.tolerance(),
                "curvature_tolerance": combination.curvature,
                "trial_tolerance": combination.trials,
                "restarts_tolerance": combination.restarts,
                "bootstrap_tolerance": combination.bootstrap,
                "pinned": combination.pinned(),
            })
        }).collect::<Vec<_>>(),
        "prior": prior.map(|prior| json!({
            "weight": prior.weight,
            "centre": prior.centre,
            "penalty": c.penalty,
        })),
        "measured": measured.iter().map(|m| json!({
            "key": m.key,
            "value": m.value,
            "replaced": m.replaced,
        })).collect::<Vec<_>>(),
        "parameters": c.estimates.iter().map(|e| json!({
            "key": e.knob.key,
            "low": e.knob.low,
            "high": e.knob.high,
            "nominal": e.nominal,
            "estimate": e.value,
            "restarts": e.restarts,
            "bootstrap": e.bootstrap,
            "standard_error": e.standard_error,
            "trial_standard_error": e.trial_error,
            "spread": e.spread(),
            "at_edge": e.at_edge(),
            "tolerance": e.tolerance(),
            "pinned": e.pinned(),
        })).collect::<Vec<_>>(),
    })
}
