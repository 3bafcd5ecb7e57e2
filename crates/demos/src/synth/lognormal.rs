//! The sigma-lognormal stroke of Plamondon's kinematic theory (docs/demonstrations.md, "The
//! synthetic corpus").

/// A lognormal speed profile in time: the one timing every synthetic stroke has,
/// handwriting's arcs and the tool task's straight chords alike.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lognormal {
    /// Time of the stroke's motor command, seconds.
    pub t0: f64,
    /// Log-time delay and log-response time.
    pub mu: f64,
    pub sigma: f64,
}

impl Lognormal {
    /// The lognormal's cumulative distribution at t: the fraction of the stroke done.
    pub fn progress(&self, t: f64) -> f64 {
        if t <= self.t0 {
            return 0.0;
        }
        0.5 * (1.0 + libm::erf(((t - self.t0).ln() - self.mu) / (self.sigma * std::f64::consts::SQRT_2)))
    }

    /// The time of peak speed, t0 + exp(mu - sigma^2).
    pub fn peak_time(&self) -> f64 {
        self.t0 + (self.mu - self.sigma * self.sigma).exp()
    }

    /// A time by which all but a negligible part (the 3-sigma tail) of the stroke is done.
    pub fn end_time(&self) -> f64 {
        self.t0 + (self.mu + 3.0 * self.sigma).exp()
    }

    /// The command time that puts this profile's peak at `peak`.
    pub fn command_for_peak(&self, peak: f64) -> f64 {
        peak - (self.mu - self.sigma * self.sigma).exp()
    }

    /// The peak of a stroke of response time `tau` that follows this one by `spacing`
    /// times the mean of the two response times. Spacing the peaks (not the commands)
    /// keeps a short stroke after a long one from being over before the long one is well
    /// under way.
    pub fn next_peak(&self, spacing: f64, tau: f64) -> f64 {
        self.peak_time() + spacing * 0.5 * (self.mu.exp() + tau)
    }
}

/// One handwriting stroke: a lognormal speed profile along a circular arc.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stroke {
    pub timing: Lognormal,
    /// Path length, metres.
    pub d: f64,
    /// Direction at the start and at the end, radians.
    pub theta_s: f64,
    pub theta_e: f64,
}

impl Stroke {
    /// Fraction of the stroke done at time t.
    pub fn progress(&self, t: f64) -> f64 {
        self.timing.progress(t)
    }

    /// Speed |v(t)|, metres per second.
    pub fn speed(&self, t: f64) -> f64 {
        let Lognormal { t0, mu, sigma } = self.timing;
        if t <= t0 {
            return 0.0;
        }
        let dt = t - t0;
        let z = (dt.ln() - mu) / sigma;
        self.d / (sigma * (2.0 * std::f64::consts::PI).sqrt() * dt) * (-0.5 * z * z).exp()
    }

    pub fn direction(&self, t: f64) -> f64 {
        self.theta_s + (self.theta_e - self.theta_s) * self.progress(t)
    }

    pub fn velocity(&self, t: f64) -> [f64; 2] {
        let (s, phi) = (self.speed(t), self.direction(t));
        [s * phi.cos(), s * phi.sin()]
    }

    /// Displacement from the start of the stroke to time t (closed form).
    pub fn displacement(&self, t: f64) -> [f64; 2] {
        self.displacement_at_progress(self.progress(t))
    }

    /// Displacement of the whole stroke (its chord).
    pub fn chord(&self) -> [f64; 2] {
        self.displacement_at_progress(1.0)
    }

    fn displacement_at_progress(&self, f: f64) -> [f64; 2] {
        let turn = self.theta_e - self.theta_s;
        if turn.abs() < 1e-9 {
            let l = self.d * f;
            return [l * self.theta_s.cos(), l * self.theta_s.sin()];
        }
        let phi = self.theta_s + turn * f;
        let r = self.d / turn;
        [r * (phi.sin() - self.theta_s.sin()), r * (self.theta_s.cos() - phi.cos())]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stroke(theta_e: f64) -> Stroke {
        Stroke { timing: Lognormal { t0: 0.1, mu: -1.5, sigma: 0.3 }, d: 0.02, theta_s: 0.3, theta_e }
    }

    fn integrate_velocity(s: &Stroke, t_end: f64) -> [f64; 2] {
        // Midpoint rule, fine enough that the closed form must agree to 1e-9 m.
        let n = 200_000;
        let h = (t_end - s.timing.t0) / n as f64;
        let mut p = [0.0, 0.0];
        for i in 0..n {
            let v = s.velocity(s.timing.t0 + (i as f64 + 0.5) * h);
            p[0] += v[0] * h;
            p[1] += v[1] * h;
        }
        p
    }

    #[test]
    fn closed_form_displacement_matches_integrated_velocity() {
        for theta_e in [0.3, 1.2, -0.8] {
            let s = stroke(theta_e);
            let t = 0.45;
            let (a, b) = (s.displacement(t), integrate_velocity(&s, t));
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9, "{theta_e}: {a:?} vs {b:?}");
        }
    }

    #[test]
    fn path_length_is_d_and_peak_is_where_the_formula_says() {
        let s = stroke(1.0);
        let n = 100_000;
        let t_end = s.timing.end_time() * 3.0;
        let h = (t_end - s.timing.t0) / n as f64;
        let length: f64 = (0..n).map(|i| s.speed(s.timing.t0 + (i as f64 + 0.5) * h) * h).sum();
        assert!((length - s.d).abs() < 1e-6 * s.d * 100.0, "{length}");
        let tp = s.timing.peak_time();
        assert!(s.speed(tp) > s.speed(tp - 1e-3) && s.speed(tp) > s.speed(tp + 1e-3));
    }

    #[test]
    fn straight_stroke_moves_along_its_direction() {
        let s = stroke(0.3);
        let c = s.chord();
        assert!((c[0].hypot(c[1]) - s.d).abs() < 1e-15);
        assert!((c[1].atan2(c[0]) - 0.3).abs() < 1e-12);
        assert_eq!(s.displacement(0.05), [0.0, 0.0]);
    }
}
