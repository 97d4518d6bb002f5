//! A simulated MEMS gyro: what a consumer part reads for a true body rate.
//!
//! Owns the error model: a turn-on bias, a bias instability (a first-order
//! Gauss-Markov walk of the bias with its correlation time), white rate
//! noise (angle random walk, given as a density and sampled at the part's
//! own output rate, so its per-sample sigma is `density * sqrt(rate)`), and
//! a scale-factor error per axis. Pure: the caller supplies the true rate,
//! the time and the random source; nothing here reads a clock. Also owns
//! the `[sim.gyro]` section ([`GyroSensorConfig`]): its keys, defaults and
//! checks. The simulator (`super::Simulator::gyro_at`) samples it at its
//! own rate; docs/performance.md has the scenarios measured with and
//! without it.

use rand::rngs::SmallRng;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Fastest output rate `[sim.gyro]` accepts, Hz (a consumer MEMS gyro's
/// highest data rates are of this order).
pub const MAX_GYRO_RATE_HZ: f64 = 2000.0;

/// Largest scale-factor error accepted, as a fraction.
pub const MAX_SCALE_ERROR: f64 = 0.5;

/// The error figures of one gyro, deg/s unless named otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroModel {
    /// Output data rate, Hz.
    pub rate_hz: f64,
    /// Turn-on bias per axis, deg/s.
    pub bias_dps: [f64; 3],
    /// Bias instability: the 1-sigma of the wandering part of the bias,
    /// deg/s.
    pub bias_instability_dps: f64,
    /// Correlation time of that wander, s.
    pub bias_correlation_s: f64,
    /// White rate noise density, deg/s/sqrt(Hz).
    pub noise_dps_per_sqrt_hz: f64,
    /// Scale-factor error per axis, as a fraction (0.01 reads 1 % high).
    pub scale_error: [f64; 3],
}

impl Default for GyroModel {
    /// An ICM-20948-class part after factory trim, at 100 Hz: 0.2 deg/s of
    /// turn-on bias, 0.01 deg/s of instability over 100 s, 0.015
    /// deg/s/sqrt(Hz) of noise, 0.5 % of scale error.
    fn default() -> Self {
        GyroModel {
            rate_hz: 100.0,
            bias_dps: [0.2, -0.15, 0.1],
            bias_instability_dps: 0.01,
            bias_correlation_s: 100.0,
            noise_dps_per_sqrt_hz: 0.015,
            scale_error: [0.005, -0.005, 0.005],
        }
    }
}

/// `[sim.gyro]`: when present, the simulator carries a MEMS gyro sampled at
/// its own rate, in the magnetometer's sensor frame (`sim.mounting`; the
/// daemon reads it through `core.accel_mounting`, which defaults to the
/// same mounting). Absent: no gyro. Every key defaults to
/// [`GyroModel::default`] (an ICM-20948-class part at 100 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GyroSensorConfig {
    /// Output data rate, Hz (its own clock, independent of
    /// `sensors.rate_hz`); at most [`MAX_GYRO_RATE_HZ`].
    pub rate_hz: f64,
    /// Turn-on bias per sensor axis, deg/s.
    pub bias_dps: [f64; 3],
    /// Bias instability: 1-sigma of the bias's wander, deg/s.
    pub bias_instability_dps: f64,
    /// Correlation time of that wander, s (0: no wander).
    pub bias_correlation_s: f64,
    /// White rate noise density, deg/s/sqrt(Hz).
    pub noise_dps_per_sqrt_hz: f64,
    /// Scale-factor error per sensor axis, as a fraction (0.01 reads 1 %
    /// high); below [`MAX_SCALE_ERROR`] in size.
    pub scale_error: [f64; 3],
}

impl Default for GyroSensorConfig {
    fn default() -> Self {
        let m = GyroModel::default();
        GyroSensorConfig {
            rate_hz: m.rate_hz,
            bias_dps: m.bias_dps,
            bias_instability_dps: m.bias_instability_dps,
            bias_correlation_s: m.bias_correlation_s,
            noise_dps_per_sqrt_hz: m.noise_dps_per_sqrt_hz,
            scale_error: m.scale_error,
        }
    }
}

impl GyroSensorConfig {
    /// The error model, with the switched-off sources zeroed: `bias` (the
    /// turn-on bias and its instability), `noise` (the white rate noise),
    /// `scale` (the scale-factor error).
    pub fn model(&self, bias: bool, noise: bool, scale: bool) -> GyroModel {
        GyroModel {
            rate_hz: self.rate_hz,
            bias_dps: if bias { self.bias_dps } else { [0.0; 3] },
            bias_instability_dps: if bias { self.bias_instability_dps } else { 0.0 },
            bias_correlation_s: self.bias_correlation_s,
            noise_dps_per_sqrt_hz: if noise {
                self.noise_dps_per_sqrt_hz
            } else {
                0.0
            },
            scale_error: if scale { self.scale_error } else { [0.0; 3] },
        }
    }

    /// Every value out of its range, `(key, message)`, in the order of the
    /// section.
    pub fn problems(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let r = self.rate_hz;
        if !(r.is_finite() && r > 0.0 && r <= MAX_GYRO_RATE_HZ) {
            out.push((
                "sim.gyro.rate_hz".into(),
                format!("must be > 0 and at most {MAX_GYRO_RATE_HZ} Hz (got {r})"),
            ));
        }
        for (i, b) in self.bias_dps.iter().enumerate() {
            if !b.is_finite() {
                out.push((
                    format!("sim.gyro.bias_dps[{i}]"),
                    format!("must be a finite number (got {b})"),
                ));
            }
        }
        for (k, v) in [
            ("sim.gyro.bias_instability_dps", self.bias_instability_dps),
            ("sim.gyro.bias_correlation_s", self.bias_correlation_s),
            ("sim.gyro.noise_dps_per_sqrt_hz", self.noise_dps_per_sqrt_hz),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                out.push((k.into(), format!("must be >= 0 (got {v})")));
            }
        }
        for (i, x) in self.scale_error.iter().enumerate() {
            if !(x.is_finite() && x.abs() < MAX_SCALE_ERROR) {
                out.push((
                    format!("sim.gyro.scale_error[{i}]"),
                    format!("must be a fraction within +-{MAX_SCALE_ERROR} (got {x}; 0.01 is 1 %)"),
                ));
            }
        }
        out
    }
}

/// One gyro's state: the wandering part of its bias.
#[derive(Debug, Clone)]
pub struct SimGyro {
    model: GyroModel,
    walk_dps: [f64; 3],
    last_t_s: Option<f64>,
}

impl SimGyro {
    /// A gyro with `model`, its bias wander starting at zero.
    pub fn new(model: GyroModel) -> Self {
        SimGyro {
            model,
            walk_dps: [0.0; 3],
            last_t_s: None,
        }
    }

    /// The model.
    pub fn model(&self) -> &GyroModel {
        &self.model
    }

    /// The bias the part has now (turn-on plus wander), deg/s.
    pub fn bias_dps(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.model.bias_dps[i] + self.walk_dps[i])
    }

    /// The reading at `t_s` for the true body rate `true_dps`: scale error,
    /// bias (advanced to `t_s`) and white noise at the output rate.
    pub fn read(&mut self, true_dps: [f64; 3], t_s: f64, rng: &mut SmallRng) -> [f64; 3] {
        let m = self.model;
        let dt = self.last_t_s.map_or(0.0, |t0| (t_s - t0).max(0.0));
        self.last_t_s = Some(t_s);
        if dt > 0.0 && m.bias_correlation_s > 0.0 {
            // Exact discretisation of the Gauss-Markov process.
            let phi = (-dt / m.bias_correlation_s).exp();
            let q = m.bias_instability_dps * (1.0 - phi * phi).max(0.0).sqrt();
            for w in &mut self.walk_dps {
                let z: f64 = rng.sample(StandardNormal);
                *w = phi * *w + q * z;
            }
        }
        let white = m.noise_dps_per_sqrt_hz * m.rate_hz.max(0.0).sqrt();
        let bias = self.bias_dps();
        std::array::from_fn(|i| {
            let z: f64 = rng.sample(StandardNormal);
            true_dps[i] * (1.0 + m.scale_error[i]) + bias[i] + white * z
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn a_noiseless_gyro_reads_scale_and_bias_exactly() {
        let model = GyroModel {
            bias_instability_dps: 0.0,
            noise_dps_per_sqrt_hz: 0.0,
            ..GyroModel::default()
        };
        let mut g = SimGyro::new(model);
        let mut rng = SmallRng::seed_from_u64(1);
        let r = g.read([10.0, -20.0, 3.0], 0.0, &mut rng);
        // 10 * 1.005 + 0.2, -20 * 0.995 - 0.15, 3 * 1.005 + 0.1.
        let want = [10.25, -20.05, 3.115];
        assert!(
            r.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12),
            "{r:?}"
        );
    }

    #[test]
    fn the_section_defaults_to_the_model_and_switches_sources_off() {
        let c = GyroSensorConfig::default();
        assert_eq!(c.model(true, true, true), GyroModel::default());
        let off = c.model(false, false, false);
        assert_eq!(off.bias_dps, [0.0; 3]);
        assert_eq!(off.bias_instability_dps, 0.0);
        assert_eq!(off.noise_dps_per_sqrt_hz, 0.0);
        assert_eq!(off.scale_error, [0.0; 3]);
        assert_eq!(off.rate_hz, 100.0);
        assert!(c.problems().is_empty());
    }

    #[test]
    fn problems_name_their_keys() {
        let c = GyroSensorConfig {
            rate_hz: 5000.0,
            bias_dps: [0.0, f64::INFINITY, 0.0],
            bias_instability_dps: -0.1,
            noise_dps_per_sqrt_hz: f64::NAN,
            scale_error: [0.0, 0.0, 0.5],
            ..GyroSensorConfig::default()
        };
        let keys: Vec<String> = c.problems().into_iter().map(|p| p.0).collect();
        assert_eq!(
            keys,
            [
                "sim.gyro.rate_hz",
                "sim.gyro.bias_dps[1]",
                "sim.gyro.bias_instability_dps",
                "sim.gyro.noise_dps_per_sqrt_hz",
                "sim.gyro.scale_error[2]"
            ]
        );
        for bad in [0.0, -1.0, f64::NAN] {
            let c = GyroSensorConfig {
                rate_hz: bad,
                ..GyroSensorConfig::default()
            };
            assert_eq!(c.problems()[0].0, "sim.gyro.rate_hz");
        }
    }

    #[test]
    fn white_noise_per_sample_is_the_density_times_root_rate() {
        let model = GyroModel {
            bias_dps: [0.0; 3],
            bias_instability_dps: 0.0,
            scale_error: [0.0; 3],
            ..GyroModel::default()
        };
        let mut g = SimGyro::new(model);
        let mut rng = SmallRng::seed_from_u64(7);
        let n = 40_000;
        let mut sq = 0.0;
        for k in 0..n {
            let r = g.read([0.0; 3], k as f64 / 100.0, &mut rng);
            sq += r[0] * r[0];
        }
        // 0.015 * sqrt(100) = 0.15 deg/s; 40 000 samples pin it to 1 %.
        let sigma = (sq / n as f64).sqrt();
        assert!((sigma - 0.15).abs() < 0.0015, "{sigma}");
    }

    #[test]
    fn bias_wander_has_the_instability_as_its_spread() {
        let model = GyroModel {
            bias_dps: [0.0; 3],
            noise_dps_per_sqrt_hz: 0.0,
            scale_error: [0.0; 3],
            bias_correlation_s: 1.0,
            bias_instability_dps: 0.05,
            ..GyroModel::default()
        };
        let mut g = SimGyro::new(model);
        let mut rng = SmallRng::seed_from_u64(3);
        let (mut sq, mut n) = (0.0, 0.0);
        for k in 0..200_000 {
            let r = g.read([0.0; 3], k as f64 / 100.0, &mut rng);
            if k > 1000 {
                sq += r[2] * r[2];
                n += 1.0;
            }
        }
        // 2000 correlation times: the spread within 5 % of 0.05 deg/s.
        let s = (sq / n).sqrt();
        assert!((s - 0.05).abs() < 0.0025, "{s}");
    }
}
