//! `sectio run` and `sectio info`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use sectio_core::cut::CutAlgorithm;
use sectio_core::engine::Backend;
use sectio_core::lattice::{Lattice, SpringKind};
use sectio_core::params::{AUTO_DT_SAFETY, MaterialPreset};
use sectio_core::ranges::{self, FieldRange};
use sectio_core::scene::{Scene, SceneObject};
use sectio_core::sim::{Action, ActionKind, Pace, Simulation};
use sectio_core::surface::SurfaceBuilder;

use crate::meshes::{MeshFormat, SurfaceFrame};
use crate::output::{FrameLog, Summary, write_json, write_vtu};
use crate::pictures::PngWriter;

/// The default scene, built in so that `sectio` works from any directory.
pub const DEFAULT_SCENE: &str = include_str!("../../../scenes/default.toml");

#[derive(Args)]
pub struct RunArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Number of simulation steps.
    #[arg(long, conflicts_with = "duration")]
    pub steps: Option<u64>,
    /// Simulated duration, in seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Output directory (default: out/NAME, NAME the scene's name).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write a VTK frame every K steps (and the first and last).
    #[arg(long)]
    pub frames_every: Option<u64>,
    /// Write each piece's surface as VTK PolyData every K steps (and the first and last)
    /// into OUT/surfaces/, listed in OUT/surfaces.pvd.
    #[arg(long)]
    pub surface_every: Option<u64>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Cut algorithm: brute, bounding-volume or swept (default: the scene's).
    #[arg(long)]
    pub cut: Option<String>,
    /// Render a PNG picture every K steps (and the first and last) into OUT/png/.
    #[arg(long)]
    pub png_every: Option<u64>,
    /// Size of the PNG pictures, WIDTHxHEIGHT.
    #[arg(long, default_value = "1280x720", requires = "png_every")]
    pub png_size: String,
    /// Backend: cpu, gpu (any adapter, software included) or auto (a hardware GPU if
    /// there is one, else the CPU). Default: the scene's `solver.backend`, else auto.
    #[arg(long)]
    pub backend: Option<String>,
    /// Refuse a scene whose integration step lies outside the stability estimate
    /// (without it, a warning).
    #[arg(long)]
    pub strict: bool,
    /// Print nothing but warnings and errors: no progress bar, no closing line.
    #[arg(long, short)]
    pub quiet: bool,
    /// Set from another thread to stop the run early (Python's Ctrl+C); the summary is
    /// written, with the error "interrupted".
    #[arg(skip)]
    pub cancel: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

pub type CliResult = Result<ExitCode, Box<dyn std::error::Error + Send + Sync>>;

pub fn run_default() -> CliResult {
    let scene = Scene::parse(DEFAULT_SCENE, Path::new("scenes/default.toml"), "default")?;
    exit_code(simulate(
        &scene,
        &RunArgs {
            scene: PathBuf::from("scenes/default.toml"),
            steps: None,
            duration: None,
            out: None,
            frames_every: None,
            surface_every: None,
            threads: None,
            cut: None,
            backend: None,
            png_every: None,
            png_size: "1280x720".into(),
            strict: false,
            quiet: false,
            cancel: None,
        },
    )?)
}

/// An earlier run's numbered files (`NNNNNN.EXT`, as frames, surfaces and pictures are
/// named) in `dir`, removed before this run writes its own there: ParaView opens such a
/// folder as one series, so a rerun with fewer steps would show the earlier run's later
/// files after its own. Nothing else in `dir` is touched. Returns how many went.
fn remove_earlier_series(dir: &Path, ext: &str) -> Result<usize, String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(0);
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let numbered = name
            .strip_suffix(ext)
            .and_then(|n| n.strip_suffix('.'))
            .is_some_and(|n| n.len() == 6 && n.bytes().all(|b| b.is_ascii_digit()));
        if numbered && entry.file_type().is_ok_and(|t| t.is_file()) {
            std::fs::remove_file(entry.path())
                .map_err(|e| format!("{}: {e}", entry.path().display()))?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// The value of `--backend`.
pub fn parse_backend(name: &str) -> Result<Backend, String> {
    Backend::from_name(name).ok_or_else(|| {
        format!(
            "--backend {name}: not a backend; allowed {:?}",
            Backend::NAMES
        )
    })
}

/// A flag's value checked against the range of the scene field it stands for (defined
/// once in `sectio_core::ranges`).
pub fn check_flag<T: Copy + Into<f64>>(
    flag: &str,
    value: Option<T>,
    range: &FieldRange,
) -> Result<(), String> {
    match value {
        Some(v) => range.check(v.into()).map(|_| ()).map_err(|m| {
            let shown = ranges::show(v.into());
            format!("{flag} {shown}: {m} (as the scene's {})", range.key)
        }),
        None => Ok(()),
    }
}

/// `--threads`: the scene's `solver.threads` range.
pub fn check_threads(threads: Option<usize>) -> Result<(), String> {
    check_flag(
        "--threads",
        threads.map(|t| t as f64),
        &ranges::SOLVER_THREADS,
    )
}

/// `--threads` of a command: checked ([`check_threads`]), then the size of the process's
/// own rayon pool too, so that loading the scene (voxelising its meshes, building its
/// state) uses no more threads than the simulation's pool, which it sizes alike. Called
/// once, at a command's start, before the scene is read (the pool is made at its first
/// use, and a second call leaves it as it was). Not for Python: the process is the
/// interpreter's.
pub fn use_threads(threads: Option<usize>) -> Result<(), String> {
    check_threads(threads)?;
    if let Some(t) = threads {
        // Fails only when the pool exists already: a second command in one process.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global();
    }
    Ok(())
}

/// What to say about a scene whose integration step lies outside the stability estimate.
pub fn stability_warning(lattice: &Lattice, p: &sectio_core::Params) -> Option<String> {
    let (max_h, h) = (lattice.stable_h(p), p.solver.h());
    (!p.inside_stability_estimate(lattice)).then(|| {
        format!(
            "the integration length h = dt / substeps = {h:.3e} s is outside the stability estimate h ≲ {:.3e} s for {}: lower solver.dt or raise solver.substeps",
            max_h,
            p.solver.integrator.name()
        )
    })
}

/// What to say about particle contacts between bodies of very different spacings:
/// contacts act between particles, so where a body's particles lie more than twice the
/// contact distance apart, a finer body's particles fit between them and can go through
/// its surface (a 2 cm pebble at p = 5 mm fell through a box at p = 5 cm).
pub fn contact_warning(lattice: &Lattice, p: &sectio_core::Params) -> Option<String> {
    if !p.contacts.enabled || lattice.bodies().len() < 2 {
        return None;
    }
    let d = p.contacts.distance(lattice);
    let (k, coarse) = lattice
        .bodies()
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.spacing.total_cmp(&b.1.spacing))?;
    (coarse.spacing > 2.0 * d).then(|| {
        format!(
            "particles touch at d = {d} m (contacts.radius {} m), but object {k}'s particles lie {} m apart, more than 2d: a finer object's particles can slip between them and through its surface; give the objects closer spacings",
            d / 2.0,
            coarse.spacing
        )
    })
}

/// Shapes whose parts the lattice joins (`sectio_core::pieces::joined_parts`), in words,
/// one line per object; `alive` the rest masks.
pub fn joined_parts_warnings(scene: &Scene, alive: &[u32]) -> Vec<String> {
    sectio_core::pieces::joined_parts(&scene.lattice, alive)
        .into_iter()
        .map(|j| joined_parts_warning(scene, j))
        .collect()
}

/// One shape's [`sectio_core::pieces::JoinedParts`] in words.
pub fn joined_parts_warning(scene: &Scene, j: sectio_core::pieces::JoinedParts) -> String {
    let body = &scene.lattice.bodies()[j.body];
    let object = match scene.objects.len() {
        1 => "the object".to_string(),
        _ => format!("objects[{}] (\"{}\")", j.body, scene.objects[j.body].name),
    };
    format!(
        "{object}: the particles inside its mesh form {} parts, but the lattice joins them into {} piece{} through the particles between them: parts less than about two spacings apart, or a neck thinner than one, are not resolved at step = {} m; a smaller step keeps them apart",
        j.parts,
        j.pieces,
        if j.pieces == 1 { "" } else { "s" },
        body.spacing
    )
}

/// Bytes a simulation of `particles` particles needs on the CPU: the state with the
/// stepper's back buffer, and the piece tracker's scratch.
pub fn simulation_bytes(particles: usize) -> u64 {
    particles as u64 * (sectio_core::State::bytes_per_particle() as u64 + 4)
}

/// Memory the system can still give [bytes] (Linux: `MemAvailable`); None where unknown.
fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Refuse a lattice whose state would not fit in the memory left, before allocating it
/// (an allocation that fails aborts the program). The "vbd" integrator's sweeps on the
/// CPU need their scratch on top ([`sectio_core::step::vbd_scratch_bytes`]; a scene on
/// "auto" may end up there).
pub fn check_memory(scene: &Scene) -> Result<(), String> {
    let sweeps = if scene.params.solver.integrator == sectio_core::params::Integrator::Vbd
        && scene.backend != Backend::Gpu
    {
        sectio_core::step::vbd_scratch_bytes(scene.lattice.dims)
    } else {
        0
    };
    check_memory_for(
        scene.lattice.len(),
        sweeps,
        "a coarser object.step or a smaller object.size",
    )
}

/// The same for `n` particles and `extra` bytes more; `remedy` says what to change.
pub fn check_memory_for(n: usize, extra: u64, remedy: &str) -> Result<(), String> {
    let need = simulation_bytes(n) + extra;
    match available_memory() {
        Some(free) if need > free => Err(format!(
            "{n} particles need about {:.1} GB of memory for the simulation and {:.1} GB is available: use {remedy}",
            need as f64 / 1e9,
            free as f64 / 1e9
        )),
        _ => Ok(()),
    }
}

/// Refuse a run whose `frames` frames of about `frame_bytes` each (with half again as
/// headroom: later frames of a cut body compress a little worse) would not fit in the free
/// space where they go.
fn check_disk(out: &Path, frame_bytes: u64, frames: u64) -> Result<(), String> {
    let need = frame_bytes.saturating_mul(frames).saturating_mul(3) / 2;
    let free = fs4::available_space(out).unwrap_or(u64::MAX);
    if need > free {
        let gb = |b: u64| b as f64 / 1e9;
        return Err(format!(
            "the frames would need about {:.1} GB ({frames} frames of about {:.1} MB, with headroom) and {} has {:.1} GB free: write fewer frames (--frames-every) or free some space",
            gb(need),
            frame_bytes as f64 / 1e6,
            out.display(),
            gb(free)
        ));
    }
    Ok(())
}

/// "1280x720" → [1280, 720].
pub fn parse_size(s: &str, option: &str) -> Result<[u32; 2], String> {
    let bad = || format!("{option} {s}: expected WIDTHxHEIGHT, each 16 to 8192, e.g. 1280x720");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
        return Err(bad());
    }
    Ok([w, h])
}

pub fn run(args: &RunArgs) -> CliResult {
    // Before the scene is read: loading it voxelises its meshes on rayon's pool.
    use_threads(args.threads)?;
    let scene = Scene::load(&args.scene)?;
    exit_code(simulate(&scene, args)?)
}

/// `sectio run`'s exit: 1 when the run stopped early or an action of the scene could not
/// be done (each said on stderr; `summary.json` lists them too), else 0.
fn exit_code(summary: Summary) -> CliResult {
    for e in &summary.action_errors {
        crate::tell!("error: an action of the scene was not done: {e}");
    }
    match summary.error {
        Some(e) => {
            crate::tell!("error: {e}");
            Ok(ExitCode::from(1))
        }
        None if !summary.action_errors.is_empty() => Ok(ExitCode::from(1)),
        None => Ok(ExitCode::SUCCESS),
    }
}

/// Simulate `scene` as `sectio run` does with `args` (its `scene` path aside: the scene is
/// given loaded), writing `summary.json` and any frames into the output directory, and
/// return that summary. A run that stops early (a blow-up) still writes its summary, with
/// the error in it.
pub fn simulate(
    scene: &Scene,
    args: &RunArgs,
) -> Result<Summary, Box<dyn std::error::Error + Send + Sync>> {
    check_flag("--duration", args.duration, &ranges::OUTPUT_DURATION)?;
    // Checked only: Python calls this too, and its process's pool is not ours to size.
    check_threads(args.threads)?;
    check_flag(
        "--steps",
        args.steps.map(|v| v as f64),
        &ranges::OUTPUT_STEPS,
    )?;
    check_flag(
        "--frames-every",
        args.frames_every.map(|v| v as f64),
        &ranges::OUTPUT_FRAMES_EVERY,
    )?;
    check_flag(
        "--png-every",
        args.png_every.map(|v| v as f64),
        &ranges::OUTPUT_FRAMES_EVERY,
    )?;
    check_flag(
        "--surface-every",
        args.surface_every.map(|v| v as f64),
        &ranges::OUTPUT_FRAMES_EVERY,
    )?;
    let cut = args
        .cut
        .as_deref()
        .map(|name| {
            CutAlgorithm::from_name(name).ok_or_else(|| {
                format!(
                    "--cut {name}: not a cut algorithm; allowed {:?}",
                    CutAlgorithm::NAMES
                )
            })
        })
        .transpose()?;
    let png_size = parse_size(&args.png_size, "--png-size")?;
    if let Some(warning) = stability_warning(&scene.lattice, &scene.params) {
        if args.strict {
            return Err(format!("{warning} (--strict)").into());
        }
        crate::tell!("warning: {warning}; the run stops with an error if it blows up");
    }
    if let Some(warning) = contact_warning(&scene.lattice, &scene.params) {
        crate::tell!("warning: {warning}");
    }
    let backend = match &args.backend {
        None => scene.backend,
        Some(name) => parse_backend(name)?,
    };
    let dt = f64::from(scene.params.solver.dt);
    // The command line over the scene, steps over a duration.
    let (count, duration) = match (args.steps, args.duration) {
        (None, None) => (scene.output.steps, scene.output.duration),
        given => given,
    };
    let steps = match (count, duration) {
        (Some(n), _) => n,
        (None, Some(d)) => {
            let n = (d / dt).round();
            if n < 1.0 {
                return Err(format!(
                    "the duration {} s is shorter than one step (solver.dt = {} s): give at least that",
                    ranges::show(d),
                    scene.params.solver.dt
                )
                .into());
            }
            n as u64
        }
        (None, None) => (1.0 / dt).round().max(1.0) as u64,
    };
    // A duration, or one second by default, at a tiny dt can mean more steps than any run.
    if count.is_none() && steps as f64 > ranges::OUTPUT_STEPS.max {
        return Err(format!(
            "the duration {} s at solver.dt = {} s is {:.3e} steps: allowed at most {} (output.steps' range); give a shorter duration or a longer step",
            ranges::show(duration.unwrap_or(1.0)),
            scene.params.solver.dt,
            duration.unwrap_or(1.0) / dt,
            ranges::show(ranges::OUTPUT_STEPS.max),
        )
        .into());
    }
    check_memory(scene)?;
    let mut sim = scene.simulation(args.threads)?;
    if !args.quiet {
        for warning in joined_parts_warnings(scene, &sim.state.alive) {
            crate::tell!("warning: {warning}");
        }
    }
    sectio_gpu::install_engine(&mut sim, sectio_gpu::engine_for(backend)?)?;
    if !args.quiet {
        crate::tell!("sectio: {} on {}", scene.name, sim.engine_description());
    }
    if let Some(algorithm) = cut {
        sim.cut_algorithm = algorithm;
    }

    let frames_every = args.frames_every.or(scene.output.frames_every);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&scene.name));
    std::fs::create_dir_all(&out)
        .map_err(|e| format!("cannot create the output directory {}: {e}", out.display()))?;
    for (every, dir, ext) in [
        (frames_every, "frames", "vtu"),
        (args.surface_every, "surfaces", "vtp"),
        (args.png_every, "png", "png"),
    ] {
        if every.is_some() {
            // The earlier run's list of them goes too: it would name files no more there.
            let list = out.join(format!("{dir}.pvd"));
            if list.is_file() {
                std::fs::remove_file(&list).map_err(|e| format!("{}: {e}", list.display()))?;
            }
            let removed = remove_earlier_series(&out.join(dir), ext)?;
            if removed > 0 && !args.quiet {
                crate::tell!(
                    "sectio: removed {removed} {ext} file(s) of an earlier run from {}",
                    out.join(dir).display()
                );
            }
        }
    }
    let mut frames = FrameLog::default();
    // A frame reads positions: with the GPU engine that is a read-back (and a blow-up
    // check), so only frames and the summary read back.
    let frame = |sim: &mut Simulation, frames: &mut FrameLog| -> CliResult {
        sim.sync()?;
        let rel = PathBuf::from("frames").join(format!("{:06}.vtu", sim.state.steps));
        std::fs::create_dir_all(out.join("frames"))?;
        let path = out.join(&rel);
        write_vtu(&path, sim).map_err(|e| format!("{}: {e}", path.display()))?;
        frames.entries.push((sim.state.time, rel));
        Ok(ExitCode::SUCCESS)
    };
    if let Some(every) = frames_every {
        frame(&mut sim, &mut frames)?;
        // The first frame tells what the others will take: refuse now, not when the
        // disk is full hours later.
        let first = frames.entries.last().map(|(_, rel)| out.join(rel));
        let size = first
            .and_then(|p| std::fs::metadata(p).ok())
            .map_or(0, |m| m.len());
        // The first, one every `every` steps, and the last.
        check_disk(&out, size, steps / every.max(1) + 2)?;
    }
    let mut surfaces = FrameLog::default();
    let mut builder = SurfaceBuilder::new();
    let mut surface = |sim: &mut Simulation, log: &mut FrameLog| -> CliResult {
        sim.sync()?;
        let rel = crate::meshes::surface_file(sim.state.steps);
        std::fs::create_dir_all(out.join("surfaces"))?;
        SurfaceFrame::of_simulation(sim, &mut builder).write(&out.join(&rel), MeshFormat::Vtp)?;
        log.entries.push((sim.state.time, rel));
        Ok(ExitCode::SUCCESS)
    };
    if args.surface_every.is_some() {
        surface(&mut sim, &mut surfaces)?;
    }
    let mut pictures = match args.png_every {
        Some(_) => Some(PngWriter::new(&sim, &out.join("png"), png_size)?),
        None => None,
    };
    let mut picture = |sim: &mut Simulation| -> CliResult {
        if let Some(p) = pictures.as_mut() {
            sim.sync()?;
            p.write(sim)?;
        }
        Ok(ExitCode::SUCCESS)
    };
    picture(&mut sim)?;
    let bar = steps_bar(steps, args.quiet);
    let started = Instant::now();
    let mut error = None;
    let cancelled = || {
        args.cancel
            .as_ref()
            .is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed))
    };
    for k in 1..=steps {
        if k % 16 == 0 && cancelled() {
            error = Some("interrupted".to_string());
            break;
        }
        if let Err(e) = sim.step() {
            error = Some(e.to_string());
            break;
        }
        if let Some(every) = frames_every
            && (k % every == 0 || k == steps)
            && let Err(e) = frame(&mut sim, &mut frames)
        {
            error = Some(e.to_string());
            break;
        }
        if let Some(every) = args.surface_every
            && (k % every == 0 || k == steps)
            && let Err(e) = surface(&mut sim, &mut surfaces)
        {
            error = Some(e.to_string());
            break;
        }
        if let Some(every) = args.png_every
            && (k % every == 0 || k == steps)
            && let Err(e) = picture(&mut sim)
        {
            error = Some(e.to_string());
            break;
        }
        if k % 64 == 0 {
            bar.set_position(k);
        }
    }
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    for (every, log, name) in [
        (frames_every, &frames, "frames.pvd"),
        (args.surface_every, &surfaces, "surfaces.pvd"),
    ] {
        if every.is_some() {
            let path = out.join(name);
            log.write_pvd(&path)
                .map_err(|e| format!("{}: {e}", path.display()))?;
        }
    }
    if let Err(e) = sim.sync() {
        error.get_or_insert(e.to_string());
    }
    let summary = Summary::of(&sim, &scene.name, wall, error);
    let path = out.join("summary.json");
    write_json(&path, &summary).map_err(|e| format!("{}: {e}", path.display()))?;
    if !args.quiet {
        say!(
            "{}: {} steps ({:.3} s simulated) in {:.2} s; {} piece(s); summary: {}",
            scene.name,
            sim.state.steps,
            sim.state.time,
            wall,
            summary.pieces.len(),
            path.display()
        );
    }
    Ok(summary)
}

#[derive(Args)]
pub struct ExportArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// The simulated moment to export, in seconds (0: the scene as it starts).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub at: f64,
    /// obj, ply, gltf (binary, but text for a name ending .gltf) or vtp; default: the extension of --out.
    #[arg(long)]
    pub format: Option<String>,
    /// The file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Backend: cpu, gpu or auto (default: the scene's `solver.backend`, else auto).
    #[arg(long)]
    pub backend: Option<String>,
    /// Print nothing but warnings and errors: no progress bar, no closing line.
    #[arg(long, short)]
    pub quiet: bool,
}

/// A progress bar of `steps` steps on stderr (none when `quiet`), set every 64 steps.
fn steps_bar(steps: u64, quiet: bool) -> ProgressBar {
    let bar = match quiet {
        false => ProgressBar::with_draw_target(Some(steps), ProgressDrawTarget::stderr()),
        true => ProgressBar::hidden(),
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {per_sec}  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// `sectio export`: simulate the scene to `--at` and write its surface.
pub fn export(args: &ExportArgs) -> CliResult {
    let format = MeshFormat::choose(args.format.as_deref(), &args.out, "--format", "--out")?;
    use_threads(args.threads)?;
    check_flag("--at", Some(args.at), &ranges::EXPORT_AT)?;
    let scene = Scene::load(&args.scene)?;
    let backend = match &args.backend {
        None => scene.backend,
        Some(name) => parse_backend(name)?,
    };
    check_memory(&scene)?;
    let mut sim = scene.simulation(args.threads)?;
    for warning in joined_parts_warnings(&scene, &sim.state.alive) {
        crate::tell!("warning: {warning}");
    }
    sectio_gpu::install_engine(&mut sim, sectio_gpu::engine_for(backend)?)?;
    let steps = (args.at / f64::from(sim.params.solver.dt)).round() as u64;
    let bar = steps_bar(steps, args.quiet);
    for k in 1..=steps {
        sim.step()?;
        if k % 64 == 0 {
            bar.set_position(k);
        }
    }
    bar.finish_and_clear();
    sim.sync()?;
    let frame = SurfaceFrame::of_simulation(&sim, &mut SurfaceBuilder::new());
    frame.write(&args.out, format)?;
    if args.quiet {
        return Ok(ExitCode::SUCCESS);
    }
    say!(
        "{}: surface at t = {:.4} s ({} steps): {} triangles, {} piece(s), {}",
        scene.name,
        sim.state.time,
        steps,
        frame.triangles.len(),
        sim.pieces().len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `sectio info --adapters`: what wgpu finds, and what `--backend auto` would pick.
pub fn adapters() -> CliResult {
    let found = sectio_gpu::adapters();
    if found.is_empty() {
        say!("no GPU adapters found; the CPU backend will be used");
    }
    for (k, a) in found.iter().enumerate() {
        say!(
            "adapter {k}    {} ({}, {}){}\n             driver {}",
            a.name,
            a.backend,
            a.kind(),
            if a.compute {
                ""
            } else {
                "; no compute shaders: not usable"
            },
            if a.driver.is_empty() {
                "unknown"
            } else {
                &a.driver
            }
        );
    }
    let auto = match sectio_gpu::select(Backend::Auto)? {
        Some(a) => format!("gpu: {}", a.get_info().name),
        None => "cpu (no hardware GPU adapter)".to_string(),
    };
    let gpu = match sectio_gpu::select(Backend::Gpu) {
        Ok(Some(a)) => format!("gpu: {}", a.get_info().name),
        Ok(None) | Err(_) => "none (no adapter runs compute)".to_string(),
    };
    say!("--backend auto picks {auto}");
    say!("--backend gpu  picks {gpu}");
    Ok(ExitCode::SUCCESS)
}

/// The lines of `sectio info` about one object's springs and mass.
fn info_material(p: &sectio_core::Params, spacing: f32, object: &SceneObject, volume: f64) {
    say!(
        "rest length  structural {} m, shear {} m, bend {} m",
        sig(spacing.into()),
        sig((spacing * 2f32.sqrt()).into()),
        sig((2.0 * spacing).into())
    );
    say!(
        "mass         {} kg (ρ = {} kg/m³ over V = {} m³); {} kg per interior particle, a share of it on faces, edges and corners",
        sig(object.density * volume),
        sig(object.density),
        sig(volume),
        sig(p.interior_mass.into())
    );
    let elastic = p.material.elastic(spacing);
    match &object.preset {
        Some(name) => {
            let label = MaterialPreset::from_name(name).map_or(name.clone(), |m| m.label());
            say!("material     preset {label}");
        }
        None => say!("material     set in the scene"),
    }
    say!(
        "  effective  E = {:.6e} Pa, ν = {:.4}, shear modulus {:.6e} Pa (along the lattice axes; isotropic at ν = 0.25)",
        elastic.youngs_modulus,
        elastic.poisson_ratio,
        elastic.shear_modulus
    );
    for kind in SpringKind::ALL {
        let s = p.material.of_kind(kind);
        say!(
            "  {:<10} k = {} N/m, c = {} N·s/m (inside; springs on faces and edges have their share)",
            kind.name(),
            sig(s.stiffness.into()),
            sig(s.damping.into())
        );
    }
}

/// `v` rounded to six significant digits: a size of 12 spacings of 0.025 m is
/// 0.29999998 in f32, and reads 0.3.
fn six_digits(v: f64) -> f64 {
    format!("{v:.5e}").parse().unwrap_or(v)
}

/// `v` to six significant digits, in plain decimals from 0.001 to a million and with an
/// exponent beyond, so that a small scene's figures do not print as 0.000000.
fn sig(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return v.to_string();
    }
    let rounded = six_digits(v);
    if (1e-3..1e6).contains(&rounded.abs()) {
        rounded.to_string()
    } else {
        let text = format!("{v:.5e}");
        let (mantissa, exponent) = text.split_once('e').unwrap_or((&text, "0"));
        let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
        format!("{mantissa}e{exponent}")
    }
}

/// `v` to six significant digits, in plain notation (f32 holds about 7).
fn short(v: f32) -> String {
    six_digits(v.into()).to_string()
}

pub fn info(path: &Path) -> CliResult {
    let scene = Scene::load(path)?;
    let l = &scene.lattice;
    let p = &scene.params;
    let state = scene.initial_state();
    let counts = sectio_core::SpringCounts::of_masks(&state.alive);
    say!("scene        {}", scene.name);
    let bodies = l.bodies();
    for (k, (body, object)) in bodies.iter().zip(&scene.objects).enumerate() {
        let size = body.size();
        let o = body.origin;
        if bodies.len() > 1 {
            say!("object {k}     \"{}\"", object.name);
        }
        // A shape's box is the grid around its mesh.
        let (label, of) = match body.shape {
            None => ("box         ", ""),
            Some(_) => ("grid box    ", " around the mesh"),
        };
        say!(
            "{label} L = {} m, h = {} m, l = {} m{of}, spacing p = {} m, from ({}, {}, {})",
            short(size.x),
            short(size.y),
            short(size.z),
            body.spacing,
            short(o.x),
            short(o.y),
            short(o.z)
        );
        match &body.shape {
            None => say!(
                "particles    N = {} × {} × {} = {}",
                body.dims[0],
                body.dims[1],
                body.dims[2],
                body.len()
            ),
            Some(shape) => {
                let grid = body.dims.iter().product::<usize>();
                say!(
                    "mesh         {}: {} triangles, {} part{}, {}",
                    object.mesh.as_deref().unwrap_or("?"),
                    shape.triangles,
                    shape.parts,
                    if shape.parts == 1 { "" } else { "s" },
                    shape.closure.name()
                );
                say!(
                    "particles    {} of the grid's {} × {} × {} = {} ({:.0} %; the others absent), {} springs cross the surface",
                    body.len(),
                    body.dims[0],
                    body.dims[1],
                    body.dims[2],
                    grid,
                    100.0 * body.len() as f64 / grid as f64,
                    shape.crossings()
                );
                // Only an oriented mesh's signed volume is its volume.
                if shape.closure == sectio_core::shape::mesh::Closure::Oriented {
                    say!(
                        "volume       {} m³ of cells inside, the mesh encloses {} m³ ({:+.2} %){}",
                        sig(body.volume()),
                        sig(shape.mesh_volume),
                        100.0 * (body.volume() / shape.mesh_volume - 1.0),
                        if shape.parts > 1 {
                            " with its parts' volumes added: where parts overlap or nest alike, the cells count their union once"
                        } else {
                            ""
                        }
                    );
                }
            }
        }
        info_material(&l.body_params(k, p), body.spacing, object, body.volume());
    }
    if bodies.len() > 1 {
        say!(
            "grid         {} × {} × {} = {} places (objects side by side along x, padded to the largest in y and z): {} particles, {} places empty",
            l.dims[0],
            l.dims[1],
            l.dims[2],
            l.len(),
            l.present(),
            l.len() - l.present()
        );
    }
    for warning in joined_parts_warnings(&scene, &state.alive) {
        say!("warning      {warning}");
    }
    say!(
        "springs      {} structural, {} shear, {} bend ({} in all)",
        counts.structural,
        counts.shear,
        counts.bend,
        counts.total()
    );
    let volume = l.volume();
    let total = state.total_mass();
    say!(
        "mass         {} kg in all (ρ = {} kg/m³ over V = {} m³)",
        sig(total),
        sig(total / volume),
        sig(volume)
    );
    let c = &p.contacts;
    if c.enabled {
        let candidates = sectio_core::Candidates::of_state(l, p, &state);
        let crushable: Vec<String> = (0..bodies.len())
            .filter(|&k| sectio_core::contact::crushable(l, k, p))
            .map(|k| scene.objects[k].name.clone())
            .collect();
        say!(
            "contacts     radius {} m{} (touching at {} m), friction {}, compliance {} m/N, damping {} N·s/m, {} pass(es); {} particles can touch{}",
            c.radius_on(l),
            if c.radius.is_none() {
                " (auto: p/2)"
            } else {
                ""
            },
            c.distance(l),
            c.friction,
            c.compliance,
            c.damping,
            c.iterations,
            candidates.len(),
            if crushable.is_empty() {
                String::new()
            } else {
                format!(
                    " (every particle of {}: soft enough for its height to fold inside)",
                    crushable.join(", ")
                )
            }
        );
    } else {
        say!("contacts     off: particles pass through each other");
    }
    say!("pinned       {} particles", scene.pinned.len());
    let omega_max = (0..bodies.len())
        .map(|k| l.body_params(k, p).stability().omega_max)
        .fold(0.0f32, f32::max);
    let max_h = l.stable_h(p);
    let h = p.solver.h();
    say!(
        "solver       {}, dt = {} s{}, {} substep(s): h = {:.3e} s",
        p.solver.integrator.name(),
        p.solver.dt,
        if p.solver.auto_dt && !p.solver.integrator.is_explicit() {
            " (\"auto\": one frame at 60 Hz)".to_string()
        } else if p.solver.auto_dt {
            format!(" (\"auto\": {AUTO_DT_SAFETY} of the stable estimate)")
        } else {
            format!("; \"auto\" would give {:.3e} s", l.auto_dt(p))
        },
        p.solver.integrations,
        h
    );
    if !p.solver.integrator.is_explicit() {
        say!(
            "stability    ω_max ≈ {omega_max:.1} rad/s; implicit ({} sweeps per integration): no bound on h",
            p.solver.iterations
        );
    } else {
        say!(
            "stability    ω_max ≈ {:.1} rad/s; stable h ≲ {:.3e} s for {} ({})",
            omega_max,
            max_h,
            p.solver.integrator.name(),
            if p.inside_stability_estimate(l) {
                "this scene is inside it"
            } else {
                "this scene is OUTSIDE it: lower dt or raise substeps"
            }
        );
    }
    say!(
        "cut          {}; {} blade(s), {} action(s); backend {}",
        scene.cut_algorithm.name(),
        scene.blades.len(),
        scene.actions.len(),
        scene.backend.name()
    );
    for b in &scene.blades {
        let bl = &b.blade;
        say!(
            "  blade \"{}\": A {:?} B {:?} d {:?} w = {} Δs = {}",
            b.name,
            bl.a().to_array(),
            bl.b().to_array(),
            bl.direction().to_array(),
            bl.width(),
            bl.ds()
        );
    }
    for (a, speed) in scene.actions.iter().zip(scene.action_speeds()) {
        say!("  {}", describe_action(&scene, a, speed));
    }
    Ok(ExitCode::SUCCESS)
}

/// One line of `sectio info` for action `a`, whose stroke's blade goes at `speed` m/s
/// ([`Scene::action_speeds`]).
fn describe_action(scene: &Scene, a: &Action, speed: f32) -> String {
    let blade = &scene.blades[a.blade].name;
    let ds = a.ds.map_or(String::new(), |ds| format!(", Δs = {ds} m"));
    let pace = |what: String| match a.pace {
        Pace::Steps(n) => format!(
            "{what}, one Δs every {n} step(s): {speed} m/s at dt = {} s",
            scene.params.solver.dt
        ),
        Pace::Speed(v) => format!("{what} at {v} m/s"),
    };
    let what = match a.kind {
        ActionKind::Cut(d) => pace(format!("cuts {d} m")),
        ActionKind::Retract(d) => pace(format!("backs off {d} m")),
        ActionKind::Reposition { a, b, d } => format!(
            "moves to A {:?} B {:?} D {:?}",
            a.to_array(),
            b.to_array(),
            d.to_array()
        ),
        ActionKind::Aim(d) => format!("aims at D {:?}", d.to_array()),
    };
    format!("action at t = {} s: blade \"{blade}\" {what}{ds}", a.at)
}
