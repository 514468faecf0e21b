//! `analyze study` on a small real study (three finished runs, one not, then
//! that one under way):
//! every number of its table and findings recomputed here from the raw
//! records by a second computation (ranks by counting, fractions by
//! enumeration), and its files read back (Parquet by pyarrow).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use nonaped_evolve::manifest::Manifest;
use nonaped_evolve::session::record_sim_run;
use nonaped_evolve::settings::RunSettings;
use nonaped_schemas::study_dir::StudyDir;
use nonaped_schemas::{RecordReader, proto};
use prost::Message;

use super::{analyze, assert_success, fractions_by_enumeration, python, s, small_settings};

/// One gait as the raw record says, with its fractions by enumeration.
#[derive(Debug, Clone)]
struct Gait {
    id: u64,
    genome_id: u64,
    generation: u32,
    fitness: f64,
    ok: bool,
    cycle_period: u32,
    dynamic_fraction: f64,
    support: f64,
}

/// A run's gaits, generations and wall time, decoded here.
fn read_run(path: &Path) -> (Vec<Gait>, usize, f64) {
    let mut cycle_periods = BTreeMap::new();
    let mut evaluations = Vec::new();
    let mut generations = 0;
    for message in RecordReader::open(path).expect("opens") {
        let message = message.expect("reads");
        match message.topic() {
            "/genome" => {
                let genome = proto::Genome::decode(message.data).expect("genome");
                cycle_periods.insert(genome.id, genome.cycle_period);
            }
            "/evaluation" => {
                evaluations.push(proto::Evaluation::decode(message.data).expect("evaluation"))
            }
            "/generation" => generations += 1,
            _ => {}
        }
    }
    let fractions = fractions_by_enumeration(path);
    let gaits = evaluations
        .iter()
        .map(|e| {
            let (steps, unstable, outside) = fractions[&e.id];
            assert_eq!(steps, 200);
            Gait {
                id: e.id,
                genome_id: e.genome_id,
                generation: e.generation,
                fitness: e.fitness,
                ok: e.status() == proto::EvaluationStatus::Ok,
                cycle_period: cycle_periods[&e.genome_id],
                dynamic_fraction: f64::from(unstable) / 200.0,
                support: f64::from(outside) / 200.0,
            }
        })
        .collect();
    // The wall time from the record's metadata, by the mcap crate.
    let bytes = std::fs::read(path).expect("read");
    let mut wall_time_s = f64::NAN;
    for record in mcap::read::LinearReader::new(&bytes).expect("mcap") {
        if let mcap::records::Record::Metadata(m) = record.expect("record")
            && m.name == "nonaped.timing"
        {
            wall_time_s = m.metadata["wall_time_s"].parse().expect("number");
        }
    }
    (gaits, generations, wall_time_s)
}

/// Spearman's rho with each rank counted: values below, plus half of the
/// ties around it (a different route from sorting).
fn spearman_by_counting(pairs: &[(f64, f64)]) -> Option<f64> {
    if pairs.len() < 3 {
        return None;
    }
    let rank = |values: &[f64], v: f64| {
        let below = values.iter().filter(|&&x| x < v).count() as f64;
        let equal = values.iter().filter(|&&x| x == v).count() as f64;
        below + (equal + 1.0) / 2.0
    };
    let xs: Vec<f64> = pairs.iter().map(|p| p.0).collect();
    let ys: Vec<f64> = pairs.iter().map(|p| p.1).collect();
    let rx: Vec<f64> = xs.iter().map(|&x| rank(&xs, x)).collect();
    let ry: Vec<f64> = ys.iter().map(|&y| rank(&ys, y)).collect();
    let n = pairs.len() as f64;
    // Ranks 1..n always average (n + 1) / 2.
    let mean = (n + 1.0) / 2.0;
    let cov: f64 = rx
        .iter()
        .zip(&ry)
        .map(|(a, b)| (a - mean) * (b - mean))
        .sum();
    let vx: f64 = rx.iter().map(|a| (a - mean).powi(2)).sum();
    let vy: f64 = ry.iter().map(|b| (b - mean).powi(2)).sum();
    (vx > 0.0 && vy > 0.0).then(|| cov / (vx * vy).sqrt())
}

fn close(a: Option<f64>, b: Option<f64>, what: &str) {
    match (a, b) {
        (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{what}: {a} against {b}"),
        (a, b) => assert_eq!(a.is_some(), b.is_some(), "{what}: {a:?} against {b:?}"),
    }
}

fn number(value: &serde_json::Value) -> Option<f64> {
    value.as_f64()
}

#[test]
fn analyze_study_numbers_match_a_second_computation_from_the_records() {
    let dir = tempfile::tempdir().expect("dir");
    let study = dir.path().join("study");
    // The manifest gives each run its seed, from 20.
    let manifest = Manifest::new(&small_settings(1), 4, 20).expect("manifest");
    manifest
        .write_or_check(&StudyDir::new(&study))
        .expect("written");
    // Runs 0, 1 and 3 finished; run 2 (seed 22) not.
    let started = std::time::Instant::now();
    for index in [0, 1, 3] {
        let run = manifest.run_settings(index).expect("settings");
        record_sim_run(&StudyDir::new(&study).run(run.seed), &run, 2, false).expect("recorded");
    }
    let elapsed_s = started.elapsed().as_secs_f64();

    let out = dir.path().join("analysis");
    let output = analyze(&["study", s(&study), "--format", "json", "--out", s(&out)]);
    assert_success(&output);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("1 of 4 runs are not finished"), "{stderr}");
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).expect("json rows");
    assert_eq!(rows.len(), 3);

    let mut all: Vec<(u64, Gait)> = Vec::new();
    for (row, seed) in rows.iter().zip([20u64, 21, 23]) {
        let (gaits, generations, wall_time_s) = read_run(&StudyDir::new(&study).run(seed));
        // The fittest completed gait; on a tie the first evaluated.
        let mut best: Option<&Gait> = None;
        for gait in gaits.iter().filter(|g| g.ok) {
            if best.is_none_or(|b| gait.fitness > b.fitness) {
                best = Some(gait);
            }
        }
        let best = best.expect("a completed gait");
        assert_eq!(row["seed"], seed);
        assert_eq!(row["best_fitness"].as_f64(), Some(best.fitness));
        assert_eq!(row["best_generation"], best.generation);
        assert_eq!(row["best_evaluation_id"], best.id);
        assert_eq!(row["best_genome_id"], best.genome_id);
        assert_eq!(row["cycle_period"], best.cycle_period);
        close(
            number(&row["dynamic_fraction"]),
            Some(best.dynamic_fraction),
            "fraction",
        );
        close(
            number(&row["dynamic_fraction_support"]),
            Some(best.support),
            "support",
        );
        // 200 gait steps of 25 ms: 5 s.
        close(
            number(&row["speed_cm_s"]),
            Some(best.fitness * 100.0 / 5.0),
            "speed",
        );
        assert_eq!(row["evaluations"], gaits.len());
        assert_eq!(row["generations"], generations);
        assert_eq!(generations, 3);
        let wall = row["wall_time_s"].as_f64().expect("wall time");
        assert!(
            (wall - wall_time_s).abs() < 1e-9,
            "{wall} against {wall_time_s}"
        );
        assert!(wall > 0.0 && wall <= elapsed_s, "{wall} s of {elapsed_s} s");
        all.extend(gaits.into_iter().filter(|g| g.ok).map(|g| (seed, g)));
    }

    let findings: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("findings.json")).expect("findings.json"),
    )
    .expect("json");
    assert_eq!(findings["runs"], 4);
    assert_eq!(findings["runs_analysed"], 3);
    assert_eq!(findings["runs_not_finished"], serde_json::json!([22]));
    assert_eq!(findings["gaits"], all.len());
    let best = all
        .iter()
        .map(|(_, g)| g.fitness)
        .fold(f64::NEG_INFINITY, f64::max);
    close(number(&findings["best_fitness"]), Some(best), "best");
    let threshold = 0.5 * best;
    close(
        number(&findings["fit_threshold"]),
        Some(threshold),
        "threshold",
    );
    let (fit, rest): (Vec<&Gait>, Vec<&Gait>) = all
        .iter()
        .map(|(_, g)| g)
        .partition(|g| g.fitness >= threshold);
    assert!(!fit.is_empty() && !rest.is_empty());
    assert_eq!(findings["fit_gaits"], fit.len());
    let pairs = |gaits: &[&Gait], value: fn(&Gait) -> f64| -> Vec<(f64, f64)> {
        gaits.iter().map(|g| (g.fitness, value(g))).collect()
    };
    for (key, gaits, value) in [
        (
            "correlation_fit",
            &fit,
            (|g: &Gait| g.dynamic_fraction) as fn(&Gait) -> f64,
        ),
        ("correlation_rest", &rest, |g: &Gait| g.dynamic_fraction),
        ("correlation_support_fit", &fit, |g: &Gait| g.support),
        ("correlation_support_rest", &rest, |g: &Gait| g.support),
    ] {
        let pairs = pairs(gaits, value);
        assert_eq!(findings[key]["gaits"], pairs.len(), "{key}");
        close(
            number(&findings[key]["rho"]),
            spearman_by_counting(&pairs),
            key,
        );
    }
    // The fit gaits' cycle periods: quartiles as numpy's default computes
    // them, by Python's numpy on the numbers decoded here.
    let periods: Vec<u32> = fit.iter().map(|g| g.cycle_period).collect();
    let script = format!(
        "import numpy, json; p = numpy.array({periods:?}, dtype=float); \
         print(json.dumps([p.min(), *numpy.quantile(p, [0.25, 0.5, 0.75]), p.max(), len(set(p.tolist()))]))"
    );
    let numpy = Command::new(python())
        .args(["-c", &script])
        .output()
        .expect("python");
    assert_success(&numpy);
    let expected: Vec<f64> = serde_json::from_slice(&numpy.stdout).expect("json");
    let spread = &findings["cycle_period_fit"];
    for (key, value) in ["min", "q1", "median", "q3", "max"].iter().zip(&expected) {
        close(number(&spread[key]), Some(*value), key);
    }
    assert_eq!(spread["distinct"].as_f64(), Some(expected[5]));
    assert_eq!(spread["gaits"], fit.len());
    // Fig. 5b's finding over every gait, by scipy on the numbers decoded
    // here: the rank correlation of fitness and dynamic fraction, and the
    // fit gaits' dynamic fractions against the rest's (Mann–Whitney U,
    // two-sided, normal approximation with the continuity correction).
    let fitness: Vec<f64> = all.iter().map(|(_, g)| g.fitness).collect();
    let fractions: Vec<f64> = all.iter().map(|(_, g)| g.dynamic_fraction).collect();
    let fit_fractions: Vec<f64> = fit.iter().map(|g| g.dynamic_fraction).collect();
    let rest_fractions: Vec<f64> = rest.iter().map(|g| g.dynamic_fraction).collect();
    let script = format!(
        "import json, scipy.stats as st; \
         r = st.spearmanr({fitness:?}, {fractions:?}).statistic; \
         t = st.mannwhitneyu({fit_fractions:?}, {rest_fractions:?}, alternative='two-sided', method='asymptotic', use_continuity=True); \
         print(json.dumps([float(r), float(t.statistic), float(t.pvalue)]))"
    );
    let scipy = Command::new(python())
        .args(["-c", &script])
        .output()
        .expect("python");
    assert_success(&scipy);
    let expected: Vec<f64> = serde_json::from_slice(&scipy.stdout).expect("json");
    assert_eq!(findings["correlation_all"]["gaits"], all.len());
    close(
        number(&findings["correlation_all"]["rho"]),
        Some(expected[0]),
        "overall rho",
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert_eq!(findings["dynamic_fraction_fit"]["gaits"], fit.len());
    close(
        number(&findings["dynamic_fraction_fit"]["mean"]),
        Some(mean(&fit_fractions)),
        "fit mean",
    );
    assert_eq!(findings["dynamic_fraction_rest"]["gaits"], rest.len());
    close(
        number(&findings["dynamic_fraction_rest"]["mean"]),
        Some(mean(&rest_fractions)),
        "rest mean",
    );
    let test = &findings["dynamic_fraction_rank_sum"];
    close(number(&test["u"]), Some(expected[1]), "U");
    let p = number(&test["p"]).expect("p");
    assert!(
        (p - expected[2]).abs() <= 1e-6 * expected[2].max(1e-300) + 1e-12,
        "p {p} against scipy's {}",
        expected[2]
    );
    // The best speed, and beside the paper's 28 cm/s.
    let (seed, fastest) = all
        .iter()
        .fold(None::<&(u64, Gait)>, |b, g| match b {
            Some(b) if b.1.fitness >= g.1.fitness => Some(b),
            _ => Some(g),
        })
        .expect("a gait");
    let speed = &findings["best_speed"];
    assert_eq!(speed["seed"], *seed);
    assert_eq!(speed["evaluation_id"], fastest.id);
    close(
        number(&speed["speed_cm_s"]),
        Some(fastest.fitness * 20.0),
        "speed",
    );
    close(
        number(&speed["of_paper_hardware_gait"]),
        Some(fastest.fitness * 20.0 / 28.0),
        "ratio",
    );

    // The files: Parquet through pyarrow, the same rows as the JSON; the
    // CSV's lines; Fig. 5 a PNG of its size.
    let check = Command::new(python())
        .args([
            "-c",
            "import sys, pyarrow.parquet as pq; r = pq.read_table(sys.argv[1]); g = pq.read_table(sys.argv[2]); print(r.num_rows, g.num_rows, r.column('best_fitness').to_pylist())",
            s(&out.join("runs.parquet")),
            s(&out.join("gaits.parquet")),
        ])
        .output()
        .expect("python");
    assert_success(&check);
    let fitnesses: Vec<String> = rows
        .iter()
        .map(|r| format!("{}", r["best_fitness"]))
        .collect();
    let expected = format!("3 {} [{}]", all.len(), fitnesses.join(", "));
    assert_eq!(String::from_utf8_lossy(&check.stdout).trim(), expected);
    let csv = std::fs::read_to_string(out.join("runs.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 4);
    let image = image::open(out.join("fig5.png")).expect("PNG decodes");
    assert_eq!((image.width(), image.height()), (1400, 600));

    // Run 2 under way: its partial record, cut where a writer would have got
    // to. Left out by default, read as far as written with --unfinished,
    // and not data loss.
    let run = manifest.run_settings(2).expect("settings");
    let whole = dir.path().join("whole-22.mcap");
    record_sim_run(&whole, &run, 2, false).expect("recorded");
    let bytes = std::fs::read(&whole).expect("read");
    let partial = study.join("run-22.mcap.partial");
    std::fs::write(&partial, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let so_far =
        nonaped_schemas::Recording::read(&partial, nonaped_schemas::StreamOptions::SUMMARY)
            .expect("reads")
            .evaluations
            .len();
    assert!(so_far > 0);
    let output = analyze(&["study", s(&study), "--format", "json", "--unfinished"]);
    assert_success(&output);
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).expect("json rows");
    assert_eq!(rows.len(), 4);
    let row = rows.iter().find(|r| r["seed"] == 22).expect("run 2's row");
    assert_eq!(row["finished"], false);
    assert_eq!(row["evaluations"], so_far);
    assert!(
        rows.iter()
            .filter(|r| r["seed"] != 22)
            .all(|r| r["finished"] == true)
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("not finished, read as far as written: seeds 22"),
        "{stderr}"
    );
    assert!(!stderr.contains("warning"), "{stderr}");

    // The terminal form states the rule for fit gaits and the paper's speed.
    let table = analyze(&["study", s(&study)]);
    assert_success(&table);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(
        text.contains("fitness at least 0.5 of the study's best"),
        "{text}"
    );
    assert!(text.contains("the paper's 28 cm/s hardware gait"), "{text}");
}

#[test]
fn analyze_study_refuses_what_is_not_a_study_and_one_with_nothing_finished() {
    let dir = tempfile::tempdir().expect("dir");
    let none = analyze(&["study", s(dir.path())]);
    assert_eq!(none.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&none.stderr).contains("study.toml"));
    let manifest = Manifest::new(&RunSettings::default(), 2, 1).expect("manifest");
    manifest
        .write_or_check(&StudyDir::new(dir.path()))
        .expect("written");
    let empty = analyze(&["study", s(dir.path())]);
    assert_eq!(empty.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&empty.stderr);
    assert!(stderr.contains("no run of the study"), "{stderr}");
    std::fs::write(dir.path().join("study.toml"), "seeds = \"many\"").expect("write");
    let bad = analyze(&["study", s(dir.path())]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("is not a study manifest"));
}
