//! `evolve study` on local processes: the manifest's seeds, one finished
//! record each; a study killed half-way (every process of it, SIGKILL) and
//! run again redoes no finished run and ends as the uninterrupted study;
//! SIGTERM stops it cleanly; a directory of another study is refused; a job
//! array a person edited is kept, and what it says is what status reads.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::{binary, message_list, succeeded};

pub(crate) const STUDY: [&str; 12] = [
    "--runs",
    "4",
    "--generations",
    "3",
    "--population",
    "6",
    "--pairs",
    "3",
    "--shielded",
    "1",
    "--base-seed",
    "40",
];

fn study(out: &Path) -> Command {
    let mut command = Command::new(binary("evolve"));
    command
        .arg("study")
        .args(STUDY)
        .args(["--jobs", "2", "--out"])
        .arg(out);
    command
}

/// What `evolve study status` prints of `dir`; it succeeds.
fn status(dir: &Path) -> String {
    let output = Command::new(binary("evolve"))
        .args(["study", "status"])
        .arg(dir)
        .output()
        .expect("runs");
    succeeded(&output);
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn records(dir: &Path) -> Vec<PathBuf> {
    (40..44)
        .map(|seed| dir.join(format!("run-{seed}.mcap")))
        .collect()
}

/// Waits until `dir` holds `n` finished records.
fn wait_for_finished(dir: &Path, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while records(dir).iter().filter(|p| p.exists()).count() < n {
        assert!(
            Instant::now() < deadline,
            "the study never finished {n} runs"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_study_killed_half_way_redoes_no_finished_run_and_ends_as_the_whole_study() {
    let dir = tempfile::tempdir().expect("temp dir");
    let whole = dir.path().join("whole");
    succeeded(&study(&whole).output().expect("runs"));
    let manifest = std::fs::read_to_string(whole.join("study.toml")).expect("manifest");
    assert!(manifest.contains("seeds = [40, 41, 42, 43]"), "{manifest}");
    for path in records(&whole) {
        assert!(path.exists(), "{}", path.display());
    }

    // Every process of the study killed once two runs are finished.
    let cut = dir.path().join("cut");
    let mut child = study(&cut)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .expect("starts");
    wait_for_finished(&cut, 2);
    let group = format!("-{}", child.id());
    assert!(
        Command::new("kill")
            .args(["-KILL", "--", &group])
            .status()
            .expect("kill")
            .success()
    );
    child.wait().expect("waits");
    let kept: Vec<(PathBuf, std::time::SystemTime)> = records(&cut)
        .into_iter()
        .filter(|p| p.exists())
        .map(|p| {
            let modified = p.metadata().and_then(|m| m.modified()).expect("mtime");
            (p, modified)
        })
        .collect();
    assert!(kept.len() >= 2 && kept.len() < 4, "{} finished", kept.len());
    let listing = status(&cut);
    assert!(
        listing.contains(&format!("{} of 4 runs finished", kept.len())),
        "{listing}"
    );

    // The same command again: the finished runs are left as they are.
    let again = study(&cut).output().expect("runs");
    succeeded(&again);
    for (path, modified) in &kept {
        let now = path.metadata().and_then(|m| m.modified()).expect("mtime");
        assert_eq!(&now, modified, "{} was redone", path.display());
    }
    for (a, b) in records(&whole).iter().zip(records(&cut)) {
        assert!(
            message_list(a) == message_list(&b),
            "{} differs from the uninterrupted study's",
            b.display()
        );
    }
    assert!(!cut.read_dir().expect("dir").any(|e| {
        e.expect("entry")
            .file_name()
            .to_string_lossy()
            .ends_with(".partial")
    }));

    // Another study in the same directory is refused, naming why.
    let other = Command::new(binary("evolve"))
        .arg("study")
        .args(["--runs", "5", "--generations", "3", "--out"])
        .arg(&cut)
        .output()
        .expect("runs");
    assert_eq!(other.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&other.stderr);
    assert!(stderr.contains("holds another study"), "{stderr}");
    assert!(
        stderr.contains("4 runs from 40 there, 5 runs from 1 here"),
        "{stderr}"
    );
}

#[test]
fn sigterm_stops_a_study_cleanly_and_resume_finishes_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("study");
    let child = study(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starts");
    // Once a run is under way.
    let deadline = Instant::now() + Duration::from_secs(60);
    while !out.join("run-40.mcap.partial").exists() && !out.join("run-40.mcap").exists() {
        assert!(Instant::now() < deadline, "no run started");
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .expect("kill")
            .success()
    );
    let output = child.wait_with_output().expect("waits");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(143), "{stderr}");
    assert!(
        stderr.contains("resume with: evolve study resume"),
        "{stderr}"
    );
    let resumed = Command::new(binary("evolve"))
        .args(["study", "resume"])
        .arg(&out)
        .output()
        .expect("runs");
    succeeded(&resumed);
    for path in records(&out) {
        assert!(path.exists(), "{}", path.display());
    }
}

#[test]
fn a_job_array_a_person_edited_is_kept_and_what_it_says_counts() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("study");
    let write = || {
        let output = Command::new(binary("evolve"))
            .arg("study")
            .args(STUDY)
            .arg("--out")
            .arg(&out)
            .arg("--slurm")
            .output()
            .expect("runs");
        succeeded(&output);
        output
    };
    let first = write();
    assert!(
        String::from_utf8_lossy(&first.stdout).contains("4 runs as 4 array tasks (1 a task)"),
        "{}",
        String::from_utf8_lossy(&first.stdout)
    );
    let path = out.join("study.sbatch");
    let script = std::fs::read_to_string(&path).expect("script");
    assert!(script.contains("#SBATCH --array=0-3\n"), "{script}");
    assert!(script.contains("\nRUNS_PER_TASK=1\n"), "{script}");
    // Bundled by hand: two runs a task, two tasks.
    let edited = script
        .replace("#SBATCH --array=0-3\n", "#SBATCH --array=0-1%1\n")
        .replace("\nRUNS_PER_TASK=1\n", "\nRUNS_PER_TASK=2\n");
    std::fs::write(&path, &edited).expect("edited");
    let again = write();
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("kept as it is"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("4 runs as 2 array tasks (2 a task)"),
        "{}",
        String::from_utf8_lossy(&again.stdout)
    );
    assert_eq!(std::fs::read_to_string(&path).expect("script"), edited);
    // Run 3 missing: its task is task 1, with the edited throttle.
    let listing = status(&out);
    assert!(
        listing.contains(&format!(
            "on Slurm: sbatch --array=0-1%1 {}",
            path.display()
        )),
        "{listing}"
    );
}
