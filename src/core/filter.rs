//! Filters for the core: wrap-safe heading damping, rate of turn, and a
//! first-order low-pass for tilt. Time steps come in as parameters. Pure.

use super::heading::{wrap180, wrap360};

/// First-order coefficient for a step `dt_s` and time constant `tau_s`.
#[inline]
pub fn alpha(dt_s: f64, tau_s: f64) -> f64 {
    if tau_s <= 0.0 || dt_s <= 0.0 {
        1.0
    } else {
        1.0 - (-dt_s / tau_s).exp()
    }
}

/// Exponential damping of a heading that follows the shortest way round:
/// 359 -> 001 passes through 000, never through 180.
#[derive(Debug, Clone, Default)]
pub struct HeadingDamper {
    tau_s: f64,
    state: Option<(f64, f64)>, // (heading, t)
}

impl HeadingDamper {
    pub fn new(tau_s: f64) -> Self {
        HeadingDamper { tau_s, state: None }
    }
    pub fn set_tau(&mut self, tau_s: f64) {
        self.tau_s = tau_s;
    }
    /// Feeds a heading, returns the damped heading in [0, 360).
    pub fn update(&mut self, heading_deg: f64, t_s: f64) -> f64 {
        let out = match self.state {
            None => wrap360(heading_deg),
            Some((h, t0)) => wrap360(h + alpha(t_s - t0, self.tau_s) * wrap180(heading_deg - h)),
        };
        self.state = Some((out, t_s));
        out
    }
    pub fn reset(&mut self) {
        self.state = None;
    }
}

/// Rate of turn from successive headings, smoothed, in degrees per minute
/// (+ to starboard).
#[derive(Debug, Clone, Default)]
pub struct RateOfTurn {
    tau_s: f64,
    last: Option<(f64, f64)>,
    rate_dps: Option<f64>,
}

impl RateOfTurn {
    pub fn new(tau_s: f64) -> Self {
        RateOfTurn {
            tau_s,
            last: None,
            rate_dps: None,
        }
    }
    /// Feeds a heading; returns the smoothed rate in degrees per minute.
    pub fn update(&mut self, heading_deg: f64, t_s: f64) -> Option<f64> {
        if let Some((h0, t0)) = self.last {
            let dt = t_s - t0;
            if dt > 0.0 {
                let inst = wrap180(heading_deg - h0) / dt;
                self.rate_dps = Some(match self.rate_dps {
                    None => inst,
                    Some(r) => r + alpha(dt, self.tau_s) * (inst - r),
                });
            }
        }
        self.last = Some((heading_deg, t_s));
        self.rate_dps.map(|r| r * 60.0)
    }
    /// The rate in degrees per second, if known.
    pub fn rate_dps(&self) -> Option<f64> {
        self.rate_dps
    }
}

/// First-order low-pass of a scalar.
#[derive(Debug, Clone, Default)]
pub struct LowPass {
    tau_s: f64,
    state: Option<(f64, f64)>,
}

impl LowPass {
    pub fn new(tau_s: f64) -> Self {
        LowPass { tau_s, state: None }
    }
    pub fn update(&mut self, v: f64, t_s: f64) -> f64 {
        let out = match self.state {
            None => v,
            Some((y, t0)) => y + alpha(t_s - t0, self.tau_s) * (v - y),
        };
        self.state = Some((out, t_s));
        out
    }
    pub fn value(&self) -> Option<f64> {
        self.state.map(|s| s.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damping_359_to_001_never_swings_through_180() {
        let mut d = HeadingDamper::new(1.0);
        assert_eq!(d.update(359.0, 0.0), 359.0);
        let mut t = 0.0;
        for _ in 0..200 {
            t += 0.05;
            let h = d.update(1.0, t);
            assert!(!(5.0..355.0).contains(&h), "swung through {h}");
        }
        assert!((wrap180(d.update(1.0, t + 0.05) - 1.0)).abs() < 1e-3);
    }

    #[test]
    fn damping_follows_exponential_law() {
        let mut d = HeadingDamper::new(2.0);
        d.update(10.0, 0.0);
        // One step of dt = tau covers 1 - 1/e of the way.
        let h = d.update(20.0, 2.0);
        assert!((h - (10.0 + 10.0 * (1.0 - (-1f64).exp()))).abs() < 1e-12);
        let mut nd = HeadingDamper::new(0.0);
        nd.update(10.0, 0.0);
        assert_eq!(nd.update(200.0, 0.1), 200.0);
    }

    #[test]
    fn rate_of_turn_in_degrees_per_minute() {
        let mut r = RateOfTurn::new(0.0);
        assert_eq!(r.update(358.0, 0.0), None);
        // 358 -> 002 in 2 s: +4 deg over 2 s = 2 deg/s = 120 deg/min.
        assert_eq!(r.update(2.0, 2.0), Some(120.0));
        assert_eq!(r.update(0.0, 3.0), Some(-120.0));
    }
}
