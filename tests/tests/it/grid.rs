//! A record keeps its poses on the grid its `/run` declares (2⁻¹⁶ m by
//! default) and everything else exactly as a record of exact poses: the
//! grid changes what is kept, never what the run does.

use nonaped_evolve::settings::{RecordSettings, RunSettings};
use nonaped_schemas::contract::DEFAULT_POSE_GRID_BITS;

use crate::support::{message_list, python_script, record_run, small_settings};

/// The topics the grid touches: the poses, the points drawn from them, and
/// `/run`, which declares the grid.
const GRIDDED: [&str; 3] = ["/tf", "/robot/points", "/run"];

#[test]
fn a_default_record_keeps_poses_on_the_grid_and_all_else_as_an_exact_one() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (exact, grid) = (dir.path().join("exact.mcap"), dir.path().join("grid.mcap"));
    let settings = small_settings(5);
    assert_eq!(settings.record.pose_grid_bits, DEFAULT_POSE_GRID_BITS);
    record_run(&grid, &settings, 2);
    let exact_settings = RunSettings {
        record: RecordSettings { pose_grid_bits: 0 },
        ..settings
    };
    let exact_summary = record_run(&exact, &exact_settings, 2);

    // Valves, samples, genomes, evaluations, generations and checkpoints:
    // the same messages at the same times.
    let others = |path| {
        message_list(path)
            .into_iter()
            .filter(|(topic, _, _)| !GRIDDED.contains(&topic.as_str()))
            .collect::<Vec<_>>()
    };
    let exact_others = others(&exact);
    assert!(exact_others.iter().any(|(t, _, _)| t == "/sensors"));
    assert!(
        exact_others == others(&grid),
        "the grid changed another topic"
    );
    assert!(exact_summary.evaluations > 8);

    // Every pose value rounded by a second implementation (NumPy) of the
    // rule, read by the official reader.
    let bits = DEFAULT_POSE_GRID_BITS.to_string();
    let printed = python_script(
        "check_grid.py",
        &[exact.as_os_str(), grid.as_os_str(), bits.as_ref()],
    );
    let report: serde_json::Value = serde_json::from_slice(&printed).expect("JSON report");
    let number = |key: &str| report[key].as_f64().expect(key);
    assert_eq!(
        number("values") as u64,
        exact_summary.evaluations * 210 * 27 * 7
    );
    // Half-way values are common (an f32 near 0.3 m has 8 bits below 2^-17),
    // so the tie rule was exercised, not only assumed.
    assert!(number("ties") > 0.0, "{report}");
    let (t, r) = (2f64.powi(-16), 2f64.powi(-18));
    assert!(number("max_translation_error_m") <= t / 2.0, "{report}");
    assert!(number("max_translation_error_m") > t / 4.0, "{report}");
    assert!(number("max_rotation_error") <= r / 2.0, "{report}");
    assert!(number("max_norm_error") < 2.0 * r, "{report}");
}
