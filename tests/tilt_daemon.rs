//! The tilt calibrations over the real socket with the built compassd on
//! the simulator, each from start to commit, checked against the
//! simulator's truth: the reported pitch and roll against the true ones
//! while the platform is held still at attitudes the procedure never saw.
//!
//! - level here, on the electrolytic tilt sensor (offset 0.05 / -0.04 deg,
//!   gain 0.5 / -0.4 %, cross-axis 0.3 / -0.2 %): held level, then checked;
//! - the two-position flip on the same sensor, on a slope of 1.5 / -1.0
//!   deg, turned half a turn between the marks;
//! - the accelerometer procedure on a simulated accelerometer (`[sim.accel]`,
//!   offset up to 30 mg, scale errors up to 2 %, cross-axis coupling up to
//!   0.4 %), held in the 6 faces and 8 corners of a box.
//!
//! Windows are shortened with `calibration.tilt_gates` so that each run
//! takes seconds. The errors are the means over each still hold (the first
//! second after a move left out: the fluid's lag), so noise does not count.
//!
//! Every sandbox here runs without the gyro (`Sandbox::without_gyro`): the
//! procedures are checked against the reported pitch and roll, which
//! gyro-aided are the attitude filter's rather than the tilt sensor's.

mod common;

use std::time::{Duration, Instant};

use common::{Client, Daemon, Sandbox};
use compassd::core::tilt::from_accel;
use compassd::store::CalibrationFile;
use nalgebra::Vector3;
use serde_json::{json, Value};

/// Errors a calibrated tilt must stay within, degrees.
const LIMIT_DEG: f64 = 0.05;

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} is not a number in {v}"))
}

fn cal(c: &mut Client, action: &str) -> Value {
    c.send(json!({"cmd": "calibrate", "action": action}));
    loop {
        let v = c.recv().expect("a reply");
        if !(v["class"] == "CAL" && v["event"] == "progress") {
            return v;
        }
    }
}

fn hold(heading: f64, pitch: f64, roll: f64, secs: f64) -> String {
    format!("{{kind=\"hold\",heading_deg={heading:?},pitch_deg={pitch:?},roll_deg={roll:?},duration_s={secs:?}}}")
}

fn scenario(legs: &[String]) -> String {
    format!("sim.scenario=[{}]", legs.join(","))
}

/// The common settings: 20 Hz, short windows, admin for anyone.
fn sets(extra: &[String]) -> Vec<String> {
    let mut v: Vec<String> = [
        "sensors.rate_hz=20",
        "sim.tilt_rate_hz=20",
        "sim.speed_kn=0.0",
        "calibration.tilt_gates.window_s=2.0",
        "calibration.tilt_gates.min_still_s=1.5",
        "calibration.tilt_gates.accel_still_s=0.5",
        "socket.mode=\"0666\"",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(extra.iter().cloned());
    v
}

fn start(sb: &Sandbox, sets: &[String]) -> Daemon {
    let refs: Vec<&str> = sets.iter().map(String::as_str).collect();
    sb.start(&refs)
}

/// One still hold as seen on the stream: the truth and the mean error of
/// the reported pitch and roll.
#[derive(Debug, Clone, Copy)]
#[allow(dead_code)] // `truth` is for the failure messages.
struct Held {
    truth: (f64, f64, f64),
    pitch_err: f64,
    roll_err: f64,
    n: usize,
}

/// Watches ATT and SIM pairs and tracks the still hold the truth is in.
struct Watcher {
    c: Client,
    att: Option<Value>,
    /// The truth (heading, pitch, roll) of the current hold.
    key: Option<(f64, f64, f64)>,
    /// Whether the current hold began while watching.
    seen_start: bool,
    /// Reports in the current hold.
    since: usize,
    sum: (f64, f64),
    n: usize,
}

impl Watcher {
    fn new(d: &Daemon) -> Watcher {
        let mut c = d.client();
        c.send(json!({"cmd": "watch", "enable": true}));
        Watcher {
            c,
            att: None,
            key: None,
            seen_start: false,
            since: 0,
            sum: (0.0, 0.0),
            n: 0,
        }
    }

    /// The next pair: (ATT, SIM).
    fn pair(&mut self) -> (Value, Value) {
        loop {
            let v = self.c.recv().expect("stream");
            match v["class"].as_str() {
                Some("ATT") => self.att = Some(v),
                Some("SIM") => {
                    if let Some(a) = self.att.take() {
                        if a["seq"] == v["seq"] {
                            return (a, v);
                        }
                    }
                }
                _ => {}
            }
        }
    }

    /// One pair through the hold tracker: the hold that ended with it, if
    /// it began while watching. Errors count from the 21st report of a hold
    /// (the first second: the fluid's lag after the move).
    fn step(&mut self) -> (Value, Option<Held>) {
        let (a, s) = self.pair();
        let key = (num(&s, "heading"), num(&s, "pitch"), num(&s, "roll"));
        let mut ended = None;
        if self.key != Some(key) {
            if let (Some(k), true) = (self.key, self.seen_start) {
                if self.n > 0 {
                    ended = Some(Held {
                        truth: k,
                        pitch_err: self.sum.0 / self.n as f64,
                        roll_err: self.sum.1 / self.n as f64,
                        n: self.n,
                    });
                }
            }
            self.seen_start = self.key.is_some();
            self.key = Some(key);
            self.since = 0;
            self.sum = (0.0, 0.0);
            self.n = 0;
        }
        self.since += 1;
        if self.since > 20 {
            self.sum.0 += num(&a, "pitch") - key.1;
            self.sum.1 += num(&a, "roll") - key.2;
            self.n += 1;
        }
        (a, ended)
    }

    /// The next hold that ends with at least `min_n` counted reports.
    fn next_hold(&mut self, min_n: usize, limit: Duration) -> Held {
        let t0 = Instant::now();
        loop {
            assert!(t0.elapsed() < limit, "no still hold within {limit:?}");
            if let (_, Some(h)) = self.step() {
                if h.n >= min_n {
                    return h;
                }
            }
        }
    }

    /// Waits until the truth has been still at `(pitch, roll)` for `secs`
    /// (20 Hz reports); returns the last ATT.
    fn wait_still_at(&mut self, pitch: f64, roll: f64, secs: f64, limit: Duration) -> Value {
        let t0 = Instant::now();
        loop {
            assert!(
                t0.elapsed() < limit,
                "not still at {pitch}/{roll} within {limit:?}"
            );
            let (a, _) = self.step();
            let at = self
                .key
                .is_some_and(|k| (k.1 - pitch).abs() < 1e-6 && (k.2 - roll).abs() < 1e-6);
            if at && self.since as f64 >= secs * 20.0 {
                return a;
            }
        }
    }
}

/// The largest mean error of `holds` checks, degrees (pitch and roll).
fn worst(holds: &[Held]) -> f64 {
    holds
        .iter()
        .map(|h| h.pitch_err.abs().max(h.roll_err.abs()))
        .fold(0.0, f64::max)
}

/// Commits and checks the reply, then reads `count` check holds.
fn commit_and_check(d: &Daemon, c: &mut Client, w: &mut Watcher, count: usize) -> Vec<Held> {
    let r = cal(c, "commit");
    assert_eq!(r["event"], "committed", "{r}");
    assert!(r["tilt_correction"].is_object(), "{r}");
    // Holds from now on run through the new calibration: skip the one in
    // progress.
    let _ = w.next_hold(1, Duration::from_secs(20));
    let holds: Vec<Held> = (0..count)
        .map(|_| w.next_hold(15, Duration::from_secs(30)))
        .collect();
    eprintln!("check holds after the commit: {holds:?}");
    let status = d.client().request(json!({"cmd": "status"}));
    assert!(status["calibration"]["tilt"].is_object(), "{status}");
    holds
}

fn stored_tilt(sb: &Sandbox) -> compassd::core::TiltCorrection {
    let path = sb.dir.path().join("state").join("calibration.toml");
    let text = std::fs::read_to_string(&path).expect("calibration.toml");
    let file = CalibrationFile::parse(&text, &path).expect("parses");
    file.tilt.expect("a [tilt] table")
}

#[test]
fn level_here_trims_the_tilt_sensor_to_the_truth() {
    let sb = Sandbox::without_gyro();
    let checks = [(3.0, -2.0), (-2.5, 3.0), (1.5, 2.5)];
    let mut legs = vec![hold(40.0, 0.0, 0.0, 6.0)];
    legs.extend(checks.iter().map(|(p, r)| hold(40.0, *p, *r, 2.5)));
    let mut d = start(&sb, &sets(&[scenario(&legs)]));
    let mut w = Watcher::new(&d);
    let mut c = d.client();
    c.send(json!({"cmd": "calibrate", "action": "start", "mode": "tilt-level"}));
    let r = c.recv().expect("started");
    assert_eq!(r["event"], "started", "{r}");
    // Before: the sensor's offsets show while level.
    let a = w.wait_still_at(0.0, 0.0, 2.2, Duration::from_secs(20));
    assert!((num(&a, "pitch") - 0.05).abs() <= 0.011, "{a}");
    let r = cal(&mut c, "stop");
    assert_eq!(r["verdict"], "accepted", "{r}");
    let t = &r["tilt"];
    assert!((num(t, "trim_pitch_deg") - 0.05).abs() < 0.003, "{t}");
    assert!((num(t, "trim_roll_deg") + 0.04).abs() < 0.003, "{t}");
    let holds = commit_and_check(&d, &mut c, &mut w, 3);
    assert!(worst(&holds) < LIMIT_DEG, "{holds:?}");
    let stored = stored_tilt(&sb);
    assert!((stored.trim_pitch_deg - 0.05).abs() < 0.003, "{stored:?}");
    d.terminate();
}

#[test]
fn level_here_refuses_a_rolling_boat() {
    let sb = Sandbox::without_gyro();
    let mut d = start(
        &sb,
        &sets(&["sim.scenario=[{kind=\"steady\",heading_deg=40.0,duration_s=1000.0}]".into()]),
    );
    // Through compassctl: start without following, then stop.
    let ctl = |args: &[&str]| {
        let mut v = vec!["--socket".to_string(), sb.socket.display().to_string()];
        v.extend(args.iter().map(|a| a.to_string()));
        common::run(common::COMPASSCTL, &v, &[])
    };
    let out = ctl(&["calibrate", "start", "--mode", "tilt-level", "--no-follow"]);
    assert_eq!(out.code(), Some(0), "{} {}", out.stdout, out.stderr);
    assert!(
        out.stdout.contains("calibration started: tilt-level"),
        "{}",
        out.stdout
    );
    std::thread::sleep(Duration::from_millis(2500));
    let out = ctl(&["calibrate", "stop"]);
    assert_eq!(out.code(), Some(1), "{} {}", out.stdout, out.stderr);
    assert!(
        out.stdout.contains("tilt-level calibration refused"),
        "{}",
        out.stdout
    );
    assert!(
        out.stdout.contains("  - moving: the tilt spreads"),
        "{}",
        out.stdout
    );
    let mut c = d.client();
    let r = cal(&mut c, "stop");
    assert_eq!(r["verdict"], "refused", "{r}");
    let mark = cal(&mut c, "mark");
    assert_eq!(mark["class"], "ERROR", "{mark}");
    // Nothing was applied or stored; the session goes on until aborted.
    let r = cal(&mut c, "commit");
    assert_eq!(r["class"], "ERROR", "{r}");
    assert_eq!(cal(&mut c, "abort")["event"], "aborted");
    assert!(!sb
        .dir
        .path()
        .join("state")
        .join("calibration.toml")
        .exists());
    d.terminate();
}

#[test]
fn two_position_flip_finds_the_zero_offsets_on_a_slope() {
    let sb = Sandbox::without_gyro();
    let checks = [(3.0, -2.0), (-2.5, 3.0), (0.0, 0.0)];
    let mut legs = vec![hold(30.0, 1.5, -1.0, 5.0), hold(210.0, -1.5, 1.0, 5.0)];
    legs.extend(checks.iter().map(|(p, r)| hold(120.0, *p, *r, 2.5)));
    let mut d = start(&sb, &sets(&[scenario(&legs)]));
    let mut w = Watcher::new(&d);
    let mut c = d.client();
    c.send(json!({"cmd": "calibrate", "action": "start", "mode": "tilt-flip"}));
    assert_eq!(c.recv().expect("started")["event"], "started");
    let r = cal(&mut c, "stop");
    assert_eq!(r["verdict"], "refused", "{r}");
    w.wait_still_at(1.5, -1.0, 2.2, Duration::from_secs(20));
    let r = cal(&mut c, "mark");
    assert_eq!(r["event"], "mark", "{r}");
    // The fluid settles in about 5 time constants (1.5 s), then the window.
    w.wait_still_at(-1.5, 1.0, 3.6, Duration::from_secs(20));
    let r = cal(&mut c, "mark");
    assert_eq!(r["event"], "mark", "{r}");
    let r = cal(&mut c, "stop");
    assert_eq!(r["verdict"], "accepted", "{r}");
    let f = &r["tilt"]["flip"];
    let off = &f["offset_deg"];
    assert!((off[0].as_f64().unwrap() - 0.05).abs() < 0.003, "{f}");
    assert!((off[1].as_f64().unwrap() + 0.04).abs() < 0.003, "{f}");
    // The slope: half the difference, the sensor's gain on it.
    assert!(
        (f["slope_deg"][0].as_f64().unwrap() - 1.5 * 1.005).abs() < 0.01,
        "{f}"
    );
    let holds = commit_and_check(&d, &mut c, &mut w, 3);
    assert!(worst(&holds) < LIMIT_DEG, "{holds:?}");
    let stored = stored_tilt(&sb);
    assert!(
        (stored.zero_offset_deg[1] + 0.04).abs() < 0.003,
        "{stored:?}"
    );
    d.terminate();
}

/// Pitch and roll that put gravity along `dir` in the body frame.
fn attitude_of(dir: [f64; 3]) -> (f64, f64) {
    let t = from_accel(&Vector3::from(dir)).expect("a direction");
    let r = |v: f64| (v * 1e6).round() / 1e6;
    (r(t.pitch_deg()), r(t.roll_deg()))
}

#[test]
fn accelerometer_procedure_removes_offset_scale_and_cross_axis() {
    let sb = Sandbox::without_gyro();
    let mut poses = vec![
        (0.0, 0.0),
        (0.0, 180.0),
        (90.0, 0.0),
        (-90.0, 0.0),
        (0.0, 90.0),
        (0.0, -90.0),
    ];
    for x in [-1.0, 1.0] {
        for y in [-1.0, 1.0] {
            for z in [-1.0, 1.0] {
                poses.push(attitude_of([x, y, z]));
            }
        }
    }
    let checks = [(3.0, -2.0), (-20.0, 12.0), (35.0, -40.0), (-5.0, 150.0)];
    let mut legs: Vec<String> = poses.iter().map(|(p, r)| hold(0.0, *p, *r, 1.2)).collect();
    legs.extend(checks.iter().map(|(p, r)| hold(0.0, *p, *r, 2.5)));
    let mut d = start(
        &sb,
        &sets(&[
            scenario(&legs),
            "sim.accel.noise_g=0.001".into(),
            "core.tilt_sensor_tau_s=0.0".into(),
        ]),
    );
    let mut w = Watcher::new(&d);
    let mut c = d.client();
    c.send(json!({"cmd": "calibrate", "action": "start", "mode": "accel"}));
    assert_eq!(c.recv().expect("started")["event"], "started");
    // Before: the raw accelerometer's tilt is off by about a degree.
    let before = w.next_hold(5, Duration::from_secs(20));
    assert!(
        before.pitch_err.abs().max(before.roll_err.abs()) > 0.5,
        "{before:?}"
    );
    // Wait for the checks to start (the orientations are done).
    w.wait_still_at(checks[0].0, checks[0].1, 0.5, Duration::from_secs(40));
    let r = cal(&mut c, "stop");
    assert_eq!(r["verdict"], "accepted", "{r}");
    let t = &r["tilt"];
    assert!(num(t, "orientations") >= 13.0, "{t}");
    assert!(num(t, "coverage_pct") >= 45.0, "{t}");
    let a = &t["accel"];
    // The simulated part: offsets 0.02, -0.015, 0.03 g at 16384 counts/g.
    let off = &a["correction"]["offset"];
    for (i, want) in [0.02, -0.015, 0.03].iter().enumerate() {
        let got = off[i].as_f64().unwrap() / 16384.0;
        assert!((got - want).abs() < 5e-4, "axis {i}: {got} g, {a}");
    }
    let holds = commit_and_check(&d, &mut c, &mut w, 3);
    assert!(worst(&holds) < LIMIT_DEG, "{holds:?}");
    assert!(stored_tilt(&sb).accel.is_some());
    d.terminate();
}
