//! The `evolve` binary as a user meets it: bad input gets a one-line error
//! and a non-zero exit, never a panic or a file passed off as good.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod progress_json;

fn evolve(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_evolve"))
        .args(args)
        .output()
        .expect("evolve runs")
}

fn path_str(path: &Path) -> &str {
    path.to_str().expect("utf-8 temp path")
}

/// Exit code 0; else the failure with what the command said.
fn assert_success(output: &Output) {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Exit code 1 with exactly one `Error:` line that contains `needle`.
fn assert_one_line_error(output: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line expected: {stderr}");
    assert!(lines[0].starts_with("Error: "), "{stderr}");
    assert!(lines[0].contains(needle), "{needle:?} not in {stderr}");
}

/// A resume with nothing left to do: it says so and succeeds (a scheduler
/// that requeues a finished task resumes it blindly).
fn assert_nothing_to_do(output: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "stderr: {stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line expected: {stderr}");
    assert!(lines[0].starts_with("nothing to do: "), "{stderr}");
    assert!(lines[0].contains(needle), "{needle:?} not in {stderr}");
}

fn genome_file(dir: &Path, name: &str, json: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, json).expect("write genome");
    path
}

fn rows(init: u32, a: u32, b: u32) -> String {
    let row = |v: u32| format!("[{}]", vec![v.to_string(); 24].join(","));
    format!(
        r#"{{"init": {}, "switch_a": {}, "switch_b": {}}}"#,
        row(init),
        row(a),
        row(b)
    )
}

/// A run small enough for a CLI test: 4 genomes, one generation.
const TINY: [&str; 8] = [
    "--generations",
    "1",
    "--population",
    "4",
    "--pairs",
    "2",
    "--shielded",
    "1",
];

#[test]
fn help_explains_the_options() {
    let output = evolve(&["--help"]);
    assert!(output.status.success());
    let help = String::from_utf8_lossy(&output.stdout);
    for option in [
        "--record",
        "--seed",
        "--generations",
        "--threads",
        "--config",
        "--force",
        "replay",
        "best",
    ] {
        assert!(help.contains(option), "{option} missing from --help");
    }
}

#[test]
fn replayed_genome_is_the_best_of_its_record() {
    let dir = tempfile::tempdir().expect("temp dir");
    let json = rows(0, 7, 13);
    let genome = genome_file(dir.path(), "g.json", &json);
    let record = dir.path().join("replay.mcap");
    let output = evolve(&["replay", path_str(&genome), "--record", path_str(&record)]);
    assert_success(&output);
    assert!(String::from_utf8_lossy(&output.stdout).contains("fitness:"));
    let best = evolve(&["best", path_str(&record)]);
    assert!(best.status.success());
    let printed: serde_json::Value = serde_json::from_slice(&best.stdout).expect("JSON");
    let given: serde_json::Value = serde_json::from_str(&json).expect("JSON");
    assert_eq!(printed, given);

    // The poses' grid is the record's, not the trial's: the same fitness
    // either way, and /run says which.
    let exact = dir.path().join("exact.mcap");
    let exact_output = evolve(&[
        "replay",
        path_str(&genome),
        "--record",
        path_str(&exact),
        "--pose-grid-bits",
        "0",
    ]);
    assert_success(&exact_output);
    let fitness = |stdout: &[u8]| {
        String::from_utf8_lossy(stdout)
            .lines()
            .find(|l| l.starts_with("fitness:"))
            .map(str::to_owned)
    };
    assert!(fitness(&output.stdout).is_some());
    assert_eq!(fitness(&exact_output.stdout), fitness(&output.stdout));
    for (path, bits) in [(&record, 16), (&exact, 0)] {
        let recording =
            nonaped_schemas::Recording::read(path, nonaped_schemas::StreamOptions::SUMMARY)
                .expect("reads");
        assert_eq!(recording.run.pose_grid_bits, bits);
    }
    assert_one_line_error(
        &evolve(&[
            "replay",
            path_str(&genome),
            "--record",
            path_str(&exact),
            "--force",
            "--pose-grid-bits",
            "40",
        ]),
        "pose_grid_bits must be 0 (the simulation's values) or 8 to 30, not 40",
    );

    // A cut-off record still gives its best, with exit code 3 (data loss).
    let bytes = std::fs::read(&record).expect("read");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 100]).expect("write");
    let best = evolve(&["best", path_str(&cut)]);
    assert_eq!(
        best.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&best.stderr)
    );
    assert!(String::from_utf8_lossy(&best.stderr).contains("not finished"));
}

#[test]
fn bad_genomes_are_refused_with_what_is_wrong() {
    let dir = tempfile::tempdir().expect("temp dir");
    let record = dir.path().join("out.mcap");
    let cases = [
        (
            "short.json",
            r#"{"init": [0], "switch_a": [1], "switch_b": [9]}"#.to_owned(),
            "has 1 values, expected 24",
        ),
        (
            "period.json",
            rows(0, 100, 5),
            "cycle period 105 is outside [10, 100]",
        ),
        (
            "sum.json",
            {
                let mut json: serde_json::Value =
                    serde_json::from_str(&rows(0, 5, 15)).expect("json");
                json["switch_b"][3] = serde_json::json!(16);
                json.to_string()
            },
            "valve 4: a + b = 21",
        ),
        ("bits.json", rows(2, 5, 15), "must be 0 or 1"),
        ("notjson.json", "init = 3".to_owned(), "is not a genome"),
    ];
    for (name, json, needle) in cases {
        let genome = genome_file(dir.path(), name, &json);
        let output = evolve(&["replay", path_str(&genome), "--record", path_str(&record)]);
        assert_one_line_error(&output, needle);
        assert!(!record.exists(), "{name}: a record was left behind");
    }
    let output = evolve(&[
        "replay",
        "/nonexistent/genome.json",
        "--record",
        path_str(&record),
    ]);
    assert_one_line_error(&output, "cannot read /nonexistent/genome.json");
}

#[test]
fn bad_configs_are_refused_naming_the_key() {
    let dir = tempfile::tempdir().expect("temp dir");
    let record = dir.path().join("out.mcap");
    for (toml, needle) in [
        ("[contact]\nground_frict = 0.5\n", "ground_frict"),
        (
            "[actuator]\npush_force_n = -3.0\n",
            "actuator.push_force_n = -3",
        ),
        ("[solver]\nsubsteps = 0\n", "solver.substeps"),
        ("[[nonsense", "params.toml"),
    ] {
        let config = dir.path().join("params.toml");
        std::fs::write(&config, toml).expect("write");
        let mut args = vec!["--record", path_str(&record), "--config", path_str(&config)];
        args.extend(TINY);
        assert_one_line_error(&evolve(&args), needle);
        assert!(!record.exists());
    }
}

#[test]
fn bad_ga_sizes_and_paths_are_refused() {
    let dir = tempfile::tempdir().expect("temp dir");
    let record = dir.path().join("out.mcap");
    let record_arg = path_str(&record);
    assert_one_line_error(
        &evolve(&[
            "--record",
            record_arg,
            "--population",
            "5",
            "--shielded",
            "5",
        ]),
        "5 shielded genomes must be fewer than the population of 5",
    );
    assert_one_line_error(
        &evolve(&["--record", record_arg, "--crossover-probability", "1.5"]),
        "crossover probability 1.5",
    );
    assert_one_line_error(&evolve(&["--generations", "1"]), "missing --record");
    let unwritable = evolve(&[
        "--record",
        "/nonexistent-dir/run.mcap",
        "--generations",
        "1",
    ]);
    assert_one_line_error(&unwritable, "cannot create /nonexistent-dir/run.mcap");
    // Arguments clap refuses exit with 2.
    assert_eq!(
        evolve(&["--record", record_arg, "--generations", "0"])
            .status
            .code(),
        Some(2)
    );
    assert_eq!(evolve(&["--seed", "minus-one"]).status.code(), Some(2));
    assert_one_line_error(
        &evolve(&["--record", record_arg, "--pose-grid-bits", "31"]),
        "pose_grid_bits must be 0 (the simulation's values) or 8 to 30, not 31",
    );
    assert_one_line_error(
        &evolve(&["--resume", record_arg, "--pose-grid-bits", "12"]),
        "--pose-grid-bits cannot change with --resume",
    );
    assert!(!record.exists());
}

#[test]
fn an_existing_record_is_kept_unless_forced() {
    let dir = tempfile::tempdir().expect("temp dir");
    let record = dir.path().join("run.mcap");
    std::fs::write(&record, b"precious").expect("write");
    let mut args = vec!["--record", path_str(&record)];
    args.extend(TINY);
    assert_one_line_error(
        &evolve(&args),
        "already exists (pass --force to overwrite it)",
    );
    assert_eq!(std::fs::read(&record).expect("read"), b"precious");
    args.push("--force");
    let output = evolve(&args);
    assert_success(&output);
    let stdout = String::from_utf8_lossy(&output.stdout);
    for field in [
        "best fitness:",
        "best genome:",
        "record:",
        "evaluations:   4",
    ] {
        assert!(
            stdout.contains(field),
            "{field} missing from the summary:\n{stdout}"
        );
    }
    // Progress goes to stderr, one line per generation when not on a terminal.
    assert!(String::from_utf8_lossy(&output.stderr).contains("generation 1/1"));
}

#[test]
fn best_refuses_files_that_are_not_records() {
    let dir = tempfile::tempdir().expect("temp dir");
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "hello").expect("write");
    assert_one_line_error(&evolve(&["best", path_str(&text)]), "is not an MCAP file");
    assert_one_line_error(
        &evolve(&["best", "/nonexistent/run.mcap"]),
        "cannot open /nonexistent/run.mcap",
    );
}

#[test]
fn resume_goes_on_from_a_record_and_refuses_what_it_cannot_do() {
    let dir = tempfile::tempdir().expect("temp dir");
    let first = dir.path().join("first.mcap");
    let rest = dir.path().join("rest.mcap");
    let mut args = vec!["--record", path_str(&first)];
    args.extend(TINY);
    assert!(evolve(&args).status.success());
    let (first_arg, rest_arg) = (path_str(&first), path_str(&rest));
    assert_nothing_to_do(
        &evolve(&["--resume", first_arg, "--record", rest_arg]),
        "already ran all 1 generations; pass --generations N",
    );
    assert!(
        !rest.exists(),
        "nothing written when there is nothing to do"
    );
    // Seed, GA sizes and parameters come from the record.
    let conflict = evolve(&["--resume", first_arg, "--record", rest_arg, "--seed", "3"]);
    assert_eq!(conflict.status.code(), Some(2));
    assert!(!rest.exists());
    let output = evolve(&[
        "--resume",
        first_arg,
        "--record",
        rest_arg,
        "--generations",
        "2",
    ]);
    assert_success(&output);
    assert!(String::from_utf8_lossy(&output.stderr).contains("generation 2/2"));
    let best = evolve(&["best", rest_arg]);
    assert!(best.status.success());
    // The whole run went to the other record; the first is as it was, and
    // extends in place to the same run.
    assert_nothing_to_do(
        &evolve(&["--resume", first_arg, "--record", rest_arg]),
        "already ran all 1 generations; pass --generations N",
    );
    let in_place = evolve(&["--resume", first_arg, "--generations", "2"]);
    assert_success(&in_place);
    assert_eq!(evolve(&["best", first_arg]).stdout, best.stdout);
    let before = std::fs::read(first_arg).expect("the record");
    // What a resume killed during its copy leaves beside the record goes
    // with the next resume, whatever that one has to do.
    let stale = dir.path().join(".first.mcap.resuming");
    std::fs::write(&stale, &before[..before.len() / 3]).expect("a stale copy");
    let output = evolve(&["--resume", first_arg]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "{stderr}");
    assert!(
        stderr.contains("note: removed") && stderr.contains(".first.mcap.resuming"),
        "{stderr}"
    );
    assert!(
        stderr.contains("nothing to do: ") && stderr.contains("already ran all 2 generations"),
        "{stderr}"
    );
    assert!(!stale.exists());
    assert_nothing_to_do(
        &evolve(&["--resume", first_arg]),
        "already ran all 2 generations",
    );
    assert!(
        std::fs::read(first_arg).expect("the record") == before,
        "left as it was"
    );
}

#[test]
fn an_error_names_its_cause_once() {
    let output = evolve(&["best", "/nonexistent/run.mcap"]);
    assert_one_line_error(&output, "cannot open /nonexistent/run.mcap");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        stderr.matches("No such file or directory").count(),
        1,
        "{stderr}"
    );
}

#[test]
fn settings_are_written_read_back_and_recorded() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("run.toml");
    let flags = [
        "settings",
        "--seed",
        "9",
        "--generations",
        "2",
        "--population",
        "4",
        "--pairs",
        "2",
        "--shielded",
        "1",
    ];
    let printed = evolve(&[&flags[..], &["-o", path_str(&file)]].concat());
    assert_success(&printed);
    let text = std::fs::read_to_string(&file).expect("written");
    let settings = nonaped_evolve::settings::RunSettings::from_toml_str(&text).expect("valid");
    assert_eq!((settings.seed, settings.generations), (9, 2));
    assert_eq!(settings.ga.population_size, 4);
    assert_eq!(settings.ga.pairs_per_generation, 2);
    assert_eq!(
        settings.robot,
        nonaped_schemas::params::RobotParams::default()
    );
    // JSON too, the same settings.
    let json = evolve(&[&flags[..], &["--json"]].concat());
    let from_json = nonaped_evolve::settings::RunSettings::from_json_str(&String::from_utf8_lossy(
        &json.stdout,
    ))
    .expect("valid JSON");
    assert_eq!(from_json, settings);

    // A file and the flags it replaces do not mix.
    let record = dir.path().join("run.mcap");
    let conflict = evolve(&[
        "--settings",
        path_str(&file),
        "--record",
        path_str(&record),
        "--population",
        "6",
    ]);
    assert_eq!(conflict.status.code(), Some(2));
    // The record is made with the file's settings; --seed overrides it.
    let output = evolve(&[
        "--settings",
        path_str(&file),
        "--seed",
        "11",
        "--record",
        path_str(&record),
        "--threads",
        "1",
    ]);
    assert_success(&output);
    let recording =
        nonaped_schemas::Recording::read(&record, nonaped_schemas::StreamOptions::SUMMARY)
            .expect("reads");
    let recorded =
        nonaped_evolve::settings::RunSettings::from_run(&recording.run).expect("settings");
    assert_eq!(
        recorded,
        nonaped_evolve::settings::RunSettings {
            seed: 11,
            ..settings
        }
    );
    assert_eq!(recording.generations.len(), 2);

    // A bad file is refused, naming what is wrong.
    std::fs::write(&file, "seed = 1\n[ga]\npopulaton_size = 4\n").expect("write");
    let other = dir.path().join("other.mcap");
    assert_one_line_error(
        &evolve(&["--settings", path_str(&file), "--record", path_str(&other)]),
        "populaton_size",
    );
    assert!(!other.exists());
}

#[test]
fn a_killed_run_keeps_every_trial_it_finished() {
    let dir = tempfile::tempdir().expect("temp dir");
    let record = dir.path().join("killed.mcap");
    // One generation of 16 trials, one at a time.
    let mut child = Command::new(env!("CARGO_BIN_EXE_evolve"))
        .args([
            "--record",
            path_str(&record),
            "--generations",
            "1",
            "--population",
            "16",
        ])
        .args(["--pairs", "2", "--shielded", "1", "--threads", "1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("evolve starts");
    let on_disk = |path: &Path| {
        nonaped_schemas::Recording::read(path, nonaped_schemas::StreamOptions::SUMMARY)
            .map(|r| r.evaluations.len())
            .unwrap_or(0)
    };
    let start = std::time::Instant::now();
    while on_disk(&record) < 3 {
        assert!(
            child.try_wait().expect("status").is_none(),
            "the run ended before three trials were read back"
        );
        assert!(
            start.elapsed() < std::time::Duration::from_secs(120),
            "no trial on disk"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // SIGKILL: nothing of evolve's own runs after this.
    child.kill().expect("killed");
    child.wait().expect("reaped");
    let recording =
        nonaped_schemas::Recording::read(&record, nonaped_schemas::StreamOptions::STEPS)
            .expect("a killed record reads");
    assert!(matches!(
        recording.completion,
        nonaped_schemas::Completion::Truncated { .. }
    ));
    let ids: Vec<u64> = recording
        .evaluations
        .iter()
        .map(|e| e.evaluation.id)
        .collect();
    assert!(ids.len() >= 3 && ids.len() < 16, "{ids:?}");
    assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>());
    assert!(recording.evaluations.iter().all(|e| e.samples.len() == 210));
    assert!(
        recording.generations.is_empty(),
        "the generation never ended"
    );
    // Its best genome, with exit code 3: data lost.
    assert_eq!(evolve(&["best", path_str(&record)]).status.code(), Some(3));
}
