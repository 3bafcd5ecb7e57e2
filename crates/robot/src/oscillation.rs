//! Sustained oscillation: a path whose step reverses direction many times within a short
//! window. The simulation watches the commanded path with it, the serving guard the
//! measured one.

use std::collections::VecDeque;

/// Counts direction reversals of a path's steps over a sliding window of time.
pub(crate) struct OscillationMonitor {
    /// Steps shorter than this are noise (an encoder's, a pen at rest): neither a
    /// reversal nor the direction the next one is measured against.
    min_step: f64,
    reversal_times: VecDeque<f64>,
    last: Option<Vec<f64>>,
}

impl OscillationMonitor {
    pub(crate) fn new(min_step: f64) -> Self {
        OscillationMonitor { min_step, reversal_times: VecDeque::new(), last: None }
    }

    /// Feeds the step taken at `time`; returns the reversals within the last `window`
    /// seconds. A step reverses when it points more than 120 degrees away from the last
    /// step that counted (cosine below -0.5).
    pub(crate) fn push(&mut self, time: f64, step: &[f64], window: f64) -> usize {
        let norm = step.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm > self.min_step {
            if let Some(previous) = &self.last {
                let dot: f64 = previous.iter().zip(step).map(|(a, b)| a * b).sum();
                let previous_norm = previous.iter().map(|v| v * v).sum::<f64>().sqrt();
                if dot < -0.5 * norm * previous_norm {
                    self.reversal_times.push_back(time);
                }
            }
            self.last = Some(step.to_vec());
        }
        while self.reversal_times.front().is_some_and(|&t| t < time - window) {
            self.reversal_times.pop_front();
        }
        self.reversal_times.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_and_forth_counts_every_turn_and_a_curve_none() {
        let mut m = OscillationMonitor::new(1e-3);
        let counts: Vec<usize> =
            (0..6).map(|i| m.push(i as f64 * 0.1, &[if i % 2 == 0 { 0.01 } else { -0.01 }, 0.0, 0.0], 1.0)).collect();
        assert_eq!(counts, [0, 1, 2, 3, 4, 5]);
        // The window forgets: 2 s later only the new reversal is in it.
        assert_eq!(m.push(2.6, &[0.01, 0.0, 0.0], 1.0), 1);
        // A circle's steps turn 30 degrees at a time: never a reversal.
        let mut m = OscillationMonitor::new(1e-3);
        let turned = (0..24)
            .map(|i| {
                let a = i as f64 * std::f64::consts::PI / 6.0;
                m.push(i as f64 * 0.05, &[0.01 * a.cos(), 0.01 * a.sin()], 1.0)
            })
            .max();
        assert_eq!(turned, Some(0));
        // Jitter below the step threshold is ignored.
        let mut m = OscillationMonitor::new(1e-3);
        let jitter = (0..20).map(|i| m.push(i as f64 * 0.05, &[if i % 2 == 0 { 1e-4 } else { -1e-4 }], 1.0)).max();
        assert_eq!(jitter, Some(0));
    }
}
