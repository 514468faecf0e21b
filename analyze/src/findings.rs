//! A study's findings (section 4, Fig. 5) from its directory: one row per
//! run (its best gait: fitness, the generation it appeared, cycle period,
//! both dynamic fractions, speed; evaluations; run time) and the paper's
//! claims as numbers over every gait of every run: the rank correlation of
//! fitness and dynamic fraction among fit gaits and among the rest, the
//! spread of cycle periods among fit gaits, and the best speed beside the
//! paper's 28 cm/s hardware gait.
//!
//! The directory is what `evolve study` writes, laid out as
//! [`nonaped_schemas::study_dir`] says: only the manifest's seeds are read
//! from it (not the settings), so this crate needs nothing of `evolve`.

use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use arrow::error::ArrowError;
use nonaped_schemas::study_dir::{ManifestRuns, RunStatus, StudyDir, StudyDirError, is_partial};
use serde::Serialize;

use crate::metrics::{EvaluationMetrics, RecordAnalysis, by_fitness};
use crate::table::{column, table};

/// The paper's fastest hardware gait (Fig. 7: "a speed of 28cm/sec").
pub const PAPER_SPEED_CM_S: f64 = 28.0;

/// By default a gait is fit when its fitness is at least this share of the
/// study's best.
pub const DEFAULT_FIT_SHARE: f64 = 0.5;

/// Errors of a study's directory.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Dir(#[from] StudyDirError),
    #[error(
        "no run of the study in {dir} is finished yet ({runs} runs; evolve study status says which)"
    )]
    NothingFinished { dir: PathBuf, runs: usize },
}

/// One run of a study, as its directory holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyRun {
    pub index: usize,
    pub seed: u64,
    /// `run-<seed>.mcap`.
    pub path: PathBuf,
    /// Whether that file is there (the run is finished).
    pub finished: bool,
    /// `run-<seed>.mcap.partial`, where the run is not finished but started
    /// (running now, stopped or killed): readable up to its last evaluation.
    pub partial: Option<PathBuf>,
}

impl StudyRun {
    /// The record to read: the finished one, or with `unfinished` the
    /// partial one.
    pub fn record(&self, unfinished: bool) -> Option<&Path> {
        if self.finished {
            Some(&self.path)
        } else if unfinished {
            self.partial.as_deref()
        } else {
            None
        }
    }
}

/// The runs the manifest in `dir` names, finished or not.
pub fn study_runs(dir: &Path) -> Result<Vec<StudyRun>, StudyError> {
    let study = StudyDir::new(dir);
    let runs: ManifestRuns = study.read_manifest()?;
    Ok(runs
        .seeds
        .iter()
        .enumerate()
        .map(|(index, &seed)| {
            let status = study.status(seed);
            StudyRun {
                index,
                seed,
                finished: status == RunStatus::Finished,
                partial: (status == RunStatus::Interrupted).then(|| study.partial(seed)),
                path: study.run(seed),
            }
        })
        .collect())
}

/// One row of the table of runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRow {
    pub seed: u64,
    /// Whether the run is finished (else read from its partial record).
    pub finished: bool,
    pub record: String,
    /// The best gait's fitness (`m` in simulation, `px` on hardware).
    pub best_fitness: Option<f64>,
    /// The generation in which it was first evaluated.
    pub best_generation: Option<u32>,
    pub best_evaluation_id: Option<u64>,
    pub best_genome_id: Option<u64>,
    pub cycle_period: Option<u32>,
    pub dynamic_fraction: Option<f64>,
    pub dynamic_fraction_support: Option<f64>,
    /// The best gait's speed over its gait steps, cm/s (simulation).
    pub speed_cm_s: Option<f64>,
    pub evaluations: u64,
    pub generations: u64,
    /// Wall-clock seconds of the run's sessions (where the record says).
    pub wall_time_s: Option<f64>,
}

/// Seconds of a record's gait (the steps fitness is measured over).
fn gait_seconds(analysis: &RecordAnalysis) -> f64 {
    let run = &analysis.run;
    f64::from(run.gait_steps) * run.control_step_ns as f64 / 1e9
}

/// The speed of a fitness (metres over the gait) in cm/s.
fn speed_cm_s(metrics: &EvaluationMetrics, gait_s: f64) -> Option<f64> {
    (metrics.fitness_unit == "m" && gait_s > 0.0).then(|| metrics.fitness * 100.0 / gait_s)
}

impl RunRow {
    /// The row of one run's record.
    pub fn of(seed: u64, analysis: &RecordAnalysis) -> RunRow {
        let finished = !is_partial(&analysis.path);
        // Fittest first, ties to the earliest evaluation: the one that
        // appeared first.
        let best = analysis
            .evaluations
            .iter()
            .filter(|e| e.ok)
            .min_by(|a, b| by_fitness(a, b));
        RunRow {
            seed,
            finished,
            record: analysis.path.display().to_string(),
            best_fitness: best.map(|b| b.fitness),
            best_generation: best.map(|b| b.generation),
            best_evaluation_id: best.map(|b| b.evaluation_id),
            best_genome_id: best.map(|b| b.genome_id),
            cycle_period: best.and_then(|b| b.cycle_period),
            dynamic_fraction: best.and_then(|b| b.dynamic_fraction),
            dynamic_fraction_support: best.and_then(|b| b.dynamic_fraction_support),
            speed_cm_s: best.and_then(|b| speed_cm_s(b, gait_seconds(analysis))),
            evaluations: analysis.evaluations.len() as u64,
            generations: analysis.generations.len() as u64,
            wall_time_s: analysis.timing.map(|t| t.wall_time_s),
        }
    }
}

/// The table of runs, for the table's outputs.
pub fn runs_table(rows: &[RunRow]) -> Result<RecordBatch, ArrowError> {
    table(vec![
        column("seed", rows, |r| r.seed),
        column("finished", rows, |r| r.finished),
        column("best_fitness", rows, |r| r.best_fitness),
        column("best_generation", rows, |r| r.best_generation),
        column("best_genome_id", rows, |r| r.best_genome_id),
        column("cycle_period", rows, |r| r.cycle_period),
        column("dynamic_fraction", rows, |r| r.dynamic_fraction),
        column("dynamic_fraction_support", rows, |r| {
            r.dynamic_fraction_support
        }),
        column("speed_cm_s", rows, |r| r.speed_cm_s),
        column("evaluations", rows, |r| r.evaluations),
        column("generations", rows, |r| r.generations),
        column("wall_time_s", rows, |r| r.wall_time_s),
        column("best_evaluation_id", rows, |r| r.best_evaluation_id),
        column("record", rows, |r| r.record.as_str()),
    ])
}

/// Spearman's rank correlation: Pearson's of the ranks, ties given their
/// mean rank. `None` for fewer than three pairs or a constant side.
pub fn spearman(pairs: &[(f64, f64)]) -> Option<f64> {
    if pairs.len() < 3 {
        return None;
    }
    let ranks = |values: Vec<f64>| -> Vec<f64> {
        let mut order: Vec<usize> = (0..values.len()).collect();
        order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
        let mut ranks = vec![0.0; values.len()];
        let mut i = 0;
        while i < order.len() {
            let mut j = i + 1;
            while j < order.len() && values[order[j]] == values[order[i]] {
                j += 1;
            }
            // Ranks i+1 ..= j, shared.
            let mean = (i + 1 + j) as f64 / 2.0;
            for &k in &order[i..j] {
                ranks[k] = mean;
            }
            i = j;
        }
        ranks
    };
    let x = ranks(pairs.iter().map(|p| p.0).collect());
    let y = ranks(pairs.iter().map(|p| p.1).collect());
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(&y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// A quantile by linear interpolation between order statistics (the
/// "type 7" of R and NumPy's default) of sorted values.
pub fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let h = (sorted.len() - 1) as f64 * q.clamp(0.0, 1.0);
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    Some(sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo]))
}

/// A rank correlation over a group of gaits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Correlation {
    /// Gaits with both values.
    pub gaits: usize,
    pub rho: Option<f64>,
}

impl Correlation {
    fn of<'a>(
        gaits: impl Iterator<Item = &'a EvaluationMetrics>,
        value: impl Fn(&EvaluationMetrics) -> Option<f64>,
    ) -> Correlation {
        let pairs: Vec<(f64, f64)> = gaits.filter_map(|g| Some((g.fitness, value(g)?))).collect();
        Correlation {
            gaits: pairs.len(),
            rho: spearman(&pairs),
        }
    }
}

/// A mean over a group of gaits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Mean {
    /// Gaits with the value.
    pub gaits: usize,
    pub mean: Option<f64>,
}

impl Mean {
    fn of(values: &[f64]) -> Mean {
        Mean {
            gaits: values.len(),
            mean: (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64),
        }
    }
}

/// The Wilcoxon–Mann–Whitney rank-sum test of two groups: whether one's
/// values tend to be larger than the other's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RankSum {
    /// U of the first group: the pairs (one value of each group) in which
    /// the first group's is larger, ties counting a half.
    pub u: f64,
    /// The normal approximation's z, with the tie and continuity
    /// corrections (positive: the first group's values larger).
    pub z: f64,
    /// Two-sided p-value of that z.
    pub p: f64,
}

/// The rank-sum test of `a` against `b` (as `scipy.stats.mannwhitneyu`
/// with its asymptotic method computes it), or none when a group is empty
/// or every value is the same.
pub fn rank_sum(a: &[f64], b: &[f64]) -> Option<RankSum> {
    let (n1, n2) = (a.len() as f64, b.len() as f64);
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let mut all: Vec<(f64, bool)> = a
        .iter()
        .map(|&v| (v, true))
        .chain(b.iter().map(|&v| (v, false)))
        .collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    let n = n1 + n2;
    let (mut rank_sum_a, mut ties) = (0.0, 0.0);
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        // Ranks i+1 ..= j+1 shared.
        let rank = (i + j) as f64 / 2.0 + 1.0;
        let t = (j - i + 1) as f64;
        ties += t * t * t - t;
        rank_sum_a += rank * all[i..=j].iter().filter(|x| x.1).count() as f64;
        i = j + 1;
    }
    let u = rank_sum_a - n1 * (n1 + 1.0) / 2.0;
    let mean = n1 * n2 / 2.0;
    let variance = n1 * n2 / 12.0 * ((n + 1.0) - ties / (n * (n - 1.0)));
    if variance <= 0.0 {
        return None;
    }
    let sigma = variance.sqrt();
    let off = u - mean;
    let z = off.signum() * (off.abs() - 0.5).max(0.0) / sigma;
    let p = (erfc(z.abs() / std::f64::consts::SQRT_2)).min(1.0);
    Some(RankSum { u, z, p })
}

/// The complementary error function (Chebyshev fit of Numerical Recipes'
/// `erfcc`: relative error under 1.2e-7 everywhere).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// The spread of the fit gaits' cycle periods (time steps).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub gaits: usize,
    pub distinct: usize,
    pub min: Option<f64>,
    pub q1: Option<f64>,
    pub median: Option<f64>,
    pub q3: Option<f64>,
    pub max: Option<f64>,
}

impl Spread {
    fn of(mut values: Vec<f64>) -> Spread {
        values.sort_by(f64::total_cmp);
        let mut distinct = values.clone();
        distinct.dedup();
        Spread {
            gaits: values.len(),
            distinct: distinct.len(),
            min: values.first().copied(),
            q1: quantile(&values, 0.25),
            median: quantile(&values, 0.5),
            q3: quantile(&values, 0.75),
            max: values.last().copied(),
        }
    }
}

/// The best speed of the study.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BestSpeed {
    pub seed: u64,
    pub evaluation_id: u64,
    pub genome_id: u64,
    pub fitness_m: f64,
    pub speed_cm_s: f64,
    /// `speed_cm_s / 28`.
    pub of_paper_hardware_gait: f64,
}

/// The paper's findings, as numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Findings {
    pub runs: usize,
    pub runs_analysed: usize,
    /// Seeds of the runs not finished and not analysed.
    pub runs_not_finished: Vec<u64>,
    /// Seeds of the runs not finished, analysed as far as their partial
    /// records go (`--unfinished`).
    pub runs_partial: Vec<u64>,
    /// Completed evaluations of every run analysed: Fig. 5's points.
    pub gaits: usize,
    /// The best fitness of the study.
    pub best_fitness: Option<f64>,
    /// A gait is fit when its fitness is at least this.
    pub fit_threshold: Option<f64>,
    /// How the threshold was chosen.
    pub fit_rule: String,
    pub fit_gaits: usize,
    /// Fitness against dynamic fraction over every gait (Fig. 5b's
    /// finding: fitter gaits are more dynamic).
    pub correlation_all: Correlation,
    /// The mean dynamic fraction of the fit gaits and of the rest, and the
    /// rank-sum test of the one against the other.
    pub dynamic_fraction_fit: Mean,
    pub dynamic_fraction_rest: Mean,
    pub dynamic_fraction_rank_sum: Option<RankSum>,
    /// Fitness against dynamic fraction within each group.
    pub correlation_fit: Correlation,
    pub correlation_rest: Correlation,
    /// Fitness against the support-polygon dynamic fraction.
    pub correlation_support_fit: Correlation,
    pub correlation_support_rest: Correlation,
    pub cycle_period_fit: Spread,
    pub best_speed: Option<BestSpeed>,
}

/// How fit gaits are told from the rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FitRule {
    /// At least this share of the study's best fitness.
    ShareOfBest(f64),
    /// At least this fitness.
    AtLeast(f64),
}

/// The findings over `analyses` (each with its seed); `runs` is the
/// study's size and `not_finished` the seeds not analysed.
pub fn findings(
    analyses: &[(u64, RecordAnalysis)],
    runs: usize,
    not_finished: Vec<u64>,
    rule: FitRule,
) -> Findings {
    let runs_partial = analyses
        .iter()
        .filter(|(_, a)| is_partial(&a.path))
        .map(|(seed, _)| *seed)
        .collect();
    let gaits: Vec<(u64, &RecordAnalysis, &EvaluationMetrics)> = analyses
        .iter()
        .flat_map(|(seed, a)| {
            a.evaluations
                .iter()
                .filter(|e| e.ok)
                .map(move |e| (*seed, a, e))
        })
        .collect();
    let best = gaits.iter().min_by(|a, b| by_fitness(a.2, b.2));
    let best_fitness = best.map(|b| b.2.fitness);
    let (threshold, fit_rule) = match rule {
        FitRule::ShareOfBest(share) => (
            best_fitness.map(|b| share * b),
            format!("fitness at least {share} of the study's best"),
        ),
        FitRule::AtLeast(value) => (Some(value), format!("fitness at least {value}")),
    };
    let is_fit = |g: &EvaluationMetrics| threshold.is_some_and(|t| g.fitness >= t);
    let fit = || gaits.iter().map(|g| g.2).filter(|g| is_fit(g));
    let rest = || gaits.iter().map(|g| g.2).filter(|g| !is_fit(g));
    let fractions = |group: &mut dyn Iterator<Item = &EvaluationMetrics>| -> Vec<f64> {
        group.filter_map(|g| g.dynamic_fraction).collect()
    };
    let (fit_fractions, rest_fractions) = (fractions(&mut fit()), fractions(&mut rest()));
    let periods: Vec<f64> = fit()
        .filter_map(|g| g.cycle_period.map(f64::from))
        .collect();
    let best_speed = best.and_then(|(seed, analysis, metrics)| {
        let speed = speed_cm_s(metrics, gait_seconds(analysis))?;
        Some(BestSpeed {
            seed: *seed,
            evaluation_id: metrics.evaluation_id,
            genome_id: metrics.genome_id,
            fitness_m: metrics.fitness,
            speed_cm_s: speed,
            of_paper_hardware_gait: speed / PAPER_SPEED_CM_S,
        })
    });
    Findings {
        runs,
        runs_analysed: analyses.len(),
        runs_not_finished: not_finished,
        runs_partial,
        gaits: gaits.len(),
        best_fitness,
        fit_threshold: threshold,
        fit_rule,
        fit_gaits: fit().count(),
        correlation_all: Correlation::of(gaits.iter().map(|g| g.2), |g| g.dynamic_fraction),
        dynamic_fraction_fit: Mean::of(&fit_fractions),
        dynamic_fraction_rest: Mean::of(&rest_fractions),
        dynamic_fraction_rank_sum: rank_sum(&fit_fractions, &rest_fractions),
        correlation_fit: Correlation::of(fit(), |g| g.dynamic_fraction),
        correlation_rest: Correlation::of(rest(), |g| g.dynamic_fraction),
        correlation_support_fit: Correlation::of(fit(), |g| g.dynamic_fraction_support),
        correlation_support_rest: Correlation::of(rest(), |g| g.dynamic_fraction_support),
        cycle_period_fit: Spread::of(periods),
        best_speed,
    }
}

/// A number to `digits` places, or `-`.
fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_owned(), |v| format!("{v:.digits$}"))
}

fn rho(c: &Correlation) -> String {
    format!("ρ = {} over {} gaits", num(c.rho, 3), c.gaits)
}

impl Findings {
    /// The runs and gaits read, and what makes a gait fit.
    fn fmt_runs(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "runs: {} of {} analysed{}",
            self.runs_analysed,
            self.runs,
            if self.runs_not_finished.is_empty() {
                String::new()
            } else {
                format!(
                    " (not finished, left out: seeds {})",
                    crate::comma_list(&self.runs_not_finished)
                )
            }
        )?;
        if !self.runs_partial.is_empty() {
            writeln!(
                f,
                "  of which not finished, read as far as written: seeds {}",
                crate::comma_list(&self.runs_partial)
            )?;
        }
        writeln!(
            f,
            "gaits: {} (every completed evaluation of those runs: Fig. 5's points)",
            self.gaits
        )?;
        writeln!(
            f,
            "fit gaits: {} with fitness ≥ {} ({}; best {})",
            self.fit_gaits,
            num(self.fit_threshold, 4),
            self.fit_rule,
            num(self.best_fitness, 4)
        )
    }

    /// Fig. 5b: fitness against dynamic fraction.
    fn fmt_dynamic(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mean = |m: &Mean| format!("{} over {} gaits", num(m.mean, 3), m.gaits);
        writeln!(
            f,
            "Fig. 5b, fitter gaits are more dynamic: rank correlation of fitness and dynamic fraction (Spearman) {}",
            rho(&self.correlation_all)
        )?;
        writeln!(
            f,
            "  mean dynamic fraction of fit gaits {}, of the rest {}; rank-sum test {}",
            mean(&self.dynamic_fraction_fit),
            mean(&self.dynamic_fraction_rest),
            self.dynamic_fraction_rank_sum
                .map_or("-".to_owned(), |t| format!(
                    "z = {:.2}, two-sided p = {:.2e} (U = {})",
                    t.z, t.p, t.u
                ))
        )?;
        writeln!(
            f,
            "  within each group: fit gaits {}; the rest {}",
            rho(&self.correlation_fit),
            rho(&self.correlation_rest)
        )?;
        writeln!(
            f,
            "  with the support-polygon dynamic fraction: fit gaits {}; the rest {}",
            rho(&self.correlation_support_fit),
            rho(&self.correlation_support_rest)
        )
    }
}

impl std::fmt::Display for Findings {
    /// The findings in sentences, for a terminal.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.fmt_runs(f)?;
        self.fmt_dynamic(f)?;
        let spread = &self.cycle_period_fit;
        writeln!(
            f,
            "cycle periods of fit gaits: {}–{} time steps, quartiles {} / {} / {}, {} distinct",
            num(spread.min, 0),
            num(spread.max, 0),
            num(spread.q1, 1),
            num(spread.median, 1),
            num(spread.q3, 1),
            spread.distinct
        )?;
        match &self.best_speed {
            Some(best) => writeln!(
                f,
                "best speed: {:.2} cm/s (run-{}, evaluation {}, {:.4} m over the gait), {:.2}× the paper's {PAPER_SPEED_CM_S} cm/s hardware gait",
                best.speed_cm_s,
                best.seed,
                best.evaluation_id,
                best.fitness_m,
                best.of_paper_hardware_gait
            ),
            None => writeln!(f, "best speed: - (no gait measured in metres)"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_hand_computed_cases() {
        // Monotone: 1; reversed: -1.
        assert_eq!(
            spearman(&[(1.0, 10.0), (2.0, 20.0), (3.0, 35.0)]),
            Some(1.0)
        );
        assert_eq!(spearman(&[(1.0, 3.0), (2.0, 2.0), (3.0, 1.0)]), Some(-1.0));
        // x ranks 1 2 3 4, y = (0, 1, 1, 2): ranks 1, 2.5, 2.5, 4.
        // Pearson of (1,2,3,4) and (1,2.5,2.5,4): sxy = 4.5, sxx = 5,
        // syy = 4.5, so rho = 4.5 / sqrt(22.5) = 0.948683…
        let rho = spearman(&[(1.0, 0.0), (2.0, 1.0), (3.0, 1.0), (4.0, 2.0)]).expect("defined");
        assert!((rho - 4.5 / 22.5f64.sqrt()).abs() < 1e-12, "{rho}");
        // Constant side, or too few: undefined.
        assert_eq!(spearman(&[(1.0, 5.0), (2.0, 5.0), (3.0, 5.0)]), None);
        assert_eq!(spearman(&[(1.0, 5.0), (2.0, 6.0)]), None);
    }

    #[test]
    fn rank_sum_of_hand_computed_cases() {
        // a = (1, 2), b = (3, 4, 5): no pair where a's is larger, U = 0;
        // mean 3, variance 2·3/12·6 = 3, z = -(3 - 0.5)/√3.
        let t = rank_sum(&[1.0, 2.0], &[3.0, 4.0, 5.0]).expect("defined");
        assert_eq!(t.u, 0.0);
        assert!((t.z + 2.5 / 3f64.sqrt()).abs() < 1e-12, "{t:?}");
        // p = erfc(|z|/√2) = 0.14891467… (the normal's two tails at 1.443).
        assert!((t.p - 0.148_914_67).abs() < 1e-6, "{t:?}");
        // Ties: a = (1, 2, 2), b = (2, 3). Ranks 1, 3, 3 | 3, 5: rank sum
        // of a 7, U = 7 - 6 = 1; n = 5, ties 3³ - 3 = 24, variance
        // 6/12 · (6 - 24/20) = 2.4; z = -(3 - 1 - 0.5)/√2.4.
        let t = rank_sum(&[1.0, 2.0, 2.0], &[2.0, 3.0]).expect("defined");
        assert_eq!(t.u, 1.0);
        assert!((t.z + 1.5 / 2.4f64.sqrt()).abs() < 1e-12, "{t:?}");
        // Nothing to rank, or nothing that differs.
        assert_eq!(rank_sum(&[], &[1.0]), None);
        assert_eq!(rank_sum(&[1.0, 1.0], &[1.0]), None);
        // erfc against tabled values.
        assert!((erfc(0.0) - 1.0).abs() < 1e-7);
        assert!((erfc(1.0) - 0.157_299_207).abs() < 1e-7);
        assert!((erfc(-1.0) - 1.842_700_793).abs() < 1e-7);
        assert!((erfc(5.0) / 1.537_459_794e-12 - 1.0).abs() < 1e-6);
    }

    #[test]
    fn quantiles_interpolate_as_numpy_does() {
        let v = [10.0, 20.0, 30.0, 40.0];
        // numpy.quantile([10,20,30,40], [0.25, 0.5, 0.75]) = 17.5, 25, 32.5
        assert_eq!(quantile(&v, 0.25), Some(17.5));
        assert_eq!(quantile(&v, 0.5), Some(25.0));
        assert_eq!(quantile(&v, 0.75), Some(32.5));
        assert_eq!(quantile(&[7.0], 0.5), Some(7.0));
        assert_eq!(quantile(&[], 0.5), None);
    }
}
