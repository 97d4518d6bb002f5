//! Replays the BROAD trials through the gyro-aided attitude filter and
//! through the product (`compassctl replay`'s path: the recording reader,
//! `[core] mounting = "x-forward,z-up"`, the identity calibration, the
//! `Compass`), with the gyro columns and without, and prints per trial the
//! heading and inclination RMSE beside the peers' figures from the data's
//! README.
//!
//! BROAD: D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD - A Benchmark
//! for Robust Inertial Orientation Estimation", Data 6(7), 2021,
//! doi:10.3390/data6070072, CC BY 4.0. The data is read in place from
//! `../shared/data/broad` (or the directory given as the first argument).
//!
//! Run: `cargo run --release --example broad_eval [DIR] [KEY=VALUE ...]`,
//! where KEY is one of the parameters listed in `set_param` (booleans as 0
//! or 1), e.g. `accel_gate_mps2=9.8` or `motion_bias_estimation=0`.

use std::path::PathBuf;
use std::time::Instant;

use compassd::core::attitude::broad::{
    evaluate, parse_csv, score_reports, BroadRow, EulerReport, TrialScore, PEERS,
};
use compassd::core::attitude::AttitudeParams;
use compassd::core::{CompassConfig, IronCorrection};
use compassd::daemon::{backend, config};
use compassd::recording;

/// The acceptance run's configuration: only the mounting.
const CONFIG: &str = "[core]\nmounting = \"x-forward,z-up\"\n";

/// The core's configuration as `compassctl replay --config C --calibration
/// I` builds it, with `params` for the gyro-aided filter.
fn product_config(params: &AttitudeParams) -> Result<CompassConfig, String> {
    let source = config::ConfigSource {
        name: "broad_eval [core]".into(),
        path: None,
        text: CONFIG.into(),
    };
    let loaded = config::load_validated(source, &[]).map_err(|e| e.lines().join("; "))?;
    let mut cfg = backend::compass_config(&loaded.config).map_err(|p| p.to_string())?;
    cfg.iron = Some(IronCorrection::IDENTITY);
    cfg.attitude = *params;
    Ok(cfg)
}

/// The product's reports on a trial, scored; `gyro` false drops the gyro
/// columns first (today's pipeline).
fn product_score(
    name: &str,
    text: &str,
    rows: &[BroadRow],
    cfg: &CompassConfig,
    gyro: bool,
) -> Result<TrialScore, String> {
    let mut rec = recording::parse(name, text).map_err(|e| e.to_string())?;
    if !gyro {
        for r in &mut rec.rows {
            r.gyro_dps = None;
        }
    }
    let reports: Vec<EulerReport> = recording::replay(&rec.rows, cfg.clone())
        .iter()
        .map(|a| EulerReport {
            heading_deg: a.heading_valid().then_some(a.mheading_deg),
            pitch_deg: a.pitch_deg,
            roll_deg: a.roll_deg,
            heading_sigma_deg: a.heading_sigma_deg,
            gyro_hold: a.flags.gyro_hold,
        })
        .collect();
    if reports.len() != rows.len() {
        return Err(format!("{} reports for {} rows", reports.len(), rows.len()));
    }
    Ok(score_reports(rows, &reports))
}

/// Sets one parameter from `KEY=VALUE`; the error names what is accepted.
fn set_param(p: &mut AttitudeParams, arg: &str) -> Result<(), String> {
    let (key, value) = arg
        .split_once('=')
        .ok_or_else(|| format!("{arg:?} is not KEY=VALUE"))?;
    let v: f64 = value
        .parse()
        .map_err(|_| format!("{key}: {value:?} is not a number"))?;
    match key {
        "tau_acc_s" => p.tau_acc_s = v,
        "tau_mag_s" => p.tau_mag_s = v,
        "accel_gate_mps2" => p.accel_gate_mps2 = v,
        "motion_bias_estimation" => p.motion_bias_estimation = v != 0.0,
        "rest_bias_estimation" => p.rest_bias_estimation = v != 0.0,
        "heading_bias_estimation" => p.heading_bias_estimation = v != 0.0,
        "rest_gyro_steady_dps" => p.rest_gyro_steady_dps = v,
        "heading_bias_tau_s" => p.heading_bias_tau_s = v,
        "mag_disturbance_rejection" => p.mag_disturbance_rejection = v != 0.0,
        "mag_direction_sigma_deg" => p.mag_direction_sigma_deg = v,
        "tilt_sigma_deg" => p.tilt_sigma_deg = v,
        _ => {
            return Err(format!(
                "unknown parameter {key:?}; known: tau_acc_s, tau_mag_s, accel_gate_mps2, \
                 motion_bias_estimation, rest_bias_estimation, heading_bias_estimation, \
                 rest_gyro_steady_dps, heading_bias_tau_s, mag_disturbance_rejection, \
                 mag_direction_sigma_deg, tilt_sigma_deg"
            ))
        }
    }
    Ok(())
}

fn main() {
    let mut dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/broad"));
    let mut params = AttitudeParams::default();
    for arg in std::env::args().skip(1) {
        if arg.contains('=') {
            if let Err(e) = set_param(&mut params, &arg) {
                eprintln!("broad_eval: {e}");
                std::process::exit(2);
            }
        } else {
            dir = PathBuf::from(arg);
        }
    }
    if !dir.is_dir() {
        eprintln!(
            "broad_eval: {} is not a directory; give the BROAD CSV directory as an argument",
            dir.display()
        );
        std::process::exit(2);
    }
    let product = match product_config(&params) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("broad_eval: {e}");
            std::process::exit(2);
        }
    };
    println!("BROAD (Laidig et al., Data 2021, CC BY 4.0), heading / inclination RMSE over the movement phases, degrees");
    println!();
    println!("| trial | compassd, no gyro | compassd, gyro | filter alone | VQF 9D | Madgwick (paper) | no gyro (TRIAD) | sigma coverage (gyro) | gyro hold | replay ms (gyro) |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut failed = false;
    for peer in PEERS {
        let path = dir.join(peer.file);
        let text = match std::fs::read_to_string(&path) {
            Ok(b) => b,
            Err(e) => {
                eprintln!("broad_eval: {}: {e}", path.display());
                failed = true;
                continue;
            }
        };
        let rows = match parse_csv(text.as_bytes()) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("broad_eval: {}: {e}", path.display());
                failed = true;
                continue;
            }
        };
        let s = evaluate(&rows, &params);
        let name = path.display().to_string();
        let without = product_score(&name, &text, &rows, &product, false);
        let t0 = Instant::now();
        let with = product_score(&name, &text, &rows, &product, true);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let (without, with) = match (without, with) {
            (Ok(a), Ok(b)) => (a, b),
            (Err(e), _) | (_, Err(e)) => {
                eprintln!("broad_eval: {}: {e}", path.display());
                failed = true;
                continue;
            }
        };
        println!(
            "| {} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {:.0} % | {:.0} % | {:.0} |",
            &peer.file[..peer.file.len() - 4],
            without.heading_rmse_deg,
            without.inclination_rmse_deg,
            with.heading_rmse_deg,
            with.inclination_rmse_deg,
            s.heading_rmse_deg,
            s.inclination_rmse_deg,
            peer.vqf.0,
            peer.vqf.1,
            peer.madgwick.0,
            peer.madgwick.1,
            peer.triad.0,
            peer.triad.1,
            100.0 * with.sigma_coverage,
            100.0 * with.gyro_hold,
            ms,
        );
        if with.heading_available < 0.95 || without.heading_available < 0.95 {
            println!(
                "  (heading available: {:.1} % with gyro, {:.1} % without)",
                100.0 * with.heading_available,
                100.0 * without.heading_available
            );
        }
    }
    if failed {
        std::process::exit(1);
    }
}
