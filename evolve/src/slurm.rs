//! A study as a Slurm job array: the batch script `evolve study --slurm`
//! writes (`study.sbatch`, for a person to read and edit), and what `evolve
//! study status` reads back from it to print the `sbatch --array=…` line
//! that reruns only the runs to go.
//!
//! The contract is the study's: array task t runs the runs `t·R … t·R+R−1`
//! of the manifest (R = runs per task, 1 unless short runs are bundled), as
//! `evolve study run DIR --index t --runs-per-task R`. Nothing of ours runs
//! on the cluster but that command; the records sit in the study's
//! directory, on the cluster's shared filesystem.

use std::path::Path;

use nonaped_schemas::study_dir::{MANIFEST, RunStatus, StudyDir};

use crate::manifest::{Manifest, array_ranges};

/// The batch script's file name in a study's directory.
pub const SBATCH: &str = "study.sbatch";

/// The analysis job's script, chained after the array by `--submit --analyze`.
pub const ANALYSIS_SBATCH: &str = "analysis.sbatch";

/// What the job array asks of the cluster.
#[derive(Debug, Clone, PartialEq)]
pub struct SlurmOptions {
    /// `--account`, when the cluster charges one.
    pub account: Option<String>,
    /// `--partition`, when not the cluster's default.
    pub partition: Option<String>,
    /// `--time` of one task (Slurm's `[D-]HH:MM:SS` or minutes).
    pub time: String,
    /// `--mem` of one task (`512M`, `2G`).
    pub mem: String,
    /// The array's `%` throttle: tasks running at once.
    pub max_parallel: Option<usize>,
    /// Runs one task runs, one after another.
    pub runs_per_task: usize,
    /// CPUs (and evaluation threads) of one task.
    pub cpus_per_task: usize,
}

impl Default for SlurmOptions {
    fn default() -> Self {
        SlurmOptions {
            account: None,
            partition: None,
            time: "04:00:00".into(),
            mem: "1G".into(),
            max_parallel: None,
            runs_per_task: 1,
            cpus_per_task: 1,
        }
    }
}

/// Errors of the job array's options and script.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SlurmError {
    #[error("--runs-per-task must be at least 1")]
    RunsPerTask,
    #[error("--max-parallel must be at least 1")]
    MaxParallel,
    #[error("--cpus-per-task must be at least 1")]
    Cpus,
    #[error("{option} {value:?}: {why}")]
    Option {
        option: &'static str,
        value: String,
        why: &'static str,
    },
}

impl SlurmOptions {
    /// Refuses what Slurm would refuse later, or what would break the script.
    pub fn check(&self) -> Result<(), SlurmError> {
        if self.runs_per_task == 0 {
            return Err(SlurmError::RunsPerTask);
        }
        if self.max_parallel == Some(0) {
            return Err(SlurmError::MaxParallel);
        }
        if self.cpus_per_task == 0 {
            return Err(SlurmError::Cpus);
        }
        let plain = |option: &'static str, value: &str| {
            let ok = !value.is_empty()
                && value
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.:,".contains(c));
            if ok {
                Ok(())
            } else {
                Err(SlurmError::Option {
                    option,
                    value: value.to_owned(),
                    why: "letters, digits and - _ . : , only",
                })
            }
        };
        for (option, value) in [
            ("--account", &self.account),
            ("--partition", &self.partition),
        ] {
            if let Some(value) = value {
                plain(option, value)?;
            }
        }
        plain("--time", &self.time)?;
        plain("--mem", &self.mem)?;
        Ok(())
    }

    /// Array tasks for a study of `runs` runs.
    pub fn tasks(&self, runs: usize) -> usize {
        task_count(runs, self.runs_per_task)
    }
}

/// Array tasks for a study of `runs` runs, `runs_per_task` a task.
pub fn task_count(runs: usize, runs_per_task: usize) -> usize {
    runs.div_ceil(runs_per_task.max(1))
}

/// The runs array task `task` runs, of a study of `runs` runs.
pub fn task_runs(task: usize, runs_per_task: usize, runs: usize) -> std::ops::Range<usize> {
    let start = task.saturating_mul(runs_per_task).min(runs);
    start..start.saturating_add(runs_per_task).min(runs)
}

/// A word for a shell script, in single quotes unless it needs none.
fn shell_word(text: &str) -> String {
    if !text.is_empty()
        && text
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+:=,@".contains(c))
    {
        text.to_owned()
    } else {
        format!("'{}'", text.replace('\'', r"'\''"))
    }
}

/// `--array=` of the tasks given: ranges, and the throttle.
fn array_spec(tasks: &[usize], max_parallel: Option<usize>) -> String {
    let mut spec = array_ranges(tasks);
    if let Some(n) = max_parallel {
        spec.push_str(&format!("%{n}"));
    }
    spec
}

/// The `#SBATCH` lines of where a job runs and what it takes: account,
/// partition, one task of `cpus` CPUs.
fn resource_lines(s: &mut String, options: &SlurmOptions, cpus: usize) {
    if let Some(account) = &options.account {
        s.push_str(&format!("#SBATCH --account={account}\n"));
    }
    if let Some(partition) = &options.partition {
        s.push_str(&format!("#SBATCH --partition={partition}\n"));
    }
    s.push_str("#SBATCH --ntasks=1\n");
    s.push_str(&format!("#SBATCH --cpus-per-task={cpus}\n"));
}

/// The job array's batch script for the study in `dir` (an absolute path on
/// the shared filesystem), run by the `evolve` at `evolve` (absolute too).
pub fn sbatch_script(
    dir: &Path,
    evolve: &Path,
    manifest: &Manifest,
    options: &SlurmOptions,
) -> String {
    let runs = manifest.seeds.len();
    let tasks: Vec<usize> = (0..options.tasks(runs)).collect();
    let dir_word = shell_word(&dir.display().to_string());
    let study = StudyDir::new(dir);
    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    s.push_str(&format!(
        "# A study of {runs} runs of evolve (seeds {}…{}), as a Slurm job array.\n",
        manifest.seeds.first().copied().unwrap_or(0),
        manifest.seeds.last().copied().unwrap_or(0),
    ));
    s.push_str(&format!(
        "# Written by evolve {} for the study in {} (its manifest: {}).\n",
        manifest.software_version,
        dir.display(),
        MANIFEST
    ));
    s.push_str(
        "#\n\
         # Array task t runs runs t*RUNS_PER_TASK … t*RUNS_PER_TASK+RUNS_PER_TASK-1 of\n\
         # the manifest, one after another, each to run-<seed>.mcap beside it\n\
         # (run-<seed>.mcap.partial until finished). A task started again skips\n\
         # its finished runs and resumes an interrupted one where it stopped.\n\
         # Slurm's SIGTERM before a kill (time limit, scancel, preemption) stops\n\
         # a run cleanly: its record is finished and resumable.\n\
         #\n\
         # Edit the #SBATCH lines to suit the cluster (account, partition, time,\n\
         # memory); keep --array and RUNS_PER_TASK as they are, or change both\n\
         # together. `evolve study status DIR` prints the sbatch line that\n\
         # reruns only the runs to go.\n\
         #\n",
    );
    s.push_str("#SBATCH --job-name=nonaped-study\n");
    s.push_str(&format!(
        "#SBATCH --array={}\n",
        array_spec(&tasks, options.max_parallel)
    ));
    resource_lines(&mut s, options, options.cpus_per_task);
    s.push_str(&format!("#SBATCH --mem={}\n", options.mem));
    s.push_str(&format!("#SBATCH --time={}\n", options.time));
    s.push_str(&format!(
        "#SBATCH --output={}\n",
        study.slurm_task_log().display()
    ));
    s.push_str("#SBATCH --open-mode=append\n");
    s.push_str("set -euo pipefail\n\n");
    s.push_str(&format!("STUDY={dir_word}\n"));
    s.push_str(&format!(
        "EVOLVE={}\n",
        shell_word(&evolve.display().to_string())
    ));
    s.push_str(&format!("RUNS_PER_TASK={}\n\n", options.runs_per_task));
    s.push_str(
        "exec \"$EVOLVE\" study run \"$STUDY\" --index \"$SLURM_ARRAY_TASK_ID\" \\\n    \
         --runs-per-task \"$RUNS_PER_TASK\" --threads \"${SLURM_CPUS_PER_TASK:-1}\"\n",
    );
    s
}

/// The analysis job's script: `analyze study DIR --out DIR/analysis`, run
/// after every task of the array succeeded (`--dependency=afterok:ID`).
pub fn analysis_script(dir: &Path, analyze: &Path, options: &SlurmOptions) -> String {
    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    s.push_str("# The study's analysis, once every run is finished: the table of runs,\n");
    s.push_str("# Fig. 5 over all of them and the paper's findings, in DIR/analysis.\n");
    s.push_str("#SBATCH --job-name=nonaped-analysis\n");
    // The analysis reads records in parallel: two CPUs at least.
    resource_lines(&mut s, options, options.cpus_per_task.max(2));
    s.push_str("#SBATCH --mem=4G\n");
    s.push_str("#SBATCH --time=01:00:00\n");
    s.push_str(&format!(
        "#SBATCH --output={}\n",
        StudyDir::new(dir).slurm_analysis_log().display()
    ));
    s.push_str("set -euo pipefail\n\n");
    s.push_str(&format!(
        "STUDY={}\n",
        shell_word(&dir.display().to_string())
    ));
    s.push_str(&format!(
        "ANALYZE={}\n\n",
        shell_word(&analyze.display().to_string())
    ));
    s.push_str("exec \"$ANALYZE\" study \"$STUDY\" --out \"$STUDY/analysis\"\n");
    s
}

/// What `status` needs of a (perhaps edited) batch script: its runs per
/// task and its array's throttle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScriptArray {
    pub runs_per_task: usize,
    pub max_parallel: Option<usize>,
}

impl Default for ScriptArray {
    /// What a script without the lines says: a run a task, no throttle.
    fn default() -> Self {
        ScriptArray {
            runs_per_task: 1,
            max_parallel: None,
        }
    }
}

/// Reads `RUNS_PER_TASK=` and `#SBATCH --array=…%K` from a batch script.
pub fn read_script(text: &str) -> ScriptArray {
    let mut array = ScriptArray::default();
    for line in text.lines().map(str::trim) {
        if let Some(n) = line.strip_prefix("RUNS_PER_TASK=") {
            if let Ok(n) = n.trim_matches(|c| c == '"' || c == '\'').parse::<usize>() {
                array.runs_per_task = n.max(1);
            }
        } else if let Some(spec) = line
            .strip_prefix("#SBATCH")
            .map(str::trim)
            .and_then(|l| l.strip_prefix("--array="))
        {
            array.max_parallel = spec
                .split_once('%')
                .and_then(|(_, n)| n.trim().parse().ok());
        }
    }
    array
}

/// The tasks to submit again so that every run not finished runs: each task
/// one of whose runs is not finished.
pub fn tasks_to_go(status: &[RunStatus], runs_per_task: usize) -> Vec<usize> {
    let runs_per_task = runs_per_task.max(1);
    let mut tasks: Vec<usize> = status
        .iter()
        .enumerate()
        .filter(|(_, s)| **s != RunStatus::Finished)
        .map(|(run, _)| run / runs_per_task)
        .collect();
    tasks.dedup();
    tasks
}

/// The `sbatch` line that submits only `tasks` of the script at `script`.
pub fn rerun_line(script: &Path, tasks: &[usize], array: ScriptArray) -> String {
    format!(
        "sbatch --array={} {}",
        array_spec(tasks, array.max_parallel),
        shell_word(&script.display().to_string())
    )
}

/// The job id in `sbatch --parsable`'s output (`ID` or `ID;CLUSTER`).
pub fn parsable_job_id(stdout: &str) -> Option<u64> {
    let line = stdout.lines().map(str::trim).find(|l| !l.is_empty())?;
    line.split(';').next()?.trim().parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_tasks_cover_every_run_once() {
        // 10 runs, 3 a task: tasks 0..4 run 0-2, 3-5, 6-8, 9.
        let options = SlurmOptions {
            runs_per_task: 3,
            ..SlurmOptions::default()
        };
        assert_eq!(options.tasks(10), 4);
        let runs: Vec<_> = (0..4).flat_map(|t| task_runs(t, 3, 10)).collect();
        assert_eq!(runs, (0..10).collect::<Vec<_>>());
        assert_eq!(task_runs(3, 3, 10), 9..10);
        assert_eq!(task_runs(7, 3, 10), 10..10);
    }

    #[test]
    fn the_tasks_to_go_hold_every_run_not_finished() {
        use RunStatus::*;
        let status = [
            Finished,
            Missing,
            Finished,
            Finished,
            Interrupted,
            Finished,
            Finished,
        ];
        assert_eq!(tasks_to_go(&status, 1), vec![1, 4]);
        // Two a task: runs 1 (task 0) and 4 (task 2).
        assert_eq!(tasks_to_go(&status, 2), vec![0, 2]);
        assert_eq!(tasks_to_go(&[Missing, Missing, Missing], 1), vec![0, 1, 2]);
    }

    #[test]
    fn status_reads_an_edited_script() {
        let text =
            "#!/bin/bash\n#SBATCH --partition=long\n#SBATCH   --array=0-24%5\nRUNS_PER_TASK=2\n";
        assert_eq!(
            read_script(text),
            ScriptArray {
                runs_per_task: 2,
                max_parallel: Some(5)
            }
        );
        let line = rerun_line(
            Path::new("/scratch/my runs/study.sbatch"),
            &[0, 1, 2, 7],
            read_script(text),
        );
        assert_eq!(
            line,
            "sbatch --array=0-2,7%5 '/scratch/my runs/study.sbatch'"
        );
    }

    #[test]
    fn options_that_would_break_the_script_are_refused() {
        let bad = SlurmOptions {
            partition: Some("gpu\n#SBATCH --mem=1T".into()),
            ..SlurmOptions::default()
        };
        assert!(matches!(
            bad.check(),
            Err(SlurmError::Option {
                option: "--partition",
                ..
            })
        ));
        let zero = SlurmOptions {
            runs_per_task: 0,
            ..SlurmOptions::default()
        };
        assert_eq!(zero.check(), Err(SlurmError::RunsPerTask));
        assert!(SlurmOptions::default().check().is_ok());
    }

    #[test]
    fn job_ids_from_sbatch_parsable() {
        assert_eq!(parsable_job_id("1234\n"), Some(1234));
        assert_eq!(parsable_job_id("77;cluster-a\n"), Some(77));
        assert_eq!(parsable_job_id("sbatch: error"), None);
    }
}
