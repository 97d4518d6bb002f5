//! Accuracy of the whole pipeline against the simulator's truth: the core
//! configured to match a simulator, heading error statistics over a run,
//! and the table of errors with each error source switched off in turn.
//! Offline and deterministic: runs use source time only, never a clock.

use super::{ideal_calibration, SimConfig, SimError, SimErrors, SimSource, Simulator};
use crate::acquisition::run_offline;
use crate::core::heading::wrap180;
use crate::core::{Compass, CompassConfig, DeclinationSource, IronCorrection, OffsetSchedule};

/// Earth's field at the default place and date (50.80 N, 1.30 W, sea level,
/// 2026-06-01) from WMM2025, NED microtesla (horizontal 19.96 uT = 200 mG,
/// dip 65.9 deg, declination 0.8 deg E); pinned against the model in a
/// test.
pub const DEFAULT_FIELD_NED_UT: [f64; 3] = [19.957, 0.285, 44.609];

/// Heading error statistics of one run, degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorStats {
    pub rms_deg: f64,
    pub max_deg: f64,
    /// Reports compared.
    pub samples: usize,
}

/// A core configuration that matches a simulator: its mounting (the
/// magnetometer's, and the accelerometer's and gyro's, which share its
/// frame), its bridge sensitivity, the exact iron correction, the
/// declination of the field in use, and turn compensation lagged like the
/// tilt sensor (on only when the simulator produces the turn effect).
pub fn matching_compass_config(sim: &Simulator) -> Result<CompassConfig, SimError> {
    let cfg = sim.config();
    let (offset, matrix) = ideal_calibration(cfg)?;
    let mut c = CompassConfig {
        mag_mounting: sim.mounting(),
        accel_mounting: sim.mounting(),
        sensitivity_per_ut: sim.sensitivity_v_per_ut(),
        iron: Some(IronCorrection {
            offset_ut: offset,
            matrix,
            residual_ut: 0.0,
        }),
        declination: Some((sim.declination_deg(), DeclinationSource::Model)),
        ..CompassConfig::default()
    };
    // Turn compensation only when the simulated tilt sensor feels turns:
    // otherwise the correction itself would be the error.
    c.motion.turn_compensation = cfg.errors.turn_acceleration;
    c.motion.tilt_sensor_tau_s = if cfg.errors.tilt_lag {
        cfg.tilt.time_constant_s
    } else {
        0.0
    };
    Ok(c)
}

/// Runs a simulator through the core for `seconds` and compares the true
/// heading of every report after `skip_s` (the start-up) with the truth.
pub fn heading_error_stats(
    cfg: &SimConfig,
    earth_ned_ut: [f64; 3],
    compass_cfg: Option<CompassConfig>,
    seconds: f64,
    skip_s: f64,
) -> Result<ErrorStats, SimError> {
    let sim = Simulator::new(cfg, earth_ned_ut)?;
    let ccfg = match compass_cfg {
        Some(c) => c,
        None => matching_compass_config(&sim)?,
    };
    let mut compass = Compass::new(ccfg);
    let mut src = SimSource::new(sim);
    let cycles = (seconds.max(0.0) * cfg.mag_rate_hz).round() as usize;
    let reports = run_offline(&mut src, &mut compass, 0.0, cycles);
    let (mut sum2, mut max, mut n) = (0.0, 0.0f64, 0usize);
    for (att, truth) in &reports {
        let (Some(h), Some(tr)) = (att.heading_deg, truth) else {
            continue;
        };
        if att.t_s < skip_s {
            continue;
        }
        let e = wrap180(h - tr.heading_deg);
        sum2 += e * e;
        max = max.max(e.abs());
        n += 1;
    }
    Ok(ErrorStats {
        rms_deg: if n > 0 { (sum2 / n as f64).sqrt() } else { 0.0 },
        max_deg: max,
        samples: n,
    })
}

/// The accuracy table for a configuration: heading RMS and maximum error
/// with all sources on, with each source off in turn, with each source
/// alone, and with all off, the core refreshing the set/reset offset on
/// `schedule`. Rows, in [`SimErrors::NAMES`] order (then
/// [`SimErrors::GYRO_NAMES`] when the configuration has a `[sim.gyro]`):
/// `("all on", ..)`, `("no <source>", ..)`, `("only <source>", ..)`,
/// `("all off", ..)`.
pub fn accuracy_table_for(
    cfg: &SimConfig,
    earth_ned_ut: [f64; 3],
    seconds: f64,
    schedule: OffsetSchedule,
) -> Result<Vec<(String, f64, f64)>, SimError> {
    let skip_s = 1.0;
    let mut rows = Vec::new();
    let mut run = |name: String, errors: SimErrors| -> Result<(), SimError> {
        let c = SimConfig {
            errors,
            ..cfg.clone()
        };
        let mut core = matching_compass_config(&Simulator::new(&c, earth_ned_ut)?)?;
        core.offset_schedule = schedule;
        let s = heading_error_stats(&c, earth_ned_ut, Some(core), seconds, skip_s)?;
        rows.push((name, s.rms_deg, s.max_deg));
        Ok(())
    };
    let gyro_names: &[&str] = if cfg.gyro.is_some() {
        &SimErrors::GYRO_NAMES
    } else {
        &[]
    };
    let names: Vec<&str> = SimErrors::NAMES.iter().chain(gyro_names).copied().collect();
    run("all on".into(), cfg.errors)?;
    for &name in &names {
        if let Some(e) = cfg.errors.with(name, false) {
            run(format!("no {name}"), e)?;
        }
    }
    for &name in &names {
        if let Some(e) = SimErrors::all(false).with(name, true) {
            run(format!("only {name}"), e)?;
        }
    }
    run("all off".into(), SimErrors::all(false))?;
    Ok(rows)
}

/// The accuracy table of the default scenario (seed error figures, the
/// default place's field, a full set/reset cycle every sample) over
/// `seconds` of simulated time.
pub fn accuracy_table(seconds: f64) -> Vec<(String, f64, f64)> {
    // The defaults are valid; an error here would be a defect caught by tests.
    accuracy_table_for(
        &SimConfig::default(),
        DEFAULT_FIELD_NED_UT,
        seconds,
        OffsetSchedule::EverySample,
    )
    .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_magnetic_model::time::{Date, Month};
    use world_magnetic_model::uom::si::angle::degree;
    use world_magnetic_model::uom::si::f32::{Angle, Length};
    use world_magnetic_model::uom::si::length::kilometer;
    use world_magnetic_model::uom::si::magnetic_flux_density::microtesla;
    use world_magnetic_model::GeomagneticField;

    #[test]
    fn default_field_is_the_wmm_at_the_default_place() {
        let cfg = SimConfig::default();
        let date = Date::from_calendar_date(2026, Month::June, 1).unwrap();
        assert_eq!(cfg.date().unwrap(), date);
        let f = GeomagneticField::new(
            Length::new::<kilometer>(cfg.alt_km as f32),
            Angle::new::<degree>(cfg.lat_deg as f32),
            Angle::new::<degree>(cfg.lon_deg as f32),
            date,
        )
        .unwrap();
        let got = [
            f.x().get::<microtesla>() as f64,
            f.y().get::<microtesla>() as f64,
            f.z().get::<microtesla>() as f64,
        ];
        println!(
            "WMM at default place: {got:?} uT, declination {}",
            f.declination().get::<degree>()
        );
        for a in 0..3 {
            assert!((got[a] - DEFAULT_FIELD_NED_UT[a]).abs() < 0.001, "{got:?}");
        }
    }
}
