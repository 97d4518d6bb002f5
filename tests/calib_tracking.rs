//! Background hard-iron tracking with the built compassd on the simulator:
//! a hard iron that moved since the calibration is proposed with the right
//! offset, changes nothing until an administrator accepts it, and is then
//! saved and applied; with tracking off (alongside) nothing is proposed; a
//! window in which the boat only swings through 90 degrees is refused by
//! the coverage gate and counted; a calibration session pauses tracking.
//!
//! The moved hard iron is the simulator's magnet (`sim.platform.magnet`),
//! placed from the start and never taken away: it adds (4, -3, 0) uT to the
//! platform's hard iron, so the calibration (the simulator's exact one, or a
//! stored profile with the same numbers) is 5.0 uT off horizontally. The
//! boat turns on the spot at 60 deg/s in the configured seaway, so a window
//! of 6 s is one full circle (the turn-rate gate is raised to 90 deg/s as in
//! tests/calib_daemon.rs).
//!
//! Every sandbox here runs magnetic-only (`Sandbox::without_gyro`): the
//! heading error a moved hard iron makes is what is measured, and the
//! gyro-aided filter would smooth it.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{heading_diff, Client, Daemon, Sandbox};
use compassd::calib::CalMode;
use compassd::core::IronCorrection;
use compassd::daemon::config::{self, ConfigSource};
use compassd::store::{self, CalibrationFile, Profile};
use serde_json::{json, Value};

/// The platform of config/sim.toml: hard iron, microtesla.
const SIM_HARD_IRON_UT: [f64; 3] = [12.0, -8.0, 5.0];
/// The magnet's field, body frame, microtesla: 5.0 uT horizontally.
const MAGNET_UT: [f64; 3] = [4.0, -3.0, 0.0];

const TURNING: &[&str] = &[
    "sim.scenario=[{kind=\"turn\",rate_dps=60.0,duration_s=100000.0}]",
    "sim.speed_kn=0.0",
    "sensors.rate_hz=20",
    "calibration.gates.max_turn_rate_deg_s=90.0",
    "calibration.track_window_s=6",
    "sim.platform.magnet={start_s=0.0,duration_s=1.0e9,field_ut=[4.0,-3.0,0.0]}",
    "socket.mode=\"0666\"",
];

fn with(base: &[&'static str], more: &[&'static str]) -> Vec<&'static str> {
    base.iter().chain(more).copied().collect()
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} is not a number in {v}"))
}

fn vec3(v: &Value) -> [f64; 3] {
    let a = v.as_array().unwrap_or_else(|| panic!("not an array: {v}"));
    assert_eq!(a.len(), 3, "{v}");
    [0, 1, 2].map(|i| a[i].as_f64().unwrap())
}

/// A calibrate request; the reply (a session's starter also hears its
/// progress: skipped).
fn cal(c: &mut Client, action: &str, extra: Value) -> Value {
    let mut req = json!({"cmd": "calibrate", "action": action});
    if let Value::Object(m) = extra {
        for (k, v) in m {
            req[k] = v;
        }
    }
    c.send(req);
    loop {
        let v = c.recv().expect("a reply");
        if !(v["class"] == "CAL" && v["event"] == "progress") {
            return v;
        }
    }
}

fn status(d: &Daemon) -> Value {
    let st = d.client().request(json!({"cmd": "status"}));
    assert_eq!(st["class"], "STATUS", "{st}");
    st
}

/// The exact calibration of config/sim.toml's platform (the simulator's
/// start calibration), as a profile fitted a year before the simulated date.
fn exact_profile() -> Profile {
    let src = ConfigSource::read(Path::new(common::SIM_TOML)).unwrap();
    let loaded = config::load(src, &[]).unwrap();
    let sc = compassd::hardware::sensors::sim_config(
        &loaded.config.sensors,
        &loaded.config.core.mounting,
        &loaded.config.sim,
    )
    .unwrap();
    let (offset_ut, matrix) = compassd::sim::ideal_calibration(&sc).unwrap();
    assert_eq!(offset_ut, SIM_HARD_IRON_UT);
    Profile {
        mode: CalMode::Level,
        created: "2025-06-01T12:00:00Z".into(),
        iron: IronCorrection {
            offset_ut,
            matrix,
            residual_ut: 0.04,
        },
        field_ut: 49.23,
        dip_deg: Some(66.1),
        points: 120,
        deviation: None,
        swing: Vec::new(),
        notes: String::new(),
    }
}

/// Watches reports until `n` ATT/SIM pairs are taken (after skipping
/// `skip`), returning the RMS of ATT mheading minus SIM truth and the CAL
/// reports seen meanwhile.
fn watch_heading(c: &mut Client, skip: usize, n: usize) -> (f64, Vec<Value>) {
    let (mut sum, mut count, mut skip) = (0.0, 0, skip);
    let mut att: Option<Value> = None;
    let mut cals = Vec::new();
    let start = Instant::now();
    while count < n {
        assert!(start.elapsed() < Duration::from_secs(15), "only {count}");
        let v = c.recv().expect("stream");
        match v["class"].as_str() {
            Some("ATT") => att = Some(v),
            Some("SIM") => {
                let Some(a) = att.take() else { continue };
                if skip > 0 {
                    skip -= 1;
                    continue;
                }
                let e = heading_diff(num(&a, "mheading"), num(&v, "mheading"));
                sum += e * e;
                count += 1;
            }
            Some("CAL") => cals.push(v),
            _ => {}
        }
    }
    ((sum / n as f64).sqrt(), cals)
}

/// Watches until a `CAL` `proposed` arrives; returns it with the heading
/// error RMS over the last full circle (at most 120 pairs) before it.
fn until_proposed(c: &mut Client, limit: Duration) -> (Value, f64) {
    let start = Instant::now();
    let mut errors: std::collections::VecDeque<f64> = Default::default();
    let mut att: Option<Value> = None;
    loop {
        assert!(start.elapsed() < limit, "no proposal within {limit:?}");
        let v = c.recv().expect("stream");
        match v["class"].as_str() {
            Some("ATT") => att = Some(v),
            Some("SIM") => {
                if let Some(a) = att.take() {
                    errors.push_back(heading_diff(num(&a, "mheading"), num(&v, "mheading")));
                    if errors.len() > 120 {
                        errors.pop_front();
                    }
                }
            }
            Some("CAL") => {
                assert_eq!(v["event"], "proposed", "{v}");
                // The watcher starts a little after the first window.
                assert!(
                    errors.len() >= 90,
                    "{} pairs before the proposal",
                    errors.len()
                );
                let n = errors.len() as f64;
                let rms = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
                return (v, rms);
            }
            _ => {}
        }
    }
}

fn is_root() -> bool {
    // SAFETY: getuid has no preconditions.
    unsafe { libc::getuid() == 0 }
}

/// A sandbox whose store holds [`exact_profile`] as profile `boat`.
fn sandbox_with_boat_profile() -> (Sandbox, std::path::PathBuf) {
    let sb = Sandbox::without_gyro();
    let state = sb.dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    let path = state.join("calibration.toml");
    store::write_calibration_file(&path, &CalibrationFile::single("boat", exact_profile()))
        .unwrap();
    (sb, path)
}

#[test]
fn a_moved_hard_iron_is_proposed_and_applied_only_when_an_administrator_accepts() {
    let (sb, path) = sandbox_with_boat_profile();
    let old = exact_profile();
    let d = sb.start(&with(TURNING, &["calibration.track_hard_iron=true"]));
    // The same boat with tracking off (the default), alongside: its
    // watcher must hear no proposal in longer than a window.
    let (sb_off, path_off) = sandbox_with_boat_profile();
    let d_off = sb_off.start(TURNING);
    let mut off_watch = d_off.client();
    off_watch.send(json!({"cmd": "watch", "enable": true}));
    let off_watch = std::thread::spawn(move || watch_heading(&mut off_watch, 0, 130));

    let st = status(&d);
    let c = &st["calibration"];
    assert_eq!(
        (c["source"].as_str(), c["profile"].as_str()),
        (Some("profile"), Some("boat"))
    );
    assert!(num(c, "age_s") > 300.0 * 86400.0, "{c}");
    let t = &c["tracking"];
    assert_eq!(t["window_s"], 6.0);
    assert_eq!(t["min_change_ut"], 1.0);
    assert_eq!(t["windows"], 0);
    assert!(c["proposal"].is_null(), "{c}");

    let mut w = d.client();
    w.send(json!({"cmd": "watch", "enable": true}));
    let (first, before_rms) = until_proposed(&mut w, Duration::from_secs(12));
    // 5 uT of hard iron against a 20 uT horizontal field: up to 14 deg.
    assert!(
        before_rms > 7.0,
        "heading error before the proposal {before_rms:.2} deg"
    );
    let p = &first["proposal"];
    assert_eq!(first["state"], "idle");
    assert_eq!(p["profile"], "boat");
    assert_eq!(vec3(&p["running_offset_ut"]), SIM_HARD_IRON_UT);
    let off = vec3(&p["offset_ut"]);
    let moved = [0, 1, 2].map(|i| SIM_HARD_IRON_UT[i] + MAGNET_UT[i]);
    assert!(
        (off[0] - moved[0]).abs() < 0.3 && (off[1] - moved[1]).abs() < 0.3,
        "proposed {off:?}, the platform now has {moved:?}"
    );
    // The vertical offset is not tracked.
    assert_eq!(off[2], SIM_HARD_IRON_UT[2]);
    let change = num(p, "change_ut");
    assert!(
        (change - 5.0).abs() < 0.3,
        "change {change} uT, injected 5.0"
    );
    let f = &p["fit"];
    assert_eq!(f["kind"], "level");
    assert!(f["matrix"].is_null() && f["offset_ut"].is_null(), "{f}");
    assert!(num(f, "residual_pct") < 2.0, "{f}");
    assert!(num(f, "coverage_pct") >= 300.0 / 3.6, "{f}");
    assert!(first["message"]
        .as_str()
        .unwrap()
        .ends_with("accept with calibrate accept_proposal (nothing is applied until then)"));

    // Nothing is applied meanwhile: the heading stays as wrong, and the
    // running profile is the old one.
    let (waiting_rms, _) = watch_heading(&mut w, 0, 60);
    assert!(
        waiting_rms > 7.0,
        "heading error while proposed {waiting_rms:.2} deg"
    );
    let st = status(&d);
    let c = &st["calibration"];
    assert_eq!(c["created"], "2025-06-01T12:00:00Z", "{c}");
    assert!(num(&c["proposal"], "change_ut") > 4.5, "{c}");
    assert!(num(&c["tracking"], "accepted") >= 1.0, "{c}");
    assert_eq!(
        store::load_calibration_file(&path).unwrap().profiles["boat"],
        old
    );

    if is_root() {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(sb.dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
        let r = common::request_as(
            65534,
            65534,
            &d.socket,
            &json!({"cmd": "calibrate", "action": "accept_proposal"}),
        );
        assert_eq!(r["class"], "ERROR", "{r}");
        assert_eq!(
            r["message"],
            "permission denied: this command changes state and needs root"
        );
        assert_eq!(status(&d)["calibration"]["created"], "2025-06-01T12:00:00Z");
    } else {
        eprintln!("not root: the other-uid part of this test is skipped");
    }

    let a = cal(&mut d.client(), "accept_proposal", json!({}));
    assert_eq!(a["class"], "CAL", "{a}");
    assert_eq!(a["event"], "proposal_accepted");
    assert_eq!(
        (a["profile"].as_str(), a["active"].as_str()),
        (Some("boat"), Some("boat"))
    );
    let accepted = vec3(&a["proposal"]["offset_ut"]);
    assert!(
        (accepted[0] - moved[0]).abs() < 0.3 && (accepted[1] - moved[1]).abs() < 0.3,
        "{accepted:?}"
    );
    assert!(a["message"].as_str().unwrap().starts_with(
        "hard-iron offset of profile \"boat\" changed from [12.00, -8.00, 5.00] to ["
    ));

    // Applied: the heading follows the truth.
    let (after_rms, cals) = watch_heading(&mut w, 5, 60);
    assert!(
        after_rms < 1.0,
        "heading error {before_rms:.2} deg before, {after_rms:.2} deg after accepting"
    );
    // The watcher heard the acceptance.
    assert!(
        cals.iter().any(|c| c["event"] == "proposal_accepted"),
        "{cals:?}"
    );
    println!(
        "tracking: proposed {off:?} uT (platform now {moved:?}), change {change:.2} uT; heading error RMS {before_rms:.2} deg before, {waiting_rms:.2} deg while proposed, {after_rms:.2} deg after accepting"
    );

    // Persisted: the same profile with the new offset, made now.
    let file = store::load_calibration_file(&path).unwrap();
    assert_eq!(file.active.as_deref(), Some("boat"));
    let p = &file.profiles["boat"];
    // The published offset is rounded to 0.0001 uT.
    assert!(
        p.iron
            .offset_ut
            .iter()
            .zip(&accepted)
            .all(|(s, a)| (s - a).abs() < 1e-3),
        "stored {:?}, accepted {accepted:?}",
        p.iron.offset_ut
    );
    assert_eq!(
        (p.iron.matrix, p.mode, p.dip_deg),
        (old.iron.matrix, old.mode, old.dip_deg)
    );
    assert_ne!(p.created, old.created);
    let st = status(&d);
    let c = &st["calibration"];
    assert_eq!(c["created"], p.created.as_str(), "{c}");
    assert!(num(c, "age_s") < 60.0, "{c}");
    assert!(c["proposal"].is_null(), "{c}");

    // With tracking off: nothing proposed, the heading as wrong as ever.
    let (off_rms, off_cals) = off_watch.join().unwrap();
    assert!(off_cals.is_empty(), "{off_cals:?}");
    assert!(off_rms > 7.0, "{off_rms}");
    let c = &status(&d_off)["calibration"];
    assert!(c["tracking"].is_null() && c["proposal"].is_null(), "{c}");
    let e = cal(&mut d_off.client(), "accept_proposal", json!({}));
    assert_eq!(
        e["message"],
        "calibrate accept_proposal: background hard-iron tracking is off (calibration.track_hard_iron = false): nothing is proposed"
    );
    assert_eq!(
        store::load_calibration_file(&path_off).unwrap().profiles["boat"],
        old
    );
}

#[test]
fn compassctl_accepts_a_proposal_for_the_simulators_start_calibration() {
    let sb = Sandbox::without_gyro();
    let d = sb.start(&with(TURNING, &["calibration.track_hard_iron=true"]));
    let ctl = |args: &[&str]| {
        let mut a = vec!["--socket".to_string(), d.socket.display().to_string()];
        a.extend(args.iter().map(|s| s.to_string()));
        common::run(common::COMPASSCTL, &a, &[])
    };
    assert_eq!(status(&d)["calibration"]["source"], "sim");
    let early = ctl(&["calibrate", "accept-proposal"]);
    assert_eq!(early.code(), Some(1), "{early:?}");
    assert!(
        early.stderr.contains(
            "calibrate accept_proposal: no hard-iron proposal to accept: no tracking window has ended yet"
        ),
        "{}",
        early.stderr
    );
    let start = Instant::now();
    let proposal = loop {
        assert!(start.elapsed() < Duration::from_secs(12), "no proposal");
        let st = status(&d);
        if !st["calibration"]["proposal"].is_null() {
            break st["calibration"]["proposal"].clone();
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(proposal["profile"], "default");
    let text = ctl(&["status"]);
    assert!(
        text.stdout
            .contains("  PROPOSED hard iron for \"default\": ["),
        "{}",
        text.stdout
    );
    assert!(
        text.stdout.contains("  hard-iron tracking: "),
        "{}",
        text.stdout
    );

    let ok = ctl(&["calibrate", "accept-proposal"]);
    assert_eq!(ok.code(), Some(0), "{ok:?}");
    assert!(
        ok.stdout.starts_with(
            "hard-iron offset of profile \"default\" changed from [12.00, -8.00, 5.00] to ["
        ),
        "{}",
        ok.stdout
    );
    let file = store::load_calibration_file(&sb.dir.path().join("state/calibration.toml")).unwrap();
    assert_eq!(file.active.as_deref(), Some("default"));
    let p = &file.profiles["default"];
    assert_eq!(p.mode, CalMode::Manual);
    assert!((p.iron.offset_ut[0] - 16.0).abs() < 0.3 && (p.iron.offset_ut[1] + 11.0).abs() < 0.3);
    assert_eq!(p.iron.offset_ut[2], 5.0);
    assert_eq!(p.iron.matrix, exact_profile().iron.matrix);
    let st = status(&d);
    let c = &st["calibration"];
    assert_eq!(
        (c["source"].as_str(), c["profile"].as_str()),
        (Some("profile"), Some("default"))
    );
    assert_eq!(c["mode"], "manual");
    assert!(num(c, "age_s") < 60.0, "{c}");
    // Nothing left to accept.
    let again = ctl(&["calibrate", "accept-proposal"]);
    assert_eq!(again.code(), Some(1), "{again:?}");
}

#[test]
fn a_window_without_a_full_turn_is_refused_counted_and_a_session_pauses_tracking() {
    let sb = Sandbox::without_gyro();
    let d = sb.start(&with(
        TURNING,
        &[
            // Swinging at anchor: 90 degrees to and fro, never a circle.
            "sim.scenario=[{kind=\"turn\",rate_dps=30.0,angle_deg=90.0},{kind=\"turn\",rate_dps=-30.0,angle_deg=-90.0}]",
            "calibration.track_hard_iron=true",
            "calibration.track_window_s=3",
        ],
    ));
    let start = Instant::now();
    let t = loop {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "fewer than 2 windows"
        );
        let t = status(&d)["calibration"]["tracking"].clone();
        if num(&t, "windows") >= 2.0 {
            break t;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(t["accepted"], 0, "{t}");
    assert_eq!(t["refused"], t["windows"], "{t}");
    assert_eq!(t["proposals"], 0, "{t}");
    let why = t["last_reason"].as_str().unwrap();
    assert!(why.starts_with("heading coverage too small: "), "{why}");
    // 90 degrees swung, give or take the seaway's yaw of the raw field.
    let covered: f64 = why["heading coverage too small: ".len()..]
        .split(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{why}"));
    assert!((80.0..=120.0).contains(&covered), "{why}");
    assert!(status(&d)["calibration"]["proposal"].is_null());
    let e = cal(&mut d.client(), "accept_proposal", json!({}));
    let msg = e["message"].as_str().unwrap();
    assert!(
        msg.starts_with("calibrate accept_proposal: no hard-iron proposal to accept: none of "),
        "{msg}"
    );

    // A person's session pauses tracking; after it, a new window starts.
    let mut s = d.client();
    assert_eq!(
        cal(&mut s, "start", json!({"mode": "level"}))["event"],
        "started"
    );
    std::thread::sleep(Duration::from_millis(300));
    let t = status(&d)["calibration"]["tracking"].clone();
    assert_eq!(
        (t["state"].as_str(), t["received"].as_u64()),
        (Some("paused"), Some(0)),
        "{t}"
    );
    assert_eq!(cal(&mut s, "abort", json!({}))["event"], "aborted");
    std::thread::sleep(Duration::from_millis(300));
    let t = status(&d)["calibration"]["tracking"].clone();
    assert_eq!(t["state"], "collecting", "{t}");
    assert!(num(&t, "received") >= 1.0, "{t}");
}
