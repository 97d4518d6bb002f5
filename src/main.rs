//! compassd: the tilt-compensated compass daemon. A thin binary: it parses
//! the command line, loads the configuration and hands over to
//! `compassd::daemon::run`. Errors are one line each, prefixed `compassd:`;
//! the exit status is 0 on success, 78 (EX_CONFIG) for a configuration or
//! setup that cannot start, and 1 for other errors (see `DaemonError::exit_code`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use compassd::daemon::config::{self, ConfigSource};
use compassd::daemon::{self, RunOptions};

/// Tilt-compensated strapdown compass daemon.
///
/// Without --config it runs the built-in simulator configuration
/// (config/sim.toml): socket /tmp/compassd.sock, NMEA on TCP 127.0.0.1:10110.
#[derive(Debug, Parser)]
#[command(name = "compassd", version)]
struct Args {
    /// Configuration file (TOML). Default: the built-in config/sim.toml.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Validate the configuration and the devices it names, then exit:
    /// 0 when valid, 1 with one line per problem.
    #[arg(long)]
    check: bool,
    /// Bring-up self-test of the configured devices: identity, one raw
    /// reading, the strap's SET minus RESET, the tilt bridge's reply, the
    /// cycle time. One line per check; exit 0 only when all pass, else 1.
    #[arg(long, conflicts_with = "check")]
    selftest: bool,
    /// Override one configuration value (dotted key), e.g.
    /// socket.path=/tmp/c.sock; repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Record every event the sensors delivered and every change of
    /// calibration or declination to this file (a raw-event recording,
    /// docs/recordings.md), for `compassctl replay`.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
}

fn fail(lines: Vec<String>) -> ExitCode {
    for l in lines {
        eprintln!("compassd: {l}");
    }
    ExitCode::FAILURE
}

fn init_tracing(filter: &str) {
    use compassd::daemon::config::log_filter;
    use tracing_subscriber::prelude::*;
    use tracing_subscriber::EnvFilter;
    let from_env = std::env::var("RUST_LOG")
        .ok()
        .and_then(|v| match log_filter(&v) {
            Ok(f) => Some(f),
            Err(e) => {
                eprintln!("compassd: RUST_LOG={v:?} is not a log filter ({e}): using daemon.log");
                None
            }
        });
    let filter = from_env
        .or_else(|| log_filter(filter).ok())
        .unwrap_or_else(|| EnvFilter::new("info"));
    // systemd sets JOURNAL_STREAM for services whose output is the journal.
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        if let Ok(layer) = tracing_journald::layer() {
            tracing_subscriber::registry()
                .with(filter)
                .with(layer)
                .init();
            return;
        }
    }
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(filter)
        .init();
}

/// sysexits.h: configuration error.
const EX_CONFIG: u8 = 78;

fn main() -> ExitCode {
    // A SIGHUP before the runtime's handler is installed would end the
    // process (the default action): ignore it until then. The handler
    // installed later replaces this.
    // SAFETY: setting a signal's disposition to SIG_IGN has no
    // preconditions and runs before any other thread exists.
    unsafe {
        libc::signal(libc::SIGHUP, libc::SIG_IGN);
    }
    let args = Args::parse();
    let source = match &args.config {
        Some(p) => ConfigSource::read(p),
        None => Ok(ConfigSource::embedded()),
    };
    // An invalid configuration exits with EX_CONFIG (78) when running, so
    // that systemd does not restart it in a loop (the unit's
    // RestartPreventExitStatus); `--check` and `--selftest` answer 1.
    let config_error = |lines: Vec<String>| {
        let code = fail(lines);
        if args.check || args.selftest {
            code
        } else {
            ExitCode::from(EX_CONFIG)
        }
    };
    let loaded = match source.and_then(|s| config::load(s, &args.set)) {
        Ok(l) => l,
        Err(e) => return config_error(e.lines()),
    };
    if args.check {
        let mut problems = loaded.problems();
        let mut system = config::check_system(&loaded.config);
        loaded.locate(&mut system);
        problems.extend(system);
        if problems.is_empty() {
            println!("{}: configuration valid", loaded.source.name);
            return ExitCode::SUCCESS;
        }
        return fail(problems.iter().map(|p| p.to_string()).collect());
    }
    let loaded = match loaded.validated() {
        Ok(l) => l,
        Err(e) => return config_error(e.lines()),
    };
    if args.selftest {
        let checks = daemon::selftest::run(&loaded.config);
        for c in &checks {
            println!("{c}");
        }
        return if daemon::selftest::all_passed(&checks) {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        };
    }
    init_tracing(&loaded.config.daemon.log);
    let opts = RunOptions {
        loaded,
        record: args.record,
    };
    match daemon::run(opts, daemon::shutdown_signal()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let code = e.exit_code();
            fail(e.lines());
            ExitCode::from(code)
        }
    }
}
