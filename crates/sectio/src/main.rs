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
use std::path::PathBuf;
use std::process::ExitCode;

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
        return view::view(&view::ViewArgs {
            window_size: "1280x800".into(),
            ..view::ViewArgs::default()
        });
    }
    eprintln!(
        "sectio: no display, so running the default scene headless instead of opening the viewer (xvfb-run -a sectio gives a virtual one)."
    );
    run::run_default()
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => open_default(),
        Some(Command::View(args)) => view::view(&args),
        Some(Command::Run(args)) => run::run(&args),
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
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
