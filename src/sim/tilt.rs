//! The electrolytic dual-axis tilt sensor and its counting bridge: the fluid
//! follows the apparent horizon with a first-order lag; the axes have
//! offset, gain and cross-axis errors; the bridge turns each axis angle into
//! integer counts through a linear scale. No I/O, no clock: time comes in.

use super::config::TiltSensorConfig;

/// One reading of the tilt bridge, as its serial line carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTiltCounts {
    /// Forward (X) axis counts.
    pub x_counts: i32,
    /// Side (Y) axis counts.
    pub y_counts: i32,
    /// Sensor temperature, degC.
    pub temp_c: f64,
}

impl SimTiltCounts {
    /// The generic bridge line `X,Y,TEMP` (no line ending), as a home-made
    /// microcontroller bridge would send it.
    pub fn bridge_line(&self) -> String {
        format!("{},{},{:.2}", self.x_counts, self.y_counts, self.temp_c)
    }
}

/// The bridge's linear counts-to-angle scale, per axis (0 forward, 1 side):
/// `angle = (counts - zero) / counts_per_deg`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TiltScale {
    pub zero_counts: [f64; 2],
    pub counts_per_deg: [f64; 2],
}

impl TiltScale {
    pub fn from_config(cfg: &TiltSensorConfig) -> Self {
        TiltScale {
            zero_counts: cfg.zero_counts,
            counts_per_deg: cfg.counts_per_deg,
        }
    }
}

/// Counts to the forward and side axis angles, degrees, with the linear scale.
pub fn tilt_counts_to_deg(c: &SimTiltCounts, scale: &TiltScale) -> (f64, f64) {
    (
        (c.x_counts as f64 - scale.zero_counts[0]) / scale.counts_per_deg[0],
        (c.y_counts as f64 - scale.zero_counts[1]) / scale.counts_per_deg[1],
    )
}

/// Longest integration step of the lag, seconds.
const MAX_STEP_S: f64 = 0.01;

/// The sensor's state: the lagged axis angles.
#[derive(Debug, Clone)]
pub struct TiltSensor {
    cfg: TiltSensorConfig,
    /// Offset, gain and cross-axis errors on.
    errors_on: bool,
    lag_on: bool,
    /// Lagged (forward, side) angles, degrees, and their time.
    lagged: Option<([f64; 2], f64)>,
    max_code: i64,
}

impl TiltSensor {
    pub fn new(cfg: &TiltSensorConfig, errors_on: bool, lag_on: bool) -> Self {
        TiltSensor {
            cfg: cfg.clone(),
            errors_on,
            lag_on,
            lagged: None,
            max_code: (1i64 << cfg.bits) - 1,
        }
    }

    /// Advances the fluid to `t_s` given the true axis angles as a function
    /// of time (degrees); a time earlier than the last one changes nothing.
    pub fn advance(&mut self, t_s: f64, angles_at: impl Fn(f64) -> [f64; 2]) -> [f64; 2] {
        let tau = if self.lag_on {
            self.cfg.time_constant_s
        } else {
            0.0
        };
        let state = match self.lagged {
            // Settled at the first reading.
            None => angles_at(t_s),
            Some((y, t0)) if t_s > t0 && tau > 0.0 => {
                let span = t_s - t0;
                if span > 20.0 * tau {
                    // Long gap: the fluid has settled (to 2e-9 of any step).
                    angles_at(t_s)
                } else {
                    let n = (span / MAX_STEP_S).ceil().max(1.0);
                    let h = span / n;
                    let a = 1.0 - (-h / tau).exp();
                    let mut y = y;
                    for k in 0..n as u64 {
                        // Exact for an input held at the step's midpoint.
                        let u = angles_at(t0 + (k as f64 + 0.5) * h);
                        y[0] += a * (u[0] - y[0]);
                        y[1] += a * (u[1] - y[1]);
                    }
                    y
                }
            }
            Some((_, t0)) if t_s > t0 => angles_at(t_s),
            Some((y, _)) => {
                return y;
            }
        };
        self.lagged = Some((state, t_s));
        state
    }

    /// What the axes report for the lagged angles: offset, gain and
    /// cross-axis errors applied, degrees.
    pub fn indicated_deg(&self, lagged: [f64; 2]) -> [f64; 2] {
        if !self.errors_on {
            return lagged;
        }
        let c = &self.cfg;
        std::array::from_fn(|i| {
            let other = lagged[1 - i];
            lagged[i] * (1.0 + c.gain_error_pct[i] / 100.0)
                + other * c.cross_axis_pct[i] / 100.0
                + c.offset_deg[i]
        })
    }

    /// The bridge's counts for indicated angles (degrees), saturating at
    /// the output width.
    pub fn counts(&self, indicated: [f64; 2], temp_c: f64) -> SimTiltCounts {
        let c = &self.cfg;
        let code = |i: usize| {
            let v = (c.zero_counts[i] + c.counts_per_deg[i] * indicated[i]).round();
            let v = if v.is_finite() { v as i64 } else { 0 };
            // The limit fits in i32 (at most 24 bits).
            v.clamp(0, self.max_code) as i32
        };
        SimTiltCounts {
            x_counts: code(0),
            y_counts: code(1),
            temp_c,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fredericks_scale_round_trip() {
        let s = TiltSensor::new(&TiltSensorConfig::default(), false, false);
        let c = s.counts([-20.0, 20.0], 21.456);
        // 33234 - 20 * 358.1 = 26072; the example's own sensor read 26055.
        assert_eq!(c.x_counts, 26072);
        assert_eq!(c.y_counts, 40396);
        assert_eq!(c.bridge_line(), "26072,40396,21.46");
        let (f, sd) = tilt_counts_to_deg(&c, &TiltScale::from_config(&TiltSensorConfig::default()));
        assert!((f + 20.0).abs() < 0.5 / 358.1);
        assert!((sd - 20.0).abs() < 0.5 / 358.1);
        // Saturation at the 16-bit output.
        assert_eq!(s.counts([100.0, -100.0], 0.0).x_counts, 65535);
        assert_eq!(s.counts([100.0, -100.0], 0.0).y_counts, 0);
    }

    #[test]
    fn lag_reaches_63_pct_after_one_time_constant() {
        let mut s = TiltSensor::new(&TiltSensorConfig::default(), true, true);
        let step = |t: f64| if t > 1.0 { [10.0, -4.0] } else { [0.0, 0.0] };
        assert_eq!(s.advance(1.0, step), [0.0, 0.0]);
        let y = s.advance(1.3, step);
        let want = 1.0 - (-1.0f64).exp();
        assert!((y[0] - 10.0 * want).abs() < 1e-9, "{y:?}");
        assert!((y[1] + 4.0 * want).abs() < 1e-9);
        // Going back in time changes nothing.
        assert_eq!(s.advance(1.2, step), y);
    }

    #[test]
    fn axis_errors_are_offset_gain_and_cross_axis() {
        let s = TiltSensor::new(&TiltSensorConfig::default(), true, true);
        let i = s.indicated_deg([10.0, 5.0]);
        assert!((i[0] - (10.0 * 1.005 + 5.0 * 0.003 + 0.05)).abs() < 1e-12);
        assert!((i[1] - (5.0 * 0.996 - 10.0 * 0.002 - 0.04)).abs() < 1e-12);
        let off = TiltSensor::new(&TiltSensorConfig::default(), false, false);
        assert_eq!(off.indicated_deg([10.0, 5.0]), [10.0, 5.0]);
    }
}
