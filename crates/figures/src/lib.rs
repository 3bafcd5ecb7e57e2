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

mod results;
mod words;

pub use results::{ActivityFigure, LossFigure, SensitivityFigure, SweepFigure, SweepPoint, SynergyFigure};
pub use words::{CorpusFigure, ProgressFigure, StrokesFigure};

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
    use crate::words::travelled_cm;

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
