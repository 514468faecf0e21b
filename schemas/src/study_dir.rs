//! A study's directory: the one place its layout is written down.
//!
//! ```text
//! DIR/study.toml                 the manifest (written whole by evolve study)
//! DIR/run-<seed>.mcap            run i's record, finished (seed = base_seed + i)
//! DIR/run-<seed>.mcap.partial    run i's record while it is written, or after
//!                                a stop or a kill (resumable)
//! DIR/logs/run-<seed>.log        a local run's stderr (people's messages)
//! DIR/logs/run-<seed>.jsonl      a local run's progress (evolve --progress json)
//! DIR/logs/slurm-<job>_<task>.log  a Slurm array task's output
//! ```
//!
//! A run is *finished* exactly when `run-<seed>.mcap` is there: a run's
//! writer renames its partial record to that name once it has recorded every
//! generation, and nothing else does. `evolve study` writes the directory,
//! `analyze study` reads it and the Slurm script `evolve study --slurm`
//! writes points into it, all through this module. Like the record, the
//! layout is public: scripts read it by these names.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// The manifest's file name.
pub const MANIFEST: &str = "study.toml";

/// The folder of the runs' logs.
pub const LOGS: &str = "logs";

/// What every reader may take from a manifest without knowing the settings
/// (`analyze` reads only this). `evolve`'s manifest has these fields and the
/// settings beside them.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
pub struct ManifestRuns {
    /// The build that wrote the manifest.
    pub software_version: String,
    /// The seed of run 0.
    pub base_seed: u64,
    /// Each run's seed, by index.
    pub seeds: Vec<u64>,
}

/// Errors of a study's directory.
#[derive(Debug, thiserror::Error)]
pub enum StudyDirError {
    #[error("cannot read {path} (is {dir} a study's directory, as evolve study --out writes?)")]
    Read {
        path: PathBuf,
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a study manifest: {message}")]
    Parse { path: PathBuf, message: String },
}

/// Where a run of a study stands, as its directory says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunStatus {
    /// `run-<seed>.mcap`: finished.
    Finished,
    /// `run-<seed>.mcap.partial`: started, not finished (killed, stopped, or
    /// running now).
    Interrupted,
    /// Neither.
    Missing,
}

impl RunStatus {
    /// The word `evolve study status` prints.
    pub fn word(self) -> &'static str {
        match self {
            RunStatus::Finished => "finished",
            RunStatus::Interrupted => "interrupted",
            RunStatus::Missing => "missing",
        }
    }
}

/// A study's directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StudyDir {
    root: PathBuf,
}

impl StudyDir {
    pub fn new(root: impl Into<PathBuf>) -> StudyDir {
        StudyDir { root: root.into() }
    }

    /// The directory itself.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `DIR/study.toml`.
    pub fn manifest(&self) -> PathBuf {
        self.root.join(MANIFEST)
    }

    /// `DIR/run-<seed>.mcap`: the finished record of the run of `seed`.
    pub fn run(&self, seed: u64) -> PathBuf {
        self.root.join(format!("run-{seed}.mcap"))
    }

    /// `DIR/run-<seed>.mcap.partial`: that run's record while it is written.
    pub fn partial(&self, seed: u64) -> PathBuf {
        self.root.join(format!("run-{seed}.mcap.partial"))
    }

    /// `DIR/logs`.
    pub fn logs(&self) -> PathBuf {
        self.root.join(LOGS)
    }

    /// `DIR/logs/run-<seed>.log`: a local run's messages.
    pub fn log(&self, seed: u64) -> PathBuf {
        self.logs().join(format!("run-{seed}.log"))
    }

    /// `DIR/logs/run-<seed>.jsonl`: a local run's progress events.
    pub fn progress(&self, seed: u64) -> PathBuf {
        self.logs().join(format!("run-{seed}.jsonl"))
    }

    /// The `--output` pattern of the Slurm array's tasks.
    pub fn slurm_task_log(&self) -> PathBuf {
        self.logs().join("slurm-%A_%a.log")
    }

    /// The `--output` pattern of the Slurm analysis job.
    pub fn slurm_analysis_log(&self) -> PathBuf {
        self.logs().join("analysis-%j.log")
    }

    /// Where the run of `seed` stands.
    pub fn status(&self, seed: u64) -> RunStatus {
        if self.run(seed).is_file() {
            RunStatus::Finished
        } else if self.partial(seed).is_file() {
            RunStatus::Interrupted
        } else {
            RunStatus::Missing
        }
    }

    /// The manifest, as `M` (evolve's whole manifest, or [`ManifestRuns`]).
    pub fn read_manifest<M: DeserializeOwned>(&self) -> Result<M, StudyDirError> {
        let path = self.manifest();
        let text = std::fs::read_to_string(&path).map_err(|source| StudyDirError::Read {
            path: path.clone(),
            dir: self.root.clone(),
            source,
        })?;
        toml::from_str(&text).map_err(|err| StudyDirError::Parse {
            path,
            message: err.message().to_owned(),
        })
    }

    /// Writes the manifest's text whole or not at all (the directory
    /// created if need be).
    pub fn write_manifest(&self, text: &str) -> Result<(), StudyDirError> {
        let path = self.manifest();
        let write = |source| StudyDirError::Write {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(&self.root).map_err(write)?;
        let temp = self.root.join(format!(".{MANIFEST}.tmp"));
        std::fs::write(&temp, text).map_err(write)?;
        std::fs::rename(&temp, &path).map_err(write)
    }
}

/// Whether `path` is a run's partial record (`run-<seed>.mcap.partial`,
/// the run not finished) rather than its finished one.
pub fn is_partial(path: &Path) -> bool {
    path.extension()
        .is_some_and(|extension| extension == "partial")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_is_finished_only_when_its_record_has_its_final_name() {
        let dir = tempfile::tempdir().expect("dir");
        let study = StudyDir::new(dir.path());
        assert_eq!(study.status(7), RunStatus::Missing);
        std::fs::write(dir.path().join("run-7.mcap.partial"), b"x").expect("write");
        assert_eq!(study.status(7), RunStatus::Interrupted);
        assert!(is_partial(&study.partial(7)));
        std::fs::rename(
            dir.path().join("run-7.mcap.partial"),
            dir.path().join("run-7.mcap"),
        )
        .expect("rename");
        assert_eq!(study.status(7), RunStatus::Finished);
        assert!(!is_partial(&study.run(7)));
        // Another seed's record says nothing of this one.
        assert_eq!(study.status(8), RunStatus::Missing);
    }

    #[test]
    fn the_runs_of_a_manifest_are_read_without_its_settings() {
        let dir = tempfile::tempdir().expect("dir");
        let study = StudyDir::new(dir.path().join("s"));
        let err = study.read_manifest::<ManifestRuns>().expect_err("none");
        assert!(err.to_string().contains("study.toml"), "{err}");
        study
            .write_manifest(
                "software_version = \"0.4.0\"\nbase_seed = 3\nseeds = [3, 4]\nsettings_hash = \"x\"\n[settings]\nseed = 3\n",
            )
            .expect("written");
        let runs: ManifestRuns = study.read_manifest().expect("reads");
        assert_eq!(runs.seeds, [3, 4]);
        assert_eq!(runs.base_seed, 3);
        assert!(!dir.path().join("s/.study.toml.tmp").exists());
        std::fs::write(study.manifest(), "seeds = \"no\"").expect("write");
        let err = study.read_manifest::<ManifestRuns>().expect_err("bad");
        assert!(err.to_string().contains("not a study manifest"), "{err}");
    }
}
