//! Graceful stops on SIGINT and SIGTERM (Ctrl-C, `kill`, Slurm's `scancel` and preemption).
//!
//! The binary calls [`install`]; long stages then ask [`requested`] between units of work. A training stage
//! finishes the step it is on, writes a checkpoint there (with its open metrics window) and stops with
//! [`crate::training::TrainError::Interrupted`], so a rerun resumes from it with the bytes of an uninterrupted
//! run; an evaluation starts no new episode and closes its bridges. A second signal ends the process at once
//! (exit 128 + the signal). Without [`install`] (the library used on its own) nothing is ever requested.

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM};

struct Flags {
    /// The signal that asked for a stop, or 0.
    signal: Arc<AtomicUsize>,
    /// Set once a first signal came: a second one then exits at once.
    armed: Arc<AtomicBool>,
}

static FLAGS: OnceLock<Flags> = OnceLock::new();

/// Handle SIGINT and SIGTERM from now on (once; later calls do nothing).
pub fn install() -> std::io::Result<()> {
    if FLAGS.get().is_some() {
        return Ok(());
    }
    let flags = Flags {
        signal: Arc::new(AtomicUsize::new(0)),
        armed: Arc::new(AtomicBool::new(false)),
    };
    for sig in [SIGINT, SIGTERM] {
        // the shutdown goes first: it sees `armed` as the signal before this one left it
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, flags.armed.clone())?;
        signal_hook::flag::register_usize(sig, flags.signal.clone(), sig as usize)?;
        signal_hook::flag::register(sig, flags.armed.clone())?;
    }
    let _ = FLAGS.set(flags);
    Ok(())
}

/// The signal that asked for a stop, if one came.
pub fn requested() -> Option<i32> {
    let s = FLAGS.get()?.signal.load(Ordering::SeqCst);
    (s != 0).then_some(s as i32)
}

/// A signal's name, for messages.
pub fn name(signal: i32) -> &'static str {
    match signal {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}
