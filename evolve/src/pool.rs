//! A local study's pool of processes: each run of the study is a child
//! process (`evolve study run DIR --index I --progress json`), `jobs` at a
//! time, its messages to `logs/run-<seed>.log` and its progress events to
//! `logs/run-<seed>.jsonl` (see [`nonaped_schemas::study_dir`]). A signal
//! the process is sent is passed on to the children by the process's one
//! watcher ([`crate::signals`]); after it no run starts. The study's
//! progress is read from the runs' events ([`StudyProgress`]), never from
//! what they print for people.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nonaped_schemas::study_dir::{RunStatus, StudyDir};

use crate::progress::RunProgress;
use crate::signals::Watch;

/// One run for the pool: the command that runs it and where its output
/// goes.
#[derive(Debug)]
pub struct PoolJob {
    /// The run's index in the study.
    pub index: usize,
    pub command: Command,
    /// Its stderr (created anew).
    pub log: PathBuf,
    /// Its stdout: the progress events (appended to, so that a resumed
    /// run's events follow its earlier ones).
    pub events: PathBuf,
}

/// How a pool's runs ended.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct PoolEnd {
    /// Indices of the runs that exited with success.
    pub succeeded: Vec<usize>,
    /// The runs that failed, with how (an exit status, or why they could
    /// not start), while no signal was seen.
    pub failed: Vec<(usize, String)>,
    /// The runs that ended otherwise after a signal (stopped as asked).
    pub stopped: Vec<usize>,
    /// The first signal the process was sent, or 0.
    pub signal: i32,
}

/// How often the pool looks at its children, and reports.
#[derive(Debug, Clone, Copy)]
pub struct PoolTiming {
    pub poll: Duration,
    pub report: Duration,
}

impl Default for PoolTiming {
    fn default() -> PoolTiming {
        PoolTiming {
            poll: Duration::from_millis(100),
            report: Duration::from_secs(5),
        }
    }
}

/// Runs `jobs`, `parallel` at a time, until every one has ended (after a
/// signal seen by `watch`, those running end and the rest are not
/// started). `report` is called every `timing.report` with the number
/// running and the number succeeded, and once at the end.
pub fn run_pool(
    jobs: Vec<PoolJob>,
    parallel: usize,
    watch: &Watch,
    timing: PoolTiming,
    report: &mut dyn FnMut(usize, usize),
) -> PoolEnd {
    let parallel = parallel.max(1);
    let mut queue: VecDeque<PoolJob> = jobs.into();
    let mut running: Vec<(usize, Child)> = Vec::new();
    let mut end = PoolEnd::default();
    let mut last_report = Instant::now();
    loop {
        while watch.first() == 0 && running.len() < parallel {
            let Some(job) = queue.pop_front() else { break };
            let index = job.index;
            match spawn(job) {
                Ok(child) => {
                    watch.add_child(child.id());
                    running.push((index, child));
                }
                Err(why) => end.failed.push((index, why)),
            }
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(timing.poll);
        running.retain_mut(|(index, child)| {
            let exit = match child.try_wait() {
                Ok(None) => return true,
                Ok(Some(exit)) => Ok(exit),
                Err(err) => Err(err),
            };
            watch.forget_child(child.id());
            match exit {
                Ok(exit) if exit.success() => end.succeeded.push(*index),
                _ if watch.first() != 0 => end.stopped.push(*index),
                Ok(exit) => end.failed.push((*index, exit.to_string())),
                Err(err) => end
                    .failed
                    .push((*index, format!("cannot wait for it: {err}"))),
            }
            false
        });
        if last_report.elapsed() >= timing.report {
            last_report = Instant::now();
            report(running.len(), end.succeeded.len());
        }
    }
    report(0, end.succeeded.len());
    end.signal = watch.first();
    end
}

fn spawn(mut job: PoolJob) -> Result<Child, String> {
    let log = File::create(&job.log)
        .map_err(|err| format!("cannot create {}: {err}", job.log.display()))?;
    let events = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&job.events)
        .map_err(|err| format!("cannot open {}: {err}", job.events.display()))?;
    job.command
        .stdin(Stdio::null())
        .stdout(events)
        .stderr(log)
        .spawn()
        .map_err(|err| format!("cannot start it: {err}"))
}

/// A study's progress, from its directory and its runs' progress events.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StudyProgress {
    /// The share of the study's generations done, 0 to 1.
    pub share: f64,
    /// Runs finished.
    pub finished: usize,
    pub evaluations: u64,
    /// The best fitness so far, and its run's seed.
    pub best: Option<(f64, u64)>,
}

impl StudyProgress {
    /// The progress of the runs of `seeds`, `generations` each, in `dir`.
    pub fn read(dir: &StudyDir, seeds: &[u64], generations: u32) -> StudyProgress {
        let generations = f64::from(generations.max(1));
        let mut out = StudyProgress::default();
        let mut done = 0.0;
        for &seed in seeds {
            let finished = dir.status(seed) == RunStatus::Finished;
            if finished {
                done += 1.0;
                out.finished += 1;
            }
            let Ok(text) = std::fs::read_to_string(dir.progress(seed)) else {
                continue;
            };
            let run = RunProgress::of_lines(&text);
            out.evaluations += run.evaluations;
            if let Some(best) = run.best_fitness
                && out.best.is_none_or(|(b, _)| best > b)
            {
                out.best = Some((best, seed));
            }
            if !finished {
                done += (f64::from(run.generations_done) / generations).min(1.0);
            }
        }
        out.share = done / seeds.len().max(1) as f64;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run that tells its progress as events on stdout and, reworded
    /// as people might, on stderr; with `finish`, it renames its record as
    /// a finished run does.
    fn scripted_run(dir: &StudyDir, index: usize, seed: u64, best: f64, finish: bool) -> PoolJob {
        let started = format!(
            r#"{{"event":"started","record":"r","seed":{seed},"generations":4,"next_generation":0,"population_size":3,"evaluations":0,"fitness_unit":"m"}}"#
        );
        let generation = |g: u32, evaluations: u64, fitness: f64| {
            format!(
                r#"{{"event":"generation","generation":{g},"generations":4,"evaluations":{evaluations},"best_fitness":{fitness},"best_genome_id":1,"evaluations_per_s":9.0}}"#
            )
        };
        let mut script = format!(
            "echo '{started}'; echo '{}'; echo 'Gen. 1 of 4 done — top fitness 99 m' >&2; echo '{}'; echo 'Gen. 2 of 4 done — top fitness 99 m' >&2",
            generation(0, 3, best / 2.0),
            generation(1, 5, best)
        );
        if finish {
            script.push_str(&format!("; echo x > '{}'", dir.run(seed).display()));
        }
        let mut command = Command::new("sh");
        command.args(["-c", &script]);
        PoolJob {
            index,
            command,
            log: dir.log(seed),
            events: dir.progress(seed),
        }
    }

    #[test]
    fn a_study_s_progress_comes_from_its_runs_events_not_their_words() {
        let temp = tempfile::tempdir().expect("dir");
        let dir = StudyDir::new(temp.path());
        std::fs::create_dir_all(dir.logs()).expect("logs");
        let jobs = vec![
            scripted_run(&dir, 0, 10, 0.25, true),
            scripted_run(&dir, 1, 11, 0.75, false),
            scripted_run(&dir, 2, 12, 0.5, true),
        ];
        let watch = crate::signals::watch().expect("watch");
        let mut reports = Vec::new();
        let end = run_pool(
            jobs,
            2,
            watch,
            PoolTiming {
                poll: Duration::from_millis(10),
                report: Duration::from_secs(60),
            },
            &mut |running, succeeded| reports.push((running, succeeded)),
        );
        let mut succeeded = end.succeeded.clone();
        succeeded.sort();
        assert_eq!(succeeded, [0, 1, 2]);
        assert!(end.failed.is_empty() && end.stopped.is_empty(), "{end:?}");
        // The report at the end: none running, all three succeeded.
        assert_eq!(reports.last(), Some(&(0, 3)));
        // Two runs finished; the third did 2 of its 4 generations:
        // (1 + 1 + 2/4) / 3 of the study. 5 evaluations each; the best is
        // run 11's last generation's, never the 99 its words claim.
        let progress = StudyProgress::read(&dir, &[10, 11, 12], 4);
        assert_eq!(progress.finished, 2);
        assert!((progress.share - 2.5 / 3.0).abs() < 1e-12, "{progress:?}");
        assert_eq!(progress.evaluations, 15);
        assert_eq!(progress.best, Some((0.75, 11)));
        // The words went to the log, the events to the events file.
        let log = std::fs::read_to_string(dir.log(11)).expect("log");
        assert!(log.contains("Gen. 2 of 4"), "{log}");
        assert!(
            !std::fs::read_to_string(dir.progress(11))
                .expect("events")
                .contains("Gen.")
        );
    }

    #[test]
    fn a_run_that_cannot_start_fails_and_the_others_run() {
        let temp = tempfile::tempdir().expect("dir");
        let dir = StudyDir::new(temp.path());
        std::fs::create_dir_all(dir.logs()).expect("logs");
        let missing = PoolJob {
            index: 0,
            command: Command::new(temp.path().join("no-such-program")),
            log: dir.log(1),
            events: dir.progress(1),
        };
        let mut exits = Command::new("sh");
        exits.args(["-c", "exit 3"]);
        let failing = PoolJob {
            index: 1,
            command: exits,
            log: dir.log(2),
            events: dir.progress(2),
        };
        let fine = scripted_run(&dir, 2, 3, 1.0, true);
        let watch = crate::signals::watch().expect("watch");
        let end = run_pool(
            vec![missing, failing, fine],
            1,
            watch,
            PoolTiming {
                poll: Duration::from_millis(10),
                report: Duration::from_secs(60),
            },
            &mut |_, _| {},
        );
        assert_eq!(end.succeeded, [2]);
        assert_eq!(end.failed.len(), 2, "{end:?}");
        assert!(end.failed[0].1.contains("cannot start it"), "{end:?}");
        assert_eq!(end.failed[1].0, 1);
        assert!(end.failed[1].1.contains("exit status: 3"), "{end:?}");
    }
}
