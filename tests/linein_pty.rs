//! Line input on real pseudo-terminal pairs: exact delivery, partial lines,
//! a 1 MB line, garbage, polling, exclusive open, a device that appears
//! late, and a hang-up followed by a new port at the same path.
//!
//! The reader opens a symlink in a temporary directory, as udev's stable
//! names are symlinks; re-pointing it stands in for a replugged device.
//! `TTYPort::pair()` is not thread-safe, so every test holds `PTY_LOCK`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use compassd::linein::{
    spawn_line_reader, Line, LineReaderHandle, LineSourceConfig, LinkState, PollConfig,
};
use serialport::{SerialPort, TTYPort};

// --- Allocation tracking on the reader thread -------------------------------

/// Counts allocations made on threads that switched `TRACK` on.
struct TrackingAlloc;

thread_local! {
    static TRACK: Cell<bool> = const { Cell::new(false) };
}
static TRACKED_BYTES: AtomicUsize = AtomicUsize::new(0);
static TRACKED_MAX: AtomicUsize = AtomicUsize::new(0);

fn note(size: usize) {
    if TRACK.try_with(|t| t.get()).unwrap_or(false) {
        TRACKED_BYTES.fetch_add(size, Ordering::Relaxed);
        TRACKED_MAX.fetch_max(size, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; the bookkeeping does not allocate.
unsafe impl GlobalAlloc for TrackingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: TrackingAlloc = TrackingAlloc;

// --- Helpers -----------------------------------------------------------------

static PTY_LOCK: Mutex<()> = Mutex::new(());

fn pty_lock() -> MutexGuard<'static, ()> {
    PTY_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

struct Pty {
    master: TTYPort,
    // Held so the pty exists before the reader opens it.
    _slave: TTYPort,
    path: String,
}

fn new_pty() -> Pty {
    let (master, slave) = TTYPort::pair().expect("pty pair");
    let path = slave.name().expect("pty slave has a name");
    Pty {
        master,
        _slave: slave,
        path,
    }
}

/// Points `link` at `target`, replacing it atomically.
fn point_symlink(link: &Path, target: &str) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

fn write_all(master: &mut TTYPort, mut bytes: &[u8]) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !bytes.is_empty() {
        match master.write(bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::Interrupted
                ) => {}
            Err(e) => panic!("write to pty master: {e}"),
        }
        assert!(Instant::now() < deadline, "pty write stalled");
    }
}

fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

type Lines = Arc<Mutex<Vec<Line>>>;

fn texts(lines: &Lines) -> Vec<String> {
    lines
        .lock()
        .unwrap()
        .iter()
        .map(|l| l.text.clone())
        .collect()
}

fn config(path: &Path, min_ms: u64, max_ms: u64) -> LineSourceConfig {
    let mut cfg = LineSourceConfig::serial(path.to_str().unwrap(), 9600);
    cfg.reopen_backoff_min_ms = min_ms;
    cfg.reopen_backoff_max_ms = max_ms;
    cfg
}

fn start(cfg: LineSourceConfig) -> (LineReaderHandle, Lines) {
    let lines: Lines = Arc::new(Mutex::new(Vec::with_capacity(64)));
    let sink = Arc::clone(&lines);
    let handle = spawn_line_reader("tilt", cfg, move |line| sink.lock().unwrap().push(line))
        .expect("reader starts");
    (handle, lines)
}

fn wait_open(h: &LineReaderHandle, opens: u64) {
    wait_until(
        "the reader to open the port",
        Duration::from_secs(10),
        || {
            let st = h.status();
            st.state == LinkState::Open && st.opens == opens
        },
    );
}

struct Setup {
    _dir: tempfile::TempDir,
    link: PathBuf,
    pty: Pty,
}

fn setup() -> Setup {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("tilt");
    let pty = new_pty();
    point_symlink(&link, &pty.path);
    Setup {
        _dir: dir,
        link,
        pty,
    }
}

// --- Tests -------------------------------------------------------------------

#[test]
fn lines_delivered_exactly_and_partial_lines_joined() {
    let _g = pty_lock();
    let mut s = setup();
    let (mut h, lines) = start(config(&s.link, 20, 200));
    wait_open(&h, 1);
    let t0 = Instant::now();
    write_all(
        &mut s.pty.master,
        b"$YXXDR,A,1.50,D,PTCH,A,-0.25,D,ROLL*4E\r\n",
    );
    for part in [&b"$GPRMC,12"[..], b"3519,A,4807.038", b",N\r", b"\nlast"] {
        write_all(&mut s.pty.master, part);
        std::thread::sleep(Duration::from_millis(30));
    }
    write_all(&mut s.pty.master, b" line\n");
    wait_until("3 lines", Duration::from_secs(5), || {
        lines.lock().unwrap().len() == 3
    });
    assert_eq!(
        texts(&lines),
        [
            "$YXXDR,A,1.50,D,PTCH,A,-0.25,D,ROLL*4E",
            "$GPRMC,123519,A,4807.038,N",
            "last line"
        ]
    );
    // Each line is stamped when its last byte arrived, in order.
    let stamps: Vec<Instant> = lines.lock().unwrap().iter().map(|l| l.t).collect();
    assert!(stamps[0] >= t0 && stamps[0] <= stamps[1] && stamps[1] <= stamps[2]);
    assert!(stamps[2] - stamps[1] >= Duration::from_millis(25));
    let st = h.status();
    assert_eq!((st.lines, st.too_long, st.garbage, st.errors), (3, 0, 0, 0));
    assert_eq!(st.last_line_at, Some(stamps[2]));
    assert_eq!(
        st.source,
        format!("serial {} at 9600 baud", s.link.display())
    );
    h.stop();
    assert_eq!(h.status().state, LinkState::Closed);
}

#[test]
fn megabyte_line_is_dropped_without_buffering_it() {
    let _g = pty_lock();
    let mut s = setup();
    let lines: Lines = Arc::new(Mutex::new(Vec::with_capacity(64)));
    let sink = Arc::clone(&lines);
    let mut h = spawn_line_reader("tilt", config(&s.link, 20, 200), move |line| {
        // Count the reader thread's allocations from "before" to "after".
        if line.text == "after" {
            TRACK.with(|t| t.set(false));
        }
        let start = line.text == "before";
        sink.lock().unwrap().push(line);
        if start {
            TRACKED_BYTES.store(0, Ordering::Relaxed);
            TRACKED_MAX.store(0, Ordering::Relaxed);
            TRACK.with(|t| t.set(true));
        }
    })
    .unwrap();
    wait_open(&h, 1);
    write_all(&mut s.pty.master, b"before\n");
    wait_until("the first line", Duration::from_secs(5), || {
        lines.lock().unwrap().len() == 1
    });
    static CHUNK: [u8; 4096] = [b'x'; 4096];
    for _ in 0..256 {
        write_all(&mut s.pty.master, &CHUNK);
    }
    write_all(&mut s.pty.master, b"\r\nafter\n");
    wait_until("the line after", Duration::from_secs(20), || {
        lines.lock().unwrap().len() == 2
    });
    let allocated = TRACKED_BYTES.load(Ordering::Relaxed);
    let largest = TRACKED_MAX.load(Ordering::Relaxed);
    assert_eq!(texts(&lines), ["before", "after"]);
    let st = h.status();
    assert_eq!((st.lines, st.too_long, st.garbage), (2, 1, 0));
    // Reading 1 MiB allocated nothing but the 5-byte "after" line.
    assert!(allocated < 256, "reader allocated {allocated} bytes");
    assert!(largest < 256, "largest allocation {largest} bytes");
    h.stop();
}

#[test]
fn garbage_is_counted_and_dropped() {
    let _g = pty_lock();
    let mut s = setup();
    let (mut h, lines) = start(config(&s.link, 20, 200));
    wait_open(&h, 1);
    write_all(
        &mut s.pty.master,
        b"\xff\xfe\x00\x80\r\nok 1\ncaf\xc3\n\xc3\xa9t\xc3\xa9\n\x1b[2J\xfe\n",
    );
    write_all(&mut s.pty.master, b"ok 2\n");
    wait_until("2 good lines", Duration::from_secs(5), || {
        texts(&lines).iter().filter(|t| t.starts_with("ok")).count() == 2
    });
    assert_eq!(texts(&lines), ["ok 1", "\u{e9}t\u{e9}", "ok 2"]);
    let st = h.status();
    assert_eq!((st.lines, st.garbage, st.too_long), (3, 3, 0));
    h.stop();
}

#[test]
fn hang_up_then_new_pty_at_same_path_is_reopened() {
    let _g = pty_lock();
    let mut s = setup();
    let (mut h, lines) = start(config(&s.link, 200, 400));
    wait_open(&h, 1);
    write_all(&mut s.pty.master, b"from the first port\n");
    wait_until("the first line", Duration::from_secs(5), || {
        lines.lock().unwrap().len() == 1
    });

    // Unplug: the master side goes away.
    drop(s.pty);
    wait_until("the hang-up", Duration::from_secs(5), || {
        h.status().state == LinkState::Reopening
    });
    let st = h.status();
    assert_eq!(st.errors, 1);
    assert_eq!(
        st.last_error.as_deref(),
        Some(
            format!(
                "{}: hang-up (device gone or the other end closed)",
                s.link.display()
            )
            .as_str()
        )
    );
    // While the port is gone, reopening fails (the pts node went with the
    // master, or is some other pty's now).
    wait_until("a failed reopen", Duration::from_secs(5), || {
        h.status().reopen_attempts >= 1
    });

    // Replug: a new port behind the same name.
    let mut pty2 = new_pty();
    point_symlink(&s.link, &pty2.path);
    wait_open(&h, 2);
    write_all(&mut pty2.master, b"from the second port\n");
    wait_until("the second line", Duration::from_secs(5), || {
        lines.lock().unwrap().len() == 2
    });
    assert_eq!(
        texts(&lines),
        ["from the first port", "from the second port"]
    );
    let st = h.status();
    assert!(st.reopen_attempts > 0);
    assert_eq!(st.lines, 2);
    assert_eq!(st.state, LinkState::Open);
    h.stop();
}

#[test]
fn device_missing_at_start_is_retried_with_doubling_backoff() {
    let _g = pty_lock();
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyTILT");
    let (mut h, lines) = start(config(&link, 10, 40));
    wait_until(
        "the backoff to reach its cap",
        Duration::from_secs(5),
        || h.status().backoff_ms == 40,
    );
    let st = h.status();
    assert_eq!(st.state, LinkState::Reopening);
    // Attempts 1 (first), then after 10, 20, 40 ms: at least 3 failures.
    assert!(st.errors >= 3, "{st:?}");
    assert_eq!(st.reopen_attempts, st.errors - 1);
    assert_eq!(
        st.last_error.as_deref(),
        Some(format!("{}: cannot open: No such file or directory", link.display()).as_str())
    );
    let mut pty = new_pty();
    point_symlink(&link, &pty.path);
    wait_open(&h, 1);
    write_all(&mut pty.master, b"late\n");
    wait_until("the line", Duration::from_secs(5), || {
        !texts(&lines).is_empty()
    });
    assert_eq!(texts(&lines), ["late"]);
    h.stop();
}

#[test]
fn poll_bytes_are_written_periodically() {
    let _g = pty_lock();
    let mut s = setup();
    let mut cfg = config(&s.link, 20, 200);
    cfg.poll = Some(PollConfig {
        bytes: b"*9900XY\r\n".to_vec(),
        interval_ms: 50,
    });
    let (mut h, lines) = start(cfg);
    wait_open(&h, 1);
    let started = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while started.elapsed() < Duration::from_millis(600) {
        match s.pty.master.read(&mut buf) {
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => panic!("read pty master: {e}"),
        }
    }
    let elapsed = started.elapsed();
    let polls = got.len() / 9;
    assert_eq!(got, b"*9900XY\r\n".repeat(polls), "only whole queries");
    // One query per 50 ms: 12 in 600 ms; a loaded machine may run late.
    let expected = elapsed.as_millis() as usize / 50;
    assert!(
        polls >= 6 && polls <= expected + 2,
        "{polls} polls in {elapsed:?}"
    );
    // The reply comes back as a line.
    write_all(
        &mut s.pty.master,
        b"$YXXDR,A,0.10,D,PTCH,A,0.20,D,ROLL*4E\r\n",
    );
    wait_until("the reply", Duration::from_secs(5), || {
        !texts(&lines).is_empty()
    });
    assert_eq!(texts(&lines), ["$YXXDR,A,0.10,D,PTCH,A,0.20,D,ROLL*4E"]);
    h.stop();
}

#[test]
fn port_is_opened_exclusively() {
    let _g = pty_lock();
    let s = setup();
    let (mut first, _) = start(config(&s.link, 20, 200));
    wait_open(&first, 1);
    let (mut second, _) = start(config(&s.link, 20, 200));
    wait_until("the second reader to fail", Duration::from_secs(5), || {
        second.status().errors >= 1
    });
    let st = second.status();
    assert_eq!(st.state, LinkState::Reopening);
    assert_eq!(st.opens, 0);
    assert_eq!(
        st.last_error.as_deref(),
        Some(
            format!(
                "{}: cannot open: Unable to acquire exclusive lock on serial port",
                s.link.display()
            )
            .as_str()
        )
    );
    second.stop();
    first.stop();
}

#[test]
fn stop_is_prompt_when_open_and_when_backing_off() {
    let _g = pty_lock();
    let s = setup();
    let (mut h, _) = start(config(&s.link, 5000, 5000));
    wait_open(&h, 1);
    let t = Instant::now();
    h.stop();
    assert!(
        t.elapsed() < Duration::from_millis(400),
        "{:?}",
        t.elapsed()
    );

    let dir = tempfile::tempdir().unwrap();
    let (mut h, _) = start(config(&dir.path().join("absent"), 5000, 5000));
    wait_until("the first failure", Duration::from_secs(5), || {
        h.status().errors == 1
    });
    let t = Instant::now();
    h.stop();
    assert!(
        t.elapsed() < Duration::from_millis(400),
        "{:?}",
        t.elapsed()
    );
    assert_eq!(h.status().state, LinkState::Closed);
    // Dropping a handle stops its thread too.
    let (h, _) = start(config(&s.link, 20, 200));
    wait_open(&h, 1);
    let t = Instant::now();
    drop(h);
    assert!(
        t.elapsed() < Duration::from_millis(400),
        "{:?}",
        t.elapsed()
    );
}
