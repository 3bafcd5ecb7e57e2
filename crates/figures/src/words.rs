//! Figures of demonstrations and words: a corpus (the paper's Fig. 4), the distance a
//! word travels over time, and one synthetic word with its strokes.

use super::*;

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
pub(crate) fn travelled_cm(d: &Demonstration) -> Vec<(f64, f64)> {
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
            let active = times.iter().filter(|&&t| t >= stroke.timing.t0 && t <= stroke.timing.end_time());
            let series = active.map(|&t| (t - t_start, stroke.speed(t) * 1000.0));
            speed.draw_series(LineSeries::new(series, colour.stroke_width(1))).map_err(plot_error)?;
        }
        speed.draw_series(LineSeries::new(total, BLACK.stroke_width(2))).map_err(plot_error)?;
        Ok(())
    }
}
