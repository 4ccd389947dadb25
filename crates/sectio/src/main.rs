//! `sectio`: the command line. `sectio run` simulates a scene headless, `sectio info`
//! prints its derived lattice (or the GPU adapters), `sectio bench` measures the step and
//! the cut, `sectio export` writes a scene's surface at a moment for other tools.
//! `--backend cpu|gpu|auto` chooses where they run.
//! `sectio view` opens the interactive viewer; without arguments `sectio` opens it on the
//! default scene (or, without a display, runs that scene headless).

mod view;

/// Large arrays at staggered cache-line offsets (`sectio_core::alloc`: 1.4 to 1.6× the
/// step's speed on lattices whose sizes are powers of two).
#[global_allocator]
static ALLOC: sectio_core::alloc::Staggered = sectio_core::alloc::Staggered;

use sectio::{bench, run};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "sectio",
    version,
    about = "Cut soft volumetric objects: particle mass-spring lattices with a virtual blade"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Open the interactive viewer on a scene (the default scene without one).
    View(view::ViewArgs),
    /// Simulate a scene headless; write DIR/summary.json (and frames with --frames-every).
    Run(run::RunArgs),
    /// Print the derived lattice of a scene: particles, springs, rest lengths, mass, stable
    /// dt; or, with --adapters, the GPU adapters and what each --backend picks.
    Info {
        /// Scene file (TOML).
        #[arg(required_unless_present = "adapters")]
        scene: Option<PathBuf>,
        /// List the GPU adapters wgpu finds, with their type.
        #[arg(long)]
        adapters: bool,
    },
    /// Measure particle-steps per second of the step (the peers' model), or the cut.
    Bench(bench::BenchArgs),
    /// Simulate a scene to a moment and write each piece's surface (OBJ, PLY, glTF, VTP).
    Export(run::ExportArgs),
}

/// No command: the viewer on the default scene, or, on a machine without a display, the
/// default scene headless (and a word on how to get a window).
fn open_default() -> run::CliResult {
    if view::has_display() {
        return view::view(&view::ViewArgs::default());
    }
    sectio::tell!(
        "sectio: no display, so running the default scene headless instead of opening the viewer (xvfb-run -a sectio gives a virtual one)."
    );
    run::run_default()
}

/// Mesa's Vulkan device-select layer (an implicit layer that comes with Mesa's drivers,
/// lavapipe included) asks the Wayland compositor for the default GPU whenever a program
/// enables Wayland surfaces, which wgpu does; without `XDG_RUNTIME_DIR` (a headless shell,
/// a container, CI) libwayland then prints "error: XDG_RUNTIME_DIR is invalid or not set in
/// the environment" at every start, though nothing failed. There is no compositor to ask
/// then, and Sectio ranks the adapters itself (`sectio_gpu::select`), so the layer is
/// switched off for this process with Mesa's own switch, `NODEVICE_SELECT=1`, unless the
/// user set it or chose a device (`MESA_VK_DEVICE_SELECT`) or a Wayland display is named.
/// (Setting a variable is `unsafe` since another thread may read the environment at once;
/// here no other thread exists yet.)
#[allow(unsafe_code)]
fn quiet_headless_vulkan() {
    let set = |name: &str| std::env::var_os(name).is_some();
    let runtime_dir = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| Path::new(&d).is_dir());
    if runtime_dir
        || set("NODEVICE_SELECT")
        || set("MESA_VK_DEVICE_SELECT")
        || set("WAYLAND_DISPLAY")
    {
        return;
    }
    // SAFETY: the first thing `main` does, while this process has no other thread.
    unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
}

/// Ctrl+C during `sectio run`: the first one stops the run at its next check (every 16
/// steps), which still writes the summary and the `.pvd` lists of the files written so
/// far; a second one, a second or more later, ends the process at once (`timeout -s INT`
/// signals the process and then its group: one interrupt, delivered twice).
///
/// A process that starts with SIGINT ignored (a background job of a script, `nohup`)
/// keeps ignoring it, as the shell's own tools and Python do: the terminal's Ctrl+C is
/// then meant for the script's foreground work, not for the runs it left going.
fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    if interrupt_ignored() {
        return flag;
    }
    let seen = flag.clone();
    let mut first: Option<std::time::Instant> = None;
    let handler = ctrlc::set_handler(move || match first {
        Some(t) if t.elapsed().as_secs_f64() >= 1.0 => std::process::exit(130),
        Some(_) => {}
        None => {
            first = Some(std::time::Instant::now());
            seen.store(true, Ordering::Relaxed);
            sectio::tell!(
                "\nsectio: interrupted: writing the summary of what ran (Ctrl+C again stops at once)"
            );
        }
    });
    if let Err(e) = handler {
        sectio::tell!("warning: Ctrl+C will stop the run without its summary: {e}");
    }
    flag
}

/// Whether this process started with SIGINT ignored: its `SigIgn` mask in Linux's
/// `/proc/self/status` (elsewhere, or unreadable: not ignored).
fn interrupt_ignored() -> bool {
    const SIGINT: u32 = 2;
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|status| {
            let mask = status.lines().find_map(|l| l.strip_prefix("SigIgn:"))?;
            u64::from_str_radix(mask.trim(), 16).ok()
        })
        .is_some_and(|mask| mask & (1 << (SIGINT - 1)) != 0)
}

fn main() -> ExitCode {
    quiet_headless_vulkan();
    let cli = Cli::parse();
    let result = match cli.command {
        None => open_default(),
        Some(Command::View(args)) => view::view(&args),
        Some(Command::Run(mut args)) => {
            args.cancel = Some(interrupt_flag());
            run::run(&args)
        }
        Some(Command::Info { adapters: true, .. }) => run::adapters(),
        Some(Command::Info {
            scene: Some(scene), ..
        }) => run::info(&scene),
        Some(Command::Info { scene: None, .. }) => {
            Err("sectio info: give a scene file, or --adapters".into())
        }
        Some(Command::Bench(args)) => bench::bench(&args),
        Some(Command::Export(args)) => run::export(&args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            sectio::tell!("error: {e}");
            ExitCode::from(2)
        }
    }
}
