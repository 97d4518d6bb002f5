//! `heading_sigma` against the actual heading error over long simulator
//! runs (a 1-sigma should cover about 68 % of the errors), and the magnetic
//! disturbance detector against a magnet brought near the compass.
//!
//! The core is configured as a user would configure it for the simulated
//! parts: the sensor figures of the simulated bridge, converter and tilt
//! sensor (derived below from the simulator's configuration), and the
//! expected field of the place (the daemon takes it from the World Magnetic
//! Model; here it is the simulator's Earth field).
//!
//! `cargo test --release --test sim_sigma -- --nocapture` prints the tables
//! for docs/performance.md, each also gyro-aided (the simulator's
//! `[sim.gyro]` at its defaults, an ICM-20948-class part at 100 Hz).

use compassd::acquisition::{run_offline, Truth};
use compassd::core::heading::wrap180;
use compassd::core::{Attitude, Compass, CompassConfig, ExpectedField, StatusLetter};
use compassd::sim::{
    matching_compass_config, GyroSensorConfig, Leg, MagnetConfig, SimConfig, SimSource, Simulator,
    DEFAULT_FIELD_NED_UT, UT_PER_GAUSS,
};

/// A field of dip 80.0 degrees (57 uT, high Arctic), NED microtesla.
const POLAR_FIELD_NED_UT: [f64; 3] = [9.9, 0.0, 56.1];
/// Half an hour of the default scenario (turns and straights, seaway, a
/// temperature ramp of 0.5 degC/min).
const LONG_S: f64 = 1800.0;
/// Start-up left out of the statistics, s.
const SKIP_S: f64 = 5.0;

fn rss(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// The simulated magnetometer's 1-sigma field error per axis, microtesla,
/// for one full set/reset sample `(set - reset) / 2`: the per-pulse
/// repeatability and the noise do not flip with the strap, so two
/// independent draws halve to 1/sqrt 2; two conversions of the ADC, each
/// with LSB/sqrt 12, likewise; the linearity peak taken as RMS over the
/// headings (1/sqrt 2); hysteresis restarts at every pulse and stays.
fn sim_field_sigma_ut(cfg: &SimConfig, sim: &Simulator) -> f64 {
    let b = &cfg.bridge;
    let fs_mg = b.full_scale_mg;
    let repeat_mg = b.repeatability_pct_fs / 100.0 * fs_mg / 2f64.sqrt();
    let noise_mg = b.noise_ug / 1000.0 / 2f64.sqrt();
    let linearity_mg = b.linearity_pct_fs / 100.0 * fs_mg / 2f64.sqrt();
    let lsb_ut = sim.counts_to_volts() / sim.sensitivity_v_per_ut()[0];
    let lsb_mg = lsb_ut / UT_PER_GAUSS * 1000.0;
    let quant_mg = lsb_mg / 12f64.sqrt() / 2f64.sqrt();
    rss(&[repeat_mg, noise_mg, linearity_mg, quant_mg]) / 1000.0 * UT_PER_GAUSS
}

/// The simulated tilt sensor's 1-sigma error per axis, degrees: offset,
/// gain error on the seaway's RMS angle of that axis, cross-axis leak of the
/// other axis's RMS angle; the two axes' RMS (the core takes one figure).
fn sim_tilt_sigma_deg(cfg: &SimConfig) -> f64 {
    let t = &cfg.tilt;
    let rms_angle = [
        cfg.seaway.pitch_amplitude_deg / 2f64.sqrt(),
        cfg.seaway.roll_amplitude_deg / 2f64.sqrt(),
    ];
    let axis = |i: usize| {
        rss(&[
            t.offset_deg[i],
            t.gain_error_pct[i] / 100.0 * rms_angle[i],
            t.cross_axis_pct[i] / 100.0 * rms_angle[1 - i],
        ])
    };
    ((axis(0).powi(2) + axis(1).powi(2)) / 2.0).sqrt()
}

/// The core for a simulator: matched to it, told the place's field, and
/// given the simulated parts' error figures (or left at the seed's figures
/// with `seed_figures`).
fn core_for(cfg: &SimConfig, sim: &Simulator, seed_figures: bool) -> CompassConfig {
    let mut core = matching_compass_config(sim).unwrap();
    let [n, e, d] = sim.earth_ned_ut();
    core.expected_field = Some(ExpectedField {
        total_ut: (n * n + e * e + d * d).sqrt(),
        dip_deg: sim.dip_deg(),
    });
    if !seed_figures {
        core.field_sigma_ut = sim_field_sigma_ut(cfg, sim);
        core.tilt_sigma_deg = sim_tilt_sigma_deg(cfg);
        // The simulated lag is exactly first order with the configured tau:
        // what the lead term leaves is its own discretisation (a backward
        // difference at 10 Hz), about 4 % of the lag error (the accuracy
        // table's "only tilt_lag" row: 0.04 deg of heading from 0.018 deg
        // of tilt at a mean tilt rate of 1.5 deg/s, against 0.45 deg of
        // uncompensated lag).
        core.motion.tilt_sensor_tau_uncertainty = 0.04;
    }
    core
}

fn run(cfg: &SimConfig, seconds: f64, seed_figures: bool) -> Vec<(Attitude, Truth)> {
    let sim = Simulator::new(cfg, DEFAULT_FIELD_NED_UT).unwrap();
    let mut compass = Compass::new(core_for(cfg, &sim, seed_figures));
    let cycles = (seconds * cfg.mag_rate_hz).round() as usize;
    run_offline(&mut SimSource::new(sim), &mut compass, 0.0, cycles)
        .into_iter()
        .map(|(a, t)| {
            (
                a,
                t.expect("the simulator sends the truth with every sample"),
            )
        })
        .collect()
}

/// Coverage statistics of a set of reports.
#[derive(Debug, Clone, Copy)]
struct Coverage {
    reports: usize,
    /// Fraction with |error| <= heading_sigma.
    covered: f64,
    error_rms_deg: f64,
    sigma_rms_deg: f64,
}

fn coverage<'a>(reports: impl Iterator<Item = &'a (Attitude, Truth)>) -> Coverage {
    let (mut n, mut inside, mut e2, mut s2) = (0usize, 0usize, 0.0, 0.0);
    for (a, t) in reports {
        if a.flags.heading_invalid {
            continue;
        }
        let Some(h) = a.heading_deg else { continue };
        let e = wrap180(h - t.heading_deg);
        n += 1;
        if e.abs() <= a.heading_sigma_deg {
            inside += 1;
        }
        e2 += e * e;
        s2 += a.heading_sigma_deg.powi(2);
    }
    let d = n.max(1) as f64;
    Coverage {
        reports: n,
        covered: inside as f64 / d,
        error_rms_deg: (e2 / d).sqrt(),
        sigma_rms_deg: (s2 / d).sqrt(),
    }
}

/// (all, straight, dynamic) after the start-up.
fn split(r: &[(Attitude, Truth)]) -> (Coverage, Coverage, Coverage) {
    let after = || r.iter().filter(|(a, _)| a.t_s >= SKIP_S);
    (
        coverage(after()),
        coverage(after().filter(|(a, _)| !a.flags.dynamic)),
        coverage(after().filter(|(a, _)| a.flags.dynamic)),
    )
}

fn print_header(title: &str) {
    println!("{title}");
    println!(
        "| run | reports | heading error RMS, deg | heading_sigma RMS, deg | \\|error\\| <= sigma | straight | turning (dynamic) |"
    );
    println!("|---|---|---|---|---|---|---|");
}

fn print_row(name: &str, (all, straight, dynamic): (Coverage, Coverage, Coverage)) {
    println!(
        "| {name} | {} | {:.3} | {:.3} | {:.1} % | {:.1} % | {:.1} % |",
        all.reports,
        all.error_rms_deg,
        all.sigma_rms_deg,
        100.0 * all.covered,
        100.0 * straight.covered,
        100.0 * dynamic.covered
    );
}

#[test]
fn heading_sigma_covers_about_68_pct_of_errors_over_long_runs() {
    let default = SimConfig::default();
    let sim = Simulator::new(&default, DEFAULT_FIELD_NED_UT).unwrap();
    println!(
        "simulated parts: field {:.4} uT per axis, tilt {:.4} deg per axis",
        sim_field_sigma_ut(&default, &sim),
        sim_tilt_sigma_deg(&default)
    );
    let polar = SimConfig {
        field_ned_ut: Some(POLAR_FIELD_NED_UT),
        ..default.clone()
    };
    let no_gps = SimConfig {
        gps: false,
        ..default.clone()
    };
    let runs = [
        ("default scenario, dip 65.9, GPS speed", &default, false),
        ("the same, dip 80.0", &polar, false),
        (
            "the same, dip 65.9, no GPS (turns uncorrected)",
            &no_gps,
            false,
        ),
    ];
    print_header(&format!(
        "{} min of the default scenario (four 3 deg/s quarter turns at 6 kn with a minute straight between, \
         seaway, temperature ramp 0.5 degC/min, every simulator error on):",
        LONG_S / 60.0
    ));
    let mut results = Vec::new();
    for (name, cfg, seed) in runs {
        let s = split(&run(cfg, LONG_S, seed));
        print_row(name, s);
        results.push((name, s));
    }
    let seed_defaults = split(&run(&default, LONG_S, true));
    print_row(
        "default scenario, the core's default (seed) error figures",
        seed_defaults,
    );

    for (name, (all, straight, dynamic)) in &results {
        assert!(all.reports > 17_000, "{name}: {}", all.reports);
        // About 68 %: neither a sigma that hides errors nor one so large
        // that it says nothing.
        assert!(
            (0.55..=0.85).contains(&all.covered),
            "{name}: {:.3} of errors within heading_sigma",
            all.covered
        );
        assert!(
            (0.55..=0.85).contains(&straight.covered),
            "{name}: straight {:.3}",
            straight.covered
        );
        // Turning, the uncorrected error is a bias of the size of the whole
        // apparent roll: still covered at least half of the time.
        assert!(
            (0.5..=0.95).contains(&dynamic.covered),
            "{name}: turning {:.3}",
            dynamic.covered
        );
        assert!(
            (0.7..1.6).contains(&(all.sigma_rms_deg / all.error_rms_deg)),
            "{name}: sigma {} vs error {}",
            all.sigma_rms_deg,
            all.error_rms_deg
        );
    }
    // Near the pole the same sensors are worse, and heading_sigma says so.
    let (_, (dip66, _, _)) = results[0];
    let (_, (dip80, _, _)) = results[1];
    assert!(dip80.error_rms_deg > 1.8 * dip66.error_rms_deg);
    assert!(dip80.sigma_rms_deg > 1.8 * dip66.sigma_rms_deg);
    // Without speed the turns are uncorrected: larger errors, larger sigma.
    let (_, (_, _, turning_no_gps)) = results[2];
    let (_, (_, _, turning_gps)) = results[0];
    assert!(turning_no_gps.error_rms_deg > 3.0 * turning_gps.error_rms_deg);
    assert!(turning_no_gps.sigma_rms_deg > 3.0 * turning_gps.sigma_rms_deg);
    // The seed's figures describe worse parts than the simulated ones: with
    // them heading_sigma is conservative, never optimistic.
    assert!(seed_defaults.0.covered >= results[0].1 .0.covered);
}

#[test]
fn heading_sigma_through_a_temperature_ramp_stays_honest() {
    // The bridge sensitivity falls 0.27 %/degC: over 30 min of the 0.5
    // degC/min ramp the field reads 4 % low and the calibrated hard iron is
    // 4 % too large, a heading error growing to half a degree. The core sees
    // the field strength fall against the expected one and widens the sigma.
    let r = run(&SimConfig::default(), LONG_S, false);
    let block = |t0: f64, t1: f64| coverage(r.iter().filter(|(a, _)| a.t_s >= t0 && a.t_s < t1));
    let first = block(SKIP_S, 600.0);
    let last = block(1200.0, LONG_S);
    println!(
        "first 10 min: error RMS {:.3}, sigma RMS {:.3}, covered {:.1} %; last 10 min: \
         error RMS {:.3}, sigma RMS {:.3}, covered {:.1} %",
        first.error_rms_deg,
        first.sigma_rms_deg,
        100.0 * first.covered,
        last.error_rms_deg,
        last.sigma_rms_deg,
        100.0 * last.covered
    );
    assert!(last.error_rms_deg > 1.5 * first.error_rms_deg);
    assert!(last.sigma_rms_deg > 1.5 * first.sigma_rms_deg);
    for c in [first, last] {
        assert!((0.55..=0.85).contains(&c.covered), "{c:?}");
    }
}

/// Straight on 000 in the default seaway with a magnet near the compass
/// from 20 s to 40 s.
fn magnet_run(field_ut: [f64; 3]) -> Vec<(Attitude, Truth)> {
    magnet_run_with(field_ut, None)
}

/// The same, with `gyro` as the simulator's `[sim.gyro]`.
fn magnet_run_with(field_ut: [f64; 3], gyro: Option<GyroSensorConfig>) -> Vec<(Attitude, Truth)> {
    let cfg = SimConfig {
        gyro,
        scenario: vec![Leg::Steady {
            heading_deg: Some(0.0),
            duration_s: 60.0,
            speed_kn: None,
        }],
        platform: compassd::sim::PlatformConfig {
            magnet: Some(MagnetConfig {
                start_s: 20.0,
                duration_s: 20.0,
                field_ut,
            }),
            ..SimConfig::default().platform
        },
        ..SimConfig::default()
    };
    run(&cfg, 60.0, false)
}

#[test]
fn a_magnet_raises_the_disturbance_flag_letters_and_stops_the_heading_at_alarm() {
    let [n, e, d] = DEFAULT_FIELD_NED_UT;
    let total = (n * n + e * e + d * d).sqrt();
    // Body Z is down: on a level boat a magnet's vertical field adds to or
    // takes from the Earth's vertical 44.6 uT.
    let cases = [
        // +6 uT down: 54.4 uT, +11 %: high warning.
        ([0.0, 0.0, 6.0], StatusLetter::O),
        // +15 uT down: 62.9 uT, +29 %: high alarm.
        ([0.0, 0.0, 15.0], StatusLetter::P),
        // -8 uT: 41.7 uT, -15 % (and the dip 4.5 deg low): low warning.
        ([0.0, 0.0, -8.0], StatusLetter::M),
        // -17 uT: 34.1 uT, -30 %: low alarm.
        ([0.0, 0.0, -17.0], StatusLetter::L),
        // 6 uT ahead and 6 to starboard: 52.0 uT (+6.3 %, under the
        // warning), but the horizontal field grows to 26.6 uT and the dip
        // falls 6.7 deg: low dip warning. The athwartships half turns the
        // heading by atan(6 / 26.0) = 13.0 deg.
        ([6.0, 6.0, 0.0], StatusLetter::M),
    ];
    println!("magnet near the compass from 20 s to 40 s, straight on 000 in the seaway:");
    println!("| magnet, body uT | field, uT (expected {total:.1}) | letter | heading valid | heading_sigma before / with, deg | max heading error with, deg |");
    println!("|---|---|---|---|---|---|");
    let mut max_errors = Vec::new();
    for (field_ut, letter) in cases {
        let r = magnet_run(field_ut);
        let before: Vec<_> = r
            .iter()
            .filter(|(a, _)| (SKIP_S..19.9).contains(&a.t_s))
            .collect();
        // The field and dip are averaged over 1 s before comparison.
        let with: Vec<_> = r
            .iter()
            .filter(|(a, _)| (25.0..39.9).contains(&a.t_s))
            .collect();
        let after: Vec<_> = r.iter().filter(|(a, _)| a.t_s >= 45.0).collect();
        for (a, _) in before.iter().chain(&after) {
            assert_eq!(a.mag_st, StatusLetter::N, "{:.1} s", a.t_s);
            assert!(!a.flags.magnetic_disturbance && !a.flags.heading_invalid);
        }
        let alarm = letter.is_alarm();
        for (a, _) in &with {
            assert_eq!(a.mag_st, letter, "{field_ut:?} at {:.1} s", a.t_s);
            assert!(a.flags.magnetic_disturbance);
            assert_eq!(a.flags.heading_invalid, alarm, "{field_ut:?}");
        }
        let mean = |w: &[&(Attitude, Truth)], f: &dyn Fn(&Attitude) -> f64| {
            w.iter().map(|(a, _)| f(a)).sum::<f64>() / w.len() as f64
        };
        let sigma_before = mean(&before, &|a| a.heading_sigma_deg);
        let sigma_with = mean(&with, &|a| a.heading_sigma_deg);
        let err_max = with
            .iter()
            .map(|(a, t)| wrap180(a.heading_deg.unwrap() - t.heading_deg).abs())
            .fold(0.0f64, f64::max);
        println!(
            "| {field_ut:?} | {:.1} | {} | {} | {sigma_before:.2} / {sigma_with:.2} | {err_max:.2} |",
            mean(&with, &|a| a.field_ut),
            letter.as_char(),
            if alarm { "no" } else { "yes" }
        );
        // An unknown field of the size of the mismatch can turn the heading
        // far more than the sensors' own errors.
        assert!(
            sigma_with > 10.0 * sigma_before,
            "{sigma_with} vs {sigma_before}"
        );
        // And the actual error stays within two of it (the magnet across
        // the field is as large as the one along it seen in the mismatch).
        let err_max = with
            .iter()
            .map(|(a, t)| wrap180(a.heading_deg.unwrap() - t.heading_deg).abs())
            .fold(0.0f64, f64::max);
        assert!(err_max < 2.0 * sigma_with, "{err_max} vs {sigma_with}");
        max_errors.push(err_max);
    }
    // A vertical magnet turns the heading only through the seaway's tilt; the
    // one with a part across the field turns it for real.
    assert!(max_errors[..4].iter().all(|e| *e < 3.0), "{max_errors:?}");
    assert!((max_errors[4] - 13.0).abs() < 1.5, "{max_errors:?}");
}

#[test]
fn a_magnet_across_the_field_is_what_no_magnitude_check_can_see() {
    // The known limit, shown rather than hidden: 8 uT athwartships on a
    // course of 000 is nearly perpendicular to the horizontal field. It turns
    // the heading by atan(8 / 20) = 22 deg while the strength changes by
    // 1.3 % and the dip by 1.7 deg, both under the warning thresholds.
    let r = magnet_run([0.0, 8.0, 0.0]);
    let with: Vec<_> = r
        .iter()
        .filter(|(a, _)| (25.0..39.9).contains(&a.t_s))
        .collect();
    let mean_err = with
        .iter()
        .map(|(a, t)| wrap180(a.heading_deg.unwrap() - t.heading_deg))
        .sum::<f64>()
        / with.len() as f64;
    let flagged = with
        .iter()
        .filter(|(a, _)| a.flags.magnetic_disturbance)
        .count();
    println!(
        "8 uT athwartships: heading off by {mean_err:.1} deg, {flagged} of {} reports flagged",
        with.len()
    );
    assert!((mean_err.abs() - 21.8).abs() < 1.0, "{mean_err}");
    assert_eq!(flagged, 0);
}

fn with_gyro(cfg: &SimConfig) -> SimConfig {
    SimConfig {
        gyro: Some(GyroSensorConfig::default()),
        ..cfg.clone()
    }
}

#[test]
fn heading_sigma_with_the_gyro() {
    let default = with_gyro(&SimConfig::default());
    let polar = SimConfig {
        field_ned_ut: Some(POLAR_FIELD_NED_UT),
        ..default.clone()
    };
    let no_gps = SimConfig {
        gps: false,
        ..default.clone()
    };
    print_header(&format!(
        "{} min of the default scenario as above, gyro-aided ([sim.gyro] defaults, 100 Hz):",
        LONG_S / 60.0
    ));
    let mut results = Vec::new();
    for (name, cfg, seed) in [
        (
            "gyro, default scenario, dip 65.9, GPS speed",
            &default,
            false,
        ),
        ("gyro, the same, dip 80.0", &polar, false),
        ("gyro, the same, dip 65.9, no GPS", &no_gps, false),
        (
            "gyro, default scenario, the core's default (seed) error figures",
            &default,
            true,
        ),
    ] {
        let s = split(&run(cfg, LONG_S, seed));
        print_row(name, s);
        results.push((name, s));
    }
    for (name, (all, _, _)) in &results {
        assert!(all.reports > 17_000, "{name}: {}", all.reports);
        assert!(all.covered > 0.0 && all.error_rms_deg > 0.0, "{name}");
    }
}

#[test]
fn a_magnet_with_and_without_the_gyro() {
    let [n, e, d] = DEFAULT_FIELD_NED_UT;
    let total = (n * n + e * e + d * d).sqrt();
    println!("magnet near the compass from 20 s to 40 s, straight on 000 in the seaway, with and without [sim.gyro] (defaults, 100 Hz):");
    println!("| magnet, body uT | gyro | field, uT (expected {total:.1}) | letters | heading valid | gyro_hold | heading_sigma before / with, deg | heading error with: mean, max, deg | max heading error 40-60 s, deg |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for field_ut in [
        [0.0, 0.0, 6.0],
        [0.0, 0.0, 15.0],
        [0.0, 0.0, -8.0],
        [0.0, 0.0, -17.0],
        [6.0, 6.0, 0.0],
        [0.0, 8.0, 0.0],
    ] {
        for gyro in [false, true] {
            let r = magnet_run_with(field_ut, gyro.then(GyroSensorConfig::default));
            let before: Vec<_> = r
                .iter()
                .filter(|(a, _)| (SKIP_S..19.9).contains(&a.t_s))
                .collect();
            let with: Vec<_> = r
                .iter()
                .filter(|(a, _)| (20.0..39.95).contains(&a.t_s))
                .collect();
            let after: Vec<_> = r.iter().filter(|(a, _)| a.t_s >= 40.0).collect();
            let share = |f: &dyn Fn(&Attitude) -> bool| {
                100.0 * with.iter().filter(|(a, _)| f(a)).count() as f64 / with.len() as f64
            };
            let mean = |w: &[&(Attitude, Truth)], f: &dyn Fn(&Attitude) -> f64| {
                w.iter().map(|(a, _)| f(a)).sum::<f64>() / w.len() as f64
            };
            let err = |a: &Attitude, t: &Truth| wrap180(a.heading_deg.unwrap() - t.heading_deg);
            let mut letters: Vec<char> = with.iter().map(|(a, _)| a.mag_st.as_char()).collect();
            letters.sort();
            letters.dedup();
            let err_mean = with.iter().map(|(a, t)| err(a, t)).sum::<f64>() / with.len() as f64;
            let err_max = with
                .iter()
                .map(|(a, t)| err(a, t).abs())
                .fold(0.0f64, f64::max);
            let after_max = after
                .iter()
                .map(|(a, t)| err(a, t).abs())
                .fold(0.0f64, f64::max);
            println!(
                "| {field_ut:?} | {} | {:.1} | {} | {:.0} % | {:.0} % | {:.2} / {:.2} | {err_mean:.2}, {err_max:.2} | {after_max:.2} |",
                if gyro { "yes" } else { "no" },
                mean(&with, &|a| a.field_ut),
                letters.into_iter().collect::<String>(),
                share(&|a| !a.flags.heading_invalid),
                share(&|a| a.flags.gyro_hold),
                mean(&before, &|a| a.heading_sigma_deg),
                mean(&with, &|a| a.heading_sigma_deg),
            );
            assert!(with.len() >= 195, "{}", with.len());
        }
    }
}
