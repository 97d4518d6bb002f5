//! Calibration sessions over the real socket with the built compassd on the
//! simulator: a level session from start to commit (CAL progress, the fit
//! against the simulated platform's hard iron, the heading against SIM truth
//! before and after, the file in the state directory, a restart), and the
//! refusals: a stop too early, a second session, a commit by a user who is
//! not an administrator, a commit to a read-only state directory, and a
//! corrupt calibration file at start.
//!
//! The simulated boat turns on the spot at 60 deg/s (no speed, so no
//! apparent gravity of the turn), so a full circle takes 6 s (120 reports
//! at 20 Hz); the turn-rate gate is raised to 90 deg/s with
//! `calibration.gates` to allow it. Heading errors are taken over a full
//! circle: the error of a hard iron changes sign around it.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{heading_diff, Client, Daemon, Sandbox};
use compassd::calib::CalMode;
use compassd::core::IronCorrection;
use compassd::store::{self, CalibrationFile, Profile};
use serde_json::{json, Value};

/// The platform of config/sim.toml: hard iron, microtesla.
const SIM_HARD_IRON_UT: [f64; 3] = [12.0, -8.0, 5.0];

/// A boat turning steadily on the spot, uncalibrated at start. Every test
/// here runs magnetic-only (`Sandbox::without_gyro`): at 60 deg/s the
/// gyro-aided filter's heading lags by the gyro's scale and bias errors
/// and smooths a wrong calibration's once-a-turn error, which is what these
/// tests measure.
const TURNING: &[&str] = &[
    "sim.start_calibrated=false",
    "sim.scenario=[{kind=\"turn\",rate_dps=60.0,duration_s=100000.0}]",
    "sim.speed_kn=0.0",
    "sensors.rate_hz=20",
    "calibration.gates.max_turn_rate_deg_s=90.0",
    "socket.mode=\"0666\"",
];

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} is not a number in {v}"))
}

fn cal(c: &mut Client, action: &str, extra: Value) -> Value {
    let mut req = json!({"cmd": "calibrate", "action": action});
    if let Value::Object(m) = extra {
        for (k, v) in m {
            req[k] = v;
        }
    }
    c.send(req);
    // The starter's connection also carries the session's progress.
    loop {
        let v = c.recv().expect("a reply");
        if !(v["class"] == "CAL" && v["event"] == "progress") {
            return v;
        }
    }
}

fn flags(att: &Value) -> Vec<String> {
    att["flags"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|f| f.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

/// RMS of ATT mheading minus SIM truth over `n` pairs, and whether every
/// ATT had the `uncalibrated` flag. When `calibrated`, reports with the flag
/// and the first few pairs are skipped (a commit reaches the core within a
/// cycle or two).
fn heading_error_rms(d: &Daemon, n: usize, calibrated: bool) -> (f64, bool) {
    let mut skip = if calibrated { 5 } else { 0 };
    let mut c = d.client();
    c.send(json!({"cmd": "watch", "enable": true}));
    let (mut sum, mut count, mut all_uncal) = (0.0, 0, true);
    let mut att: Option<Value> = None;
    let start = Instant::now();
    while count < n {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "only {count} pairs"
        );
        let v = c.recv().expect("stream");
        match v["class"].as_str() {
            Some("ATT") => att = Some(v),
            Some("SIM") => {
                let Some(a) = att.take() else { continue };
                let uncal = flags(&a).iter().any(|f| f == "uncalibrated");
                if calibrated && uncal {
                    continue;
                }
                if skip > 0 {
                    skip -= 1;
                    continue;
                }
                all_uncal &= uncal;
                let e = heading_diff(num(&a, "mheading"), num(&v, "mheading"));
                sum += e * e;
                count += 1;
            }
            _ => {}
        }
    }
    ((sum / n as f64).sqrt(), all_uncal)
}

/// Reads a session's stream until a progress report says ready; returns
/// the progress reports seen.
fn follow_until_ready(c: &mut Client, limit: Duration) -> Vec<Value> {
    let start = Instant::now();
    let mut seen = Vec::new();
    loop {
        assert!(
            start.elapsed() < limit,
            "not ready after {limit:?}; last progress: {:?}",
            seen.last()
        );
        let v = c.recv().expect("CAL stream");
        assert_eq!(v["class"], "CAL", "{v}");
        if v["event"] != "progress" {
            continue;
        }
        let ready = v["ready"] == true;
        seen.push(v);
        if ready {
            return seen;
        }
    }
}

fn is_root() -> bool {
    // SAFETY: getuid has no preconditions.
    unsafe { libc::getuid() == 0 }
}

fn open_sandbox_to_others(sb: &Sandbox) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(sb.dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
}

#[test]
fn level_session_calibrates_the_simulator_and_survives_a_restart() {
    let sb = Sandbox::without_gyro();
    let state = sb.dir.path().join("state");
    let mut d = sb.start(TURNING);

    let (before_rms, all_uncal) = heading_error_rms(&d, CIRCLE, false);
    assert!(
        all_uncal,
        "reports without the uncalibrated flag before commit"
    );
    // 14.4 uT of horizontal hard iron against a 20 uT horizontal field.
    assert!(
        before_rms > 10.0,
        "uncalibrated error only {before_rms} deg"
    );

    let mut owner = d.client();
    let r = cal(&mut owner, "start", json!({"mode": "level"}));
    assert_eq!(r["class"], "CAL", "{r}");
    assert_eq!(r["event"], "started");
    assert_eq!(r["state"], "collecting");
    assert_eq!(r["mode"], "level");
    assert_eq!(r["profile"], "default");
    let record = PathBuf::from(r["record"].as_str().expect("record path"));
    assert_eq!(record.parent(), Some(state.as_path()));

    // One session at a time, and the error names who holds it.
    let e = cal(&mut d.client(), "start", json!({"mode": "3d"}));
    assert_eq!(e["class"], "ERROR", "{e}");
    let msg = e["message"].as_str().unwrap();
    assert!(
        msg.starts_with(
            "calibrate start: a level calibration session for profile \"default\" is already running, started by uid "
        ),
        "{msg}"
    );
    assert!(msg.ends_with("s ago; stop or abort it first"), "{msg}");

    // Progress about once a second, with growing points and coverage.
    let progress = follow_until_ready(&mut owner, Duration::from_secs(40));
    assert!(progress.len() >= 3, "{} progress reports", progress.len());
    for w in progress.windows(2) {
        assert!(num(&w[1], "points") >= num(&w[0], "points"));
        let dt = num(&w[1], "elapsed_s") - num(&w[0], "elapsed_s");
        assert!((0.5..=2.0).contains(&dt), "progress {dt} s apart");
        for k in ["mode", "profile", "received", "lost"] {
            assert!(!w[1][k].is_null(), "progress lacks {k}: {}", w[1]);
        }
    }
    let last = progress.last().unwrap();
    assert!(num(last, "coverage_pct") >= 300.0 / 3.6, "{last}");
    assert!(num(last, "largest_gap_deg") <= 60.0, "{last}");
    assert!(num(last, "fit_error_pct") < 2.0, "{last}");
    // Refusal reasons while not ready.
    assert!(
        progress[0]["ready"] == false && !progress[0]["reasons"].as_array().unwrap().is_empty(),
        "{}",
        progress[0]
    );

    // Stop from another connection: accepted, with the platform's hard iron.
    let mut admin = d.client();
    let s = cal(&mut admin, "stop", json!({}));
    assert_eq!(s["class"], "CAL", "{s}");
    assert_eq!(s["event"], "stopped");
    assert_eq!(s["verdict"], "accepted", "{s}");
    assert_eq!(s["state"], "accepted");
    let off: Vec<f64> = s["fit"]["offset_ut"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        (off[0] - SIM_HARD_IRON_UT[0]).abs() < 0.5 && (off[1] - SIM_HARD_IRON_UT[1]).abs() < 0.5,
        "fitted offset {off:?}, platform {SIM_HARD_IRON_UT:?}"
    );
    assert_eq!(s["fit"]["kind"], "level");
    // The horizontal field of the World Magnetic Model at the Solent in
    // June 2026: hypot(19.957, 0.285) = 19.96 uT.
    let h = num(&s["fit"], "field_ut");
    assert!((h - 19.96).abs() < 0.3, "horizontal field {h}");
    // The starter's stream hears the verdict too.
    let start = Instant::now();
    loop {
        let v = owner.recv().expect("stream");
        if v["event"] == "stopped" {
            assert_eq!(v["verdict"], "accepted");
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(5));
    }

    // A user who is not an administrator cannot commit.
    if is_root() {
        open_sandbox_to_others(&sb);
        let r = common::request_as(
            65534,
            65534,
            &d.socket,
            &json!({"cmd": "calibrate", "action": "commit"}),
        );
        assert_eq!(r["class"], "ERROR", "{r}");
        assert_eq!(
            r["message"],
            "permission denied: this command changes state and needs root"
        );
        // ... nor drive a session someone else started.
        let r = common::request_as(
            65534,
            65534,
            &d.socket,
            &json!({"cmd": "calibrate", "action": "abort"}),
        );
        assert!(
            r["message"].as_str().unwrap().starts_with(
                "calibrate abort: permission denied: the session was started by uid 0"
            ),
            "{r}"
        );
        let a = d.client().request(json!({"cmd": "poll"}));
        assert!(flags(&a).contains(&"uncalibrated".to_string()), "{a}");
    } else {
        eprintln!("not root: the other-uid part of this test is skipped");
    }

    let k = cal(&mut admin, "commit", json!({}));
    assert_eq!(k["class"], "CAL", "{k}");
    assert_eq!(k["event"], "committed");
    assert_eq!(k["profile"], "default");
    assert_eq!(k["active"], "default");
    assert_eq!(k["state"], "idle");

    let (after_rms, _) = heading_error_rms(&d, CIRCLE, true);
    assert!(
        after_rms < 1.0 && after_rms < before_rms / 10.0,
        "heading error {before_rms:.2} deg before, {after_rms:.2} deg after"
    );
    println!(
        "level session: offset {off:?} uT (platform {SIM_HARD_IRON_UT:?}), horizontal field {h:.2} uT; heading error RMS over a circle: uncalibrated {before_rms:.2} deg, calibrated {after_rms:.2} deg"
    );
    let a = d.client().request(json!({"cmd": "poll"}));
    assert!(!flags(&a).contains(&"uncalibrated".to_string()), "{a}");

    // The store in the state directory.
    let file = store::load_calibration_file(&state.join("calibration.toml")).unwrap();
    assert_eq!(file.active.as_deref(), Some("default"));
    let p = &file.profiles["default"];
    assert_eq!(p.mode, CalMode::Level);
    for i in 0..3 {
        assert!(
            (p.iron.offset_ut[i] - off[i]).abs() < 1e-3,
            "{:?} vs {off:?}",
            p.iron.offset_ut
        );
    }
    assert!(p.points >= 30);
    // The raw recording of the session reads back.
    let rec = compassd::recording::read_file(&record).unwrap();
    assert!(rec.rows.len() > 100, "{} rows", rec.rows.len());
    assert!(rec.rows.iter().all(|r| r.pitch_roll_deg.is_some()));

    // Restart: the profile is active from the start.
    d.terminate();
    let d = sb.start(TURNING);
    let st = d.client().request(json!({"cmd": "status"}));
    assert_eq!(st["calibrated"], true, "{st}");
    let c = &st["calibration"];
    assert_eq!(c["source"], "profile", "{c}");
    assert_eq!(c["profile"], "default");
    assert_eq!(c["mode"], "level");
    assert!(num(c, "age_s") < 300.0, "{c}");
    let a = d.client().request(json!({"cmd": "poll"}));
    assert!(!flags(&a).contains(&"uncalibrated".to_string()), "{a}");
    let (restart_rms, _) = heading_error_rms(&d, 20, true);
    assert!(restart_rms < 1.0, "after restart {restart_rms}");
    let pr = cal(&mut d.client(), "profiles", json!({}));
    assert_eq!(pr["active"], "default");
    assert_eq!(pr["profiles"][0]["name"], "default");
    assert_eq!(pr["profiles"][0]["active"], true);
}

#[test]
fn stop_too_early_is_refused_with_the_reason_and_nothing_is_applied() {
    let sb = Sandbox::without_gyro();
    let d = sb.start(TURNING);
    let mut c = d.client();
    let e = cal(&mut c, "start", json!({"mode": "2d"}));
    assert_eq!(
        e["message"],
        "calibrate start: unknown mode \"2d\"; known: level, 3d, swing, three-heading, tilt-level, tilt-flip, accel"
    );
    let e = cal(&mut c, "start", json!({"mode": "level", "speed": 1}));
    assert_eq!(
        e["message"],
        "calibrate start: unexpected field \"speed\" (this action takes mode, profile)"
    );
    let e = cal(&mut c, "spin", json!({}));
    assert!(
        e["message"]
            .as_str()
            .unwrap()
            .starts_with("calibrate spin: unknown action \"spin\"; known: start,"),
        "{e}"
    );
    let r = cal(
        &mut c,
        "start",
        json!({"mode": "level", "profile": "motor-on"}),
    );
    assert_eq!(r["event"], "started", "{r}");
    let s = cal(&mut c, "stop", json!({}));
    assert_eq!(s["event"], "stopped", "{s}");
    assert_eq!(s["verdict"], "refused");
    assert_eq!(s["state"], "collecting");
    let reasons: Vec<&str> = s["reasons"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|r| r.as_str())
        .collect();
    assert!(
        reasons[0].starts_with("too few points: ") && reasons[0].ends_with(" < 30"),
        "{reasons:?}"
    );
    let k = cal(&mut c, "commit", json!({}));
    assert_eq!(
        k["message"],
        "calibrate commit: the session has no accepted fit yet: stop it first"
    );
    let st = cal(&mut c, "status", json!({}));
    assert_eq!(st["state"], "collecting");
    assert_eq!(st["profile"], "motor-on");
    // Nothing was applied or saved.
    let a = d.client().request(json!({"cmd": "poll"}));
    assert!(flags(&a).contains(&"uncalibrated".to_string()), "{a}");
    assert!(!sb.dir.path().join("state/calibration.toml").exists());
    // Abort ends it; a second abort has nothing to end.
    let ab = cal(&mut c, "abort", json!({}));
    assert_eq!(ab["event"], "aborted", "{ab}");
    assert_eq!(ab["state"], "idle");
    assert_eq!(cal(&mut c, "status", json!({}))["state"], "idle");
    let e = cal(&mut c, "abort", json!({}));
    assert_eq!(
        e["message"],
        "calibrate abort: no calibration session (calibrate start --mode ...)"
    );
    let st = d.client().request(json!({"cmd": "status"}));
    assert_eq!(st["class"], "STATUS");
    assert!(st["calibration"]["session"].is_null(), "{st}");
    assert_eq!(st["calibration"]["source"], "none");
}

/// A tmpfs mounted for the length of a test.
struct TmpfsMount {
    dir: PathBuf,
}

impl TmpfsMount {
    fn new(dir: &Path) -> Option<Self> {
        let out = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=4m,mode=0755", "tmpfs"])
            .arg(dir)
            .output();
        match out {
            Ok(o) if o.status.success() => Some(TmpfsMount {
                dir: dir.to_path_buf(),
            }),
            _ => None,
        }
    }

    fn remount(&self, how: &str) {
        let ok = std::process::Command::new("mount")
            .args(["-o", &format!("remount,{how}")])
            .arg(&self.dir)
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "remount {how} failed");
    }
}

impl Drop for TmpfsMount {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.dir)
            .status();
    }
}

/// Reports in a full circle.
const CIRCLE: usize = 120;

/// A poor old calibration: identity, so the heading is off by the hard iron.
fn old_profile() -> Profile {
    Profile {
        mode: CalMode::Manual,
        created: "2025-06-01T12:00:00Z".into(),
        iron: IronCorrection {
            offset_ut: [0.0; 3],
            matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            residual_ut: 0.0,
        },
        field_ut: 50.0,
        dip_deg: None,
        points: 0,
        deviation: None,
        swing: Vec::new(),
        notes: String::new(),
    }
}

#[test]
fn commit_to_a_read_only_state_dir_is_an_error_and_changes_nothing() {
    let sb = Sandbox::without_gyro();
    let state = sb.dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    // A read-only file system where mounting works; else the state
    // directory replaced by a regular file under the daemon's feet.
    let mount = TmpfsMount::new(&state);
    if mount.is_none() {
        eprintln!("cannot mount a tmpfs here: the state directory is replaced by a file instead");
    }
    let path = state.join("calibration.toml");
    store::write_calibration_file(&path, &CalibrationFile::single("old", old_profile())).unwrap();
    let old_bytes = std::fs::read(&path).unwrap();

    // No raw recording: a file open for writing would keep the tmpfs from
    // being remounted read-only.
    let mut sets = TURNING.to_vec();
    sets.push("calibration.record_raw=false");
    let d = sb.start(&sets);
    let st = d.client().request(json!({"cmd": "status"}));
    assert_eq!(st["calibration"]["source"], "profile", "{st}");
    assert_eq!(st["calibration"]["profile"], "old");
    let (old_rms, _) = heading_error_rms(&d, CIRCLE, true);
    assert!(old_rms > 10.0, "the old calibration gives {old_rms} deg");

    let mut c = d.client();
    assert_eq!(
        cal(&mut c, "start", json!({"mode": "level"}))["event"],
        "started"
    );
    follow_until_ready(&mut c, Duration::from_secs(40));
    let s = cal(&mut c, "stop", json!({}));
    assert_eq!(s["verdict"], "accepted", "{s}");

    let moved = sb.dir.path().join("state.moved");
    match &mount {
        Some(m) => m.remount("ro"),
        None => {
            std::fs::rename(&state, &moved).unwrap();
            std::fs::write(&state, "not a directory").unwrap();
        }
    }
    let e = cal(&mut c, "commit", json!({}));
    assert_eq!(e["class"], "ERROR", "{e}");
    let msg = e["message"].as_str().unwrap();
    assert!(
        msg.starts_with(
            "calibrate commit: cannot save the calibration; the running calibration is unchanged: state dir "
        ),
        "{msg}"
    );
    let why = if mount.is_some() {
        "cannot create temporary file: Read-only file system"
    } else {
        "cannot create: File exists"
    };
    assert!(msg.ends_with(why), "{msg}");
    // The old calibration still runs, and its file is intact.
    let st = d.client().request(json!({"cmd": "status"}));
    assert_eq!(st["calibration"]["profile"], "old", "{st}");
    let (still_rms, _) = heading_error_rms(&d, CIRCLE, true);
    assert!(still_rms > 10.0, "{still_rms}");
    let old_path = if mount.is_some() {
        path.clone()
    } else {
        moved.join("calibration.toml")
    };
    assert_eq!(std::fs::read(&old_path).unwrap(), old_bytes);

    // Writable again: the same accepted fit commits.
    match &mount {
        Some(m) => m.remount("rw"),
        None => {
            std::fs::remove_file(&state).unwrap();
            std::fs::rename(&moved, &state).unwrap();
        }
    }
    let k = cal(&mut c, "commit", json!({}));
    assert_eq!(k["event"], "committed", "{k}");
    let file = store::load_calibration_file(&path).unwrap();
    assert_eq!(file.active.as_deref(), Some("default"));
    assert!(file.profiles.contains_key("old"));
    let (new_rms, _) = heading_error_rms(&d, 20, true);
    assert!(new_rms < 1.0, "{new_rms}");
    println!("heading error RMS over a circle: old calibration {old_rms:.2} deg, after the refused commit {still_rms:.2} deg, after the commit {new_rms:.2} deg");
    drop(d);
}

#[test]
fn a_corrupt_calibration_file_is_moved_aside_and_the_daemon_runs_uncalibrated() {
    let sb = Sandbox::without_gyro();
    let state = sb.dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    let garbage = "format = \"compassd-calibration\"\nversion = 1\nactive = [[[\n";
    std::fs::write(state.join("calibration.toml"), garbage).unwrap();
    // config/sim.toml starts calibrated; a corrupt store overrides that.
    let d = sb.start(&[]);
    // A report means the store was opened (the socket may come first).
    let a = d.client().request(json!({"cmd": "poll"}));
    assert!(flags(&a).contains(&"uncalibrated".to_string()), "{a}");
    let moved = state.join("calibration.toml.corrupt-1");
    assert_eq!(std::fs::read_to_string(&moved).unwrap(), garbage);
    assert!(!state.join("calibration.toml").exists());
    let log = d.stderr();
    assert!(
        log.lines()
            .any(|l| l.contains("ERROR") && l.contains(&moved.display().to_string())),
        "{log}"
    );
    let st = d.client().request(json!({"cmd": "status"}));
    assert_eq!(st["calibrated"], false, "{st}");
    let c = &st["calibration"];
    assert_eq!(c["source"], "none");
    let problem = c["problem"].as_str().expect("a problem in STATUS");
    assert!(
        problem.contains("calibration.toml: line 4: ")
            && problem.ends_with(&format!(
                "; moved aside to {}; running uncalibrated",
                moved.display()
            )),
        "{problem}"
    );
    // compassctl status says so in words.
    let out = common::run(
        common::COMPASSCTL,
        &[
            "--socket".into(),
            d.socket.display().to_string(),
            "status".into(),
        ],
        &[],
    );
    assert!(
        out.stdout.contains("calibration: none (uncalibrated)"),
        "{}",
        out.stdout
    );
    assert!(out.stdout.contains("  problem: "), "{}", out.stdout);
}

#[test]
fn an_unusable_state_dir_is_one_clear_line_naming_it() {
    let sb = Sandbox::without_gyro();
    let file = sb.dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let dir = file.join("state");
    let o = sb.run(&["--set", &format!("daemon.state_dir={}", dir.display())]);
    // Only a change of configuration mends it: EX_CONFIG, not restarted.
    assert_eq!(o.code(), Some(78), "{o:?}");
    assert_eq!(
        o.err_lines(),
        vec![format!(
            "compassd: daemon.state_dir {}: cannot create: Not a directory",
            dir.display()
        )]
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "x");
}

#[test]
fn swing_session_adds_a_deviation_curve_to_the_running_calibration() {
    let sb = Sandbox::without_gyro();
    // Six headings 60 degrees apart, 2.4 s steady on each (the reference
    // pairs with the last 2 s), turning between them at 60 deg/s.
    let d = sb.start(&[
        "sim.scenario=[{kind=\"steady\",duration_s=2.4},{kind=\"turn\",rate_dps=60.0,angle_deg=60.0}]",
        "sim.speed_kn=0.0",
        "sim.initial_heading_deg=10.0",
        "calibration.gates.min_swing_points=6",
        "calibration.gates.max_turn_rate_deg_s=90.0",
    ]);
    let mut c = d.client();
    let r = cal(
        &mut c,
        "start",
        json!({"mode": "swing", "profile": "swung"}),
    );
    assert_eq!(r["event"], "started", "{r}");
    let e = cal(&mut c, "reference", json!({"heading_deg": "north"}));
    assert_eq!(
        e["message"],
        "calibrate reference: \"heading_deg\" must be a number, got \"north\""
    );
    let mut w = d.client();
    w.send(json!({"cmd": "watch", "enable": true}));
    // Take a reference 2.1 s (21 reports) into each steady leg, with the
    // simulator's true magnetic heading as the known one.
    let (mut steady, mut last_h, mut taken) = (0, f64::NAN, Vec::new());
    let start = Instant::now();
    while taken.len() < 6 {
        assert!(start.elapsed() < Duration::from_secs(40), "{taken:?}");
        let v = w.recv().expect("stream");
        if v["class"] != "SIM" {
            continue;
        }
        let h = num(&v, "heading");
        steady = if (h - last_h).abs() < 0.01 {
            steady + 1
        } else {
            0
        };
        last_h = h;
        if steady == 21 {
            let r = cal(
                &mut c,
                "reference",
                json!({"heading_deg": num(&v, "mheading")}),
            );
            assert_eq!(r["event"], "reference", "{r}");
            taken.push(r["reference"].clone());
        }
    }
    let s = cal(&mut c, "stop", json!({}));
    assert_eq!(s["verdict"], "accepted", "{s}");
    let f = &s["fit"];
    assert_eq!(f["kind"], "deviation");
    assert_eq!(f["swing"].as_array().unwrap().len(), 6);
    // The simulator starts with its exact iron calibration: what is left is
    // small and smooth.
    assert!(num(f, "residual_deg") < 0.5, "{f}");
    let coeffs: Vec<f64> = f["deviation_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(coeffs.iter().all(|c| c.abs() < 2.0), "{coeffs:?}");
    assert_eq!(cal(&mut c, "commit", json!({}))["event"], "committed");

    let file = store::load_calibration_file(&sb.dir.path().join("state/calibration.toml")).unwrap();
    let p = &file.profiles["swung"];
    assert_eq!(p.mode, CalMode::Manual);
    assert_eq!(p.iron.offset_ut, SIM_HARD_IRON_UT);
    let stored = p.deviation.expect("a deviation curve").coeffs_deg;
    // The swing's points are a field of the profile now, not text.
    assert_eq!(p.swing.len(), 6, "{:?}", p.swing);
    assert!(p.swing.iter().all(|s| s.residual_deg.is_none()));
    assert!(!p.notes.contains("swing points"), "{}", p.notes);
    for (s, c) in stored.iter().zip(&coeffs) {
        assert!((s - c).abs() < 1e-3, "{stored:?} vs {coeffs:?}");
    }
    let st = d.client().request(json!({"cmd": "status"}));
    assert_eq!(st["calibration"]["deviation"], true, "{st}");
    let out = common::run(
        common::COMPASSCTL,
        &[
            "--socket".into(),
            d.socket.display().to_string(),
            "deviation".into(),
        ],
        &[],
    );
    assert!(
        out.stdout
            .starts_with("Deviation card: the daemon's profile \"swung\"\n"),
        "{}",
        out.stdout
    );
    assert!(out.stdout.contains("6 measured points"), "{}", out.stdout);
}
