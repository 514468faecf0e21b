//! The process's one watcher of SIGINT and SIGTERM, for a run and for a
//! study's pool of runs alike.
//!
//! The first signal asks the run in hand to stop (its trials in flight are
//! finished and recorded, then its record), even a signal that came before
//! that run began — a study task running its runs one after another stops at
//! the one in hand — and passes SIGTERM on to every child process the pool
//! runs (each finishes its own record). A second signal stops at once: a
//! process with children passes it on again (so each child stops at once)
//! and waits for them; one without exits with 128 + the signal's number,
//! every evaluation recorded being on disk already.

use std::process::ExitCode;
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::{Mutex, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

use crate::run_loop::Stop;

/// The watcher (one a process: see [`watch`]).
#[derive(Debug)]
pub struct Watch {
    /// The first signal's number, or 0.
    first: AtomicI32,
    /// The run in hand: its stop and the command that resumes it.
    armed: Mutex<(Stop, String)>,
    /// The child processes to pass a signal on to.
    children: Mutex<Vec<u32>>,
}

static WATCH: OnceLock<Watch> = OnceLock::new();

/// Held while the watcher starts: two threads asking at once start one
/// watching thread, not two (each of which would take the other's first
/// signal for a second one).
static STARTING: Mutex<()> = Mutex::new(());

/// The process's watcher, started on first use.
pub fn watch() -> std::io::Result<&'static Watch> {
    if let Some(watch) = WATCH.get() {
        return Ok(watch);
    }
    let _starting = STARTING.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(watch) = WATCH.get() {
        return Ok(watch);
    }
    let mut signals = Signals::new([SIGINT, SIGTERM])?;
    let watch = WATCH.get_or_init(|| Watch {
        first: AtomicI32::new(0),
        armed: Mutex::new((Stop::default(), String::new())),
        children: Mutex::new(Vec::new()),
    });
    std::thread::Builder::new()
        .name("evolve-signals".into())
        .spawn(move || {
            for signal in signals.forever() {
                watch.on_signal(signal);
            }
        })?;
    Ok(watch)
}

impl Watch {
    /// Makes `stop` the run in hand's, `resume_command` what the user runs
    /// to go on. A signal seen already requests the stop at once.
    pub fn arm(&self, stop: &Stop, resume_command: &str) {
        if let Ok(mut armed) = self.armed.lock() {
            *armed = (stop.clone(), resume_command.to_owned());
        }
        if self.first() != 0 {
            stop.request();
        }
    }

    /// The first SIGINT or SIGTERM the process was sent, or 0.
    pub fn first(&self) -> i32 {
        self.first.load(Ordering::SeqCst)
    }

    /// A child process to pass signals on to, from now until
    /// [`Watch::forget_child`].
    pub fn add_child(&self, pid: u32) {
        if let Ok(mut children) = self.children.lock() {
            children.push(pid);
        }
        // Started as a signal came: it is told too.
        if self.first() != 0 {
            terminate(pid);
        }
    }

    pub fn forget_child(&self, pid: u32) {
        if let Ok(mut children) = self.children.lock() {
            children.retain(|&p| p != pid);
        }
    }

    fn on_signal(&self, signal: i32) {
        let first = self
            .first
            .compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok();
        let children = self.children.lock().map(|c| c.clone()).unwrap_or_default();
        let name = signal_name(signal);
        if !children.is_empty() {
            eprintln!(
                "\n{name}: {} the {} running runs{}",
                if first {
                    "stopping; passed on to"
                } else {
                    "stopping at once; passed on again to"
                },
                children.len(),
                if first {
                    ", which finish their trials in flight"
                } else {
                    ""
                }
            );
            for pid in children {
                terminate(pid);
            }
            return;
        }
        let (stop, resume_command) = self.armed.lock().map(|a| a.clone()).unwrap_or_default();
        if first {
            stop.request();
            eprintln!(
                "\n{name}: finishing the trials in flight and the record ({name} again stops at once)"
            );
        } else {
            eprintln!(
                "\n{name}: stopped at once; the record holds every evaluation before.\nresume with: {resume_command}"
            );
            std::process::exit(128 + signal);
        }
    }
}

/// SIGTERM to `pid`.
fn terminate(pid: u32) {
    if let Some(pid) = i32::try_from(pid)
        .ok()
        .and_then(rustix::process::Pid::from_raw)
    {
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    }
}

/// The first SIGINT or SIGTERM this process was sent, or 0 (none, or no
/// watcher started).
pub fn seen() -> i32 {
    WATCH.get().map_or(0, Watch::first)
}

/// The exit code of a process stopped by `signal`: 128 + its number.
pub fn exit_code(signal: i32) -> ExitCode {
    ExitCode::from(128 + signal.clamp(0, 127) as u8)
}

/// `SIGINT`, `SIGTERM`.
pub fn signal_name(signal: i32) -> &'static str {
    match signal {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        _ => "signal",
    }
}
