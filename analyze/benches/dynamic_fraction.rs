//! `dynamic-fraction` over a large record, as sensor samples and megabytes
//! per second, beside the time the official Python `mcap` reader with
//! `mcap-protobuf-support` takes just to decode the same file (measured in
//! the same run when NONAPED_PYTHON names an interpreter that has them, as
//! `scripts/test` sets up).
//!
//! NONAPED_PYTHON=$HOME/.cache/nonaped/venv/bin/python cargo bench -p nonaped-analyze --bench dynamic_fraction

use std::path::Path;
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nonaped_analyze::metrics::analyze_record;
use nonaped_evolve::session::record_sim_run;
use nonaped_evolve::settings::RunSettings;

const DECODE_ALL: &str = r#"
import sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
n = 0
with open(sys.argv[1], "rb") as f:
    for _ in make_reader(f, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()]).iter_decoded_messages():
        n += 1
print(n)
"#;

fn large_record(path: &Path, generations: u32) {
    let settings = RunSettings {
        seed: 1,
        generations,
        ..RunSettings::default()
    };
    record_sim_run(path, &settings, 2, true).expect("run recorded");
}

fn dynamic_fraction(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("large.mcap");
    // `cargo bench` passes --bench; under `cargo test` a small record keeps
    // the smoke run short.
    let bench_mode = std::env::args().any(|arg| arg == "--bench");
    large_record(&path, if bench_mode { 4 } else { 1 });
    let bytes = std::fs::metadata(&path).expect("size").len();
    let analysis = analyze_record(&path).expect("analyses");
    let samples: u64 = analysis
        .message_counts
        .get("/sensors")
        .copied()
        .unwrap_or(0);

    let mut group = c.benchmark_group("dynamic_fraction");
    group.sample_size(10);
    group.throughput(Throughput::Elements(samples));
    group.bench_function("sensor_samples", |b| {
        b.iter(|| analyze_record(&path).expect("analyses"))
    });
    group.throughput(Throughput::Bytes(bytes));
    group.bench_function("bytes", |b| {
        b.iter(|| analyze_record(&path).expect("analyses"))
    });
    group.finish();

    let started = Instant::now();
    let runs = 3;
    for _ in 0..runs {
        analyze_record(&path).expect("analyses");
    }
    let ours = started.elapsed().as_secs_f64() / f64::from(runs);
    println!(
        "record: {:.1} MB, {samples} sensor samples; analyze: {ours:.3} s ({:.0} samples/s, {:.1} MB/s)",
        bytes as f64 / 1e6,
        samples as f64 / ours,
        bytes as f64 / 1e6 / ours
    );
    match std::env::var("NONAPED_PYTHON") {
        Ok(python) if bench_mode => {
            let started = Instant::now();
            let output = std::process::Command::new(python)
                .args(["-c", DECODE_ALL])
                .arg(&path)
                .output()
                .expect("python runs");
            let theirs = started.elapsed().as_secs_f64();
            assert!(
                output.status.success(),
                "{}",
                String::from_utf8_lossy(&output.stderr)
            );
            println!(
                "python mcap + mcap-protobuf-support, decode only: {theirs:.3} s ({} messages); analyze is {:.1}x faster",
                String::from_utf8_lossy(&output.stdout).trim(),
                theirs / ours
            );
        }
        _ => println!(
            "NONAPED_PYTHON not set (or not `cargo bench`): the Python decode time was not measured"
        ),
    }
}

criterion_group!(benches, dynamic_fraction);
criterion_main!(benches);
