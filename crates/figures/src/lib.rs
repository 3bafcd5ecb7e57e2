//! Figures, drawn once for any plotters backend and saved as PNG and SVG side by side:
//! corpora as the paper's Fig. 4, synergies and their activities (Fig. 8), the sweep of
//! N and K, a training's losses, the arm's friction sensitivity and a policy's output
//! (Fig. 14). Boundary: it draws the types of `tvsyn-demos` and `tvsyn-synergy` and plain
//! data, with plotters and an embedded font; it never depends on the policy (candle), the
//! robot or the command line, and writes only through `tvsyn-files`.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use tvsyn_demos::synth::WordPlan;
use tvsyn_demos::{Corpus, Demonstration, Pattern, Split};
use tvsyn_run::EpochRecord;

/// Why a figure was not saved.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// plotters failed to draw (its message).
    #[error("drawing failed: {0}")]
    Draw(String),
    #[error(transparent)]
    File(#[from] tvsyn_files::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

/// Colours: learned patterns blue, unlearned orange, as the paper's figures.
pub const LEARNED: RGBColor = RGBColor(31, 119, 180);
pub const UNLEARNED: RGBColor = RGBColor(255, 127, 14);

pub fn split_colour(split: Split) -> RGBColor {
    match split {
        Split::Learned => LEARNED,
        Split::Unlearned => UNLEARNED,
    }
}

/// A figure drawable on any backend.
pub trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()>;
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // An embedded font: no system font library is needed to draw text.
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("the embedded DejaVu font is valid"));
    });
}

fn plot_error<E: std::fmt::Debug>(e: E) -> Error {
    Error::Draw(format!("{e:?}"))
}

/// Saves `figure` to `path` (PNG) and beside it with the `.svg` extension, each appearing
/// whole or not at all (`tvsyn_files`). Returns both paths.
pub fn save(figure: &impl Figure, path: &Path) -> Result<(PathBuf, PathBuf)> {
    register_font();
    let png = path.with_extension("png");
    let svg = path.with_extension("svg");
    let png_file = tvsyn_files::AtomicFile::create(&png)?;
    {
        // plotters opens its PNG by path: it writes the atomic file's temporary (the same
        // file), which `finish` then moves into place; a failure drops and removes it.
        let root = BitMapBackend::new(png_file.temporary_path(), figure.size()).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        figure.draw(&root)?;
        root.present().map_err(plot_error)?;
    }
    let mut svg_text = String::new();
    {
        let root = SVGBackend::with_string(&mut svg_text, figure.size()).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        figure.draw(&root)?;
        root.present().map_err(plot_error)?;
    }
    png_file.finish()?;
    tvsyn_files::write_bytes(&svg, svg_text.as_bytes())?;
    Ok((png, svg))
}

/// Start-relative positions times 100 (centimetres for a pen's metres): the first two
/// channels (a projection, for paths of more than two), or the one channel against
/// the sample index.
fn relative_cm(d: &Demonstration) -> Vec<(f64, f64)> {
    let p0 = &d.positions[0];
    match p0.len() {
        1 => d.positions.iter().enumerate().map(|(t, p)| (t as f64, (p[0] - p0[0]) * 100.0)).collect(),
        _ => d.positions.iter().map(|p| ((p[0] - p0[0]) * 100.0, (p[1] - p0[1]) * 100.0)).collect(),
    }
}

/// Widens the smaller of the two ranges (with 5 % padding) so one unit spans as many
/// pixels on x as on y in a plotting area of `pixels`.
pub fn equal_aspect((x0, x1, y0, y1): (f64, f64, f64, f64), pixels: (u32, u32)) -> (f64, f64, f64, f64) {
    let (w, h) = ((x1 - x0) * 1.1, (y1 - y0) * 1.1);
    let per_pixel = (w / pixels.0 as f64).max(h / pixels.1 as f64);
    let (half_w, half_h) = (per_pixel * pixels.0 as f64 / 2.0, per_pixel * pixels.1 as f64 / 2.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (cx - half_w, cx + half_w, cy - half_h, cy + half_h)
}

/// Like the paper's Fig. 4: one panel per pattern, its trials overlaid from a common
/// start, learned and unlearned in two colours, all panels at one scale.
pub struct CorpusFigure<'a> {
    pub corpus: &'a Corpus,
    /// Drawn first, in grey, under the corpus (demonstrations under generated words).
    pub background: Option<&'a Corpus>,
    pub title: String,
}

const PANEL: (u32, u32) = (330, 160);
/// Pixels the caption, margins and axis labels of a panel take, so that the plotting
/// area can be given equal scales on x and y.
const PANEL_CAPTION: u32 = 22;
const PANEL_MARGIN: u32 = 4;
const PANEL_LABELS: u32 = 22;
const COLUMNS: usize = 6;

impl Figure for CorpusFigure<'_> {
    fn size(&self) -> (u32, u32) {
        let rows = self.corpus.patterns().len().div_ceil(COLUMNS) as u32;
        (PANEL.0 * COLUMNS as u32, PANEL.1 * rows + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let patterns: Vec<Pattern> = self.corpus.patterns();
        let rows = patterns.len().div_ceil(COLUMNS);
        let all: Vec<Vec<(f64, f64)>> = self.corpus.demos().iter().map(relative_cm).collect();
        let under: Vec<(&Demonstration, Vec<(f64, f64)>)> =
            self.background.map_or(Vec::new(), |b| b.demos().iter().map(|d| (d, relative_cm(d))).collect());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for (x, y) in all.iter().flatten().chain(under.iter().flat_map(|(_, p)| p)) {
            (x0, x1, y0, y1) = (x0.min(*x), x1.max(*x), y0.min(*y), y1.max(*y));
        }
        let (x0, x1, y0, y1) = equal_aspect(
            (x0, x1, y0, y1),
            (PANEL.0 - 2 * PANEL_MARGIN - PANEL_LABELS, PANEL.1 - PANEL_CAPTION - 2 * PANEL_MARGIN - PANEL_LABELS),
        );
        let (title, body) = root.split_vertically(40);
        title.titled(&self.title, ("sans-serif", 22)).map_err(plot_error)?;
        let panels = body.split_evenly((rows, COLUMNS));
        for (pattern, panel) in patterns.iter().zip(panels) {
            let demos: Vec<(&Demonstration, &Vec<(f64, f64)>)> =
                self.corpus.demos().iter().zip(&all).filter(|(d, _)| &d.pattern == pattern).collect();
            let colour = split_colour(demos[0].0.split);
            let mut chart = ChartBuilder::on(&panel)
                .caption(format!("{pattern}  ({})", demos[0].0.split), ("sans-serif", 15))
                .margin(PANEL_MARGIN)
                .x_label_area_size(PANEL_LABELS)
                .y_label_area_size(PANEL_LABELS)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(plot_error)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_labels(3)
                .y_labels(3)
                .label_style(("sans-serif", 10))
                .draw()
                .map_err(plot_error)?;
            for (_, points) in under.iter().filter(|(d, _)| &d.pattern == pattern) {
                let grey = RGBColor(180, 180, 180);
                chart.draw_series(LineSeries::new(points.iter().copied(), grey.stroke_width(1))).map_err(plot_error)?;
            }
            for (_, points) in demos {
                chart
                    .draw_series(LineSeries::new(points.iter().copied(), colour.stroke_width(1)))
                    .map_err(plot_error)?;
            }
        }
        Ok(())
    }
}

/// How far along its path a word is over time: one panel per pattern, the distance
/// travelled (cm, over all channels) against time for each word (colour) over the
/// demonstrations (grey), and a dashed line where the demonstrations of each of the
/// pattern's proper prefixes end on average. A word that stops where its prefix ends goes
/// flat at the line; one that goes on keeps climbing as its demonstrations do.
pub struct ProgressFigure<'a> {
    pub corpus: &'a Corpus,
    pub background: &'a Corpus,
    pub title: String,
}

/// The distance travelled along `d`'s path at each sample, in cm.
fn travelled_cm(d: &Demonstration) -> Vec<(f64, f64)> {
    let mut total = 0.0;
    let mut previous: Option<&[f64]> = None;
    d.positions
        .iter()
        .enumerate()
        .map(|(t, p)| {
            if let Some(q) = previous {
                total += p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt() * 100.0;
            }
            previous = Some(p);
            (t as f64 * d.dt, total)
        })
        .collect()
}

/// Each demonstration of a corpus with its [`travelled_cm`] curve.
type Curves<'a> = Vec<(&'a Demonstration, Vec<(f64, f64)>)>;

fn curves(corpus: &Corpus) -> Curves<'_> {
    corpus.demos().iter().map(|d| (d, travelled_cm(d))).collect()
}

fn of_pattern<'a>(
    set: &'a Curves<'a>,
    pattern: &'a Pattern,
) -> impl Iterator<Item = &'a (&'a Demonstration, Vec<(f64, f64)>)> {
    set.iter().filter(move |(d, _)| &d.pattern == pattern)
}

impl Figure for ProgressFigure<'_> {
    fn size(&self) -> (u32, u32) {
        let rows = self.corpus.patterns().len().div_ceil(COLUMNS) as u32;
        (PANEL.0 * COLUMNS as u32, PANEL.1 * rows + 40)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let patterns = self.corpus.patterns();
        let rows = patterns.len().div_ceil(COLUMNS);
        let (words, demos) = (curves(self.corpus), curves(self.background));
        let t_max = words.iter().chain(&demos).flat_map(|(_, c)| c.last()).map(|p| p.0).fold(1.0, f64::max);
        let (title, body) = root.split_vertically(40);
        title.titled(&self.title, ("sans-serif", 22)).map_err(plot_error)?;
        for (pattern, panel) in patterns.iter().zip(body.split_evenly((rows, COLUMNS))) {
            let own = |set| of_pattern(set, pattern);
            let d_max = own(&words).chain(own(&demos)).flat_map(|(_, c)| c.last()).map(|p| p.1).fold(1e-3, f64::max);
            let split = own(&words).next().map_or(Split::Learned, |(d, _)| d.split);
            let mut chart = ChartBuilder::on(&panel)
                .caption(format!("{pattern}  ({split})"), ("sans-serif", 15))
                .margin(PANEL_MARGIN)
                .x_label_area_size(PANEL_LABELS)
                .y_label_area_size(PANEL_LABELS + 6)
                .build_cartesian_2d(0.0..t_max, 0.0..d_max * 1.05)
                .map_err(plot_error)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_labels(4)
                .y_labels(3)
                .label_style(("sans-serif", 10))
                .draw()
                .map_err(plot_error)?;
            // Where the demonstrations of each proper prefix end, on average.
            let symbols = pattern.symbols();
            for end in 1..symbols.len() {
                let prefix: Vec<&Demonstration> =
                    self.background.demos().iter().filter(|d| d.pattern.symbols() == &symbols[..end]).collect();
                if prefix.is_empty() {
                    continue;
                }
                let t = prefix.iter().map(|d| d.duration()).sum::<f64>() / prefix.len() as f64;
                let line = DashedLineSeries::new([(t, 0.0), (t, d_max * 1.05)], 4, 3, BLACK.stroke_width(1));
                chart.draw_series(line).map_err(plot_error)?;
            }
            let grey = RGBColor(180, 180, 180);
            for (_, curve) in own(&demos) {
                chart.draw_series(LineSeries::new(curve.iter().copied(), grey.stroke_width(1))).map_err(plot_error)?;
            }
            for (_, curve) in own(&words) {
                let colour = split_colour(split);
                chart
                    .draw_series(LineSeries::new(curve.iter().copied(), colour.stroke_width(1)))
                    .map_err(plot_error)?;
            }
        }
        Ok(())
    }
}

/// One synthetic word: its path on the paper, and its speed profile with the
/// lognormal strokes that sum to it.
pub struct StrokesFigure<'a> {
    pub demo: &'a Demonstration,
    pub plan: &'a WordPlan,
}

impl Figure for StrokesFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let (top, bottom) = root.split_vertically(380);
        let points = relative_cm(self.demo);
        let bounds = points
            .iter()
            .fold((0.0f64, 0.0f64, 0.0f64, 0.0f64), |(a, b, c, d), p| (a.min(p.0), b.max(p.0), c.min(p.1), d.max(p.1)));
        let (x0, x1, y0, y1) = equal_aspect(bounds, (1400 - 60, 380 - 80));
        let mut path = ChartBuilder::on(&top)
            .caption(format!("{}: pen path on the paper (cm)", self.demo.label()), ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plot_error)?;
        path.configure_mesh().label_style(("sans-serif", 12)).draw().map_err(plot_error)?;
        path.draw_series(LineSeries::new(points.iter().copied(), BLACK.stroke_width(2))).map_err(plot_error)?;

        // The plan's own time starts at the first command; the capture starts `rest` earlier.
        let t_start = self.plan.first_onset();
        let t_end = self.plan.end_time();
        let n = 2000;
        let times: Vec<f64> = (0..=n).map(|i| t_start + (t_end - t_start) * i as f64 / n as f64).collect();
        let total: Vec<(f64, f64)> = times
            .iter()
            .map(|&t| {
                let v = self.plan.velocity(t);
                (t - t_start, v[0].hypot(v[1]) * 1000.0)
            })
            .collect();
        let vmax = total.iter().map(|p| p.1).fold(0.0, f64::max);
        let mut speed = ChartBuilder::on(&bottom)
            .caption(
                "speed (mm/s): the word (black) is the vector sum of its lognormal strokes (colours)",
                ("sans-serif", 20),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..t_end - t_start, 0.0..vmax * 1.1)
            .map_err(plot_error)?;
        speed
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("mm/s")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(plot_error)?;
        for (k, stroke) in self.plan.strokes.iter().enumerate() {
            let colour = Palette99::pick(k).mix(0.8);
            // Only where the stroke moves, so the SVG stays small.
            let active = times.iter().filter(|&&t| t >= stroke.t0 && t <= stroke.end_time());
            let series = active.map(|&t| (t - t_start, stroke.speed(t) * 1000.0));
            speed.draw_series(LineSeries::new(series, colour.stroke_width(1))).map_err(plot_error)?;
        }
        speed.draw_series(LineSeries::new(total, BLACK.stroke_width(2))).map_err(plot_error)?;
        Ok(())
    }
}

/// Pink and grey for the positive and negative parts, as the paper's Fig. 8.
const POSITIVE: RGBColor = RGBColor(231, 84, 128);
const NEGATIVE: RGBColor = RGBColor(128, 128, 128);

/// Like the paper's Fig. 8: for each synergy its x and y waveforms (positive part up,
/// negative part down) and the path it draws; on the right, activity rasters of a few
/// patterns (trials overlaid, marker size by amplitude).
pub struct SynergyFigure<'a> {
    pub synergies: &'a tvsyn_synergy::Synergies,
    pub rasters: Vec<Vec<(&'a Demonstration, &'a tvsyn_synergy::Encoding)>>,
    pub title: String,
}

const SYNERGY_COLUMN: u32 = 260;
const RASTER_WIDTH: u32 = 700;

impl Figure for SynergyFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (SYNERGY_COLUMN * self.synergies.n() as u32 + RASTER_WIDTH, 760)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let syn = self.synergies;
        let (n, k, c) = (syn.n(), syn.k(), syn.channels());
        let m = c / 2;
        let (title, body) = root.split_vertically(36);
        title.titled(&self.title, ("sans-serif", 20)).map_err(plot_error)?;
        let (left, right) = body.split_horizontally(SYNERGY_COLUMN * n as u32);
        let columns = left.split_evenly((3, n));
        let peak = syn.as_slice().iter().copied().fold(0.0, f64::max) * 1.1;
        // A pen's x and y; the first two channels of other positions.
        let dims = if m == 2 { ["x", "y"] } else { ["channel 1", "channel 2"] };
        for i in 0..n {
            let w = syn.get(i);
            for (d, name) in dims.iter().enumerate().take(m) {
                let area = &columns[d * n + i];
                let mut chart = ChartBuilder::on(area)
                    .caption(format!("synergy {} {name}", i + 1), ("sans-serif", 14))
                    .margin(6)
                    .x_label_area_size(18)
                    .y_label_area_size(30)
                    .build_cartesian_2d(0.0..(k - 1).max(1) as f64, -peak..peak)
                    .map_err(plot_error)?;
                chart
                    .configure_mesh()
                    .disable_mesh()
                    .x_labels(4)
                    .y_labels(3)
                    .label_style(("sans-serif", 10))
                    .draw()
                    .map_err(plot_error)?;
                let positive = (0..k).map(|t| (t as f64, w[t * c + d]));
                let negative = (0..k).map(|t| (t as f64, -w[t * c + m + d]));
                chart
                    .draw_series(AreaSeries::new(positive, 0.0, POSITIVE.mix(0.5)).border_style(POSITIVE))
                    .map_err(plot_error)?;
                chart
                    .draw_series(AreaSeries::new(negative, 0.0, NEGATIVE.mix(0.5)).border_style(NEGATIVE))
                    .map_err(plot_error)?;
            }
            self.draw_path(&columns[2 * n + i], i)?;
        }
        self.draw_activities(&right)
    }
}

impl SynergyFigure<'_> {
    /// The path synergy `i` draws at unit amplitude.
    fn draw_path<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, i: usize) -> Result<()> {
        let (k, c) = (self.synergies.k(), self.synergies.channels());
        let (m, w) = (c / 2, self.synergies.get(i));
        // The path the synergy draws at unit amplitude: the running sum of phi^-1(W), in
        // its first two channels (one channel: against time).
        let mut p = (0.0, 0.0);
        let mut path = vec![p];
        for t in 0..k {
            let step = |d: usize| w[t * c + d] - w[t * c + m + d];
            p = if m >= 2 { (p.0 + step(0), p.1 + step(1)) } else { (t as f64 + 1.0, p.1 + step(0)) };
            path.push(p);
        }
        let bounds = path.iter().fold((0.0f64, 0.0f64, 0.0f64, 0.0f64), |(a, b, cc, d), q| {
            (a.min(q.0), b.max(q.0), cc.min(q.1), d.max(q.1))
        });
        let span = (bounds.1 - bounds.0).max(bounds.3 - bounds.2).max(1e-9) * 0.6;
        let (cx, cy) = ((bounds.0 + bounds.1) / 2.0, (bounds.2 + bounds.3) / 2.0);
        let mut chart = ChartBuilder::on(area)
            .caption(format!("path of synergy {}", i + 1), ("sans-serif", 14))
            .margin(6)
            .build_cartesian_2d(cx - span..cx + span, cy - span..cy + span)
            .map_err(plot_error)?;
        chart.configure_mesh().disable_mesh().disable_x_axis().disable_y_axis().draw().map_err(plot_error)?;
        chart.draw_series(LineSeries::new(path.iter().copied(), BLACK.stroke_width(2))).map_err(plot_error)?;
        chart.draw_series(std::iter::once(Circle::new(path[0], 4, BLACK.filled()))).map_err(plot_error)?;
        Ok(())
    }

    /// Each raster's activities: one row per synergy, a dot per event sized by its amplitude.
    fn draw_activities<DB: DrawingBackend>(&self, right: &DrawingArea<DB, Shift>) -> Result<()> {
        let n = self.synergies.n();
        let panels = right.split_evenly((self.rasters.len().max(1), 1));
        let largest =
            self.rasters.iter().flatten().flat_map(|(_, e)| e.events.iter().map(|ev| ev.amplitude)).fold(0.0, f64::max);
        for (trials, panel) in self.rasters.iter().zip(panels) {
            let d0 = trials[0].0;
            let duration = trials.iter().map(|(d, _)| d.duration()).fold(0.0, f64::max);
            let mut chart = ChartBuilder::on(&panel)
                .caption(
                    format!("activities of {} ({}), {} trials", d0.pattern, d0.split, trials.len()),
                    ("sans-serif", 15),
                )
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(40)
                .build_cartesian_2d(0.0..duration, 0.5..n as f64 + 0.5)
                .map_err(plot_error)?;
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .y_desc("synergy")
                .y_labels(n)
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(plot_error)?;
            for (t, (d, e)) in trials.iter().enumerate() {
                let colour = Palette99::pick(t);
                let offset = (t as f64 - (trials.len() - 1) as f64 / 2.0) * 0.15;
                chart
                    .draw_series(e.events.iter().map(|ev| {
                        let r = (2.0 + 8.0 * (ev.amplitude / largest).sqrt()) as i32;
                        Circle::new((ev.onset as f64 * d.dt, ev.synergy as f64 + 1.0 + offset), r, colour.filled())
                    }))
                    .map_err(plot_error)?;
            }
        }
        Ok(())
    }
}

/// R2 against N x K from `tvsyn synergy sweep`: learned and held out, mean +- sd over seeds.
pub struct SweepFigure<'a> {
    pub cells: &'a [SweepPoint],
}

/// One (N, K) of a sweep: R2 (grand mean) of the learned and of the held-out
/// demonstrations, mean and sd over seeds.
#[derive(Clone, Copy, Debug)]
pub struct SweepPoint {
    pub n: usize,
    pub k: usize,
    pub learned_mean: f64,
    pub learned_sd: f64,
    pub held_out_mean: f64,
    pub held_out_sd: f64,
}

impl Figure for SweepFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let x_max = self.cells.iter().map(|c| (c.n * c.k) as f64).fold(1.0, f64::max) * 1.1;
        let y_min = self.cells.iter().map(|c| c.held_out_mean.min(c.learned_mean) - 0.05).fold(1.0, f64::min).max(0.0);
        let mut chart = ChartBuilder::on(root)
            .caption(
                "R2 (grand mean) against N x K: learned (blue) and held-out (orange) demonstrations",
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..x_max, y_min..1.0)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("N x K (synergy samples)")
            .y_desc("R2")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(plot_error)?;
        for (colour, pick) in [(LEARNED, true), (UNLEARNED, false)] {
            let points = self.cells.iter().map(|c| {
                let (mean, sd) = if pick { (c.learned_mean, c.learned_sd) } else { (c.held_out_mean, c.held_out_sd) };
                ((c.n * c.k) as f64 + if pick { -1.0 } else { 1.0 }, mean, sd)
            });
            chart
                .draw_series(
                    points.clone().map(|(x, m, s)| ErrorBar::new_vertical(x, m - s, m, m + s, colour.filled(), 6)),
                )
                .map_err(plot_error)?;
            chart.draw_series(points.map(|(x, m, _)| Circle::new((x, m), 4, colour.filled()))).map_err(plot_error)?;
        }
        for c in self.cells {
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{},{}", c.n, c.k),
                    ((c.n * c.k) as f64 + 3.0, c.learned_mean + 0.01),
                    ("sans-serif", 11),
                )))
                .map_err(plot_error)?;
        }
        Ok(())
    }
}

/// Training and validation loss against epoch, log scale.
pub struct LossFigure<'a> {
    pub history: &'a [EpochRecord],
    /// The epoch and whole-training-set loss of the kept lowest-loss weights, marked
    /// where the run keeps them.
    pub kept: Option<(usize, f64)>,
}

impl Figure for LossFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (900, 500)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let losses = self
            .history
            .iter()
            .flat_map(|r| std::iter::once(r.loss).chain(r.validation_loss).chain(r.training_set_loss));
        let (lo, hi) = losses.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        let (lo, hi) = if lo.is_finite() && lo > 0.0 { (lo * 0.8, hi * 1.25) } else { (1e-6, 1.0) };
        let epochs = self.history.last().map_or(1, |r| r.epoch).max(1) as f64;
        let mut chart = ChartBuilder::on(root)
            .caption(
                "loss: training (blue; dots: the whole training set, the ring: the kept weights), validation on the unlearned (orange)",
                ("sans-serif", 15),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..epochs, (lo..hi).log_scale())
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .y_desc("loss")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(plot_error)?;
        let train = self.history.iter().map(|r| (r.epoch as f64, r.loss));
        chart.draw_series(LineSeries::new(train, LEARNED.stroke_width(2))).map_err(plot_error)?;
        let validation = self.history.iter().filter_map(|r| r.validation_loss.map(|v| (r.epoch as f64, v)));
        chart.draw_series(LineSeries::new(validation, UNLEARNED.stroke_width(2))).map_err(plot_error)?;
        let measured = self.history.iter().filter_map(|r| r.training_set_loss.map(|v| (r.epoch as f64, v)));
        chart.draw_series(measured.map(|p| Circle::new(p, 2, LEARNED.filled()))).map_err(plot_error)?;
        if let Some((epoch, loss)) = self.kept {
            let ring = Circle::new((epoch as f64, loss), 7, BLACK.stroke_width(2));
            chart.draw_series(std::iter::once(ring)).map_err(plot_error)?;
        }
        Ok(())
    }
}

/// Success on the arm against the friction level, one line per (model, controller gain).
pub struct SensitivityFigure<'a> {
    /// (model name, gain scale, friction scale, success %).
    pub cells: &'a [(String, f64, f64, f64)],
}

impl Figure for SensitivityFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let x_max = self.cells.iter().map(|c| c.2).fold(1.0, f64::max) * 1.05;
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Success on the simulated arm against pen-paper friction (line style: controller gain)",
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-0.05..x_max, 0.0..100.0)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("friction x the default (0: frictionless)")
            .y_desc("success, % of 27 trials")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(plot_error)?;
        let mut models: Vec<&String> = self.cells.iter().map(|c| &c.0).collect();
        models.dedup();
        let mut gains: Vec<f64> = self.cells.iter().map(|c| c.1).collect();
        gains.sort_by(f64::total_cmp);
        gains.dedup();
        for (m, model) in models.iter().enumerate() {
            let colour = Palette99::pick(m).to_rgba();
            for (g, gain) in gains.iter().enumerate() {
                let points: Vec<(f64, f64)> =
                    self.cells.iter().filter(|c| &c.0 == *model && c.1 == *gain).map(|c| (c.2, c.3)).collect();
                chart
                    .draw_series(LineSeries::new(points.clone(), colour.stroke_width(1 + g as u32 * 2)))
                    .map_err(plot_error)?
                    .label(format!("{model}, gain x {gain}"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(1 + g as u32 * 2))
                    });
                chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, colour.filled()))).map_err(plot_error)?;
            }
        }
        draw_legend(&mut chart)
    }
}

/// A policy's output over a run (Fig. 14: the synergy activities while the arm writes).
pub struct ActivityFigure<'a> {
    /// (time s, output vector) per policy tick.
    pub series: &'a [(f64, Vec<f64>)],
    pub title: String,
}

impl Figure for ActivityFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 500)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let t_max = self.series.last().map_or(1.0, |s| s.0).max(1e-3);
        let y_max = self.series.iter().flat_map(|s| s.1.iter().copied()).fold(1e-6, f64::max) * 1.05;
        let y_min = self.series.iter().flat_map(|s| s.1.iter().copied()).fold(0.0, f64::min) * 1.05;
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_max, y_min..y_max)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("output")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(plot_error)?;
        let channels = self.series.first().map_or(0, |s| s.1.len());
        for c in 0..channels {
            let colour = Palette99::pick(c).to_rgba();
            chart
                .draw_series(LineSeries::new(self.series.iter().map(|(t, v)| (*t, v[c])), colour.stroke_width(2)))
                .map_err(plot_error)?
                .label(format!("output {}", c + 1))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        }
        draw_legend(&mut chart)
    }
}

/// The series labels in a framed box (the default corner).
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
) -> Result<()> {
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_aspect_gives_both_axes_one_scale_and_pads_the_wider_range() {
        // 2 x 1 units into 100 x 100 pixels: x keeps its 5 % padding either side, y widens.
        let (x0, x1, y0, y1) = equal_aspect((0.0, 2.0, 0.0, 1.0), (100, 100));
        assert!((x0 + 0.1).abs() < 1e-12 && (x1 - 2.1).abs() < 1e-12, "x: {x0}..{x1}");
        assert!((y1 - y0 - 2.2).abs() < 1e-12 && ((y0 + y1) / 2.0 - 0.5).abs() < 1e-12, "y: {y0}..{y1}");
        // Any shape: units per pixel equal on both axes.
        let (a, b, c, d) = equal_aspect((-3.0, 1.0, 2.0, 9.0), (640, 200));
        assert!(((b - a) / 640.0 - (d - c) / 200.0).abs() < 1e-12);
    }

    #[test]
    fn synergies_and_corpora_of_one_and_of_three_channels_are_drawn() {
        let dir = std::env::temp_dir().join(format!("tvsyn-figures-dims-{}", std::process::id()));
        for dims in [1, 3] {
            let synergies = tvsyn_synergy::Synergies::random(2, 5, 2 * dims, 1).unwrap();
            let channels: Vec<String> = (0..dims).map(|c| format!("q{c}")).collect();
            let positions = tvsyn_demos::Positions::new(channels, (0..8 * dims).map(|v| v as f64 * 0.01).collect());
            let demo = Demonstration {
                pattern: "jqk".parse().unwrap(),
                trial: 1,
                split: Split::Learned,
                dt: 0.05,
                positions: positions.unwrap(),
                provenance: None,
            };
            let corpus = Corpus::new(vec![demo]).unwrap();
            let figure = SynergyFigure { synergies: &synergies, rasters: vec![], title: format!("{dims} channels") };
            save(&figure, &dir.join(format!("synergies-{dims}.png"))).unwrap();
            let figure = CorpusFigure { corpus: &corpus, background: None, title: String::new() };
            save(&figure, &dir.join(format!("corpus-{dims}.png"))).unwrap();
        }
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 8);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_distance_travelled_sums_the_steps_over_every_channel_in_centimetres() {
        let positions = tvsyn_demos::Positions::new(
            vec!["x".into(), "y".into(), "z".into()],
            vec![0.0, 0.0, 0.0, 0.03, 0.04, 0.0, 0.03, 0.04, 0.0, 0.03, 0.04, 0.02, 0.03, 0.04, 0.02],
        )
        .unwrap();
        let demo = Demonstration {
            pattern: "jq".parse().unwrap(),
            trial: 1,
            split: Split::Learned,
            dt: 0.05,
            positions,
            provenance: None,
        };
        let curve = travelled_cm(&demo);
        let expected = [(0.0, 0.0), (0.05, 5.0), (0.1, 5.0), (0.15, 7.0), (0.2, 7.0)];
        for ((t, d), (et, ed)) in curve.iter().zip(expected) {
            assert!((t - et).abs() < 1e-12 && (d - ed).abs() < 1e-9, "{curve:?}");
        }
        // The figure draws words of two lengths, with the prefix's end marked.
        let dir = tvsyn_files::TempDir::new("progress").unwrap();
        let short = Demonstration { pattern: "j".parse().unwrap(), ..demo.clone() };
        let vocabulary = tvsyn_demos::Vocabulary {
            symbols: vec!["j".into(), "q".into()],
            encoding: tvsyn_demos::TaskEncoding::OneHot,
        };
        let corpus = Corpus::with_vocabulary(vec![demo, short], vocabulary).unwrap();
        let figure = ProgressFigure { corpus: &corpus, background: &corpus, title: String::new() };
        let (png, _) = save(&figure, &dir.join("progress.png")).unwrap();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    }

    #[test]
    fn a_saved_figure_is_a_png_and_an_svg() {
        let dir = std::env::temp_dir().join(format!("tvsyn-figures-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let history: Vec<EpochRecord> = (1..=3)
            .map(|e| EpochRecord {
                epoch: e,
                step: e as u64,
                loss: 1.0 / e as f64,
                validation_loss: (e == 3).then_some(0.5),
                training_set_loss: None,
                seconds: e as f64,
            })
            .collect();
        let (png, svg) = save(&LossFigure { history: &history, kept: Some((3, 0.3)) }, &dir.join("loss.png")).unwrap();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"), "{}", png.display());
        assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"), "{}", svg.display());
        // Nothing else is left beside them (no temporary files).
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
