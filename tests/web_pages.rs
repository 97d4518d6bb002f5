//! The web server of the built compassd on the simulator
//! (`--set web.listen=127.0.0.1:PORT`), over real TCP: `/api/att` is an
//! `ATT` whose `seq` advances, `/api/events` streams `ATT` at the asked
//! rate, `POST /api/calibrate` is refused with 403 (and nothing starts)
//! without the admin token, with a wrong one, from another site or as a
//! form, and starts a session with it; a token file others may read stops
//! the daemon with a clear line. Then both pages in headless Chromium
//! (tests/node/web/pages.mjs, playwright-core on Debian's chromium): the
//! shown heading equals an ATT to 0.1 degree and follows the turning boat,
//! and a level calibration runs from the page to its verdict and commit.
//! Screenshots land in target/web-screenshots/.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{free_port, Daemon, Sandbox};
use compassd::protocol::Att;
use serde_json::{json, Value};

/// A boat turning on the spot at 60 deg/s, uncalibrated: a level session
/// covers the circle in 6 s (the turn-rate gate is raised to allow it).
const TURNING: &[&str] = &[
    "sim.start_calibrated=false",
    "sim.scenario=[{kind=\"turn\",rate_dps=60.0,duration_s=100000.0}]",
    "sim.speed_kn=0.0",
    "sensors.rate_hz=20",
    "calibration.gates.max_turn_rate_deg_s=90.0",
];

const TOKEN: &str = "web-test-token-0123456789";

struct Web {
    daemon: Daemon,
    port: u16,
    _sandbox: Sandbox,
}

/// compassd with the web server on a free port and a 0600 token file.
fn start(sets: &[&str]) -> Web {
    let sb = Sandbox::new();
    let token = sb.dir.path().join("web-token");
    std::fs::write(&token, format!("{TOKEN}\n")).expect("token file");
    std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    let port = free_port();
    let listen = format!("web.listen=127.0.0.1:{port}");
    let file = format!("web.admin_token_file=\"{}\"", token.display());
    let mut all: Vec<&str> = vec![&listen, &file];
    all.extend_from_slice(sets);
    let daemon = sb.start(&all);
    Web {
        daemon,
        port,
        _sandbox: sb,
    }
}

/// A response: status code and body.
struct Resp {
    code: u16,
    body: String,
}

impl Resp {
    fn json(&self) -> Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("{e}: {}", self.body))
    }
}

/// One HTTP/1.1 request with `Connection: close` (the test's own small
/// client: the project has no HTTP client crate).
fn http(port: u16, method: &str, path: &str, headers: &[(&str, &str)], body: &str) -> Resp {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    req.push_str(body);
    s.write_all(req.as_bytes()).expect("write");
    let mut raw = String::new();
    s.read_to_string(&mut raw).expect("read");
    let (head, body) = raw.split_once("\r\n\r\n").expect("a response");
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .expect("status code");
    Resp {
        code,
        body: body.to_string(),
    }
}

fn wait_for_att(port: u16) -> Att {
    for _ in 0..100 {
        let r = http(port, "GET", "/api/att", &[], "");
        if r.code == 200 {
            return serde_json::from_str(&r.body).expect("an ATT");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("no ATT from /api/att within 5 s");
}

#[test]
fn api_att_advances_and_events_stream_at_the_asked_rate() {
    let w = start(&[]);
    // Until the sensors' first report /api/att answers an ERROR; from then
    // on, the latest ATT.
    wait_for_att(w.port);
    let v = http(w.port, "GET", "/api/att", &[], "").json();
    assert_eq!(v["class"], "ATT");
    let a = wait_for_att(w.port);
    let t = std::time::Instant::now();
    std::thread::sleep(Duration::from_millis(350));
    let b: Att = serde_json::from_str(&http(w.port, "GET", "/api/att", &[], "").body).unwrap();
    // 10 Hz sensors: the seq advances by one per 0.1 s between the two
    // requests (give or take the report in flight at each end).
    let expected = (t.elapsed().as_secs_f64() * 10.0).round() as i64;
    let advanced = b.seq as i64 - a.seq as i64;
    assert!(
        advanced >= 3 && (advanced - expected).abs() <= 2,
        "seq {} then {} over {:?}",
        a.seq,
        b.seq,
        t.elapsed()
    );
    let s = http(w.port, "GET", "/api/status", &[], "").json();
    assert_eq!(s["class"], "STATUS");
    assert_eq!(s["outputs"]["web"]["kind"], "http");
    assert_eq!(
        s["outputs"]["web"]["address"],
        format!("127.0.0.1:{}", w.port)
    );

    // The stream at 5 Hz from the 10 Hz feed: every other report, 0.2 s
    // apart in report time.
    let mut st = TcpStream::connect(("127.0.0.1", w.port)).unwrap();
    st.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        st,
        "GET /api/events?rate_hz=5 HTTP/1.1\r\nHost: 127.0.0.1:{}\r\n\r\n",
        w.port
    )
    .unwrap();
    let mut rd = BufReader::new(st);
    let mut line = String::new();
    rd.read_line(&mut line).unwrap();
    assert_eq!(line.trim_end(), "HTTP/1.1 200 OK");
    let mut atts: Vec<Att> = Vec::new();
    let mut event_names = 0;
    while atts.len() < 6 {
        line.clear();
        if rd.read_line(&mut line).unwrap() == 0 {
            break;
        }
        if line.trim_end() == "event: ATT" {
            event_names += 1;
        }
        if let Some(d) = line.strip_prefix("data: ") {
            atts.push(serde_json::from_str(d.trim_end()).expect("an ATT event"));
        }
    }
    assert_eq!(atts.len(), 6);
    assert_eq!(event_names, 6);
    for p in atts.windows(2) {
        let t = |a: &Att| compassd::protocol::parse_iso8601(&a.time).unwrap();
        let dt = t(&p[1]) - t(&p[0]);
        assert!(
            (0.15..=0.25).contains(&dt),
            "events {} and {} are {dt:.3} s apart",
            p[0].seq,
            p[1].seq
        );
        // Every other report (one, when the sensor loop skipped a cycle).
        assert!(
            (1..=2).contains(&(p[1].seq - p[0].seq)),
            "{} {}",
            p[0].seq,
            p[1].seq
        );
    }
    let bad = http(w.port, "GET", "/api/events?rate_hz=-1", &[], "");
    assert_eq!(bad.code, 400);
    assert_eq!(
        bad.json()["message"],
        "/api/events rate_hz -1 must be a positive number"
    );
    let missing = http(w.port, "GET", "/api/nothing", &[], "");
    assert_eq!(missing.code, 404);
    assert_eq!(missing.json()["message"], "no such page: /api/nothing");
}

fn session_state(port: u16) -> String {
    let c = http(port, "GET", "/api/calibration", &[], "").json();
    assert_eq!(c["class"], "CAL");
    c["state"].as_str().unwrap_or_default().to_string()
}

#[test]
fn control_needs_the_token_and_nothing_starts_without_it() {
    let mut w = start(&[]);
    wait_for_att(w.port);
    let start = r#"{"cmd":"calibrate","action":"start","mode":"level"}"#;
    let json_type = ("Content-Type", "application/json");
    let good = "Bearer web-test-token-0123456789";
    let refusals: [(&[(&str, &str)], &str); 4] = [
        (
            &[json_type],
            "permission denied: this changes state and needs the admin token (Authorization: Bearer TOKEN)",
        ),
        (
            &[json_type, ("Authorization", "Bearer web-test-token-0123456780")],
            "permission denied: wrong admin token",
        ),
        (
            &[json_type, ("Authorization", good), ("Origin", "http://evil.example")],
            "permission denied: a control request from another site (Origin: http://evil.example) is refused",
        ),
        (
            &[("Content-Type", "application/x-www-form-urlencoded"), ("Authorization", good)],
            "permission denied: a control request must be Content-Type: application/json",
        ),
    ];
    for (headers, message) in refusals {
        let r = http(w.port, "POST", "/api/calibrate", headers, start);
        assert_eq!(r.code, 403, "{}", r.body);
        assert_eq!(r.json()["class"], "ERROR");
        assert_eq!(r.json()["message"], message);
        assert_eq!(session_state(w.port), "idle", "nothing started");
    }
    // The socket agrees: no session.
    let mut c = w.daemon.client();
    let s = c.request(json!({"cmd": "calibrate", "action": "status"}));
    assert_eq!(s["state"], "idle");
    // The refusals are counted, and logged once (rate-limited).
    let st = http(w.port, "GET", "/api/status", &[], "").json();
    assert_eq!(st["outputs"]["web"]["errors"], 4);
    let logged = w
        .daemon
        .stderr()
        .lines()
        .filter(|l| l.contains("web: control request from 127.0.0.1:"))
        .count();
    assert_eq!(logged, 1, "{}", w.daemon.stderr());
    // Too big a body is refused before it is read whole.
    let big = format!("{{\"action\":\"status\",\"pad\":\"{}\"}}", "x".repeat(5000));
    let r = http(
        w.port,
        "POST",
        "/api/calibrate",
        &[json_type, ("Authorization", good)],
        &big,
    );
    assert_eq!(r.code, 413);

    // With the token: the session starts, the same CAL as the socket's.
    let with = [
        json_type,
        ("Authorization", good),
        ("Origin", &format!("http://127.0.0.1:{}", w.port)),
    ];
    let r = http(w.port, "POST", "/api/calibrate", &with, start);
    assert_eq!(r.code, 200, "{}", r.body);
    let v = r.json();
    assert_eq!(v["class"], "CAL");
    assert_eq!(v["event"], "started");
    assert_eq!(v["mode"], "level");
    assert_eq!(session_state(w.port), "collecting");
    let s = c.request(json!({"cmd": "calibrate", "action": "status"}));
    assert_eq!(s["state"], "collecting");
    // A second start is the service's own refusal, as on the socket.
    let r = http(w.port, "POST", "/api/calibrate", &with, start);
    assert_eq!(r.code, 409);
    assert!(r.json()["message"].as_str().unwrap().starts_with(
        "calibrate start: a level calibration session for profile \"default\" is already running"
    ));
    // The cloud of the running session.
    std::thread::sleep(Duration::from_millis(1500));
    let cloud = http(w.port, "GET", "/api/calibration/cloud", &[], "").json();
    assert_eq!(cloud["mode"], "level");
    let r = http(
        w.port,
        "POST",
        "/api/calibrate",
        &with,
        r#"{"action":"abort"}"#,
    );
    assert_eq!(r.json()["event"], "aborted");
    assert_eq!(session_state(w.port), "idle");
    let _ = w.daemon.terminate();
}

#[test]
fn a_token_file_others_may_read_stops_the_start_with_one_clear_line() {
    let sb = Sandbox::new();
    let token = sb.dir.path().join("web-token");
    std::fs::write(&token, format!("{TOKEN}\n")).unwrap();
    std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o644)).unwrap();
    let port = free_port();
    let o = sb.run(&[
        "--set",
        &format!("web.listen=127.0.0.1:{port}"),
        "--set",
        &format!("web.admin_token_file=\"{}\"", token.display()),
    ]);
    assert_eq!(o.code(), Some(78), "{}", o.stderr);
    let shown = token.display();
    assert!(
        o.stderr.contains(&format!(
            "web.admin_token_file {shown}: mode 0644 lets others read it; it must be 0600 (chmod 600 {shown})"
        )),
        "{}",
        o.stderr
    );
}

/// Whether the browser test can run: node, the npm install and chromium.
/// Missing under CI is a failure; elsewhere the test is skipped, saying so.
fn browser_tools(dir: &Path) -> Option<(PathBuf, String)> {
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let node_ok = Command::new("node").arg("--version").output().is_ok();
    let pw = dir.join("node_modules/playwright-core");
    let missing: Vec<&str> = [
        (!node_ok).then_some("node"),
        (!pw.exists()).then_some("tests/node/web/node_modules (npm ci)"),
        (!Path::new(&chromium).exists()).then_some("chromium"),
    ]
    .into_iter()
    .flatten()
    .collect();
    if missing.is_empty() {
        return Some((dir.join("pages.mjs"), chromium));
    }
    let what = missing.join(", ");
    if std::env::var_os("CI").is_some() {
        panic!("the browser test needs {what} (.ci/deps/web.sh installs them), and CI is set");
    }
    println!("skipping the browser test: {what} missing (bash .ci/deps/web.sh installs them)");
    None
}

#[test]
fn both_pages_in_chromium_show_the_heading_and_run_a_level_calibration() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/node/web");
    let Some((script, chromium)) = browser_tools(&dir) else {
        return;
    };
    let shots = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/web-screenshots");
    std::fs::create_dir_all(&shots).unwrap();
    for f in ["live.png", "calibration.png", "calibration-committed.png"] {
        let _ = std::fs::remove_file(shots.join(f));
    }
    let w = start(TURNING);
    wait_for_att(w.port);
    let out = Command::new("node")
        .arg(&script)
        .current_dir(&dir)
        .env("COMPASSD_WEB", format!("http://127.0.0.1:{}", w.port))
        .env("COMPASSD_TOKEN", TOKEN)
        .env("SHOTS", &shots)
        .env("CHROMIUM", chromium)
        .output()
        .expect("run node");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{stderr}\n{stdout}\ndaemon: {}",
        w.daemon.stderr()
    );
    let r: Value = serde_json::from_str(stdout.trim()).expect("the script's figures");
    println!("web pages: {r}");
    assert!(r["first_heading_ms"].as_u64().unwrap() < 5000);
    assert!(r["matched"].as_u64().unwrap() >= 6);
    // 60 deg/s over 11 samples 0.25 s apart: about 165 degrees shown.
    assert!(r["turned_deg"].as_f64().unwrap() > 100.0, "{r}");
    assert_eq!(
        r["devices"],
        json!(["magnetometer", "strap", "tilt", "gyro", "gps"])
    );
    assert_eq!(r["night"], true);
    assert_eq!(r["verdict"], "Accepted");
    assert!(r["fit_error_pct"].as_f64().unwrap() < 1.0, "{r}");
    assert_eq!(r["committed"], true);
    for f in [
        "live.png",
        "live-night-phone.png",
        "calibration.png",
        "calibration-committed.png",
    ] {
        let len = std::fs::metadata(shots.join(f))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 10_000, "{f}: {len} bytes");
    }
}
