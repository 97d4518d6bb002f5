//! Helpers for the end-to-end tests: start the built `compassd` on a copy of
//! `config/sim.toml` with a temporary socket and a free TCP port, speak the
//! socket's JSON lines, and always kill the child (a Drop guard).

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

pub const COMPASSD: &str = env!("CARGO_BIN_EXE_compassd");
pub const COMPASSCTL: &str = env!("CARGO_BIN_EXE_compassctl");
pub const SIM_TOML: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml");

/// A port that was free a moment ago (bound to 127.0.0.1:0, then released).
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    l.local_addr().expect("local addr").port()
}

/// A temporary directory with a copy of the sim config.
pub struct Sandbox {
    pub dir: tempfile::TempDir,
    pub config: PathBuf,
    pub socket: PathBuf,
    pub port: u16,
}

impl Sandbox {
    pub fn new() -> Sandbox {
        let dir = tempfile::tempdir().expect("tempdir");
        let config = dir.path().join("sim.toml");
        std::fs::copy(SIM_TOML, &config).expect("copy config/sim.toml");
        let socket = dir.path().join("c.sock");
        Sandbox {
            dir,
            config,
            socket,
            port: free_port(),
        }
    }

    /// A sandbox whose config/sim.toml has no `[sim.gyro]`: the core runs
    /// magnetic-only, for tests of what the magnetometer alone shows (a
    /// calibration's heading error, which the gyro-aided filter smooths).
    pub fn without_gyro() -> Sandbox {
        let sb = Sandbox::new();
        let text = std::fs::read_to_string(&sb.config).expect("read the sim config");
        let start = text
            .find("\n[sim.gyro]\n")
            .expect("config/sim.toml has a [sim.gyro]");
        let rest = &text[start + 1..];
        let end = rest.find("\n[").map_or(text.len(), |i| start + 1 + i + 1);
        let stripped = format!("{}{}", &text[..start + 1], &text[end..]);
        std::fs::write(&sb.config, stripped).expect("write the sim config");
        sb
    }

    /// The `--set` arguments that point the daemon at this sandbox.
    pub fn base_args(&self) -> Vec<String> {
        vec![
            "--config".into(),
            self.config.display().to_string(),
            "--set".into(),
            format!("socket.path={}", self.socket.display()),
            "--set".into(),
            format!("nmea.tcp.listen=127.0.0.1:{}", self.port),
            "--set".into(),
            format!(
                "daemon.state_dir={}",
                self.dir.path().join("state").display()
            ),
        ]
    }

    /// Starts compassd with extra `--set` values and waits for its socket.
    pub fn start(&self, sets: &[&str]) -> Daemon {
        let mut args = self.base_args();
        for s in sets {
            args.push("--set".into());
            args.push(s.to_string());
        }
        Daemon::spawn(&args, &self.socket, &self.dir.path().join("stderr.log"))
    }

    /// Runs compassd to completion with these arguments (after the base ones).
    pub fn run(&self, extra: &[&str]) -> Outcome {
        let mut args = self.base_args();
        args.extend(extra.iter().map(|s| s.to_string()));
        run(COMPASSD, &args, &[])
    }
}

/// The result of a finished process.
#[derive(Debug)]
pub struct Outcome {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
}

impl Outcome {
    pub fn code(&self) -> Option<i32> {
        self.status.code()
    }
    /// Non-empty stderr lines.
    pub fn err_lines(&self) -> Vec<&str> {
        self.stderr
            .lines()
            .filter(|l| !l.trim().is_empty())
            .collect()
    }
}

/// Runs a binary to completion (killed after 10 s).
pub fn run(bin: &str, args: &[String], env: &[(&str, &str)]) -> Outcome {
    let mut cmd = Command::new(bin);
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .env_remove("RUST_LOG")
        .env_remove("JOURNAL_STREAM")
        .env_remove("COMPASSD_SOCKET");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("spawn");
    let mut out = child.stdout.take().expect("stdout");
    let mut err = child.stderr.take().expect("stderr");
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let status = wait_timeout(&mut child, Duration::from_secs(10)).unwrap_or_else(|| {
        let _ = child.kill();
        let _ = child.wait();
        panic!("{bin} {args:?} did not finish within 10 s");
    });
    Outcome {
        status,
        stdout: t_out.join().unwrap_or_default(),
        stderr: t_err.join().unwrap_or_default(),
    }
}

pub fn wait_timeout(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    loop {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        if start.elapsed() > limit {
            return None;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A running compassd, killed when dropped.
pub struct Daemon {
    pub child: Child,
    pub socket: PathBuf,
    stderr_path: PathBuf,
}

impl Daemon {
    pub fn spawn(args: &[String], socket: &Path, stderr_path: &Path) -> Daemon {
        let stderr = std::fs::File::create(stderr_path).expect("stderr log");
        let child = Command::new(COMPASSD)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr)
            .env_remove("RUST_LOG")
            .env_remove("JOURNAL_STREAM")
            .spawn()
            .expect("spawn compassd");
        let mut d = Daemon {
            child,
            socket: socket.to_path_buf(),
            stderr_path: stderr_path.to_path_buf(),
        };
        let start = Instant::now();
        loop {
            if UnixStream::connect(socket).is_ok() {
                break;
            }
            if let Ok(Some(s)) = d.child.try_wait() {
                panic!("compassd exited early ({s}): {}", d.stderr());
            }
            if start.elapsed() > Duration::from_secs(5) {
                panic!("compassd socket did not appear: {}", d.stderr());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        d
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        let rc = unsafe { libc::kill(self.pid(), sig) };
        assert_eq!(rc, 0, "kill({}, {sig})", self.pid());
    }

    /// Whether the process still runs.
    pub fn child_alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Sends SIGTERM and waits for the exit.
    pub fn terminate(&mut self) -> ExitStatus {
        self.signal(libc::SIGTERM);
        wait_timeout(&mut self.child, Duration::from_secs(5))
            .expect("compassd did not stop on SIGTERM")
    }

    pub fn client(&self) -> Client {
        Client::connect(&self.socket)
    }

    /// Peak resident set size, kB (VmHWM).
    pub fn peak_rss_kb(&self) -> u64 {
        let s = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).unwrap_or_default();
        s.lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.split_whitespace().next().and_then(|n| n.parse().ok()))
            .unwrap_or(0)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if std::thread::panicking() {
            eprintln!("--- compassd stderr ---\n{}", self.stderr());
        }
    }
}

/// A socket client speaking JSON lines, with a read timeout.
pub struct Client {
    pub reader: BufReader<UnixStream>,
    pub writer: UnixStream,
}

impl Client {
    pub fn connect(path: &Path) -> Client {
        Client::from_stream(UnixStream::connect(path).expect("connect to compassd"))
    }

    pub fn from_stream(s: UnixStream) -> Client {
        s.set_read_timeout(Some(Duration::from_secs(5)))
            .expect("timeout");
        let writer = s.try_clone().expect("clone");
        Client {
            reader: BufReader::new(s),
            writer,
        }
    }

    /// A client the daemon has accepted (it answered `version`), retrying
    /// while it is at its client cap; also returns how often it refused.
    pub fn accepted(path: &Path) -> (Client, u64) {
        let start = Instant::now();
        let mut refused = 0;
        loop {
            let s = UnixStream::connect(path).expect("connect to compassd");
            s.set_read_timeout(Some(Duration::from_secs(5)))
                .expect("timeout");
            let mut w = s.try_clone().expect("clone");
            // A refused client may find its end closed before it writes.
            let _ = w.write_all(b"{\"cmd\":\"version\"}\n");
            let mut r = BufReader::new(s);
            let mut line = String::new();
            let _ = r.read_line(&mut line);
            let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap_or_default();
            if v["class"] == "VERSION" {
                return (
                    Client {
                        reader: r,
                        writer: w,
                    },
                    refused,
                );
            }
            assert!(
                v["message"]
                    .as_str()
                    .unwrap_or("")
                    .starts_with("too many clients"),
                "{line:?}"
            );
            refused += 1;
            assert!(start.elapsed() < Duration::from_secs(2), "never accepted");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn send_raw(&mut self, line: &str) {
        self.writer
            .write_all(line.as_bytes())
            .expect("write request");
        self.writer.write_all(b"\n").expect("write newline");
    }

    pub fn send(&mut self, v: serde_json::Value) {
        self.send_raw(&v.to_string());
    }

    /// The next line parsed as JSON; `None` at end of stream.
    pub fn recv(&mut self) -> Option<serde_json::Value> {
        let mut line = String::new();
        match self.reader.read_line(&mut line) {
            Ok(0) => None,
            Ok(_) => Some(
                serde_json::from_str(line.trim_end())
                    .unwrap_or_else(|e| panic!("reply is not JSON ({e}): {line:?}")),
            ),
            Err(e) => panic!("reading a reply: {e}"),
        }
    }

    pub fn request(&mut self, v: serde_json::Value) -> serde_json::Value {
        self.send(v);
        self.recv().expect("a reply")
    }
}

/// Heading difference in (-180, 180].
pub fn heading_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

/// Checks an NMEA 0183 line (without CRLF): `$`, at most 80 characters
/// before CRLF, and a checksum that is the XOR of the bytes between `$` and `*`.
pub fn check_nmea(line: &str) -> Result<(), String> {
    let body = line
        .strip_prefix('$')
        .ok_or_else(|| format!("no '$': {line:?}"))?;
    if line.len() + 2 > 82 {
        return Err(format!("longer than 82 characters: {line:?}"));
    }
    let (data, sum) = body
        .rsplit_once('*')
        .ok_or_else(|| format!("no '*': {line:?}"))?;
    let want = data.bytes().fold(0u8, |a, b| a ^ b);
    let got = u8::from_str_radix(sum, 16).map_err(|_| format!("bad checksum digits: {line:?}"))?;
    if sum.len() != 2 || sum.to_ascii_uppercase() != sum {
        return Err(format!(
            "checksum is not two upper-case hex digits: {line:?}"
        ));
    }
    if want != got {
        return Err(format!("checksum {got:02X}, expected {want:02X}: {line:?}"));
    }
    Ok(())
}

/// Sends `req` to the socket from a child process running as `uid:gid`
/// (`compassctl request`, as a user of that uid would), and returns the
/// reply. Tests run as root; the child drops to the given ids.
pub fn request_as(uid: u32, gid: u32, socket: &Path, req: &serde_json::Value) -> serde_json::Value {
    use std::os::unix::process::CommandExt;
    let out = Command::new(COMPASSCTL)
        .args(["--socket".into(), socket.display().to_string()])
        .args(["request".to_string(), req.to_string()])
        .uid(uid)
        .gid(gid)
        .output()
        .expect("run compassctl as the peer");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().next().unwrap_or_else(|| {
        panic!(
            "no reply from the peer: {stdout} {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    serde_json::from_str(line).expect("the peer's reply is JSON")
}

/// Says why a test that reads `../shared/data` does not run, and returns.
/// Under CI (`CI` set) a missing data folder is a failure, not a skip: the
/// folder is part of the checkout CI runs on.
pub fn no_shared_data(what: &str) {
    if std::env::var_os("CI").is_some() {
        panic!("{what}: ../shared/data is missing, and CI is set: real-data tests must run");
    }
    println!("skipping: ../shared/data not found ({what})");
}

/// `../shared/data/<sub>` when it is there; otherwise says so through
/// [`no_shared_data`] (a failure under CI) and gives `None`.
pub fn shared_data_dir(sub: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(sub);
    if dir.is_dir() {
        return Some(dir);
    }
    no_shared_data(&dir.display().to_string());
    None
}
