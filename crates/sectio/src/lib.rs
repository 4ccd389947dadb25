//! `sectio` as a library: what the command line does without a window, so that other
//! front ends run exactly the same code. `run` simulates a scene headless and writes its
//! summary and frames, `output` and `meshes` write VTK, OBJ, PLY and glTF, `pictures`
//! renders PNG frames offscreen, `bench` measures the step and the cut.
//!
//! # Decision
//!
//! The Python package (`python/`) calls [`run::simulate`] for `sectio.run(...)` instead of
//! a second copy of the run loop, so a scene run from Python and from the command line give
//! the same summary by construction. The viewer (eframe, egui) stays in the binary behind
//! the default `viewer` feature: the library builds without it, and the Python extension
//! does not compile or link a windowing stack it never opens.

/// Print a line on standard output. When the reader has gone (`sectio info … | head`),
/// the rest of what would be printed is dropped, quietly, instead of panicking as
/// `println!` does: the command still does its work (a run still writes its files), and
/// its errors still go to standard error and its exit status, so a run that failed is not
/// reported as one that succeeded because nobody read its last line.
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::print_line(format_args!($($arg)*))
    };
}

/// Print a line on standard error, dropping it if standard error is closed
/// (`sectio run … 2>&1 | head -1`): `eprintln!` panics then.
#[macro_export]
macro_rules! tell {
    ($($arg:tt)*) => {
        $crate::print_error_line(format_args!($($arg)*))
    };
}

pub mod bench;
pub mod meshes;
pub mod output;
pub mod pictures;
pub mod run;

static STDOUT_GONE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub fn print_line(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    use std::sync::atomic::Ordering;
    if STDOUT_GONE.load(Ordering::Relaxed) {
        return;
    }
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.write_all(b"\n")) {
        if e.kind() != std::io::ErrorKind::BrokenPipe {
            tell!("sectio: cannot write to standard output: {e}");
            std::process::exit(1);
        }
        STDOUT_GONE.store(true, Ordering::Relaxed);
    }
}

pub fn print_error_line(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut err = std::io::stderr().lock();
    let _ = err.write_fmt(args).and_then(|()| err.write_all(b"\n"));
}
