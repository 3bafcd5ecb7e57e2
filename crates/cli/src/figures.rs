//! Figures, drawn once for any plotters backend and saved as PNG and SVG side by side.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use tvsyn_demos::synth::WordPlan;
use tvsyn_demos::{Corpus, Demonstration, Pattern, Split};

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

pub(crate) fn plot_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

/// Saves `figure` to `path` (PNG) and beside it with the `.svg` extension, each written
/// to a temporary file first and renamed into place. Returns both paths.
pub fn save(figure: &impl Figure, path: &Path) -> Result<(PathBuf, PathBuf)> {
    register_font();
    let png = path.with_extension("png");
    let svg = path.with_extension("svg");
    if let Some(parent) = png.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let tmp = |p: &Path, ext: &str| {
        p.with_file_name(format!(".tmp-{}-{}", std::process::id(), p.file_stem().unwrap().to_string_lossy()))
            .with_extension(ext)
    };
    let (png_tmp, svg_tmp) = (tmp(&png, "png"), tmp(&svg, "svg"));
    {
        let root = BitMapBackend::new(&png_tmp, figure.size()).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        figure.draw(&root)?;
        root.present().map_err(plot_error)?;
    }
    {
        let root = SVGBackend::new(&svg_tmp, figure.size()).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        figure.draw(&root)?;
        root.present().map_err(plot_error)?;
    }
    std::fs::rename(&png_tmp, &png).with_context(|| format!("writing {}", png.display()))?;
    std::fs::rename(&svg_tmp, &svg).with_context(|| format!("writing {}", svg.display()))?;
    Ok((png, svg))
}

/// Start-relative positions in centimetres.
fn relative_cm(d: &Demonstration) -> Vec<(f64, f64)> {
    let p0 = d.positions[0];
    d.positions.iter().map(|p| ((p[0] - p0[0]) * 100.0, (p[1] - p0[1]) * 100.0)).collect()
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
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for (x, y) in all.iter().flatten() {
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
            for (_, points) in demos {
                chart
                    .draw_series(LineSeries::new(points.iter().copied(), colour.stroke_width(1)))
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
