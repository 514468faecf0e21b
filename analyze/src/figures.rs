//! The paper's figures, as PNG or SVG (by the output's extension):
//! Fig. 8 footprints, Fig. 4 progress of a run, Fig. 5 gaits of many runs;
//! one record's fitness against another's (the reality gap); and how a
//! model-assisted run's models converged.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::metrics::EvaluationMetrics;
use crate::model::{Convergence, ParameterTrace, mean_and_spread};
use crate::stability::Stability;
use nonaped_schemas::proto;

/// Font every figure draws its text in (ab_glyph finds no system fonts).
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FONT_NAME: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is bundled and valid: a failure here would be a broken build.
        let _ = plotters::style::register_font(FONT_NAME, FontStyle::Normal, FONT);
    });
}

/// Errors of drawing a figure.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("{0}: the figure's file name must end in .png or .svg")]
    Extension(String),
    #[error("drawing failed: {0}")]
    Draw(String),
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
    #[error("nothing to draw: {0}")]
    Empty(String),
}

fn draw_err<E: std::fmt::Debug>(err: E) -> FigureError {
    FigureError::Draw(format!("{err:?}"))
}

/// A figure that draws itself on any plotters backend.
pub trait Figure {
    /// Size in pixels.
    fn size(&self) -> (u32, u32);
    /// Draws on a white area of [`Figure::size`].
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), FigureError>;
}

/// The formats a figure is drawn in.
enum ImageFormat {
    Png,
    Svg,
}

/// The figure's format by the extension of `path`.
fn format_of(path: &Path) -> Result<ImageFormat, FigureError> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => Ok(ImageFormat::Png),
        Some("svg") => Ok(ImageFormat::Svg),
        _ => Err(FigureError::Extension(path.display().to_string())),
    }
}

/// Refuses a figure path [`render`] would refuse for its extension, so
/// that a command can say so before its work.
pub fn check_path(path: &Path) -> Result<(), FigureError> {
    format_of(path).map(|_| ())
}

/// Renders `figure` to `path`, PNG or SVG by its extension.
pub fn render(path: &Path, figure: &impl Figure) -> Result<(), FigureError> {
    register_font();
    let size = figure.size();
    let format = format_of(path)?;
    let write_error = |message: String| FigureError::Write {
        path: path.display().to_string(),
        message,
    };
    match format {
        ImageFormat::Png => {
            let mut buffer = vec![0u8; size.0 as usize * size.1 as usize * 3];
            {
                let root = BitMapBackend::with_buffer(&mut buffer, size).into_drawing_area();
                root.fill(&WHITE).map_err(draw_err)?;
                figure.draw(&root)?;
                root.present().map_err(draw_err)?;
            }
            image::save_buffer(
                path,
                &buffer,
                size.0,
                size.1,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|err| write_error(err.to_string()))
        }
        ImageFormat::Svg => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
                root.fill(&WHITE).map_err(draw_err)?;
                figure.draw(&root)?;
                root.present().map_err(draw_err)?;
            }
            std::fs::write(path, svg).map_err(|err| write_error(err.to_string()))
        }
    }
}

/// Fig. 8 of the gaits given, each with its label.
#[derive(Debug)]
pub struct Footprint<'a> {
    pub gaits: Vec<(String, &'a EvaluationMetrics)>,
}

impl Figure for Footprint<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 90 + 110 * self.gaits.len().max(1) as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), FigureError> {
        footprint(root, &self.gaits)
    }
}

/// Fig. 4 of one run.
#[derive(Debug)]
pub struct Progress<'a> {
    pub evaluations: Vec<&'a EvaluationMetrics>,
    pub title: String,
}

impl Figure for Progress<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 1100)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), FigureError> {
        progress(root, &self.evaluations, &self.title)
    }
}

/// Fig. 5 of many runs.
#[derive(Debug)]
pub struct Gaits<'a> {
    pub runs: Vec<Vec<&'a EvaluationMetrics>>,
}

impl Figure for Gaits<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), FigureError> {
        gaits(root, &self.runs)
    }
}

const FEET: [&str; 6] = ["LF", "RF", "LC", "RC", "LB", "RB"];

/// Fig. 8: per gait six bands LF RF LC RC LB RB, a line while the foot
/// touches, short boxes where two or fewer feet touch, tall boxes where only
/// an unstable triplet does, the unstable percentage on the right; gaits
/// stacked top to bottom in the order given.
fn footprint<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    gaits: &[(String, &EvaluationMetrics)],
) -> Result<(), FigureError> {
    let (width, height) = root.dim_in_pixel();
    let (left, right, top) = (70i32, 90i32, 40i32);
    let band_height = ((height as i32 - top - 40) / gaits.len().max(1) as i32).max(40);
    let plot_width = width as i32 - left - right;
    root.draw(&Text::new(
        "Footprints: a line while a foot touches; boxes where the robot is statically unstable",
        (left, 10),
        ("sans-serif", 18).into_font(),
    ))
    .map_err(draw_err)?;
    for (g, (name, gait)) in gaits.iter().enumerate() {
        let band = Band {
            y0: top + g as i32 * band_height,
            height: band_height,
            left,
            plot_width,
            steps: gait.contacts.len().max(1) as i32,
        };
        draw_footprint(root, &band, name, gait)?;
    }
    root.draw(&Text::new(
        "gait steps (25 ms each) after the 10 initialisation steps",
        (left, top + gaits.len() as i32 * band_height + 4),
        ("sans-serif", 12).into_font(),
    ))
    .map_err(draw_err)?;
    Ok(())
}

/// Where one gait's band of Fig. 8 is drawn.
struct Band {
    y0: i32,
    height: i32,
    left: i32,
    plot_width: i32,
    steps: i32,
}

impl Band {
    /// The x of the start of gait step `step`.
    fn x(&self, step: usize) -> i32 {
        self.left + step as i32 * self.plot_width / self.steps
    }

    /// Between two feet's lines.
    fn line_gap(&self) -> i32 {
        (self.height - 16) / 7
    }

    /// The y of foot `foot`'s line.
    fn line_y(&self, foot: i32) -> i32 {
        self.y0 + 8 + (foot + 1) * self.line_gap()
    }
}

/// The runs of equal values: start, end (exclusive), value.
fn runs<T: PartialEq + Copy>(values: &[T]) -> Vec<(usize, usize, T)> {
    let mut out: Vec<(usize, usize, T)> = Vec::new();
    for (step, &value) in values.iter().enumerate() {
        match out.last_mut() {
            Some(last) if last.2 == value => last.1 = step + 1,
            _ => out.push((step, step + 1, value)),
        }
    }
    out
}

/// One gait's band: its unstable boxes, its feet's contact lines, its name
/// and its dynamic fraction.
fn draw_footprint<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    band: &Band,
    name: &str,
    gait: &EvaluationMetrics,
) -> Result<(), FigureError> {
    let gap = band.line_gap();
    // Boxes over unstable runs: short for <= 2 feet, tall for triplets.
    let stabilities: Vec<Stability> = gait.stabilities().collect();
    for (start, end, kind) in runs(&stabilities) {
        let (top_y, bottom_y) = match kind {
            Stability::Stable => continue,
            Stability::FewFeet => (band.line_y(2) - gap / 2, band.line_y(3) + gap / 2),
            Stability::UnstableTriplet => (band.line_y(0) - gap / 2, band.line_y(5) + gap / 2),
        };
        root.draw(&Rectangle::new(
            [(band.x(start), top_y), (band.x(end), bottom_y)],
            ShapeStyle::from(&RGBColor(200, 40, 40)).stroke_width(1),
        ))
        .map_err(draw_err)?;
    }
    let label = ("sans-serif", 12).into_font();
    for (foot, foot_name) in FEET.iter().enumerate() {
        let y = band.line_y(foot as i32);
        root.draw(&Text::new(
            *foot_name,
            (band.left - 28, y - 6),
            label.clone(),
        ))
        .map_err(draw_err)?;
        let touching: Vec<bool> = gait.contacts.iter().map(|c| c >> foot & 1 == 1).collect();
        for (start, end, _) in runs(&touching).into_iter().filter(|run| run.2) {
            root.draw(&PathElement::new(
                vec![(band.x(start), y), (band.x(end), y)],
                ShapeStyle::from(&RGBColor(20, 20, 20)).stroke_width(2),
            ))
            .map_err(draw_err)?;
        }
    }
    root.draw(&Text::new(
        name.to_owned(),
        (4, band.y0 + 4),
        ("sans-serif", 13).into_font(),
    ))
    .map_err(draw_err)?;
    let percent = gait
        .dynamic_fraction
        .map_or("-".to_owned(), |d| format!("{:.1}%", d * 100.0));
    root.draw(&Text::new(
        percent,
        (
            band.left + band.plot_width + 12,
            band.y0 + band.height / 2 - 8,
        ),
        ("sans-serif", 15).into_font(),
    ))
    .map_err(draw_err)?;
    let bottom = band.y0 + band.height - 4;
    root.draw(&PathElement::new(
        vec![(band.left, bottom), (band.left + band.plot_width, bottom)],
        ShapeStyle::from(&RGBColor(210, 210, 210)).stroke_width(1),
    ))
    .map_err(draw_err)
}

/// One generation's best: fitness, cycle period and dynamic fraction of the
/// best genome evaluated up to it (the shielded top five keep it).
fn best_per_generation<'a>(
    evaluations: &[&'a EvaluationMetrics],
) -> Vec<(u32, &'a EvaluationMetrics)> {
    let mut sorted: Vec<&EvaluationMetrics> =
        evaluations.iter().copied().filter(|e| e.ok).collect();
    sorted.sort_by_key(|e| (e.generation, e.evaluation_id));
    let mut best: Option<&EvaluationMetrics> = None;
    let mut out: Vec<(u32, &EvaluationMetrics)> = Vec::new();
    for evaluation in sorted {
        if best.is_none_or(|b| evaluation.fitness > b.fitness) {
            best = Some(evaluation);
        }
        if let Some(b) = best {
            match out.last_mut() {
                Some(last) if last.0 == evaluation.generation => last.1 = b,
                _ => out.push((evaluation.generation, b)),
            }
        }
    }
    out
}

type Metric = fn(&EvaluationMetrics) -> Option<f64>;

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        (0.0, 1.0)
    } else if (hi - lo).abs() < 1e-12 {
        (lo - 0.5, hi + 0.5)
    } else {
        let pad = (hi - lo) * 0.05;
        (lo - pad, hi + pad)
    }
}

/// The unit of the evaluations' fitness: `m`, `px`, or both when a figure
/// mixes simulated and hardware runs.
fn fitness_unit(evaluations: &[&EvaluationMetrics]) -> &'static str {
    let first = evaluations.first().map_or("m", |e| e.fitness_unit);
    if evaluations.iter().all(|e| e.fitness_unit == first) {
        first
    } else {
        "m or px"
    }
}

/// An x axis of generations 0 ..= `last`, half a generation either side,
/// ticked at whole generations only ([`generation_ticks`]).
struct GenerationAxis {
    inner: plotters::coord::types::RangedCoordf64,
    ticks: Vec<f64>,
}

impl GenerationAxis {
    fn new(last: u32) -> GenerationAxis {
        GenerationAxis {
            inner: (-0.5..f64::from(last) + 0.5).into(),
            ticks: generation_ticks(last),
        }
    }
}

impl plotters::coord::ranged1d::Ranged for GenerationAxis {
    type ValueType = f64;
    type FormatOption = plotters::coord::ranged1d::DefaultFormatting;

    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<Hint: plotters::coord::ranged1d::KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        // The bold ticks only: no light mesh lines between generations.
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }
}

/// The x axis's ticks of generations 0 ..= `last`: whole generations only,
/// ten at most, a step of 1, 2 or 5 times a power of ten.
pub fn generation_ticks(last: u32) -> Vec<f64> {
    let last = u64::from(last);
    let step = [1u64, 2, 5]
        .iter()
        .flat_map(|&m| (0..11).map(move |e| m * 10u64.pow(e)))
        .filter(|&step| last / step < 10)
        .min()
        .unwrap_or(1);
    (0..=last / step).map(|i| (i * step) as f64).collect()
}

/// Fig. 4: (a) fitness of every evaluated genome with the best per
/// generation joined by a line, (b) cycle period, (c) dynamic fraction.
fn progress<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    evaluations: &[&EvaluationMetrics],
    title: &str,
) -> Result<(), FigureError> {
    let fitness = format!("fitness ({})", fitness_unit(evaluations));
    let panels: [(&str, &str, Metric); 3] = [
        ("a", &fitness, |e| Some(e.fitness)),
        ("b", "cycle period (steps)", |e| {
            e.cycle_period.map(f64::from)
        }),
        ("c", "dynamic fraction", |e| e.dynamic_fraction),
    ];
    let best = best_per_generation(evaluations);
    let last_generation = evaluations.iter().map(|e| e.generation).max().unwrap_or(0);
    let (header, body) = root.split_vertically(30);
    header
        .draw(&Text::new(
            title.to_owned(),
            (60, 6),
            ("sans-serif", 18).into_font(),
        ))
        .map_err(draw_err)?;
    for (area, (letter, label, metric)) in body.split_evenly((3, 1)).iter().zip(panels) {
        let points: Vec<(f64, f64)> = evaluations
            .iter()
            .filter(|e| e.ok)
            .filter_map(|e| metric(e).map(|v| (f64::from(e.generation), v)))
            .collect();
        let (lo, hi) = range(points.iter().map(|p| p.1));
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .caption(format!("{letter}: {label}"), ("sans-serif", 15))
            .build_cartesian_2d(GenerationAxis::new(last_generation), lo..hi)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("generation")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc(label)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(draw_err)?;
        chart
            .draw_series(
                points
                    .iter()
                    .map(|&p| Circle::new(p, 2, RGBColor(70, 110, 200).filled())),
            )
            .map_err(draw_err)?;
        let line: Vec<(f64, f64)> = best
            .iter()
            .filter_map(|(g, e)| metric(e).map(|v| (f64::from(*g), v)))
            .collect();
        chart
            .draw_series(LineSeries::new(
                line,
                ShapeStyle::from(&RGBColor(200, 40, 40)).stroke_width(2),
            ))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Fig. 5: (a) cycle period against fitness, (b) dynamic fraction against
/// fitness, for every gait of every run given (one colour per run).
fn gaits<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    runs: &[Vec<&EvaluationMetrics>],
) -> Result<(), FigureError> {
    let panels: [(&str, &str, Metric); 2] = [
        ("a", "cycle period (steps)", |e| {
            e.cycle_period.map(f64::from)
        }),
        ("b", "dynamic fraction", |e| e.dynamic_fraction),
    ];
    let all: Vec<&EvaluationMetrics> = runs.iter().flatten().copied().filter(|e| e.ok).collect();
    let (fit_lo, fit_hi) = range(all.iter().map(|e| e.fitness));
    for (area, (letter, label, metric)) in root.split_evenly((1, 2)).iter().zip(panels) {
        let (lo, hi) = range(all.iter().filter_map(|e| metric(e)));
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .caption(
                format!("{letter}: {label} against fitness"),
                ("sans-serif", 16),
            )
            .build_cartesian_2d(fit_lo..fit_hi, lo..hi)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(format!("fitness ({})", fitness_unit(&all)))
            .y_desc(label)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(draw_err)?;
        for (i, run) in runs.iter().enumerate() {
            let color = Palette99::pick(i).mix(0.8);
            chart
                .draw_series(
                    run.iter()
                        .filter(|e| e.ok)
                        .filter_map(|e| metric(e).map(|v| (e.fitness, v)))
                        .map(|p| Circle::new(p, 2, color.filled())),
                )
                .map_err(draw_err)?;
        }
    }
    Ok(())
}

/// One fitness against the other for the genomes of two records (`analyze
/// compare`): the first record's along x, the second's along y, with the
/// rank correlation in the caption.
#[derive(Debug)]
pub struct FitnessPairs<'a> {
    pub pairs: &'a [(f64, f64)],
    pub label_a: String,
    pub label_b: String,
    pub rank_correlation: Option<f64>,
}

impl Figure for FitnessPairs<'_> {
    fn size(&self) -> (u32, u32) {
        (640, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), FigureError> {
        if self.pairs.is_empty() {
            return Err(FigureError::Empty("no genome in both records".to_owned()));
        }
        let (x_lo, x_hi) = range(self.pairs.iter().map(|p| p.0));
        let (y_lo, y_hi) = range(self.pairs.iter().map(|p| p.1));
        let caption = match self.rank_correlation {
            Some(rho) => format!(
                "fitness against fitness, {} genomes, Spearman ρ = {rho:.3}",
                self.pairs.len()
            ),
            None => format!("fitness against fitness, {} genomes", self.pairs.len()),
        };
        let mut chart = ChartBuilder::on(root)
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(64)
            .caption(caption, ("sans-serif", 16))
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(&self.label_a)
            .y_desc(&self.label_b)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(draw_err)?;
        chart
            .draw_series(
                self.pairs
                    .iter()
                    .map(|&p| Circle::new(p, 3, Palette99::pick(0).mix(0.8).filled())),
            )
            .map_err(draw_err)?;
        Ok(())
    }
}

/// How a model-assisted run's models converged (`analyze model
/// --figure`): (a) per trial the distance the candidates predicted (mean,
/// ± their spread, coloured by why the trial was chosen) and the one the
/// camera measured; (b) each trial's fitness and the best so far; then a
/// panel per fitted parameter, over its box: each candidate's value at
/// each model step, their mean, the record's value (dashed) and the
/// robot's true one where known (green).
#[derive(Debug)]
pub struct ModelConvergence<'a> {
    pub convergence: &'a Convergence,
    pub title: String,
}

const PARAMETER_COLUMNS: usize = 3;

impl ModelConvergence<'_> {
    fn parameter_rows(&self) -> usize {
        self.convergence
            .parameters
            .len()
            .div_ceil(PARAMETER_COLUMNS)
    }
}

impl Figure for ModelConvergence<'_> {
    fn size(&self) -> (u32, u32) {
        (1500, 40 + 340 + 250 * self.parameter_rows() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), FigureError> {
        let c = self.convergence;
        if c.trials.is_empty() {
            return Err(FigureError::Empty(
                "the record holds no model step".to_owned(),
            ));
        }
        let (header, body) = root.split_vertically(40);
        header
            .draw(&Text::new(
                self.title.clone(),
                (60, 10),
                ("sans-serif", 18).into_font(),
            ))
            .map_err(draw_err)?;
        let (top, grid) = body.split_vertically(340);
        let (left, right) = top.split_horizontally(900);
        let last = c.trials.iter().map(|t| t.trial).max().unwrap_or(1);
        let trials = 0.5..f64::from(last) + 0.5;
        distance_panel(&left, c, trials.clone())?;
        fitness_panel(&right, c, trials.clone())?;
        let rows = self.parameter_rows().max(1);
        for (area, trace) in grid
            .split_evenly((rows, PARAMETER_COLUMNS))
            .iter()
            .zip(&c.parameters)
        {
            parameter_panel(area, trace, trials.clone())?;
        }
        Ok(())
    }
}

const MEASURED: RGBColor = RGBColor(20, 20, 20);
const TRUTH: RGBColor = RGBColor(30, 150, 60);

fn choice_color(choice: proto::ModelChoice) -> RGBColor {
    match choice {
        proto::ModelChoice::Explore => RGBColor(70, 110, 200),
        proto::ModelChoice::Exploit => RGBColor(220, 120, 20),
        _ => RGBColor(150, 150, 150),
    }
}

fn distance_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    c: &Convergence,
    trials: std::ops::Range<f64>,
) -> Result<(), FigureError> {
    let top = c
        .trials
        .iter()
        .flat_map(|t| [t.measured_m, t.predicted.map(|(m, s)| m + s)])
        .flatten()
        .fold(0.0f64, f64::max);
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(34)
        .y_label_area_size(60)
        .caption(
            "a: distance per trial, the models' prediction (mean ± spread) and the camera's",
            ("sans-serif", 15),
        )
        .build_cartesian_2d(trials, 0.0..(top * 1.08).max(0.01))
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("hardware trial")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("marker distance, at rest to at rest (m)")
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(draw_err)?;
    let predicted: Vec<(f64, f64, f64, RGBColor)> = c
        .trials
        .iter()
        .filter_map(|t| {
            let (mean, spread) = t.predicted?;
            Some((f64::from(t.trial), mean, spread, choice_color(t.choice)))
        })
        .collect();
    chart
        .draw_series(predicted.iter().map(|&(x, mean, spread, color)| {
            PathElement::new(
                vec![(x, mean - spread), (x, mean + spread)],
                color.stroke_width(2),
            )
        }))
        .map_err(draw_err)?;
    for (choice, name) in [
        (proto::ModelChoice::Explore, "predicted, exploring (κ > 0)"),
        (proto::ModelChoice::Exploit, "predicted, exploiting (κ ≤ 0)"),
    ] {
        let color = choice_color(choice);
        chart
            .draw_series(
                predicted
                    .iter()
                    .filter(|p| p.3 == color)
                    .map(|&(x, mean, _, _)| {
                        EmptyElement::at((x, mean))
                            + Rectangle::new([(-4, -4), (4, 4)], color.filled())
                    }),
            )
            .map_err(draw_err)?
            .label(name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 4), (x + 8, y + 4)], color.filled()));
    }
    chart
        .draw_series(c.trials.iter().filter_map(|t| {
            let color = choice_color(t.choice);
            let style = if t.predicted.is_some() {
                MEASURED.filled()
            } else {
                color.filled()
            };
            Some(Circle::new((f64::from(t.trial), t.measured_m?), 4, style))
        }))
        .map_err(draw_err)?
        .label("measured (grey: a random initial trial)")
        .legend(|(x, y)| Circle::new((x + 4, y), 4, MEASURED.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(200, 200, 200))
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(draw_err)
}

fn fitness_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    c: &Convergence,
    trials: std::ops::Range<f64>,
) -> Result<(), FigureError> {
    let (lo, hi) = range(c.trials.iter().filter_map(|t| t.fitness));
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(34)
        .y_label_area_size(60)
        .caption(
            "b: fitness per trial, and the best so far",
            ("sans-serif", 15),
        )
        .build_cartesian_2d(trials, lo.min(0.0)..hi)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("hardware trial")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc(format!("fitness ({})", c.fitness_unit))
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(c.trials.iter().filter_map(|t| {
            Some(Circle::new(
                (f64::from(t.trial), t.fitness?),
                3,
                choice_color(t.choice).filled(),
            ))
        }))
        .map_err(draw_err)?;
    let best: Vec<(f64, f64)> = c
        .trials
        .iter()
        .filter_map(|t| Some((f64::from(t.trial), t.best_fitness?)))
        .collect();
    chart
        .draw_series(LineSeries::new(
            best,
            ShapeStyle::from(&RGBColor(200, 40, 40)).stroke_width(2),
        ))
        .map_err(draw_err)?;
    Ok(())
}

fn parameter_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    trace: &ParameterTrace,
    trials: std::ops::Range<f64>,
) -> Result<(), FigureError> {
    let short = trace.key.rsplit('.').next().unwrap_or(&trace.key);
    let digits = |v: f64| {
        if v.abs() >= 10.0 {
            1
        } else if v.abs() >= 0.1 {
            3
        } else {
            4
        }
    };
    let show = |v: f64| format!("{v:.*}", digits(v));
    let mut caption = match trace.last() {
        Some((mean, spread)) => format!("{short}: {} ± {spread:.*}", show(mean), digits(mean)),
        None => short.to_owned(),
    };
    if let Some(truth) = trace.truth {
        caption += &format!(" (truth {})", show(truth));
    }
    let (low, high) = trace.bounds;
    let (low, high) = if high > low {
        (low, high)
    } else {
        (low - 0.5, low + 0.5)
    };
    let (x0, x1) = (trials.start, trials.end);
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(56)
        .caption(caption, ("sans-serif", 14))
        .build_cartesian_2d(trials, low..high)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| show(*y))
        .light_line_style(RGBColor(245, 245, 245))
        .label_style(("sans-serif", 11))
        .draw()
        .map_err(draw_err)?;
    if let Some(record) = trace.record {
        chart
            .draw_series(DashedLineSeries::new(
                [(x0, record), (x1, record)],
                6,
                4,
                RGBColor(120, 120, 120).stroke_width(1),
            ))
            .map_err(draw_err)?;
    }
    if let Some(truth) = trace.truth {
        chart
            .draw_series(LineSeries::new(
                [(x0, truth), (x1, truth)],
                TRUTH.stroke_width(2),
            ))
            .map_err(draw_err)?;
    }
    chart
        .draw_series(trace.steps.iter().flat_map(|(trial, values)| {
            values.iter().map(move |&v| {
                Circle::new(
                    (f64::from(*trial), v),
                    2,
                    RGBColor(70, 110, 200).mix(0.6).filled(),
                )
            })
        }))
        .map_err(draw_err)?;
    let means: Vec<(f64, f64)> = trace
        .steps
        .iter()
        .filter_map(|(trial, values)| Some((f64::from(*trial), mean_and_spread(values)?.0)))
        .collect();
    chart
        .draw_series(LineSeries::new(
            means,
            RGBColor(70, 110, 200).stroke_width(2),
        ))
        .map_err(draw_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{generation_ticks, runs};

    #[test]
    fn runs_of_equal_values_cover_every_step_once() {
        assert_eq!(runs(&[1, 1, 2, 2, 2, 1]), [(0, 2, 1), (2, 5, 2), (5, 6, 1)]);
        assert_eq!(runs(&[true]), [(0, 1, true)]);
        assert_eq!(runs::<u8>(&[]), []);
    }

    #[test]
    fn generation_ticks_are_whole_generations_ten_at_most() {
        assert_eq!(generation_ticks(0), [0.0]);
        assert_eq!(generation_ticks(1), [0.0, 1.0]);
        assert_eq!(generation_ticks(2), [0.0, 1.0, 2.0]);
        assert_eq!(generation_ticks(9).len(), 10);
        assert_eq!(generation_ticks(10), [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(generation_ticks(29), [0.0, 5.0, 10.0, 15.0, 20.0, 25.0]);
        assert_eq!(generation_ticks(100).last(), Some(&100.0));
        assert!(generation_ticks(u32::MAX).len() <= 10);
    }
}
