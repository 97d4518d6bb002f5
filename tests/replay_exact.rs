//! Raw-event recordings end to end: a simulator run recorded with
//! `compassd --record` replays with `compassctl replay --config SAME
//! --json` to exactly the reports the socket published (every field of
//! every ATT, `seq` and `time` included): gpsd's regression discipline.

mod common;

use std::time::{Duration, Instant};

use common::{run, Sandbox, COMPASSCTL};

fn replay(args: &[String]) -> common::Outcome {
    run(COMPASSCTL, args, &[])
}

#[test]
fn a_12_s_simulator_run_replays_to_every_published_report() {
    let sb = Sandbox::new();
    let rec = sb.dir.path().join("run.events");
    let mut args = sb.base_args();
    args.extend(["--record".to_string(), rec.display().to_string()]);
    let mut d = common::Daemon::spawn(&args, &sb.socket, &sb.dir.path().join("stderr.log"));
    let mut c = d.client();
    c.send(serde_json::json!({"cmd": "watch", "enable": true}));
    let mut live = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(12) {
        let v = c.recv().expect("a report within 5 s");
        if v["class"] == "ATT" {
            live.push(v);
        }
    }
    // STATUS counts the recorder's records and its losses (none).
    let mut st = d.client();
    st.send(serde_json::json!({"cmd": "status"}));
    let status = loop {
        let v = st.recv().expect("STATUS");
        if v["class"] == "STATUS" {
            break v;
        }
    };
    let recorder = status["outputs"]["publishers"]
        .as_array()
        .and_then(|p| p.iter().find(|p| p["name"] == "recorder"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(recorder["dropped"], 0, "{status}");
    assert!(
        recorder["received"].as_u64().unwrap_or(0) >= 110,
        "{recorder}"
    );
    assert_eq!(d.terminate().code(), Some(0));
    // 10 Hz for 12 s, less the reports before the watch began.
    assert!(live.len() >= 110, "{} reports", live.len());

    let out = replay(&[
        "replay".into(),
        rec.display().to_string(),
        "--config".into(),
        sb.config.display().to_string(),
        "--json".into(),
    ]);
    assert_eq!(out.code(), Some(0), "{out:?}");
    assert_eq!(out.stderr, "", "a clean replay says nothing");
    let replayed: Vec<serde_json::Value> = out
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("an ATT line"))
        .collect();
    // Every report from seq 1, and at least every one the watcher saw.
    for (i, r) in replayed.iter().enumerate() {
        assert_eq!(r["seq"].as_u64(), Some(i as u64 + 1), "{r}");
    }
    let last = live.last().and_then(|a| a["seq"].as_u64()).unwrap_or(0) as usize;
    assert!(replayed.len() >= last, "{} < {last}", replayed.len());
    let mut compared = 0;
    for a in &live {
        let seq = a["seq"].as_u64().expect("seq") as usize;
        assert_eq!(&replayed[seq - 1], a, "seq {seq}: replayed against live");
        compared += 1;
    }
    assert_eq!(compared, live.len());
    // The run starts calibrated, with the model's declination, on GPS
    // speed: the reports carry all of it.
    let first = &live[0];
    assert!(first["heading"].is_number(), "{first}");
    assert_eq!(first["declination_source"], "model", "{first}");
    assert!(first["flags"]
        .as_array()
        .is_some_and(|f| !f.iter().any(|x| x == "uncalibrated")));

    // The file names its format and ends cleanly with no losses.
    let text = std::fs::read_to_string(&rec).expect("the recording");
    assert!(text.contains("\ncompassd-events,1\n"), "{}", &text[..200]);
    let end = text.lines().last().unwrap_or("");
    assert!(end.starts_with("end,") && end.ends_with(",0"), "{end}");
    assert!(text.contains("\nmag.sr,"), "set/reset pairs are recorded");
    assert!(
        text.contains("\ntilt.incl,"),
        "inclinometer angles are recorded"
    );
    assert!(
        text.contains("\nmotion,"),
        "GPS speed and course are recorded"
    );
    // config/sim.toml's gyro at 100 Hz, ten samples a 10 Hz cycle, replayed
    // exactly above with the rest.
    let cycles = text.lines().filter(|l| l.starts_with("cycle,")).count();
    let gyros = text.lines().filter(|l| l.starts_with("gyro,")).count();
    assert!(
        cycles >= 110 && gyros + 20 >= 10 * cycles && gyros <= 10 * cycles + 20,
        "{gyros} gyro samples in {cycles} cycles"
    );
}

#[test]
fn another_configuration_is_named_and_a_csv_still_replays() {
    let sb = Sandbox::new();
    let rec = sb.dir.path().join("short.events");
    let mut args = sb.base_args();
    args.extend(["--record".to_string(), rec.display().to_string()]);
    let mut d = common::Daemon::spawn(&args, &sb.socket, &sb.dir.path().join("stderr.log"));
    std::thread::sleep(Duration::from_millis(600));
    assert_eq!(d.terminate().code(), Some(0));
    // Another damping: the replay runs, and says the reports may differ.
    let other = sb.dir.path().join("other.toml");
    let text = std::fs::read_to_string(&sb.config)
        .expect("config")
        .replace("rot_tau_s = 1.0", "rot_tau_s = 2.0");
    std::fs::write(&other, text).expect("write");
    let out = replay(&[
        "replay".into(),
        rec.display().to_string(),
        "--config".into(),
        other.display().to_string(),
        "--json".into(),
    ]);
    assert_eq!(out.code(), Some(0), "{out:?}");
    assert!(
        out.stderr
            .contains("recorded with another core configuration"),
        "{}",
        out.stderr
    );
    assert!(out.stdout.lines().count() >= 3, "{}", out.stdout);
    // Records lost while recording: the replay says it is not exact.
    let text = std::fs::read_to_string(&rec).expect("recording");
    let at = text.find("\ncycle,").expect("a cycle") + 1;
    let lossy = sb.dir.path().join("lossy.events");
    std::fs::write(&lossy, format!("{}lost,7\n{}", &text[..at], &text[at..])).expect("write");
    let out = replay(&[
        "replay".into(),
        lossy.display().to_string(),
        "--config".into(),
        sb.config.display().to_string(),
        "--json".into(),
    ]);
    assert_eq!(out.code(), Some(0), "{out:?}");
    assert_eq!(
        out.stderr.trim(),
        format!(
            "compassctl: {}: 7 records were lost while recording (the writer fell behind): \
             the replay is not exact",
            lossy.display()
        )
    );
    // A plain CSV recording replays as before: one report per row.
    let csv = sb.dir.path().join("plain.csv");
    std::fs::write(&csv, "t,mx,my,mz\n0,20,0,45\n0.1,0,-20,45\n").expect("write");
    let out = replay(&["replay".into(), csv.display().to_string(), "--json".into()]);
    assert_eq!(out.code(), Some(0), "{out:?}");
    let v: Vec<serde_json::Value> = out
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("ATT"))
        .collect();
    assert_eq!(v.len(), 2);
    assert_eq!(v[1]["mheading"], 90.0);
}

/// A raw-event recording of a full turn, made from the simulator without
/// real time: the sensor loop's records, written by `rawlog`.
fn offline_turn_recording(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    use compassd::acquisition::{feed, CycleRecord, Record};
    use compassd::core::sample::Action;
    let toml = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/captures/level_turn.toml"
    ))
    .expect("level_turn.toml")
    .replace("rate_dps = 6.0", "rate_dps = 20.0")
    .replace("start_calibrated = true", "start_calibrated = false");
    let config = dir.join("turn.toml");
    std::fs::write(&config, &toml).expect("write");
    let loaded = compassd::daemon::config::load_validated(
        compassd::daemon::config::ConfigSource::read(&config).expect("read"),
        &[],
    )
    .expect("valid");
    let built = compassd::daemon::backend::build(&loaded.config).expect("sim");
    let mut source = built.source;
    let mut text = compassd::rawlog::header_text("turn.toml", &built.compass);
    let mut compass = compassd::core::Compass::new(built.compass);
    // 21 s at 10 Hz: 1 s steady, then 400 degrees at 20 deg/s.
    for k in 0..210 {
        let now_s = k as f64 * 0.1;
        let mut refresh = false;
        while let Some(a) = compass.poll_action() {
            refresh |= a == Action::RefreshOffset;
        }
        let events = source.cycle(now_s, refresh).expect("a cycle");
        let r = Record::Cycle(CycleRecord {
            now_s,
            wall_s: 1_797_000_000.0 + now_s,
            mono_s: now_s,
            events: events.clone(),
            error: None,
        });
        compassd::rawlog::write_record(&mut text, &r);
        feed(&mut compass, events, |_, _| {});
    }
    text.push_str(&compassd::rawlog::end_line(210, 0));
    let rec = dir.join("turn.events");
    std::fs::write(&rec, text).expect("write");
    (rec, config)
}

#[test]
fn a_raw_event_recording_is_fitted_from_the_core_s_body_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rec, config) = offline_turn_recording(dir.path());
    let o = replay(&[
        "fit".into(),
        rec.display().to_string(),
        "--config".into(),
        config.display().to_string(),
        "--mode".into(),
        "level".into(),
        "--json".into(),
    ]);
    assert_eq!(o.code(), Some(0), "{o:?}");
    let v: serde_json::Value = serde_json::from_str(o.stdout.trim()).expect("FIT");
    assert_eq!(v["verdict"], "accepted", "{v}");
    assert_eq!(v["rows"], 210);
    assert_eq!(v["tilt"], true);
    // The simulated boat's hard iron (sim.platform default), body frame.
    let off = &v["fit"]["offset_ut"];
    let (x, y) = (
        off[0].as_f64().unwrap_or(f64::NAN),
        off[1].as_f64().unwrap_or(f64::NAN),
    );
    assert!(
        (x - 4.0).abs() < 0.5 && (y + 2.5).abs() < 0.5,
        "offset {off}"
    );
    // The same recording replays, uncalibrated, one report per cycle.
    let o = replay(&[
        "replay".into(),
        rec.display().to_string(),
        "--config".into(),
        config.display().to_string(),
        "--json".into(),
    ]);
    assert_eq!(o.code(), Some(0), "{o:?}");
    assert_eq!(o.stderr, "");
    assert_eq!(o.stdout.lines().count(), 210);
    assert!(o.stdout.lines().all(|l| l.contains("\"uncalibrated\"")));
}
