//! The pool of a local study and the process's signal watcher, from the
//! library: three runs two at a time, one killed outright, and a SIGTERM to
//! the process passed on to the runs still going. In a test binary of its
//! own, since a signal, once seen, stays seen for the process.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use nonaped_evolve::pool::{PoolJob, PoolTiming, run_pool};
use nonaped_evolve::signals;
use nonaped_schemas::study_dir::StudyDir;

fn job(dir: &StudyDir, index: usize, script: &str) -> PoolJob {
    let mut command = Command::new("sh");
    command.args(["-c", script]);
    PoolJob {
        index,
        command,
        log: dir.log(index as u64),
        events: dir.progress(index as u64),
    }
}

/// A run that says it is up, then waits (20 s at most, then it ends as if
/// finished), and notes a SIGTERM when one comes.
fn waiting(root: &Path, n: usize) -> String {
    let root = root.display();
    format!(
        "trap 'echo term > {root}/term-{n}; exit 143' TERM; echo up > {root}/up-{n}; i=0; while [ $i -lt 1000 ]; do sleep 0.02; i=$((i+1)); done"
    )
}

#[test]
fn a_killed_run_fails_and_sigterm_is_passed_on_to_the_runs_going() {
    let temp = tempfile::tempdir().expect("dir");
    let root = temp.path();
    let dir = StudyDir::new(root);
    std::fs::create_dir_all(dir.logs()).expect("logs");
    let jobs = vec![
        job(&dir, 0, "kill -KILL $$"),
        job(&dir, 1, &waiting(root, 1)),
        job(&dir, 2, &waiting(root, 2)),
    ];
    let watch = signals::watch().expect("watch");
    assert_eq!(watch.first(), 0);
    // Once runs 1 and 2 are both up (run 2 starts when run 0 has died),
    // the process is sent SIGTERM, as a user's `kill` or Slurm would.
    let up = [root.join("up-1"), root.join("up-2")];
    let signaller = std::thread::spawn(move || {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !up.iter().all(|p| p.exists()) {
            assert!(Instant::now() < deadline, "the runs never came up");
            std::thread::sleep(Duration::from_millis(10));
        }
        rustix::process::kill_process(rustix::process::getpid(), rustix::process::Signal::TERM)
            .expect("kill");
    });
    let end = run_pool(
        jobs,
        2,
        watch,
        PoolTiming {
            poll: Duration::from_millis(10),
            report: Duration::from_secs(60),
        },
        &mut |_, _| {},
    );
    signaller.join().expect("signaller");
    assert_eq!(end.signal, 15, "{end:?}");
    assert!(end.succeeded.is_empty(), "{end:?}");
    // Run 0 was killed before any signal: a failure, with how.
    assert_eq!(end.failed.len(), 1, "{end:?}");
    assert_eq!(end.failed[0].0, 0);
    assert!(end.failed[0].1.contains("SIGKILL"), "{end:?}");
    // Runs 1 and 2 got the SIGTERM and stopped as asked.
    let mut stopped = end.stopped.clone();
    stopped.sort();
    assert_eq!(stopped, [1, 2]);
    for n in [1, 2] {
        let note = std::fs::read_to_string(root.join(format!("term-{n}"))).expect("told");
        assert_eq!(note.trim(), "term");
    }
    assert_eq!(signals::seen(), 15);
    // A run armed after the signal (the next of a task's runs) is asked to
    // stop at once.
    let stop = nonaped_evolve::run_loop::Stop::default();
    watch.arm(&stop, "evolve --resume r.mcap");
    assert!(stop.requested());
}
