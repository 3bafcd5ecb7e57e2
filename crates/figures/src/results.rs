//! Figures of results: synergies and their activities (Fig. 8), the (N, K) sweep, a
//! training's losses, the arm's sensitivity and a policy's output on the arm (Fig. 14).

use super::*;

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
