//! `evolve study --slurm` on a real single-node Slurm cluster (Debian's
//! slurmctld, slurmd and munge, which `scripts/test` installs), started by
//! this test in a temporary directory and torn down by process id: every
//! array task completes and the records equal the local study's; `status`
//! prints the `sbatch --array` line that reruns only a deleted run, and that
//! line, run as printed, brings it back; `scancel`'s SIGTERM stops a
//! bundled task cleanly, and its task submitted again finishes the runs as
//! an uninterrupted study does.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::study::STUDY;
use crate::support::{binary, message_list, succeeded};

/// A running cluster; dropped, its daemons are killed by process id.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
}

impl Cluster {
    fn start() -> Cluster {
        let dir = tempfile::tempdir().expect("temp dir");
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("slurm/start-cluster");
        let output = Command::new(&script)
            .arg(dir.path())
            .output()
            .expect("runs tests/slurm/start-cluster");
        let cluster = Cluster {
            conf: dir.path().join("slurm.conf"),
            dir,
        };
        assert!(
            output.status.success(),
            "the test cluster did not start (scripts/test installs slurmctld, slurmd, slurm-client and munge): {}\n{}",
            String::from_utf8_lossy(&output.stderr),
            cluster.logs()
        );
        cluster
    }

    /// A Slurm client command against this cluster.
    fn command(&self, program: &str) -> Command {
        let mut command = Command::new(program);
        command.env("SLURM_CONF", &self.conf);
        command
    }

    fn logs(&self) -> String {
        ["log/slurmctld.log", "log/slurmd.log"]
            .iter()
            .map(|log| {
                let text = std::fs::read_to_string(self.dir.path().join(log)).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(20).collect();
                format!(
                    "{log}:\n{}",
                    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Waits until `job` has left the queue (polling squeue: `sbatch
    /// --wait` backs off for tens of seconds).
    fn wait(&self, job: u64) {
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let queue = self
                .command("squeue")
                .args(["-h", "-j", &job.to_string(), "-o", "%i %T"])
                .output()
                .expect("squeue");
            if String::from_utf8_lossy(&queue.stdout).trim().is_empty() {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "job {job} still queued: {}\n{}",
                String::from_utf8_lossy(&queue.stdout),
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Each task of `job` as (its task id, its state, its exit code), from
    /// the controller (accounting is off; it keeps jobs for MinJobAge).
    fn tasks(&self, job: u64) -> Vec<(String, String, String)> {
        let output = self
            .command("scontrol")
            .args(["-o", "show", "job", &job.to_string()])
            .output()
            .expect("scontrol");
        succeeded(&output);
        let field = |line: &str, name: &str| {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(name))
                .unwrap_or("")
                .to_owned()
        };
        let mut tasks: Vec<_> = String::from_utf8_lossy(&output.stdout)
            .lines()
            .map(|line| {
                (
                    field(line, "ArrayTaskId="),
                    field(line, "JobState="),
                    field(line, "ExitCode="),
                )
            })
            .collect();
        tasks.sort();
        tasks
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let pids = std::fs::read_to_string(self.dir.path().join("pids")).unwrap_or_default();
        for pid in pids.lines().filter(|p| !p.trim().is_empty()) {
            let _ = Command::new("kill").args(["-TERM", pid.trim()]).status();
        }
        // slurmd and slurmctld end within a second of SIGTERM; what is left
        // then is killed.
        std::thread::sleep(Duration::from_millis(1000));
        for pid in pids.lines().filter(|p| !p.trim().is_empty()) {
            let _ = Command::new("kill")
                .args(["-KILL", pid.trim()])
                .stderr(Stdio::null())
                .status();
        }
    }
}

/// `evolve study` of `study` (its settings and runs) into `out`, with
/// `extra`, on the cluster's machine; asserts that it succeeded.
fn evolve_study(cluster: &Cluster, study: &[&str], out: &Path, extra: &[&str]) -> Output {
    let output = cluster
        .command(binary("evolve").to_str().expect("utf-8 path"))
        .arg("study")
        .args(study)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("runs");
    succeeded(&output);
    output
}

/// The job id `--submit` printed.
fn job_id(output: &Output) -> u64 {
    let stdout = String::from_utf8_lossy(&output.stdout);
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("submitted job array "))
        .and_then(|id| id.trim().parse().ok())
        .unwrap_or_else(|| panic!("no job id in: {stdout}"))
}

fn record(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("run-{seed}.mcap"))
}

fn status(cluster: &Cluster, dir: &Path) -> String {
    let output = cluster
        .command(binary("evolve").to_str().expect("utf-8 path"))
        .args(["study", "status"])
        .arg(dir)
        .output()
        .expect("runs");
    succeeded(&output);
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// Runs the `on Slurm: sbatch …` line of a status as printed; its job id.
fn rerun_as_printed(cluster: &Cluster, status: &str) -> u64 {
    let line = status
        .lines()
        .find_map(|l| l.strip_prefix("on Slurm: "))
        .unwrap_or_else(|| panic!("no sbatch line in: {status}"));
    let output = cluster
        .command("sh")
        .arg("-c")
        .arg(line.replacen("sbatch ", "sbatch --parsable ", 1))
        .output()
        .expect("sh");
    succeeded(&output);
    nonaped_evolve::slurm::parsable_job_id(&String::from_utf8_lossy(&output.stdout))
        .expect("a job id")
}

#[test]
fn a_study_on_slurm_equals_the_local_one_and_status_reruns_what_is_missing() {
    let cluster = Cluster::start();
    let dir = tempfile::tempdir().expect("temp dir");
    let local = dir.path().join("local");
    // The local study tests' study: 4 runs from seed 40.
    evolve_study(&cluster, &STUDY, &local, &["--jobs", "2"]);

    let on_slurm = dir.path().join("slurm");
    let submitted = evolve_study(
        &cluster,
        &STUDY,
        &on_slurm,
        &[
            "--slurm",
            "--submit",
            "--max-parallel",
            "2",
            "--then-analyze",
        ],
    );
    let job = job_id(&submitted);
    let stdout = String::from_utf8_lossy(&submitted.stdout);
    let analysis: u64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("submitted analysis job "))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|id| id.trim_end_matches(',').parse().ok())
        .unwrap_or_else(|| panic!("no analysis job in: {stdout}"));
    let script = std::fs::read_to_string(on_slurm.join("study.sbatch")).expect("script");
    assert!(script.contains("#SBATCH --array=0-3%2\n"), "{script}");
    cluster.wait(job);
    let tasks = cluster.tasks(job);
    assert_eq!(
        tasks,
        (0..4)
            .map(|t| (t.to_string(), "COMPLETED".into(), "0:0".into()))
            .collect::<Vec<_>>(),
        "{}",
        cluster.logs()
    );
    for seed in 40..44 {
        assert!(
            message_list(&record(&local, seed)) == message_list(&record(&on_slurm, seed)),
            "run-{seed}.mcap on Slurm differs from the local study's"
        );
    }
    assert!(status(&cluster, &on_slurm).contains("4 of 4 runs finished"));
    // The analysis ran after the array, on all four runs.
    cluster.wait(analysis);
    assert_eq!(
        cluster.tasks(analysis)[0].1,
        "COMPLETED",
        "{}",
        cluster.logs()
    );
    let findings: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(on_slurm.join("analysis/findings.json")).expect("findings"),
    )
    .expect("json");
    assert_eq!(findings["runs_analysed"], 4);
    assert!(on_slurm.join("analysis/fig5.png").is_file());

    // One record lost: status names it and the line that reruns it alone.
    std::fs::remove_file(record(&on_slurm, 42)).expect("removed");
    let listing = status(&cluster, &on_slurm);
    assert!(
        listing.contains("    2  seed 42          missing"),
        "{listing}"
    );
    assert!(
        listing.contains("3 of 4 runs finished, 0 interrupted, 1 missing"),
        "{listing}"
    );
    let expected = format!(
        "on Slurm: sbatch --array=2%2 {}",
        on_slurm.join("study.sbatch").display()
    );
    assert!(listing.contains(&expected), "{listing}");
    let again = rerun_as_printed(&cluster, &listing);
    cluster.wait(again);
    assert_eq!(
        cluster.tasks(again),
        vec![("2".to_string(), "COMPLETED".to_string(), "0:0".to_string())]
    );
    assert!(message_list(&record(&local, 42)) == message_list(&record(&on_slurm, 42)));
    assert!(status(&cluster, &on_slurm).contains("4 of 4 runs finished"));
}

#[test]
fn scancel_stops_a_bundled_task_cleanly_and_its_task_again_finishes_it() {
    let cluster = Cluster::start();
    let dir = tempfile::tempdir().expect("temp dir");
    let long = ["--generations", "12", "--runs", "2", "--base-seed", "7"];
    let out = dir.path().join("study");
    let study = |out: &Path, extra: &[&str]| {
        let settings = ["--population", "10", "--pairs", "3", "--shielded", "1"];
        evolve_study(&cluster, &[&settings[..], &long[..]].concat(), out, extra)
    };
    // Both runs in one task, one after the other.
    let job = job_id(&study(
        &out,
        &["--slurm", "--submit", "--runs-per-task", "2"],
    ));
    let log = out.join("logs").join(format!("slurm-{job}_0.log"));
    let deadline = Instant::now() + Duration::from_secs(120);
    while !std::fs::read_to_string(&log)
        .unwrap_or_default()
        .contains("generation 2/12")
    {
        assert!(
            Instant::now() < deadline,
            "the task never got going: {}",
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let cancel = cluster
        .command("scancel")
        .arg(job.to_string())
        .output()
        .expect("scancel");
    succeeded(&cancel);
    cluster.wait(job);
    let text = std::fs::read_to_string(&log).expect("log");
    assert!(
        text.contains("SIGTERM: stopped on request after"),
        "the run did not stop cleanly:\n{text}"
    );
    assert!(text.contains("resume with: sbatch --array=0 "), "{text}");
    let listing = status(&cluster, &out);
    assert!(
        listing.contains("    0  seed 7           interrupted"),
        "{listing}"
    );
    assert!(
        listing.contains("    1  seed 8           missing"),
        "{listing}"
    );
    assert!(listing.contains("on Slurm: sbatch --array=0 "), "{listing}");

    let again = rerun_as_printed(&cluster, &listing);
    cluster.wait(again);
    assert_eq!(cluster.tasks(again)[0].1, "COMPLETED", "{}", cluster.logs());
    let whole = dir.path().join("whole");
    study(&whole, &["--jobs", "2"]);
    for seed in [7, 8] {
        assert!(
            message_list(&record(&whole, seed)) == message_list(&record(&out, seed)),
            "run-{seed}.mcap stopped by scancel and resumed differs from the uninterrupted one"
        );
    }
}
