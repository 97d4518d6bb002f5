//! Gyro-aided attitude: a unit quaternion kept from a MEMS gyro, corrected
//! in tilt by the accelerometer (or an electrolytic tilt sensor through its
//! lag model) and in heading by the calibrated magnetometer, in the spirit of
//! VQF (D. Laidig, T. Seel, "VQF: Highly accurate IMU orientation estimation
//! with bias estimation and magnetic disturbance rejection", Information
//! Fusion 91, 2023).
//!
//! It owns the attitude state and everything that decides it: strapdown
//! integration, the tilt low-pass in an almost-inertial frame (which rejects
//! linear accelerations), the heading correction, the gyro bias estimate (at
//! rest and in motion), rest detection, magnetic disturbance rejection and
//! the 1-sigma heading uncertainty. It never does I/O, never reads a clock
//! (time comes in as `now_s`), and never panics on its input: samples that
//! are not finite or not physical are counted and skipped without touching
//! the state.
//!
//! Frames: every vector the caller passes is in the body frame
//! (forward-right-down, after the mounting); the earth frame is
//! north-east-down with magnetic north (declination is the caller's). The
//! quaternion rotates body vectors into NED; Euler angles are Z-Y-X: heading
//! clockwise from north in [0, 360), pitch + bow up, roll + starboard down.
//!
//! Structure (as in VQF): `q = Rz(delta) * q_acc * q_gyr`, where `q_gyr`
//! integrates the gyro into an almost-inertial frame I, `q_acc` is the tilt
//! correction I -> E6 computed from the accelerometer low-passed *in I*, and
//! `delta` is the heading offset about the down axis computed from the
//! magnetometer.

pub mod broad;

use std::f64::consts::{PI, SQRT_2};

use nalgebra::{UnitQuaternion, Vector3};

use super::heading::wrap360;
use super::tilt::STANDARD_GRAVITY;

/// Tuning of the attitude filter. Every default is justified beside it. The
/// filter's defaults are VQF's published ones, not fitted to any data; the
/// three uncertainty sigmas (`mag_direction_sigma_deg`, `tilt_sigma_deg`,
/// `mag_noise_ut`) are sensor figures whose coverage was checked on BROAD
/// (`docs/performance.md`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeParams {
    /// Time constant of the tilt low-pass (second-order Butterworth in the
    /// almost-inertial frame), s. Default 3 s, VQF's: long enough that the
    /// linear accelerations of a hand, a vehicle or a hull's roll average out
    /// in an inertial frame, short enough that a MEMS gyro's drift (well
    /// under 0.1 deg/s once the bias is estimated) costs a fraction of a
    /// degree.
    pub tau_acc_s: f64,
    /// Time constant of the heading correction, s. Default 9 s, VQF's: the
    /// magnetometer is noisier in heading than the accelerometer in tilt
    /// (the horizontal field is a fraction of the total), and short
    /// disturbances should move the heading little.
    pub tau_mag_s: f64,
    /// Estimate the gyro bias from the tilt corrections while moving.
    /// Default on: it is what keeps the heading through long magnetic holds.
    pub motion_bias_estimation: bool,
    /// Estimate the gyro bias from the gyro itself while at rest. Default on.
    pub rest_bias_estimation: bool,
    /// Estimate the gyro bias about the vertical from the heading
    /// corrections (an integral term beside the proportional `tau_mag_s`):
    /// a level vehicle that never rests, a boat, shows that bias to nothing
    /// else, and without it the heading lags by bias times `tau_mag_s`.
    /// Default on.
    pub heading_bias_estimation: bool,
    /// Integral time of that estimate, s (at least `4 tau_mag_s`, the
    /// critically damped loop). Default 120 s: a constant bias leaves the
    /// heading with a time constant of about 110 s, far quicker than a MEMS
    /// gyro's bias wanders, and slow enough not to chase the field's errors
    /// that change with heading during a turn (on BROAD the critically
    /// damped 36 s made the undisturbed trials 0.06 to 0.08 degree worse).
    pub heading_bias_tau_s: f64,
    /// Hold the heading on the gyro while the field is disturbed. Default on.
    pub mag_disturbance_rejection: bool,
    /// Standard gravity used to judge accelerometer magnitudes, m/s^2.
    /// Default 9.80665 (the accelerometer is expected calibrated in m/s^2).
    pub gravity_mps2: f64,
    /// Initial 1-sigma uncertainty of the gyro bias, deg/s. Default 0.5,
    /// VQF's: the turn-on bias of a consumer MEMS gyro after factory trim.
    pub bias_sigma_init_dps: f64,
    /// Time in which the bias uncertainty regains `bias_sigma_motion_dps`
    /// without information, s (sets the bias random walk). Default 100 s,
    /// VQF's: MEMS bias wanders over minutes with temperature.
    pub bias_forgetting_time_s: f64,
    /// Largest bias the estimate may take, deg/s. Default 2, VQF's: larger
    /// biases are a broken or uncalibrated gyro, not something to track.
    pub bias_clip_dps: f64,
    /// 1-sigma of the bias information in one tilt time constant while
    /// moving, deg/s. Default 0.1, VQF's figure for the motion measurement.
    pub bias_sigma_motion_dps: f64,
    /// 1-sigma of the low-passed gyro as a bias measurement over one rest
    /// filter time constant, deg/s. Default 0.03, VQF's: the rest threshold
    /// lets through slow motion of this order.
    pub bias_sigma_rest_dps: f64,
    /// Time the rest conditions must hold before rest is declared, s.
    /// Default 1.5 s, VQF's: shorter pauses within motion are not rest.
    pub rest_min_time_s: f64,
    /// Time constant of the low-pass the rest detector compares with, s.
    /// Default 0.5 s, VQF's.
    pub rest_filter_tau_s: f64,
    /// Rest threshold on the gyro (its low-pass, and each sample's deviation
    /// from it), deg/s. Default 2, VQF's: above any bias within the clip.
    pub rest_gyro_threshold_dps: f64,
    /// Rest also needs the gyro's low-pass to stay within this of where it
    /// was when the rest conditions began, deg/s. Default 0.2: a resting
    /// MEMS gyro's low-pass moves by hundredths; a boat rolling 3 degrees
    /// in 8 s sweeps it by 2.4 deg/s, within VQF's threshold, and would
    /// otherwise be taken for rest and its roll learnt as bias.
    pub rest_gyro_steady_dps: f64,
    /// Rest threshold on the accelerometer's deviation from its low-pass,
    /// m/s^2. Default 0.5, VQF's.
    pub rest_accel_threshold_mps2: f64,
    /// An accelerometer sample whose magnitude is off gravity by more than
    /// this is not used for tilt at all (flag `accel_rejected`), m/s^2.
    /// Default infinite (no gate): the low-pass in the inertial frame
    /// averages linear accelerations out because they integrate to a
    /// velocity change, and a gate that drops only the large samples biases
    /// that average. Measured on BROAD trial 30 (`docs/performance.md`): a
    /// 1 g gate raised the inclination RMSE from 1.23 to 64 degrees.
    pub accel_gate_mps2: f64,
    /// Departure of the accelerometer magnitude from gravity above which
    /// the sample is flagged `accel_dynamic` (still used: the low-pass
    /// rejects the acceleration), m/s^2. Default 1 m/s^2 (0.1 g).
    pub accel_dynamic_mps2: f64,
    /// Time constant of the current field norm and dip the disturbance
    /// detector judges, s. Default 0.05 s, VQF's: smooths sensor noise only.
    pub mag_current_tau_s: f64,
    /// Time constant with which the reference norm and dip follow an
    /// undisturbed field, s. Default 20 s, VQF's.
    pub mag_ref_tau_s: f64,
    /// Relative departure of the field norm from the reference that counts
    /// as disturbed. Default 0.1 (10 %), VQF's: above calibration residuals
    /// and the field's variation across a room.
    pub mag_norm_threshold: f64,
    /// Departure of the dip from the reference that counts as disturbed,
    /// degrees. Default 10, VQF's: above tilt errors during fast motion.
    pub mag_dip_threshold_deg: f64,
    /// Time a new, consistent field must be seen while turning before it
    /// becomes the reference, s. Default 20 s, VQF's.
    pub mag_new_time_s: f64,
    /// Same for the first reference after start, s (no turning needed).
    /// Default 5 s, VQF's.
    pub mag_new_first_time_s: f64,
    /// Angular rate above which time counts towards accepting a new field,
    /// deg/s. Default 20, VQF's: a field that stays consistent while the
    /// sensor turns is a real change (a hard-iron change), not a local
    /// disturbance.
    pub mag_new_min_gyro_dps: f64,
    /// Time the field must be undisturbed again before the heading is taken
    /// back from it, s. Default 0.5 s, VQF's.
    pub mag_min_undisturbed_time_s: f64,
    /// Longest the heading is held on the gyro, s; after that the present
    /// field becomes the reference. Default 60 s, VQF's: a calibrated MEMS
    /// gyro drifts a few degrees in a minute, a wrong field may cost more.
    pub mag_max_rejection_time_s: f64,
    /// Gain factor with which the heading is taken back after a hold, and
    /// the rate at which held time is paid back. Default 2, VQF's.
    pub mag_rejection_factor: f64,
    /// Gyro white noise (angle random walk), deg/s/sqrt(Hz), for the heading
    /// uncertainty. Default 0.015, the ICM-20948's and LSM6DSO's data sheet
    /// figure (rounded up).
    pub gyro_noise_dps_per_sqrt_hz: f64,
    /// White noise of one magnetometer sample, uT, for the heading
    /// uncertainty. Default 0.5: the AK09916 and LIS3MDL at full rate.
    pub mag_noise_ut: f64,
    /// Systematic error of the calibrated field's direction across the
    /// magnetic meridian (residual of the iron calibration, field
    /// inhomogeneity), degrees. Default 0.4: 0.3 uT on 44 uT, a little over
    /// a good ellipsoid fit's residual, since a fit's residual averages over
    /// the sphere while the error at one heading does not (docs/performance.md
    /// has what each figure gives on BROAD). Set it from the calibration in
    /// use (`residual_ut / field_ut`, in degrees). It reaches the heading
    /// divided by cos(dip).
    pub mag_direction_sigma_deg: f64,
    /// RMS residual of the iron calibration in use, uT (0: none known). A
    /// residual larger than `mag_direction_sigma_deg` allows (residual over
    /// the field's strength, as an angle) widens the direction term to it;
    /// the `Compass` sets it from its calibration.
    pub calibration_residual_ut: f64,
    /// Residual 1-sigma tilt error of the inertial low-pass at rest and in
    /// slow motion, degrees, as an inclination (both axes alike). Default
    /// 0.2 (a MEMS accelerometer's offset of 30 mg after calibration is 0.2
    /// degree). Half its variance is a tilt about the field's horizontal
    /// direction, which reaches the heading multiplied by tan(dip).
    pub tilt_sigma_deg: f64,
    /// First-order lag of an electrolytic tilt sensor, s. Default 0.3 s,
    /// the seed's sensor (as the simulator's default).
    pub tilt_sensor_tau_s: f64,
    /// A gap between samples longer than this (or time going backwards)
    /// reinitialises tilt and heading from the next samples, s. Default
    /// 1 s: a gyro that stopped for a second has lost the attitude's
    /// continuity as far as a MEMS part's accuracy goes.
    pub max_gap_s: f64,
}

impl Default for AttitudeParams {
    fn default() -> Self {
        AttitudeParams {
            tau_acc_s: 3.0,
            tau_mag_s: 9.0,
            motion_bias_estimation: true,
            rest_bias_estimation: true,
            heading_bias_estimation: true,
            heading_bias_tau_s: 120.0,
            mag_disturbance_rejection: true,
            gravity_mps2: STANDARD_GRAVITY,
            bias_sigma_init_dps: 0.5,
            bias_forgetting_time_s: 100.0,
            bias_clip_dps: 2.0,
            bias_sigma_motion_dps: 0.1,
            bias_sigma_rest_dps: 0.03,
            rest_min_time_s: 1.5,
            rest_filter_tau_s: 0.5,
            rest_gyro_threshold_dps: 2.0,
            rest_gyro_steady_dps: 0.2,
            rest_accel_threshold_mps2: 0.5,
            accel_gate_mps2: f64::INFINITY,
            accel_dynamic_mps2: 1.0,
            mag_current_tau_s: 0.05,
            mag_ref_tau_s: 20.0,
            mag_norm_threshold: 0.1,
            mag_dip_threshold_deg: 10.0,
            mag_new_time_s: 20.0,
            mag_new_first_time_s: 5.0,
            mag_new_min_gyro_dps: 20.0,
            mag_min_undisturbed_time_s: 0.5,
            mag_max_rejection_time_s: 60.0,
            mag_rejection_factor: 2.0,
            gyro_noise_dps_per_sqrt_hz: 0.015,
            mag_noise_ut: 0.5,
            mag_direction_sigma_deg: 0.4,
            calibration_residual_ut: 0.0,
            tilt_sigma_deg: 0.2,
            tilt_sensor_tau_s: 0.3,
            max_gap_s: 1.0,
        }
    }
}

impl AttitudeParams {
    /// The names of the parameters that are out of their range (time
    /// constants and sigmas positive and finite, thresholds positive, the
    /// accelerometer gate positive, possibly infinite). Empty when the set
    /// is usable; configuration loading reports every name at once.
    pub fn problems(&self) -> Vec<&'static str> {
        let positive = [
            ("tau_acc_s", self.tau_acc_s),
            ("tau_mag_s", self.tau_mag_s),
            ("gravity_mps2", self.gravity_mps2),
            ("bias_sigma_init_dps", self.bias_sigma_init_dps),
            ("bias_forgetting_time_s", self.bias_forgetting_time_s),
            ("bias_clip_dps", self.bias_clip_dps),
            ("bias_sigma_motion_dps", self.bias_sigma_motion_dps),
            ("bias_sigma_rest_dps", self.bias_sigma_rest_dps),
            ("rest_filter_tau_s", self.rest_filter_tau_s),
            ("rest_gyro_threshold_dps", self.rest_gyro_threshold_dps),
            ("rest_gyro_steady_dps", self.rest_gyro_steady_dps),
            ("heading_bias_tau_s", self.heading_bias_tau_s),
            ("rest_accel_threshold_mps2", self.rest_accel_threshold_mps2),
            ("accel_dynamic_mps2", self.accel_dynamic_mps2),
            ("mag_current_tau_s", self.mag_current_tau_s),
            ("mag_ref_tau_s", self.mag_ref_tau_s),
            ("mag_norm_threshold", self.mag_norm_threshold),
            ("mag_dip_threshold_deg", self.mag_dip_threshold_deg),
            ("mag_rejection_factor", self.mag_rejection_factor),
            ("max_gap_s", self.max_gap_s),
        ];
        let non_negative = [
            ("rest_min_time_s", self.rest_min_time_s),
            ("mag_new_time_s", self.mag_new_time_s),
            ("mag_new_first_time_s", self.mag_new_first_time_s),
            ("mag_new_min_gyro_dps", self.mag_new_min_gyro_dps),
            (
                "mag_min_undisturbed_time_s",
                self.mag_min_undisturbed_time_s,
            ),
            ("mag_max_rejection_time_s", self.mag_max_rejection_time_s),
            (
                "gyro_noise_dps_per_sqrt_hz",
                self.gyro_noise_dps_per_sqrt_hz,
            ),
            ("mag_noise_ut", self.mag_noise_ut),
            ("mag_direction_sigma_deg", self.mag_direction_sigma_deg),
            ("calibration_residual_ut", self.calibration_residual_ut),
            ("tilt_sigma_deg", self.tilt_sigma_deg),
            ("tilt_sensor_tau_s", self.tilt_sensor_tau_s),
        ];
        let mut out: Vec<&'static str> = positive
            .iter()
            .filter(|(_, v)| !(v.is_finite() && *v > 0.0))
            .map(|(n, _)| *n)
            .collect();
        out.extend(
            non_negative
                .iter()
                .filter(|(_, v)| !(v.is_finite() && *v >= 0.0))
                .map(|(n, _)| *n),
        );
        if self.accel_gate_mps2.is_nan() || self.accel_gate_mps2 <= 0.0 {
            out.push("accel_gate_mps2");
        }
        out
    }
}

/// Conditions that qualify an estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AttitudeFlags {
    /// Pitch and roll come from at least one gravity reading.
    pub tilt_initialised: bool,
    /// The heading comes from at least one magnetometer reading.
    pub heading_initialised: bool,
    /// The sensor is at rest (gyro and accelerometer quiet for long enough).
    pub rest: bool,
    /// The field's norm or dip is off the reference.
    pub mag_disturbed: bool,
    /// The heading is held on the gyro: the last field was rejected.
    pub gyro_hold: bool,
    /// The last accelerometer sample was beyond `accel_gate_mps2` from 1 g
    /// and was not used.
    pub accel_rejected: bool,
    /// The last accelerometer sample was more than `accel_dynamic_mps2`
    /// from 1 g: a linear acceleration the inertial low-pass rejects.
    pub accel_dynamic: bool,
}

/// What the filter publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeEstimate {
    /// Rotation of body (FRD) vectors into NED (magnetic north).
    pub quaternion: UnitQuaternion<f64>,
    /// Magnetic heading, clockwise from north, [0, 360).
    pub heading_deg: f64,
    /// Euler pitch, + bow up, degrees.
    pub pitch_deg: f64,
    /// Euler roll, + starboard down, degrees.
    pub roll_deg: f64,
    /// 1-sigma heading uncertainty from the filter's own state, degrees.
    pub heading_sigma_deg: f64,
    /// Estimated gyro bias, body frame, deg/s (subtracted from the gyro).
    pub gyro_bias_dps: Vector3<f64>,
    /// 1-sigma of the bias estimate per body axis, deg/s.
    pub gyro_bias_sigma_dps: Vector3<f64>,
    pub flags: AttitudeFlags,
}

/// Counts of what the filter refused or restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AttitudeStats {
    pub gyro_skipped: u64,
    pub accel_skipped: u64,
    pub mag_skipped: u64,
    pub tilt_skipped: u64,
    /// Tilt and heading reinitialisations after a gap or time going back.
    pub reinits: u64,
}

/// Largest gyro rate accepted, deg/s (consumer parts top out at 2000-4000).
const MAX_GYRO_DPS: f64 = 5000.0;
/// Accelerometer magnitudes accepted, m/s^2 (beyond 32 g no part reads).
const MAX_ACCEL_MPS2: f64 = 32.0 * STANDARD_GRAVITY;
const MIN_ACCEL_MPS2: f64 = 0.05 * STANDARD_GRAVITY;
/// Field magnitudes accepted, uT (the earth's is 22-67 uT).
const MIN_FIELD_UT: f64 = 1.0;
const MAX_FIELD_UT: f64 = 5000.0;
/// Smoothing of the heading innovation before its square is averaged, s:
/// long enough to average the magnetometer's white noise away (a second
/// holds 10-300 samples), short against the heading time constant.
const INNOVATION_SMOOTHING_S: f64 = 1.0;
/// Heading variance before any heading: uniform over the circle, rad^2.
const VAR_UNKNOWN_HEADING: f64 = PI * PI / 3.0;

/// A second-order Butterworth low-pass on `N` values whose cut-off follows
/// from a time constant (`fc = sqrt(2) / (2 pi tau)`, as in VQF), with an
/// averaging start: for the first `tau` it outputs the running mean, then
/// continues from it without a step.
#[derive(Debug, Clone, Copy)]
struct Butter2<const N: usize> {
    tau_s: f64,
    dt_s: f64,
    b: [f64; 3],
    a: [f64; 2],
    s1: [f64; N],
    s2: [f64; N],
    mean: [f64; N],
    count: f64,
    init_t_s: f64,
    averaging: bool,
}

// The filter's state arrays are indexed in parallel with the input.
#[allow(clippy::needless_range_loop)]
impl<const N: usize> Butter2<N> {
    fn new(tau_s: f64) -> Self {
        Butter2 {
            tau_s,
            dt_s: f64::NAN,
            b: [1.0, 0.0, 0.0],
            a: [0.0, 0.0],
            s1: [0.0; N],
            s2: [0.0; N],
            mean: [0.0; N],
            count: 0.0,
            init_t_s: 0.0,
            averaging: true,
        }
    }

    fn reset(&mut self) {
        self.count = 0.0;
        self.init_t_s = 0.0;
        self.averaging = true;
    }

    fn coefficients(&mut self, dt_s: f64) {
        if (dt_s - self.dt_s).abs() <= 1e-6 * self.dt_s {
            return;
        }
        self.dt_s = dt_s;
        let fc = SQRT_2 / (2.0 * PI * self.tau_s);
        let w = PI * fc * dt_s;
        if !(w > 0.0 && w < 1.4) {
            // A step longer than the filter's memory: pass through.
            self.b = [1.0, 0.0, 0.0];
            self.a = [0.0, 0.0];
            return;
        }
        let k = w.tan();
        let norm = 1.0 / (1.0 + SQRT_2 * k + k * k);
        let b0 = k * k * norm;
        self.b = [b0, 2.0 * b0, b0];
        self.a = [
            2.0 * (k * k - 1.0) * norm,
            (1.0 - SQRT_2 * k + k * k) * norm,
        ];
    }

    fn filter(&mut self, x: &[f64; N], dt_s: f64) -> [f64; N] {
        if self.averaging {
            self.count += 1.0;
            for i in 0..N {
                self.mean[i] += (x[i] - self.mean[i]) / self.count;
            }
            if self.count > 1.0 {
                self.init_t_s += dt_s.max(0.0);
            }
            if self.init_t_s >= self.tau_s {
                self.averaging = false;
                self.coefficients(dt_s);
                // Steady state of the transposed direct form for the mean.
                let [_, b1, b2] = self.b;
                let [a1, a2] = self.a;
                for i in 0..N {
                    let m = self.mean[i];
                    self.s2[i] = (b2 - a2) * m;
                    self.s1[i] = (b1 - a1) * m + self.s2[i];
                }
            }
            return self.mean;
        }
        self.coefficients(dt_s);
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        let mut y = [0.0; N];
        for i in 0..N {
            y[i] = b0 * x[i] + self.s1[i];
            self.s1[i] = b1 * x[i] - a1 * y[i] + self.s2[i];
            self.s2[i] = b2 * x[i] - a2 * y[i];
        }
        y
    }
}

/// First-order smoothing coefficient for a step and a time constant: 0 for
/// no time elapsed, 1 (take the new value) for a zero time constant.
#[inline]
fn alpha(dt_s: f64, tau_s: f64) -> f64 {
    if dt_s <= 0.0 {
        0.0
    } else if tau_s <= 0.0 {
        1.0
    } else {
        1.0 - (-dt_s / tau_s).exp()
    }
}

#[inline]
fn wrap_pi(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

fn diag3(v: f64) -> [[f64; 3]; 3] {
    [[v, 0.0, 0.0], [0.0, v, 0.0], [0.0, 0.0, v]]
}

#[inline]
fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `u^T P u`.
#[inline]
fn quadratic3(p: &[[f64; 3]; 3], u: &[f64; 3]) -> f64 {
    u[0] * dot3(&p[0], u) + u[1] * dot3(&p[1], u) + u[2] * dot3(&p[2], u)
}

fn mul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    for (ci, ai) in c.iter_mut().zip(a.iter()) {
        for (j, cij) in ci.iter_mut().enumerate() {
            *cij = ai[0] * b[0][j] + ai[1] * b[1][j] + ai[2] * b[2][j];
        }
    }
    c
}

/// Inverse by the adjugate; `None` for a singular or non-finite matrix.
fn inverse3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c = |i: usize, j: usize| {
        let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
        let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
        m[i1][j1] * m[i2][j2] - m[i1][j2] * m[i2][j1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    if !(det.is_finite() && det.abs() > 0.0) {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c(j, i) / det;
        }
    }
    Some(inv)
}

/// The rows of the rotation matrix of `q` (body -> earth): row 2 is the
/// earth's down axis seen in the body frame.
#[inline]
fn rotation_rows(q: &UnitQuaternion<f64>) -> [[f64; 3]; 3] {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn finite3(v: &Vector3<f64>) -> bool {
    v.x.is_finite() && v.y.is_finite() && v.z.is_finite()
}

/// The field's norm and dip, for disturbance judgement.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FieldShape {
    norm_ut: f64,
    dip_rad: f64,
}

/// What to do with one magnetometer sample.
#[derive(Debug, Clone, Copy, PartialEq)]
enum MagUse {
    /// Correct the heading, with this factor on the gain.
    Correct(f64),
    /// Hold the heading on the gyro.
    Hold,
}

/// The magnetic disturbance detector: a reference norm and dip, a candidate
/// for a new reference, and the time held so far.
#[derive(Debug, Clone, Copy)]
struct Disturbance {
    current: Option<FieldShape>,
    reference: Option<FieldShape>,
    candidate: Option<FieldShape>,
    candidate_time_s: f64,
    undisturbed_time_s: f64,
    reject_time_s: f64,
    disturbed: bool,
}

impl Disturbance {
    fn new() -> Self {
        Disturbance {
            current: None,
            reference: None,
            candidate: None,
            candidate_time_s: 0.0,
            undisturbed_time_s: 0.0,
            reject_time_s: 0.0,
            disturbed: false,
        }
    }

    fn departs(p: &AttitudeParams, a: FieldShape, b: FieldShape) -> bool {
        (a.norm_ut - b.norm_ut).abs() > p.mag_norm_threshold * b.norm_ut
            || (a.dip_rad - b.dip_rad).abs() > p.mag_dip_threshold_deg.to_radians()
    }

    fn judge(&mut self, p: &AttitudeParams, raw: FieldShape, dt_s: f64, rate_dps: f64) -> MagUse {
        let cur = match self.current {
            None => raw,
            Some(c) => {
                let k = alpha(dt_s, p.mag_current_tau_s);
                FieldShape {
                    norm_ut: c.norm_ut + k * (raw.norm_ut - c.norm_ut),
                    dip_rad: c.dip_rad + k * (raw.dip_rad - c.dip_rad),
                }
            }
        };
        self.current = Some(cur);
        if !p.mag_disturbance_rejection {
            return MagUse::Correct(1.0);
        }
        // The candidate for a new reference: restarted when the field moves
        // away from it, timed while it stays (while turning, once a
        // reference exists).
        match self.candidate {
            Some(c) if !Self::departs(p, cur, c) => {
                let k = alpha(dt_s, p.mag_ref_tau_s);
                self.candidate = Some(FieldShape {
                    norm_ut: c.norm_ut + k * (cur.norm_ut - c.norm_ut),
                    dip_rad: c.dip_rad + k * (cur.dip_rad - c.dip_rad),
                });
                if self.reference.is_none() || rate_dps >= p.mag_new_min_gyro_dps {
                    self.candidate_time_s += dt_s;
                }
            }
            _ => {
                self.candidate = Some(cur);
                self.candidate_time_s = 0.0;
            }
        }
        let Some(r) = self.reference else {
            if self.candidate_time_s >= p.mag_new_first_time_s {
                self.reference = self.candidate;
            }
            return MagUse::Correct(1.0);
        };
        if !Self::departs(p, cur, r) {
            self.undisturbed_time_s += dt_s;
            let k = alpha(dt_s, p.mag_ref_tau_s);
            self.reference = Some(FieldShape {
                norm_ut: r.norm_ut + k * (cur.norm_ut - r.norm_ut),
                dip_rad: r.dip_rad + k * (cur.dip_rad - r.dip_rad),
            });
            if self.disturbed && self.undisturbed_time_s < p.mag_min_undisturbed_time_s {
                self.reject_time_s += dt_s;
                return MagUse::Hold;
            }
            self.disturbed = false;
            if self.reject_time_s > 0.0 {
                self.reject_time_s = (self.reject_time_s - p.mag_rejection_factor * dt_s).max(0.0);
                return MagUse::Correct(p.mag_rejection_factor);
            }
            return MagUse::Correct(1.0);
        }
        self.disturbed = true;
        self.undisturbed_time_s = 0.0;
        self.reject_time_s += dt_s;
        let new_field = self.candidate_time_s >= p.mag_new_time_s;
        if new_field || self.reject_time_s > p.mag_max_rejection_time_s {
            // The field has changed for good (or for longer than the gyro
            // can hold): it becomes the reference.
            self.reference = if new_field { self.candidate } else { Some(cur) };
            self.disturbed = false;
            self.reject_time_s = 0.0;
            return MagUse::Correct(1.0);
        }
        MagUse::Hold
    }
}

/// The gyro-aided attitude filter. Feed it with `handle_gyro`,
/// `handle_accel` (or `handle_tilt`) and `handle_mag`, each with the time of
/// the sample; read it with `estimate`.
#[derive(Debug, Clone)]
pub struct AttitudeFilter {
    p: AttitudeParams,
    // Strapdown: body -> almost-inertial frame I.
    q_gyr: UnitQuaternion<f64>,
    last_gyro_t_s: Option<f64>,
    rate_dps: f64,
    // Tilt: I -> E6, and the low-pass of the specific force in I.
    q_acc: UnitQuaternion<f64>,
    acc_lp: Butter2<3>,
    // The linear acceleration the tilt low-pass lets through: the measured
    // specific force less its low-pass (in I), passed through the same
    // low-pass, and the mean square of its part across gravity over
    // `tau_acc_s`, rad^2 of tilt.
    lin_lp: Butter2<3>,
    tilt_lin_var: f64,
    // The field's horizontal direction in I (unit), from the last magnetometer
    // sample: a tilt error only turns the heading when it tilts the vertical
    // across this direction.
    field_dir_i: Option<Vector3<f64>>,
    last_acc_t_s: Option<f64>,
    last_acc_input_t_s: Option<f64>,
    tilt_initialised: bool,
    accel_rejected: bool,
    accel_dynamic: bool,
    // The electrolytic tilt sensor's lag model: our own predicted specific
    // force direction in the body frame, lagged as the sensor lags.
    /// (lagged direction, time it was advanced to).
    tilt_lag_body: Option<(Vector3<f64>, f64)>,
    // Bias: estimate (body, rad/s), covariance, and the low-passed rotation
    // and rotated bias its motion update needs.
    bias: Vector3<f64>,
    /// Covariance of the bias estimate, (rad/s)^2, symmetric.
    bias_p: [[f64; 3]; 3],
    r_lp: Butter2<6>,
    rb_lp: Butter2<2>,
    // Rest detection.
    rest_gyro_lp: Option<Vector3<f64>>,
    rest_acc_lp: Option<Vector3<f64>>,
    rest_gyro_since_s: Option<f64>,
    // The gyro low-pass when the rest conditions began (rad/s).
    rest_gyro_anchor: Option<Vector3<f64>>,
    // The bias has been estimated at rest since the last reinitialisation.
    rest_seen: bool,
    rest_acc_since_s: Option<f64>,
    rest: bool,
    // Heading.
    delta_rad: f64,
    heading_updates: f64,
    last_mag_t_s: Option<f64>,
    mag_dt_s: f64,
    gyro_hold: bool,
    disturbance: Disturbance,
    // Heading uncertainty: variance of the heading's departure from the
    // field's (rad^2) and its covariance with the vertical bias error.
    var_heading: f64,
    cov_heading_bias: f64,
    // The heading innovation smoothed over a second (white noise removed),
    // and the mean of its square over `tau_mag_s`: how far the field and the
    // gyro disagree beyond the sensor's noise.
    innovation_rad: f64,
    innovation_var: f64,
    stats: AttitudeStats,
}

impl Default for AttitudeFilter {
    fn default() -> Self {
        AttitudeFilter::new(AttitudeParams::default())
    }
}

impl AttitudeFilter {
    /// A filter with these parameters; check them first with
    /// [`AttitudeParams::problems`] (out-of-range values give a filter
    /// that may publish nonsense, though it never panics).
    pub fn new(params: AttitudeParams) -> Self {
        let s0 = params.bias_sigma_init_dps.to_radians();
        AttitudeFilter {
            p: params,
            q_gyr: UnitQuaternion::identity(),
            last_gyro_t_s: None,
            rate_dps: 0.0,
            q_acc: UnitQuaternion::identity(),
            acc_lp: Butter2::new(params.tau_acc_s),
            lin_lp: Butter2::new(params.tau_acc_s),
            tilt_lin_var: 0.0,
            field_dir_i: None,
            last_acc_t_s: None,
            last_acc_input_t_s: None,
            tilt_initialised: false,
            accel_rejected: false,
            accel_dynamic: false,
            tilt_lag_body: None,
            bias: Vector3::zeros(),
            bias_p: diag3(s0 * s0),
            r_lp: Butter2::new(params.tau_acc_s),
            rb_lp: Butter2::new(params.tau_acc_s),
            rest_gyro_lp: None,
            rest_acc_lp: None,
            rest_gyro_since_s: None,
            rest_gyro_anchor: None,
            rest_seen: false,
            rest_acc_since_s: None,
            rest: false,
            delta_rad: 0.0,
            heading_updates: 0.0,
            last_mag_t_s: None,
            mag_dt_s: 0.0,
            gyro_hold: false,
            disturbance: Disturbance::new(),
            var_heading: VAR_UNKNOWN_HEADING,
            cov_heading_bias: 0.0,
            innovation_rad: 0.0,
            innovation_var: 0.0,
            stats: AttitudeStats::default(),
        }
    }

    /// The gyro bias estimate, body frame, deg/s (what `estimate()` reports,
    /// without building the rest of the estimate).
    pub fn gyro_bias_dps(&self) -> Vector3<f64> {
        self.bias.map(f64::to_degrees)
    }

    /// Takes a new calibration's fit residual, uT (`calibration_residual_ut`;
    /// a figure that is not finite and non-negative counts as none).
    pub fn set_calibration_residual_ut(&mut self, residual_ut: f64) {
        self.p.calibration_residual_ut = if residual_ut.is_finite() && residual_ut >= 0.0 {
            residual_ut
        } else {
            0.0
        };
    }

    pub fn params(&self) -> &AttitudeParams {
        &self.p
    }

    pub fn stats(&self) -> AttitudeStats {
        self.stats
    }

    /// The tilt-corrected attitude without the heading correction (body -> E6).
    fn q6(&self) -> UnitQuaternion<f64> {
        self.q_acc * self.q_gyr
    }

    /// The full attitude, body -> NED.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.delta_rad) * self.q6()
    }

    /// Restarts tilt and heading from the next samples (after a gap or time
    /// going backwards); the bias estimate and the field reference are kept.
    fn reinit(&mut self) {
        self.stats.reinits += 1;
        self.tilt_initialised = false;
        self.innovation_rad = 0.0;
        self.innovation_var = 0.0;
        self.acc_lp.reset();
        self.lin_lp.reset();
        self.tilt_lin_var = 0.0;
        self.field_dir_i = None;
        self.r_lp.reset();
        self.rb_lp.reset();
        self.last_acc_t_s = None;
        self.last_acc_input_t_s = None;
        self.tilt_lag_body = None;
        self.heading_updates = 0.0;
        self.last_mag_t_s = None;
        self.var_heading = VAR_UNKNOWN_HEADING;
        self.cov_heading_bias = 0.0;
        self.rest_gyro_lp = None;
        self.rest_acc_lp = None;
        self.rest_gyro_since_s = None;
        self.rest_gyro_anchor = None;
        self.rest_seen = false;
        self.rest_acc_since_s = None;
        self.rest = false;
        self.last_gyro_t_s = None;
    }

    /// Checks a sample time against the last one of the same stream:
    /// `Some(dt)` to use the sample, `None` to skip it. Time going back or a
    /// gap beyond `max_gap_s` (on the gyro stream, which carries the
    /// attitude's continuity) reinitialises and yields `Some(0.0)`.
    fn step(&mut self, last: Option<f64>, now_s: f64, gap_reinits: bool) -> Option<f64> {
        let Some(t0) = last else {
            return Some(0.0);
        };
        let dt = now_s - t0;
        if dt == 0.0 {
            return None;
        }
        if dt < 0.0 || (gap_reinits && dt > self.p.max_gap_s) {
            self.reinit();
            return Some(0.0);
        }
        Some(dt)
    }

    /// One gyro sample: angular rate in the body frame, deg/s, measured over
    /// the interval that ends at `now_s`.
    pub fn handle_gyro(&mut self, rate_dps: Vector3<f64>, now_s: f64) {
        if !now_s.is_finite() || !finite3(&rate_dps) || rate_dps.norm() > MAX_GYRO_DPS {
            self.stats.gyro_skipped += 1;
            return;
        }
        let Some(dt) = self.step(self.last_gyro_t_s, now_s, true) else {
            self.stats.gyro_skipped += 1;
            return;
        };
        self.last_gyro_t_s = Some(now_s);
        let raw = rate_dps.map(f64::to_radians);
        self.update_rest_gyro(&raw, dt, now_s);
        let omega = raw - self.bias;
        self.rate_dps = omega.norm().to_degrees();
        if dt <= 0.0 {
            return;
        }
        self.predict_heading_variance(dt);
        self.q_gyr *= UnitQuaternion::from_scaled_axis(omega * dt);
        self.q_gyr.renormalize_fast();
        self.predict_bias(dt);
        if self.rest && self.p.rest_bias_estimation {
            if let Some(lp) = self.rest_gyro_lp {
                self.update_bias_at_rest(&lp, dt);
            }
        }
        self.advance_tilt_lag(now_s);
    }

    fn update_rest_gyro(&mut self, raw: &Vector3<f64>, dt: f64, now_s: f64) {
        let lp = match self.rest_gyro_lp {
            None => *raw,
            Some(lp) => lp + alpha(dt, self.p.rest_filter_tau_s) * (raw - lp),
        };
        self.rest_gyro_lp = Some(lp);
        let th = self.p.rest_gyro_threshold_dps.to_radians();
        let quiet = lp.norm() < th && (raw - lp).norm() < th;
        let steady_th = self.p.rest_gyro_steady_dps.to_radians();
        let steady = self
            .rest_gyro_anchor
            .is_none_or(|a| (lp - a).norm() < steady_th);
        (self.rest_gyro_since_s, self.rest_gyro_anchor) = match (quiet, steady) {
            (false, _) => (None, None),
            // Quiet but moving on: the rest conditions begin again here.
            (true, false) => (Some(now_s), Some(lp)),
            (true, true) => (
                self.rest_gyro_since_s.or(Some(now_s)),
                self.rest_gyro_anchor.or(Some(lp)),
            ),
        };
        self.update_rest(now_s);
    }

    fn update_rest(&mut self, now_s: f64) {
        self.rest = match (self.rest_gyro_since_s, self.rest_acc_since_s) {
            (Some(g), Some(a)) => now_s - g.max(a) >= self.p.rest_min_time_s,
            _ => false,
        };
        self.rest_seen |= self.rest && self.p.rest_bias_estimation;
    }

    fn predict_bias(&mut self, dt: f64) {
        let sm = self.p.bias_sigma_motion_dps.to_radians();
        let q = sm * sm / self.p.bias_forgetting_time_s.max(1e-3) * dt;
        let cap = self.p.bias_sigma_init_dps.to_radians().powi(2);
        for (i, row) in self.bias_p.iter_mut().enumerate() {
            row[i] = (row[i] + q).min(cap);
        }
    }

    fn clip_bias(&mut self) {
        let c = self.p.bias_clip_dps.to_radians();
        self.bias = self.bias.map(|b| b.clamp(-c, c));
    }

    /// The rest update: the low-passed gyro measures the bias directly
    /// (`H = I`).
    // Matrix loops index several arrays by row and column, as the algebra reads.
    #[allow(clippy::needless_range_loop)]
    fn update_bias_at_rest(&mut self, gyro_lp: &Vector3<f64>, dt: f64) {
        let s = self.p.bias_sigma_rest_dps.to_radians();
        let r = s * s * self.p.rest_filter_tau_s / dt;
        let mut sm = self.bias_p;
        for (i, row) in sm.iter_mut().enumerate() {
            row[i] += r;
        }
        let Some(s_inv) = inverse3(&sm) else {
            return;
        };
        let k = mul3(&self.bias_p, &s_inv);
        let nu = [
            gyro_lp.x - self.bias.x,
            gyro_lp.y - self.bias.y,
            gyro_lp.z - self.bias.z,
        ];
        let mut nb = self.bias;
        for i in 0..3 {
            nb[i] += k[i][0] * nu[0] + k[i][1] * nu[1] + k[i][2] * nu[2];
        }
        if finite3(&nb) {
            self.bias = nb;
            // P <- P - K P (K P is symmetric for H = I).
            let kp = mul3(&k, &self.bias_p);
            for i in 0..3 {
                for j in 0..3 {
                    self.bias_p[i][j] -= 0.5 * (kp[i][j] + kp[j][i]);
                }
            }
            self.clip_bias();
        }
    }

    fn predict_heading_variance(&mut self, dt: f64) {
        // The heading drifts with the bias error's component about the
        // earth vertical, u . db with u the vertical in the body frame.
        let u = rotation_rows(&self.q6())[2];
        let var_bv = quadratic3(&self.bias_p, &u).max(0.0);
        let arw = self.p.gyro_noise_dps_per_sqrt_hz.to_radians();
        self.var_heading += 2.0 * self.cov_heading_bias * dt + var_bv * dt * dt + arw * arw * dt;
        self.cov_heading_bias += var_bv * dt;
        let lim = (self.var_heading * var_bv).sqrt();
        self.cov_heading_bias = self.cov_heading_bias.clamp(-lim, lim);
        self.var_heading = self.var_heading.min(VAR_UNKNOWN_HEADING);
    }

    /// Advances the tilt sensor's lag model to `now_s` (from the gyro
    /// stream, and from the tilt stream itself when there is no gyro).
    fn advance_tilt_lag(&mut self, now_s: f64) {
        if let Some((lag, t0)) = self.tilt_lag_body {
            if now_s > t0 {
                let now = self.predicted_up_body();
                let k = alpha(now_s - t0, self.p.tilt_sensor_tau_s);
                self.tilt_lag_body = Some((lag + k * (now - lag), now_s));
            }
        }
    }

    /// Unit specific force direction our attitude predicts in the body frame.
    fn predicted_up_body(&self) -> Vector3<f64> {
        self.q6().inverse_transform_vector(&-Vector3::z())
    }

    /// One accelerometer sample: specific force in the body frame, m/s^2
    /// (+1 g on the axis pointing up at rest: level, it reads (0, 0, -g)).
    pub fn handle_accel(&mut self, accel_mps2: Vector3<f64>, now_s: f64) {
        let n = accel_mps2.norm();
        if !now_s.is_finite()
            || !finite3(&accel_mps2)
            || !(MIN_ACCEL_MPS2..=MAX_ACCEL_MPS2).contains(&n)
        {
            self.stats.accel_skipped += 1;
            return;
        }
        let off_g = (n - self.p.gravity_mps2).abs();
        self.accel_rejected = off_g > self.p.accel_gate_mps2;
        self.accel_dynamic = off_g > self.p.accel_dynamic_mps2;
        if !self.gravity_sample(accel_mps2, now_s, self.accel_rejected) {
            self.stats.accel_skipped += 1;
        }
    }

    /// One electrolytic tilt sensor sample: Euler pitch (+ bow up) and roll
    /// (+ starboard down) as the sensor reads them, degrees, lagged by its
    /// first-order time constant `tilt_sensor_tau_s`. The lag is not
    /// inverted (that would amplify noise): our own predicted attitude is
    /// lagged alike, and the difference between the predicted and the
    /// lagged prediction is added back to the reading.
    pub fn handle_tilt(&mut self, pitch_deg: f64, roll_deg: f64, now_s: f64) {
        if !now_s.is_finite()
            || !pitch_deg.is_finite()
            || !roll_deg.is_finite()
            || pitch_deg.abs() > 90.0
            || roll_deg.abs() > 180.0
        {
            self.stats.tilt_skipped += 1;
            return;
        }
        let (sp, cp) = pitch_deg.to_radians().sin_cos();
        let (sr, cr) = roll_deg.to_radians().sin_cos();
        let measured = Vector3::new(sp, -cp * sr, -cp * cr);
        self.advance_tilt_lag(now_s);
        let correction = match (self.tilt_initialised, self.tilt_lag_body) {
            (true, Some((lag, _))) => self.predicted_up_body() - lag,
            _ => Vector3::zeros(),
        };
        let f = (measured + correction) * self.p.gravity_mps2;
        self.accel_rejected = false;
        self.accel_dynamic = false;
        if self.gravity_sample(f, now_s, false) {
            if self.tilt_lag_body.is_none() {
                self.tilt_lag_body = Some((measured, now_s));
            }
        } else {
            self.stats.tilt_skipped += 1;
        }
    }

    /// The tilt step shared by the accelerometer and the tilt sensor.
    /// Returns false when the sample was skipped for its time stamp.
    fn gravity_sample(&mut self, f_body: Vector3<f64>, now_s: f64, rejected: bool) -> bool {
        let Some(gap) = self.step(self.last_acc_input_t_s, now_s, false) else {
            return false;
        };
        self.last_acc_input_t_s = Some(now_s);
        self.update_rest_accel(&f_body, gap, now_s);
        if rejected {
            return true;
        }
        let dt = match self.last_acc_t_s {
            Some(t0) if self.tilt_initialised => now_s - t0,
            _ => 0.0,
        };
        self.last_acc_t_s = Some(now_s);
        let a_i = self.q_gyr * f_body;
        let lp = self.acc_lp.filter(&[a_i.x, a_i.y, a_i.z], dt);
        self.update_tilt_lin_var(&a_i, &lp, dt);
        let a_e = self.q_acc * Vector3::new(lp[0], lp[1], lp[2]);
        let Some(dir) = a_e.try_normalize(1e-12) else {
            return true;
        };
        let up = -Vector3::z();
        let corr = UnitQuaternion::rotation_between(&dir, &up)
            .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI));
        let was_averaging = !self.tilt_initialised || self.acc_lp.averaging;
        self.q_acc = corr * self.q_acc;
        self.q_acc.renormalize_fast();
        self.tilt_initialised = true;
        // Only the two horizontal rows of R (body -> E6) carry bias
        // information; they and R b are low-passed like the acceleration.
        let [r0, r1, _] = rotation_rows(&self.q6());
        let b = [self.bias.x, self.bias.y, self.bias.z];
        let r_arr = [r0[0], r0[1], r0[2], r1[0], r1[1], r1[2]];
        let rb = [dot3(&r0, &b), dot3(&r1, &b)];
        let r_lp = self.r_lp.filter(&r_arr, dt);
        let rb_lp = self.rb_lp.filter(&rb, dt);
        if self.p.motion_bias_estimation && !self.rest && !was_averaging && dt > 0.0 {
            let w_corr = corr.scaled_axis() / dt;
            let h = [[r_lp[0], r_lp[1], r_lp[2]], [r_lp[3], r_lp[4], r_lp[5]]];
            let y = [rb_lp[0] - w_corr.x, rb_lp[1] - w_corr.y];
            self.update_bias_in_motion(&h, &y, dt);
        }
        true
    }

    /// The tilt error linear accelerations leave: the low-pass output is
    /// gravity plus the part of the linear acceleration it passes. That part
    /// is estimated by passing the measured linear acceleration (specific
    /// force less the low-pass output) through the same low-pass; its
    /// component across gravity, over g, is a tilt error whose mean square
    /// is kept. A platform at rest or moving smoothly adds nothing; shaking,
    /// tapping and a seaway's surge add what they would leave in the tilt.
    fn update_tilt_lin_var(&mut self, a_i: &Vector3<f64>, lp: &[f64; 3], dt: f64) {
        let g = Vector3::new(lp[0], lp[1], lp[2]);
        let Some(up) = g.try_normalize(1e-9) else {
            return;
        };
        let r = a_i - g;
        let passed = self.lin_lp.filter(&[r.x, r.y, r.z], dt);
        if dt <= 0.0 || self.acc_lp.averaging {
            return;
        }
        let p = Vector3::new(passed[0], passed[1], passed[2]);
        let horizontal = p - up * p.dot(&up);
        // Only the part across the field's horizontal direction tilts the
        // vertical about it and so turns the heading; with no field yet,
        // half the mean square (the two horizontal axes alike).
        let across_sq = match self
            .field_dir_i
            .and_then(|h| up.cross(&h).try_normalize(1e-9))
        {
            Some(side) => horizontal.dot(&side).powi(2),
            None => 0.5 * horizontal.norm_squared(),
        } / g.norm_squared();
        if across_sq.is_finite() {
            let k = alpha(dt, self.p.tau_acc_s);
            self.tilt_lin_var += k * (across_sq - self.tilt_lin_var);
        }
    }

    fn update_rest_accel(&mut self, f: &Vector3<f64>, dt: f64, now_s: f64) {
        let lp = match self.rest_acc_lp {
            None => *f,
            Some(lp) => lp + alpha(dt, self.p.rest_filter_tau_s) * (f - lp),
        };
        self.rest_acc_lp = Some(lp);
        let quiet = (f - lp).norm() < self.p.rest_accel_threshold_mps2;
        self.rest_acc_since_s = match (quiet, self.rest_acc_since_s) {
            (false, _) => None,
            (true, None) => Some(now_s),
            (true, Some(t)) => Some(t),
        };
        self.update_rest(now_s);
    }

    /// The motion bias update: the tilt correction's rate is, through the
    /// low-pass, the drift the bias error causes in the earth frame,
    /// `w_corr = -LP(R db)`; with `y = LP(R b_est) - w_corr = LP(R) b_true`
    /// its horizontal rows measure the bias.
    // Matrix loops index several arrays by row and column, as the algebra reads.
    #[allow(clippy::needless_range_loop)]
    fn update_bias_in_motion(&mut self, h: &[[f64; 3]; 2], y: &[f64; 2], dt: f64) {
        let b = [self.bias.x, self.bias.y, self.bias.z];
        let nu = [y[0] - dot3(&h[0], &b), y[1] - dot3(&h[1], &b)];
        let s = self.p.bias_sigma_motion_dps.to_radians();
        let r = s * s * self.p.tau_acc_s / dt;
        // P H^T (3x2) and S = H P H^T + r I (2x2).
        let mut pht = [[0.0; 2]; 3];
        for (i, row) in pht.iter_mut().enumerate() {
            row[0] = dot3(&self.bias_p[i], &h[0]);
            row[1] = dot3(&self.bias_p[i], &h[1]);
        }
        let s00 = h[0][0] * pht[0][0] + h[0][1] * pht[1][0] + h[0][2] * pht[2][0] + r;
        let s01 = h[0][0] * pht[0][1] + h[0][1] * pht[1][1] + h[0][2] * pht[2][1];
        let s11 = h[1][0] * pht[0][1] + h[1][1] * pht[1][1] + h[1][2] * pht[2][1] + r;
        let det = s00 * s11 - s01 * s01;
        if !(det.is_finite() && det > 0.0) {
            return;
        }
        let (i00, i01, i11) = (s11 / det, -s01 / det, s00 / det);
        // K = P H^T S^-1 (3x2).
        let mut k = [[0.0; 2]; 3];
        for (ki, p) in k.iter_mut().zip(pht.iter()) {
            ki[0] = p[0] * i00 + p[1] * i01;
            ki[1] = p[0] * i01 + p[1] * i11;
        }
        let mut nb = self.bias;
        for i in 0..3 {
            nb[i] += k[i][0] * nu[0] + k[i][1] * nu[1];
        }
        if finite3(&nb) {
            self.bias = nb;
            // P <- P - K (P H^T)^T, symmetrised.
            for i in 0..3 {
                for j in 0..3 {
                    let kp_ij = k[i][0] * pht[j][0] + k[i][1] * pht[j][1];
                    let kp_ji = k[j][0] * pht[i][0] + k[j][1] * pht[i][1];
                    self.bias_p[i][j] -= 0.5 * (kp_ij + kp_ji);
                }
            }
            self.clip_bias();
        }
    }

    /// One magnetometer sample: the field in the body frame, uT, already
    /// corrected for hard and soft iron.
    pub fn handle_mag(&mut self, field_ut: Vector3<f64>, now_s: f64) {
        let n = field_ut.norm();
        if !now_s.is_finite() || !finite3(&field_ut) || !(MIN_FIELD_UT..=MAX_FIELD_UT).contains(&n)
        {
            self.stats.mag_skipped += 1;
            return;
        }
        let dt = match self.last_mag_t_s {
            None => 0.0,
            Some(t0) if now_s == t0 => {
                self.stats.mag_skipped += 1;
                return;
            }
            Some(t0) if now_s < t0 => {
                self.reinit();
                0.0
            }
            Some(t0) => now_s - t0,
        };
        self.last_mag_t_s = Some(now_s);
        if dt > 0.0 {
            self.mag_dt_s = dt;
        }
        if !self.tilt_initialised {
            return;
        }
        let m_i = self.q_gyr * field_ut;
        self.field_dir_i = Vector3::new(m_i.x, m_i.y, 0.0).try_normalize(1e-9);
        let m_e = self.q6() * field_ut;
        let shape = FieldShape {
            norm_ut: n,
            dip_rad: (m_e.z / n).clamp(-1.0, 1.0).asin(),
        };
        let use_it = if self.heading_updates == 0.0 {
            // No heading yet: take it, whatever the field.
            // (The detector still learns the field from it.)
            self.disturbance.judge(&self.p, shape, dt, self.rate_dps);
            MagUse::Correct(1.0)
        } else {
            self.disturbance.judge(&self.p, shape, dt, self.rate_dps)
        };
        let factor = match use_it {
            MagUse::Hold => {
                self.gyro_hold = true;
                return;
            }
            MagUse::Correct(f) => f,
        };
        self.gyro_hold = false;
        let horizontal = m_e.x.hypot(m_e.y);
        if horizontal < 1e-3 * n {
            return; // field vertical: no heading information
        }
        // The field's direction in E9 should be north: rotate by its error.
        let err = wrap_pi(m_e.y.atan2(m_e.x) + self.delta_rad);
        self.heading_updates += 1.0;
        let k_base = (alpha(self.mag_dt_s, self.p.tau_mag_s) * factor).min(1.0);
        let k = k_base.max(1.0 / self.heading_updates);
        self.delta_rad = wrap_pi(self.delta_rad - k * err);
        if self.p.heading_bias_estimation && k_base >= 1.0 / self.heading_updates {
            self.update_vertical_bias(k * err);
        }
        let white = self.p.mag_noise_ut / horizontal;
        self.var_heading = (1.0 - k).powi(2) * self.var_heading + k * k * white * white;
        self.cov_heading_bias *= 1.0 - k;
        if self.heading_updates > 1.0 {
            let a = alpha(self.mag_dt_s, INNOVATION_SMOOTHING_S);
            self.innovation_rad += a * (err - self.innovation_rad);
            let b = alpha(self.mag_dt_s, self.p.tau_mag_s);
            self.innovation_var += b * (self.innovation_rad.powi(2) - self.innovation_var);
        }
    }

    /// The integral half of the heading correction: a steady correction
    /// `c` per magnetometer sample is a gyro bias about the vertical of `c`
    /// per sample interval, so the bias moves along the body's vertical by
    /// `c / tau_i` per sample. With the proportional gain `1 / tau_mag` the
    /// loop is `s^2 + s / tau + 1 / (tau tau_i) = 0`, critically damped at
    /// `tau_i = 4 tau` and slower beyond (`heading_bias_tau_s`); either way
    /// a constant bias leaves the heading entirely instead of leaving bias
    /// times `tau_mag`. Until the bias has been measured at rest, and for
    /// the first `heading_bias_tau_s` of heading, the loop runs critically
    /// damped: a boat that never rests starts with the whole turn-on bias.
    fn update_vertical_bias(&mut self, correction_rad: f64) {
        let slow = self.p.heading_bias_tau_s.max(4.0 * self.p.tau_mag_s);
        let heading_time_s = self.heading_updates * self.mag_dt_s;
        let tau_i = if self.rest_seen || heading_time_s >= slow {
            slow
        } else {
            4.0 * self.p.tau_mag_s
        };
        let up_body = self.quaternion().inverse() * Vector3::z();
        let step = up_body * (correction_rad / tau_i);
        if finite3(&step) {
            self.bias += step;
            self.clip_bias();
        }
        self.vertical_bias_information(&up_body, tau_i);
    }

    /// What the integral term tells of the vertical bias: its error decays
    /// as the loop's slow mode, with a time constant of about `tau_i -
    /// tau_mag` (27 s critically damped, 111 s at 120 s), down to the
    /// heading's systematic error over `tau_i`. The variance along the
    /// body's vertical `u` follows that decay, through a Kalman-form update
    /// along `u` (`P -= P u u' P / (u' P u + r)`, with `r` chosen to give
    /// the decayed variance, which keeps P positive). Without it a vehicle
    /// that never rests keeps the initial 0.5 deg/s and a heading sigma of
    /// degrees.
    fn vertical_bias_information(&mut self, u: &Vector3<f64>, tau_i: f64) {
        let u = [u.x, u.y, u.z];
        let pv = quadratic3(&self.bias_p, &u);
        let floor = self.systematic_heading_var() / (tau_i * tau_i);
        let tau_b = (tau_i - self.p.tau_mag_s).max(self.p.tau_mag_s);
        let decay = (1.0 - (self.mag_dt_s / tau_b).min(1.0)).powi(2);
        let target = floor + (pv - floor) * decay;
        if !(pv.is_finite() && target.is_finite() && target > 0.0 && target < pv) {
            return;
        }
        let r = pv * target / (pv - target);
        let pu: [f64; 3] =
            std::array::from_fn(|i| (0..3).map(|j| self.bias_p[i][j] * u[j]).sum::<f64>());
        let s = pv + r;
        for (i, row) in self.bias_p.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v -= pu[i] * pu[j] / s;
            }
        }
    }

    /// The systematic part of the heading uncertainty: the field direction's
    /// error divided by cos(dip), the tilt error about the field's
    /// horizontal direction (half the variance of the residual
    /// `tilt_sigma_deg`, and what linear accelerations across the field
    /// leave) times tan(dip).
    fn systematic_heading_var(&self) -> f64 {
        let shape = self.disturbance.reference.or(self.disturbance.current);
        let dip = shape
            .map_or(60f64.to_radians(), |f| f.dip_rad)
            .abs()
            .min(85f64.to_radians());
        let from_fit = match shape {
            Some(f) if f.norm_ut > 0.0 => self.p.calibration_residual_ut / f.norm_ut,
            _ => 0.0,
        };
        let d = self.p.mag_direction_sigma_deg.to_radians().max(from_fit) / dip.cos();
        // `tilt_sigma_deg` is an inclination (two axes alike): half its
        // variance lies about the field's horizontal direction.
        let t = self.p.tilt_sigma_deg.to_radians();
        d * d + (0.5 * t * t + self.tilt_lin_var) * dip.tan().powi(2)
    }

    /// The estimate as it stands.
    pub fn estimate(&self) -> AttitudeEstimate {
        let q = self.quaternion();
        let (roll, pitch, yaw) = q.euler_angles();
        let heading_var = if self.heading_updates > 0.0 {
            self.var_heading + self.systematic_heading_var() + 0.5 * self.innovation_var
        } else {
            VAR_UNKNOWN_HEADING
        };
        let bias_sigma = Vector3::new(
            self.bias_p[0][0].max(0.0).sqrt(),
            self.bias_p[1][1].max(0.0).sqrt(),
            self.bias_p[2][2].max(0.0).sqrt(),
        );
        AttitudeEstimate {
            quaternion: q,
            heading_deg: wrap360(yaw.to_degrees()),
            pitch_deg: pitch.to_degrees(),
            roll_deg: roll.to_degrees(),
            heading_sigma_deg: heading_var.sqrt().to_degrees().min(180.0),
            gyro_bias_dps: self.bias.map(f64::to_degrees),
            gyro_bias_sigma_dps: bias_sigma.map(f64::to_degrees),
            flags: AttitudeFlags {
                tilt_initialised: self.tilt_initialised,
                heading_initialised: self.heading_updates > 0.0,
                rest: self.rest,
                mag_disturbed: self.disturbance.disturbed,
                gyro_hold: self.gyro_hold,
                accel_rejected: self.accel_rejected,
                accel_dynamic: self.accel_dynamic,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const G: f64 = STANDARD_GRAVITY;
    /// A field of 44 uT with a dip of 65 degrees (as in BROAD's lab), NED.
    fn field_ned() -> Vector3<f64> {
        let dip = 65f64.to_radians();
        Vector3::new(dip.cos(), 0.0, dip.sin()) * 44.0
    }

    fn q_from_euler_deg(h: f64, p: f64, r: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), h.to_radians())
    }

    /// Body-frame accelerometer and magnetometer readings at attitude `q`
    /// (body -> NED) with a linear acceleration `a_ned`.
    fn readings(q: &UnitQuaternion<f64>, a_ned: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let f = q.inverse_transform_vector(&(a_ned - Vector3::new(0.0, 0.0, G)));
        let m = q.inverse_transform_vector(&field_ned());
        (f, m)
    }

    fn angle_deg(a: f64, b: f64) -> f64 {
        (a - b + 180.0).rem_euclid(360.0) - 180.0
    }

    /// Feeds `seconds` of a static attitude at `rate_hz`, from `t0`.
    fn run_static(
        f: &mut AttitudeFilter,
        q: &UnitQuaternion<f64>,
        t0: f64,
        seconds: f64,
        rate_hz: f64,
    ) -> f64 {
        let n = (seconds * rate_hz).round() as usize;
        let (acc, mag) = readings(q, Vector3::zeros());
        let mut t = t0;
        for i in 0..n {
            t = t0 + i as f64 / rate_hz;
            f.handle_gyro(Vector3::zeros(), t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
        }
        t
    }

    #[test]
    fn static_attitudes_give_exact_euler() {
        for (h, p, r) in [
            (0.0, 0.0, 0.0),
            (30.0, 10.0, -20.0),
            (359.5, -45.0, 170.0),
            (200.0, 80.0, 5.0),
            (90.0, 0.0, 90.0),
            (271.25, -12.5, -179.0),
        ] {
            let mut f = AttitudeFilter::default();
            run_static(&mut f, &q_from_euler_deg(h, p, r), 0.0, 2.0, 100.0);
            let e = f.estimate();
            assert!(
                angle_deg(e.heading_deg, h).abs() < 1e-9,
                "{h} {p} {r}: heading {}",
                e.heading_deg
            );
            assert!(
                (e.pitch_deg - p).abs() < 1e-9,
                "{h} {p} {r}: pitch {}",
                e.pitch_deg
            );
            assert!(
                angle_deg(e.roll_deg, r).abs() < 1e-9,
                "{h} {p} {r}: roll {}",
                e.roll_deg
            );
            assert!((0.0..360.0).contains(&e.heading_deg));
            assert!(e.flags.tilt_initialised && e.flags.heading_initialised);
            assert!(!e.flags.gyro_hold && !e.flags.mag_disturbed);
        }
    }

    #[test]
    fn constant_rotation_rate_integrates_to_the_exact_angle() {
        // 30 deg/s about the axis (3, -4, 12)/13 for 10 s: 300 degrees.
        let axis = Vector3::new(3.0, -4.0, 12.0) / 13.0;
        let mut f = AttitudeFilter::default();
        for i in 0..=2000 {
            f.handle_gyro(axis * 30.0, i as f64 * 0.005);
        }
        let expected = UnitQuaternion::from_scaled_axis(axis * 300f64.to_radians());
        let q = f.estimate().quaternion;
        assert!(
            q.angle_to(&expected) < 1e-9,
            "off by {} rad",
            q.angle_to(&expected)
        );
        // About the down axis only: the heading turns by exactly 90 degrees.
        let mut f = AttitudeFilter::default();
        for i in 0..=1000 {
            f.handle_gyro(Vector3::new(0.0, 0.0, 9.0), i as f64 * 0.01);
        }
        let e = f.estimate();
        assert!((e.heading_deg - 90.0).abs() < 1e-9, "{}", e.heading_deg);
        assert!(e.pitch_deg.abs() < 1e-12 && e.roll_deg.abs() < 1e-12);
    }

    #[test]
    fn gyro_bias_is_estimated_at_rest() {
        let bias = Vector3::new(0.3, -0.2, 0.5);
        let q = q_from_euler_deg(40.0, 5.0, -3.0);
        let (acc, mag) = readings(&q, Vector3::zeros());
        let mut f = AttitudeFilter::default();
        // Deterministic +-0.05 deg/s noise.
        for i in 0..3000 {
            let t = i as f64 * 0.01;
            let noise = Vector3::new(
                (i as f64 * 0.7).sin(),
                (i as f64 * 1.3).cos(),
                (i as f64 * 2.9).sin(),
            ) * 0.05;
            f.handle_gyro(bias + noise, t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
        }
        let e = f.estimate();
        assert!(e.flags.rest);
        let err = e.gyro_bias_dps - bias;
        assert!(err.amax() < 0.0005, "bias error {err:?}");
        assert!(
            e.gyro_bias_sigma_dps.amax() < 0.02,
            "{:?}",
            e.gyro_bias_sigma_dps
        );
        assert!(
            angle_deg(e.heading_deg, 40.0).abs() < 0.05,
            "{}",
            e.heading_deg
        );
        // Without rest estimation (and the heading corrections' integral
        // term, which learns it over minutes) nothing learns the bias in 30
        // s, and the heading lags behind the uncorrected 0.5 deg/s by
        // degrees.
        let mut f = AttitudeFilter::new(AttitudeParams {
            rest_bias_estimation: false,
            heading_bias_estimation: false,
            ..AttitudeParams::default()
        });
        for i in 0..3000 {
            let t = i as f64 * 0.01;
            f.handle_gyro(bias, t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
        }
        let e = f.estimate();
        assert!(e.gyro_bias_dps.z.abs() < 0.05);
        assert!(
            angle_deg(e.heading_deg, 40.0).abs() > 3.0,
            "{}",
            e.heading_deg
        );
    }

    #[test]
    fn gyro_bias_is_estimated_in_motion() {
        // Never at rest: a tumble about a slowly wandering axis, with a
        // gyro bias of (0.3, -0.4, 0.2) deg/s. The tilt corrections see the
        // bias through the changing attitude.
        let bias = Vector3::new(0.3, -0.4, 0.2);
        let mut f = AttitudeFilter::default();
        let mut q = q_from_euler_deg(0.0, 0.0, 0.0);
        let dt = 0.01;
        for i in 0..30_000 {
            let t = i as f64 * dt;
            let rate = Vector3::new(
                25.0 * (0.11 * t).sin(),
                25.0 * (0.07 * t).cos(),
                15.0 * (0.05 * t + 1.0).sin(),
            );
            if i > 0 {
                q *= UnitQuaternion::from_scaled_axis(rate.map(f64::to_radians) * dt);
            }
            let (acc, mag) = readings(&q, Vector3::zeros());
            f.handle_gyro(rate + bias, t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
            assert!(!f.estimate().flags.rest);
        }
        let e = f.estimate();
        let err = e.gyro_bias_dps - bias;
        assert!(err.amax() < 0.001, "bias error {err:?} after 300 s");
        assert!(e.quaternion.angle_to(&q).to_degrees() < 0.01);
        // Without motion bias estimation (nor the heading's integral term)
        // it stays at zero and the attitude suffers.
        let mut g = AttitudeFilter::new(AttitudeParams {
            motion_bias_estimation: false,
            heading_bias_estimation: false,
            ..AttitudeParams::default()
        });
        let mut q = q_from_euler_deg(0.0, 0.0, 0.0);
        let mut worst = 0.0f64;
        for i in 0..30_000 {
            let t = i as f64 * dt;
            let rate = Vector3::new(
                25.0 * (0.11 * t).sin(),
                25.0 * (0.07 * t).cos(),
                15.0 * (0.05 * t + 1.0).sin(),
            );
            if i > 0 {
                q *= UnitQuaternion::from_scaled_axis(rate.map(f64::to_radians) * dt);
            }
            let (acc, mag) = readings(&q, Vector3::zeros());
            g.handle_gyro(rate + bias, t);
            g.handle_accel(acc, t);
            g.handle_mag(mag, t);
            if t > 200.0 {
                worst = worst.max(g.estimate().quaternion.angle_to(&q).to_degrees());
            }
        }
        assert_eq!(g.estimate().gyro_bias_dps, Vector3::zeros());
        assert!(worst > 1.5, "{worst}");
    }

    #[test]
    fn linear_acceleration_widens_the_heading_sigma_by_the_tilt_it_leaves() {
        // Level, heading 0. At rest nothing passes the low-pass: the tilt
        // part of sigma is the configured residual alone.
        let q = q_from_euler_deg(0.0, 0.0, 0.0);
        let mut f = AttitudeFilter::default();
        let t = run_static(&mut f, &q, 0.0, 60.0, 100.0);
        assert_eq!(f.tilt_lin_var, 0.0);
        let rest_sigma = f.estimate().heading_sigma_deg;
        // A sway: 2 m/s^2 sideways at a 10 s period, for a minute. The
        // inertial low-pass lets part of it through as a roll error; the
        // sigma widens by that error times tan(dip), no more.
        let (mut worst_roll, mut sq, mut n) = (0.0f64, 0.0, 0.0);
        for i in 1..=6000 {
            let ti = t + i as f64 * 0.01;
            let a = Vector3::new(0.0, 2.0 * (2.0 * PI * ti / 10.0).sin(), 0.0);
            let (acc, mag) = readings(&q, a);
            f.handle_gyro(Vector3::zeros(), ti);
            f.handle_accel(acc, ti);
            f.handle_mag(mag, ti);
            if i > 3000 {
                let roll = f.estimate().roll_deg;
                worst_roll = worst_roll.max(roll.abs());
                sq += roll * roll;
                n += 1.0;
            }
        }
        let roll_rms = (sq / n).sqrt();
        let lin_deg = f.tilt_lin_var.sqrt().to_degrees();
        // The estimate of the passed tilt is of the size of the roll error.
        assert!(roll_rms > 0.05, "{roll_rms}");
        assert!(
            lin_deg > 0.5 * roll_rms && lin_deg < 2.0 * worst_roll,
            "estimated {lin_deg}, roll RMS {roll_rms}, worst {worst_roll}"
        );
        let sway_sigma = f.estimate().heading_sigma_deg;
        let tan_dip = 65f64.to_radians().tan();
        let want = (rest_sigma.powi(2) + (lin_deg * tan_dip).powi(2)).sqrt();
        assert!(sway_sigma > rest_sigma, "{sway_sigma} vs {rest_sigma}");
        assert!(
            (sway_sigma - want).abs() < 0.1 * want,
            "{sway_sigma} vs {want}"
        );
    }

    #[test]
    fn a_sway_along_the_field_leaves_the_heading_sigma_alone() {
        // Heading 0, the field north: a surge along it tilts the vertical
        // about the east axis, which moves the field within its own
        // vertical plane and so does not turn the heading (sigma moves by
        // under 1 %, from the horizontal field's white-noise term). The same
        // sway sideways widens it.
        let q = q_from_euler_deg(0.0, 0.0, 0.0);
        let mut f = AttitudeFilter::default();
        let t = run_static(&mut f, &q, 0.0, 60.0, 100.0);
        let (mut side, mut along, mut still) = (f.clone(), f.clone(), f);
        for i in 1..=6000 {
            let ti = t + i as f64 * 0.01;
            let s = 2.0 * (2.0 * PI * ti / 10.0).sin();
            for (g, a) in [
                (&mut along, Vector3::new(s, 0.0, 0.0)),
                (&mut side, Vector3::new(0.0, s, 0.0)),
                (&mut still, Vector3::zeros()),
            ] {
                let (acc, mag) = readings(&q, a);
                g.handle_gyro(Vector3::zeros(), ti);
                g.handle_accel(acc, ti);
                g.handle_mag(mag, ti);
            }
        }
        let (side_lin, along_lin) = (side.tilt_lin_var.sqrt(), along.tilt_lin_var.sqrt());
        assert!(side_lin > 0.0, "{side_lin}");
        assert!(along_lin < 1e-3 * side_lin, "{along_lin} vs {side_lin}");
        let along_sigma = along.estimate().heading_sigma_deg;
        let rest_sigma = still.estimate().heading_sigma_deg;
        assert!(
            (along_sigma - rest_sigma).abs() < 0.01 * rest_sigma,
            "{along_sigma} vs {rest_sigma}"
        );
        let side_sigma = side.estimate().heading_sigma_deg;
        assert!(
            side_sigma > 1.1 * rest_sigma,
            "{side_sigma} vs {rest_sigma}"
        );
    }

    #[test]
    fn a_poor_calibration_widens_the_direction_term_to_its_residual() {
        // At rest, level, heading 0: sigma is the drift, the configured
        // direction and tilt terms. A fit residual of 2 uT on the test's
        // field (its norm) replaces the 0.4 degree direction term by its
        // own angle; one under 0.4 degree changes nothing.
        let q = q_from_euler_deg(0.0, 0.0, 0.0);
        let mut f = AttitudeFilter::default();
        run_static(&mut f, &q, 0.0, 60.0, 100.0);
        let base = f.systematic_heading_var();
        let shape = f.disturbance.reference.or(f.disturbance.current);
        let Some(shape) = shape else {
            panic!("no field shape after a minute at rest");
        };
        let dip = shape.dip_rad.abs();
        let mut good = f.clone();
        good.set_calibration_residual_ut(0.1);
        assert_eq!(good.systematic_heading_var(), base);
        f.set_calibration_residual_ut(2.0);
        let d_conf = 0.4f64.to_radians() / dip.cos();
        let d_fit = 2.0 / shape.norm_ut / dip.cos();
        let want = base - d_conf * d_conf + d_fit * d_fit;
        assert!((f.systematic_heading_var() - want).abs() < 1e-12 * want);
        f.set_calibration_residual_ut(f64::NAN);
        assert_eq!(f.systematic_heading_var(), base);
    }

    /// A level platform that never rests: a 0.5 deg/s gyro bias about the
    /// vertical, at heading `h` deg, rest estimation off. Returns the filter
    /// after `seconds` and the worst heading error over the last minute.
    fn vertical_bias_run(
        p: AttitudeParams,
        h: f64,
        pitch: f64,
        seconds: f64,
    ) -> (AttitudeFilter, f64) {
        let q = q_from_euler_deg(h, pitch, 0.0);
        let mut f = AttitudeFilter::new(p);
        let (acc, mag) = readings(&q, Vector3::zeros());
        // The bias about the earth's vertical, seen in the body frame.
        let bias = q.inverse_transform_vector(&Vector3::new(0.0, 0.0, 0.5f64.to_radians()));
        let bias_dps = bias.map(f64::to_degrees);
        let mut worst = 0.0f64;
        let n = (seconds * 100.0) as usize;
        for i in 0..n {
            let t = i as f64 * 0.01;
            f.handle_gyro(bias_dps, t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
            if t > seconds - 60.0 {
                worst = worst.max(angle_deg(f.estimate().heading_deg, h).abs());
            }
        }
        (f, worst)
    }

    #[test]
    fn the_heading_corrections_learn_the_vertical_bias() {
        let p = AttitudeParams {
            rest_bias_estimation: false,
            ..AttitudeParams::default()
        };
        // Without the integral term the heading lags by bias * tau_mag:
        // 0.5 deg/s * 9 s = 4.5 degrees.
        let off = AttitudeParams {
            heading_bias_estimation: false,
            ..p
        };
        let (_, lag) = vertical_bias_run(off, 30.0, 0.0, 300.0);
        assert!((lag - 4.5).abs() < 0.3, "{lag}");
        // With it the bias is learnt (time constant about 110 s) and the lag
        // goes, at any heading and with the platform pitched (the bias lies
        // along the body's view of the vertical).
        for (h, pitch) in [(30.0, 0.0), (200.0, 0.0), (100.0, 20.0)] {
            let (f, worst) = vertical_bias_run(p, h, pitch, 900.0);
            let e = f.estimate();
            let q = q_from_euler_deg(h, pitch, 0.0);
            let b_earth = q.transform_vector(&e.gyro_bias_dps);
            assert!((b_earth.z - 0.5).abs() < 0.01, "{h} {pitch}: {b_earth}");
            assert!(worst < 0.05, "{h} {pitch}: {worst}");
        }
    }

    #[test]
    fn a_rolling_boat_is_not_at_rest() {
        // 3 degrees of roll in 8 s and 1.5 of pitch in 6 s: the gyro's
        // low-pass stays under VQF's 2 deg/s much of the time, so without
        // the steadiness check it passes for rest and the roll is learnt
        // as bias. No bias here: the estimate must stay near zero.
        let mut f = AttitudeFilter::default();
        let mut rested = 0usize;
        let dt = 0.01;
        for i in 0..(600.0 / dt) as usize {
            let t = i as f64 * dt;
            let w_r = 2.0 * PI / 8.0;
            let w_p = 2.0 * PI / 6.0;
            let roll = 3.0 * (w_r * t).sin();
            let pitch = 1.5 * (w_p * t).sin();
            let q = q_from_euler_deg(45.0, pitch, roll);
            // Euler rates to body rates (heading constant).
            let (sr, cr) = roll.to_radians().sin_cos();
            let droll = 3.0 * w_r * (w_r * t).cos();
            let dpitch = 1.5 * w_p * (w_p * t).cos();
            let rate = Vector3::new(droll, dpitch * cr, -dpitch * sr);
            let (acc, mag) = readings(&q, Vector3::zeros());
            f.handle_gyro(rate, t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
            if f.estimate().flags.rest {
                rested += 1;
            }
        }
        let b = f.estimate().gyro_bias_dps;
        assert_eq!(rested, 0);
        assert!(b.amax() < 0.02, "{b}");
        // The same filter at rest still rests.
        run_static(
            &mut f,
            &q_from_euler_deg(45.0, 0.0, 0.0),
            600.0,
            10.0,
            100.0,
        );
        assert!(f.estimate().flags.rest);
    }

    #[test]
    fn linear_acceleration_pulse_leaves_tilt_nearly_untouched() {
        // Level, heading 0; a 1 s surge: +5 m/s^2 forward for 0.5 s, then
        // -5 m/s^2 (the hull ends at its old speed). An accelerometer alone
        // would read 27 degrees of pitch.
        let q = q_from_euler_deg(0.0, 0.0, 0.0);
        let mut f = AttitudeFilter::default();
        let t = run_static(&mut f, &q, 0.0, 10.0, 100.0);
        let mut worst = 0.0f64;
        for i in 1..=1000 {
            let ti = t + i as f64 * 0.01;
            let a = if i <= 50 {
                5.0
            } else if i <= 100 {
                -5.0
            } else {
                0.0
            };
            let (acc, mag) = readings(&q, Vector3::new(a, 0.0, 0.0));
            f.handle_gyro(Vector3::zeros(), ti);
            f.handle_accel(acc, ti);
            f.handle_mag(mag, ti);
            let e = f.estimate();
            worst = worst.max(e.pitch_deg.abs()).max(e.roll_deg.abs());
            if i <= 100 {
                assert!(e.flags.accel_dynamic && !e.flags.accel_rejected);
            }
        }
        assert!(worst < 1.5, "tilt went {worst} deg");
        assert!(worst > 0.5, "the pulse must be seen at all ({worst})");
    }

    /// Turning at 10 deg/s, level; returns the worst heading error during
    /// [start, end) of a field disturbance and the filter.
    fn magnet_run(params: AttitudeParams) -> (f64, AttitudeFilter, f64, f64) {
        let mut f = AttitudeFilter::new(params);
        let rate = 10.0;
        let mut worst = 0.0f64;
        let (mut sigma_before, mut sigma_hold) = (0.0, 0.0);
        for i in 0..4000 {
            let t = i as f64 * 0.01;
            let h = rate * t;
            let q = q_from_euler_deg(h, 0.0, 0.0);
            let (acc, mut mag) = readings(&q, Vector3::zeros());
            let disturbed = (15.0..35.0).contains(&t);
            if disturbed {
                mag = mag * 1.3 + Vector3::new(0.0, 10.0, 0.0);
            }
            f.handle_gyro(Vector3::new(0.0, 0.0, rate), t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
            let e = f.estimate();
            if t >= 15.0 {
                worst = worst.max(angle_deg(e.heading_deg, h).abs());
            }
            if i == 1499 {
                sigma_before = e.heading_sigma_deg;
            }
            if i == 3499 {
                sigma_hold = e.heading_sigma_deg;
                if params.mag_disturbance_rejection {
                    assert!(e.flags.gyro_hold && e.flags.mag_disturbed);
                }
            }
        }
        (worst, f, sigma_before, sigma_hold)
    }

    #[test]
    fn magnet_step_leaves_the_heading_on_the_gyro() {
        let (worst, f, before, hold) = magnet_run(AttitudeParams::default());
        assert!(worst < 0.1, "heading moved {worst} deg");
        let e = f.estimate();
        assert!(
            !e.flags.gyro_hold && !e.flags.mag_disturbed,
            "{:?}",
            e.flags
        );
        // Held on the gyro for 20 s, the uncertainty grew (the bias about
        // the vertical is unknown: the test never rests); five seconds of
        // good field brought it back down.
        assert!(hold > before + 5.0, "sigma {before} -> {hold}");
        assert!(
            e.heading_sigma_deg < hold,
            "{} !< {hold}",
            e.heading_sigma_deg
        );
        // The same disturbance with rejection off drags the heading.
        let (worst, ..) = magnet_run(AttitudeParams {
            mag_disturbance_rejection: false,
            ..AttitudeParams::default()
        });
        assert!(worst > 3.0, "only {worst} deg without rejection");
    }

    /// A permanent change of the field at t = 10 s (a magnet fixed to the
    /// sensor), turning at `rate_dps`: returns the times at which the
    /// heading hold starts and ends.
    fn field_change_hold(rate_dps: f64) -> (Option<f64>, Option<f64>) {
        let mut f = AttitudeFilter::default();
        let (mut start, mut end) = (None, None);
        for i in 0..10_000 {
            let t = i as f64 * 0.01;
            let q = q_from_euler_deg(rate_dps * t, 0.0, 0.0);
            let (acc, mut mag) = readings(&q, Vector3::zeros());
            if t >= 10.0 {
                mag *= 1.3;
            }
            f.handle_gyro(Vector3::new(0.0, 0.0, rate_dps), t);
            f.handle_accel(acc, t);
            f.handle_mag(mag, t);
            let hold = f.estimate().flags.gyro_hold;
            if hold && start.is_none() {
                start = Some(t);
            }
            if !hold && start.is_some() && end.is_none() {
                end = Some(t);
            }
        }
        (start, end)
    }

    #[test]
    fn a_lasting_field_change_becomes_the_new_reference() {
        // Still: no turning confirms the new field, so the hold lasts the
        // longest rejection time, 60 s.
        let (start, end) = field_change_hold(0.0);
        let (start, end) = (start.unwrap_or(f64::NAN), end.unwrap_or(f64::NAN)); // ok: test
        assert!((start - 10.0).abs() < 0.05, "hold from {start}");
        assert!((end - start - 60.0).abs() < 0.05, "hold until {end}");
        // Turning at 30 deg/s, the field stays consistent: accepted after
        // the 20 s a new field must be seen while turning.
        let (start, end) = field_change_hold(30.0);
        let (start, end) = (start.unwrap_or(f64::NAN), end.unwrap_or(f64::NAN)); // ok: test
        assert!((start - 10.0).abs() < 0.05, "hold from {start}");
        assert!((end - start - 20.0).abs() < 0.1, "hold until {end}");
    }

    #[test]
    fn non_finite_and_absurd_inputs_change_nothing() {
        let q = q_from_euler_deg(123.0, 4.0, -7.0);
        let mut f = AttitudeFilter::default();
        let t = run_static(&mut f, &q, 0.0, 3.0, 100.0);
        let before = f.estimate();
        let stats = f.stats();
        let nan = f64::NAN;
        let inf = f64::INFINITY;
        let t1 = t + 0.01;
        for v in [
            Vector3::new(nan, 0.0, 0.0),
            Vector3::new(0.0, inf, 0.0),
            Vector3::new(1e6, 0.0, 0.0),
        ] {
            f.handle_gyro(v, t1);
        }
        f.handle_gyro(Vector3::zeros(), nan);
        f.handle_gyro(Vector3::zeros(), t); // the same time stamp again
        for v in [
            Vector3::new(nan, 0.0, 0.0),
            Vector3::new(0.0, 0.0, -inf),
            Vector3::zeros(),
            Vector3::new(0.0, 0.0, 1e5),
        ] {
            f.handle_accel(v, t1);
        }
        f.handle_accel(Vector3::new(0.0, 0.0, -G), inf);
        for v in [
            Vector3::new(nan, 1.0, 1.0),
            Vector3::zeros(),
            Vector3::new(1e7, 0.0, 0.0),
        ] {
            f.handle_mag(v, t1);
        }
        f.handle_mag(field_ned(), nan);
        f.handle_tilt(nan, 0.0, t1);
        f.handle_tilt(0.0, 0.0, -inf);
        f.handle_tilt(120.0, 0.0, t1);
        assert_eq!(f.estimate(), before);
        let s = f.stats();
        assert_eq!(s.gyro_skipped - stats.gyro_skipped, 5);
        assert_eq!(s.accel_skipped - stats.accel_skipped, 5);
        assert_eq!(s.mag_skipped - stats.mag_skipped, 4);
        assert_eq!(s.tilt_skipped - stats.tilt_skipped, 3);
        assert_eq!(s.reinits, 0);
    }

    #[test]
    fn time_gaps_and_time_going_back_reinitialise() {
        let mut f = AttitudeFilter::default();
        let t = run_static(&mut f, &q_from_euler_deg(10.0, 0.0, 0.0), 0.0, 3.0, 100.0);
        // Five seconds of nothing, and the vehicle has turned: the next
        // samples give the new attitude at once.
        let t = run_static(
            &mut f,
            &q_from_euler_deg(250.0, 20.0, -30.0),
            t + 5.0,
            0.05,
            100.0,
        );
        let e = f.estimate();
        assert_eq!(f.stats().reinits, 1);
        assert!(
            angle_deg(e.heading_deg, 250.0).abs() < 1e-9,
            "{}",
            e.heading_deg
        );
        assert!((e.pitch_deg - 20.0).abs() < 1e-9 && (e.roll_deg + 30.0).abs() < 1e-9);
        // The clock stepped back: the same.
        run_static(
            &mut f,
            &q_from_euler_deg(90.0, -5.0, 5.0),
            t - 100.0,
            0.05,
            100.0,
        );
        let e = f.estimate();
        assert_eq!(f.stats().reinits, 2);
        assert!(
            angle_deg(e.heading_deg, 90.0).abs() < 1e-9,
            "{}",
            e.heading_deg
        );
        assert!((e.pitch_deg + 5.0).abs() < 1e-9 && (e.roll_deg - 5.0).abs() < 1e-9);
    }

    /// Rolls 10 degrees with an 8 s period; an electrolytic sensor with a
    /// 0.3 s lag reads it at 10 Hz. Returns (RMS roll error of the filter
    /// over the last 30 s, RMS error of the sensor itself).
    fn rolling_with_tilt_sensor(params: AttitudeParams) -> (f64, f64) {
        let mut f = AttitudeFilter::new(params);
        let w = 2.0 * PI / 8.0;
        let amp = 10.0;
        let tau = 0.3;
        let dt = 0.01;
        let (mut lag_roll, mut e2, mut s2, mut n) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..6000 {
            let t = i as f64 * dt;
            let roll = amp * (w * t).sin();
            let rate = amp * w * (w * t).cos();
            // Exact first-order lag of the sinusoid's sensor reading.
            lag_roll += (1.0 - (-dt / tau).exp()) * (roll - lag_roll);
            let q = q_from_euler_deg(0.0, 0.0, roll);
            f.handle_gyro(Vector3::new(rate, 0.0, 0.0), t);
            if i % 10 == 0 {
                f.handle_tilt(0.0, lag_roll, t);
                f.handle_mag(q.inverse_transform_vector(&field_ned()), t);
            }
            if t >= 30.0 {
                let e = f.estimate();
                e2 += (e.roll_deg - roll).powi(2);
                s2 += (lag_roll - roll).powi(2);
                n += 1.0;
            }
        }
        ((e2 / n).sqrt(), (s2 / n).sqrt())
    }

    #[test]
    fn electrolytic_tilt_sensor_lag_is_modelled() {
        let (with_model, sensor) = rolling_with_tilt_sensor(AttitudeParams::default());
        assert!(sensor > 1.5, "the sensor's own lag error is {sensor}");
        assert!(
            with_model < 0.05,
            "roll error {with_model} deg with the lag model"
        );
        let (without, _) = rolling_with_tilt_sensor(AttitudeParams {
            tilt_sensor_tau_s: 0.0,
            ..AttitudeParams::default()
        });
        assert!(
            without > 3.0 * with_model,
            "without the model {without}, with {with_model}"
        );
    }

    #[test]
    fn tilt_sensor_alone_reads_a_static_attitude_exactly() {
        // No gyro at all: the lag model must not bias a steady reading.
        let q = q_from_euler_deg(75.0, 12.0, -8.0);
        let mag = q.inverse_transform_vector(&field_ned());
        let mut f = AttitudeFilter::default();
        for i in 0..100 {
            let t = i as f64 * 0.1;
            f.handle_tilt(12.0, -8.0, t);
            f.handle_mag(mag, t);
        }
        let e = f.estimate();
        assert!((e.pitch_deg - 12.0).abs() < 1e-9, "{}", e.pitch_deg);
        assert!((e.roll_deg + 8.0).abs() < 1e-9, "{}", e.roll_deg);
        assert!(
            angle_deg(e.heading_deg, 75.0).abs() < 1e-9,
            "{}",
            e.heading_deg
        );
    }

    #[test]
    fn parameter_problems_are_all_named() {
        assert!(AttitudeParams::default().problems().is_empty());
        let p = AttitudeParams {
            tau_acc_s: 0.0,
            tau_mag_s: f64::NAN,
            mag_max_rejection_time_s: -1.0,
            accel_gate_mps2: 0.0,
            ..AttitudeParams::default()
        };
        assert_eq!(
            p.problems(),
            vec![
                "tau_acc_s",
                "tau_mag_s",
                "mag_max_rejection_time_s",
                "accel_gate_mps2"
            ]
        );
    }

    #[test]
    fn butterworth_has_unit_dc_gain_and_continues_from_its_mean() {
        let mut lp = Butter2::<1>::new(1.0);
        let mut y = [0.0];
        for _ in 0..200 {
            y = lp.filter(&[2.0], 0.01);
        }
        assert!((y[0] - 2.0).abs() < 1e-12, "{}", y[0]);
        for _ in 0..5000 {
            y = lp.filter(&[5.0], 0.01);
        }
        assert!((y[0] - 5.0).abs() < 1e-9, "{}", y[0]);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn any_static_attitude_is_recovered_exactly(
            h in 0.0..360.0f64, p in -85.0..85.0f64, r in -179.0..179.0f64,
        ) {
            let mut f = AttitudeFilter::default();
            run_static(&mut f, &q_from_euler_deg(h, p, r), 0.0, 0.2, 100.0);
            let e = f.estimate();
            prop_assert!(angle_deg(e.heading_deg, h).abs() < 1e-7);
            prop_assert!((e.pitch_deg - p).abs() < 1e-7);
            prop_assert!(angle_deg(e.roll_deg, r).abs() < 1e-7);
        }

        #[test]
        fn no_input_sequence_poisons_the_state(
            seq in proptest::collection::vec(
                (0u8..4, -1e3..1e3f64, prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -1e9..1e9f64, -50.0..50.0f64], -0.5..2.0f64),
                1..300,
            ),
        ) {
            let mut f = AttitudeFilter::default();
            let mut t = 0.0;
            for (kind, a, b, dt) in seq {
                t += dt;
                let v = Vector3::new(a, b, a - b);
                match kind {
                    0 => f.handle_gyro(v, t),
                    1 => f.handle_accel(v, t),
                    2 => f.handle_mag(v, t),
                    _ => f.handle_tilt(a, b, t),
                }
                let e = f.estimate();
                prop_assert!(e.quaternion.coords.iter().all(|c| c.is_finite()));
                prop_assert!((e.quaternion.norm() - 1.0).abs() < 1e-9);
                prop_assert!((0.0..360.0).contains(&e.heading_deg));
                prop_assert!(e.heading_sigma_deg.is_finite() && e.heading_sigma_deg > 0.0);
                prop_assert!(e.gyro_bias_dps.amax() <= 2.0 + 1e-12);
            }
        }
    }
}
