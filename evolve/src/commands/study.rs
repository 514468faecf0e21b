//! `evolve study`: many runs of one set of settings, on local processes;
//! `evolve study run DIR --index I`, one of them (what a process or a
//! Slurm array task runs); `evolve study status DIR`.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::Instant;

use anyhow::Context;
use nonaped_capture::sim::SimRobot;
use nonaped_evolve::manifest::{Manifest, array_ranges};
use nonaped_evolve::pool::{PoolJob, PoolTiming, StudyProgress, run_pool};
use nonaped_evolve::resume::ResumeOptions;
use nonaped_evolve::run_loop::{RunControl, Stop};
use nonaped_evolve::session::{RecordOptions, RunPlan};
use nonaped_evolve::signals;
use nonaped_schemas::study_dir::{RunStatus, StudyDir};

use nonaped_evolve::slurm::{
    ANALYSIS_SBATCH, SBATCH, SlurmOptions, analysis_script, parsable_job_id, read_script,
    rerun_line, sbatch_script, task_count, task_runs, tasks_to_go,
};

use super::run::{Ended, quote, record};
use crate::cli::{ProgressFormat, SlurmArgs, StudyAction, StudyArgs, StudyRunArgs, StudyStartArgs};

pub fn run(args: StudyArgs) -> anyhow::Result<ExitCode> {
    match args.action {
        Some(StudyAction::Status { dir }) => status(&StudyDir::new(dir)),
        Some(StudyAction::Run(run)) => run_one(&run),
        Some(StudyAction::Resume { dir, jobs }) => {
            let dir = StudyDir::new(dir);
            let manifest = Manifest::read(&dir)?;
            execute(&dir, &manifest, jobs)
        }
        None => start(args.start),
    }
}

fn start(args: StudyStartArgs) -> anyhow::Result<ExitCode> {
    let (Some(runs), Some(out)) = (args.runs, args.out.clone()) else {
        anyhow::bail!(
            "evolve study needs --runs N and --out DIR (or: evolve study resume DIR, evolve study status DIR)"
        );
    };
    if args.settings.seed.is_some() {
        anyhow::bail!("a study's seeds are --base-seed S, S+1, …; --seed is for one run");
    }
    let settings = super::settings(&args.settings)?;
    let manifest = Manifest::new(&settings, runs, args.base_seed)?;
    let dir = StudyDir::new(out);
    if args.slurm.slurm {
        let options = slurm_options(&args.slurm)?;
        // Checked before anything is written.
        let submitting = args.slurm.submit.then(sbatch).transpose()?;
        manifest.write_or_check(&dir)?;
        return write_job_array(dir.root(), &manifest, &options, &args.slurm, submitting);
    }
    manifest.write_or_check(&dir)?;
    execute(&dir, &manifest, args.jobs)
}

fn slurm_options(args: &SlurmArgs) -> anyhow::Result<SlurmOptions> {
    let options = SlurmOptions {
        account: args.account.clone(),
        partition: args.partition.clone(),
        time: args.time.clone(),
        mem: args.mem.clone(),
        max_parallel: args.max_parallel,
        runs_per_task: args.runs_per_task,
        cpus_per_task: args.cpus_per_task,
    };
    options.check()?;
    Ok(options)
}

/// The `sbatch` on PATH, or why there is none.
fn sbatch() -> anyhow::Result<PathBuf> {
    which("sbatch").ok_or_else(|| {
        anyhow::anyhow!(
            "--submit needs Slurm's sbatch on PATH (none found); without --submit the job array is written for submitting elsewhere"
        )
    })
}

fn which(program: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|dir| dir.join(program))
            .find(|path| path.is_file())
    })
}

/// Writes `DIR/study.sbatch` (keeping one a person edited) and, with
/// `--submit`, submits it, and the analysis after it with `--then-analyze`.
fn write_job_array(
    dir: &Path,
    manifest: &Manifest,
    options: &SlurmOptions,
    args: &SlurmArgs,
    sbatch: Option<PathBuf>,
) -> anyhow::Result<ExitCode> {
    // Absolute: the tasks start wherever the cluster starts them.
    let dir =
        std::fs::canonicalize(dir).with_context(|| format!("cannot find {}", dir.display()))?;
    let logs = StudyDir::new(&dir).logs();
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let evolve = std::env::current_exe().context("cannot find the evolve executable")?;
    let script_path = dir.join(SBATCH);
    let script = sbatch_script(&dir, &evolve, manifest, options);
    // What is on disk counts: a script kept as a person edited it may
    // bundle the runs otherwise.
    let on_disk = write_script(&script_path, &script)?;
    let runs_per_task = read_script(&on_disk).runs_per_task;
    println!(
        "{}: {} runs as {} array tasks ({runs_per_task} a task)",
        script_path.display(),
        manifest.seeds.len(),
        task_count(manifest.seeds.len(), runs_per_task)
    );
    let Some(sbatch) = sbatch else {
        println!("submit with: sbatch {}", quote(&script_path));
        return Ok(ExitCode::SUCCESS);
    };
    // The analysis runs the analyze built beside this evolve: checked
    // before anything is submitted.
    let analyze = evolve.with_file_name("analyze");
    if args.then_analyze && !analyze.is_file() {
        anyhow::bail!(
            "--then-analyze needs analyze beside {} (cargo build --release -p nonaped-analyze); nothing was submitted",
            evolve.display()
        );
    }
    let job = submit(&sbatch, &[], &script_path)?;
    println!("submitted job array {job}");
    if args.then_analyze {
        let analysis_path = dir.join(ANALYSIS_SBATCH);
        write_script(&analysis_path, &analysis_script(&dir, &analyze, options))?;
        let analysis = submit(
            &sbatch,
            &[
                format!("--dependency=afterok:{job}"),
                "--kill-on-invalid-dep=yes".into(),
            ],
            &analysis_path,
        )?;
        println!(
            "submitted analysis job {analysis}, to start once every task of {job} has succeeded: {}",
            dir.join("analysis").display()
        );
    }
    println!(
        "follow with: squeue -j {job}; evolve study status {}",
        quote(&dir)
    );
    Ok(ExitCode::SUCCESS)
}

/// Writes a batch script, unless one is there with other text (a person's
/// edits, kept); returns the script's text on disk.
fn write_script(path: &Path, text: &str) -> anyhow::Result<String> {
    match std::fs::read_to_string(path) {
        Ok(old) if old == text => Ok(old),
        Ok(old) => {
            eprintln!(
                "note: {} is there and differs from what these options write (edited?); kept as it is (delete it to write it again)",
                path.display()
            );
            Ok(old)
        }
        Err(_) => {
            std::fs::write(path, text)
                .with_context(|| format!("cannot write {}", path.display()))?;
            set_executable(path);
            Ok(text.to_owned())
        }
    }
}

fn set_executable(path: &Path) {
    use std::os::unix::fs::PermissionsExt;
    if let Ok(meta) = std::fs::metadata(path) {
        let mut permissions = meta.permissions();
        permissions.set_mode(permissions.mode() | 0o111);
        std::fs::set_permissions(path, permissions).ok();
    }
}

/// `sbatch --parsable ARGS SCRIPT`: the job id.
fn submit(sbatch: &Path, args: &[String], script: &Path) -> anyhow::Result<u64> {
    let output = Command::new(sbatch)
        .arg("--parsable")
        .args(args)
        .arg(script)
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("cannot run {}", sbatch.display()))?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() {
        anyhow::bail!(
            "sbatch refused {} ({}): {}",
            script.display(),
            output.status,
            stderr.trim()
        );
    }
    parsable_job_id(&stdout).ok_or_else(|| {
        anyhow::anyhow!(
            "sbatch submitted {} but printed no job id: {:?}",
            script.display(),
            stdout.trim()
        )
    })
}

/// Runs every run of the study that is not finished, `jobs` at a time.
fn execute(dir: &StudyDir, manifest: &Manifest, jobs: Option<usize>) -> anyhow::Result<ExitCode> {
    let jobs = jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let status = manifest.status(dir);
    let count = |s: RunStatus| status.iter().filter(|&&x| x == s).count();
    let to_run: Vec<usize> = (0..status.len())
        .filter(|&i| status[i] != RunStatus::Finished)
        .collect();
    eprintln!(
        "study {}: {} runs, {} finished, {} interrupted, {} missing; {} processes",
        dir.root().display(),
        status.len(),
        count(RunStatus::Finished),
        count(RunStatus::Interrupted),
        count(RunStatus::Missing),
        jobs.min(to_run.len().max(1))
    );
    let logs = dir.logs();
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let exe = std::env::current_exe().context("cannot find the evolve executable")?;
    let pool_jobs = to_run
        .iter()
        .map(|&index| {
            let seed = manifest.seeds[index];
            let mut command = Command::new(&exe);
            command
                .args(["study", "run"])
                .arg(dir.root())
                .args(["--index", &index.to_string(), "--threads", "1"])
                .args(["--progress", "json"]);
            PoolJob {
                index,
                command,
                log: dir.log(seed),
                events: dir.progress(seed),
            }
        })
        .collect();
    let watch = signals::watch()?;
    let started = Instant::now();
    // What was done before this started does not count towards its rate.
    let before = StudyProgress::read(dir, &manifest.seeds, manifest.settings.generations);
    let end = run_pool(
        pool_jobs,
        jobs,
        watch,
        PoolTiming::default(),
        &mut |running, _| report(dir, manifest, running, started, before.share),
    );
    if end.signal != 0 {
        eprintln!(
            "stopped; every run's record is finished or resumable.\nresume with: evolve study resume {}",
            quote(dir.root())
        );
        return Ok(signals::exit_code(end.signal));
    }
    if !end.failed.is_empty() {
        for (index, how) in &end.failed {
            let seed = manifest.seeds[*index];
            eprintln!(
                "run {index} (seed {seed}) failed ({how}); see {}",
                dir.log(seed).display()
            );
        }
        anyhow::bail!(
            "{} of {} runs failed; evolve study resume {} tries them again",
            end.failed.len(),
            manifest.seeds.len(),
            quote(dir.root())
        );
    }
    println!(
        "study {}: all {} runs finished in {:.1} s",
        dir.root().display(),
        manifest.seeds.len(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// One progress line: runs done, evaluations, best so far, time left. The
/// time left is this invocation's time so far scaled by the share of the
/// study's generations it has done (a run's evaluations per generation
/// vary; its generations do not); `share_before` is the share done when it
/// started.
fn report(
    dir: &StudyDir,
    manifest: &Manifest,
    running: usize,
    started: Instant,
    share_before: f64,
) {
    let runs = manifest.seeds.len();
    let now = StudyProgress::read(dir, &manifest.seeds, manifest.settings.generations);
    let elapsed = started.elapsed().as_secs_f64();
    let left = if now.share > share_before && now.finished < runs {
        format!(
            ", about {:.0} s left",
            elapsed * (1.0 - now.share) / (now.share - share_before)
        )
    } else {
        String::new()
    };
    let best = now.best.map_or(String::new(), |(f, seed)| {
        format!(", best so far {f:.4} (run-{seed})")
    });
    eprintln!(
        "runs done {}/{runs} ({running} running, {:.0} % of the study's generations), evaluations {}{best}{left}",
        now.finished,
        now.share * 100.0,
        now.evaluations
    );
}

/// `evolve study run DIR --index I [--runs-per-task R]`: runs I·R …
/// I·R+R−1 of the study, one after another, stopping at a signal.
fn run_one(args: &StudyRunArgs) -> anyhow::Result<ExitCode> {
    let dir = StudyDir::new(&args.dir);
    let manifest = Manifest::read(&dir)?;
    if args.runs_per_task == 0 {
        anyhow::bail!("--runs-per-task must be at least 1");
    }
    let runs = task_runs(args.index, args.runs_per_task, manifest.seeds.len());
    if runs.is_empty() {
        anyhow::bail!(
            "task {} runs no run: the study has {} runs, {} a task (tasks 0..{})",
            args.index,
            manifest.seeds.len(),
            args.runs_per_task,
            task_count(manifest.seeds.len(), args.runs_per_task)
        );
    }
    for index in runs {
        let signal = signals::seen();
        if signal != 0 {
            return Ok(signals::exit_code(signal));
        }
        let exit = run_index(&dir, &manifest, index, args.threads, args.progress)?;
        if exit != ExitCode::SUCCESS {
            return Ok(exit);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Run `index` of the study in `dir`, to `run-<seed>.mcap.partial`
/// (resumed if it is there), renamed to `run-<seed>.mcap` when finished.
fn run_index(
    dir: &StudyDir,
    manifest: &Manifest,
    index: usize,
    threads: usize,
    progress: ProgressFormat,
) -> anyhow::Result<ExitCode> {
    let settings = manifest.run_settings(index)?;
    let seed = settings.seed;
    let done = dir.run(seed);
    let partial = dir.partial(seed);
    if dir.status(seed) == RunStatus::Finished {
        eprintln!("run {index} (seed {seed}) is finished: {}", done.display());
        return Ok(ExitCode::SUCCESS);
    }
    let plan = if partial.exists() {
        match RunPlan::resume(&partial, &ResumeOptions::default()) {
            Ok(plan) => plan,
            // Finished but not renamed (killed in between).
            Err(nonaped_evolve::run_loop::RunError::AlreadyRan { .. }) => {
                return finish(&partial, &done);
            }
            // Nothing of it readable: start again.
            Err(_) => RunPlan::new(settings),
        }
    } else {
        RunPlan::new(settings)
    };
    let mut robot = SimRobot::new(plan.settings.robot.clone())?;
    let options = RecordOptions {
        path: partial.clone(),
        overwrite: true,
        command: super::command_line(),
        control: RunControl {
            threads: threads.max(1),
            retries: nonaped_evolve::run_loop::DEFAULT_RETRIES,
            stop: Stop::default(),
            record: None,
        },
        sync: true,
    };
    let resume = resume_command(dir.root(), index);
    match record(plan, &mut robot, &options, &resume, progress)? {
        Ended::Done { .. } => finish(&partial, &done),
        Ended::Stopped(signal) => Ok(signals::exit_code(signal)),
    }
}

/// What goes on with run `index` after a stop: under Slurm, its task
/// submitted again; here, the study resumed.
fn resume_command(dir: &Path, index: usize) -> String {
    let script = dir.join(SBATCH);
    if std::env::var_os("SLURM_ARRAY_TASK_ID").is_some() && script.is_file() {
        let array = std::fs::read_to_string(&script)
            .map(|text| read_script(&text))
            .unwrap_or_default();
        let task = index / array.runs_per_task;
        format!(
            "{} (or evolve study status {} for every run to go)",
            rerun_line(&script, &[task], array),
            quote(dir)
        )
    } else {
        format!("evolve study resume {}", quote(dir))
    }
}

/// Renames a finished run's record to its final name, on disk.
fn finish(partial: &Path, done: &Path) -> anyhow::Result<ExitCode> {
    std::fs::rename(partial, done)
        .with_context(|| format!("cannot rename {} to {}", partial.display(), done.display()))?;
    eprintln!("finished: {}", done.display());
    if let Some(dir) = done.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir).and_then(|d| d.sync_all()).ok();
    }
    Ok(ExitCode::SUCCESS)
}

/// `evolve study status DIR`.
fn status(dir: &StudyDir) -> anyhow::Result<ExitCode> {
    let manifest = Manifest::read(dir)?;
    let status = manifest.status(dir);
    let mut missing = Vec::new();
    for (index, (&seed, state)) in manifest.seeds.iter().zip(&status).enumerate() {
        println!("{index:>5}  seed {seed:<10}  {}", state.word());
        if *state != RunStatus::Finished {
            missing.push(index);
        }
    }
    let finished = status.len() - missing.len();
    println!(
        "{finished} of {} runs finished, {} interrupted, {} missing",
        status.len(),
        status
            .iter()
            .filter(|s| **s == RunStatus::Interrupted)
            .count(),
        status.iter().filter(|s| **s == RunStatus::Missing).count()
    );
    if !missing.is_empty() {
        println!(
            "runs to go: {} (indices); evolve study resume {} runs them here",
            array_ranges(&missing),
            quote(dir.root())
        );
        let script = dir.root().join(SBATCH);
        if let Ok(text) = std::fs::read_to_string(&script) {
            let array = read_script(&text);
            println!(
                "on Slurm: {}",
                rerun_line(&script, &tasks_to_go(&status, array.runs_per_task), array)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
