//! Standard output that never panics: a reader that went away (`rig sim … | head`) ends the
//! output quietly, and any other failure (`> /dev/full`) is an error for the caller to report.
//! Use [`outln!`](crate::outln) and [`out!`](crate::out) instead of `println!`/`print!`, which
//! panic on both.

use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, Ordering};

static CLOSED: AtomicBool = AtomicBool::new(false);

/// Writes formatted text to standard output and flushes it. A closed pipe is not an error: the
/// rest of the output is dropped ([`closed`] says so).
pub fn write(args: std::fmt::Arguments) -> io::Result<()> {
    if CLOSED.load(Ordering::Relaxed) {
        return Ok(());
    }
    let mut o = io::stdout().lock();
    match o.write_fmt(args).and_then(|_| o.flush()) {
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => {
            CLOSED.store(true, Ordering::Relaxed);
            Ok(())
        }
        r => {
            r.map_err(|e| io::Error::new(e.kind(), format!("cannot write to standard output: {e}")))
        }
    }
}

/// Whether the reader of standard output went away.
pub fn closed() -> bool {
    CLOSED.load(Ordering::Relaxed)
}

/// `print!` that returns an `io::Result` instead of panicking.
#[macro_export]
macro_rules! out {
    ($($t:tt)*) => { $crate::cli::stdout::write(format_args!($($t)*)) };
}

/// `println!` that returns an `io::Result` instead of panicking.
#[macro_export]
macro_rules! outln {
    () => { $crate::cli::stdout::write(format_args!("\n")) };
    ($($t:tt)*) => { $crate::cli::stdout::write(format_args!("{}\n", format_args!($($t)*))) };
}
