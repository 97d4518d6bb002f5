//! The World Magnetic Model as compassd uses it (`geomag::field_at`) against
//! the official WMM2025 test values: declination and inclination within
//! 0.01 degree, X, Y, Z (and H, F) within 1 nT, at every test point.
//!
//! Prints a markdown table for docs/performance.md:
//! `cargo test --test wmm_reference -- --nocapture`

use compassd::geomag::{decimal_year_to_date, field_at};

/// One row of the WMM2025 Technical Report's Table 6 (test values).
struct TestPoint {
    decimal_year: f64,
    alt_km: f64,
    lat_deg: f64,
    lon_deg: f64,
    x_nt: f64,
    y_nt: f64,
    z_nt: f64,
    h_nt: f64,
    f_nt: f64,
    inclination_deg: f64,
    declination_deg: f64,
}

/// WMM2025 Technical Report (doi:10.25923/prbc-s316), Table 6, as
/// transcribed in the `world_magnetic_model` 1.2025.0 crate
/// (`src/tests/api.rs`, `test_wmm_tr_table_6_elements`). The report gives
/// longitude 240 E, written there as -120.
const WMM2025_TABLE_6: [TestPoint; 12] = [
    tp(
        2025.0,
        0.0,
        80.0,
        0.0,
        [6521.6, 145.9, 54791.5, 6523.2, 55178.5],
        [83.21, 1.28],
    ),
    tp(
        2025.0,
        0.0,
        0.0,
        120.0,
        [39677.8, -109.6, -10580.2, 39677.9, 41064.3],
        [-14.93, -0.16],
    ),
    tp(
        2025.0,
        0.0,
        -80.0,
        -120.0,
        [6117.5, 15751.9, -52022.5, 16898.1, 54698.2],
        [-72.00, 68.78],
    ),
    tp(
        2025.0,
        100.0,
        80.0,
        0.0,
        [6216.0, 92.4, 52598.8, 6216.7, 52964.9],
        [83.26, 0.85],
    ),
    tp(
        2025.0,
        100.0,
        0.0,
        120.0,
        [37688.6, -96.2, -10152.1, 37688.7, 39032.1],
        [-15.08, -0.15],
    ),
    tp(
        2025.0,
        100.0,
        -80.0,
        -120.0,
        [5907.6, 14780.3, -49540.7, 15917.1, 52035.0],
        [-72.19, 68.21],
    ),
    tp(
        2027.5,
        0.0,
        80.0,
        0.0,
        [6500.8, 294.5, 54869.4, 6507.5, 55253.9],
        [83.24, 2.59],
    ),
    tp(
        2027.5,
        0.0,
        0.0,
        120.0,
        [39701.6, -167.4, -10381.8, 39702.0, 41036.9],
        [-14.65, -0.24],
    ),
    tp(
        2027.5,
        0.0,
        -80.0,
        -120.0,
        [6200.7, 15730.3, -51783.7, 16908.3, 54474.2],
        [-71.92, 68.49],
    ),
    tp(
        2027.5,
        100.0,
        80.0,
        0.0,
        [6196.7, 233.8, 52670.5, 6201.1, 53034.3],
        [83.29, 2.16],
    ),
    tp(
        2027.5,
        100.0,
        0.0,
        120.0,
        [37711.5, -148.7, -9969.8, 37711.8, 39007.4],
        [-14.81, -0.23],
    ),
    tp(
        2027.5,
        100.0,
        -80.0,
        -120.0,
        [5984.0, 14760.1, -49317.7, 15927.0, 51825.7],
        [-72.10, 67.93],
    ),
];

const fn tp(
    decimal_year: f64,
    alt_km: f64,
    lat_deg: f64,
    lon_deg: f64,
    xyzhf_nt: [f64; 5],
    inclination_declination_deg: [f64; 2],
) -> TestPoint {
    TestPoint {
        decimal_year,
        alt_km,
        lat_deg,
        lon_deg,
        x_nt: xyzhf_nt[0],
        y_nt: xyzhf_nt[1],
        z_nt: xyzhf_nt[2],
        h_nt: xyzhf_nt[3],
        f_nt: xyzhf_nt[4],
        inclination_deg: inclination_declination_deg[0],
        declination_deg: inclination_declination_deg[1],
    }
}

const ANGLE_TOL_DEG: f64 = 0.01;
const FIELD_TOL_NT: f64 = 1.0;

#[test]
fn wmm2025_official_test_values() {
    let mut failures = Vec::new();
    let mut max_angle = 0.0f64;
    let mut max_field = 0.0f64;
    println!(
        "| date | alt km | lat | lon | D ref | D | I ref | I | X ref nT | X nT | Y ref nT | Y nT | Z ref nT | Z nT | H ref nT | H nT | F ref nT | F nT | max dev deg | max dev nT |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for p in &WMM2025_TABLE_6 {
        let date = match decimal_year_to_date(p.decimal_year) {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let f = match field_at(p.lat_deg, p.lon_deg, p.alt_km, date) {
            Ok(f) => f,
            Err(e) => panic!("{} {} {}: {e}", p.decimal_year, p.lat_deg, p.lon_deg),
        };
        let ours_nt = [
            f.north_ut * 1000.0,
            f.east_ut * 1000.0,
            f.down_ut * 1000.0,
            f.horizontal_ut * 1000.0,
            f.total_ut * 1000.0,
        ];
        let refs_nt = [p.x_nt, p.y_nt, p.z_nt, p.h_nt, p.f_nt];
        let row_angle = (f.declination_deg - p.declination_deg)
            .abs()
            .max((f.inclination_deg - p.inclination_deg).abs());
        let row_field = refs_nt
            .iter()
            .zip(ours_nt)
            .map(|(r, o)| (o - r).abs())
            .fold(0.0, f64::max);
        println!(
            "| {:.1} | {:.0} | {:.0} | {:.0} | {:.2} | {:.3} | {:.2} | {:.3} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.4} | {:.2} |",
            p.decimal_year,
            p.alt_km,
            p.lat_deg,
            p.lon_deg,
            p.declination_deg,
            f.declination_deg,
            p.inclination_deg,
            f.inclination_deg,
            p.x_nt,
            ours_nt[0],
            p.y_nt,
            ours_nt[1],
            p.z_nt,
            ours_nt[2],
            p.h_nt,
            ours_nt[3],
            p.f_nt,
            ours_nt[4],
            row_angle,
            row_field,
        );
        let where_ = format!(
            "{} at {} km, {} N {} E",
            p.decimal_year, p.alt_km, p.lat_deg, p.lon_deg
        );
        for (name, reference, ours) in [
            ("D", p.declination_deg, f.declination_deg),
            ("I", p.inclination_deg, f.inclination_deg),
        ] {
            let err = (ours - reference).abs();
            max_angle = max_angle.max(err);
            if err > ANGLE_TOL_DEG {
                failures.push(format!("{where_}: {name} {ours:.4} vs {reference} deg"));
            }
        }
        for (name, reference, ours) in ["X", "Y", "Z", "H", "F"]
            .iter()
            .zip(refs_nt)
            .zip(ours_nt)
            .map(|((n, r), o)| (n, r, o))
        {
            let err = (ours - reference).abs();
            max_field = max_field.max(err);
            if err > FIELD_TOL_NT {
                failures.push(format!("{where_}: {name} {ours:.2} vs {reference} nT"));
            }
        }
    }
    println!();
    println!(
        "Largest difference over the 12 points: {max_angle:.4} deg (limit {ANGLE_TOL_DEG}), {max_field:.2} nT (limit {FIELD_TOL_NT})."
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
