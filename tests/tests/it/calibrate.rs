//! `evolve calibrate --measured`: a parameter measured on the robot is set,
//! not fitted; `--prior-weight`: the estimates pulled towards the start;
//! `--bootstrap-search`: each resample refitted by the whole search.

use std::path::Path;
use std::process::{Command, Output};

use nonaped_schemas::params::RobotParams;

use crate::fixture::FIXTURE;
use crate::support::{binary, report_trials, succeeded};

/// The model's centre section, kg (docs/design.md), which the fixture was
/// recorded with.
const NOMINAL_CENTER_KG: f64 = 5.988;
/// The model's push force, N, likewise.
const NOMINAL_PUSH_N: f64 = 47.1;

/// `evolve calibrate` of the fixture, small (one restart of `sets`
/// parameter sets, one start a trial, none held out), with `args` after:
/// its output.
fn calibrate(dir: &Path, name: &str, sets: &str, args: &[&str]) -> Output {
    calibrate_holding_out(dir, name, sets, "0", args)
}

/// [`calibrate`], every `holdout_every`-th trial held out.
fn calibrate_holding_out(
    dir: &Path,
    name: &str,
    sets: &str,
    holdout_every: &str,
    args: &[&str],
) -> Output {
    Command::new(binary("evolve"))
        .arg("calibrate")
        .arg(FIXTURE)
        .arg("-o")
        .arg(dir.join(format!("{name}.toml")))
        .arg("--report")
        .arg(dir.join(format!("{name}.json")))
        .args(["--restarts", "1", "--evaluations", sets, "--replicas", "1"])
        .args([
            "--holdout-every",
            holdout_every,
            "--seed",
            "3",
            "--threads",
            "2",
        ])
        .args(args)
        .output()
        .expect("evolve calibrate runs")
}

/// The report and the parameter file of the calibration `name` in `dir`.
fn results(dir: &Path, name: &str) -> (serde_json::Value, RobotParams, String) {
    let report = std::fs::read_to_string(dir.join(format!("{name}.json"))).expect("the report");
    let text = std::fs::read_to_string(dir.join(format!("{name}.toml"))).expect("the parameters");
    let params = RobotParams::from_toml_str(&text).expect("a parameter file --config takes");
    (serde_json::from_str(&report).expect("JSON"), params, text)
}

#[test]
fn a_measured_parameter_is_the_same_calibration_as_its_value_given_in_a_config() {
    let dir = tempfile::tempdir().expect("dir");
    let fitted = ["--param", "actuator.push_force_n"];
    let measured = ["--measured", "mass.center_section_kg=6.6"];
    succeeded(&calibrate(
        dir.path(),
        "measured",
        "6",
        &[&fitted[..], &measured[..]].concat(),
    ));
    let config = dir.path().join("weighed.toml");
    std::fs::write(&config, "[mass]\ncenter_section_kg = 6.6\n").expect("config");
    let config = config.to_str().expect("utf-8");
    succeeded(&calibrate(
        dir.path(),
        "config",
        "6",
        &[&fitted[..], &["--config", config][..]].concat(),
    ));
    let (mut with_measured, params, text) = results(dir.path(), "measured");
    let (mut with_config, config_params, _) = results(dir.path(), "config");
    // The parameter file holds the measured value, and says so.
    assert_eq!(params.mass.center_section_kg, 6.6);
    assert_eq!(params, config_params);
    assert!(
        text.contains("# mass.center_section_kg = 6.600000 measured, not fitted (it was 5.988000)"),
        "{text}"
    );
    // The report says what was measured and what it replaced…
    assert_eq!(
        with_measured["measured"],
        serde_json::json!([{
            "key": "mass.center_section_kg",
            "value": 6.6,
            "replaced": NOMINAL_CENTER_KG,
        }])
    );
    assert_eq!(with_config["measured"], serde_json::json!([]));
    // …and is otherwise the same search, loss for loss, as the value given
    // in a --config: the start, every set tried and the estimate.
    for report in [&mut with_measured, &mut with_config] {
        let object = report.as_object_mut().expect("an object");
        for key in ["seconds", "measured"] {
            object.remove(key);
        }
    }
    assert_eq!(with_measured, with_config);
    assert_ne!(
        with_measured["before"]["loss"], with_measured["after"]["loss"],
        "the search moved: {with_measured}"
    );
}

#[test]
fn measured_parameters_leave_the_defaults_and_the_rest_are_fitted() {
    let dir = tempfile::tempdir().expect("dir");
    let output = calibrate(
        dir.path(),
        "weighed",
        "1",
        &[
            "--measured",
            "mass.center_section_kg=6.6",
            "--measured",
            "mass.edge_section_kg=1.2",
        ],
    );
    succeeded(&output);
    let (report, params, _) = results(dir.path(), "weighed");
    let keys: Vec<&str> = report["parameters"]
        .as_array()
        .expect("parameters")
        .iter()
        .map(|p| p["key"].as_str().expect("a key"))
        .collect();
    // The defaults of `evolve calibrate --help`, the masses left out.
    assert_eq!(
        keys,
        [
            "contact.ground_friction",
            "actuator.push_force_n",
            "actuator.pull_force_n",
            "actuator.max_speed_m_per_s",
            "actuator.pull_speed_m_per_s",
            "actuator.valve_delay_s",
            "actuator.passive_friction_n",
        ]
    );
    assert_eq!(
        (params.mass.center_section_kg, params.mass.edge_section_kg),
        (6.6, 1.2)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("mass.edge_section_kg") && stdout.contains("1.20000  measured, not fitted"),
        "{stdout}"
    );
}

#[test]
fn bad_measured_parameters_are_refused_before_anything_runs() {
    let dir = tempfile::tempdir().expect("dir");
    for (args, says) in [
        (
            &["--measured", "mass.center_section_kg"][..],
            "give KEY=VALUE",
        ),
        (
            &["--measured", "mass.legs_kg=2"][..],
            "not a numeric robot parameter",
        ),
        (
            &["--measured", "mass.center_section_kg=heavy"][..],
            "is not a number",
        ),
        (
            &["--measured", "mass.center_section_kg=-1"][..],
            "out of range",
        ),
        (
            &[
                "--measured",
                "mass.center_section_kg=6",
                "--measured",
                "mass.center_section_kg=7",
            ][..],
            "given twice",
        ),
        (
            &[
                "--measured",
                "mass.center_section_kg=6",
                "--param",
                "mass.center_section_kg",
            ][..],
            "both --measured and --param",
        ),
        (
            &[
                "--measured",
                "actuator.push_force_n=40",
                "--param",
                "actuator.push_force_n",
            ][..],
            "both --measured and --param",
        ),
    ] {
        let output = calibrate(dir.path(), "refused", "1", args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(!dir.path().join("refused.toml").exists(), "{args:?}");
    }
    // Every default measured: nothing is left to fit.
    let all: Vec<String> = [
        "contact.ground_friction=0.8",
        "actuator.push_force_n=47",
        "actuator.pull_force_n=40",
        "actuator.max_speed_m_per_s=1",
        "actuator.pull_speed_m_per_s=1",
        "actuator.valve_delay_s=0.01",
        "actuator.passive_friction_n=5",
        "mass.center_section_kg=6",
        "mass.edge_section_kg=1.2",
    ]
    .iter()
    .flat_map(|m| ["--measured".to_owned(), (*m).to_owned()])
    .collect();
    let all: Vec<&str> = all.iter().map(String::as_str).collect();
    let output = calibrate(dir.path(), "refused", "1", &all);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("name one to fit with --param"), "{stderr}");
}

#[test]
fn a_prior_pulls_the_estimate_towards_the_start_as_far_as_its_weight_says() {
    let dir = tempfile::tempdir().expect("dir");
    // A start 11 N above the force the fixture was recorded with.
    let start = 58.0;
    let config = dir.path().join("start.toml");
    std::fs::write(&config, format!("[actuator]\npush_force_n = {start}\n")).expect("config");
    let config = config.to_str().expect("utf-8");
    let mut shifts = Vec::new();
    for weight in [0.0, 0.05, 1e4] {
        let name = format!("prior{weight}");
        let output = calibrate(
            dir.path(),
            &name,
            "12",
            &[
                "--param",
                "actuator.push_force_n",
                "--config",
                config,
                "--prior-weight",
                &weight.to_string(),
            ],
        );
        succeeded(&output);
        let (report, params, text) = results(dir.path(), &name);
        let p = &report["parameters"][0];
        let number = |v: &serde_json::Value| v.as_f64().expect("a number");
        let (low, high) = (number(&p["low"]), number(&p["high"]));
        let estimate = number(&p["estimate"]);
        assert_eq!(params.actuator.push_force_n, estimate);
        // In half boxes (the default box, half to one and a half times the
        // start: 29 N each side).
        assert_eq!((low, high), (0.5 * start, 1.5 * start));
        let shift = (estimate - start) / ((high - low) / 2.0);
        let (before, after) = (
            number(&report["before"]["loss"]),
            number(&report["after"]["loss"]),
        );
        if weight == 0.0 {
            assert_eq!(report["prior"], serde_json::Value::Null, "{report}");
            // Unpulled, the search moves towards the recorded force.
            assert!(
                estimate < start - 3.0 && after < before,
                "{estimate} N, loss {before} -> {after}"
            );
        } else {
            let prior = &report["prior"];
            assert_eq!(number(&prior["weight"]), weight, "{report}");
            assert_eq!(prior["centre"], serde_json::json!([start]), "{report}");
            // The penalty is the weight times the squared shift…
            let penalty = number(&prior["penalty"]);
            assert!(
                (penalty - weight * shift * shift).abs() <= 1e-9 * penalty.max(1.0),
                "{penalty} at a shift of {shift} half boxes"
            );
            // …and the estimate minimises the loss plus it: no worse than
            // the start, whose penalty is none (one start a trial, every
            // trial fitted: the loss after is the one searched). So the
            // shift is at most √(loss at the start / weight).
            assert!(
                after + penalty <= before + 1e-12,
                "loss {after} + penalty {penalty} above the start's {before}"
            );
            assert!(shift.abs() <= (before / weight).sqrt(), "{shift}");
            assert!(
                text.contains(&format!(
                    "# pulled towards the start's values: weight {weight}, penalty "
                )),
                "{text}"
            );
            let stdout = String::from_utf8_lossy(&output.stdout);
            assert!(
                stdout.contains(&format!("prior:      weight {weight}")),
                "{stdout}"
            );
        }
        shifts.push(shift.abs());
    }
    // Heavily pulled, it hardly leaves the start; the recorded force is
    // 0.38 half boxes below it.
    let recorded = (start - NOMINAL_PUSH_N) / (start / 2.0);
    assert!(
        shifts[2] < 0.05 * recorded && shifts[0] > 0.3 * recorded,
        "{shifts:?}"
    );
}

#[test]
fn a_prior_weight_below_zero_or_not_finite_is_refused() {
    let dir = tempfile::tempdir().expect("dir");
    for weight in [
        "--prior-weight=-1",
        "--prior-weight=nan",
        "--prior-weight=inf",
    ] {
        let output = calibrate(dir.path(), "refused", "1", &[weight]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{weight}: {stderr}");
        assert!(
            stderr.contains("give a weight of 0 (no pull) or more"),
            "{weight}: {stderr}"
        );
        assert!(!dir.path().join("refused.toml").exists(), "{weight}");
    }
}

#[test]
fn held_out_trials_the_start_already_fits_exactly_print_no_share_of_no_error() {
    // The fixture against its own parameters: every trial reproduced, so
    // the held-out distance error is 0 before and after.
    let dir = tempfile::tempdir().expect("dir");
    let output = calibrate_holding_out(
        dir.path(),
        "same",
        "1",
        "2",
        &["--param", "actuator.push_force_n"],
    );
    succeeded(&output);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("distance error 0.0000 m -> 0.0000 m (none before)"),
        "{stdout}"
    );
    assert!(!stdout.contains("NaN"), "{stdout}");
}

#[test]
fn an_estimate_left_at_its_box_s_edge_is_marked_and_never_pinned_down() {
    // The fixture fits its own parameters exactly, the valve delay 0 the
    // lower edge of its box (0 to 50 ms): no set tried fits better than
    // the start, so the estimate stays there, at the edge.
    let dir = tempfile::tempdir().expect("dir");
    let output = calibrate(
        dir.path(),
        "edge",
        "6",
        &["--param", "actuator.valve_delay_s"],
    );
    succeeded(&output);
    let (report, params, _) = results(dir.path(), "edge");
    assert_eq!(params.actuator.valve_delay_s, 0.0);
    let delay = &report["parameters"][0];
    assert_eq!(delay["key"], "actuator.valve_delay_s");
    assert_eq!(delay["estimate"], serde_json::json!(0.0), "{report}");
    assert_eq!(delay["at_edge"], serde_json::json!(true), "{report}");
    assert_eq!(delay["pinned"], serde_json::json!(false), "{report}");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let row = stdout
        .lines()
        .find(|l| l.starts_with("actuator.valve_delay_s"))
        .unwrap_or_else(|| panic!("no row: {stdout}"));
    assert!(row.contains("%|"), "{row}");
    assert!(stdout.contains("(| at its box's edge:"), "{stdout}");
    // A fit inside its box says nothing of edges.
    let output = calibrate(
        dir.path(),
        "inside",
        "6",
        &["--param", "actuator.push_force_n"],
    );
    succeeded(&output);
    let (report, _, _) = results(dir.path(), "inside");
    assert_eq!(report["parameters"][0]["at_edge"], serde_json::json!(false));
    assert!(!String::from_utf8_lossy(&output.stdout).contains("at its box's edge"));
}

#[test]
fn a_bootstrap_that_searches_again_refits_from_the_calibration_s_start_not_its_estimate() {
    let dir = tempfile::tempdir().expect("dir");
    // A start 7.1 N below the force the fixture was recorded with, so that
    // six sets leave the search short of it and a polish round moves it.
    let config = dir.path().join("start.toml");
    std::fs::write(&config, "[actuator]\npush_force_n = 40.0\n").expect("config");
    let config = config.to_str().expect("utf-8");
    let run = |name: &str, polish: &str, refit: &[&str]| {
        let args = [
            &["--param", "actuator.push_force_n", "--config", config][..],
            &["--polish-rounds", polish, "--bootstrap", "2"][..],
            refit,
        ]
        .concat();
        succeeded(&calibrate(dir.path(), name, "6", &args));
        let (report, _, _) = results(dir.path(), name);
        let found = &report["parameters"][0];
        let refits: Vec<f64> = found["bootstrap"]
            .as_array()
            .unwrap_or_else(|| panic!("refits: {report}"))
            .iter()
            .map(|v| v.as_f64().expect("a value"))
            .collect();
        (
            report.clone(),
            found["estimate"].as_f64().expect("an estimate"),
            refits,
        )
    };
    let search = ["--bootstrap-search"];
    let local = ["--bootstrap-evaluations", "6"];
    let (searched, searched_estimate, searched_refits) = run("search", "0", &search);
    let (polished, polished_estimate, polished_refits) = run("search-polished", "1", &search);
    let (local_report, _, local_refits) = run("local", "0", &local);
    let (_, _, local_polished_refits) = run("local-polished", "1", &local);
    assert_eq!(searched["bootstrap_refit"], serde_json::json!("search"));
    assert_eq!(polished["bootstrap_refit"], serde_json::json!("search"));
    // The refits' sets counted apart from the search's (its 8, a
    // restart's least, and 3 for the standard errors): two refits from the
    // estimate of 8 sets each (6 asked, 8 the least), and two searches
    // from the start of the calibration's own restart of 8 and no
    // standard errors.
    assert_eq!(searched["evaluations"], 11, "{searched}");
    assert_eq!(local_report["bootstrap_evaluations"], 16, "{local_report}");
    assert_eq!(searched["bootstrap_evaluations"], 16, "{searched}");
    // The polish moved the estimate…
    assert_ne!(
        searched_estimate, polished_estimate,
        "{searched}\n{polished}"
    );
    // …and refits that search from the start (the same resamples, seeds
    // and search) did not follow it, where refits from the estimate did.
    assert_eq!(searched_refits.len(), 2);
    assert_eq!(searched_refits, polished_refits);
    assert_ne!(local_refits, local_polished_refits);
    // Refused: a refit without resamples, or one given both ways.
    for (args, says) in [
        (&["--bootstrap-search"][..], "give --bootstrap N"),
        (
            &[
                "--bootstrap",
                "2",
                "--bootstrap-search",
                "--bootstrap-evaluations",
                "6",
            ][..],
            "cannot be used with",
        ),
    ] {
        let output = calibrate(dir.path(), "refused", "1", args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_ne!(output.status.code(), Some(0), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(!dir.path().join("refused.toml").exists(), "{args:?}");
    }
}

#[test]
fn last_n_fits_the_record_s_last_n_trials_and_refuses_fewer_than_two() {
    let dir = tempfile::tempdir().expect("dir");
    succeeded(&calibrate(dir.path(), "all", "1", &[]));
    succeeded(&calibrate(dir.path(), "last", "1", &["--last", "4"]));
    let (all, _, _) = results(dir.path(), "all");
    let (last, _, _) = results(dir.path(), "last");
    let trials = |report: &serde_json::Value| -> Vec<(u64, f64)> {
        report_trials(report, |t| {
            (
                t["evaluation_id"].as_u64().expect("an id"),
                t["distance_m"].as_f64().expect("a distance"),
            )
        })
    };
    let (every, kept) = (trials(&all), trials(&last));
    assert!(every.len() > 4, "{every:?}");
    assert_eq!(kept, every[every.len() - 4..], "the last four, in order");
    assert_eq!(last["fitted_trials"], 4);
    let refused = calibrate(dir.path(), "one", "1", &["--last", "1"]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("--last N fits the last N trials"),
        "{stderr}"
    );
}

#[test]
fn a_track_window_on_a_record_without_a_track_warns_and_fits_as_without_it() {
    // The fixture is a simulation's record: no camera, no track, so the
    // window has nothing to cut and the search is the same, set for set.
    let dir = tempfile::tempdir().expect("dir");
    let fitted = ["--param", "actuator.push_force_n"];
    let windowed = calibrate(
        dir.path(),
        "windowed",
        "6",
        &[&fitted[..], &["--track-window", "1.5"][..]].concat(),
    );
    succeeded(&windowed);
    let stderr = String::from_utf8_lossy(&windowed.stderr);
    assert!(
        stderr.contains("warning: no trial of") && stderr.contains("--track-window 1.5"),
        "{stderr}"
    );
    let stdout = String::from_utf8_lossy(&windowed.stdout);
    assert!(
        stdout.contains("first 1.5 s fitted point by point"),
        "{stdout}"
    );
    succeeded(&calibrate(dir.path(), "whole", "6", &fitted));
    let (mut with_window, params, _) = results(dir.path(), "windowed");
    let (mut without, whole_params, _) = results(dir.path(), "whole");
    assert_eq!(with_window["track_window_s"], serde_json::json!(1.5));
    assert_eq!(without["track_window_s"], serde_json::Value::Null);
    assert_eq!(params, whole_params);
    for report in [&mut with_window, &mut without] {
        let object = report.as_object_mut().expect("an object");
        for key in ["seconds", "track_window_s"] {
            object.remove(key);
        }
    }
    assert_eq!(with_window, without);
}

#[test]
fn a_track_window_of_no_time_or_not_finite_is_refused() {
    let dir = tempfile::tempdir().expect("dir");
    for seconds in ["0", "-1", "NaN", "inf", "61"] {
        let output = calibrate(
            dir.path(),
            "bad",
            "1",
            &[&format!("--track-window={seconds}")],
        );
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{seconds}: {stderr}");
        assert!(stderr.contains("--track-window"), "{seconds}: {stderr}");
        assert!(!dir.path().join("bad.toml").exists(), "nothing written");
    }
}
