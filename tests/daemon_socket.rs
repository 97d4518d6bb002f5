//! The Unix socket end to end with the built compassd on the simulator:
//! poll, watch (and its rate), ATT against SIM truth, status, version, bad
//! requests, the client and line caps, slow watchers, SIGTERM and SIGHUP.

mod common;

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::time::{Duration, Instant};

use common::{heading_diff, Client, Sandbox};
use serde_json::json;

/// ATT fields per docs/interfaces.md, and the declination source.
const ATT_FIELDS: &[&str] = &[
    "class",
    "seq",
    "time",
    "heading",
    "mheading",
    "pitch",
    "roll",
    "declination",
    "declination_source",
    "deviation",
    "rot",
    "heading_sigma",
    "field_ut",
    "dip",
    "mag_st",
    "pitch_st",
    "roll_st",
    "flags",
];

fn num(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} is not a number in {v}"))
}

#[test]
fn poll_gives_an_att_with_the_contract_fields() {
    let sb = Sandbox::new();
    let d = sb.start(&["declination.sources=[]"]);
    let mut c = d.client();
    let a = c.request(json!({"cmd": "poll"}));
    assert_eq!(a["class"], "ATT", "{a}");
    let keys: Vec<&str> = a.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    for f in ATT_FIELDS {
        assert!(keys.contains(f), "ATT lacks {f}: {a}");
    }
    assert_eq!(keys.len(), ATT_FIELDS.len(), "{a}");
    // No declination configured: no true heading, and null rather than 0.
    assert!(a["heading"].is_null(), "{a}");
    assert!(a["declination"].is_null(), "{a}");
    assert_eq!(a["declination_source"], "none");
    let m = num(&a, "mheading");
    assert!((0.0..360.0).contains(&m));
    // time: ISO-8601 UTC with milliseconds.
    let t = a["time"].as_str().unwrap();
    assert_eq!(t.len(), "2026-12-14T05:00:00.000Z".len(), "{t}");
    assert!(t.ends_with('Z') && t.as_bytes()[10] == b'T' && t.as_bytes()[19] == b'.');
    // A second poll a little later has a later report.
    std::thread::sleep(Duration::from_millis(250));
    let b = c.request(json!({"cmd": "poll"}));
    assert!(num(&b, "seq") > num(&a, "seq"));
}

#[test]
fn watch_att_matches_sim_truth_with_the_same_seq() {
    let sb = Sandbox::new();
    // The simulator's declination in sim.toml (WMM at the Solent, June 2026):
    // atan2(0.285, 19.957) = 0.818 degree east.
    let d = sb.start(&[
        "declination.fixed_deg=0.82",
        "declination.sources=[\"fixed\"]",
    ]);
    let mut c = d.client();
    c.send(json!({"cmd": "watch", "enable": true}));
    let mut pairs = 0;
    let mut last_seq = 0.0;
    let mut pending_att: Option<serde_json::Value> = None;
    let start = Instant::now();
    while pairs < 15 {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "only {pairs} ATT/SIM pairs"
        );
        let v = c.recv().expect("stream");
        match v["class"].as_str() {
            Some("ATT") => {
                let seq = num(&v, "seq");
                assert!(seq > last_seq, "seq went from {last_seq} to {seq}");
                last_seq = seq;
                pending_att = Some(v);
            }
            Some("SIM") => {
                let att = pending_att.take().expect("SIM follows its ATT");
                assert_eq!(att["seq"], v["seq"]);
                assert_eq!(att["time"], v["time"]);
                // The simulator's truth and the compass agree within the
                // error budget (1 degree), and declination is applied.
                let e = heading_diff(num(&att, "mheading"), num(&v, "mheading"));
                assert!(e.abs() < 1.0, "mheading {att} vs {v}");
                let e = heading_diff(num(&att, "heading"), num(&v, "heading"));
                assert!(e.abs() < 1.0, "heading {att} vs {v}");
                let e = heading_diff(num(&att, "heading"), num(&att, "mheading") + 0.82);
                assert!(e.abs() < 0.011, "heading = mheading + declination: {att}");
                assert!((num(&att, "pitch") - num(&v, "pitch")).abs() < 1.0);
                assert!((num(&att, "roll") - num(&v, "roll")).abs() < 1.0);
                assert_eq!(att["declination"], 0.82);
                assert_eq!(att["declination_source"], "fixed");
                pairs += 1;
            }
            other => panic!("unexpected {other:?}: {v}"),
        }
    }
    // Stop watching: the stream ends, the connection stays usable.
    c.send(json!({"cmd": "watch", "enable": false}));
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        let v = c.request(json!({"cmd": "version"}));
        if v["class"] == "VERSION" {
            break;
        }
        assert!(Instant::now() < deadline, "still streaming after disable");
    }
}

#[test]
fn watch_rate_decimates_the_stream() {
    let sb = Sandbox::new();
    let d = sb.start(&["sim.publish_truth=false"]);
    let mut c = d.client();
    c.send(json!({"cmd": "watch", "enable": true, "rate_hz": 2}));
    let mut seqs = Vec::new();
    while seqs.len() < 5 {
        let v = c.recv().expect("stream");
        assert_eq!(v["class"], "ATT", "{v}");
        seqs.push(num(&v, "seq") as i64);
    }
    // 10 Hz reports at 2 Hz: every fifth (4 to 6 with scheduling jitter).
    let gaps: Vec<i64> = seqs.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.iter().all(|g| (4..=6).contains(g)), "{gaps:?}");
    assert_eq!(gaps.iter().sum::<i64>(), 20, "{gaps:?}");
    let bad = c.request(json!({"cmd": "watch", "enable": true, "rate_hz": -1}));
    assert_eq!(bad["class"], "ERROR");
}

#[test]
fn version_status_and_bad_requests_keep_the_connection() {
    let sb = Sandbox::new();
    let d = sb.start(&[]);
    let mut c = d.client();
    let v = c.request(json!({"cmd": "version"}));
    assert_eq!(
        v,
        json!({"class": "VERSION", "release": env!("CARGO_PKG_VERSION"), "proto": 1})
    );
    c.send_raw("{this is not json");
    let e = c.recv().unwrap();
    assert_eq!(e["class"], "ERROR");
    assert!(
        e["message"].as_str().unwrap().starts_with("bad JSON"),
        "{e}"
    );
    let e = c.request(json!({"cmd": "teleport"}));
    assert_eq!(e["class"], "ERROR");
    assert_eq!(
        e["message"],
        "unknown command \"teleport\"; known: poll, watch, status, version, calibrate"
    );
    let e = c.request(json!({"nocmd": 1}));
    assert_eq!(e["message"], "missing \"cmd\"");
    // Still usable. (The start-up probe's connection may be counted for a
    // moment: ask until it is gone.)
    let deadline = Instant::now() + Duration::from_secs(2);
    let s = loop {
        let s = c.request(json!({"cmd": "status"}));
        if s["outputs"]["socket"]["clients"] == 1 || Instant::now() > deadline {
            break s;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(s["class"], "STATUS", "{s}");
    assert_eq!(s["release"], env!("CARGO_PKG_VERSION"));
    assert_eq!(s["sensors"]["backend"], "sim");
    assert_eq!(s["outputs"]["socket"]["clients"], 1);
    assert_eq!(s["outputs"]["socket"]["max_clients"], 64);
    assert_eq!(s["outputs"]["socket"]["bad_requests"], 3);
    assert_eq!(s["outputs"]["nmea"][0]["kind"], "tcp");
    let names: Vec<&str> = s["outputs"]["publishers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, vec!["latest", "nmea", "socket"]);
    assert!(s["sensors"]["cycles"].as_u64().unwrap() > 0);
}

#[test]
fn state_changing_commands_need_root_or_the_admin_group() {
    let sb = Sandbox::new();
    // SAFETY: getuid has no preconditions.
    let root = unsafe { libc::getuid() } == 0;
    let d = sb.start(&["socket.admin_group=4242", "socket.mode=\"0666\""]);
    let denied =
        "permission denied: this command changes state and needs root or a member of group 4242";
    let not_here = "calibrate commit: no calibration session to commit (calibrate start, then stop with an accepted fit)";
    let mine = d
        .client()
        .request(json!({"cmd": "calibrate", "action": "commit"}));
    if !root {
        assert_eq!(mine["message"], denied);
        eprintln!("not root: the other-uid half of this test is skipped");
        return;
    }
    assert_eq!(mine["message"], not_here, "root is always allowed");
    // Reading is open to anyone who can open the socket; changing is not.
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(sb.dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    assert_eq!(
        common::request_as(
            65534,
            65534,
            &d.socket,
            &json!({"cmd": "calibrate", "action": "commit"})
        )["message"],
        denied
    );
    assert_eq!(
        common::request_as(
            65534,
            4242,
            &d.socket,
            &json!({"cmd": "calibrate", "action": "commit"})
        )["message"],
        not_here
    );
}

#[test]
fn a_watcher_that_never_reads_does_not_stall_the_others() {
    let sb = Sandbox::new();
    // 500 Hz fills the silent watcher's socket buffer within a second or two.
    let d = sb.start(&["sensors.rate_hz=500", "nmea.tcp.listen="]);
    let mut silent = UnixStream::connect(&d.socket).unwrap();
    silent
        .write_all(b"{\"cmd\":\"watch\",\"enable\":true}\n")
        .unwrap();
    let mut c = d.client();
    c.send(json!({"cmd": "watch", "enable": true}));
    let start = Instant::now();
    let mut last = Instant::now();
    let mut worst_gap = Duration::ZERO;
    let mut n = 0;
    while start.elapsed() < Duration::from_secs(3) {
        let v = c.recv().expect("stream");
        if v["class"] == "ATT" {
            worst_gap = worst_gap.max(last.elapsed());
            last = Instant::now();
            n += 1;
        }
    }
    assert!(n > 300, "only {n} reports in 3 s at 500 Hz");
    assert!(
        worst_gap < Duration::from_millis(500),
        "a gap of {worst_gap:?}"
    );
    // The silent watcher's losses are counted; a new client is served at once.
    let mut other = d.client();
    let t = Instant::now();
    let s = other.request(json!({"cmd": "status"}));
    assert!(t.elapsed() < Duration::from_millis(500));
    let dropped = s["outputs"]["socket"]["dropped"].as_u64().unwrap();
    assert!(dropped > 0, "no drops counted: {s}");
    assert_eq!(s["outputs"]["socket"]["watchers"], 2);
    drop(silent);
}

#[test]
fn a_10_mb_request_line_is_refused_and_others_are_unaffected() {
    let sb = Sandbox::new();
    let d = sb.start(&[]);
    let mut bad = UnixStream::connect(&d.socket).unwrap();
    bad.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut writer = bad.try_clone().unwrap();
    let sender = std::thread::spawn(move || {
        let chunk = vec![b'x'; 1 << 20];
        let mut sent = 0usize;
        for _ in 0..10 {
            match writer.write_all(&chunk) {
                Ok(()) => sent += chunk.len(),
                Err(_) => break, // the daemon closed the connection
            }
        }
        sent
    });
    let mut reply = Vec::new();
    let _ = bad.read_to_end(&mut reply);
    let reply = String::from_utf8_lossy(&reply);
    let first = reply.lines().next().unwrap_or("");
    let v: serde_json::Value = serde_json::from_str(first).expect("an ERROR line");
    assert_eq!(v["class"], "ERROR");
    assert_eq!(v["message"], "request line longer than 4096 bytes; closing");
    let sent = sender.join().unwrap();
    assert!(
        sent < 10 << 20,
        "the daemon read all 10 MB instead of closing"
    );
    // Others are unaffected, and the daemon did not buffer the line.
    let a = d.client().request(json!({"cmd": "poll"}));
    assert_eq!(a["class"], "ATT");
    let rss = d.peak_rss_kb();
    assert!(rss < 40_000, "peak RSS {rss} kB");
}

/// `socket.max_clients` places for anyone, and a reserve of
/// `ADMIN_RESERVE` (4) more that only root and the admin group may take:
/// a crowd of clients never locks an administrator out.
#[test]
fn clients_beyond_the_cap_get_an_error_and_are_closed_but_root_has_a_reserve() {
    use std::os::unix::fs::PermissionsExt;
    // SAFETY: getuid has no preconditions.
    let root = unsafe { libc::getuid() } == 0;
    let sb = Sandbox::new();
    let d = sb.start(&["socket.max_clients=3", "socket.mode=\"0666\""]);
    std::fs::set_permissions(sb.dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    // Earlier connections (the start-up probe) may hold a place for a
    // moment: take the three places as they come free.
    let mut refused = 0;
    let mut held = Vec::new();
    for _ in 0..3 {
        let (c, r) = Client::accepted(&d.socket);
        held.push(c);
        refused += r;
    }
    let too_many = json!({"class": "ERROR", "message": "too many clients (3)"});
    if root {
        // Anyone else is refused...
        assert_eq!(
            common::request_as(65534, 65534, &d.socket, &json!({"cmd": "version"})),
            too_many
        );
        refused += 1;
        // ...while root takes the four reserved places, and no fifth.
        for _ in 0..4 {
            let mut c = d.client();
            assert_eq!(c.request(json!({"cmd": "version"}))["class"], "VERSION");
            held.push(c);
        }
    }
    let mut extra = d.client();
    let e = extra.recv().expect("an ERROR before the close");
    assert_eq!(e, too_many);
    assert!(extra.recv().is_none(), "not closed");
    refused += 1;
    // The held clients still work.
    for c in held.iter_mut() {
        assert_eq!(c.request(json!({"cmd": "poll"}))["class"], "ATT");
    }
    // Closing one makes room (once the daemon has seen it go).
    drop(held.pop());
    let (mut c, r) = Client::accepted(&d.socket);
    refused += r;
    let s = c.request(json!({"cmd": "status"}));
    assert_eq!(s["outputs"]["socket"]["refused"], refused, "{s}");
    assert_eq!(
        s["outputs"]["socket"]["clients"],
        if root { 7 } else { 3 },
        "{s}"
    );
}

#[test]
fn sigterm_stops_cleanly_and_removes_the_socket() {
    let sb = Sandbox::new();
    let mut d = sb.start(&[]);
    let mut watcher = d.client();
    watcher.send(json!({"cmd": "watch", "enable": true}));
    assert!(watcher.recv().is_some());
    assert!(d.socket.exists());
    let status = d.terminate();
    assert_eq!(status.code(), Some(0), "{}", d.stderr());
    assert!(!d.socket.exists(), "socket file left behind");
    assert!(d.stderr().contains("compassd stopped"), "{}", d.stderr());
}

#[test]
fn sighup_applies_declination_live_and_names_what_needs_a_restart() {
    let sb = Sandbox::new();
    let d = sb.start(&["declination.sources=[\"fixed\"]"]);
    let mut c = d.client();
    assert!(c.request(json!({"cmd": "poll"}))["heading"].is_null());
    let text = std::fs::read_to_string(&sb.config).unwrap();
    let text = text
        .replace("# fixed_deg = -12.6", "fixed_deg = 7.25")
        .replace("max_clients = 64", "max_clients = 65");
    std::fs::write(&sb.config, text).unwrap();
    d.signal(libc::SIGHUP);
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        let a = c.request(json!({"cmd": "poll"}));
        if a["declination"] == 7.25 {
            let e = heading_diff(num(&a, "heading"), num(&a, "mheading") + 7.25);
            assert!(e.abs() < 0.011, "{a}");
            assert_eq!(a["declination_source"], "fixed");
            break;
        }
        assert!(Instant::now() < deadline, "declination not applied: {a}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let log = d.stderr();
    assert!(
        log.contains("SIGHUP: applying declination.fixed_deg"),
        "{log}"
    );
    assert!(
        log.contains("SIGHUP: socket.max_clients changed; it takes effect after a restart"),
        "{log}"
    );
    // A broken file is refused and the daemon keeps running.
    std::fs::write(&sb.config, "[socket\n").unwrap();
    d.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(c.request(json!({"cmd": "poll"}))["declination"], 7.25);
    assert!(d
        .stderr()
        .contains("configuration refused, keeping the running one"));
}

#[test]
fn a_thousand_connections_at_once_are_capped_and_the_daemon_goes_on() {
    let sb = Sandbox::new();
    let d = sb.start(&[]);
    let mut watcher = d.client();
    watcher.send(json!({"cmd": "watch", "enable": true}));
    assert!(watcher.recv().is_some());
    // 1000 connections opened as fast as possible and held open.
    let mut conns = Vec::new();
    for _ in 0..1000 {
        match std::os::unix::net::UnixStream::connect(&d.socket) {
            Ok(s) => conns.push(s),
            // The listen backlog may refuse some: also "capped".
            Err(e) => assert!(
                matches!(
                    e.raw_os_error(),
                    Some(libc::EAGAIN) | Some(libc::ECONNREFUSED)
                ),
                "{e}"
            ),
        }
    }
    // The watcher's stream keeps flowing at the sensor rate meanwhile.
    let start = Instant::now();
    let mut seqs = Vec::new();
    while seqs.len() < 10 && start.elapsed() < Duration::from_secs(5) {
        if let Some(v) = watcher.recv() {
            if v["class"] == "ATT" {
                seqs.push(v["seq"].as_u64().unwrap());
            }
        }
    }
    assert_eq!(seqs.len(), 10, "stream stalled under 1000 connections");
    assert!(seqs.windows(2).all(|w| w[1] > w[0]));
    drop(conns);
    // Once they are gone, a new client is served and the counters show
    // the refusals (the cap is 64, and root, who runs the tests, has 4
    // more; the watcher holds one place).
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let mut c = d.client();
        let s = c.request(json!({"cmd": "status"}));
        if s["class"] == "STATUS" {
            let refused = s["outputs"]["socket"]["refused"].as_u64().unwrap();
            assert!(refused >= 1000 - 64 - 4, "{s}");
            break;
        }
        assert!(Instant::now() < deadline, "no room after the flood: {s}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn open_fds(pid: i32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| d.count())
        .unwrap_or(0)
}

#[test]
fn two_thousand_watchers_that_hang_up_leave_no_descriptor_behind() {
    let sb = Sandbox::new();
    let d = sb.start(&["sensors.rate_hz=500", "nmea.tcp.listen="]);
    // Settle: the start-up probe's connection is gone.
    let _ = d.client().request(json!({"cmd": "poll"}));
    std::thread::sleep(Duration::from_millis(300));
    let before = open_fds(d.pid());
    for i in 0..2000 {
        // As `compassctl watch` stopped with Ctrl-C: watch, read, hang up
        // without `watch enable:false`.
        let mut s = UnixStream::connect(&d.socket).unwrap();
        s.write_all(b"{\"cmd\":\"watch\",\"enable\":true}\n")
            .unwrap();
        let mut c = Client::from_stream(s);
        let v = c.recv().expect("a report");
        assert_eq!(v["class"], "ATT", "session {i}: {v}");
    }
    // Every connection's writer ends within its 1 s flush bound.
    let start = Instant::now();
    let mut now = open_fds(d.pid());
    while now > before && start.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(200));
        now = open_fds(d.pid());
    }
    assert!(
        now <= before,
        "descriptors {before} -> {now} after 2000 watchers"
    );
    let s = d.client().request(json!({"cmd": "status"}));
    assert_eq!(s["outputs"]["socket"]["watchers"], 0, "{s}");
}

#[test]
fn the_default_sim_config_runs_gyro_aided() {
    // config/sim.toml (the built-in default) has a [sim.gyro]: STATUS lists
    // the gyro among the sensors, working (tests/replay_exact.rs checks that
    // its samples are recorded and replay exactly).
    let sb = Sandbox::new();
    let d = sb.start(&[]);
    let mut c = d.client();
    let deadline = Instant::now() + Duration::from_secs(5);
    let gyro = loop {
        let s = c.request(json!({"cmd": "status"}));
        let g = s["sensors"]["devices"]
            .as_array()
            .and_then(|d| d.iter().find(|x| x["role"] == "gyro").cloned());
        if let Some(g) = g.filter(|g| g["last_good_s"].is_number()) {
            break g;
        }
        assert!(Instant::now() < deadline, "no working gyro in {s}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(gyro["device"], "sim MEMS gyro, 100 Hz", "{gyro}");
    assert_eq!(gyro["state"], "ok", "{gyro}");
    assert_eq!(gyro["errors"], 0, "{gyro}");
}
