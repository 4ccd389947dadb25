//! `sectio`: the command line. `sectio run` simulates a scene headless, `sectio info`
//! prints its derived lattice (or the GPU adapters), `sectio bench` measures the step and
//! the cut. `--backend cpu|gpu|auto` chooses where they run.
//! Without arguments it runs the default scene headless and says where the summary went.

mod bench;
mod output;
mod pictures;
mod run;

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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        None => run::run_default(),
        Some(Command::Run(args)) => run::run(&args),
        Some(Command::Info { adapters: true, .. }) => run::adapters(),
        Some(Command::Info {
            scene: Some(scene), ..
        }) => run::info(&scene),
        Some(Command::Info { scene: None, .. }) => {
            Err("sectio info: give a scene file, or --adapters".into())
        }
        Some(Command::Bench(args)) => bench::bench(&args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
