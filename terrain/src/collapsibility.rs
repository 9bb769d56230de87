//! Collapsibility from a probe's force reading (method.md 2, the paper's Eq. 5).
//!
//! `C = clamp((F_hard - F_ext) / F_hard, 0, 1)`: 0 where the ground bears at least what hard
//! ground does, 1 where nothing holds (a covered hole, deep water). `F_ext` is the force averaged
//! over a sliding time window at the end of the push, which is the paper's noise filter.

use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollapsibilityConfig {
    /// The force a probe reads on known hard ground (paper: 100 N); `robot-agent calibrate`
    /// measures it.
    pub f_hard_n: f64,
    /// Length of the sliding window that averages the force at the end of the push.
    pub filter_window_s: f64,
}

impl Default for CollapsibilityConfig {
    fn default() -> Self {
        Self {
            f_hard_n: 100.0,
            filter_window_s: 0.5,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum ProbeError {
    #[error("the force profile is empty")]
    NoSamples,
    #[error("sample rate must be a positive number of hertz, got {0}")]
    BadSampleRate(f64),
    #[error("F_hard must be a positive force, got {0} N")]
    BadReference(f64),
    #[error("the force profile holds no finite sample in its last {0} s")]
    NoFiniteSamples(f64),
}

/// Eq. 5. `f_hard_n` must be positive; a non-finite `f_ext_n` reads as nothing holding (C = 1),
/// the safe side.
pub fn collapsibility(f_ext_n: f64, f_hard_n: f64) -> f64 {
    if !f_ext_n.is_finite() {
        return 1.0;
    }
    ((f_hard_n - f_ext_n) / f_hard_n).clamp(0.0, 1.0)
}

/// A sliding time window over a stream of force samples: the mean of the samples of the last
/// `window_s` seconds. Samples arrive with their time; nothing here reads a clock.
#[derive(Clone, Debug)]
pub struct SlidingWindowFilter {
    window_s: f64,
    samples: std::collections::VecDeque<(f64, f64)>,
    sum: f64,
}

impl SlidingWindowFilter {
    pub fn new(window_s: f64) -> Self {
        Self {
            window_s: window_s.max(0.0),
            samples: std::collections::VecDeque::new(),
            sum: 0.0,
        }
    }

    /// Adds a sample taken at `t_s`; non-finite forces are ignored (a sensor glitch is not a
    /// reading of zero). Samples older than the window, measured from this one, leave it.
    pub fn push(&mut self, t_s: f64, force_n: f64) {
        if !(t_s.is_finite() && force_n.is_finite()) {
            return;
        }
        self.samples.push_back((t_s, force_n));
        self.sum += force_n;
        while let Some(&(t0, f0)) = self.samples.front() {
            if t_s - t0 > self.window_s + 1e-9 {
                self.samples.pop_front();
                self.sum -= f0;
            } else {
                break;
            }
        }
    }

    /// The windowed mean, or `None` before the first sample.
    pub fn mean(&self) -> Option<f64> {
        (!self.samples.is_empty()).then(|| self.sum / self.samples.len() as f64)
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// What one probe says about the ground it touched.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProbeVerdict {
    /// The filtered force at the end of the push.
    pub f_ext_n: f64,
    pub f_hard_n: f64,
    /// Eq. 5.
    pub collapsibility: f64,
}

/// `F_ext` from a whole profile sampled at `sample_rate_hz` (the window ends at the last sample),
/// and the collapsibility it gives.
pub fn evaluate_probe(
    force_samples_n: &[f32],
    sample_rate_hz: f64,
    config: &CollapsibilityConfig,
) -> Result<ProbeVerdict, ProbeError> {
    if force_samples_n.is_empty() {
        return Err(ProbeError::NoSamples);
    }
    if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
        return Err(ProbeError::BadSampleRate(sample_rate_hz));
    }
    if !(config.f_hard_n.is_finite() && config.f_hard_n > 0.0) {
        return Err(ProbeError::BadReference(config.f_hard_n));
    }
    let mut filter = SlidingWindowFilter::new(config.filter_window_s);
    for (i, &f) in force_samples_n.iter().enumerate() {
        filter.push(i as f64 / sample_rate_hz, f as f64);
    }
    let f_ext_n = filter
        .mean()
        .ok_or(ProbeError::NoFiniteSamples(config.filter_window_s))?;
    Ok(ProbeVerdict {
        f_ext_n,
        f_hard_n: config.f_hard_n,
        collapsibility: collapsibility(f_ext_n, config.f_hard_n),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq5_at_hand_computed_forces() {
        let check = |f_ext: f64, expected: f64| {
            let c = collapsibility(f_ext, 100.0);
            assert!(
                (c - expected).abs() < 1e-12,
                "C({f_ext}) = {c}, expected {expected}"
            );
        };
        check(0.0, 1.0); // nothing holds
        check(50.0, 0.5); // half of hard ground
        check(100.0, 0.0); // hard ground
        check(150.0, 0.0); // harder than the reference: clamped, not negative
        check(16.0, 0.84); // the simulator's soft soil
        check(f64::NAN, 1.0);
    }

    #[test]
    fn the_window_averages_the_end_of_the_push() {
        // 3 s at 100 Hz: contact ramps up over the first second, then holds 40 N +- alternating
        // 3 N of noise. The last 0.5 s window must read the plateau, not the ramp.
        let samples: Vec<f32> = (0..300)
            .map(|i| {
                let t = i as f32 / 100.0;
                let plateau = if t < 1.0 { 40.0 * t } else { 40.0 };
                plateau + if i % 2 == 0 { 3.0 } else { -3.0 }
            })
            .collect();
        let v = evaluate_probe(&samples, 100.0, &CollapsibilityConfig::default()).unwrap();
        assert!((v.f_ext_n - 40.0).abs() < 0.1, "{}", v.f_ext_n);
        assert!((v.collapsibility - 0.6).abs() < 1e-3);
    }

    #[test]
    fn sliding_window_drops_old_samples_and_glitches() {
        let mut f = SlidingWindowFilter::new(0.1);
        assert_eq!(f.mean(), None);
        for i in 0..50 {
            f.push(i as f64 * 0.01, if i < 40 { 0.0 } else { 10.0 });
        }
        // Samples at 0.39 .. 0.49 s are in the window: one zero and ten tens.
        assert_eq!(f.len(), 11);
        assert!((f.mean().unwrap() - 100.0 / 11.0).abs() < 1e-9);
        f.push(0.5, f64::NAN);
        assert_eq!(f.len(), 11);
    }

    #[test]
    fn bad_profiles_are_errors() {
        let cfg = CollapsibilityConfig::default();
        assert_eq!(evaluate_probe(&[], 100.0, &cfg), Err(ProbeError::NoSamples));
        assert_eq!(
            evaluate_probe(&[1.0], 0.0, &cfg),
            Err(ProbeError::BadSampleRate(0.0))
        );
        assert_eq!(
            evaluate_probe(&[f32::NAN; 10], 100.0, &cfg),
            Err(ProbeError::NoFiniteSamples(0.5))
        );
        let bad = CollapsibilityConfig {
            f_hard_n: 0.0,
            ..cfg
        };
        assert_eq!(
            evaluate_probe(&[1.0], 100.0, &bad),
            Err(ProbeError::BadReference(0.0))
        );
    }
}
