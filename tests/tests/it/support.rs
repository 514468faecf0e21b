//! Small runs written to temporary files through the library, as `evolve` does.

use std::path::{Path, PathBuf};
use std::process::Command;

use nonaped_evolve::run_loop::RunSummary;
use nonaped_evolve::session::record_sim_run;
use nonaped_evolve::settings::RunSettings;
use nonaped_schemas::contract::GaConfig;
use nonaped_schemas::{RawMessage, RecordReader};

/// A run small enough for a test: 8 genomes, 3 generations.
pub fn small_settings(seed: u64) -> RunSettings {
    RunSettings {
        seed,
        generations: 3,
        ga: GaConfig {
            population_size: 8,
            pairs_per_generation: 6,
            shielded: 2,
            ..GaConfig::default()
        },
        ..RunSettings::default()
    }
}

/// Runs `settings` on the default simulated robot on `threads` threads,
/// recording to `path`.
pub fn record_run(path: &Path, settings: &RunSettings, threads: usize) -> RunSummary {
    record_sim_run(path, settings, threads, false).expect("run recorded")
}

/// Every message of a record, in file order.
pub fn messages(path: &Path) -> Vec<RawMessage> {
    RecordReader::open(path)
        .expect("record opens")
        .collect::<Result<Vec<_>, _>>()
        .expect("record reads")
}

/// Every message of a record as (topic, log time, bytes), for comparing
/// records message by message.
pub fn message_list(path: &Path) -> Vec<(String, u64, Vec<u8>)> {
    messages(path)
        .iter()
        .map(|m| (m.topic().to_owned(), m.log_time_ns, m.data.to_vec()))
        .collect()
}

/// Where a chunk of a finished record lies and which topics it holds, from
/// the record's own chunk index (independent of our reader).
#[derive(Debug, Clone)]
pub struct ChunkSpan {
    pub start: u64,
    pub end: u64,
    pub topics: Vec<String>,
}

impl ChunkSpan {
    pub fn holds(&self, topic: &str) -> bool {
        self.topics.iter().any(|t| t == topic)
    }
}

/// The chunks of a finished record, in file order.
pub fn chunk_spans(bytes: &[u8]) -> Vec<ChunkSpan> {
    let summary = mcap::Summary::read(bytes)
        .expect("summary")
        .expect("indexed");
    summary
        .chunk_indexes
        .iter()
        .map(|c| ChunkSpan {
            start: c.chunk_start_offset,
            end: c.chunk_start_offset + c.chunk_length,
            topics: c
                .message_index_offsets
                .keys()
                .map(|id| summary.channels[id].topic.clone())
                .collect(),
        })
        .collect()
}

/// A binary of the workspace, built beside this test: the first call
/// builds the workspace's tests and binaries as scripts/test does (`cargo
/// test --workspace --all-targets --no-run`: the same features, so a no-op
/// after that build, where a plain `cargo build --bins` would resolve
/// features without the dev-dependencies and build them again), so that
/// `cargo test -p nonaped-tests` alone never runs binaries older than the
/// code.
pub fn binary(name: &str) -> PathBuf {
    static BUILT: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    let exe = std::env::current_exe().expect("the test's path");
    // target/<profile>/deps/it-…
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps");
    let built = BUILT.get_or_init(|| {
        let target = dir.parent().ok_or("no target directory")?;
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
        let status = Command::new(cargo)
            .args([
                "test",
                "--quiet",
                "--workspace",
                "--all-targets",
                "--no-run",
            ])
            .arg("--target-dir")
            .arg(target)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .status()
            .map_err(|err| format!("cannot run cargo: {err}"))?;
        if status.success() {
            Ok(())
        } else {
            Err(format!("cargo test --no-run failed ({status})"))
        }
    });
    if let Err(why) = built {
        panic!("the workspace's binaries: {why}");
    }
    let path = dir.join(name);
    assert!(path.exists(), "{} is not built", path.display());
    path
}

/// The Python interpreter with the official MCAP packages that
/// `scripts/test` sets up.
pub fn python() -> String {
    std::env::var("NONAPED_PYTHON").unwrap_or_else(|_| {
        panic!("NONAPED_PYTHON is not set: run the tests with scripts/test, which installs the Python MCAP reader")
    })
}

/// Asserts that a command succeeded, showing its output if not.
/// Each trial of a calibration report's `trials[]` (`evolve calibrate
/// --report`), as `pick` reads it.
pub fn report_trials<T>(
    report: &serde_json::Value,
    pick: impl Fn(&serde_json::Value) -> T,
) -> Vec<T> {
    report["trials"]
        .as_array()
        .unwrap_or_else(|| panic!("a report without trials: {report}"))
        .iter()
        .map(pick)
        .collect()
}

pub fn succeeded(output: &std::process::Output) {
    assert!(
        output.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        output.status.code(),
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Runs `tests/python/SCRIPT` with `args` in the interpreter `scripts/test`
/// sets up; asserts that it succeeded and returns what it printed.
pub fn python_script(script: &str, args: &[&std::ffi::OsStr]) -> Vec<u8> {
    let output = std::process::Command::new(python())
        .arg(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("python")
                .join(script),
        )
        .args(args)
        .output()
        .expect("python runs");
    assert!(
        output.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    output.stdout
}
