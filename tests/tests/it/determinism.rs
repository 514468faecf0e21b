//! A seed reproduces a run bit for bit, whatever the number of threads.

use crate::support::{messages, record_run, small_settings};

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
