//! The simulator through the real acquisition and core path: determinism,
//! exactness with every error off, the seed-default accuracy, the turn
//! effect, the magnet, and the accuracy tables for docs/performance.md
//! (error source by error source, and the seaway), each with and without
//! the simulator's gyro (`[sim.gyro]` at its defaults, 100 Hz).
//!
//! `cargo test --release --test sim_pipeline accuracy -- --nocapture` and
//! `cargo test --release --test sim_pipeline seaway -- --nocapture` print
//! them.

use compassd::acquisition::{run_offline, SensorEvent, SensorSource, Truth};
use compassd::core::heading::wrap180;
use compassd::core::{Attitude, Compass, OffsetSchedule};
use compassd::sim::{
    accuracy_table, heading_error_stats, ideal_calibration, matching_compass_config,
    GyroSensorConfig, Leg, MagnetConfig, SeawayConfig, SimConfig, SimErrors, SimMag, SimSource,
    Simulator, DEFAULT_FIELD_NED_UT, MPS_PER_KNOT,
};

const G: f64 = 9.80665;

fn run(cfg: &SimConfig, seconds: f64) -> Vec<(Attitude, Option<Truth>)> {
    let sim = Simulator::new(cfg, DEFAULT_FIELD_NED_UT).unwrap();
    let mut compass = Compass::new(matching_compass_config(&sim).unwrap());
    let mut src = SimSource::new(sim);
    run_offline(
        &mut src,
        &mut compass,
        0.0,
        (seconds * cfg.mag_rate_hz) as usize,
    )
}

#[test]
fn same_seed_same_counts_other_seed_other_counts() {
    let counts = |seed: u64| {
        let cfg = SimConfig {
            seed,
            ..SimConfig::default()
        };
        let mut sim = Simulator::new(&cfg, DEFAULT_FIELD_NED_UT).unwrap();
        (0..300)
            .map(|k| {
                let s = sim.sample_at(k as f64 * 0.1, k % 10 == 0);
                (s.mag, s.tilt.x_counts, s.tilt.y_counts)
            })
            .collect::<Vec<_>>()
    };
    let a = counts(7);
    assert_eq!(a, counts(7));
    let b = counts(8);
    assert_ne!(a, b);
    // Only the random parts differ: the tilt counts carry no randomness.
    assert!(a.iter().zip(&b).all(|(x, y)| x.1 == y.1 && x.2 == y.2));
    assert!(matches!(a[0].0, SimMag::SetReset(_)));
    assert!(matches!(a[1].0, SimMag::Single { .. }));
}

#[test]
fn the_source_emits_gps_tilt_truth_then_mag_in_time_order() {
    let cfg = SimConfig {
        tilt_rate_hz: 4.0,
        ..SimConfig::default()
    };
    let mut src = SimSource::new(Simulator::new(&cfg, DEFAULT_FIELD_NED_UT).unwrap());
    assert_eq!(src.period_s(), 0.1);
    let mut tilts = 0;
    let mut gps = 0;
    for k in 0..=20 {
        let now = k as f64 * 0.1;
        let ev = src.cycle(now, true).unwrap();
        let n = ev.len();
        assert!(matches!(ev[n - 2], (t, SensorEvent::Truth(_)) if t == now));
        assert!(matches!(ev[n - 1], (t, SensorEvent::Mag(_)) if t == now));
        for w in ev.windows(2) {
            assert!(w[0].0 <= w[1].0);
        }
        for (t, e) in &ev[..n - 2] {
            assert!(*t <= now && *t > now - 0.3);
            match e {
                SensorEvent::Tilt(_) => tilts += 1,
                SensorEvent::Motion(m) => {
                    gps += 1;
                    assert!((m.sog_mps - 6.0 * MPS_PER_KNOT).abs() < 1e-12);
                    assert_eq!(m.cog_deg, Some(45.0));
                }
                _ => panic!("unexpected event {e:?}"),
            }
        }
    }
    // 0..2 s: tilt at 0, 0.25, ..., 2.0 (9), GPS at 0, 1, 2 (3).
    assert_eq!(tilts, 9);
    assert_eq!(gps, 3);
    assert_eq!(src.devices().len(), 4);
}

#[test]
fn all_errors_off_the_pipeline_reproduces_the_truth() {
    // A non-trivial mounting, the default iron and seaway, turns included.
    let cfg = SimConfig {
        mounting: Some("y-forward,z-up".into()),
        ..SimConfig::ideal()
    };
    let reports = run(&cfg, 400.0);
    assert_eq!(reports.len(), 4000);
    // Also with the offset refreshed every 10th sample (reset-state readings between).
    let sim = Simulator::new(&cfg, DEFAULT_FIELD_NED_UT).unwrap();
    let mut core = matching_compass_config(&sim).unwrap();
    core.offset_schedule = OffsetSchedule::EveryNSamples(10);
    let single = run_offline(&mut SimSource::new(sim), &mut Compass::new(core), 0.0, 4000);
    assert_eq!(single.len(), 4000);
    let (mut max_h, mut max_t) = (0.0f64, 0.0f64);
    for (att, truth) in reports.iter().chain(&single) {
        let tr = truth.unwrap();
        let h = att.heading_deg.unwrap();
        max_h = max_h.max(wrap180(h - tr.heading_deg).abs());
        max_h = max_h.max(wrap180(att.mheading_deg - tr.mheading_deg).abs());
        max_t = max_t.max((att.pitch_deg - tr.pitch_deg).abs());
        max_t = max_t.max((att.roll_deg - tr.roll_deg).abs());
        assert!(!att.flags.uncalibrated && !att.flags.tilt_stale);
        assert!((att.field_ut - 48.870).abs() < 0.001, "{}", att.field_ut);
    }
    println!("ideal: max heading error {max_h:.5} deg, max tilt error {max_t:.5} deg");
    // What is left is the tilt bridge's count resolution, 1/358.1 deg.
    assert!(max_t < 0.5 / 358.1 + 1e-9, "{max_t}");
    assert!(max_h < 0.01, "{max_h}");
}

/// A first-order lead `y + tau dy/dt` on the inclinometer angles: the
/// inverse of the tilt sensor's lag. Not in the core yet; used here to show
/// how much of the default error the lag is.
#[test]
fn seed_defaults_heading_rms_over_ten_minutes() {
    let cfg = SimConfig::default();
    let s = heading_error_stats(&cfg, DEFAULT_FIELD_NED_UT, None, 600.0, 1.0).unwrap();
    println!(
        "seed defaults, 600 s of turns and seaway: heading RMS {:.3} deg, max {:.3} deg ({} reports)",
        s.rms_deg, s.max_deg, s.samples
    );
    assert_eq!(s.samples, 5990);
    assert!(
        s.rms_deg < 0.5,
        "target: RMS under 0.5 deg, got {}",
        s.rms_deg
    );

    // The tilt sensor's 0.3 s lag in the 8 s / 6 s seaway is what the core's
    // lead term removes: without it the same run is several times worse.
    let sim = Simulator::new(&cfg, DEFAULT_FIELD_NED_UT).unwrap();
    let mut core = matching_compass_config(&sim).unwrap();
    core.motion.tilt_lag_compensation = false;
    let lagged = heading_error_stats(&cfg, DEFAULT_FIELD_NED_UT, Some(core), 600.0, 1.0).unwrap();
    println!(
        "  without lag compensation: RMS {:.3} deg, max {:.3} deg",
        lagged.rms_deg, lagged.max_deg
    );
    assert!(
        lagged.rms_deg > 2.5 * s.rms_deg,
        "{} vs {}",
        lagged.rms_deg,
        s.rms_deg
    );
}

fn turn_config(errors: SimErrors, gps: bool) -> SimConfig {
    SimConfig {
        gps,
        speed_kn: 6.0,
        scenario: vec![
            Leg::Steady {
                heading_deg: Some(0.0),
                duration_s: 30.0,
                speed_kn: None,
            },
            Leg::Turn {
                rate_dps: 3.0,
                duration_s: Some(60.0),
                angle_deg: None,
                speed_kn: None,
            },
        ],
        seaway: SeawayConfig {
            roll_amplitude_deg: 0.0,
            pitch_amplitude_deg: 0.0,
            ..SeawayConfig::default()
        },
        errors,
        ..SimConfig::default()
    }
}

#[test]
fn a_turn_tips_the_apparent_roll_by_atan_v_omega_over_g() {
    let errors = SimErrors {
        turn_acceleration: true,
        tilt_lag: true,
        ..SimErrors::all(false)
    };
    let v = 6.0 * MPS_PER_KNOT;
    let w = 3f64.to_radians();
    let want = -(v * w / G).atan().to_degrees();
    assert!((want + 0.944).abs() < 0.001, "{want}");
    let reports = run(&turn_config(errors, false), 90.0);
    let roll_err = |t0: f64, t1: f64| {
        reports
            .iter()
            .filter(|(a, _)| a.t_s >= t0 && a.t_s < t1)
            .map(|(a, t)| a.roll_deg - t.unwrap().roll_deg)
            .collect::<Vec<_>>()
    };
    for e in roll_err(1.0, 30.0) {
        assert!(e.abs() < 0.002, "straight: {e}");
    }
    // Settled: 3 s is 10 time constants.
    let in_turn = roll_err(33.0, 90.0);
    for e in &in_turn {
        assert!((e - want).abs() < 0.02, "turning: {e} vs {want}");
    }
    let mean = in_turn.iter().sum::<f64>() / in_turn.len() as f64;
    println!("apparent roll error in the turn: {mean:.4} deg (atan(v w / g) = {want:.4})");
    // The same turn with speed over ground from the GPS: the core removes it.
    let reports = run(&turn_config(errors, true), 90.0);
    let worst = reports
        .iter()
        .filter(|(a, _)| a.t_s >= 36.0)
        .map(|(a, t)| (a.roll_deg - t.unwrap().roll_deg).abs())
        .fold(0.0f64, f64::max);
    println!("with the core's turn compensation: worst roll error {worst:.4} deg");
    assert!(worst < 0.1, "{worst}");
}

#[test]
fn a_magnet_raises_the_measured_field_and_is_flagged() {
    let mut cfg = turn_config(SimErrors::all(false), false);
    cfg.scenario.truncate(1);
    cfg.platform.magnet = Some(MagnetConfig {
        start_s: 20.0,
        duration_s: 10.0,
        field_ut: [0.0, 0.0, 10.0],
    });
    let sim = Simulator::new(&cfg, DEFAULT_FIELD_NED_UT).unwrap();
    let mut core = matching_compass_config(&sim).unwrap();
    let [n, e, d] = DEFAULT_FIELD_NED_UT;
    let total = (n * n + e * e + d * d).sqrt();
    core.expected_field = Some(compassd::core::ExpectedField {
        total_ut: total,
        dip_deg: d.atan2(n.hypot(e)).to_degrees(),
    });
    let mut compass = Compass::new(core);
    let reports = run_offline(&mut SimSource::new(sim), &mut compass, 0.0, 400);
    // Level: the magnet adds 10 uT straight down.
    let with_magnet = (n * n + e * e + (d + 10.0) * (d + 10.0)).sqrt();
    for (a, _) in &reports {
        let t = a.t_s;
        // Sample times are k * 0.1 s in floating point.
        let want = if (20.0 - 1e-9..30.0 - 1e-9).contains(&t) {
            with_magnet
        } else {
            total
        };
        assert!((a.field_ut - want).abs() < 1e-3, "{t}: {}", a.field_ut);
        if (25.0..30.0).contains(&t) {
            assert!(a.flags.magnetic_disturbance, "{t}");
        }
        if t < 20.0 {
            assert!(!a.flags.magnetic_disturbance, "{t}");
        }
    }
    println!("field {total:.3} uT, with the magnet {with_magnet:.3} uT");
}

#[test]
fn ideal_calibration_inverts_the_platform() {
    let cfg = SimConfig::default();
    let (offset, w) = ideal_calibration(&cfg).unwrap();
    assert_eq!(offset, [4.0, -2.5, 1.5]);
    let s = nalgebra::Matrix3::from_fn(|i, j| cfg.platform.soft_iron[i][j]);
    let w_m = nalgebra::Matrix3::from_fn(|i, j| w[i][j]);
    assert!((w_m * s - nalgebra::Matrix3::identity()).norm() < 1e-12);
    // 0.98 on the diagonal and 0.01 off it: the inverse's (1,1) element.
    assert!((w[1][1] - 1.02 / (1.02 * 0.98 - 0.0001)).abs() < 1e-12);
}

#[test]
fn accuracy_table_for_the_docs() {
    let rows = accuracy_table(600.0);
    assert_eq!(rows.len(), 20);
    let print = |title: &str, rows: &[(String, f64, f64)]| {
        println!("{title}");
        println!("| simulator errors | heading RMS, deg | heading max, deg |");
        println!("|---|---|---|");
        for (name, rms, max) in rows {
            println!("| {name} | {rms:.3} | {max:.3} |");
        }
    };
    print("set/reset every sample, 600 s, default scenario:", &rows);
    assert_eq!(rows[0].0, "all on");
    assert_eq!(rows[19].0, "all off");
    assert!(rows[19].1 < 0.01, "all off: {}", rows[19].1);
    let row = |name: &str| rows.iter().find(|r| r.0 == name).unwrap().1;
    // With the lag inverted and the turns corrected from GPS speed, the
    // whole chain meets the target and the tilt sensor's own errors (offset,
    // gain, cross-axis) are the largest remaining source, as the seed says.
    assert!(rows[0].1 < 0.5, "all on: {}", rows[0].1);
    for r in &rows[10..19] {
        assert!(
            row("only tilt_sensor") >= r.1,
            "{} above only tilt_sensor",
            r.0
        );
        // Each source alone does at least as badly as nothing at all.
        assert!(r.1 >= rows[19].1 - 1e-3, "{}", r.0);
    }
    let refresh_10 = compassd::sim::accuracy_table_for(
        &SimConfig::default(),
        DEFAULT_FIELD_NED_UT,
        600.0,
        OffsetSchedule::EveryNSamples(10),
    )
    .unwrap();
    print(
        "set/reset every 10th sample, 600 s, default scenario:",
        &refresh_10,
    );
}

#[test]
fn accuracy_table_with_the_gyro() {
    let cfg = SimConfig {
        gyro: Some(GyroSensorConfig::default()),
        ..SimConfig::default()
    };
    let rows = compassd::sim::accuracy_table_for(
        &cfg,
        DEFAULT_FIELD_NED_UT,
        600.0,
        OffsetSchedule::EverySample,
    )
    .unwrap();
    println!("gyro-aided ([sim.gyro] defaults, 100 Hz), set/reset every sample, 600 s, default scenario:");
    println!("| simulator errors | heading RMS, deg | heading max, deg |");
    println!("|---|---|---|");
    for (name, rms, max) in &rows {
        println!("| {name} | {rms:.3} | {max:.3} |");
    }
    // The nine sources and the gyro's three, each off and alone.
    assert_eq!(rows.len(), 26);
    assert_eq!(rows[0].0, "all on");
    assert_eq!(rows[10].0, "no gyro_bias");
    assert_eq!(rows[25].0, "all off");
    assert!(rows.iter().all(|r| r.1.is_finite() && r.2.is_finite()));
}

/// Heading, pitch and roll errors of a run after its first 10 s: (heading
/// RMS, heading max, pitch RMS, roll RMS), degrees.
fn attitude_errors(r: &[(Attitude, Option<Truth>)]) -> (f64, f64, f64, f64) {
    let (mut h2, mut hmax, mut p2, mut r2, mut n) = (0.0, 0.0f64, 0.0, 0.0, 0.0);
    for (a, t) in r {
        let (Some(h), Some(t)) = (a.heading_deg, t) else {
            continue;
        };
        if a.t_s < 10.0 {
            continue;
        }
        let e = wrap180(h - t.heading_deg);
        h2 += e * e;
        hmax = hmax.max(e.abs());
        p2 += (a.pitch_deg - t.pitch_deg).powi(2);
        r2 += (a.roll_deg - t.roll_deg).powi(2);
        n += 1.0;
    }
    ((h2 / n).sqrt(), hmax, (p2 / n).sqrt(), (r2 / n).sqrt())
}

#[test]
fn seaway_with_and_without_the_gyro() {
    let straight = |speed_kn: f64, seaway: SeawayConfig, field: Option<[f64; 3]>| SimConfig {
        speed_kn,
        seaway,
        field_ned_ut: field,
        scenario: vec![Leg::Steady {
            heading_deg: Some(45.0),
            duration_s: 300.0,
            speed_kn: None,
        }],
        ..SimConfig::default()
    };
    let rough = SeawayConfig {
        roll_amplitude_deg: 15.0,
        roll_period_s: 6.0,
        pitch_amplitude_deg: 5.0,
        ..SeawayConfig::default()
    };
    let polar = Some([9.9, 0.0, 56.1]);
    let turns_rough = SimConfig {
        speed_kn: 12.0,
        seaway: rough.clone(),
        field_ned_ut: polar,
        ..SimConfig::default()
    };
    let cases = [
        (
            "straight on 045, 6 kn, default seaway (roll 3 deg / 8 s, pitch 1.5 deg / 6 s), dip 65.9",
            straight(6.0, SeawayConfig::default(), None),
            300.0,
        ),
        (
            "straight on 045, 12 kn, rough (roll 15 deg / 6 s, pitch 5 deg / 6 s), dip 65.9",
            straight(12.0, rough.clone(), None),
            300.0,
        ),
        (
            "the same rough sea, dip 80.0",
            straight(12.0, rough.clone(), polar),
            300.0,
        ),
        (
            "default turns, 12 kn, the rough sea, dip 80.0",
            turns_rough,
            600.0,
        ),
    ];
    println!("every simulator error on, GPS speed 1 Hz, the first 10 s left out:");
    println!(
        "| run | gyro | heading RMS, deg | heading max, deg | pitch RMS, deg | roll RMS, deg |"
    );
    println!("|---|---|---|---|---|---|");
    for (name, cfg, seconds) in &cases {
        let mut both = Vec::new();
        for (gyro, rest_bias) in [(false, true), (true, true), (true, false)] {
            let c = SimConfig {
                gyro: gyro.then(GyroSensorConfig::default),
                ..cfg.clone()
            };
            let sim = Simulator::new(&c, DEFAULT_FIELD_NED_UT).unwrap();
            let mut core = matching_compass_config(&sim).unwrap();
            core.attitude.rest_bias_estimation = rest_bias;
            let mut compass = Compass::new(core);
            let cycles = (seconds * c.mag_rate_hz) as usize;
            let r = run_offline(&mut SimSource::new(sim), &mut compass, 0.0, cycles);
            let e = attitude_errors(&r);
            println!(
                "| {name} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
                match (gyro, rest_bias) {
                    (false, _) => "no",
                    (true, true) => "yes",
                    (true, false) => "yes, the core's rest bias estimation off",
                },
                e.0,
                e.1,
                e.2,
                e.3
            );
            both.push(e);
        }
        assert!(both.iter().all(|e| e.0.is_finite() && e.0 > 0.0), "{name}");
    }
}
