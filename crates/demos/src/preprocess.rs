//! The paper's preprocessing (docs/method.md, section 1-2): raw capture -> 20 Hz positions ->
//! displacements -> filtered displacements -> non-negative form.
//!
//! Positions are never filtered; only the displacements that synergy extraction sees.
//! Everything after the raw capture works on D channels, rows of D values per sample.

use serde::{Deserialize, Serialize};

use crate::{Error, Positions, Provenance};

/// A raw motion capture of handwriting: per frame, a time and the pen and paper markers'
/// positions in the paper's plane, `None` where the camera lost that marker.
#[derive(Clone, Debug, PartialEq)]
pub struct RawCapture {
    pub times: Vec<f64>,
    pub pen: Vec<Option<[f64; 2]>>,
    pub paper: Vec<Option<[f64; 2]>>,
}

impl RawCapture {
    /// Drops frames without a pen marker, expresses the pen relative to the paper
    /// marker's mean position, and resamples linearly onto a grid of period `dt`
    /// starting at the first kept frame.
    pub fn to_positions(&self, dt: f64) -> Result<(Positions, Provenance), Error> {
        let n = self.times.len();
        if self.pen.len() != n || self.paper.len() != n {
            return Err(Error::Samples(format!(
                "raw capture has {n} times but {} pen and {} paper frames",
                self.pen.len(),
                self.paper.len()
            )));
        }
        let paper: Vec<[f64; 2]> = self.paper.iter().flatten().copied().collect();
        if paper.is_empty() {
            return Err(Error::Samples("the paper marker is missing in every frame".into()));
        }
        let origin = [
            paper.iter().map(|p| p[0]).sum::<f64>() / paper.len() as f64,
            paper.iter().map(|p| p[1]).sum::<f64>() / paper.len() as f64,
        ];
        let (mut times, mut pen) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for (t, p) in self.times.iter().zip(&self.pen) {
            if let Some(p) = p {
                times.push(*t);
                pen.extend([p[0] - origin[0], p[1] - origin[1]]);
            }
        }
        let dropped = n - times.len();
        let positions = Positions::planar([]).with_values(resample(&times, &pen, 2, dt)?);
        let capture_hz = if n > 1 { Some((n - 1) as f64 / (self.times[n - 1] - self.times[0])) } else { None };
        let provenance =
            Provenance { source: "raw capture".into(), capture_hz, raw_frames: Some(n), dropped_frames: Some(dropped) };
        Ok((positions, provenance))
    }
}

/// Linear resampling of (time, position) samples, `values` rows of `dims`, onto
/// `t[0] + k dt` for every k with `t[0] + k dt <= t[last]`. Gaps (dropped frames) are
/// bridged by the straight line between their neighbours. A sample that falls on a grid
/// point is copied exactly.
pub fn resample(times: &[f64], values: &[f64], dims: usize, dt: f64) -> Result<Vec<f64>, Error> {
    if dims == 0 || times.len() * dims != values.len() {
        return Err(Error::Samples(format!("{} times but {} values of {dims} channels", times.len(), values.len())));
    }
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::Samples(format!("sample period {dt} is not positive")));
    }
    if times.is_empty() {
        return Ok(Vec::new());
    }
    for (i, w) in times.windows(2).enumerate() {
        if w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater) {
            return Err(Error::Samples(format!(
                "time is not increasing at sample {} ({} after {})",
                i + 1,
                w[1],
                w[0]
            )));
        }
    }
    let (t0, t_end) = (times[0], times[times.len() - 1]);
    // Round so that a grid point equal to the last time (up to rounding) is kept.
    let count = ((t_end - t0) / dt + 1e-9).floor() as usize + 1;
    let row = |i: usize| &values[i * dims..(i + 1) * dims];
    let mut out = Vec::with_capacity(count * dims);
    let mut i = 0;
    for k in 0..count {
        let t = t0 + k as f64 * dt;
        while i + 1 < times.len() && times[i + 1] <= t {
            i += 1;
        }
        if i + 1 == times.len() || times[i] == t {
            out.extend_from_slice(row(i));
            continue;
        }
        let w = (t - times[i]) / (times[i + 1] - times[i]);
        out.extend(row(i).iter().zip(row(i + 1)).map(|(a, b)| a + w * (b - a)));
    }
    Ok(out)
}

/// x[t] = p[t+1] - p[t], with a zero row appended so that x has the length of p;
/// T x D row-major.
pub fn displacement(positions: &Positions) -> Vec<f64> {
    let mut x: Vec<f64> =
        positions.iter().zip(positions.iter().skip(1)).flat_map(|(a, b)| b.iter().zip(a).map(|(b, a)| b - a)).collect();
    if !positions.is_empty() {
        x.extend(std::iter::repeat_n(0.0, positions.dims()));
    }
    x
}

/// How displacements are smoothed before synergy extraction.
///
/// The default is the authors' implementation (`Iir { tau: 0.5 }`), because that is
/// what produced the paper's tables; the paper's text describes `LowPass { cutoff_hz: 1.1 }`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DisplacementFilter {
    /// No smoothing.
    None,
    /// v[t] = tau v[t-1] + (1 - tau) x[t], started at v[0] = x[0] (the implementation
    /// read v[-1] from the last sample, a wrap-around bug that is not reproduced).
    Iir { tau: f64 },
    /// Second-order Butterworth low-pass run forwards and backwards (zero phase,
    /// -6 dB at the cut-off), each pass started in the steady state of its first sample.
    LowPass { cutoff_hz: f64 },
}

/// The named filter with its constant from [`DisplacementFilter::ALL`].
impl std::str::FromStr for DisplacementFilter {
    type Err = String;
    fn from_str(name: &str) -> Result<Self, String> {
        DisplacementFilter::ALL.into_iter().find(|f| f.name() == name).ok_or_else(|| {
            let known: Vec<&str> = DisplacementFilter::ALL.iter().map(|f| f.name()).collect();
            format!("unknown filter {name:?} (one of {})", known.join(", "))
        })
    }
}

impl Default for DisplacementFilter {
    fn default() -> Self {
        DisplacementFilter::ALL[0]
    }
}

impl DisplacementFilter {
    /// The named filters (`iir`, `lowpass`, `none`), with the constants of the authors'
    /// implementation and of the paper's text.
    pub const ALL: [DisplacementFilter; 3] = [
        DisplacementFilter::Iir { tau: 0.5 },
        DisplacementFilter::LowPass { cutoff_hz: 1.1 },
        DisplacementFilter::None,
    ];

    /// Its name on the command line (the kind; its constant is in files).
    pub fn name(self) -> &'static str {
        match self {
            DisplacementFilter::Iir { .. } => "iir",
            DisplacementFilter::LowPass { .. } => "lowpass",
            DisplacementFilter::None => "none",
        }
    }

    /// Filters each channel of `x` (rows of `dims`, sampled every `dt` seconds)
    /// independently.
    pub fn apply(&self, x: &[f64], dims: usize, dt: f64) -> Vec<f64> {
        let mut out = x.to_vec();
        for c in 0..dims {
            let mut channel: Vec<f64> = x.iter().skip(c).step_by(dims).copied().collect();
            match *self {
                DisplacementFilter::None => {}
                DisplacementFilter::Iir { tau } => first_order_iir(&mut channel, tau),
                DisplacementFilter::LowPass { cutoff_hz } => {
                    let biquad = Biquad::butterworth_low_pass(cutoff_hz, 1.0 / dt);
                    biquad.run(&mut channel);
                    channel.reverse();
                    biquad.run(&mut channel);
                    channel.reverse();
                }
            }
            for (o, v) in out.iter_mut().skip(c).step_by(dims).zip(channel) {
                *o = v;
            }
        }
        out
    }
}

fn first_order_iir(x: &mut [f64], tau: f64) {
    for t in 1..x.len() {
        x[t] = tau * x[t - 1] + (1.0 - tau) * x[t];
    }
}

/// A direct-form-II-transposed biquad with a0 = 1.
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    /// Bilinear transform with pre-warping, so the gain at `cutoff_hz` is exactly 1/sqrt(2).
    fn butterworth_low_pass(cutoff_hz: f64, sample_hz: f64) -> Self {
        let k = (std::f64::consts::PI * cutoff_hz / sample_hz).tan();
        let q = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + q * k + k * k);
        let b0 = k * k * norm;
        Biquad { b: [b0, 2.0 * b0, b0], a: [2.0 * (k * k - 1.0) * norm, (1.0 - q * k + k * k) * norm] }
    }

    fn run(&self, x: &mut [f64]) {
        let Some(&first) = x.first() else { return };
        // Steady state for a constant input equal to the first sample (DC gain is 1).
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        let mut z2 = (b2 - a2) * first;
        let mut z1 = first - b0 * first;
        for v in x.iter_mut() {
            let input = *v;
            let y = b0 * input + z1;
            z1 = b1 * input - a1 * y + z2;
            z2 = b2 * input - a2 * y;
            *v = y;
        }
    }
}

/// phi(x) = [max(x, 0); -min(x, 0)]: T x M real values (row-major) become T x 2M
/// non-negative ones, the positive parts first.
pub fn nonnegative(x: &[f64], m: usize) -> Vec<f64> {
    assert!(m > 0 && x.len().is_multiple_of(m), "nonnegative: {} values are not rows of {m}", x.len());
    let mut y = Vec::with_capacity(2 * x.len());
    for row in x.chunks_exact(m) {
        y.extend(row.iter().map(|&v| v.max(0.0)));
        y.extend(row.iter().map(|&v| (-v).max(0.0)));
    }
    y
}

/// phi^-1(y) = y[:M] - y[M:], row by row.
pub fn from_nonnegative(y: &[f64], m: usize) -> Vec<f64> {
    assert!(m > 0 && y.len().is_multiple_of(2 * m), "from_nonnegative: {} values are not rows of {}", y.len(), 2 * m);
    let mut x = Vec::with_capacity(y.len() / 2);
    for row in y.chunks_exact(2 * m) {
        x.extend((0..m).map(|c| row[c] - row[m + c]));
    }
    x
}

/// The signal synergy extraction works on: filtered displacements in non-negative
/// form, T x 2D row-major (for a pen: x+, y+, x-, y-).
pub fn synergy_input(positions: &Positions, dt: f64, filter: DisplacementFilter) -> Vec<f64> {
    let dims = positions.dims();
    nonnegative(&filter.apply(&displacement(positions), dims, dt), dims)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_ramp_resamples_exactly() {
        // 30 Hz samples of p = (2t, -t): every 20 Hz grid point lies on the line.
        let times: Vec<f64> = (0..31).map(|i| i as f64 / 30.0).collect();
        let values: Vec<f64> = times.iter().flat_map(|&t| [2.0 * t, -t]).collect();
        let out = resample(&times, &values, 2, 0.05).unwrap();
        assert_eq!(out.len(), 21 * 2);
        for (k, p) in out.chunks_exact(2).enumerate() {
            let t = k as f64 * 0.05;
            assert!((p[0] - 2.0 * t).abs() < 1e-12 && (p[1] + t).abs() < 1e-12, "k={k} {p:?}");
        }
    }

    #[test]
    fn samples_on_the_grid_are_copied_bit_exactly() {
        let times: Vec<f64> = (0..10).map(|i| i as f64 * 0.05).collect();
        let values: Vec<f64> = (0..10).flat_map(|i| [(i as f64).sin(), (i as f64 * 0.3).cos(), i as f64]).collect();
        assert_eq!(resample(&times, &values, 3, 0.05).unwrap(), values);
    }

    #[test]
    fn dropped_frames_are_bridged_linearly() {
        let times: Vec<f64> = (0..30).map(|i| i as f64 / 30.0).collect();
        let pen: Vec<Option<[f64; 2]>> = times
            .iter()
            .enumerate()
            .map(|(i, &t)| if (10..14).contains(&i) { None } else { Some([t, 3.0 * t]) })
            .collect();
        let raw = RawCapture { times: times.clone(), pen, paper: vec![Some([0.0, 0.0]); 30] };
        let (p, prov) = raw.to_positions(0.05).unwrap();
        assert_eq!(prov.dropped_frames, Some(4));
        for (k, q) in p.iter().enumerate() {
            let t = k as f64 * 0.05;
            assert!((q[0] - t).abs() < 1e-12 && (q[1] - 3.0 * t).abs() < 1e-12);
        }
    }

    #[test]
    fn positions_are_relative_to_the_mean_paper_marker() {
        let raw = RawCapture {
            times: vec![0.0, 0.05, 0.1],
            pen: vec![Some([1.0, 1.0]), Some([1.0, 1.0]), Some([1.0, 1.0])],
            paper: vec![Some([0.5, 0.0]), None, Some([0.7, 0.2])],
        };
        let (p, _) = raw.to_positions(0.05).unwrap();
        for q in p.iter() {
            assert!((q[0] - 0.4).abs() < 1e-12 && (q[1] - 0.9).abs() < 1e-12);
        }
    }

    #[test]
    fn non_increasing_time_is_an_error() {
        let e = resample(&[0.0, 0.1, 0.1], &[0.0; 6], 2, 0.05).unwrap_err().to_string();
        assert!(e.contains("sample 2"), "{e}");
    }

    #[test]
    fn displacement_appends_zero() {
        let x = displacement(&Positions::planar([[0.0, 0.0], [1.0, 2.0], [1.5, 2.0]]));
        assert_eq!(x, vec![1.0, 2.0, 0.5, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn iir_step_response_is_analytic() {
        let s = 5;
        let x: Vec<f64> = (0..30).flat_map(|t| if t >= s { [1.0, -2.0] } else { [0.0, 0.0] }).collect();
        let v = DisplacementFilter::Iir { tau: 0.5 }.apply(&x, 2, 0.05);
        for (t, v) in v.chunks_exact(2).enumerate() {
            let expected = if t >= s { 1.0 - 0.5f64.powi((t - s + 1) as i32) } else { 0.0 };
            assert!((v[0] - expected).abs() < 1e-15, "t={t}");
            assert!((v[1] + 2.0 * expected).abs() < 1e-15);
        }
    }

    #[test]
    fn a_filter_named_on_the_command_line_has_its_constant() {
        assert_eq!("iir".parse(), Ok(DisplacementFilter::Iir { tau: 0.5 }));
        assert_eq!("lowpass".parse(), Ok(DisplacementFilter::LowPass { cutoff_hz: 1.1 }));
        assert_eq!("none".parse(), Ok(DisplacementFilter::None));
        assert_eq!(DisplacementFilter::default(), DisplacementFilter::Iir { tau: 0.5 });
        assert!("butterworth".parse::<DisplacementFilter>().unwrap_err().contains("lowpass"));
    }

    #[test]
    fn iir_starts_from_the_first_sample_not_the_last() {
        let mut x = vec![0.0; 20];
        x[18] = 100.0;
        let v = DisplacementFilter::Iir { tau: 0.5 }.apply(&x, 2, 0.05);
        assert_eq!(v[..2], [0.0, 0.0]);
    }

    #[test]
    fn low_pass_passes_dc_and_halves_the_cutoff_frequency() {
        let dt = 0.05;
        let filter = DisplacementFilter::LowPass { cutoff_hz: 1.1 };
        let constant: Vec<f64> = [0.3, -0.2].repeat(50);
        for v in filter.apply(&constant, 2, dt).chunks_exact(2) {
            assert!((v[0] - 0.3).abs() < 1e-12 && (v[1] + 0.2).abs() < 1e-12);
        }
        // A long sine at the cut-off: forward-backward gives |H|^2 = 1/2 in the middle.
        let n = 2000;
        let w = std::f64::consts::TAU * 1.1;
        let x: Vec<f64> = (0..n).map(|t| (w * t as f64 * dt).sin()).collect();
        let y = filter.apply(&x, 1, dt);
        let mid = &y[500..1500];
        let amp = mid.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!((amp - 0.5).abs() < 0.01, "amplitude at cut-off {amp}");
        // Zero phase: the output peaks where the input does.
        let peak_in = (500..1500).max_by(|&a, &b| x[a].total_cmp(&x[b])).unwrap();
        assert!(y[peak_in] > 0.49);
    }

    #[test]
    fn nonnegative_form_round_trips() {
        let x = vec![1.0, -2.0, -0.5, 0.0];
        let y = nonnegative(&x, 2);
        assert_eq!(y, vec![1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.5, 0.0]);
        assert!(y.iter().all(|&v| v >= 0.0));
        assert_eq!(from_nonnegative(&y, 2), x);
    }
}
