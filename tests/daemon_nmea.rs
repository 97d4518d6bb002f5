//! NMEA 0183 output end to end with the built compassd: the TCP server
//! (every checksum checked, HDT parsed with the `nmea` crate), HDT only with
//! a known declination, the client cap, UDP datagrams and a serial port (a
//! pseudo-terminal).

mod common;

use std::io::{BufRead, BufReader, Read};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use common::{check_nmea, Sandbox};

/// Reads NMEA lines from a TCP server for `dur`.
/// Connects to the daemon's NMEA port, retrying for 5 s: the test's wait
/// for the daemon is on its Unix socket, and the TCP server may bind a few
/// milliseconds later on a loaded machine.
fn connect_nmea(port: u16) -> TcpStream {
    let start = Instant::now();
    loop {
        match TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => return s,
            Err(e) if start.elapsed() > Duration::from_secs(5) => {
                panic!("connect to the NMEA port {port}: {e}")
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

fn read_tcp(port: u16, dur: Duration) -> Vec<String> {
    let s = connect_nmea(port);
    s.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let mut r = BufReader::new(s);
    let mut out = Vec::new();
    let start = Instant::now();
    while start.elapsed() < dur {
        let mut line = String::new();
        match r.read_line(&mut line) {
            Ok(0) => break,
            Ok(_) => {
                assert!(line.ends_with("\r\n"), "no CRLF: {line:?}");
                out.push(line.trim_end().to_string());
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
            Err(e) => panic!("{e}"),
        }
    }
    out
}

fn field(line: &str, i: usize) -> &str {
    let data = line.split('*').next().unwrap();
    data.split(',').nth(i).unwrap_or("")
}

#[test]
fn tcp_sentences_have_valid_checksums_and_hdt_parses() {
    let sb = Sandbox::new();
    let _d = sb.start(&[
        "declination.fixed_deg=-12.5",
        "declination.sources=[\"fixed\"]",
        "nmea.rate_hz.hdg=10",
        "nmea.rate_hz.hdt=10",
        "nmea.rate_hz.hdm=2",
        "nmea.rate_hz.xdr=2",
        "nmea.rate_hz.rot=2",
    ]);
    let lines = read_tcp(sb.port, Duration::from_millis(1600));
    assert!(lines.len() > 20, "{lines:?}");
    for l in &lines {
        check_nmea(l).unwrap();
    }
    let count = |t: &str| lines.iter().filter(|l| l.starts_with(t)).count();
    assert!(count("$HCHDG,") >= 10, "{lines:?}");
    assert!(count("$HCHDT,") >= 10, "{lines:?}");
    assert!(count("$HCHDM,") >= 2, "{lines:?}");
    assert!(count("$HCXDR,A,") >= 2, "{lines:?}");
    assert!(count("$HCROT,") >= 2, "{lines:?}");
    assert_eq!(
        count("$HC"),
        lines.len(),
        "only HC sentences expected: {lines:?}"
    );
    // Each report's HDG comes before its HDT: true = magnetic - 12.5 (W).
    let mut checked = 0;
    for w in lines.windows(2) {
        if !(w[0].starts_with("$HCHDG") && w[1].starts_with("$HCHDT")) {
            continue;
        }
        assert_eq!(
            field(&w[0], 2),
            "",
            "interop HDG has no deviation: {}",
            w[0]
        );
        assert_eq!(field(&w[0], 4), "12.5");
        assert_eq!(field(&w[0], 5), "W");
        let magnetic: f64 = field(&w[0], 1).parse().unwrap();
        let parsed = nmea::parse_str(&w[1]).unwrap_or_else(|e| panic!("{}: {e:?}", w[1]));
        let nmea::ParseResult::HDT(hdt) = parsed else {
            panic!("not HDT: {parsed:?}")
        };
        let t = f64::from(hdt.heading.expect("HDT heading"));
        let e = common::heading_diff(t, magnetic - 12.5);
        assert!(e.abs() < 0.11, "HDT {t} vs HDG {magnetic} - 12.5");
        checked += 1;
    }
    assert!(checked >= 10, "{lines:?}");
    for l in lines.iter().filter(|l| l.starts_with("$HCXDR")) {
        assert_eq!(field(l, 4), "PTCH", "{l}");
        assert_eq!(field(l, 8), "ROLL", "{l}");
    }
}

#[test]
fn no_hdt_and_no_variation_without_declination() {
    let sb = Sandbox::new();
    let _d = sb.start(&[
        "nmea.rate_hz.hdt=10",
        "nmea.talker=HE",
        "declination.sources=[]",
    ]);
    let lines = read_tcp(sb.port, Duration::from_millis(1200));
    assert!(
        lines.iter().filter(|l| l.starts_with("$HEHDG")).count() >= 8,
        "{lines:?}"
    );
    for l in &lines {
        check_nmea(l).unwrap();
        assert!(!l.contains("HDT"), "HDT without declination: {l}");
        if l.starts_with("$HEHDG") {
            assert_eq!(field(l, 4), "", "{l}");
            assert_eq!(field(l, 5), "", "{l}");
        }
    }
}

/// `max_clients` connections that never read cannot lock the port: a
/// newcomer is served, and the longest-connected client of the busiest
/// address is closed to make room (counted in STATUS).
#[test]
fn a_new_client_is_served_while_max_clients_others_never_read() {
    let sb = Sandbox::new();
    let d = sb.start(&["nmea.tcp.max_clients=2"]);
    let silent: Vec<TcpStream> = (0..2).map(|_| connect_nmea(sb.port)).collect();
    std::thread::sleep(Duration::from_millis(300));
    let plotter = connect_nmea(sb.port);
    plotter
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut r = BufReader::new(plotter);
    for _ in 0..5 {
        let mut line = String::new();
        r.read_line(&mut line).expect("the newcomer is served");
        check_nmea(line.trim_end()).unwrap();
    }
    // The oldest silent client was closed: reading it ends (after what it
    // had been sent).
    let mut oldest = silent.into_iter().next().unwrap();
    oldest
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut buf = Vec::new();
    let _ = oldest.read_to_end(&mut buf);
    let s = d.client().request(serde_json::json!({"cmd": "status"}));
    let tcp = &s["outputs"]["nmea"][0];
    assert_eq!(tcp["clients"], 2, "{s}");
    assert_eq!(tcp["evicted"], 1, "{s}");
    assert_eq!(tcp["refused"], 0, "{s}");
}

#[test]
fn udp_target_gets_one_sentence_per_datagram() {
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let target = rx.local_addr().unwrap();
    let sb = Sandbox::new();
    let _d = sb.start(&[&format!("nmea.udp.target={target}"), "nmea.tcp.listen="]);
    let mut buf = [0u8; 256];
    for _ in 0..12 {
        let n = rx.recv(&mut buf).expect("a datagram");
        let s = std::str::from_utf8(&buf[..n]).unwrap();
        assert!(s.ends_with("\r\n"), "{s:?}");
        assert_eq!(s.matches('$').count(), 1, "{s:?}");
        check_nmea(s.trim_end()).unwrap();
    }
}

/// A pseudo-terminal: the master side, and the path of the slave side for
/// the daemon to open. The master is close-on-exec from the start, so that
/// daemons started by other tests do not inherit it.
fn openpty() -> (std::fs::File, String) {
    use std::os::fd::FromRawFd;
    // SAFETY: plain libc calls on a fresh fd; ptsname_r writes into `name`.
    unsafe {
        let fd = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC);
        assert!(fd >= 0, "posix_openpt");
        assert_eq!(libc::grantpt(fd), 0, "grantpt");
        assert_eq!(libc::unlockpt(fd), 0, "unlockpt");
        let mut name = [0 as libc::c_char; 128];
        assert_eq!(
            libc::ptsname_r(fd, name.as_mut_ptr(), name.len()),
            0,
            "ptsname_r"
        );
        let path = std::ffi::CStr::from_ptr(name.as_ptr())
            .to_string_lossy()
            .into_owned();
        (std::fs::File::from_raw_fd(fd), path)
    }
}

#[test]
fn serial_port_gets_valid_sentences() {
    let (master, slave) = openpty();
    let sb = Sandbox::new();
    let d = sb.start(&[&format!("nmea.serial.path={slave}"), "nmea.tcp.listen="]);
    let mut r = BufReader::new(master);
    let mut seen = 0;
    let start = Instant::now();
    while seen < 12 {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "only {seen} lines"
        );
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        let l = line.trim_end_matches(['\r', '\n']);
        if l.is_empty() {
            continue;
        }
        check_nmea(l).unwrap();
        seen += 1;
    }
    let s = d.client().request(serde_json::json!({"cmd": "status"}));
    let serial = &s["outputs"]["nmea"][0];
    assert_eq!(serial["kind"], "serial");
    assert_eq!(serial["address"], slave.as_str());
    assert!(serial["sent"].as_u64().unwrap() >= 12, "{s}");
}

#[test]
fn a_serial_port_that_goes_away_is_reopened_and_the_daemon_keeps_running() {
    let (master, slave) = openpty();
    let sb = Sandbox::new();
    let d = sb.start(&[&format!("nmea.serial.path={slave}"), "nmea.tcp.listen="]);
    let mut r = BufReader::new(master);
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    // Hang up: close the master side.
    drop(r);
    let deadline = Instant::now() + Duration::from_secs(4);
    loop {
        let s = d.client().request(serde_json::json!({"cmd": "status"}));
        let serial = &s["outputs"]["nmea"][0];
        if serial["reopen_attempts"].as_u64().unwrap_or(0) >= 1 {
            assert_eq!(serial["state"], "reopening", "{s}");
            assert!(
                serial["last_error"].as_str().unwrap().contains(&slave),
                "{s}"
            );
            break;
        }
        assert!(Instant::now() < deadline, "no reopen attempt: {s}");
        std::thread::sleep(Duration::from_millis(100));
    }
    // Everything else carries on.
    let a = d.client().request(serde_json::json!({"cmd": "poll"}));
    assert_eq!(a["class"], "ATT");
}

/// The configuration check and the encoder share one rule for XDR names:
/// what `--check` accepts is sent, what the encoder cannot send is refused
/// at the check, naming the key.
#[test]
fn xdr_names_that_the_check_accepts_are_sent_and_others_refused() {
    let sb = Sandbox::new();
    for bad in [r#"["ptch","roll"]"#, r#"["PTCHPTCH9","ROLL"]"#] {
        let set = format!("nmea.xdr_names={bad}");
        let out = sb.run(&["--check", "--set", &set]);
        assert_ne!(out.code(), Some(0), "{bad}: {}", out.stderr);
        assert!(
            out.stderr.contains("nmea.xdr_names: ")
                && out
                    .stderr
                    .contains("is not a transducer name (1-8 upper-case letters or digits)"),
            "{bad}: {}",
            out.stderr
        );
    }
    let d = sb.start(&[
        "nmea.xdr_names=[\"PITCH8CH\",\"R0LL\"]",
        "nmea.rate_hz.xdr=10",
    ]);
    let lines = read_tcp(sb.port, Duration::from_millis(1500));
    let xdr: Vec<&String> = lines.iter().filter(|l| l.contains("XDR")).collect();
    assert!(!xdr.is_empty(), "no XDR sent: {lines:?}");
    for l in xdr {
        assert_eq!(field(l, 4), "PITCH8CH", "{l}");
        assert_eq!(field(l, 8), "R0LL", "{l}");
    }
    drop(d);
}
