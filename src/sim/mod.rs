//! The physical simulator: a vehicle moving through Earth's field in a
//! seaway, carrying a magnetoresistive bridge behind an amplifier and an
//! ADC, an electrolytic tilt sensor behind a counting bridge (or an
//! accelerometer) and, with `[sim.gyro]`, a MEMS gyro at its own rate. It
//! emits what hardware emits (ADC counts for the set and reset states,
//! tilt-bridge counts, gyro rates stamped at their own instants) so that
//! the same acquisition and core path runs as on hardware, plus the truth
//! for each magnetometer sample.
//!
//! Deterministic: every random process draws from generators seeded by
//! `sim.seed`, and time only ever comes in as a parameter. It must never
//! read a clock, sleep or do I/O; the acquisition thread paces it. Earth's
//! field is an input (the daemon evaluates the World Magnetic Model).

pub mod accel;
pub mod accuracy;
pub mod bridge;
pub mod config;
pub mod gyro;
pub mod motion;
pub mod tilt;

use nalgebra::{Matrix3, Vector3};
use rand::rngs::SmallRng;
use rand::SeedableRng;

use crate::acquisition::{DeviceStatus, SensorEvent, SensorSource, SourceError, Truth};
use crate::core::frame::Mounting;
use crate::core::heading::wrap360;
use crate::core::sample::{MagSample, MotionAid, StrapState};

pub use accuracy::{
    accuracy_table, accuracy_table_for, heading_error_stats, matching_compass_config, ErrorStats,
    DEFAULT_FIELD_NED_UT,
};
pub use bridge::{Adc, Bridge, UT_PER_GAUSS};
pub use config::{
    AdcConfig, BridgeConfig, Leg, MagnetConfig, PlatformConfig, SeawayConfig, SimConfig, SimErrors,
    TemperatureConfig, TiltSensorConfig, MPS_PER_KNOT,
};
pub use gyro::{GyroModel, GyroSensorConfig, SimGyro};
pub use motion::{inclinometer_angles, Kinematics, Motion};
pub use tilt::{tilt_counts_to_deg, SimTiltCounts, TiltScale, TiltSensor};

use crate::drivers::tiltbridge::{GenericLineConfig, Protocol, TiltDecoder, TiltReading};
use crate::drivers::tiltcal::{AxisCalibration, AxisMap, Curve, InclinometerCal};

/// Why a simulator could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("{key}: {message}")]
    Invalid { key: String, message: String },
    #[error("sim: {0}")]
    Parse(String),
}

/// ADC counts of one full set/reset cycle, per sensor axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimMagCounts {
    pub set: [i32; 3],
    pub reset: [i32; 3],
}

/// What one magnetometer cycle produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimMag {
    /// SET, convert X Y Z, RESET, convert X Y Z.
    SetReset(SimMagCounts),
    /// One conversion in the persisting strap state.
    Single { state: StrapState, counts: [i32; 3] },
}

impl SimMag {
    /// Volts at the ADC input, as the hardware path computes them:
    /// `volts = counts * lsb_v`.
    pub fn to_sample(&self, lsb_v: f64) -> MagSample {
        let v = |c: [i32; 3]| c.map(|x| x as f64 * lsb_v);
        match *self {
            SimMag::SetReset(c) => MagSample::SetReset {
                set: v(c.set),
                reset: v(c.reset),
            },
            SimMag::Single { state, counts } => MagSample::Single {
                state,
                value: v(counts),
            },
        }
    }
}

/// Everything observable at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSample {
    pub t_s: f64,
    pub tilt: SimTiltCounts,
    pub mag: SimMag,
    pub truth: Truth,
}

/// Seeds of the independent random streams, so that switching one error
/// source off leaves the others' draws unchanged.
const STREAM_NOISE: u64 = 0x6e6f_6973_6500_0001;
const STREAM_REPEAT: u64 = 0x7265_7065_6174_0002;
const STREAM_ACCEL: u64 = 0x6163_6365_6c00_0003;
const STREAM_GYRO: u64 = 0x6779_726f_0000_0004;

/// The simulator.
#[derive(Debug, Clone)]
pub struct Simulator {
    cfg: SimConfig,
    earth_ned_ut: Vector3<f64>,
    declination_deg: f64,
    motion: Motion,
    mounting: Mounting,
    soft_iron: Matrix3<f64>,
    hard_iron_ut: Vector3<f64>,
    bridge: Bridge,
    tilt: TiltSensor,
    accel: Option<accel::SimAccel>,
    gyro: Option<gyro::SimGyro>,
    lever_m: Vector3<f64>,
    rng_noise: SmallRng,
    rng_repeat: SmallRng,
    rng_accel: SmallRng,
    rng_gyro: SmallRng,
}

/// The exact hard- and soft-iron correction for the configured platform,
/// body frame: `offset_ut` = the hard iron, `matrix` (row-major) = the
/// inverse of the soft iron, so that `matrix * (measured - offset)` is
/// Earth's field.
pub fn ideal_calibration(cfg: &SimConfig) -> Result<([f64; 3], [[f64; 3]; 3]), SimError> {
    let s = Matrix3::from_fn(|i, j| cfg.platform.soft_iron[i][j]);
    let inv = s.try_inverse().ok_or_else(|| SimError::Invalid {
        key: "sim.platform.soft_iron".into(),
        message: "is singular (no correction can invert it)".into(),
    })?;
    Ok((
        cfg.platform.hard_iron_ut,
        std::array::from_fn(|i| std::array::from_fn(|j| inv[(i, j)])),
    ))
}

impl Simulator {
    /// Builds a simulator from a configuration and Earth's field in NED
    /// (true north, east, down), microtesla. `sim.field_ned_ut`, when set,
    /// replaces `earth_ned_ut`.
    pub fn new(cfg: &SimConfig, earth_ned_ut: [f64; 3]) -> Result<Self, SimError> {
        cfg.validate()?;
        let earth = cfg.field_ned_ut.unwrap_or(earth_ned_ut);
        if !earth.iter().all(|v| v.is_finite()) || earth[0].hypot(earth[1]) <= 0.0 {
            return Err(SimError::Invalid {
                key: "earth field".into(),
                message: format!(
                    "{earth:?} uT has no usable horizontal component: heading is undefined"
                ),
            });
        }
        let mounting = cfg.mounting()?;
        let e = cfg.errors;
        Ok(Simulator {
            earth_ned_ut: Vector3::from(earth),
            declination_deg: earth[1].atan2(earth[0]).to_degrees(),
            motion: Motion::new(cfg),
            mounting,
            soft_iron: Matrix3::from_fn(|i, j| cfg.platform.soft_iron[i][j]),
            hard_iron_ut: Vector3::from(cfg.platform.hard_iron_ut),
            bridge: Bridge::new(&cfg.bridge, &cfg.adc, e),
            tilt: TiltSensor::new(&cfg.tilt, e.tilt_sensor, e.tilt_lag),
            accel: cfg
                .accel
                .as_ref()
                .map(|a| accel::SimAccel::new(a, e.tilt_sensor, e.noise)),
            gyro: cfg
                .gyro
                .as_ref()
                .map(|g| gyro::SimGyro::new(g.model(e.gyro_bias, e.gyro_noise, e.gyro_scale))),
            lever_m: Vector3::from(cfg.tilt.lever_arm_m),
            rng_noise: SmallRng::seed_from_u64(cfg.seed ^ STREAM_NOISE),
            rng_repeat: SmallRng::seed_from_u64(cfg.seed ^ STREAM_REPEAT),
            rng_accel: SmallRng::seed_from_u64(cfg.seed ^ STREAM_ACCEL),
            rng_gyro: SmallRng::seed_from_u64(cfg.seed ^ STREAM_GYRO),
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Earth's field in use, NED microtesla.
    pub fn earth_ned_ut(&self) -> [f64; 3] {
        self.earth_ned_ut.into()
    }

    /// Declination of the field in use, degrees east positive.
    pub fn declination_deg(&self) -> f64 {
        self.declination_deg
    }

    /// Dip of the field in use, degrees (+ down).
    pub fn dip_deg(&self) -> f64 {
        let e = self.earth_ned_ut;
        e.z.atan2(e.x.hypot(e.y)).to_degrees()
    }

    /// Volts per ADC count: `volts = counts * counts_to_volts()`.
    pub fn counts_to_volts(&self) -> f64 {
        self.bridge.adc().lsb_v
    }

    /// Nominal bridge sensitivity per sensor axis, volts at the ADC input
    /// per microtesla (the core's `sensitivity_per_ut` for volt samples).
    pub fn sensitivity_v_per_ut(&self) -> [f64; 3] {
        self.bridge.sensitivity_v_per_ut()
    }

    /// The tilt bridge's linear counts-to-angle scale.
    pub fn tilt_scale(&self) -> TiltScale {
        TiltScale::from_config(&self.cfg.tilt)
    }

    /// The magnetometer's mounting (sensor to body).
    pub fn mounting(&self) -> Mounting {
        self.mounting
    }

    /// The vehicle's motion.
    pub fn motion(&self) -> &Motion {
        &self.motion
    }

    /// Sensor temperature at `t_s`, degC.
    pub fn temperature_c(&self, t_s: f64) -> f64 {
        let c = &self.cfg.temperature;
        c.start_c
            + c.ramp_c_per_min * t_s / 60.0
            + c.sine_amplitude_c * (std::f64::consts::TAU * t_s / c.sine_period_s).sin()
    }

    /// The true attitude at `t_s`.
    pub fn truth_at(&self, t_s: f64) -> Truth {
        let k = self.motion.at(t_s);
        let heading = wrap360(k.heading_deg);
        Truth {
            heading_deg: heading,
            mheading_deg: wrap360(heading - self.declination_deg),
            pitch_deg: k.pitch_rad.to_degrees(),
            roll_deg: k.roll_rad.to_degrees(),
        }
    }

    /// The field at the magnetometer, body frame, microtesla: the platform's
    /// iron acting on Earth's field, plus the magnet while it is there.
    pub fn field_body_ut(&self, t_s: f64) -> Vector3<f64> {
        let k = self.motion.at(t_s);
        let earth_body = k.body_to_ned().inverse() * self.earth_ned_ut;
        let mut b = self.soft_iron * earth_body + self.hard_iron_ut;
        if let Some(m) = &self.cfg.platform.magnet {
            if t_s >= m.start_s && t_s < m.start_s + m.duration_s {
                b += Vector3::from(m.field_ut);
            }
        }
        b
    }

    /// The same field in the sensor's own frame, microtesla.
    pub fn field_sensor_ut(&self, t_s: f64) -> [f64; 3] {
        (self.mounting.matrix().transpose() * self.field_body_ut(t_s)).into()
    }

    /// Speed and course over ground at `t_s` (no current, no leeway).
    pub fn motion_at(&self, t_s: f64) -> MotionAid {
        let k = self.motion.at(t_s);
        MotionAid {
            sog_mps: k.speed_mps,
            cog_deg: Some(wrap360(k.heading_deg)),
        }
    }

    /// The true inclinometer axis angles (forward, side) at `t_s`, degrees,
    /// from the specific force the tilt sensor feels.
    pub fn true_axis_angles_deg(&self, t_s: f64) -> [f64; 2] {
        let f =
            self.motion
                .specific_force_body(t_s, &self.lever_m, self.cfg.errors.turn_acceleration);
        let (fwd, side) = inclinometer_angles(&f);
        [fwd.to_degrees(), side.to_degrees()]
    }

    /// Reads the tilt bridge at `t_s`. Readings must come in time order.
    pub fn tilt_at(&mut self, t_s: f64) -> SimTiltCounts {
        let motion = &self.motion;
        let lever = self.lever_m;
        let accel = self.cfg.errors.turn_acceleration;
        let lagged = self.tilt.advance(t_s, |t| {
            let (f, s) = inclinometer_angles(&motion.specific_force_body(t, &lever, accel));
            [f.to_degrees(), s.to_degrees()]
        });
        self.tilt
            .counts(self.tilt.indicated_deg(lagged), self.temperature_c(t_s))
    }

    /// Reads the simulated accelerometer at `t_s` (counts, in the sensor
    /// frame of the magnetometer's mounting: the IMU sits on the same board,
    /// as the core's `accel_mounting` assumes by default); `None` when the
    /// configuration has none.
    pub fn accel_at(&mut self, t_s: f64) -> Option<[f64; 3]> {
        let f =
            self.motion
                .specific_force_body(t_s, &self.lever_m, self.cfg.errors.turn_acceleration);
        let a = self.accel.as_ref()?;
        let f_sensor = self.mounting.matrix().transpose() * f;
        Some(a.read(&f_sensor, &mut self.rng_accel))
    }

    /// The true angular rate at `t_s` in the gyro's sensor frame (the
    /// magnetometer's mounting, as the core reads a gyro through
    /// `core.accel_mounting`), deg/s.
    pub fn true_rate_sensor_dps(&self, t_s: f64) -> [f64; 3] {
        let body = self.motion.at(t_s).body_rate_rps().map(f64::to_degrees);
        (self.mounting.matrix().transpose() * body).into()
    }

    /// Reads the simulated gyro at `t_s` (deg/s, sensor frame, through its
    /// error model); `None` when the configuration has none. Readings must
    /// come in time order (the bias wander advances).
    pub fn gyro_at(&mut self, t_s: f64) -> Option<[f64; 3]> {
        let truth = self.true_rate_sensor_dps(t_s);
        let g = self.gyro.as_mut()?;
        Some(g.read(truth, t_s, &mut self.rng_gyro))
    }

    /// The gyro's output rate, Hz; `None` without a gyro.
    pub fn gyro_rate_hz(&self) -> Option<f64> {
        self.cfg.gyro.as_ref().map(|g| g.rate_hz)
    }

    /// Reads the magnetometer at `t_s`: a full SET/RESET cycle when
    /// `refresh` is asked for, else one conversion in the persisting reset
    /// state.
    pub fn mag_at(&mut self, t_s: f64, refresh: bool) -> SimMag {
        let h_g = self.field_sensor_ut(t_s).map(|b| b / UT_PER_GAUSS);
        let dt_c = self.temperature_c(t_s) - self.cfg.temperature.reference_c;
        if refresh {
            self.bridge
                .pulse(StrapState::Set, &h_g, &mut self.rng_repeat);
            let set = self.bridge.read(&h_g, dt_c, &mut self.rng_noise);
            self.bridge
                .pulse(StrapState::Reset, &h_g, &mut self.rng_repeat);
            let reset = self.bridge.read(&h_g, dt_c, &mut self.rng_noise);
            SimMag::SetReset(SimMagCounts { set, reset })
        } else {
            let counts = self.bridge.read(&h_g, dt_c, &mut self.rng_noise);
            SimMag::Single {
                state: self.bridge.strap_state(),
                counts,
            }
        }
    }

    /// Tilt, magnetometer and truth at one instant (tilt read first).
    pub fn sample_at(&mut self, t_s: f64, refresh: bool) -> SimSample {
        let tilt = self.tilt_at(t_s);
        let mag = self.mag_at(t_s, refresh);
        SimSample {
            t_s,
            tilt,
            mag,
            truth: self.truth_at(t_s),
        }
    }
}

/// Due times `k / rate_hz` in `(after, upto]` are those with `k` in
/// `first..=last`; returns `(first, last)`, keeping at most `cap` of them.
fn due_range(next_k: Option<i64>, upto_s: f64, rate_hz: f64, cap: i64) -> (i64, i64) {
    // A tolerance for times built as start + k * dt in floating point.
    let last = ((upto_s + 1e-9) * rate_hz).floor() as i64;
    let first = next_k.unwrap_or(last).max(last - cap + 1);
    (first, last)
}

/// The simulator as a sensor source for the acquisition thread and for
/// offline runs: per cycle, the gyro (when configured), GPS (when enabled)
/// and tilt readings due since the last cycle, each at its own instant and
/// in time order (gyro, GPS, tilt at equal times, as the hardware path
/// orders its gyro before its tilt), then the truth and the magnetometer
/// sample at `now_s`.
#[derive(Debug, Clone)]
pub struct SimSource {
    sim: Simulator,
    next_tilt_k: Option<i64>,
    next_gps_k: Option<i64>,
    next_gyro_k: Option<i64>,
    last_now_s: Option<f64>,
    tilt_decoder: TiltDecoder,
    tilt_cal: InclinometerCal,
    tilt_out_of_range: u64,
}

/// The generic bridge line the simulated tilt bridge sends: `x,y,temp`.
pub fn sim_tilt_line_config() -> GenericLineConfig {
    GenericLineConfig {
        separator: ',',
        prefix: String::new(),
        x_field: 0,
        y_field: 1,
        temperature_field: Some(2),
        checksum: false,
    }
}

/// The counts-to-angle calibration matching the simulated tilt sensor's
/// nominal scale (its offset, gain and cross-axis errors stay uncorrected,
/// as on an installed sensor that was calibrated once).
pub fn sim_tilt_calibration(scale: &TiltScale, range_deg: f64) -> InclinometerCal {
    let axis = |i: usize| AxisCalibration {
        curve: Curve::Linear {
            zero_counts: scale.zero_counts[i],
            counts_per_deg: scale.counts_per_deg[i],
        },
        range_deg,
        cross_axis_beta0_deg: None,
    };
    InclinometerCal {
        x: axis(0),
        y: axis(1),
        map: AxisMap::default(),
    }
}

impl SimSource {
    pub fn new(sim: Simulator) -> Self {
        let tilt_cal = sim_tilt_calibration(&sim.tilt_scale(), 80.0);
        SimSource {
            sim,
            next_tilt_k: None,
            next_gps_k: None,
            next_gyro_k: None,
            last_now_s: None,
            tilt_decoder: TiltDecoder::new(Protocol::Generic(sim_tilt_line_config()), 256),
            tilt_cal,
            tilt_out_of_range: 0,
        }
    }

    pub fn simulator(&self) -> &Simulator {
        &self.sim
    }
}

impl SensorSource for SimSource {
    fn cycle(
        &mut self,
        now_s: f64,
        refresh_offset: bool,
    ) -> Result<Vec<(f64, SensorEvent)>, SourceError> {
        if !now_s.is_finite() {
            return Err(SourceError {
                device: "sim".into(),
                message: format!("cycle time {now_s} is not finite"),
            });
        }
        let cfg = self.sim.config();
        if cfg.panic_after_s.is_some_and(|p| now_s >= p) {
            // A deliberate fault (sim.panic_after_s): the daemon's
            // supervision is what is under test.
            panic!("sim.panic_after_s: injected fault at t = {now_s:.2} s");
        }
        if cfg.hang_after_s.is_some_and(|h| now_s >= h) {
            // A hung bus: the transfer never completes.
            loop {
                std::thread::sleep(std::time::Duration::from_secs(3600));
            }
        }
        let mut events = Vec::with_capacity(4);
        if let Some(rate) = self.sim.gyro_rate_hz() {
            // At most a second's worth after a late cycle, as the hardware
            // path bounds its pending gyro samples.
            let cap = (rate.ceil() as i64).max(1);
            let (first, last) = due_range(self.next_gyro_k, now_s, rate, cap);
            for k in first..=last {
                let t = k as f64 / rate;
                if let Some(g) = self.sim.gyro_at(t) {
                    events.push((t, SensorEvent::Gyro(g)));
                }
            }
            self.next_gyro_k = Some(last + 1);
        }
        let cfg = self.sim.config();
        if cfg.gps {
            let rate = cfg.gps_rate_hz;
            let (first, last) = due_range(self.next_gps_k, now_s, rate, 4);
            for k in first..=last {
                let t = k as f64 / rate;
                events.push((t, SensorEvent::Motion(self.sim.motion_at(t))));
            }
            self.next_gps_k = Some(last + 1);
        }
        let rate = cfg.tilt_rate_hz;
        let (first, last) = due_range(self.next_tilt_k, now_s, rate, 64);
        for k in first..=last {
            let t = k as f64 / rate;
            if let Some(f) = self.sim.accel_at(t) {
                events.push((t, SensorEvent::Tilt(crate::core::TiltSample::Accel(f))));
                continue;
            }
            // The bridge's serial line, decoded exactly as a hardware bridge's.
            let mut line = self.sim.tilt_at(t).bridge_line().into_bytes();
            line.extend_from_slice(b"\r\n");
            for reading in self.tilt_decoder.push(&line) {
                if let TiltReading::Counts(c) = reading {
                    match self.tilt_cal.angles(c.x_counts, c.y_counts) {
                        Ok(a) => events.push((t, SensorEvent::Tilt(a.into()))),
                        Err(_) => self.tilt_out_of_range += 1,
                    }
                }
            }
        }
        self.next_tilt_k = Some(last + 1);
        // Stable: gyro, then GPS, then tilt at equal times.
        events.sort_by(|a, b| a.0.total_cmp(&b.0));
        let lsb = self.sim.counts_to_volts();
        let mag = self.sim.mag_at(now_s, refresh_offset);
        events.push((now_s, SensorEvent::Truth(self.sim.truth_at(now_s))));
        events.push((now_s, SensorEvent::Mag(mag.to_sample(lsb))));
        self.last_now_s = Some(now_s);
        Ok(events)
    }

    fn period_s(&self) -> f64 {
        1.0 / self.sim.config().mag_rate_hz
    }

    fn devices(&self) -> Vec<DeviceStatus> {
        let cfg = self.sim.config();
        let ok = |role: &str, device: String| DeviceStatus {
            role: role.into(),
            device,
            state: "ok".into(),
            last_good_s: self.last_now_s,
            ..DeviceStatus::default()
        };
        let mut out = vec![
            ok(
                "magnetometer",
                format!(
                    "sim AMR bridge, {}-bit ADC +-{} V",
                    cfg.adc.bits, cfg.adc.range_v
                ),
            ),
            ok("strap", "sim set/reset strap".into()),
            ok(
                "tilt",
                format!(
                    "sim electrolytic tilt bridge, {} Hz, tau {} s",
                    cfg.tilt_rate_hz, cfg.tilt.time_constant_s
                ),
            ),
        ];
        let c = self.tilt_decoder.counters();
        if let Some(tilt) = out.get_mut(2) {
            tilt.errors =
                c.too_long + c.not_utf8 + c.garbage + c.bad_checksum + self.tilt_out_of_range;
            tilt.last_error = self.tilt_decoder.last_error().map(|e| e.to_string());
        }
        if let Some(g) = &cfg.gyro {
            out.push(ok("gyro", format!("sim MEMS gyro, {} Hz", g.rate_hz)));
        }
        if cfg.gps {
            out.push(ok("gps", format!("sim GPS, {} Hz", cfg.gps_rate_hz)));
        }
        out
    }
}

/// Earth's field for a simulator configuration, in NED microtesla: the
/// configured override, else the World Magnetic Model at the configured
/// place and date.
pub fn earth_field_ned_ut(cfg: &SimConfig) -> Result<[f64; 3], String> {
    if let Some(f) = cfg.field_ned_ut {
        return Ok(f);
    }
    let date = cfg.date().map_err(|e| format!("sim.date: {e}"))?;
    let g = crate::geomag::field_at(cfg.lat_deg, cfg.lon_deg, cfg.alt_km, date)
        .map_err(|e| format!("sim: {e}"))?;
    Ok([g.north_ut, g.east_ut, g.down_ut])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A steady 3 deg/s starboard turn on flat water for 60 s.
    fn turning(gyro: Option<GyroSensorConfig>, mounting: &str) -> SimConfig {
        SimConfig {
            mounting: Some(mounting.into()),
            seaway: SeawayConfig {
                roll_amplitude_deg: 0.0,
                pitch_amplitude_deg: 0.0,
                ..SeawayConfig::default()
            },
            scenario: vec![Leg::Turn {
                rate_dps: 3.0,
                duration_s: Some(60.0),
                angle_deg: None,
                speed_kn: None,
            }],
            gyro,
            ..SimConfig::default()
        }
    }

    fn noiseless() -> GyroSensorConfig {
        GyroSensorConfig {
            bias_dps: [0.0; 3],
            bias_instability_dps: 0.0,
            noise_dps_per_sqrt_hz: 0.0,
            scale_error: [0.0; 3],
            ..GyroSensorConfig::default()
        }
    }

    /// `cycles` source cycles at the magnetometer's 10 Hz from t = 0.
    fn events(cfg: &SimConfig, cycles: usize) -> Vec<Vec<(f64, SensorEvent)>> {
        let mut src = SimSource::new(Simulator::new(cfg, accuracy::DEFAULT_FIELD_NED_UT).unwrap());
        (0..cycles)
            .map(|k| src.cycle(k as f64 * 0.1, k % 10 == 0).unwrap())
            .collect()
    }

    fn gyro_of(e: &SensorEvent) -> Option<[f64; 3]> {
        match e {
            SensorEvent::Gyro(g) => Some(*g),
            _ => None,
        }
    }

    #[test]
    fn a_noiseless_gyro_reads_the_turn_rate_in_the_sensor_frame() {
        for (mounting, want) in [
            ("x-forward,z-down", [0.0, 0.0, 3.0]),
            // Z up: the starboard turn is negative about the sensor's z.
            ("x-forward,z-up", [0.0, 0.0, -3.0]),
            // X to starboard, Z down: the sensor's y is aft.
            ("x-right,z-down", [0.0, 0.0, 3.0]),
        ] {
            let cfg = turning(Some(noiseless()), mounting);
            let mut n = 0;
            for cycle in events(&cfg, 300) {
                for g in cycle.iter().filter_map(|(_, e)| gyro_of(e)) {
                    n += 1;
                    for a in 0..3 {
                        assert!((g[a] - want[a]).abs() < 1e-12, "{mounting}: {g:?}");
                    }
                }
            }
            assert!(n > 2900, "{n}");
        }
        // Through the error model: scale and bias on the sensor axis.
        let cfg = turning(
            Some(GyroSensorConfig {
                bias_instability_dps: 0.0,
                noise_dps_per_sqrt_hz: 0.0,
                ..GyroSensorConfig::default()
            }),
            "x-forward,z-down",
        );
        let mut sim = Simulator::new(&cfg, accuracy::DEFAULT_FIELD_NED_UT).unwrap();
        let g = sim.gyro_at(10.0).unwrap();
        let want = [0.2, -0.15, 3.0 * 1.005 + 0.1];
        assert!(
            g.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12),
            "{g:?}"
        );
        // No gyro configured, none read.
        let mut none =
            Simulator::new(&turning(None, "x-forward,z-down"), [20.0, 0.0, 45.0]).unwrap();
        assert_eq!(none.gyro_at(1.0), None);
    }

    #[test]
    fn the_gyro_runs_at_its_own_rate_oldest_first_before_tilt_and_mag() {
        for rate_hz in [100.0, 37.0, 10.0, 2.5] {
            let cfg = turning(
                Some(GyroSensorConfig {
                    rate_hz,
                    ..GyroSensorConfig::default()
                }),
                "x-forward,z-down",
            );
            // 0 .. 20 s: the first cycle reads the sample at 0, each later
            // one those in (previous cycle, this cycle].
            let cycles = events(&cfg, 201);
            let times: Vec<f64> = cycles[1..]
                .iter()
                .flatten()
                .filter(|(_, e)| gyro_of(e).is_some())
                .map(|(t, _)| *t)
                .collect();
            assert_eq!(times.len(), (rate_hz * 20.0) as usize, "{rate_hz} Hz");
            for (k, t) in times.iter().enumerate() {
                assert!(
                    (t - (k + 1) as f64 / rate_hz).abs() < 1e-12,
                    "{rate_hz}: {t}"
                );
            }
            for (k, cycle) in cycles.iter().enumerate().skip(1) {
                let now = k as f64 * 0.1;
                let n = cycle.len();
                assert!(matches!(cycle[n - 1], (t, SensorEvent::Mag(_)) if t == now));
                for w in cycle.windows(2) {
                    assert!(w[0].0 <= w[1].0, "{rate_hz} Hz at {now}");
                    // At one instant the gyro comes first.
                    if w[0].0 == w[1].0 {
                        assert!(gyro_of(&w[1].1).is_none() || gyro_of(&w[0].1).is_some());
                    }
                }
                for (t, e) in cycle {
                    if gyro_of(e).is_some() {
                        assert!(*t > now - 0.1 + 1e-9 && *t <= now + 1e-9, "{t} at {now}");
                    }
                }
            }
        }
    }

    #[test]
    fn same_seed_same_gyro_and_the_gyro_leaves_the_other_draws_alone() {
        let with = SimConfig {
            gyro: Some(GyroSensorConfig::default()),
            ..SimConfig::default()
        };
        let a = events(&with, 300);
        assert_eq!(a, events(&with, 300));
        let other_seed = events(
            &SimConfig {
                seed: 2,
                ..with.clone()
            },
            300,
        );
        let gyros = |c: &[Vec<(f64, SensorEvent)>]| -> Vec<[f64; 3]> {
            c.iter().flatten().filter_map(|(_, e)| gyro_of(e)).collect()
        };
        assert_eq!(gyros(&a).len(), 2991);
        assert_ne!(gyros(&a), gyros(&other_seed));
        // Without the gyro every other event is the same, draw for draw.
        let without = events(&SimConfig::default(), 300);
        let rest: Vec<Vec<(f64, SensorEvent)>> = a
            .iter()
            .map(|c| {
                c.iter()
                    .filter(|(_, e)| gyro_of(e).is_none())
                    .cloned()
                    .collect()
            })
            .collect();
        assert_eq!(rest, without);
        // Nor does switching the gyro's errors off.
        let ideal_gyro = SimConfig {
            errors: SimErrors {
                gyro_bias: false,
                gyro_noise: false,
                gyro_scale: false,
                ..SimErrors::default()
            },
            ..with
        };
        let b = events(&ideal_gyro, 300);
        for (x, y) in b.iter().zip(&without) {
            let x: Vec<_> = x
                .iter()
                .filter(|(_, e)| gyro_of(e).is_none())
                .cloned()
                .collect();
            assert_eq!(&x, y);
        }
    }

    #[test]
    fn the_gyro_is_a_device_of_the_source() {
        let cfg = SimConfig {
            gyro: Some(GyroSensorConfig::default()),
            ..SimConfig::default()
        };
        let src = SimSource::new(Simulator::new(&cfg, [20.0, 0.0, 45.0]).unwrap());
        let d = src.devices();
        assert!(d
            .iter()
            .any(|d| d.role == "gyro" && d.device == "sim MEMS gyro, 100 Hz"));
        let src = SimSource::new(Simulator::new(&SimConfig::default(), [20.0, 0.0, 45.0]).unwrap());
        assert!(src.devices().iter().all(|d| d.role != "gyro"));
    }
}
