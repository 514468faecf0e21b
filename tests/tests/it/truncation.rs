//! A record whose writer was killed (simulated by copying a prefix of a
//! finished file) reads back with every evaluation completed before the cut.

use nonaped_schemas::contract::TRIAL_NS;
use nonaped_schemas::{Completion, Recording, StreamOptions};

use crate::support::{record_run, small_settings};

#[test]
fn a_prefix_of_a_record_yields_every_evaluation_before_the_cut() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    record_run(&path, &small_settings(9), 2);
    let bytes = std::fs::read(&path).expect("read");
    let full = Recording::read(&path, StreamOptions::STEPS).expect("reads");

    // Independently of our reader: the chunk index of the finished file
    // says where each chunk ends and the last log time it holds.
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("indexed");
    let chunks: Vec<(u64, u64)> = summary
        .chunk_indexes
        .iter()
        .map(|c| (c.chunk_start_offset + c.chunk_length, c.message_end_time))
        .collect();
    assert!(chunks.len() > 8, "one chunk per evaluation at least");

    for fraction in [0.15, 0.4, 0.63, 0.9, 0.999] {
        let cut = (bytes.len() as f64 * fraction) as usize;
        let cut_path = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&cut_path, &bytes[..cut]).expect("write prefix");
        let recovered =
            Recording::read(&cut_path, StreamOptions::STEPS).expect("reads a cut record");
        assert!(
            matches!(recovered.completion, Completion::Truncated { .. }),
            "cut at {cut}"
        );
        // Evaluations whose /evaluation message lies in a chunk ending before the cut.
        let last_time = chunks
            .iter()
            .filter(|(end, _)| *end as usize <= cut)
            .map(|(_, time)| *time)
            .max()
            .unwrap_or(0);
        let expected: Vec<u64> = full
            .evaluations
            .iter()
            .filter(|e| e.evaluation.id * TRIAL_NS <= last_time)
            .map(|e| e.evaluation.id)
            .collect();
        let got: Vec<u64> = recovered
            .evaluations
            .iter()
            .map(|e| e.evaluation.id)
            .collect();
        assert_eq!(got, expected, "cut at {cut} of {}", bytes.len());
        assert_eq!(&full.evaluations[..got.len()], &recovered.evaluations[..]);
        for evaluation in &recovered.evaluations {
            let steps = evaluation.samples.len();
            let commands = evaluation.commands.len();
            assert_eq!((steps, commands), (210, 210));
        }
    }
}

#[test]
fn a_file_that_is_not_mcap_is_refused_clearly() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("notes.mcap");
    std::fs::write(&path, b"just some text, not a record\n").expect("write");
    let err = Recording::read(&path, StreamOptions::SUMMARY).expect_err("text is refused");
    assert!(err.to_string().contains("not an MCAP file"), "{err}");
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").expect("write");
    let err = Recording::read(&empty, StreamOptions::SUMMARY).expect_err("empty is refused");
    assert!(err.to_string().contains("not an MCAP file"), "{err}");
}
