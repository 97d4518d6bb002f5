//! `compassctl model` with the built binary: the official WMM2025 test
//! values (Technical Report Table 6, as in tests/wmm_reference.rs) in text
//! and JSON, east and west declination words, today's date by default, and
//! errors with their exit status.

mod common;

use common::{run, COMPASSCTL};

fn model(args: &[&str]) -> common::Outcome {
    let mut a = vec!["model".to_string()];
    a.extend(args.iter().map(|s| s.to_string()));
    run(COMPASSCTL, &a, &[])
}

#[test]
fn wmm2025_test_point_80n_0e_in_text() {
    // Table 6, 2025.0, 0 km, 80 N 0 E: X 6521.6, Y 145.9, Z 54791.5,
    // H 6523.2, F 55178.5 nT; I 83.21, D 1.28 deg.
    let o = model(&["--lat", "80", "--lon", "0", "--date", "2025-01-01"]);
    assert_eq!(o.code(), Some(0), "{}", o.stderr);
    let lines: Vec<&str> = o.stdout.lines().collect();
    assert_eq!(
        lines,
        vec![
            "World Magnetic Model WMM2025 at 80.0000 N, 0.0000 E, 0 km above the WGS 84 ellipsoid, on 2025-01-01",
            // sigma = sqrt(0.26^2 + (5417 nT deg / 6523.2 nT)^2) = 0.87 deg.
            "declination     +1.28 deg (1.28 E, east of true north), +-0.87 deg (1 sigma)",
            "inclination    +83.21 deg (field points down), +-0.20 deg (1 sigma)",
            "total          55178.5 nT",
            "horizontal      6523.2 nT",
            "north (X)       6521.6 nT",
            "east (Y)         145.9 nT",
            "down (Z)       54791.5 nT",
        ]
    );
}

#[test]
fn wmm2025_test_point_80s_120w_in_json() {
    // Table 6, 2025.0, 0 km, 80 S 240 E (= 120 W): X 6117.5, Y 15751.9,
    // Z -52022.5, H 16898.1, F 54698.2 nT; I -72.00, D 68.78 deg.
    let o = model(&[
        "--lat=-80",
        "--lon",
        "240",
        "--alt-km",
        "0",
        "--date",
        "2025-01-01",
        "--json",
    ]);
    assert_eq!(o.code(), Some(0), "{}", o.stderr);
    let v: serde_json::Value = serde_json::from_str(o.stdout.trim()).expect("one JSON line");
    assert_eq!(v["model"], "WMM2025");
    assert_eq!(v["model_epoch"], 2025);
    assert_eq!(v["date"], "2025-01-01");
    assert_eq!(v["declination_deg"], 68.78);
    assert_eq!(v["declination_dir"], "E");
    assert_eq!(v["inclination_deg"], -72.0);
    assert_eq!(v["inclination_sigma_deg"], 0.2);
    assert_eq!(v["north_nt"], 6117.5);
    assert_eq!(v["east_nt"], 15751.9);
    assert_eq!(v["down_nt"], -52022.5);
    assert_eq!(v["horizontal_nt"], 16898.1);
    assert_eq!(v["total_nt"], 54698.2);
    assert!(v["pole_zone"].is_null());
}

#[test]
fn west_declination_reads_w_and_is_negative() {
    // Boston on 2025-01-01: about 14 degrees west.
    let o = model(&[
        "--lat",
        "42.36",
        "--lon",
        "-71.06",
        "--date",
        "2025-01-01",
        "--json",
    ]);
    assert_eq!(o.code(), Some(0), "{}", o.stderr);
    let v: serde_json::Value = serde_json::from_str(o.stdout.trim()).expect("JSON");
    let d = v["declination_deg"].as_f64().expect("number");
    assert!((-15.0..-13.0).contains(&d), "{v}");
    assert_eq!(v["declination_dir"], "W");
    let o = model(&["--lat", "42.36", "--lon", "-71.06", "--date", "2025-01-01"]);
    let dec = o
        .stdout
        .lines()
        .find(|l| l.starts_with("declination"))
        .expect("declination line");
    assert!(
        dec.contains(&format!("({:.2} W, west of true north)", -d)),
        "{dec}"
    );
}

#[test]
fn the_date_defaults_to_today_utc() {
    let o = model(&["--lat", "52.85", "--lon", "5.31", "--json"]);
    assert_eq!(o.code(), Some(0), "{}", o.stderr);
    let v: serde_json::Value = serde_json::from_str(o.stdout.trim()).expect("JSON");
    let today = time::OffsetDateTime::now_utc().date().to_string();
    // A run across midnight UTC would see the next day.
    let tomorrow = (time::OffsetDateTime::now_utc().date() + time::Duration::days(1)).to_string();
    let date = v["date"].as_str().expect("date");
    assert!(date == today || date == tomorrow, "{v}");
}

#[test]
fn a_date_outside_the_model_is_exit_1_with_the_range() {
    let o = model(&["--lat", "52", "--lon", "5", "--date", "2030-01-01"]);
    assert_eq!(o.code(), Some(1));
    assert_eq!(o.stdout, "");
    assert_eq!(
        o.err_lines(),
        vec!["compassctl: date 2030-01-01 is outside the World Magnetic Model's validity (2020-01-01 to 2029-12-31); a newer compassd carries the next model"]
    );
    let o = model(&["--lat", "52", "--lon", "5", "--date", "2019-12-31"]);
    assert_eq!(o.code(), Some(1));
    assert!(
        o.stderr
            .contains("date 2019-12-31 is outside the World Magnetic Model's validity"),
        "{}",
        o.stderr
    );
}

#[test]
fn bad_positions_are_exit_1_and_bad_usage_exit_2() {
    let o = model(&["--lat", "95", "--lon", "0", "--date", "2026-01-01"]);
    assert_eq!(o.code(), Some(1));
    assert_eq!(
        o.err_lines(),
        vec!["compassctl: latitude 95 deg is outside [-90, 90]"]
    );
    let o = model(&[
        "--lat",
        "0",
        "--lon",
        "0",
        "--alt-km",
        "900",
        "--date",
        "2026-01-01",
    ]);
    assert_eq!(o.code(), Some(1));
    assert!(
        o.stderr.contains("altitude 900 km is outside"),
        "{}",
        o.stderr
    );
    // Not a date, and a missing --lon: usage errors.
    let o = model(&["--lat", "0", "--lon", "0", "--date", "2026-13-01"]);
    assert_eq!(o.code(), Some(2));
    assert!(o.stderr.contains("is not a date like"), "{}", o.stderr);
    let o = model(&["--lat", "0"]);
    assert_eq!(o.code(), Some(2));
}
