//! The official Python `mcap` reader with `mcap-protobuf-support` decodes
//! every message of every channel using only the embedded schemas.
//!
//! Needs the interpreter that `scripts/test` sets up in NONAPED_PYTHON.

use std::collections::BTreeMap;

use crate::support::{messages, python_script, record_run, small_settings};

#[test]
fn python_mcap_reader_decodes_every_message_with_the_embedded_schemas() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    record_run(&path, &small_settings(3), 2);
    let printed = python_script("decode_all.py", &[path.as_os_str()]);
    let report: serde_json::Value = serde_json::from_slice(&printed).expect("JSON report");

    let mut expected: BTreeMap<String, u64> = BTreeMap::new();
    for message in messages(&path) {
        *expected.entry(message.topic().to_owned()).or_default() += 1;
    }
    let counts: BTreeMap<String, u64> = report["counts"]
        .as_object()
        .expect("counts")
        .iter()
        .map(|(topic, n)| (topic.clone(), n.as_u64().expect("count")))
        .collect();
    assert_eq!(counts, expected);
    for topic in nonaped_schemas::contract::Topic::ALL
        .into_iter()
        .filter(|t| !t.hardware_only())
    {
        assert!(
            counts.contains_key(topic.name()),
            "{} missing",
            topic.name()
        );
        assert_eq!(report["schemas"][topic.name()], topic.schema_name());
    }
    assert_eq!(report["foot_contact_lengths"], serde_json::json!([9]));
    assert_eq!(report["extension_lengths"], serde_json::json!([12]));
    assert_eq!(report["transform_lengths"], serde_json::json!([27]));
    // The URDF: world and the 27 bodies; the points: nine feet, marker, centre of mass.
    assert_eq!(report["urdf_links"], serde_json::json!(28));
    assert_eq!(report["point_counts"], serde_json::json!([11]));

    let recording = nonaped_schemas::Recording::read(&path, Default::default()).expect("reads");
    let ours: Vec<f64> = recording
        .evaluations
        .iter()
        .map(|e| e.evaluation.fitness)
        .collect();
    let theirs: Vec<f64> = report["fitness"]
        .as_array()
        .expect("fitness")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    assert_eq!(ours, theirs);
    assert!(report["chunk_count"].as_u64().expect("chunks") > 8);
}
