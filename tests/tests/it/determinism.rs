//! A seed reproduces a run bit for bit, whatever the number of threads.

use crate::fixture::FIXTURE;
use crate::support::{binary, messages, record_run, small_settings, succeeded};

fn payloads(path: &std::path::Path) -> Vec<(String, u64, Vec<u8>)> {
    messages(path)
        .into_iter()
        .map(|m| (m.topic().to_owned(), m.log_time_ns, m.data.to_vec()))
        .collect()
}

#[test]
fn same_seed_gives_byte_identical_messages_twice_and_with_one_or_two_threads() {
    let dir = tempfile::tempdir().expect("temp dir");
    let runs: Vec<Vec<(String, u64, Vec<u8>)>> = [(1usize, "a"), (1, "b"), (2, "c")]
        .iter()
        .map(|(threads, name)| {
            let path = dir.path().join(format!("{name}.mcap"));
            record_run(&path, &small_settings(42), *threads);
            payloads(&path)
        })
        .collect();
    assert!(runs[0].len() > 3 * 210 * 8, "{} messages", runs[0].len());
    assert!(runs[0] == runs[1], "two runs of one seed differ");
    assert!(runs[0] == runs[2], "one and two threads differ");
    let other = dir.path().join("other.mcap");
    record_run(&other, &small_settings(43), 2);
    assert!(
        payloads(&other) != runs[0],
        "another seed gives the same run"
    );
}

/// `evolve calibrate` of the committed fixture, fitting the push force
/// alone, with `--restarts` runs sharing `--evaluations` and one recheck:
/// its report.
fn calibration_report(
    dir: &std::path::Path,
    name: &str,
    restarts: &str,
    sets: &str,
) -> serde_json::Value {
    let report = dir.join(format!("{name}.json"));
    let output = std::process::Command::new(binary("evolve"))
        .arg("calibrate")
        .arg(FIXTURE)
        .arg("-o")
        .arg(dir.join(format!("{name}.toml")))
        .args(["--param", "actuator.push_force_n", "--replicas", "1"])
        .args(["--restarts", restarts, "--evaluations", sets, "--seed", "3"])
        .args(["--holdout-every", "0", "--threads", "2", "--rechecks", "1"])
        .arg("--report")
        .arg(&report)
        .output()
        .expect("evolve calibrate runs");
    succeeded(&output);
    serde_json::from_str(&std::fs::read_to_string(report).expect("the report")).expect("JSON")
}

#[test]
fn a_calibration_s_first_restart_is_the_same_search_however_many_restarts_follow() {
    let dir = tempfile::tempdir().expect("temp dir");
    let alone = calibration_report(dir.path(), "alone", "1", "4");
    let again = calibration_report(dir.path(), "again", "1", "4");
    let two = calibration_report(dir.path(), "two", "2", "8");
    let first = |report: &serde_json::Value| {
        (
            report["restart_losses"][0].as_f64().expect("a loss"),
            report["parameters"][0]["restarts"][0]
                .as_f64()
                .expect("a value"),
        )
    };
    // A seed reproduces a calibration (its time aside), and the first of
    // two restarts of 4 sets each (one CMA-ES generation of a parameter) is
    // the search of one restart of 4.
    let timeless = |mut report: serde_json::Value| {
        report["seconds"] = serde_json::Value::Null;
        report
    };
    assert_eq!(timeless(alone.clone()), timeless(again));
    assert_eq!(first(&alone), first(&two), "{alone}\n{two}");
    assert_eq!(two["restart_losses"].as_array().map(Vec::len), Some(2));
    // The best set tried is the better restart's, and the estimate the
    // candidate chosen.
    let loss = |of: &serde_json::Value| of.as_f64().expect("a loss");
    let better = loss(&two["restart_losses"][0]).min(loss(&two["restart_losses"][1]));
    let candidates = &two["choice"]["candidates"];
    assert_eq!(loss(&candidates[1]["searched_loss"]), better, "{two}");
    let chosen = &candidates[two["choice"]["chosen"].as_u64().expect("chosen") as usize];
    assert_eq!(two["search_loss"], chosen["searched_loss"], "{two}");
}
