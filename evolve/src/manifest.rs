//! A study's manifest: many independent runs of one set of settings, seed
//! `base + i` for run i, one record per run in one directory. The manifest
//! (`study.toml`) holds the settings, their hash, the seeds and the software
//! version; the directory's layout and what "finished" means are the
//! record contract's ([`nonaped_schemas::study_dir`]). Whatever runs the
//! study (local processes, a Slurm job array) runs run i of the manifest as
//! `evolve study run DIR --index i`; the directory alone says which runs are
//! finished, interrupted or missing.

use std::path::PathBuf;

use nonaped_schemas::study_dir::{RunStatus, StudyDir, StudyDirError};
use serde::{Deserialize, Serialize};

use crate::settings::RunSettings;

/// Errors of a study's manifest.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Dir(#[from] StudyDirError),
    #[error("{path} is not a study manifest: {message}")]
    Parse { path: PathBuf, message: String },
    #[error(
        "{dir} holds another study, whose manifest differs:\n  - {}\nuse another directory, or the same options as that study",
        differences.join("\n  - ")
    )]
    Differs {
        dir: PathBuf,
        differences: Vec<String>,
    },
    #[error("a study needs at least one run")]
    NoRuns,
    #[error("run index {index} is not in the study (its runs are 0..{runs})")]
    Index { index: usize, runs: usize },
    #[error(transparent)]
    Settings(#[from] crate::settings::SettingsError),
}

/// What a study is: its manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The build that wrote it.
    pub software_version: String,
    /// The seed of run 0; run i has seed `base_seed + i`.
    pub base_seed: u64,
    /// Each run's seed, by index.
    pub seeds: Vec<u64>,
    /// FNV-1a (64-bit, hex) of the settings' TOML with the seed 0: equal
    /// settings, equal hash.
    pub settings_hash: String,
    /// Everything a run needs but its seed (the `seed` here is the base seed).
    pub settings: RunSettings,
}

impl Manifest {
    /// The manifest of `runs` runs of `settings`, seeds from `base_seed`.
    pub fn new(
        settings: &RunSettings,
        runs: usize,
        base_seed: u64,
    ) -> Result<Manifest, StudyError> {
        if runs == 0 {
            return Err(StudyError::NoRuns);
        }
        settings.validate()?;
        let settings = RunSettings {
            seed: base_seed,
            ..settings.clone()
        };
        Ok(Manifest {
            software_version: env!("CARGO_PKG_VERSION").to_owned(),
            base_seed,
            seeds: (0..runs as u64)
                .map(|i| base_seed.wrapping_add(i))
                .collect(),
            settings_hash: settings_hash(&settings)?,
            settings,
        })
    }

    /// Reads the manifest of the study in `dir`.
    pub fn read(dir: &StudyDir) -> Result<Manifest, StudyError> {
        let manifest: Manifest = dir.read_manifest()?;
        manifest.settings.validate()?;
        if settings_hash(&manifest.settings)? != manifest.settings_hash {
            return Err(StudyError::Parse {
                path: dir.manifest(),
                message: "its settings_hash does not match its settings (edited by hand?)"
                    .to_owned(),
            });
        }
        Ok(manifest)
    }

    /// Writes the manifest into `dir` (created if need be), or checks it
    /// against the one there: a directory holds one study.
    pub fn write_or_check(&self, dir: &StudyDir) -> Result<(), StudyError> {
        let path = dir.manifest();
        if path.exists() {
            let found = Manifest::read(dir)?;
            let differences = self.differences(&found);
            if differences.is_empty() {
                return Ok(());
            }
            return Err(StudyError::Differs {
                dir: dir.root().to_owned(),
                differences,
            });
        }
        let text = format!(
            "# A study written by evolve study: run i has seed base_seed + i and its\n# record is run-<seed>.mcap beside this file.\n{}",
            toml::to_string(self).map_err(|err| StudyError::Parse {
                path: path.clone(),
                message: err.to_string(),
            })?
        );
        Ok(dir.write_manifest(&text)?)
    }

    /// What differs between this manifest and `other` (found on disk).
    pub fn differences(&self, other: &Manifest) -> Vec<String> {
        let mut out = Vec::new();
        if self.settings_hash != other.settings_hash {
            let ours = self.settings.to_toml_string().unwrap_or_default();
            let theirs = other.settings.to_toml_string().unwrap_or_default();
            let lines: Vec<String> = theirs
                .lines()
                .filter(|l| !ours.lines().any(|o| o == *l) && !l.starts_with("seed"))
                .map(|l| format!("the study's {l}"))
                .collect();
            out.push(format!(
                "settings (hash {} there, {} here){}",
                other.settings_hash,
                self.settings_hash,
                if lines.is_empty() {
                    String::new()
                } else {
                    format!(": {}", lines.join(", "))
                }
            ));
        }
        if self.seeds != other.seeds {
            out.push(format!(
                "seeds: {} runs from {} there, {} runs from {} here",
                other.seeds.len(),
                other.base_seed,
                self.seeds.len(),
                self.base_seed
            ));
        }
        if self.software_version != other.software_version {
            out.push(format!(
                "software version: {} there, {} here",
                other.software_version, self.software_version
            ));
        }
        out
    }

    /// The settings of run `index`.
    pub fn run_settings(&self, index: usize) -> Result<RunSettings, StudyError> {
        let seed = *self.seeds.get(index).ok_or(StudyError::Index {
            index,
            runs: self.seeds.len(),
        })?;
        Ok(RunSettings {
            seed,
            ..self.settings.clone()
        })
    }

    /// Where each run stands, by index.
    pub fn status(&self, dir: &StudyDir) -> Vec<RunStatus> {
        self.seeds.iter().map(|&seed| dir.status(seed)).collect()
    }
}

/// The hash of settings, their seed left out.
fn settings_hash(settings: &RunSettings) -> Result<String, StudyError> {
    let text = RunSettings {
        seed: 0,
        ..settings.clone()
    }
    .to_toml_string()?;
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in text.bytes() {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0100_0000_01b3);
    }
    Ok(format!("{hash:016x}"))
}

/// Indices as Slurm's `--array` wants them: `0-3,7,9-10`.
pub fn array_ranges(indices: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            i += 1;
            end = indices[i];
        }
        out.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    out.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manifest_round_trips_and_a_different_one_is_named() {
        let temp = tempfile::tempdir().expect("dir");
        let dir = &StudyDir::new(temp.path());
        let settings = RunSettings::default();
        let manifest = Manifest::new(&settings, 4, 10).expect("valid");
        assert_eq!(manifest.seeds, [10, 11, 12, 13]);
        manifest.write_or_check(dir).expect("written");
        assert_eq!(Manifest::read(dir).expect("reads"), manifest);
        // The same study again is fine; another is refused.
        manifest.write_or_check(dir).expect("same study");
        let mut other_settings = settings.clone();
        other_settings.ga.population_size = 20;
        let other = Manifest::new(&other_settings, 5, 10).expect("valid");
        let err = other.write_or_check(dir).expect_err("differs");
        let text = err.to_string();
        assert!(text.contains("population_size = 30"), "{text}");
        assert!(
            text.contains("4 runs from 10 there, 5 runs from 10 here"),
            "{text}"
        );
        // The seed is not part of the settings' hash.
        let reseeded = RunSettings {
            seed: 99,
            ..settings
        };
        assert_eq!(
            Manifest::new(&reseeded, 4, 10)
                .expect("valid")
                .settings_hash,
            manifest.settings_hash
        );
    }

    #[test]
    fn array_ranges_are_compact() {
        assert_eq!(array_ranges(&[0, 1, 2, 3, 7, 9, 10]), "0-3,7,9-10");
        assert_eq!(array_ranges(&[5]), "5");
        assert_eq!(array_ranges(&[]), "");
    }
}
