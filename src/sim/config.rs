//! The `[sim]` configuration section: scenario, platform, sensor chain and
//! error switches of the simulator, with defaults taken from the seed's
//! figures (HMC1021/1022 bridge, 12-bit converter, electrolytic tilt sensor).
//! Owns parsing and validation only; it never reads files or clocks (the
//! daemon hands it the already-parsed TOML).

use serde::{Deserialize, Serialize};
use time::macros::format_description;

use crate::core::config::DEFAULT_MOUNTING;
use crate::core::frame::Mounting;

use super::SimError;

/// Metres per second in one knot.
pub const MPS_PER_KNOT: f64 = 1852.0 / 3600.0;

/// Fastest turn a scenario may ask for, degrees per second.
pub const MAX_TURN_RATE_DPS: f64 = 360.0;

/// The whole `[sim]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of every random process (noise, repeatability): same seed, same counts.
    pub seed: u64,
    /// Publish `SIM` truth reports beside `ATT` (read by the daemon).
    pub publish_truth: bool,
    /// The daemon starts with the exact hard/soft-iron calibration of the
    /// simulated platform (as if calibrated before) while no stored
    /// calibration is active.
    pub start_calibrated: bool,
    /// Fault injection: after this many seconds the simulated bus stops
    /// answering (a cycle blocks for good), as a hung I2C bus does. For
    /// testing the watchdog; absent in normal use.
    pub hang_after_s: Option<f64>,
    /// Fault injection: after this many seconds a cycle panics, as a bug in
    /// a driver would. For testing the daemon's supervision of the sensor
    /// thread; absent in normal use.
    pub panic_after_s: Option<f64>,
    /// Magnetometer cycle rate, Hz (also the source's cycle rate).
    pub mag_rate_hz: f64,
    /// Tilt-bridge reading rate, Hz.
    pub tilt_rate_hz: f64,
    /// Emit speed and course over ground (a simulated GPS).
    pub gps: bool,
    /// Rate of the simulated GPS, Hz.
    pub gps_rate_hz: f64,
    /// Where and when the vehicle is, for the World Magnetic Model (the
    /// daemon evaluates the model; the simulator takes the field it gives).
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_km: f64,
    /// `YYYY-MM-DD`.
    pub date: String,
    /// Earth's field in NED (true north, east, down), microtesla: when set it
    /// replaces the model's field.
    pub field_ned_ut: Option<[f64; 3]>,
    /// How the magnetometer is mounted (same syntax as the core's mounting,
    /// e.g. `"x-forward,z-down"`): samples come out in the sensor frame.
    /// Absent, the daemon uses `core.mounting`'s name (the simulated board
    /// has no misalignment, so not its trim); on its own, `"x-forward,z-down"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mounting: Option<String>,
    /// Speed through the water at the start, knots.
    pub speed_kn: f64,
    /// Heading at the start when the first leg does not set one, degrees true.
    pub initial_heading_deg: f64,
    /// Legs of the motion scenario, repeated forever (`[[sim.scenario]]`).
    pub scenario: Vec<Leg>,
    pub seaway: SeawayConfig,
    pub platform: PlatformConfig,
    pub bridge: BridgeConfig,
    pub adc: AdcConfig,
    pub temperature: TemperatureConfig,
    pub tilt: TiltSensorConfig,
    /// A simulated accelerometer as the tilt source instead of the
    /// electrolytic sensor (`[sim.accel]`); absent: the tilt sensor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accel: Option<super::accel::AccelSensorConfig>,
    /// A simulated MEMS gyro at its own rate (`[sim.gyro]`), which makes
    /// the core gyro-aided; absent: no gyro.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gyro: Option<super::gyro::GyroSensorConfig>,
    pub errors: SimErrors,
}

/// One leg of the motion scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Leg {
    /// Straight ahead. `heading_deg` sets the heading at the start of the
    /// leg (a jump if the previous leg ended elsewhere); absent, the current
    /// heading is held.
    Steady {
        #[serde(default)]
        heading_deg: Option<f64>,
        duration_s: f64,
        /// Speed at the end of the leg, knots, reached at a constant
        /// acceleration from the speed at its start; absent, unchanged.
        #[serde(default)]
        speed_kn: Option<f64>,
    },
    /// Held still at a fixed attitude, as on a bench, a trailer or a
    /// slipway: no speed, no seaway, pitch and roll as given (any attitude,
    /// upside down too: for the tilt sensor's calibrations).
    Hold {
        heading_deg: f64,
        #[serde(default)]
        pitch_deg: f64,
        #[serde(default)]
        roll_deg: f64,
        duration_s: f64,
    },
    /// A steady turn at `rate_dps` (+ to starboard) for `duration_s`, or
    /// through `angle_deg` (exactly one of the two).
    Turn {
        rate_dps: f64,
        #[serde(default)]
        duration_s: Option<f64>,
        #[serde(default)]
        angle_deg: Option<f64>,
        #[serde(default)]
        speed_kn: Option<f64>,
    },
}

impl Leg {
    /// Duration in seconds (validated configurations only give finite, > 0).
    pub fn duration_s(&self) -> f64 {
        match self {
            Leg::Steady { duration_s, .. } | Leg::Hold { duration_s, .. } => *duration_s,
            Leg::Turn {
                rate_dps,
                duration_s,
                angle_deg,
                ..
            } => match (duration_s, angle_deg) {
                (Some(d), _) => *d,
                (None, Some(a)) => (a / rate_dps).abs(),
                (None, None) => 0.0,
            },
        }
    }
}

/// The seaway: pitch and roll oscillations about a static heel and trim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SeawayConfig {
    pub roll_amplitude_deg: f64,
    pub roll_period_s: f64,
    pub pitch_amplitude_deg: f64,
    pub pitch_period_s: f64,
    /// Static roll, degrees (+ starboard down).
    pub heel_deg: f64,
    /// Static pitch, degrees (+ bow up).
    pub trim_deg: f64,
}

impl Default for SeawayConfig {
    fn default() -> Self {
        SeawayConfig {
            roll_amplitude_deg: 3.0,
            roll_period_s: 8.0,
            pitch_amplitude_deg: 1.5,
            pitch_period_s: 6.0,
            heel_deg: 0.0,
            trim_deg: 0.0,
        }
    }
}

/// A magnet (or any extra field) near the compass for a time window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MagnetConfig {
    pub start_s: f64,
    pub duration_s: f64,
    /// The extra field at the compass, body frame, microtesla.
    pub field_ut: [f64; 3],
}

impl Default for MagnetConfig {
    fn default() -> Self {
        MagnetConfig {
            start_s: 60.0,
            duration_s: 30.0,
            field_ut: [10.0, 0.0, 0.0],
        }
    }
}

/// The platform's own magnetism, body frame:
/// `measured = soft_iron * earth_body + hard_iron_ut (+ magnet)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlatformConfig {
    pub hard_iron_ut: [f64; 3],
    /// Row-major 3x3 matrix.
    pub soft_iron: [[f64; 3]; 3],
    pub magnet: Option<MagnetConfig>,
}

impl Default for PlatformConfig {
    fn default() -> Self {
        PlatformConfig {
            hard_iron_ut: [4.0, -2.5, 1.5],
            soft_iron: [[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0]],
            magnet: None,
        }
    }
}

/// The AMR bridge and its amplifier, per sensor axis (X, Y, Z).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Bridge sensitivity at the reference temperature, mV per V per gauss.
    pub sensitivity_mv_per_v_per_g: [f64; 3],
    /// Bridge supply, volts.
    pub bridge_v: f64,
    /// Amplifier voltage gain per axis.
    pub amp_gain: [f64; 3],
    /// Bridge offset at the reference temperature, mV (set/reset removes it).
    pub offset_mv: [f64; 3],
    /// Bridge offset drift, mV per degC (differs per axis).
    pub offset_tempco_mv_per_c: [f64; 3],
    /// Sensitivity temperature coefficient shared by the axes, ppm per degC.
    pub sensitivity_tempco_ppm_per_c: f64,
    /// Per-axis departure from the shared coefficient, ppm per degC.
    pub sensitivity_tempco_mismatch_ppm_per_c: [f64; 3],
    /// Noise per reading, microgauss RMS (the seed's 85 uG in 10 Hz).
    pub noise_ug: f64,
    /// Full scale for the %FS figures, milligauss.
    pub full_scale_mg: f64,
    pub linearity_pct_fs: f64,
    pub hysteresis_pct_fs: f64,
    pub repeatability_pct_fs: f64,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            sensitivity_mv_per_v_per_g: [1.0; 3],
            bridge_v: 5.0,
            // 5 mV/G x 230 = 1.15 V/G, the HMC1021/22 datasheet's amplifier.
            amp_gain: [230.0; 3],
            // Within the HMC1021/22 range -10 / +-2.5 / +11.25 mV.
            offset_mv: [-3.0, 2.0, 1.0],
            offset_tempco_mv_per_c: [0.010, -0.006, 0.008],
            sensitivity_tempco_ppm_per_c: -2700.0,
            // X and Y differ by 0.01 %/degC: the seed's residual figure.
            sensitivity_tempco_mismatch_ppm_per_c: [50.0, -50.0, 0.0],
            noise_ug: 85.0,
            full_scale_mg: 400.0,
            linearity_pct_fs: 0.05,
            hysteresis_pct_fs: 0.08,
            repeatability_pct_fs: 0.08,
        }
    }
}

/// The analog-to-digital converter after the amplifiers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdcConfig {
    pub bits: u32,
    /// Input range: +-range_v (bipolar) or 0..2*range_v (unipolar).
    pub range_v: f64,
    /// Unipolar codes 0..2^bits-1 instead of two's complement.
    pub unipolar: bool,
    /// Amplifier output bias at zero bridge output, volts (e.g. mid-scale
    /// of a unipolar converter); set/reset removes it like an offset.
    pub midscale_v: f64,
}

impl Default for AdcConfig {
    fn default() -> Self {
        // ADS1015-class: 12 bits over +-2.048 V, 1 mV per count.
        AdcConfig {
            bits: 12,
            range_v: 2.048,
            unipolar: false,
            midscale_v: 0.0,
        }
    }
}

/// Temperature of the sensors over time: a start value, a ramp and a sinusoid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TemperatureConfig {
    pub start_c: f64,
    /// Where offsets and sensitivities have their nominal values.
    pub reference_c: f64,
    pub ramp_c_per_min: f64,
    pub sine_amplitude_c: f64,
    pub sine_period_s: f64,
}

impl Default for TemperatureConfig {
    fn default() -> Self {
        TemperatureConfig {
            start_c: 20.0,
            reference_c: 20.0,
            ramp_c_per_min: 0.5,
            sine_amplitude_c: 0.0,
            sine_period_s: 600.0,
        }
    }
}

/// The dual-axis electrolytic tilt sensor and its bridge. Index 0 is the
/// forward (X) axis, index 1 the side (Y) axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TiltSensorConfig {
    /// First-order lag of the fluid, seconds.
    pub time_constant_s: f64,
    pub offset_deg: [f64; 2],
    pub gain_error_pct: [f64; 2],
    /// Fraction of the other axis's angle that leaks in, percent.
    pub cross_axis_pct: [f64; 2],
    /// Linear counts-to-angle scale of the bridge: `angle = (counts - zero) / k`.
    pub zero_counts: [f64; 2],
    pub counts_per_deg: [f64; 2],
    /// Bridge output width: counts 0..2^bits-1.
    pub bits: u32,
    /// Where the tilt sensor sits relative to the vehicle's centre of
    /// rotation, body frame (forward, right, down), metres.
    pub lever_arm_m: [f64; 3],
}

impl Default for TiltSensorConfig {
    fn default() -> Self {
        TiltSensorConfig {
            time_constant_s: 0.3,
            offset_deg: [0.05, -0.04],
            gain_error_pct: [0.5, -0.4],
            cross_axis_pct: [0.3, -0.2],
            // Fredericks AN 1005 example: 33234 counts at 0, 358.1 counts/deg.
            zero_counts: [33234.0, 33234.0],
            counts_per_deg: [358.1, 358.1],
            bits: 16,
            lever_arm_m: [0.0, 0.0, 0.0],
        }
    }
}

/// Error sources, each switchable for the accuracy table (all on by default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimErrors {
    /// Bridge noise.
    pub noise: bool,
    /// The bridge's fixed non-linear transfer curve.
    pub linearity: bool,
    /// Hysteresis since the last set/reset pulse.
    pub hysteresis: bool,
    /// Random error per set/reset pulse.
    pub repeatability: bool,
    /// Temperature drift of offsets and sensitivities (off: the
    /// temperature stays at the reference).
    pub temperature: bool,
    /// Magnetometer ADC quantization (off: an ideal 31-bit converter).
    pub quantization: bool,
    /// Tilt sensor offset, gain and cross-axis errors (its count resolution
    /// always stays).
    pub tilt_sensor: bool,
    /// The tilt sensor's first-order lag.
    pub tilt_lag: bool,
    /// Apparent gravity of the vehicle's accelerations: turns, speed
    /// changes, lever arm (off: the tilt sensor feels gravity only).
    pub turn_acceleration: bool,
    /// The gyro's turn-on bias and its instability (`[sim.gyro]` only).
    pub gyro_bias: bool,
    /// The gyro's white rate noise (`[sim.gyro]` only).
    pub gyro_noise: bool,
    /// The gyro's scale-factor error (`[sim.gyro]` only).
    pub gyro_scale: bool,
}

impl Default for SimErrors {
    fn default() -> Self {
        SimErrors::all(true)
    }
}

impl SimErrors {
    /// Every source on or off.
    pub fn all(on: bool) -> Self {
        SimErrors {
            noise: on,
            linearity: on,
            hysteresis: on,
            repeatability: on,
            temperature: on,
            quantization: on,
            tilt_sensor: on,
            tilt_lag: on,
            turn_acceleration: on,
            gyro_bias: on,
            gyro_noise: on,
            gyro_scale: on,
        }
    }

    /// The names of the gyro's switches, in table order (they matter only
    /// with a `[sim.gyro]`).
    pub const GYRO_NAMES: [&'static str; 3] = ["gyro_bias", "gyro_noise", "gyro_scale"];

    /// The names of the switches, in table order (the gyro's are
    /// [`SimErrors::GYRO_NAMES`]).
    pub const NAMES: [&'static str; 9] = [
        "noise",
        "linearity",
        "hysteresis",
        "repeatability",
        "temperature",
        "quantization",
        "tilt_sensor",
        "tilt_lag",
        "turn_acceleration",
    ];

    /// A copy with the named switch set; `None` for an unknown name.
    pub fn with(mut self, name: &str, on: bool) -> Option<Self> {
        let f = match name {
            "noise" => &mut self.noise,
            "linearity" => &mut self.linearity,
            "hysteresis" => &mut self.hysteresis,
            "repeatability" => &mut self.repeatability,
            "temperature" => &mut self.temperature,
            "quantization" => &mut self.quantization,
            "tilt_sensor" => &mut self.tilt_sensor,
            "tilt_lag" => &mut self.tilt_lag,
            "turn_acceleration" => &mut self.turn_acceleration,
            "gyro_bias" => &mut self.gyro_bias,
            "gyro_noise" => &mut self.gyro_noise,
            "gyro_scale" => &mut self.gyro_scale,
            _ => return None,
        };
        *f = on;
        Some(self)
    }
}

/// The default scenario: four starboard quarter turns at 3 deg/s with a
/// minute straight between, so the steady legs sit on 045, 135, 225, 315.
fn default_scenario() -> Vec<Leg> {
    let mut legs = Vec::new();
    for h in [45.0, 135.0, 225.0, 315.0] {
        legs.push(Leg::Steady {
            heading_deg: Some(h),
            duration_s: 60.0,
            speed_kn: None,
        });
        legs.push(Leg::Turn {
            rate_dps: 3.0,
            duration_s: Some(30.0),
            angle_deg: None,
            speed_kn: None,
        });
    }
    legs
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            publish_truth: false,
            start_calibrated: true,
            hang_after_s: None,
            panic_after_s: None,
            mag_rate_hz: 10.0,
            tilt_rate_hz: 10.0,
            gps: true,
            gps_rate_hz: 1.0,
            // The Solent: horizontal field about 195 mG, dip about 65 deg.
            lat_deg: 50.80,
            lon_deg: -1.30,
            alt_km: 0.0,
            date: "2026-06-01".to_string(),
            field_ned_ut: None,
            mounting: None,
            speed_kn: 6.0,
            initial_heading_deg: 0.0,
            scenario: default_scenario(),
            seaway: SeawayConfig::default(),
            platform: PlatformConfig::default(),
            bridge: BridgeConfig::default(),
            adc: AdcConfig::default(),
            temperature: TemperatureConfig::default(),
            tilt: TiltSensorConfig::default(),
            accel: None,
            gyro: None,
            errors: SimErrors::default(),
        }
    }
}

fn invalid(key: impl Into<String>, message: impl Into<String>) -> SimError {
    SimError::Invalid {
        key: key.into(),
        message: message.into(),
    }
}

fn finite(out: &mut Vec<SimError>, key: &str, v: f64) {
    if !v.is_finite() {
        out.push(invalid(key, format!("must be a finite number (got {v})")));
    }
}

fn positive(out: &mut Vec<SimError>, key: &str, v: f64) {
    if !(v.is_finite() && v > 0.0) {
        out.push(invalid(key, format!("must be > 0 (got {v})")));
    }
}

fn non_negative(out: &mut Vec<SimError>, key: &str, v: f64) {
    if !(v.is_finite() && v >= 0.0) {
        out.push(invalid(key, format!("must be >= 0 (got {v})")));
    }
}

fn all_finite(out: &mut Vec<SimError>, key: &str, v: &[f64]) {
    for (i, x) in v.iter().enumerate() {
        finite(out, &format!("{key}[{i}]"), *x);
    }
}

impl SimConfig {
    /// The defaults with every error source off: the chain is exact except
    /// for the tilt bridge's count resolution (1/358.1 degree).
    pub fn ideal() -> Self {
        SimConfig {
            errors: SimErrors::all(false),
            ..SimConfig::default()
        }
    }

    /// Parses a `[sim]` table given as TOML text (the section's body).
    pub fn from_toml_str(text: &str) -> Result<Self, SimError> {
        let cfg: SimConfig = toml::from_str(text).map_err(|e| SimError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configured date, for the World Magnetic Model.
    pub fn date(&self) -> Result<time::Date, SimError> {
        time::Date::parse(&self.date, format_description!("[year]-[month]-[day]")).map_err(|e| {
            invalid(
                "sim.date",
                format!("{:?} is not a date YYYY-MM-DD ({e})", self.date),
            )
        })
    }

    /// The mounting of the magnetometer.
    pub fn mounting(&self) -> Result<Mounting, SimError> {
        let name = self.mounting.as_deref().unwrap_or(DEFAULT_MOUNTING);
        Mounting::from_name(name).map_err(|e| invalid("sim.mounting", e.to_string()))
    }

    /// Checks every value; the error names the key (the first of
    /// [`SimConfig::problems`]).
    pub fn validate(&self) -> Result<(), SimError> {
        match self.problems().into_iter().next() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Every problem, each naming its key (`sim.bridge.noise_ug`,
    /// `sim.scenario[2].duration_s`), in the order of the section.
    pub fn problems(&self) -> Vec<SimError> {
        if let Some(t) = self.panic_after_s {
            if !t.is_finite() || t < 0.0 {
                return vec![invalid("sim.panic_after_s", format!("{t} is not a time"))];
            }
        }
        let mut out = Vec::new();
        let out = &mut out;
        positive(out, "sim.mag_rate_hz", self.mag_rate_hz);
        positive(out, "sim.tilt_rate_hz", self.tilt_rate_hz);
        positive(out, "sim.gps_rate_hz", self.gps_rate_hz);
        if !(self.lat_deg.is_finite() && (-90.0..=90.0).contains(&self.lat_deg)) {
            out.push(invalid(
                "sim.lat_deg",
                format!("must be within -90..90 (got {})", self.lat_deg),
            ));
        }
        if !(self.lon_deg.is_finite() && (-180.0..=360.0).contains(&self.lon_deg)) {
            out.push(invalid(
                "sim.lon_deg",
                format!("must be within -180..360 (got {})", self.lon_deg),
            ));
        }
        finite(out, "sim.alt_km", self.alt_km);
        if let Err(e) = self.date() {
            out.push(e);
        }
        if let Some(f) = self.field_ned_ut {
            all_finite(out, "sim.field_ned_ut", &f);
            if f[0].hypot(f[1]) <= 0.0 {
                out.push(invalid(
                    "sim.field_ned_ut",
                    "has no horizontal component: heading is undefined",
                ));
            }
        }
        if let Err(e) = self.mounting() {
            out.push(e);
        }
        non_negative(out, "sim.speed_kn", self.speed_kn);
        finite(out, "sim.initial_heading_deg", self.initial_heading_deg);
        for (i, leg) in self.scenario.iter().enumerate() {
            let k = |f: &str| format!("sim.scenario[{i}].{f}");
            match leg {
                Leg::Steady {
                    heading_deg,
                    duration_s,
                    speed_kn,
                } => {
                    if let Some(h) = heading_deg {
                        finite(out, &k("heading_deg"), *h);
                    }
                    positive(out, &k("duration_s"), *duration_s);
                    if let Some(v) = speed_kn {
                        non_negative(out, &k("speed_kn"), *v);
                    }
                }
                Leg::Hold {
                    heading_deg,
                    pitch_deg,
                    roll_deg,
                    duration_s,
                } => {
                    finite(out, &k("heading_deg"), *heading_deg);
                    if !(pitch_deg.is_finite() && pitch_deg.abs() <= 90.0) {
                        out.push(invalid(
                            k("pitch_deg"),
                            format!("must be within -90..90 (got {pitch_deg})"),
                        ));
                    }
                    if !(roll_deg.is_finite() && roll_deg.abs() <= 180.0) {
                        out.push(invalid(
                            k("roll_deg"),
                            format!("must be within -180..180 (got {roll_deg})"),
                        ));
                    }
                    positive(out, &k("duration_s"), *duration_s);
                }
                Leg::Turn {
                    rate_dps,
                    duration_s,
                    angle_deg,
                    speed_kn,
                } => {
                    finite(out, &k("rate_dps"), *rate_dps);
                    if rate_dps.abs() > MAX_TURN_RATE_DPS {
                        out.push(invalid(
                            k("rate_dps"),
                            format!(
                                "{rate_dps} deg/s is beyond the {MAX_TURN_RATE_DPS} deg/s a vehicle turns"
                            ),
                        ));
                    }
                    match (duration_s, angle_deg) {
                        (Some(d), None) => {
                            positive(out, &k("duration_s"), *d);
                        }
                        (None, Some(a)) => {
                            finite(out, &k("angle_deg"), *a);
                            if *rate_dps == 0.0 || *a == 0.0 || a.signum() != rate_dps.signum() {
                                out.push(invalid(
                                    k("angle_deg"),
                                    format!(
                                        "{a} deg cannot be reached at rate_dps = {rate_dps} \
                                         (both must be non-zero with the same sign)"
                                    ),
                                ));
                            }
                        }
                        _ => {
                            out.push(invalid(
                                k("duration_s"),
                                "a turn needs exactly one of duration_s and angle_deg",
                            ));
                        }
                    }
                    if let Some(v) = speed_kn {
                        non_negative(out, &k("speed_kn"), *v);
                    }
                }
            }
        }
        let s = &self.seaway;
        non_negative(out, "sim.seaway.roll_amplitude_deg", s.roll_amplitude_deg);
        non_negative(out, "sim.seaway.pitch_amplitude_deg", s.pitch_amplitude_deg);
        positive(out, "sim.seaway.roll_period_s", s.roll_period_s);
        positive(out, "sim.seaway.pitch_period_s", s.pitch_period_s);
        finite(out, "sim.seaway.heel_deg", s.heel_deg);
        finite(out, "sim.seaway.trim_deg", s.trim_deg);
        if s.heel_deg.abs() + s.roll_amplitude_deg >= 90.0
            || s.trim_deg.abs() + s.pitch_amplitude_deg >= 90.0
        {
            out.push(invalid(
                "sim.seaway",
                "heel/trim plus amplitude must stay below 90 deg",
            ));
        }

        let p = &self.platform;
        all_finite(out, "sim.platform.hard_iron_ut", &p.hard_iron_ut);
        for (i, row) in p.soft_iron.iter().enumerate() {
            all_finite(out, &format!("sim.platform.soft_iron[{i}]"), row);
        }
        let m = nalgebra::Matrix3::from_fn(|i, j| p.soft_iron[i][j]);
        if m.determinant().abs() < 1e-9 {
            out.push(invalid(
                "sim.platform.soft_iron",
                "is singular (no correction can invert it)",
            ));
        }
        if let Some(mag) = &p.magnet {
            finite(out, "sim.platform.magnet.start_s", mag.start_s);
            non_negative(out, "sim.platform.magnet.duration_s", mag.duration_s);
            all_finite(out, "sim.platform.magnet.field_ut", &mag.field_ut);
        }

        let b = &self.bridge;
        for a in 0..3 {
            positive(
                out,
                &format!("sim.bridge.sensitivity_mv_per_v_per_g[{a}]"),
                b.sensitivity_mv_per_v_per_g[a],
            );
            positive(out, &format!("sim.bridge.amp_gain[{a}]"), b.amp_gain[a]);
        }
        positive(out, "sim.bridge.bridge_v", b.bridge_v);
        all_finite(out, "sim.bridge.offset_mv", &b.offset_mv);
        all_finite(
            out,
            "sim.bridge.offset_tempco_mv_per_c",
            &b.offset_tempco_mv_per_c,
        );
        finite(
            out,
            "sim.bridge.sensitivity_tempco_ppm_per_c",
            b.sensitivity_tempco_ppm_per_c,
        );
        all_finite(
            out,
            "sim.bridge.sensitivity_tempco_mismatch_ppm_per_c",
            &b.sensitivity_tempco_mismatch_ppm_per_c,
        );
        non_negative(out, "sim.bridge.noise_ug", b.noise_ug);
        positive(out, "sim.bridge.full_scale_mg", b.full_scale_mg);
        non_negative(out, "sim.bridge.linearity_pct_fs", b.linearity_pct_fs);
        non_negative(out, "sim.bridge.hysteresis_pct_fs", b.hysteresis_pct_fs);
        non_negative(
            out,
            "sim.bridge.repeatability_pct_fs",
            b.repeatability_pct_fs,
        );

        let a = &self.adc;
        if !(2..=30).contains(&a.bits) {
            out.push(invalid(
                "sim.adc.bits",
                format!("must be within 2..30 (got {})", a.bits),
            ));
        }
        positive(out, "sim.adc.range_v", a.range_v);
        finite(out, "sim.adc.midscale_v", a.midscale_v);

        let t = &self.temperature;
        finite(out, "sim.temperature.start_c", t.start_c);
        finite(out, "sim.temperature.reference_c", t.reference_c);
        finite(out, "sim.temperature.ramp_c_per_min", t.ramp_c_per_min);
        non_negative(out, "sim.temperature.sine_amplitude_c", t.sine_amplitude_c);
        positive(out, "sim.temperature.sine_period_s", t.sine_period_s);

        let ts = &self.tilt;
        non_negative(out, "sim.tilt.time_constant_s", ts.time_constant_s);
        all_finite(out, "sim.tilt.offset_deg", &ts.offset_deg);
        all_finite(out, "sim.tilt.gain_error_pct", &ts.gain_error_pct);
        all_finite(out, "sim.tilt.cross_axis_pct", &ts.cross_axis_pct);
        all_finite(out, "sim.tilt.zero_counts", &ts.zero_counts);
        all_finite(out, "sim.tilt.lever_arm_m", &ts.lever_arm_m);
        for i in 0..2 {
            let k = ts.counts_per_deg[i];
            if !k.is_finite() || k == 0.0 {
                out.push(invalid(
                    format!("sim.tilt.counts_per_deg[{i}]"),
                    format!("must be finite and non-zero (got {k})"),
                ));
            }
        }
        if let Some(a) = &self.accel {
            for (k, m) in a.problems() {
                out.push(invalid(k, m));
            }
        }
        if let Some(g) = &self.gyro {
            for (k, m) in g.problems() {
                out.push(invalid(k, m));
            }
        }
        if !(2..=24).contains(&ts.bits) {
            out.push(invalid(
                "sim.tilt.bits",
                format!("must be within 2..24 (got {})", ts.bits),
            ));
        }
        std::mem::take(out)
    }
}
