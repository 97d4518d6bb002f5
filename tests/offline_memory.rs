//! Offline tools in bounded memory: `compassctl replay` of a recording holds
//! its parsed rows, not the file's text beside them nor every report before
//! printing. Peak resident memory of the child (getrusage of the children,
//! the only child this test binary waits for) against the file's size, on a
//! recording the test writes itself (a simulator-style CSV with gyro
//! columns, 60 000 rows).

use std::fmt::Write as _;
use std::process::{Command, Stdio};

fn peak_child_rss_kb() -> i64 {
    // SAFETY: getrusage writes one rusage struct into the zeroed buffer.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) };
    assert_eq!(rc, 0, "getrusage failed");
    u.ru_maxrss
}

#[test]
fn replay_holds_the_rows_not_every_report() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let csv = dir.path().join("run.csv");
    let mut text =
        String::from("t_s,mx_ut,my_ut,mz_ut,ax_mps2,ay_mps2,az_mps2,gx_dps,gy_dps,gz_dps\n");
    for i in 0..60_000 {
        let t = i as f64 * 0.01;
        let h = (3.0 * t).to_radians();
        let _ = writeln!(
            text,
            "{t:.3},{:.4},{:.4},45.1234,0.0123,-0.0456,9.8066,0.0100,-0.0200,3.0000",
            20.0 * h.cos(),
            -20.0 * h.sin()
        );
    }
    std::fs::write(&csv, &text).expect("write the recording");
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, "[core]\nmounting = \"x-forward,z-up\"\n").expect("config");
    let out = Command::new(env!("CARGO_BIN_EXE_compassctl"))
        .arg("replay")
        .arg(&csv)
        .arg("--config")
        .arg(&cfg)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .expect("run compassctl");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = out
        .stdout
        .split(|b| *b == b'\n')
        .filter(|l| !l.is_empty())
        .count();
    assert_eq!(lines, 60_000, "one ATT per row");
    let file_kb = (text.len() / 1024) as i64;
    let peak = peak_child_rss_kb();
    // At the parse's peak the child holds the text and the rows (136 bytes
    // each), over the binary's own base (14 MB in a debug build, 6 MB in
    // release). Holding every report too, as before, added about 700 bytes
    // a row: 40 MB more here.
    let base_kb = 16 * 1024;
    let rows_kb = 60_000 * 200 / 1024;
    println!("file {file_kb} kB, compassctl peak {peak} kB");
    assert!(
        peak < base_kb + file_kb + rows_kb,
        "peak {peak} kB for a {file_kb} kB file of 60 000 rows"
    );
}
