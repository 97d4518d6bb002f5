//! Builds the sensor source and the core's configuration from the daemon's
//! configuration: the one place that knows which backend names exist.
//!
//! Owns the mapping from `[sensors]`, `[core]`, `[declination]` and `[sim]`
//! to a [`SensorSource`] and a [`CompassConfig`]; opens no device itself
//! (sources open theirs when built).

use crate::acquisition::{DeviceStatus, SensorEvent, SensorSource, SourceError, Truth};
use crate::core::heading::wrap360;
use crate::core::{CompassConfig, DeclinationSource, MagSample, Mounting, TiltSample};

use super::config::{Config, ConfigError, Problem};

/// The core's configuration from `[core]` and `[declination]`.
pub fn compass_config(cfg: &Config) -> Result<CompassConfig, Problem> {
    let mounting = cfg.core.mounting().map_err(|e| Problem {
        key: "core.mounting".into(),
        message: e.to_string(),
        location: None,
    })?;
    Ok(CompassConfig {
        mag_mounting: mounting,
        damping_tau_s: cfg.core.damping_s,
        rot_tau_s: cfg.core.rot_tau_s,
        tilt_tau_s: cfg.core.tilt_tau_s,
        tilt_stale_s: cfg.core.tilt_stale_s,
        max_tilt_deg: cfg.core.max_tilt_deg,
        offset_schedule: cfg.core.offset_refresh.schedule(),
        declination: cfg
            .declination
            .fixed_deg
            .map(|d| (d, DeclinationSource::Fixed)),
        ..CompassConfig::default()
    })
}

/// Backend-specific checks, for validation.
pub fn check(cfg: &Config) -> Vec<Problem> {
    let mut out = Vec::new();
    if cfg.sensors.backend == "sim" {
        if let Err(p) = PlaceholderSource::from_config(cfg) {
            out.push(p);
        }
    }
    out
}

/// The sensor source named by `sensors.backend`, and the core's configuration.
pub fn build_source(cfg: &Config) -> Result<(Box<dyn SensorSource>, CompassConfig), ConfigError> {
    let compass = compass_config(cfg).map_err(|p| ConfigError::Invalid(vec![p]))?;
    let source: Box<dyn SensorSource> = match cfg.sensors.backend.as_str() {
        "sim" => Box::new(
            PlaceholderSource::from_config(cfg).map_err(|p| ConfigError::Invalid(vec![p]))?,
        ),
        other => {
            return Err(ConfigError::Invalid(vec![Problem {
                key: "sensors.backend".into(),
                message: format!(
                    "unknown backend {other:?}; known: {}",
                    super::config::BACKENDS.join(", ")
                ),
                location: None,
            }]))
        }
    };
    Ok((source, compass))
}

/// A small deterministic stand-in for the physical simulator: a level
/// vehicle turning steadily at `turn_rate_dps` in a 50 uT field dipping
/// 65 degrees, with no sensor errors. It emits fields in microtesla in the
/// sensor frame of the configured mounting, a level tilt, and the truth.
#[derive(Debug, Clone)]
pub struct PlaceholderSource {
    period_s: f64,
    turn_rate_dps: f64,
    field_ut: f64,
    dip_deg: f64,
    declination_deg: f64,
    publish_truth: bool,
    mounting: Mounting,
    last_good_s: Option<f64>,
}

impl PlaceholderSource {
    pub const FIELD_UT: f64 = 50.0;
    pub const DIP_DEG: f64 = 65.0;
    pub const TURN_RATE_DPS: f64 = 3.0;

    pub fn from_config(cfg: &Config) -> Result<PlaceholderSource, Problem> {
        let publish_truth = match cfg.sim.as_ref().and_then(|s| s.get("publish_truth")) {
            None => false,
            Some(toml::Value::Boolean(b)) => *b,
            Some(other) => {
                return Err(Problem {
                    key: "sim.publish_truth".into(),
                    message: format!("expected true or false, got a {}", other.type_str()),
                    location: None,
                })
            }
        };
        Ok(PlaceholderSource {
            period_s: 1.0 / cfg.sensors.rate_hz,
            turn_rate_dps: Self::TURN_RATE_DPS,
            field_ut: Self::FIELD_UT,
            dip_deg: Self::DIP_DEG,
            declination_deg: cfg.declination.fixed_deg.unwrap_or(0.0),
            publish_truth,
            mounting: cfg.core.mounting().unwrap_or_default(),
            last_good_s: None,
        })
    }

    /// The magnetic heading at source time `t_s`, degrees.
    pub fn mheading_at(&self, t_s: f64) -> f64 {
        wrap360(self.turn_rate_dps * t_s)
    }
}

impl SensorSource for PlaceholderSource {
    fn cycle(
        &mut self,
        now_s: f64,
        _refresh_offset: bool,
    ) -> Result<Vec<(f64, SensorEvent)>, SourceError> {
        let psi = self.mheading_at(now_s).to_radians();
        let dip = self.dip_deg.to_radians();
        let h = self.field_ut * dip.cos();
        // Level body frame (forward, right, down): heading = atan2(-y, x).
        let body = nalgebra::Vector3::new(h * psi.cos(), -h * psi.sin(), self.field_ut * dip.sin());
        let sensor = self.mounting.matrix().transpose() * body;
        let mut ev = vec![(
            now_s,
            SensorEvent::Tilt(TiltSample::Euler {
                pitch_deg: 0.0,
                roll_deg: 0.0,
            }),
        )];
        if self.publish_truth {
            let m = self.mheading_at(now_s);
            ev.push((
                now_s,
                SensorEvent::Truth(Truth {
                    heading_deg: wrap360(m + self.declination_deg),
                    mheading_deg: m,
                    pitch_deg: 0.0,
                    roll_deg: 0.0,
                }),
            ));
        }
        ev.push((
            now_s,
            SensorEvent::Mag(MagSample::FieldUt([sensor.x, sensor.y, sensor.z])),
        ));
        self.last_good_s = Some(now_s);
        Ok(ev)
    }

    fn period_s(&self) -> f64 {
        self.period_s
    }

    fn devices(&self) -> Vec<DeviceStatus> {
        vec![DeviceStatus {
            role: "magnetometer+tilt".into(),
            device: "placeholder simulator".into(),
            state: "ok".into(),
            last_good_s: self.last_good_s,
            ..DeviceStatus::default()
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acquisition::run_offline;
    use crate::core::Compass;

    #[test]
    fn placeholder_heading_matches_its_truth_for_any_mounting() {
        for mounting in ["x-forward,z-down", "y-forward,z-up", "-z-forward,x-down"] {
            let mut cfg = Config::default();
            cfg.core.mounting = mounting.into();
            cfg.declination.fixed_deg = Some(-12.5);
            let mut sim = toml::Table::new();
            sim.insert("publish_truth".into(), toml::Value::Boolean(true));
            cfg.sim = Some(sim);
            let (mut src, cc) = build_source(&cfg).unwrap();
            let mut compass = Compass::new(cc);
            let out = run_offline(src.as_mut(), &mut compass, 0.0, 50);
            assert_eq!(out.len(), 50);
            for (att, truth) in &out {
                let truth = truth.expect("truth published");
                let e = Compass::heading_error(att.mheading_deg, truth.mheading_deg);
                assert!(e.abs() < 1e-9, "{mounting}: {e}");
                let t = att.heading_deg.unwrap();
                assert!(Compass::heading_error(t, truth.heading_deg).abs() < 1e-9);
                assert!((att.field_ut - 50.0).abs() < 1e-9);
                assert!((att.dip_deg - 65.0).abs() < 1e-9);
            }
            // 3 deg/s at 10 Hz: the 50th sample (t = 4.9 s) is at 14.7 deg.
            assert!((out[49].0.mheading_deg - 14.7).abs() < 1e-9);
        }
    }

    #[test]
    fn unknown_backend_is_named() {
        let mut cfg = Config::default();
        cfg.sensors.backend = "ouija".into();
        let Err(e) = build_source(&cfg) else {
            panic!("built")
        };
        assert_eq!(
            e.to_string(),
            "sensors.backend: unknown backend \"ouija\"; known: sim"
        );
    }
}
