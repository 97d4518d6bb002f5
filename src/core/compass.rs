//! The compass core as a sans-IO state machine: raw samples and a time
//! stamp go in through `handle_*`, attitude reports and strap requests come
//! out through `poll_*`. It owns every number between the sensors and the
//! publishers, and never does I/O or reads a clock.
//!
//! Per magnetometer sample: set/reset offset removal -> mounting -> hard and
//! soft iron -> tilt (with turn compensation) -> tilt compensation and
//! heading -> deviation -> declination -> damping and rate of turn ->
//! quality (disturbance, dynamics, 1-sigma uncertainty).
//!
//! With a gyro (`handle_gyro`), the core also keeps an [`AttitudeFilter`]:
//! gyro, accelerometer or tilt sensor, and the calibrated body-frame field
//! feed it, and the report's compass heading, pitch, roll and
//! `heading_sigma` come from its estimate (at any attitude, Euler Z-Y-X);
//! deviation, declination and damping follow as without. Without a gyro
//! sample nothing changes.

use std::collections::VecDeque;

use nalgebra::Vector3;

use super::attitude::{AttitudeEstimate, AttitudeFilter, AttitudeParams};
use super::calibration::{DeviationCurve, IronCorrection};
use super::error_model::{heading_sigma_deg, SigmaInputs};
use super::filter::{alpha, HeadingDamper, LowPass, RateOfTurn};
use super::frame::Mounting;
use super::heading::{heading_deg, levelled_down, tilt_compensate, wrap180, wrap360};
use super::report::{Attitude, DeclinationSource, Flags, StatusLetter, TiltInput};
use super::sample::{Action, MagSample, MotionAid, StrapState, TiltSample};
use super::setreset::{field_and_offset, field_from_single, OffsetTracker};
use super::tilt::{accel_at_rest, from_accel, Tilt};
use super::tilt_correction::TiltCorrection;

pub use super::tilt::STANDARD_GRAVITY;

/// When the set/reset offset is refreshed with a full SET/RESET cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OffsetSchedule {
    /// Every sample is a full cycle.
    EverySample,
    /// A full cycle every N samples; the others read the persisting reset state.
    EveryNSamples(u32),
    /// A full cycle every T seconds.
    EverySeconds(f64),
}

/// The field the compass expects where it is (model or calibration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpectedField {
    pub total_ut: f64,
    pub dip_deg: f64,
}

/// Thresholds of the magnetic disturbance detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceThresholds {
    /// Field strength off the expected one, percent: warning and alarm.
    pub field_warn_pct: f64,
    pub field_alarm_pct: f64,
    /// Dip off the expected one, degrees: warning and alarm.
    pub dip_warn_deg: f64,
    pub dip_alarm_deg: f64,
    /// Averaging time of the measured field and dip before comparison, s.
    pub tau_s: f64,
}

impl Default for DisturbanceThresholds {
    fn default() -> Self {
        DisturbanceThresholds {
            field_warn_pct: 8.0,
            field_alarm_pct: 25.0,
            dip_warn_deg: 4.0,
            dip_alarm_deg: 12.0,
            tau_s: 1.0,
        }
    }
}

/// Motion handling: turn compensation and the dynamics detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionConfig {
    /// Correct apparent tilt for centripetal and longitudinal acceleration
    /// when speed over ground is known.
    pub turn_compensation: bool,
    /// Time constant of the tilt sensor's own first-order lag, s. With
    /// `tilt_lag_compensation` the core inverts the lag (`y + tau dy/dt`);
    /// without it, the kinematic correction is lagged alike so both line up.
    pub tilt_sensor_tau_s: f64,
    /// Undo the tilt sensor's lag with a lead term. In a seaway the lag is
    /// the largest error of an electrolytic sensor (a 0.3 s lag on a 3 degree,
    /// 8 s roll is a 0.7 degree roll error, about 1.5 degrees of heading at
    /// dip 65).
    pub tilt_lag_compensation: bool,
    /// Relative 1-sigma uncertainty of `tilt_sensor_tau_s` (0.1: 10 %). The
    /// lead term leaves this fraction of the lag error, `tau` times the tilt
    /// rate, in the tilt; `heading_sigma` carries it. An electrolytic
    /// sensor's fluid thickens in the cold, so one configured tau is rarely
    /// better than 10 %.
    pub tilt_sensor_tau_uncertainty: f64,
    /// A speed older than this is not used, s.
    pub speed_max_age_s: f64,
    /// Rate of turn above which the vehicle is `dynamic`, degrees per second.
    pub dynamic_rot_dps: f64,
    /// Tilt rate above which the vehicle is `dynamic`, degrees per second.
    pub dynamic_tilt_rate_dps: f64,
    /// Speed assumed for the uncertainty when none is known, m/s.
    pub assumed_speed_mps: f64,
    /// Response time of the rate of turn used for the correction to a
    /// gradual change of rate, s (a sudden one, a turn starting or ending,
    /// shows as a jump of the uncorrected heading and is taken at once).
    pub rate_tau_s: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            turn_compensation: true,
            tilt_sensor_tau_s: 0.0,
            tilt_lag_compensation: true,
            tilt_sensor_tau_uncertainty: 0.1,
            speed_max_age_s: 5.0,
            dynamic_rot_dps: 1.0,
            dynamic_tilt_rate_dps: 15.0,
            assumed_speed_mps: 3.0,
            rate_tau_s: 1.0,
        }
    }
}

/// Everything the core needs to turn raw samples into attitude.
#[derive(Debug, Clone, PartialEq)]
pub struct CompassConfig {
    pub mag_mounting: Mounting,
    /// Mounting of an accelerometer tilt source (inclinometer and Euler
    /// samples are already body-aligned).
    pub accel_mounting: Mounting,
    /// Bridge sensitivity per sensor axis, device units per microtesla.
    pub sensitivity_per_ut: [f64; 3],
    pub iron: Option<IronCorrection>,
    pub deviation: DeviationCurve,
    /// Declination in degrees east positive, and its source.
    pub declination: Option<(f64, DeclinationSource)>,
    pub offset_schedule: OffsetSchedule,
    /// Averaging time of the offset tracker, s.
    pub offset_tau_s: f64,
    /// A change of offset larger than this, in microtesla, is a jump.
    pub offset_jump_ut: f64,
    /// Heading damping time constant, s (0: none).
    pub damping_tau_s: f64,
    /// Rate-of-turn smoothing time constant, s.
    pub rot_tau_s: f64,
    /// Tilt low-pass time constant, s (0: none).
    pub tilt_tau_s: f64,
    /// A tilt sample older than this is stale, s.
    pub tilt_stale_s: f64,
    /// Beyond this pitch or roll, degrees, the heading is invalid.
    pub max_tilt_deg: f64,
    pub expected_field: Option<ExpectedField>,
    pub disturbance: DisturbanceThresholds,
    pub motion: MotionConfig,
    /// 1-sigma field error per axis (noise, linearity, hysteresis,
    /// repeatability, quantization), microtesla.
    pub field_sigma_ut: f64,
    /// 1-sigma tilt error per axis when static, degrees.
    pub tilt_sigma_deg: f64,
    /// Tuning of the gyro-aided attitude filter, used once gyro samples
    /// arrive. Its `tilt_sensor_tau_s` is replaced by
    /// `motion.tilt_sensor_tau_s` (one lag per tilt sensor).
    pub attitude: AttitudeParams,
    /// The tilt sensor's calibration, applied to every tilt sample.
    pub tilt: TiltCorrection,
}

impl Default for CompassConfig {
    fn default() -> Self {
        CompassConfig {
            mag_mounting: Mounting::identity(),
            accel_mounting: Mounting::identity(),
            sensitivity_per_ut: [1.0; 3],
            iron: None,
            deviation: DeviationCurve::default(),
            declination: None,
            offset_schedule: OffsetSchedule::EverySample,
            offset_tau_s: 10.0,
            offset_jump_ut: 5.0,
            damping_tau_s: 0.0,
            rot_tau_s: 1.0,
            tilt_tau_s: 0.0,
            tilt_stale_s: 1.0,
            max_tilt_deg: 60.0,
            expected_field: None,
            disturbance: DisturbanceThresholds::default(),
            motion: MotionConfig::default(),
            // The seed's sensor table: 0.49 mG RSS = 0.049 uT.
            field_sigma_ut: 0.049,
            tilt_sigma_deg: 0.1,
            attitude: AttitudeParams::default(),
            tilt: TiltCorrection::default(),
        }
    }
}

/// Counters for `STATUS`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CoreStats {
    pub mag_samples: u64,
    pub tilt_samples: u64,
    pub tilt_rejected: u64,
    pub mag_rejected: u64,
    pub offset_refreshes: u64,
    pub offset_jumps: u64,
    pub reports: u64,
}

#[derive(Debug, Clone, Copy)]
struct TiltState {
    tilt: Tilt,
    t_s: f64,
    rate_dps: f64,
}

/// Fastest speed over ground the core believes, m/s (the GPS gate's
/// default).
const MAX_MOTION_SPEED_MPS: f64 = 100.0;
/// Largest speed step the core believes, m/s per second (1.5 g).
const MAX_MOTION_STEP_MPS2: f64 = 15.0;

/// The tilt a report uses (stage 3).
#[derive(Debug, Clone, Copy)]
struct TiltNow {
    tilt: Tilt,
    rate_dps: f64,
    pitch_deg: f64,
    roll_deg: f64,
    pitch_st: StatusLetter,
    roll_st: StatusLetter,
}

/// Stage 4, tilt compensation (seed equations 2 and 3): the horizontal
/// field and the heading it gives, with the field's strength and dip.
#[derive(Debug, Clone, Copy)]
struct Levelled {
    horizontal_ut: f64,
    field_ut: f64,
    dip_deg: f64,
    /// The compass heading, 0 (and `heading_invalid`) when the horizontal
    /// field vanishes.
    compass_deg: f64,
}

impl Levelled {
    fn of(m: &Vector3<f64>, tilt: &Tilt, flags: &mut Flags) -> Levelled {
        let (xh, yh) = tilt_compensate(m, tilt.pitch_rad, tilt.roll_rad);
        let down = levelled_down(m, tilt.pitch_rad, tilt.roll_rad);
        let horizontal_ut = xh.hypot(yh);
        let compass = heading_deg(xh, yh);
        if compass.is_none() {
            flags.heading_invalid = true;
        }
        Levelled {
            horizontal_ut,
            field_ut: m.norm(),
            dip_deg: down.atan2(horizontal_ut).to_degrees(),
            compass_deg: compass.unwrap_or(0.0),
        }
    }
}

/// What the disturbance check found (stage 6).
#[derive(Debug, Clone, Copy)]
struct Disturbance {
    mag_st: StatusLetter,
    /// The heading error a disturbance of the size seen may cause, degrees.
    extra_deg: f64,
    /// The averaged field strength, microtesla.
    field_avg_ut: f64,
}

#[derive(Debug, Clone, Copy)]
struct SpeedState {
    sog_mps: f64,
    t_s: f64,
    accel_mps2: f64,
    /// Course over ground and its smoothed rate, degrees and degrees per second.
    cog_deg: Option<f64>,
    cog_rate_dps: Option<f64>,
}

/// Heading and rate of turn tracked together for the turn correction (a
/// two-state Kalman filter, constant rate between samples).
///
/// Why not the rate of the corrected heading: the correction tips the tilt,
/// the tilt moves the heading, and the heading's rate sets the correction.
/// That loop has a gain of `tan(dip) v / g` seconds over the smoothing time
/// (0.7 s at dip 66 and 6 knots), positive on northerly headings: a 1 s
/// smoothing amplifies heading noise threefold there, and at dip 80 or
/// twice the speed the loop diverges. Here the measurement is the heading
/// with the correction taken back out, modelled as `h - J w` with `J` the
/// heading change per unit of assumed rate: the correction no longer feeds
/// the rate, and the jump a sudden turn makes in the uncorrected heading
/// (`J` times the new rate) is itself evidence of the rate.
#[derive(Debug, Clone, Copy)]
struct TurnTracker {
    heading_deg: f64,
    rate_dps: f64,
    /// Covariance of (heading deg, rate deg/s).
    p: [[f64; 2]; 2],
    t_s: f64,
    /// When an innovation was last taken for a change of rate.
    jump_t_s: f64,
    /// Mean square of the other innovations, deg^2.
    innov_ms: f64,
}

impl TurnTracker {
    /// Innovations beyond this many standard deviations are taken as the
    /// start or end of a turn.
    const GATE_SIGMAS: f64 = 3.0;
    /// The largest change of rate a single jump may be taken for, deg/s.
    const MAX_RATE_STEP_DPS: f64 = 10.0;
    /// Gradual change of rate per response time (1-sigma), deg/s.
    const DRIFT_DPS: f64 = 0.25;
    /// Averaging time of the innovations' mean square, s.
    const NOISE_TAU_S: f64 = 10.0;
    /// A rate beyond this is an estimate gone wrong, deg/s.
    const MAX_RATE_DPS: f64 = 60.0;

    /// One step at `now_s`: `heading_for(w)` is the heading the sample
    /// gives when the correction for rate `w` is applied (the same for any
    /// `w` when nothing is corrected); `sigma_deg` is the heading's 1-sigma
    /// noise; `tau_s` the response time to a gradual change of rate.
    fn update(
        state: Option<Self>,
        now_s: f64,
        tau_s: f64,
        sigma_deg: f64,
        heading_for: impl Fn(f64) -> Option<f64>,
    ) -> Option<Self> {
        let r_model = sigma_deg.max(0.01).powi(2);
        // White rate acceleration: the rate may wander by DRIFT_DPS in
        // `tau_s` without a jump. Fixed, not scaled with the noise, so that a
        // noisier heading makes a slower rate, not a noisier correction.
        let q = Self::DRIFT_DPS.powi(2) / tau_s.max(0.05);
        let mut s = match state {
            Some(s) if now_s > s.t_s && now_s - s.t_s < 2.0 => s,
            Some(s) if now_s <= s.t_s => return Some(s),
            _ => {
                let h = heading_for(0.0)?;
                return Some(TurnTracker {
                    heading_deg: h,
                    rate_dps: 0.0,
                    p: [[r_model, 0.0], [0.0, 9.0]],
                    t_s: now_s,
                    jump_t_s: f64::NEG_INFINITY,
                    innov_ms: r_model,
                });
            }
        };
        let dt = now_s - s.t_s;
        // The heading noise is what the error model says or what the
        // innovations show, whichever is larger: a heading far noisier than
        // modelled (a tilt sensor's lag left in, a magnet's field leaking
        // through the roll) must slow the rate down, not shake it.
        let r = r_model.max(s.innov_ms);
        // Predict: constant rate.
        s.heading_deg = wrap360(s.heading_deg + s.rate_dps * dt);
        let p = s.p;
        let p00 = p[0][0] + 2.0 * dt * p[0][1] + dt * dt * p[1][1] + q * dt.powi(3) / 3.0;
        let p01 = p[0][1] + dt * p[1][1] + q * dt * dt / 2.0;
        let mut p11 = p[1][1] + q * dt;
        s.t_s = now_s;
        let (Some(hw), Some(hw1)) = (heading_for(s.rate_dps), heading_for(s.rate_dps + 1.0)) else {
            s.p = [[p00, p01], [p01, p11]];
            return Some(s);
        };
        // Measurement: the sample's heading with the correction for the
        // predicted rate, h + J (w_pred - w); H = [1, -J].
        let j = wrap180(hw1 - hw);
        let innov = wrap180(hw - s.heading_deg);
        let gains = |p11: f64| {
            let ph0 = p00 - j * p01;
            let ph1 = p01 - j * p11;
            let sv = ph0 - j * ph1 + r;
            (ph0, ph1, sv)
        };
        let (mut ph0, mut ph1, mut sv) = gains(p11);
        let jump = innov * innov > Self::GATE_SIGMAS.powi(2) * sv;
        if !jump {
            s.innov_ms += alpha(dt, Self::NOISE_TAU_S) * (innov * innov - s.innov_ms);
        }
        if jump && now_s - s.jump_t_s >= tau_s {
            // The heading cannot jump, the rate can: a jump this large is a
            // change of rate of up to innov / J (a turn starting or ending).
            // Not again within the response time: jumps in a row are noise
            // the measurement model does not know (a magnet's field leaking
            // through the roll), and taking each for a new rate would run
            // the rate away.
            s.jump_t_s = now_s;
            let step = (innov.abs() / j.abs().max(1e-9)).min(Self::MAX_RATE_STEP_DPS);
            p11 += step * step;
            (ph0, ph1, sv) = gains(p11);
        }
        let (k0, k1) = (ph0 / sv, ph1 / sv);
        s.heading_deg = wrap360(s.heading_deg + k0 * innov);
        s.rate_dps += k1 * innov;
        if !s.rate_dps.is_finite() || s.rate_dps.abs() > Self::MAX_RATE_DPS {
            // No vehicle this compass serves turns like that: start again.
            return None;
        }
        s.p = [
            [p00 - k0 * ph0, p01 - k0 * ph1],
            [p01 - k1 * ph0, p11 - k1 * ph1],
        ];
        Some(s)
    }
}

/// The gyro-aided attitude, kept once a gyro sample arrived.
#[derive(Debug, Clone)]
struct GyroAid {
    filter: AttitudeFilter,
    /// Time of the last accepted gyro sample, s.
    last_t_s: f64,
    /// Metres per second squared per accelerometer unit, fixed by the first
    /// usable accelerometer sample ([`accel_unit_scale`]).
    accel_scale: Option<f64>,
    /// The kinematic part of the specific force (forward, right), in g,
    /// lagged like the electrolytic tilt sensor, and when it was advanced.
    kin_lagged: (f64, f64),
    kin_t_s: Option<f64>,
}

/// Metres per second squared per unit of an accelerometer whose sample
/// reads `norm` (`TiltSample::Accel` is in any unit): under 3 it is in g, up
/// to 60 in m/s^2, beyond that in counts scaled to 1 g by this sample.
/// `None` for a sample that cannot tell (zero or not finite).
fn accel_unit_scale(norm: f64) -> Option<f64> {
    if !(norm.is_finite() && norm > 0.0) {
        None
    } else if norm < 3.0 {
        Some(STANDARD_GRAVITY)
    } else if norm <= 60.0 {
        Some(1.0)
    } else {
        Some(STANDARD_GRAVITY / norm)
    }
}

/// The fit residual of a calibration, uT, for the gyro-aided uncertainty:
/// 0 without one or when it is not a finite, non-negative figure.
fn calibration_residual(iron: Option<&IronCorrection>) -> f64 {
    iron.map(|c| c.residual_ut)
        .filter(|r| r.is_finite() && *r >= 0.0)
        .unwrap_or(0.0)
}

/// A tilt reading less the kinematic part of the specific force (forward,
/// right, in g): the tilt of the apparent specific force with it removed.
/// Used by both tilt paths, the tilt-only one and the gyro-aided one.
fn without_kinematics(raw: Tilt, kin: (f64, f64)) -> Tilt {
    if kin == (0.0, 0.0) {
        return raw;
    }
    let f = accel_at_rest(raw) - Vector3::new(kin.0, kin.1, 0.0);
    from_accel(&f).unwrap_or(raw)
}

/// The compass state machine.
#[derive(Debug, Clone)]
pub struct Compass {
    cfg: CompassConfig,
    tracker: OffsetTracker,
    last_offset: Option<[f64; 3]>,
    last_refresh_t: Option<f64>,
    samples_since_refresh: u32,
    refresh_requested: bool,
    tilt: Option<TiltState>,
    pitch_lp: LowPass,
    roll_lp: LowPass,
    speed: Option<SpeedState>,
    // Kinematic correction (lagged like the sensor), in g: (forward, right).
    kin_corr: (f64, f64),
    kin_t: Option<f64>,
    // Previous raw tilt (pitch, roll, t) for the lag-inverting lead term.
    lead_prev: Option<(f64, f64, f64)>,
    damper: HeadingDamper,
    rot: RateOfTurn,
    turn_rate: Option<TurnTracker>,
    field_avg: LowPass,
    dip_avg: LowPass,
    seq: u64,
    reports: VecDeque<Attitude>,
    actions: VecDeque<Action>,
    stats: CoreStats,
    gyro: Option<GyroAid>,
    /// The latest tilt sample and gyro rate as delivered, for the report.
    tilt_input: TiltInput,
}

impl Compass {
    pub fn new(cfg: CompassConfig) -> Self {
        let jump_units = cfg.offset_jump_ut
            * cfg
                .sensitivity_per_ut
                .iter()
                .fold(0.0f64, |a, b| a.max(b.abs()));
        let mut c = Compass {
            tracker: OffsetTracker::new(cfg.offset_tau_s, jump_units),
            last_offset: None,
            last_refresh_t: None,
            samples_since_refresh: 0,
            refresh_requested: false,
            tilt: None,
            pitch_lp: LowPass::new(cfg.tilt_tau_s),
            roll_lp: LowPass::new(cfg.tilt_tau_s),
            speed: None,
            kin_corr: (0.0, 0.0),
            kin_t: None,
            lead_prev: None,
            damper: HeadingDamper::new(cfg.damping_tau_s),
            rot: RateOfTurn::new(cfg.rot_tau_s),
            turn_rate: None,
            field_avg: LowPass::new(cfg.disturbance.tau_s),
            dip_avg: LowPass::new(cfg.disturbance.tau_s),
            seq: 0,
            reports: VecDeque::new(),
            actions: VecDeque::new(),
            stats: CoreStats::default(),
            gyro: None,
            tilt_input: TiltInput::default(),
            cfg,
        };
        c.request_refresh_if_due(0.0);
        c
    }

    pub fn config(&self) -> &CompassConfig {
        &self.cfg
    }
    pub fn stats(&self) -> CoreStats {
        self.stats
    }
    pub fn offset_tracker(&self) -> &OffsetTracker {
        &self.tracker
    }

    /// Replaces the hard/soft-iron correction (a committed calibration).
    pub fn set_iron(&mut self, iron: Option<IronCorrection>) {
        self.cfg.iron = iron;
        if let Some(aid) = self.gyro.as_mut() {
            aid.filter
                .set_calibration_residual_ut(calibration_residual(iron.as_ref()));
        }
    }
    pub fn set_deviation(&mut self, d: DeviationCurve) {
        self.cfg.deviation = d;
    }
    pub fn set_declination(&mut self, d: Option<(f64, DeclinationSource)>) {
        self.cfg.declination = d;
    }
    pub fn set_expected_field(&mut self, e: Option<ExpectedField>) {
        self.cfg.expected_field = e;
    }
    /// Replaces the tilt sensor's calibration (a committed tilt
    /// calibration); the gyro-aided filter takes the unit of the corrected
    /// accelerometer afresh.
    pub fn set_tilt_correction(&mut self, tilt: TiltCorrection) {
        self.cfg.tilt = tilt;
        if let Some(g) = self.gyro.as_mut() {
            g.accel_scale = None;
        }
    }
    pub fn set_damping(&mut self, tau_s: f64) {
        self.cfg.damping_tau_s = tau_s;
        self.damper.set_tau(tau_s);
    }

    /// The next thing acquisition should do, if any.
    pub fn poll_action(&mut self) -> Option<Action> {
        self.actions.pop_front()
    }

    /// The next attitude report, if any.
    pub fn poll_report(&mut self) -> Option<Attitude> {
        self.reports.pop_front()
    }

    fn request_refresh_if_due(&mut self, now_s: f64) {
        let due = match self.cfg.offset_schedule {
            OffsetSchedule::EverySample => true,
            OffsetSchedule::EveryNSamples(n) => {
                self.last_offset.is_none() || self.samples_since_refresh >= n.max(1)
            }
            OffsetSchedule::EverySeconds(s) => match self.last_refresh_t {
                None => true,
                Some(t) => now_s - t >= s,
            },
        };
        if due && !self.refresh_requested {
            self.refresh_requested = true;
            self.actions.push_back(Action::RefreshOffset);
        }
    }

    /// Speed over ground from GPS or a log.
    ///
    /// A speed no boat or vehicle reaches, or a step of speed no vehicle
    /// makes, is ignored: the caller gates its input (see
    /// [`crate::gps::Plausibility`]), and this gate keeps one bad value from
    /// reaching the turn correction's smoothed acceleration, whose memory
    /// would carry it for minutes.
    pub fn handle_motion(&mut self, aid: MotionAid, now_s: f64) {
        if !(aid.sog_mps.is_finite() && (0.0..=MAX_MOTION_SPEED_MPS).contains(&aid.sog_mps)) {
            return;
        }
        if let Some(s) = self.speed {
            let dt = now_s - s.t_s;
            if dt > 0.0
                && dt < 5.0
                && (aid.sog_mps - s.sog_mps).abs() > MAX_MOTION_STEP_MPS2 * dt + 2.0
            {
                return;
            }
        }
        let accel = match self.speed {
            Some(s) if now_s > s.t_s && now_s - s.t_s < 5.0 => {
                let a = (aid.sog_mps - s.sog_mps) / (now_s - s.t_s);
                s.accel_mps2 + alpha(now_s - s.t_s, 2.0) * (a - s.accel_mps2)
            }
            _ => 0.0,
        };
        // Course rate: independent of the magnetometer, so it can drive the
        // turn compensation before the compass is calibrated. Course is
        // meaningless when nearly stopped.
        let cog_rate_dps = match (self.speed, aid.cog_deg) {
            (Some(s), Some(c)) if aid.sog_mps > 0.5 && now_s > s.t_s && now_s - s.t_s < 5.0 => {
                s.cog_deg.map(|c0| {
                    let inst = wrap180(c - c0) / (now_s - s.t_s);
                    match s.cog_rate_dps {
                        Some(r) => r + alpha(now_s - s.t_s, 1.0) * (inst - r),
                        None => inst,
                    }
                })
            }
            _ => None,
        };
        self.speed = Some(SpeedState {
            sog_mps: aid.sog_mps,
            t_s: now_s,
            accel_mps2: accel,
            cog_deg: aid.cog_deg.filter(|c| c.is_finite()),
            cog_rate_dps,
        });
    }

    /// A gyro sample at `now_s`: angular rate in degrees per second, in the
    /// sensor frame under the accelerometer's mounting. The first one starts
    /// the gyro-aided attitude; samples that are not finite are skipped (the
    /// filter counts them).
    pub fn handle_gyro(&mut self, rate_dps_sensor_frame: [f64; 3], now_s: f64) {
        let body = self
            .cfg
            .accel_mounting
            .to_body(&Vector3::from(rate_dps_sensor_frame));
        if !(now_s.is_finite() && body.iter().all(|v| v.is_finite())) {
            return;
        }
        let cfg = &self.cfg;
        let aid = self.gyro.get_or_insert_with(|| {
            let mut p = cfg.attitude;
            p.tilt_sensor_tau_s = cfg.motion.tilt_sensor_tau_s.max(0.0);
            p.calibration_residual_ut = calibration_residual(cfg.iron.as_ref());
            GyroAid {
                filter: AttitudeFilter::new(p),
                last_t_s: now_s,
                accel_scale: None,
                kin_lagged: (0.0, 0.0),
                kin_t_s: None,
            }
        });
        aid.filter.handle_gyro(body, now_s);
        aid.last_t_s = now_s;
        self.tilt_input.gyro_dps = Some(body.into());
    }

    /// The gyro-aided estimate as it stands; `None` without a gyro.
    pub fn attitude_estimate(&self) -> Option<AttitudeEstimate> {
        self.gyro.as_ref().map(|g| g.filter.estimate())
    }

    /// The kinematic acceleration of the vehicle's own motion, in g
    /// (forward, right): the speed change and the centripetal `v * w` of a
    /// turn, with the turn rate from the gyro (about the body's down axis,
    /// less the filter's bias) and the speed from GPS. Zero without a fresh
    /// speed or with `turn_compensation` off.
    fn gyro_kinematics(&self, now_s: f64) -> (f64, f64) {
        let (Some(aid), Some(speed)) = (self.gyro.as_ref(), self.speed_now(now_s)) else {
            return (0.0, 0.0);
        };
        let Some(rate_dps) = self.tilt_input.gyro_dps else {
            return (0.0, 0.0);
        };
        if !self.cfg.motion.turn_compensation {
            return (0.0, 0.0);
        }
        let w_dps = rate_dps[2] - aid.filter.gyro_bias_dps().z;
        let k = (
            speed.accel_mps2 / STANDARD_GRAVITY,
            speed.sog_mps * w_dps.to_radians() / STANDARD_GRAVITY,
        );
        if k.0.is_finite() && k.1.is_finite() {
            k
        } else {
            (0.0, 0.0)
        }
    }

    /// Feeds a tilt sample to the gyro-aided filter, when there is one, less
    /// the apparent gravity of turns and speed changes
    /// ([`Compass::gyro_kinematics`]): removed as it is from an
    /// accelerometer, and lagged like the sensor from an electrolytic tilt
    /// sensor, whose lag the filter models.
    fn gyro_tilt(&mut self, sample: TiltSample, now_s: f64) {
        let kin = self.gyro_kinematics(now_s);
        let tau = self.cfg.motion.tilt_sensor_tau_s.max(0.0);
        let Some(aid) = self.gyro.as_mut() else {
            return;
        };
        let corr = &self.cfg.tilt;
        let mounting = &self.cfg.accel_mounting;
        match sample {
            TiltSample::Accel(_) => {
                let Ok(body) = corr.corrected_force(sample, mounting) else {
                    return;
                };
                if aid.accel_scale.is_none() {
                    aid.accel_scale = accel_unit_scale(body.norm());
                }
                if let Some(k) = aid.accel_scale {
                    let kinematic = Vector3::new(kin.0, kin.1, 0.0) * STANDARD_GRAVITY;
                    aid.filter.handle_accel(body * k - kinematic, now_s);
                }
            }
            other => {
                let Ok(t) = corr.tilt(other, mounting) else {
                    return;
                };
                let a = match aid.kin_t_s {
                    Some(t0) if now_s > t0 => alpha(now_s - t0, tau),
                    Some(_) => 0.0,
                    None => 1.0,
                };
                aid.kin_t_s = Some(now_s);
                let lk = &mut aid.kin_lagged;
                lk.0 += a * (kin.0 - lk.0);
                lk.1 += a * (kin.1 - lk.1);
                let t = without_kinematics(t, *lk);
                aid.filter.handle_tilt(t.pitch_deg(), t.roll_deg(), now_s);
            }
        }
    }

    /// Feeds the calibrated body field to the gyro-aided filter and returns
    /// its estimate when it is in use: the gyro fresh (within the filter's
    /// `max_gap_s`), tilt and heading initialised.
    fn gyro_estimate(&mut self, m: &Vector3<f64>, now_s: f64) -> Option<AttitudeEstimate> {
        let aid = self.gyro.as_mut()?;
        aid.filter.handle_mag(*m, now_s);
        let fresh = now_s - aid.last_t_s <= aid.filter.params().max_gap_s;
        let e = aid.filter.estimate();
        (fresh && e.flags.tilt_initialised && e.flags.heading_initialised).then_some(e)
    }

    /// A tilt sample at `now_s`.
    pub fn handle_tilt(&mut self, sample: TiltSample, now_s: f64) {
        self.gyro_tilt(sample, now_s);
        self.tilt_input.sample = Some(sample);
        self.tilt_input.t_s = Some(now_s);
        let t = self.cfg.tilt.tilt(sample, &self.cfg.accel_mounting);
        let Ok(raw) = t else {
            self.stats.tilt_rejected += 1;
            return;
        };
        self.stats.tilt_samples += 1;
        let raw = self.lag_compensated(raw, now_s);
        let raw = self.turn_corrected(raw, now_s);
        let pitch = self.pitch_lp.update(raw.pitch_rad, now_s);
        let roll = self.roll_lp.update(raw.roll_rad, now_s);
        let tilt = Tilt {
            pitch_rad: pitch,
            roll_rad: roll,
        };
        let rate_dps = match self.tilt {
            Some(prev) if now_s > prev.t_s => {
                let inst = (tilt.pitch_rad - prev.tilt.pitch_rad)
                    .abs()
                    .max((tilt.roll_rad - prev.tilt.roll_rad).abs())
                    .to_degrees()
                    / (now_s - prev.t_s);
                prev.rate_dps + alpha(now_s - prev.t_s, 0.5) * (inst - prev.rate_dps)
            }
            Some(prev) => prev.rate_dps,
            None => 0.0,
        };
        self.tilt = Some(TiltState {
            tilt,
            t_s: now_s,
            rate_dps,
        });
    }

    /// Inverts a first-order sensor lag: the true input of a lag `tau` is
    /// `y + tau dy/dt`.
    fn lag_compensated(&mut self, raw: Tilt, now_s: f64) -> Tilt {
        let m = self.cfg.motion;
        if !m.tilt_lag_compensation || m.tilt_sensor_tau_s <= 0.0 {
            return raw;
        }
        let out = match self.lead_prev {
            Some((p0, r0, t0)) if now_s > t0 && now_s - t0 < 1.0 => {
                let k = m.tilt_sensor_tau_s / (now_s - t0);
                Tilt {
                    pitch_rad: raw.pitch_rad + k * (raw.pitch_rad - p0),
                    roll_rad: raw.roll_rad + k * (raw.roll_rad - r0),
                }
            }
            _ => raw,
        };
        self.lead_prev = Some((raw.pitch_rad, raw.roll_rad, now_s));
        out
    }

    fn speed_now(&self, now_s: f64) -> Option<SpeedState> {
        self.speed
            .filter(|s| now_s - s.t_s <= self.cfg.motion.speed_max_age_s)
    }

    /// Removes the apparent gravity of turns and speed changes from a tilt
    /// reading: the tilt sensor feels `a - g`; with speed v and rate of turn
    /// w the body sees a = (dv/dt, v w, 0). The correction is lagged like the
    /// sensor so that both line up.
    fn turn_corrected(&mut self, raw: Tilt, now_s: f64) -> Tilt {
        let m = self.cfg.motion;
        // Uncalibrated, the heading's rate is not the turn rate (hard iron
        // can exceed the horizontal field): the course rate stands in. A
        // heading rate not refreshed for a second (no valid heading) is not
        // used.
        let speed = self.speed_now(now_s);
        let rate = if self.cfg.iron.is_some() {
            self.turn_rate
                .filter(|t| now_s - t.t_s <= 1.0)
                .map(|t| t.rate_dps)
        } else {
            speed.and_then(|s| s.cog_rate_dps)
        };
        let target = match (m.turn_compensation, speed, rate) {
            (true, Some(s), Some(w_dps)) => (
                s.accel_mps2 / STANDARD_GRAVITY,
                s.sog_mps * w_dps.to_radians() / STANDARD_GRAVITY,
            ),
            _ => (0.0, 0.0),
        };
        // With the lag inverted the correction applies as is; otherwise it
        // is lagged like the sensor.
        let lag_tau = if m.tilt_lag_compensation {
            0.0
        } else {
            m.tilt_sensor_tau_s
        };
        let a = match self.kin_t {
            Some(t0) => alpha(now_s - t0, lag_tau),
            None => 1.0,
        };
        self.kin_t = Some(now_s);
        self.kin_corr.0 += a * (target.0 - self.kin_corr.0);
        self.kin_corr.1 += a * (target.1 - self.kin_corr.1);
        without_kinematics(raw, self.kin_corr)
    }

    /// A magnetometer sample at `now_s`: one report, made by the stages of
    /// the data flow in order (each a method below): set/reset offset
    /// removal, mounting and hard/soft iron, the current tilt, tilt
    /// compensation, rate of turn, the static uncertainty, the disturbance
    /// check, the turn tracker, deviation/declination/damping, the live
    /// uncertainty, and the report.
    pub fn handle_mag(&mut self, sample: MagSample, now_s: f64) {
        let mut flags = Flags::default();
        let Some(sensor_ut) = self.sensor_field(sample, now_s, &mut flags) else {
            return;
        };
        self.stats.mag_samples += 1;
        self.request_refresh_if_due(now_s);
        let (raw_body, m) = self.body_field(sensor_ut, &mut flags);
        let est = self.gyro_estimate(&m, now_s);
        let tilt = match &est {
            None => self.current_tilt(now_s, &mut flags),
            Some(e) => {
                // The attitude is the filter's, at any tilt; only staleness
                // of the tilt sensor is reported.
                let mut scratch = Flags::default();
                let sensor = self.current_tilt(now_s, &mut scratch);
                flags.tilt_stale = scratch.tilt_stale;
                flags.gyro_hold = e.flags.gyro_hold;
                if e.flags.mag_disturbed {
                    flags.magnetic_disturbance = true;
                }
                if e.flags.accel_dynamic {
                    flags.dynamic = true;
                }
                TiltNow {
                    tilt: Tilt::from_deg(e.pitch_deg, e.roll_deg),
                    rate_dps: sensor.rate_dps,
                    pitch_deg: e.pitch_deg,
                    roll_deg: e.roll_deg,
                    pitch_st: StatusLetter::N,
                    roll_st: StatusLetter::N,
                }
            }
        };
        let mut level = Levelled::of(&m, &tilt.tilt, &mut flags);
        if let Some(e) = &est {
            level.compass_deg = e.heading_deg;
        }
        // Rate of turn from the undamped heading; dynamics.
        let rot_dpm = self.rot.update(level.compass_deg, now_s);
        let rot_dps = rot_dpm.unwrap_or(0.0) / 60.0;
        let motion = self.cfg.motion;
        if rot_dps.abs() > motion.dynamic_rot_dps || tilt.rate_dps > motion.dynamic_tilt_rate_dps {
            flags.dynamic = true;
        }
        let speed = self.speed_now(now_s);
        let base_tilt_sigma = self.base_tilt_sigma(&tilt, &flags);
        let static_sigma_deg = self.sigma(&level, base_tilt_sigma, base_tilt_sigma, 0.0);
        let invalid_before = flags.heading_invalid;
        let dist = self.disturbance(&level, now_s, &mut flags);
        if est.is_some_and(|e| e.flags.gyro_hold) {
            // Held on the gyro: the wrong field does not reach the heading.
            flags.heading_invalid = invalid_before;
        }
        // The rate for the turn correction, from usable headings only (the
        // gyro needs none).
        if est.is_none() && !flags.heading_invalid && !flags.tilt_stale && !flags.tilt_out_of_range
        {
            self.track_turn(
                &m,
                tilt.tilt,
                speed,
                now_s,
                static_sigma_deg.hypot(dist.extra_deg),
            );
        }
        if flags.tilt_out_of_range {
            flags.heading_invalid = true;
        }

        // Deviation, declination, damping.
        let deviation_deg = self.cfg.deviation.at(level.compass_deg);
        let mheading_raw = wrap360(level.compass_deg + deviation_deg);
        let mheading = self.damper.update(mheading_raw, now_s);
        let (heading_true, declination_deg, declination_source) = match self.cfg.declination {
            Some((d, src)) => (Some(wrap360(mheading + d)), Some(d), src),
            None => (None, None, DeclinationSource::None),
        };

        let heading_sigma_deg = match &est {
            Some(e) if e.flags.gyro_hold => e.heading_sigma_deg,
            Some(e) => e.heading_sigma_deg.hypot(dist.extra_deg),
            None => self.live_sigma(&m, &tilt, &level, &dist, speed, rot_dps, base_tilt_sigma),
        };

        self.seq += 1;
        self.stats.reports += 1;
        self.reports.push_back(Attitude {
            seq: self.seq,
            t_s: now_s,
            heading_deg: heading_true,
            mheading_deg: mheading,
            compass_heading_deg: level.compass_deg,
            pitch_deg: tilt.pitch_deg,
            roll_deg: tilt.roll_deg,
            declination_deg,
            declination_source,
            deviation_deg,
            rot_dpm,
            heading_sigma_deg,
            field_ut: level.field_ut,
            dip_deg: level.dip_deg,
            field_body_ut: [m.x, m.y, m.z],
            raw_body_ut: [raw_body.x, raw_body.y, raw_body.z],
            mag_st: dist.mag_st,
            pitch_st: tilt.pitch_st,
            roll_st: tilt.roll_st,
            flags,
            tilt_input: self.tilt_input,
        });
        // Keep the queue bounded if nobody polls.
        while self.reports.len() > 64 {
            self.reports.pop_front();
        }
    }

    /// Stage 1, set/reset: the field in the sensor frame, microtesla, with
    /// the bridge offset removed and tracked; `None` (counted) when there is
    /// no offset yet or the result is not finite.
    fn sensor_field(
        &mut self,
        sample: MagSample,
        now_s: f64,
        flags: &mut Flags,
    ) -> Option<[f64; 3]> {
        let s = self.cfg.sensitivity_per_ut;
        let sensor_ut = match sample {
            MagSample::SetReset { set, reset } => {
                let mut f = [0.0; 3];
                let mut off = [0.0; 3];
                for a in 0..3 {
                    let (h, o) = field_and_offset(set[a], reset[a], s[a]);
                    f[a] = h;
                    off[a] = o;
                }
                if self.tracker.update(off, now_s).is_some() {
                    self.stats.offset_jumps += 1;
                    flags.offset_jump = true;
                }
                self.last_offset = Some(off);
                self.last_refresh_t = Some(now_s);
                self.samples_since_refresh = 0;
                self.refresh_requested = false;
                self.stats.offset_refreshes += 1;
                f
            }
            MagSample::Single { state, value } => {
                let Some(off) = self.last_offset else {
                    // No offset yet: cannot remove it. Ask for a full cycle.
                    self.stats.mag_rejected += 1;
                    self.request_refresh_if_due(now_s);
                    return None;
                };
                self.samples_since_refresh += 1;
                let mut f = [0.0; 3];
                for a in 0..3 {
                    f[a] = field_from_single(value[a], state == StrapState::Reset, off[a], s[a]);
                }
                f
            }
            MagSample::FieldUt(f) => f,
        };
        if !sensor_ut.iter().all(|v| v.is_finite()) {
            self.stats.mag_rejected += 1;
            return None;
        }
        Some(sensor_ut)
    }

    /// Stage 2, mounting and hard/soft iron: the raw and the calibrated
    /// field in the body frame.
    fn body_field(&self, sensor_ut: [f64; 3], flags: &mut Flags) -> (Vector3<f64>, Vector3<f64>) {
        let raw_body = self.cfg.mag_mounting.to_body(&Vector3::from(sensor_ut));
        let m = match &self.cfg.iron {
            Some(c) => c.apply(&raw_body),
            None => {
                flags.uncalibrated = true;
                raw_body
            }
        };
        (raw_body, m)
    }

    /// Stage 3, the tilt: the latest sample (flagged when stale) and its
    /// range letters.
    fn current_tilt(&self, now_s: f64, flags: &mut Flags) -> TiltNow {
        let (tilt, rate_dps) = match self.tilt {
            Some(ts) => {
                if now_s - ts.t_s > self.cfg.tilt_stale_s {
                    flags.tilt_stale = true;
                }
                (ts.tilt, ts.rate_dps)
            }
            None => {
                flags.tilt_stale = true;
                (Tilt::default(), 0.0)
            }
        };
        let (pitch_deg, roll_deg) = (tilt.pitch_deg(), tilt.roll_deg());
        let max = self.cfg.max_tilt_deg;
        let letter = |deg: f64, flags: &mut Flags| {
            if deg.abs() > max {
                flags.tilt_out_of_range = true;
                if deg > 0.0 {
                    StatusLetter::P
                } else {
                    StatusLetter::L
                }
            } else {
                StatusLetter::N
            }
        };
        let pitch_st = letter(pitch_deg, flags);
        let roll_st = letter(roll_deg, flags);
        TiltNow {
            tilt,
            rate_dps,
            pitch_deg,
            roll_deg,
            pitch_st,
            roll_st,
        }
    }

    /// The tilt's 1-sigma, degrees: the sensor's own, and what is left of
    /// its lag (tau times the tilt rate; the lead term removes it only as
    /// well as tau is known, without it all of it stays).
    fn base_tilt_sigma(&self, tilt: &TiltNow, flags: &Flags) -> f64 {
        let motion = self.cfg.motion;
        let lag_residual_s = if motion.tilt_lag_compensation {
            motion.tilt_sensor_tau_uncertainty.abs() * motion.tilt_sensor_tau_s
        } else {
            motion.tilt_sensor_tau_s
        };
        if flags.tilt_stale {
            // Levelled blind: the tilt may be anything a vehicle does.
            self.cfg.tilt_sigma_deg.max(2.0)
        } else {
            self.cfg
                .tilt_sigma_deg
                .hypot(lag_residual_s * tilt.rate_dps)
        }
    }

    /// The seed's error model at this heading and field.
    fn sigma(&self, level: &Levelled, pitch_sigma: f64, roll_sigma: f64, extra: f64) -> f64 {
        heading_sigma_deg(&SigmaInputs {
            horizontal_ut: level.horizontal_ut,
            dip_deg: level.dip_deg,
            heading_deg: level.compass_deg,
            field_sigma_ut: self.cfg.field_sigma_ut,
            calibration_residual_ut: self.cfg.iron.map(|c| c.residual_ut).unwrap_or(0.0),
            pitch_sigma_deg: pitch_sigma,
            roll_sigma_deg: roll_sigma,
            extra_deg: extra,
        })
    }

    /// Stage 6, disturbance: the averaged field and dip against the
    /// expected ones, as status letters, and the heading error a
    /// disturbance of that size may cause.
    fn disturbance(&mut self, level: &Levelled, now_s: f64, flags: &mut Flags) -> Disturbance {
        let field_avg = self.field_avg.update(level.field_ut, now_s);
        let dip_avg = self.dip_avg.update(level.dip_deg, now_s);
        let mut mag_st = if flags.uncalibrated {
            StatusLetter::C
        } else {
            StatusLetter::N
        };
        let mut extra_deg = 0.0;
        if let Some(exp) = self.cfg.expected_field {
            let d = self.cfg.disturbance;
            let field_dev_pct = 100.0 * (field_avg - exp.total_ut) / exp.total_ut;
            let dip_dev = dip_avg - exp.dip_deg;
            let letter_for = |dev: f64, warn: f64, alarm: f64| {
                if dev <= -alarm {
                    StatusLetter::L
                } else if dev >= alarm {
                    StatusLetter::P
                } else if dev <= -warn {
                    StatusLetter::M
                } else if dev >= warn {
                    StatusLetter::O
                } else {
                    StatusLetter::N
                }
            };
            let fl = letter_for(field_dev_pct, d.field_warn_pct, d.field_alarm_pct);
            let dl = letter_for(dip_dev, d.dip_warn_deg, d.dip_alarm_deg);
            let rank = |l: StatusLetter| match l {
                StatusLetter::L | StatusLetter::P => 2,
                StatusLetter::M | StatusLetter::O => 1,
                _ => 0,
            };
            let worst = if rank(dl) > rank(fl) { dl } else { fl };
            if rank(worst) > 0 {
                mag_st = worst;
                flags.magnetic_disturbance = true;
                if rank(worst) == 2 {
                    flags.heading_invalid = true;
                }
                // The mismatch shows two components of the disturbing field
                // (along the horizontal field and vertical, |dB| together);
                // the third, across the horizontal field, is the one that
                // turns the heading and no magnitude or dip check sees it.
                // Taken as a component of the same size as the seen ones,
                // dB / sqrt 2, it is a 1-sigma heading error of
                // atan(dB / (sqrt 2 H)).
                let exp_h = exp.total_ut * exp.dip_deg.to_radians().cos();
                let exp_v = exp.total_ut * exp.dip_deg.to_radians().sin();
                let meas_h = field_avg * dip_avg.to_radians().cos();
                let meas_v = field_avg * dip_avg.to_radians().sin();
                let db = (meas_h - exp_h).hypot(meas_v - exp_v);
                extra_deg = (db / (std::f64::consts::SQRT_2 * level.horizontal_ut.max(1e-9)))
                    .atan()
                    .to_degrees();
            }
        }
        Disturbance {
            mag_st,
            extra_deg,
            field_avg_ut: field_avg,
        }
    }

    /// Stage 7, the turn tracker: the heading as a function of the rate the
    /// correction assumes, from the specific force with the applied
    /// correction put back.
    fn track_turn(
        &mut self,
        m: &Vector3<f64>,
        tilt: Tilt,
        speed: Option<SpeedState>,
        now_s: f64,
        sigma_deg: f64,
    ) {
        let motion = self.cfg.motion;
        let kin = self.kin_corr;
        let f_uncorrected = accel_at_rest(tilt) + Vector3::new(kin.0, kin.1, 0.0);
        let (accel_g, speed_mps) = match speed {
            Some(s) if motion.turn_compensation => (s.accel_mps2 / STANDARD_GRAVITY, s.sog_mps),
            _ => (0.0, 0.0),
        };
        let heading_for = |w_dps: f64| {
            let lateral_g = speed_mps * w_dps.to_radians() / STANDARD_GRAVITY;
            let t = from_accel(&(f_uncorrected - Vector3::new(accel_g, lateral_g, 0.0))).ok()?;
            let (x, y) = tilt_compensate(m, t.pitch_rad, t.roll_rad);
            heading_deg(x, y)
        };
        self.turn_rate = TurnTracker::update(
            self.turn_rate,
            now_s,
            motion.rate_tau_s,
            sigma_deg,
            heading_for,
        );
    }

    /// Stage 9, the live uncertainty: the static one with what turns, speed
    /// and a drifting sensitivity add.
    #[allow(clippy::too_many_arguments)]
    fn live_sigma(
        &self,
        m: &Vector3<f64>,
        tilt: &TiltNow,
        level: &Levelled,
        dist: &Disturbance,
        speed: Option<SpeedState>,
        rot_dps: f64,
        base_tilt_sigma: f64,
    ) -> f64 {
        let motion = self.cfg.motion;
        let mut pitch_sigma = base_tilt_sigma;
        let mut roll_sigma = base_tilt_sigma;
        let mut extra = dist.extra_deg;
        // A turn tips the apparent vertical to the side by atan(v w / g).
        let compensated = motion.turn_compensation && speed.is_some();
        let v = speed.map(|s| s.sog_mps).unwrap_or(motion.assumed_speed_mps);
        let false_roll_deg = (v * rot_dps.to_radians() / STANDARD_GRAVITY)
            .atan()
            .to_degrees()
            .abs();
        if compensated {
            // Corrected from speed over ground, what is left is the error of
            // v w: speed over ground is not speed through the water in a
            // current (0.5 kn on 6 kn is 8 %), and the rate of turn is an
            // estimate. A tenth of the effect, on the roll.
            roll_sigma = roll_sigma.hypot(0.1 * false_roll_deg);
        } else {
            // Uncorrected, all of it; and with no speed known the speed is a
            // guess and its changes (a boat slows in a turn) tip the pitch
            // alike, so both axes carry it.
            roll_sigma = roll_sigma.hypot(false_roll_deg);
            pitch_sigma = pitch_sigma.hypot(false_roll_deg);
        }
        if let (Some(exp), Some(iron)) = (self.cfg.expected_field, self.cfg.iron) {
            // A field strength a few percent off the expected one, under the
            // disturbance thresholds, is most likely the bridge sensitivity
            // drifting with temperature (about -0.27 %/degC for the
            // HMC1021/22; set/reset does not remove it). Axes that drift
            // together leave Earth's field direction alone but scale the
            // hard iron the calibration subtracts: a residual of (s - 1) W b,
            // whose heading error at this heading is computed exactly.
            let scale_dev = dist.field_avg_ut / exp.total_ut - 1.0;
            if scale_dev.is_finite() && exp.total_ut > 0.0 {
                let r = scale_dev * (iron.matrix3() * iron.offset3());
                let (xh, yh) = tilt_compensate(&(m - r), tilt.tilt.pitch_rad, tilt.tilt.roll_rad);
                if let Some(h) = heading_deg(xh, yh) {
                    extra = extra.hypot(wrap180(h - level.compass_deg));
                }
            }
        }
        self.sigma(level, pitch_sigma, roll_sigma, extra)
    }
    /// The heading difference helper for callers comparing reports.
    pub fn heading_error(a_deg: f64, b_deg: f64) -> f64 {
        wrap180(a_deg - b_deg)
    }
}
