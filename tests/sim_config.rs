//! The `[sim]` section as the daemon embeds it: every key parses, unknown
//! keys are refused at every level, and bad values name their key.

use compassd::sim::{Leg, SimConfig, SimError, Simulator, DEFAULT_FIELD_NED_UT};
use serde::Deserialize;

/// The daemon's file, reduced to the one section.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    sim: SimConfig,
}

fn parse(text: &str) -> Result<SimConfig, String> {
    toml::from_str::<File>(text)
        .map(|f| f.sim)
        .map_err(|e| e.to_string())
}

const FULL: &str = r#"
[sim]
seed = 42
publish_truth = true
mag_rate_hz = 20
tilt_rate_hz = 5
gps = false
lat_deg = 37.8
lon_deg = -122.4
alt_km = 0.01
date = "2027-01-15"
field_ned_ut = [22.0, 5.0, 42.0]
mounting = "y-forward,z-up"
speed_kn = 4.5
initial_heading_deg = 10

[[sim.scenario]]
kind = "steady"
heading_deg = 90
duration_s = 30
speed_kn = 6

[[sim.scenario]]
kind = "turn"
rate_dps = -2.5
angle_deg = -90

[[sim.scenario]]
kind = "turn"
rate_dps = 3
duration_s = 10

[sim.seaway]
roll_amplitude_deg = 5
roll_period_s = 7
pitch_amplitude_deg = 2
pitch_period_s = 5
heel_deg = 3
trim_deg = -1

[sim.platform]
hard_iron_ut = [30.0, -12.0, 5.0]
soft_iron = [[1.1, 0.05, 0.0], [0.05, 0.9, 0.0], [0.0, 0.0, 1.0]]

[sim.platform.magnet]
start_s = 100
duration_s = 20
field_ut = [5.0, 5.0, 0.0]

[sim.bridge]
sensitivity_mv_per_v_per_g = [1.0, 0.95, 1.05]
bridge_v = 3.3
amp_gain = [100.0, 100.0, 120.0]
offset_mv = [-10.0, 2.5, 11.25]
offset_tempco_mv_per_c = [0.01, 0.02, -0.01]
sensitivity_tempco_ppm_per_c = -3000
sensitivity_tempco_mismatch_ppm_per_c = [0.0, 10.0, -10.0]
noise_ug = 50
full_scale_mg = 1000
linearity_pct_fs = 0.1
hysteresis_pct_fs = 0.06
repeatability_pct_fs = 0.1

[sim.adc]
bits = 16
range_v = 2.048
unipolar = true
midscale_v = 2.048

[sim.temperature]
start_c = 5
reference_c = 25
ramp_c_per_min = 0
sine_amplitude_c = 3
sine_period_s = 3600

[sim.tilt]
time_constant_s = 0.5
offset_deg = [0.1, -0.1]
gain_error_pct = [1.0, -1.0]
cross_axis_pct = [0.5, 0.5]
zero_counts = [33234, 32768]
counts_per_deg = [358.1, -350.0]
bits = 16
lever_arm_m = [0.5, 0.0, -2.0]

[sim.errors]
noise = false
linearity = true
hysteresis = false
repeatability = true
temperature = false
quantization = true
tilt_sensor = false
tilt_lag = true
turn_acceleration = false
gyro_bias = false
gyro_noise = true
gyro_scale = false

[sim.gyro]
rate_hz = 200
bias_dps = [0.1, 0.2, -0.3]
bias_instability_dps = 0.02
bias_correlation_s = 50
noise_dps_per_sqrt_hz = 0.01
scale_error = [0.001, -0.002, 0.003]
"#;

#[test]
fn every_key_parses() {
    let c = parse(FULL).unwrap();
    c.validate().unwrap();
    assert_eq!(c.seed, 42);
    assert!(c.publish_truth && !c.gps);
    assert_eq!(c.date().unwrap().to_string(), "2027-01-15");
    assert_eq!(c.scenario.len(), 3);
    assert_eq!(
        c.scenario[1],
        Leg::Turn {
            rate_dps: -2.5,
            duration_s: None,
            angle_deg: Some(-90.0),
            speed_kn: None
        }
    );
    assert_eq!(c.scenario[1].duration_s(), 36.0);
    assert_eq!(
        c.platform.magnet.as_ref().unwrap().field_ut,
        [5.0, 5.0, 0.0]
    );
    assert_eq!(c.adc.bits, 16);
    assert!(c.adc.unipolar);
    assert_eq!(c.tilt.counts_per_deg, [358.1, -350.0]);
    assert!(!c.errors.noise && c.errors.tilt_lag && !c.errors.turn_acceleration);
    assert!(!c.errors.gyro_bias && c.errors.gyro_noise && !c.errors.gyro_scale);
    let g = c.gyro.as_ref().unwrap();
    assert_eq!(g.rate_hz, 200.0);
    assert_eq!(g.bias_dps, [0.1, 0.2, -0.3]);
    assert_eq!(g.bias_instability_dps, 0.02);
    assert_eq!(g.bias_correlation_s, 50.0);
    assert_eq!(g.noise_dps_per_sqrt_hz, 0.01);
    assert_eq!(g.scale_error, [0.001, -0.002, 0.003]);
    // The override wins over the model's field.
    let sim = Simulator::new(&c, DEFAULT_FIELD_NED_UT).unwrap();
    assert_eq!(sim.earth_ned_ut(), [22.0, 5.0, 42.0]);
    assert!((sim.declination_deg() - 5f64.atan2(22.0).to_degrees()).abs() < 1e-12);
    // 1.0 mV/V/G x 3.3 V x 100 = 0.33 V/G = 3.3 mV/uT.
    assert!((sim.sensitivity_v_per_ut()[0] - 0.0033).abs() < 1e-15);
    assert_eq!(sim.counts_to_volts(), 4.096 / 65536.0);
}

#[test]
fn an_empty_section_is_the_seed_defaults() {
    let c = parse("[sim]\n").unwrap();
    assert_eq!(c, SimConfig::default());
    assert_eq!(SimConfig::from_toml_str("").unwrap(), SimConfig::default());
    // A partial table keeps the other defaults of that table.
    // No [sim.gyro]: no gyro; an empty one: the ICM-20948-class model.
    assert_eq!(SimConfig::default().gyro, None);
    let c = parse("[sim.gyro]\n").unwrap();
    assert_eq!(c.gyro, Some(compassd::sim::GyroSensorConfig::default()));
    let c = parse("[sim.bridge]\nnoise_ug = 10\n").unwrap();
    assert_eq!(c.bridge.noise_ug, 10.0);
    assert_eq!(c.bridge.linearity_pct_fs, 0.05);
    assert_eq!(
        SimConfig::ideal().errors,
        compassd::sim::SimErrors::all(false)
    );
}

#[test]
fn unknown_keys_are_refused_at_every_level() {
    for (text, key) in [
        ("[sim]\nsede = 1\n", "sede"),
        ("[sim.seaway]\nroll_deg = 1\n", "roll_deg"),
        ("[sim.platform]\nhard_iron = [1.0, 2.0, 3.0]\n", "hard_iron"),
        ("[sim.platform.magnet]\nfield = [1.0, 2.0, 3.0]\n", "field"),
        ("[sim.bridge]\nnoise = 1\n", "noise"),
        ("[sim.adc]\nvref = 1\n", "vref"),
        ("[sim.temperature]\nramp = 1\n", "ramp"),
        ("[sim.tilt]\ntau_s = 1\n", "tau_s"),
        ("[sim.errors]\nmagnet = false\n", "magnet"),
        ("[sim.gyro]\nbias_instability = 0.1\n", "bias_instability"),
        (
            "[[sim.scenario]]\nkind = \"steady\"\nduration_s = 1\nrate_dps = 3\n",
            "rate_dps",
        ),
        (
            "[[sim.scenario]]\nkind = \"zigzag\"\nduration_s = 1\n",
            "zigzag",
        ),
    ] {
        let e = parse(text).unwrap_err();
        assert!(e.contains(key), "{text:?}: {e}");
        // toml reports the line.
        assert!(e.contains("line"), "{text:?}: {e}");
    }
}

#[test]
fn bad_values_name_their_key() {
    let check = |text: &str, key: &str| {
        let e = SimConfig::from_toml_str(text).unwrap_err();
        assert!(
            matches!(&e, SimError::Invalid { key: k, .. } if k == key),
            "{text:?}: {e}"
        );
        assert!(e.to_string().starts_with(key), "{e}");
    };
    check("mag_rate_hz = 0", "sim.mag_rate_hz");
    check("lat_deg = 91", "sim.lat_deg");
    check("date = \"2026-13-01\"", "sim.date");
    check("mounting = \"x-forward,x-down\"", "sim.mounting");
    check("field_ned_ut = [0.0, 0.0, 50.0]", "sim.field_ned_ut");
    check(
        "[[scenario]]\nkind = \"steady\"\nduration_s = -1\n",
        "sim.scenario[0].duration_s",
    );
    check(
        "[[scenario]]\nkind = \"turn\"\nrate_dps = 3\n",
        "sim.scenario[0].duration_s",
    );
    check(
        "[[scenario]]\nkind = \"turn\"\nrate_dps = 3\nangle_deg = -90\n",
        "sim.scenario[0].angle_deg",
    );
    check(
        "[platform]\nsoft_iron = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]]\n",
        "sim.platform.soft_iron",
    );
    check("[adc]\nbits = 40\n", "sim.adc.bits");
    check("[gyro]\nrate_hz = 0\n", "sim.gyro.rate_hz");
    check("[gyro]\nrate_hz = 2001\n", "sim.gyro.rate_hz");
    check(
        "[gyro]\nbias_dps = [0.0, nan, 0.0]\n",
        "sim.gyro.bias_dps[1]",
    );
    check(
        "[gyro]\nbias_instability_dps = -0.1\n",
        "sim.gyro.bias_instability_dps",
    );
    check(
        "[gyro]\nbias_correlation_s = inf\n",
        "sim.gyro.bias_correlation_s",
    );
    check(
        "[gyro]\nnoise_dps_per_sqrt_hz = -1\n",
        "sim.gyro.noise_dps_per_sqrt_hz",
    );
    check(
        "[gyro]\nscale_error = [0.0, -0.5, 0.0]\n",
        "sim.gyro.scale_error[1]",
    );
    check(
        "[tilt]\ncounts_per_deg = [358.1, 0.0]\n",
        "sim.tilt.counts_per_deg[1]",
    );
    check("[seaway]\nroll_period_s = 0\n", "sim.seaway.roll_period_s");
    check(
        "[seaway]\nheel_deg = 80\nroll_amplitude_deg = 15\n",
        "sim.seaway",
    );
    // No horizontal field from the model either.
    let e = Simulator::new(&SimConfig::default(), [0.0, 0.0, 50.0]).unwrap_err();
    assert!(e.to_string().contains("horizontal"), "{e}");
}
