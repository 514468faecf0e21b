//! The reality gap measured: `evolve replay RUN.mcap` and `analyze compare`,
//! their numbers recomputed here from the records' messages as the `mcap`
//! crate reads them (not our reader) and by a rank correlation of our own.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use nonaped_schemas::proto;
use prost::Message;

use crate::support::{binary, record_run, small_settings, succeeded};

/// Per evaluation id: its genome id, the marker's displacement over the
/// gait (x, y) and the contact bits of its gait steps, decoded by hand.
struct Decoded {
    trials: BTreeMap<u64, (u64, [f64; 2], Vec<u16>)>,
}

fn decode(path: &Path) -> Decoded {
    let bytes = std::fs::read(path).expect("record");
    let mut contacts: BTreeMap<u64, Vec<u16>> = BTreeMap::new();
    let mut trials = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let message = message.expect("a message");
        match message.channel.topic.as_str() {
            "/sensors" => {
                let sample = proto::SensorSample::decode(&message.data[..]).expect("a sample");
                if sample.step >= 10 {
                    let bits = sample
                        .foot_contact
                        .iter()
                        .enumerate()
                        .fold(0u16, |b, (i, &c)| b | (u16::from(c) << i));
                    contacts.entry(sample.evaluation_id).or_default().push(bits);
                }
            }
            "/evaluation" => {
                let e = proto::Evaluation::decode(&message.data[..]).expect("an evaluation");
                let d = e.marker_displacement_m.expect("a displacement");
                let steps = contacts.remove(&e.id).unwrap_or_default();
                trials.insert(e.id, (e.genome_id, [d.x, d.y], steps));
            }
            _ => {}
        }
    }
    Decoded { trials }
}

/// Ranks from 1, ties given their mean rank.
fn ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut ranks = vec![0.0; values.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && values[order[j + 1]] == values[order[i]] {
            j += 1;
        }
        for k in i..=j {
            ranks[order[k]] = (i + j) as f64 / 2.0 + 1.0;
        }
        i = j + 1;
    }
    ranks
}

/// Pearson's correlation of the ranks.
fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

fn compare_json(a: &Path, b: &Path) -> serde_json::Value {
    let out = Command::new(binary("analyze"))
        .arg("compare")
        .args([a, b])
        .args(["--format", "json"])
        .output()
        .expect("analyze runs");
    succeeded(&out);
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn replay(source: &Path, config: Option<&Path>, out: &Path) {
    let mut command = Command::new(binary("evolve"));
    command.arg("replay").arg(source).arg("--record").arg(out);
    if let Some(config) = config {
        command.arg("--config").arg(config);
    }
    succeeded(&command.output().expect("evolve runs"));
}

fn dynamic_fractions(path: &Path) -> BTreeMap<u64, f64> {
    let out = Command::new(binary("analyze"))
        .arg("dynamic-fraction")
        .arg(path)
        .args(["--format", "json"])
        .output()
        .expect("analyze runs");
    succeeded(&out);
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).expect("JSON");
    rows.iter()
        .map(|r| {
            (
                r["evaluation_id"].as_u64().expect("id"),
                r["dynamic_fraction"].as_f64().expect("a fraction"),
            )
        })
        .collect()
}

#[test]
fn a_record_and_its_own_replay_show_no_gap_and_a_shorter_stroke_a_signed_one() {
    let dir = tempfile::tempdir().expect("dir");
    let run = dir.path().join("run.mcap");
    record_run(&run, &small_settings(11), 2);
    let same = dir.path().join("same.mcap");
    replay(&run, None, &same);
    let gap = compare_json(&run, &same);
    let rows = gap["genomes"].as_array().expect("rows");
    let decoded = decode(&run);
    assert_eq!(rows.len(), decoded.trials.len(), "every trial compared");
    assert_eq!(gap["only_first"], 0);
    assert_eq!(gap["only_second"], 0);
    for row in rows {
        assert_eq!(row["displacement_error_m"], 0.0, "{row}");
        assert_eq!(row["distance_difference_m"], 0.0, "{row}");
        assert_eq!(row["contact_agreement"], 1.0, "{row}");
        assert_eq!(row["dynamic_fraction_difference"], 0.0, "{row}");
        assert_eq!(row["fitness_a"], row["fitness_b"], "{row}");
    }
    assert_eq!(gap["rank_correlation"], 1.0);
    assert_eq!(gap["mean_displacement_error_m"], 0.0);
    assert_eq!(gap["measure"], "over the gait (steps 9 to 209)");

    // Pistons of half the stroke: the robot goes less far, and the gap
    // says so with its sign (second less first).
    let short = dir.path().join("short.toml");
    std::fs::write(&short, "[actuator]\nstroke_m = 0.05\n").expect("toml");
    let shorter = dir.path().join("shorter.mcap");
    replay(&run, Some(&short), &shorter);
    let gap = compare_json(&run, &shorter);
    let theirs = decode(&shorter);
    let (df_a, df_b) = (dynamic_fractions(&run), dynamic_fractions(&shorter));
    let mut errors = Vec::new();
    let mut differences = Vec::new();
    let (mut fit_a, mut fit_b) = (Vec::new(), Vec::new());
    for row in gap["genomes"].as_array().expect("rows") {
        let id = row["evaluation_id"].as_u64().expect("id");
        let (genome, a, steps_a) = &decoded.trials[&id];
        let (genome_b, b, steps_b) = &theirs.trials[&id];
        assert_eq!(genome, genome_b);
        assert_eq!(row["genome_id"].as_u64(), Some(*genome));
        let error = (b[0] - a[0]).hypot(b[1] - a[1]);
        let difference = b[0].hypot(b[1]) - a[0].hypot(a[1]);
        let close = |key: &str, expected: f64| {
            let got = row[key].as_f64().unwrap_or(f64::NAN);
            assert!(
                (got - expected).abs() < 1e-9,
                "{key} of {id}: {got} against {expected}"
            );
        };
        close("displacement_error_m", error);
        close("distance_difference_m", difference);
        let angle = (a[0] * b[1] - a[1] * b[0]).atan2(a[0] * b[0] + a[1] * b[1]);
        close("direction_error_deg", angle.to_degrees());
        // All nine feet are sensed in simulation: the mean over feet of
        // each foot's share of agreeing steps is the share of agreeing
        // (step, foot) readings.
        assert_eq!(steps_a.len(), 200);
        let agree: u32 = steps_a
            .iter()
            .zip(steps_b)
            .map(|(x, y)| 9 - ((x ^ y) & 0x1ff).count_ones())
            .sum();
        close("contact_agreement", f64::from(agree) / 1800.0);
        close("dynamic_fraction_difference", df_b[&id] - df_a[&id]);
        errors.push(error);
        differences.push(difference);
        fit_a.push(row["fitness_a"].as_f64().expect("fitness"));
        fit_b.push(row["fitness_b"].as_f64().expect("fitness"));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let overall = |key: &str| gap[key].as_f64().expect("a number");
    assert!((overall("mean_displacement_error_m") - mean(&errors)).abs() < 1e-9);
    assert!((overall("mean_distance_difference_m") - mean(&differences)).abs() < 1e-9);
    assert!((overall("rank_correlation") - spearman(&fit_a, &fit_b)).abs() < 1e-9);
    assert!(overall("mean_displacement_error_m") > 0.01, "{gap}");
    assert!(
        overall("mean_distance_difference_m") < 0.0,
        "half the stroke goes less far: {gap}"
    );
}

#[test]
fn records_of_other_genomes_are_refused() {
    let dir = tempfile::tempdir().expect("dir");
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    record_run(&a, &small_settings(1), 2);
    record_run(&b, &small_settings(2), 2);
    let out = Command::new(binary("analyze"))
        .arg("compare")
        .args([&a, &b])
        .output()
        .expect("analyze runs");
    assert!(!out.status.success());
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("not a replay of the same trials"), "{said}");
}
