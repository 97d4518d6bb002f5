//! Line input from a TCP server on loopback: lines delivered, the server
//! closing and going away, and a new server on the same port picked up
//! without restarting the reader; poll bytes sent to the server.

use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use compassd::linein::{
    spawn_line_reader, Line, LineReaderHandle, LineSourceConfig, LinkState, PollConfig,
};

type Lines = Arc<Mutex<Vec<Line>>>;

fn texts(lines: &Lines) -> Vec<String> {
    lines
        .lock()
        .unwrap()
        .iter()
        .map(|l| l.text.clone())
        .collect()
}

fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn start(cfg: LineSourceConfig) -> (LineReaderHandle, Lines) {
    let lines: Lines = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&lines);
    let handle = spawn_line_reader("gps", cfg, move |line| sink.lock().unwrap().push(line))
        .expect("reader starts");
    (handle, lines)
}

#[test]
fn reconnects_when_the_server_restarts_on_the_same_port() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let server = std::thread::spawn(move || {
        let (mut conn, _) = listener.accept().unwrap();
        conn.write_all(b"$GPRMC,first\r\n$GPGGA,").unwrap();
        conn.flush().unwrap();
        std::thread::sleep(Duration::from_millis(30));
        conn.write_all(b"second\n").unwrap();
        // The server goes away entirely: listener first, then the client.
        drop(listener);
        std::thread::sleep(Duration::from_millis(30));
        drop(conn);
    });

    let mut cfg = LineSourceConfig::tcp(addr.to_string());
    cfg.reopen_backoff_min_ms = 20;
    cfg.reopen_backoff_max_ms = 100;
    let (mut h, lines) = start(cfg);
    wait_until("two lines", Duration::from_secs(5), || {
        lines.lock().unwrap().len() == 2
    });
    server.join().unwrap();
    assert_eq!(texts(&lines), ["$GPRMC,first", "$GPGGA,second"]);

    // Closed by the server, then refused while nothing listens.
    wait_until("a refused reconnect", Duration::from_secs(5), || {
        h.status()
            .last_error
            .is_some_and(|e| e.contains("Connection refused"))
    });
    let st = h.status();
    assert_eq!(st.state, LinkState::Reopening);
    assert_eq!(
        st.last_error.as_deref(),
        Some(format!("{addr}: cannot connect to {addr}: Connection refused").as_str())
    );
    assert!(st.errors >= 2, "{st:?}");
    assert!(st.reopen_attempts >= 1, "{st:?}");

    // The server comes back on the same port.
    let listener = TcpListener::bind(addr).unwrap();
    let server = std::thread::spawn(move || {
        let (mut conn, _) = listener.accept().unwrap();
        conn.write_all(b"$GPRMC,after restart\r\n").unwrap();
        // Hold the connection until the reader is stopped.
        let mut sink = [0u8; 16];
        let _ = conn.read(&mut sink);
    });
    wait_until("the line after restart", Duration::from_secs(5), || {
        lines.lock().unwrap().len() == 3
    });
    assert_eq!(texts(&lines)[2], "$GPRMC,after restart");
    let st = h.status();
    assert_eq!(st.state, LinkState::Open);
    assert_eq!(st.opens, 2);
    assert_eq!(st.lines, 3);
    assert_eq!(st.source, format!("tcp {addr}"));
    h.stop();
    server.join().unwrap();
}

#[test]
fn poll_bytes_are_sent_to_the_server() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let mut cfg = LineSourceConfig::tcp(addr.to_string());
    cfg.poll = Some(PollConfig {
        bytes: b"?POLL;\n".to_vec(),
        interval_ms: 40,
    });
    let (mut h, lines) = start(cfg);
    let (mut conn, _) = listener.accept().unwrap();
    conn.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let started = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while started.elapsed() < Duration::from_millis(400) {
        match conn.read(&mut buf) {
            Ok(0) => panic!("reader closed the connection"),
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => panic!("read: {e}"),
        }
    }
    let polls = got.len() / 7;
    assert_eq!(got, b"?POLL;\n".repeat(polls));
    // One per 40 ms: 10 in 400 ms, fewer on a loaded machine.
    assert!((4..=12).contains(&polls), "{polls} polls");
    conn.write_all(b"{\"class\":\"TPV\"}\n").unwrap();
    wait_until("the reply", Duration::from_secs(5), || {
        !texts(&lines).is_empty()
    });
    assert_eq!(texts(&lines), ["{\"class\":\"TPV\"}"]);
    h.stop();
}

#[test]
fn bad_address_is_reported_and_retried() {
    let mut cfg = LineSourceConfig::tcp("127.0.0.1");
    cfg.reopen_backoff_min_ms = 10;
    cfg.reopen_backoff_max_ms = 20;
    let (mut h, _) = start(cfg);
    wait_until("two failures", Duration::from_secs(5), || {
        h.status().errors >= 2
    });
    let st = h.status();
    assert_eq!(st.state, LinkState::Reopening);
    assert!(st.reopen_attempts >= 1);
    assert_eq!(
        st.last_error.as_deref(),
        Some("127.0.0.1: cannot resolve: invalid socket address")
    );
    h.stop();
}
