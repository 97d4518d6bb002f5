//! The turn scenario of the performance figures, on the simulator through
//! the real acquisition and core path: a boat at 6 knots, 60 s straight on
//! 000, then a steady 3 degrees-per-second starboard turn for 60 s (000 round
//! to 180) in the default seaway (roll 3 deg / 8 s, pitch 1.5 deg / 6 s),
//! every simulated sensor error on, in the default Solent field (dip 65.9).
//! Heading error during the turn with and without the core's turn
//! compensation, the same at dip 80, and the dynamics detector when no
//! speed is known.
//!
//! `cargo test --release --test sim_turn -- --nocapture` prints the tables
//! for docs/performance.md, the same turn gyro-aided among them (the
//! simulator's `[sim.gyro]` at its defaults, an ICM-20948-class part at
//! 100 Hz).

use compassd::acquisition::{run_offline, Truth};
use compassd::core::error_model::tilt_heading_error_deg;
use compassd::core::heading::wrap180;
use compassd::core::{Attitude, Compass, CompassConfig};
use compassd::sim::{
    matching_compass_config, GyroSensorConfig, Leg, SimConfig, SimSource, Simulator,
    DEFAULT_FIELD_NED_UT, MPS_PER_KNOT,
};

const G: f64 = 9.80665;
/// Straight on 000 before the turn, s.
const LEAD_IN_S: f64 = 60.0;
/// The turn: 3 deg/s for 60 s.
const TURN_S: f64 = 60.0;
const RATE_DPS: f64 = 3.0;
/// Straight again after the turn, s.
const LEAD_OUT_S: f64 = 30.0;
const SPEED_KN: f64 = 6.0;
/// Start-up left out of the statistics, s.
const SKIP_S: f64 = 5.0;
/// A field of dip 80.0 degrees (57 uT, high Arctic), NED microtesla.
const POLAR_FIELD_NED_UT: [f64; 3] = [9.9, 0.0, 56.1];

fn turn_scenario(gps: bool) -> SimConfig {
    SimConfig {
        gps,
        speed_kn: SPEED_KN,
        scenario: vec![
            Leg::Steady {
                heading_deg: Some(0.0),
                duration_s: LEAD_IN_S,
                speed_kn: None,
            },
            Leg::Turn {
                rate_dps: RATE_DPS,
                duration_s: Some(TURN_S),
                angle_deg: None,
                speed_kn: None,
            },
            Leg::Steady {
                heading_deg: None,
                duration_s: LEAD_OUT_S,
                speed_kn: None,
            },
        ],
        ..SimConfig::default()
    }
}

/// Runs the scenario for `seconds` through a core matched to the
/// simulator, with `tweak` applied to its configuration.
fn run(
    cfg: &SimConfig,
    seconds: f64,
    tweak: impl FnOnce(&mut CompassConfig),
) -> Vec<(Attitude, Truth)> {
    let sim = Simulator::new(cfg, DEFAULT_FIELD_NED_UT).unwrap();
    let mut core = matching_compass_config(&sim).unwrap();
    tweak(&mut core);
    let mut compass = Compass::new(core);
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

/// Reports with `t0 <= t < t1` (times are k * 0.1 s in floating point).
fn window(r: &[(Attitude, Truth)], t0: f64, t1: f64) -> Vec<&(Attitude, Truth)> {
    r.iter()
        .filter(|(a, _)| a.t_s >= t0 - 1e-6 && a.t_s < t1 - 1e-6)
        .collect()
}

fn heading_error(a: &Attitude, t: &Truth) -> f64 {
    wrap180(a.heading_deg.expect("declination is configured") - t.heading_deg)
}

/// (RMS, max |error|) of the true heading over `[t0, t1)`, degrees.
fn stats(r: &[(Attitude, Truth)], t0: f64, t1: f64) -> (f64, f64) {
    let w = window(r, t0, t1);
    assert!(!w.is_empty(), "no reports in {t0}..{t1}");
    let e: Vec<f64> = w.iter().map(|(a, t)| heading_error(a, t)).collect();
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    (rms, e.iter().fold(0.0f64, |m, x| m.max(x.abs())))
}

struct Case {
    name: &'static str,
    off_turn: (f64, f64),
    on_turn: (f64, f64),
    off_settled: (f64, f64),
    on_settled: (f64, f64),
    /// The uncompensated RMS that geometry alone predicts.
    predicted_off_rms: f64,
}

fn case(name: &'static str, field: Option<[f64; 3]>) -> Case {
    let cfg = SimConfig {
        field_ned_ut: field,
        ..turn_scenario(true)
    };
    let seconds = LEAD_IN_S + TURN_S;
    let on = run(&cfg, seconds, |c| c.motion.turn_compensation = true);
    let off = run(&cfg, seconds, |c| c.motion.turn_compensation = false);
    let (t0, t1) = (LEAD_IN_S, LEAD_IN_S + TURN_S);
    // The apparent roll of the turn, atan(v w / g) to port, through the
    // exact tilt-compensation geometry at every heading of the turn.
    let v = SPEED_KN * MPS_PER_KNOT;
    let false_roll_deg = -(v * RATE_DPS.to_radians() / G).atan().to_degrees();
    let [n, e, d] = field.unwrap_or(DEFAULT_FIELD_NED_UT);
    let dip_deg = d.atan2(n.hypot(e)).to_degrees();
    let k_max = (TURN_S * 10.0) as usize;
    let predicted_off_rms = ((0..k_max)
        .map(|k| {
            let h = RATE_DPS * k as f64 / 10.0;
            tilt_heading_error_deg(dip_deg, h, 0.0, false_roll_deg).powi(2)
        })
        .sum::<f64>()
        / k_max as f64)
        .sqrt();
    Case {
        name,
        off_turn: stats(&off, t0, t1),
        on_turn: stats(&on, t0, t1),
        off_settled: stats(&off, t0 + 5.0, t1),
        on_settled: stats(&on, t0 + 5.0, t1),
        predicted_off_rms,
    }
}

#[test]
fn turn_compensation_cuts_the_turn_error_at_least_five_times() {
    let cases = [
        case("dip 65.9 (Solent)", None),
        case("dip 80.0", Some(POLAR_FIELD_NED_UT)),
    ];
    println!(
        "6 kn, 3 deg/s starboard turn 000 -> 180 for 60 s after 60 s straight, default seaway, \
         all simulator errors on, GPS speed 1 Hz:"
    );
    println!(
        "| field | turn compensation | turn RMS, deg | turn max, deg | RMS after the first 5 s, deg | max after the first 5 s, deg |"
    );
    println!("|---|---|---|---|---|---|");
    for c in &cases {
        for (label, all, settled) in [
            ("off", c.off_turn, c.off_settled),
            ("on", c.on_turn, c.on_settled),
        ] {
            println!(
                "| {} | {label} | {:.3} | {:.3} | {:.3} | {:.3} |",
                c.name, all.0, all.1, settled.0, settled.1
            );
        }
        println!(
            "| {} | RMS ratio off / on | {:.1} | | {:.1} | |",
            c.name,
            c.off_turn.0 / c.on_turn.0,
            c.off_settled.0 / c.on_settled.0
        );
    }
    for c in &cases {
        println!(
            "{}: geometry alone predicts an uncompensated RMS of {:.3} deg",
            c.name, c.predicted_off_rms
        );
        // The simulator's turn produces the effect: uncompensated, the error
        // is the apparent roll through the tilt-compensation geometry (the
        // other errors add a little in quadrature).
        assert!(
            (c.off_turn.0 - c.predicted_off_rms).abs() < 0.12 * c.predicted_off_rms,
            "{}: uncompensated RMS {} vs geometry {}",
            c.name,
            c.off_turn.0,
            c.predicted_off_rms
        );
        // The target, over the whole turn including its first seconds.
        assert!(
            c.off_turn.0 >= 5.0 * c.on_turn.0,
            "{}: compensation cuts the turn RMS only {:.2} times ({} -> {})",
            c.name,
            c.off_turn.0 / c.on_turn.0,
            c.off_turn.0,
            c.on_turn.0
        );
        assert!(
            c.off_settled.0 >= 5.0 * c.on_settled.0,
            "{}: settled",
            c.name
        );
    }
    // At dip 65.9 the compensated turn is as good as a straight course in
    // this seaway (0.13 deg RMS); what is left at the start of the turn is
    // the one report taken before the rate step was seen.
    let solent = &cases[0];
    assert!(solent.on_turn.0 < 0.25, "{}", solent.on_turn.0);
    assert!(solent.on_settled.1 < 0.6, "{}", solent.on_settled.1);
}

#[test]
fn the_first_report_of_a_turn_is_the_only_one_far_off() {
    // The tracker takes the jump a turn makes in the uncorrected heading as
    // the new rate: from the second report of the turn on, the error is back
    // to the seaway's.
    let cfg = turn_scenario(true);
    let r = run(&cfg, LEAD_IN_S + 3.0, |_| ());
    let first = window(&r, LEAD_IN_S + 0.1, LEAD_IN_S + 0.2);
    assert_eq!(first.len(), 1);
    let e0 = heading_error(&first[0].0, &first[0].1);
    // Seen before the rate: the whole apparent roll, 2.1 deg at 000 (plus
    // the lead term's overshoot on a step).
    assert!(e0 < -2.0 && e0 > -3.0, "first report of the turn: {e0}");
    for (a, t) in window(&r, LEAD_IN_S + 0.2, LEAD_IN_S + 3.0) {
        let e = heading_error(a, t);
        assert!(e.abs() < 0.6, "{:.1} s: {e}", a.t_s);
    }
}

#[test]
fn without_speed_a_turn_is_dynamic_and_heading_sigma_grows() {
    let seconds = LEAD_IN_S + TURN_S + LEAD_OUT_S;
    let no_gps = run(&turn_scenario(false), seconds, |_| ());
    let gps = run(&turn_scenario(true), seconds, |_| ());
    let (t0, t1) = (LEAD_IN_S, LEAD_IN_S + TURN_S);
    // Straight: never dynamic (the seaway's tilt rates stay below the
    // threshold, the heading's rate below 1 deg/s).
    let straight = window(&no_gps, 10.0, t0);
    for (a, _) in &straight {
        assert!(!a.flags.dynamic, "{:.1} s straight", a.t_s);
    }
    // Turning: dynamic once the rate of turn (1 s smoothing) passes 1 deg/s,
    // and not any more a few seconds after the turn.
    let turning = window(&no_gps, t0 + 2.0, t1);
    for (a, _) in &turning {
        assert!(a.flags.dynamic, "{:.1} s turning", a.t_s);
    }
    for (a, _) in window(&no_gps, t1 + 5.0, seconds) {
        assert!(!a.flags.dynamic, "{:.1} s after the turn", a.t_s);
    }
    let sigma_max = |w: &[&(Attitude, Truth)]| {
        w.iter()
            .map(|(a, _)| a.heading_sigma_deg)
            .fold(0.0f64, f64::max)
    };
    let sigma_min = |w: &[&(Attitude, Truth)]| {
        w.iter()
            .map(|(a, _)| a.heading_sigma_deg)
            .fold(f64::INFINITY, f64::min)
    };
    let sigma_mean = |w: &[&(Attitude, Truth)]| {
        w.iter().map(|(a, _)| a.heading_sigma_deg).sum::<f64>() / w.len() as f64
    };
    let rms = |w: &[&(Attitude, Truth)]| {
        (w.iter()
            .map(|(a, t)| heading_error(a, t).powi(2))
            .sum::<f64>()
            / w.len() as f64)
            .sqrt()
    };
    let gps_turning = window(&gps, t0 + 2.0, t1);
    println!(
        "no speed: straight sigma mean {:.3} (error RMS {:.3}), turning sigma mean {:.3} \
         (error RMS {:.3}); with GPS speed, turning sigma mean {:.3} (error RMS {:.3}) deg",
        sigma_mean(&straight),
        rms(&straight),
        sigma_mean(&turning),
        rms(&turning),
        sigma_mean(&gps_turning),
        rms(&gps_turning)
    );
    // Every turning report is less certain than any straight one.
    assert!(
        sigma_min(&turning) > 2.0 * sigma_max(&straight),
        "turning {} vs straight {}",
        sigma_min(&turning),
        sigma_max(&straight)
    );
    // The uncorrected turn's sigma is of the size of its error (the whole
    // apparent roll through tan(dip): about 2 deg)...
    let ratio = sigma_mean(&turning) / rms(&turning);
    assert!((0.8..2.0).contains(&ratio), "{ratio}");
    // ...and with the speed known and the turn corrected it shrinks again.
    assert!(gps_turning.iter().all(|(a, _)| a.flags.dynamic));
    assert!(sigma_mean(&gps_turning) < 0.25 * sigma_mean(&turning));
}

#[test]
fn in_a_rough_sea_near_the_pole_the_correction_never_makes_things_worse() {
    // 12 knots, roll 15 deg / 6 s, pitch 5 deg, dip 80: the rate of turn
    // taken from the heading is as noisy as it gets, and a correction that
    // fed on its own output ran away here. Ten minutes of the default turns.
    let mut cfg = SimConfig {
        speed_kn: 12.0,
        field_ned_ut: Some(POLAR_FIELD_NED_UT),
        ..SimConfig::default()
    };
    cfg.seaway.roll_amplitude_deg = 15.0;
    cfg.seaway.roll_period_s = 6.0;
    cfg.seaway.pitch_amplitude_deg = 5.0;
    let rms = |lag_compensation: bool, turn_compensation: bool| {
        let r = run(&cfg, 600.0, |c| {
            c.motion.tilt_lag_compensation = lag_compensation;
            c.motion.turn_compensation = turn_compensation;
        });
        stats(&r, SKIP_S, 600.0).0
    };
    for lag in [true, false] {
        let (on, off) = (rms(lag, true), rms(lag, false));
        println!("rough sea, dip 80, 12 kn, lag compensation {lag}: turn compensation on {on:.2}, off {off:.2} deg RMS");
        assert!(on <= 1.05 * off, "lag {lag}: {on} vs {off}");
        if lag {
            // With the tilt sensor's lag undone the turns are the largest
            // error, and their correction pays.
            assert!(on < off / 3.0, "{on} vs {off}");
        }
    }
}

/// The turn's statistics, (whole turn, after its first 5 s), for one
/// configuration and turn compensation on or off.
fn turn_stats(cfg: &SimConfig, compensation: bool) -> ((f64, f64), (f64, f64)) {
    let r = run(cfg, LEAD_IN_S + TURN_S, |c| {
        c.motion.turn_compensation = compensation
    });
    let (t0, t1) = (LEAD_IN_S, LEAD_IN_S + TURN_S);
    (stats(&r, t0, t1), stats(&r, t0 + 5.0, t1))
}

#[test]
fn the_turn_with_and_without_the_gyro() {
    println!(
        "6 kn, 3 deg/s starboard turn 000 -> 180 for 60 s after 60 s straight, default seaway, \
         all simulator errors on, GPS speed 1 Hz, with and without [sim.gyro] (defaults, 100 Hz):"
    );
    println!(
        "| field | gyro | turn compensation | turn RMS, deg | turn max, deg | RMS after the first 5 s, deg | max after the first 5 s, deg |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut rms = Vec::new();
    for (name, field) in [
        ("dip 65.9 (Solent)", None),
        ("dip 80.0", Some(POLAR_FIELD_NED_UT)),
    ] {
        for gyro in [false, true] {
            let cfg = SimConfig {
                field_ned_ut: field,
                gyro: gyro.then(GyroSensorConfig::default),
                ..turn_scenario(true)
            };
            for compensation in [false, true] {
                let (all, settled) = turn_stats(&cfg, compensation);
                println!(
                    "| {name} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
                    if gyro { "yes" } else { "no" },
                    if compensation { "on" } else { "off" },
                    all.0,
                    all.1,
                    settled.0,
                    settled.1
                );
                rms.push((name, gyro, compensation, all, settled));
            }
        }
    }
    let get = |name: &str, gyro: bool, comp: bool| {
        rms.iter()
            .find(|r| r.0 == name && r.1 == gyro && r.2 == comp)
            .map(|r| (r.3, r.4))
            .unwrap()
    };
    for name in ["dip 65.9 (Solent)", "dip 80.0"] {
        // Gyro-aided, the core removes the turn's apparent gravity (GPS
        // speed times the gyro's rate, lagged like the electrolytic sensor)
        // before the filter's tilt correction: the compensation pays on the
        // worst error of the turn.
        let (on, off) = (get(name, true, true), get(name, true, false));
        assert!(on.0 .1 < 0.8 * off.0 .1, "{name}: {on:?} vs {off:?}");
        assert!(on.0 .0 < off.0 .0, "{name}: {on:?} vs {off:?}");
    }
}
