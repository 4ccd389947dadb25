//! `sectio bench`: particle-steps per second of the step on n³ lattices with the peers'
//! model (`../shared/peers`), and with `--cut` the cost of one blade move for each cut
//! algorithm, on the CPU or the GPU backend. Timings are medians over repetitions;
//! compare them only with figures measured in the same run on the same machine (see
//! `scripts/bench-vs-peers.sh` and `scripts/gpu-check.sh`).
//!
//! Both backends are timed through the same [`Engine`] calls. A GPU repetition ends with
//! [`Engine::finish`] (wait for the device, nothing read back), so it measures the
//! device's work, as the peers' figures do; a GPU blade move includes reading back the
//! broken springs, which every blade move does.

use std::process::ExitCode;
use std::time::Instant;

use clap::Args;
use glam::Vec3;
use sectio_core::bench::{PEER_SPACING, peer_params, peer_setup};
use sectio_core::blade::Blade;
use sectio_core::cut::{BladeMove, CutAlgorithm, SideLabels};
use sectio_core::engine::{Backend, Engine};
use sectio_core::obstacle::{BladeContact, Obstacle};
use sectio_core::pieces::PieceTracker;
use sectio_core::scene::Scene;
use sectio_core::{Integrator, Lattice, State};
use serde::Serialize;

use crate::run::CliResult;

#[derive(Args)]
pub struct BenchArgs {
    /// Grid sizes n (n³ particles), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "100")]
    pub size: Vec<usize>,
    /// Steps per repetition (default: 15 on the CPU, 200 on the GPU).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Repetitions (the median is reported).
    #[arg(long, default_value_t = 3)]
    pub reps: usize,
    /// Worker threads of the CPU backend (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Backend: cpu, gpu (any adapter, software included) or auto.
    #[arg(long, default_value = "cpu")]
    pub backend: String,
    /// Print one JSON line per measurement instead of text.
    #[arg(long)]
    pub json: bool,
    /// Measure the blade move of each cut algorithm instead of the physics step.
    #[arg(long)]
    pub cut: bool,
    /// Measure the particle contacts instead: the step of an n³ box cut in two and
    /// falling, with and without contacts, and their cost as a ratio to the step.
    #[arg(long, conflicts_with = "cut")]
    pub contacts: bool,
    /// Measure the cut surface instead: building it, remaking it after each blade move of
    /// a cut through an n³ box, and evaluating its vertices, against copying the
    /// particles' positions as the renderer uploads them each frame.
    #[arg(long, conflicts_with_all = ["cut", "contacts"])]
    pub surface: bool,
    /// Measure shapes instead: voxelising a closed sphere mesh of --triangles triangles
    /// into an n³ grid, and the step on it per particle against the step on an n³ box.
    #[arg(long, conflicts_with_all = ["cut", "contacts", "surface"])]
    pub shapes: bool,
    /// With --shapes: the sphere mesh's triangles (about).
    #[arg(long, default_value_t = 100_000, requires = "shapes")]
    pub triangles: usize,
    /// Measure frames/s of the viewer's renderer drawing offscreen while simulating (one
    /// step per frame) instead; WIDTHxHEIGHT.
    #[arg(long, conflicts_with = "cut")]
    pub render: Option<String>,
    /// Frames per repetition with --render.
    #[arg(long, default_value_t = 60, requires = "render")]
    pub frames: usize,
    /// Measure the real-time factor of a scene instead (simulated seconds per wall
    /// second, the whole loop as the viewer runs it: steps, scripted cuts at the scene's
    /// own blade speed in simulated time, a position read-back per 1/60 s frame), per
    /// integrator in --integrators, at each count in --particles.
    #[arg(long, value_name = "SCENE", conflicts_with_all = ["cut", "contacts", "surface", "render"])]
    pub realtime: Option<std::path::PathBuf>,
    /// With --realtime: particle counts to scale the scene's objects to (their spacing
    /// scaled, sizes rounded to whole cells), comma-separated; default the scene's own.
    #[arg(long, value_delimiter = ',', requires = "realtime")]
    pub particles: Vec<usize>,
    /// With --realtime: the integrators to compare; an explicit one runs at dt = "auto"
    /// (its stability estimate), "vbd" at 1/60 s.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "symplectic-euler,vbd",
        requires = "realtime"
    )]
    pub integrators: Vec<String>,
    /// With --realtime: simulated seconds per measurement.
    #[arg(long, default_value_t = 1.0, requires = "realtime")]
    pub seconds: f64,
}

/// Bytes a GPU step moves per particle when neighbours come from cache: position and
/// velocity read (24) and written (24), the alive mask and the flags read (8).
const GPU_BYTES_PER_PARTICLE_STEP: usize = 56;

#[derive(Serialize)]
struct StepBench {
    bench: &'static str,
    engine: String,
    n: usize,
    particles: usize,
    steps: usize,
    times_s: Vec<f64>,
    median_s: f64,
    particle_steps_per_s: f64,
    /// Memory traffic at this rate with the model's bytes per particle-step [GB/s].
    implied_gb_per_s: f64,
    state_bytes_per_particle: usize,
}

#[derive(Serialize)]
struct CutBench {
    algorithm: &'static str,
    blade_moves: usize,
    median_ms: f64,
    mean_ms: f64,
    max_ms: f64,
    springs_cut: u64,
    mean_particles_analysed: f64,
    /// Following the pieces after each blade move (`PieceTracker::after_cut`).
    pieces_median_ms: f64,
    pieces_max_ms: f64,
    pieces: usize,
}

#[derive(Serialize)]
struct CutBenchAll {
    bench: &'static str,
    engine: String,
    n: usize,
    particles: usize,
    algorithms: Vec<CutBench>,
    brute_over_bounding_volume: f64,
    brute_over_swept: f64,
    /// Recounting the pieces from scratch after the stroke, for comparison.
    recount_ms: f64,
    /// The blade as an obstacle: one step with the blade stopped halfway down, holding
    /// the material it passed, against the same step without it.
    obstacle: ObstacleBench,
}

#[derive(Serialize)]
struct ObstacleBench {
    /// Particles the blade passed (the obstacle looks at these).
    passed: usize,
    step_ms: f64,
    step_with_obstacle_ms: f64,
    /// The difference: what holding the material back costs per step.
    obstacle_ms: f64,
}

pub fn bench(args: &BenchArgs) -> CliResult {
    if let Some(&n) = args.size.iter().find(|&&n| !(2..=400).contains(&n)) {
        return Err(format!("--size {n}: allowed 2 to 400").into());
    }
    for (flag, value, least, max) in [
        ("--steps", args.steps.unwrap_or(1), 1, 1_000_000),
        ("--reps", args.reps, 1, 1000),
        ("--frames", args.frames, 1, 100_000),
        // A UV sphere of 32 to 10M triangles (more takes gigabytes and minutes to make).
        ("--triangles", args.triangles, 32, 10_000_000),
    ] {
        if !(least..=max).contains(&value) {
            return Err(format!("{flag} {value}: allowed {least} to {max}").into());
        }
    }
    crate::run::use_threads(args.threads)?;
    let backend = crate::run::parse_backend(&args.backend)?;
    if let Some(&n) = args.size.iter().max() {
        crate::run::check_memory_for(n * n * n, 0, "a smaller --size")?;
    }
    if let Some(scene) = &args.realtime {
        return bench_realtime(args, scene, backend);
    }
    if let Some(size) = &args.render {
        let size = crate::run::parse_size(size, "--render")?;
        for &n in &args.size {
            bench_render(args, n, size, backend)?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    // The bench owns its thread pool, as a simulation does, and hands it to the engine.
    let mut engine: Box<dyn sectio_core::Engine> = match sectio_gpu::engine_for(backend)? {
        Some(gpu) => Box::new(gpu),
        None => Box::new(sectio_core::CpuEngine::new(
            sectio_core::engine::thread_pool(args.threads)?,
        )),
    };
    let on_gpu = engine.backend() == Backend::Gpu;
    let steps = args.steps.unwrap_or(if on_gpu { 200 } else { 15 });
    for &n in &args.size {
        if args.cut {
            bench_cut(args, n, engine.as_mut())?;
        } else if args.surface {
            bench_surface(args, n, engine.as_mut())?;
        } else if args.shapes {
            bench_shapes(args, n, steps, engine.as_mut())?;
        } else if args.contacts {
            bench_contacts(args, n, steps, engine.as_mut())?;
        } else {
            bench_step(args, n, steps, engine.as_mut())?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

fn bench_step(args: &BenchArgs, n: usize, steps: usize, engine: &mut dyn Engine) -> CliResult {
    let (lattice, params, mut state) = peer_setup(n, 0);
    engine.upload(&state)?;
    for _ in 0..5 {
        engine.step(&lattice, &params, &mut state, &[], &[], None)?;
    }
    engine.finish()?;
    let mut times = Vec::new();
    for _ in 0..args.reps {
        let t = Instant::now();
        for _ in 0..steps {
            engine.step(&lattice, &params, &mut state, &[], &[], None)?;
        }
        engine.finish()?;
        times.push(t.elapsed().as_secs_f64());
    }
    // A blow-up would make the figure meaningless: check the state once at the end.
    engine.sync(&mut state)?;
    let med = median(&times);
    let rate = (lattice.len() * steps) as f64 / med;
    let r = StepBench {
        bench: "step",
        engine: engine.describe(),
        n,
        particles: lattice.len(),
        steps,
        particle_steps_per_s: rate,
        implied_gb_per_s: rate * GPU_BYTES_PER_PARTICLE_STEP as f64 / 1e9,
        times_s: times,
        median_s: med,
        state_bytes_per_particle: State::bytes_per_particle(),
    };
    if args.json {
        say!("{}", serde_json::to_string(&r)?);
    } else {
        say!(
            "step  {}³ = {} particles on {}: {:.1} M particle-steps/s (median of {} × {} steps, {:.3} ms/step; {:.1} GB/s at the GPU model's {} B/particle-step)",
            r.n,
            r.particles,
            r.engine,
            r.particle_steps_per_s / 1e6,
            args.reps,
            steps,
            1e3 * med / steps as f64,
            r.implied_gb_per_s,
            GPU_BYTES_PER_PARTICLE_STEP,
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Serialize)]
struct ContactBench {
    bench: &'static str,
    engine: String,
    n: usize,
    particles: usize,
    /// Particles that can touch (outer layers and cut faces).
    candidates: usize,
    steps: usize,
    step_ms: f64,
    with_contacts_ms: f64,
    contacts_ms: f64,
    /// The contacts' cost over the step's without them.
    contacts_over_step: f64,
}

/// The contacts of a falling n³ box cut in two by [`bench_blade`]: the step with and
/// without them, alternating repetitions from the same state, medians.
fn bench_contacts(args: &BenchArgs, n: usize, steps: usize, engine: &mut dyn Engine) -> CliResult {
    // The peers' grid and step, with a material (rigid, ρ = 1000 kg/m³) whose box holds
    // its shape under its weight, falling at 1 m/s in a room it does not touch.
    let lattice = Lattice::new([n; 3], PEER_SPACING, Vec3::ZERO);
    let mut params = sectio_core::bench::peer_params(n);
    let mass = 1000.0 * PEER_SPACING.powi(3);
    params.material = sectio_core::MaterialPreset::Rigid.material(PEER_SPACING, mass);
    params.interior_mass = mass;
    let reach = 2.0 * lattice.size().max_element() + 1.0;
    params.world.room = sectio_core::Room {
        min: Vec3::splat(-reach),
        max: Vec3::splat(reach),
    };
    params.contacts = sectio_core::Contacts::default();
    let mut state = State::at_rest(&lattice, mass);
    for i in 0..state.len() {
        state.vel.set(i, Vec3::new(0.0, -1.0, 0.0));
    }
    engine.upload(&state)?;
    let mut blade = bench_blade(&lattice);
    let mut sides = SideLabels::default();
    let total = lattice.size().y + 2.0 * PEER_SPACING;
    while blade.travel() < total {
        let (from, to) = blade.advance(blade.ds());
        let mv = BladeMove {
            blade: &blade,
            from,
            to,
        };
        engine.cut(&lattice, &mut state, mv, &mut sides, CutAlgorithm::Swept)?;
    }
    engine.sync(&mut state)?;
    PieceTracker::new(&lattice, &mut state);
    let candidates = sectio_core::Candidates::of_state(&lattice, &params, &state);
    // The halves part as they fall: a few steps first, so that the lists exist.
    for _ in 0..5 {
        engine.step(&lattice, &params, &mut state, &[], &[], Some(&candidates))?;
    }
    engine.sync(&mut state)?;
    let start = state.clone();
    let (mut plain, mut with) = (Vec::new(), Vec::new());
    for _ in 0..args.reps {
        for touching in [None, Some(&candidates)] {
            let mut s = start.clone();
            engine.upload(&s)?;
            engine.step(&lattice, &params, &mut s, &[], &[], touching)?;
            engine.finish()?;
            let t = Instant::now();
            for _ in 0..steps {
                engine.step(&lattice, &params, &mut s, &[], &[], touching)?;
            }
            engine.finish()?;
            let ms = 1e3 * t.elapsed().as_secs_f64() / steps as f64;
            engine.sync(&mut s)?;
            if touching.is_some() {
                &mut with
            } else {
                &mut plain
            }
            .push(ms);
        }
    }
    let (step_ms, with_ms) = (median(&plain), median(&with));
    let r = ContactBench {
        bench: "contacts",
        engine: engine.describe(),
        n,
        particles: lattice.len(),
        candidates: candidates.len(),
        steps,
        step_ms,
        with_contacts_ms: with_ms,
        contacts_ms: with_ms - step_ms,
        contacts_over_step: (with_ms - step_ms) / step_ms,
    };
    if args.json {
        say!("{}", serde_json::to_string(&r)?);
    } else {
        say!(
            "contacts  {}³ = {} particles cut in two and falling, {} can touch, on {}: step {:.3} ms, with contacts {:.3} ms: contacts cost {:.3} ms = {:.2} of the step (medians of {} × {} steps)",
            r.n,
            r.particles,
            r.candidates,
            r.engine,
            r.step_ms,
            r.with_contacts_ms,
            r.contacts_ms,
            r.contacts_over_step,
            args.reps,
            steps
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// A vertical blade through the middle of the lattice (off the grid planes), its edge
/// across the whole depth, starting above the top and cutting down through everything.
#[derive(Serialize)]
struct SurfaceBench {
    bench: &'static str,
    engine: String,
    n: usize,
    particles: usize,
    /// The surface of the uncut box, from nothing.
    build_ms: f64,
    /// Remaking it after one blade move of a cut through the box (median, max).
    update_median_ms: f64,
    update_max_ms: f64,
    blade_moves: usize,
    /// Copying the positions into the bytes the renderer uploads each frame.
    positions_copy_ms: f64,
    update_over_copy: f64,
    /// Evaluating every vertex and normal on the CPU (what an export does; the viewer
    /// does it on the GPU).
    evaluate_ms: f64,
    triangles: usize,
    vertices: usize,
}

fn bench_surface(args: &BenchArgs, n: usize, engine: &mut dyn Engine) -> CliResult {
    use sectio_core::surface::{Crossings, SurfaceBuilder};
    let lattice = Lattice::new([n; 3], PEER_SPACING, Vec3::ZERO);
    let mut state = State::uniform(&lattice, 1.0);
    engine.upload(&state)?;
    let mut crossings = Crossings::default();
    let mut builds = Vec::new();
    let mut builder = SurfaceBuilder::new();
    for _ in 0..args.reps {
        builder = SurfaceBuilder::new();
        let t = Instant::now();
        builder.update(&lattice, &state.alive, &crossings);
        builds.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mut copies = Vec::new();
    for _ in 0..args.reps.max(5) {
        let t = Instant::now();
        let bytes = sectio_gpu::vec3s_bytes(&state.pos);
        copies.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(bytes);
    }
    let mut blade = bench_blade(&lattice);
    let mut sides = SideLabels::default();
    let total = lattice.size().y + 2.0 * PEER_SPACING;
    let mut updates = Vec::new();
    while blade.travel() < total {
        let (from, to) = blade.advance(blade.ds());
        let mv = BladeMove {
            blade: &blade,
            from,
            to,
        };
        let r = engine.cut(&lattice, &mut state, mv, &mut sides, CutAlgorithm::Swept)?;
        crossings.record(&lattice, &r);
        let t = Instant::now();
        builder.update(&lattice, &state.alive, &crossings);
        updates.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mesh = builder.mesh();
    let mut evals = Vec::new();
    for _ in 0..args.reps {
        let t = Instant::now();
        let at = mesh.positions(&state.pos);
        std::hint::black_box(mesh.normals(&at));
        evals.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let r = SurfaceBench {
        bench: "surface",
        engine: engine.describe(),
        n,
        particles: lattice.len(),
        build_ms: median(&builds),
        update_median_ms: median(&updates),
        update_max_ms: updates.iter().copied().fold(0.0, f64::max),
        blade_moves: updates.len(),
        positions_copy_ms: median(&copies),
        update_over_copy: median(&updates) / median(&copies),
        evaluate_ms: median(&evals),
        triangles: mesh.triangles.len(),
        vertices: mesh.vertex_terms.len(),
    };
    if args.json {
        say!("{}", serde_json::to_string(&r)?);
    } else {
        say!(
            "surface {}³ = {} particles on {}: built in {:.1} ms; after each of {} blade moves remade in {:.2} ms (max {:.2}); copying the positions for upload {:.2} ms: remaking / copying = {:.2}×; evaluating {} vertices and normals for {} triangles on the CPU {:.2} ms",
            r.n,
            r.particles,
            r.engine,
            r.build_ms,
            r.blade_moves,
            r.update_median_ms,
            r.update_max_ms,
            r.positions_copy_ms,
            r.update_over_copy,
            r.vertices,
            r.triangles,
            r.evaluate_ms
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Serialize)]
struct ShapeBench {
    bench: &'static str,
    engine: String,
    n: usize,
    triangles: usize,
    grid: [usize; 3],
    particles: usize,
    voxelise_ms: Vec<f64>,
    voxelise_median_ms: f64,
    /// Threads that voxelised (the process's pool: `--threads`, else one per core).
    voxelise_threads: usize,
    steps: usize,
    /// Particle-steps per second counting only the particles present.
    box_particle_steps_per_s: f64,
    shape_particle_steps_per_s: f64,
    /// The shape's cost per present particle over the box's.
    shape_over_box: f64,
}

/// Voxelising a UV sphere of about `--triangles` triangles that fills an n³ grid, and
/// the step on it (the peers' springs, masses by cell shares) against the step on an n³
/// box, per present particle, alternating repetitions.
fn bench_shapes(args: &BenchArgs, n: usize, steps: usize, engine: &mut dyn Engine) -> CliResult {
    use sectio_core::shape::Shape;
    use sectio_core::shape::mesh::TriMesh;
    use std::sync::Arc;
    let p = f64::from(PEER_SPACING);
    let radius = 0.5 * (n as f64 - 2.5) * p;
    let side = ((args.triangles as f64 / 2.0).sqrt().round() as usize).max(4);
    let centre = glam::DVec3::splat(radius + 0.5 * p);
    let mesh = TriMesh::uv_sphere(centre, radius, side + 2, side);
    let mut voxelise = Vec::new();
    let mut shape = None;
    for _ in 0..args.reps {
        let t = Instant::now();
        shape = Some(Shape::of_mesh(&mesh, p));
        voxelise.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let shape = Arc::new(shape.ok_or("--reps must be at least 1")?);
    let mut sphere = Lattice::new(shape.dims, PEER_SPACING, shape.origin);
    sphere.set_shape(0, shape.clone());
    let cube = Lattice::new([n; 3], PEER_SPACING, Vec3::ZERO);
    let params = peer_params(n);
    let mut states = [State::at_rest(&cube, 1.0), State::at_rest(&sphere, 1.0)];
    let lattices = [&cube, &sphere];
    let mut times = [Vec::new(), Vec::new()];
    for _ in 0..args.reps {
        for k in 0..2 {
            engine.upload(&states[k])?;
            for _ in 0..3 {
                engine.step(lattices[k], &params, &mut states[k], &[], &[], None)?;
            }
            engine.finish()?;
            let t = Instant::now();
            for _ in 0..steps {
                engine.step(lattices[k], &params, &mut states[k], &[], &[], None)?;
            }
            engine.finish()?;
            times[k].push(t.elapsed().as_secs_f64());
            engine.sync(&mut states[k])?;
        }
    }
    let rate = |k: usize| (lattices[k].present() * steps) as f64 / median(&times[k]);
    let r = ShapeBench {
        bench: "shapes",
        engine: engine.describe(),
        n,
        triangles: mesh.triangles.len(),
        grid: shape.dims,
        particles: sphere.present(),
        voxelise_median_ms: median(&voxelise),
        voxelise_threads: rayon::current_num_threads(),
        voxelise_ms: voxelise,
        steps,
        box_particle_steps_per_s: rate(0),
        shape_particle_steps_per_s: rate(1),
        shape_over_box: rate(0) / rate(1),
    };
    if args.json {
        say!("{}", serde_json::to_string(&r)?);
    } else {
        say!(
            "shapes  a sphere of {} triangles voxelised into {} × {} × {} = {} places, {} particles: {:.0} ms (median of {}, {} thread(s)); step on {}: box {:.1}, sphere {:.1} M particle-steps/s per present particle: the sphere costs {:.2}× the box per particle",
            r.triangles,
            r.grid[0],
            r.grid[1],
            r.grid[2],
            r.grid.iter().product::<usize>(),
            r.particles,
            r.voxelise_median_ms,
            args.reps,
            r.voxelise_threads,
            r.engine,
            r.box_particle_steps_per_s / 1e6,
            r.shape_particle_steps_per_s / 1e6,
            r.shape_over_box
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn bench_blade(lattice: &Lattice) -> Blade {
    let ext = lattice.size();
    let p = PEER_SPACING;
    let x = 0.5 * ext.x + 0.37 * p;
    let a = Vec3::new(x, ext.y + p, -0.05 * ext.z);
    let b = Vec3::new(x, ext.y + p, 1.05 * ext.z);
    // Width 2p and Δs = p/2 as in the shipped scenes (w = 2p, Δs = p/4 there).
    match Blade::new(a, b, a + Vec3::Y, 2.0 * p, 0.5 * p) {
        Ok(blade) => blade,
        Err(e) => unreachable!("the bench blade is valid: {e}"),
    }
}

fn bench_cut(args: &BenchArgs, n: usize, engine: &mut dyn Engine) -> CliResult {
    let lattice = Lattice::new([n; 3], PEER_SPACING, Vec3::ZERO);
    // The peers' model: masses and springs alike everywhere (the cut does not read them).
    let fresh = State::uniform(&lattice, 1.0);
    let template = bench_blade(&lattice);
    let total = lattice.size().y + 2.0 * PEER_SPACING;
    let mut results = Vec::new();
    let mut last = fresh.clone();
    for alg in CutAlgorithm::ALL {
        let mut state = fresh.clone();
        engine.upload(&state)?;
        let mut tracker = PieceTracker::new(&lattice, &mut state);
        let mut blade = template;
        let mut sides = SideLabels::default();
        let (mut times, mut piece_times) = (Vec::new(), Vec::new());
        let (mut cut_total, mut analysed) = (0u64, 0u64);
        while blade.travel() < total {
            let ds = blade.ds();
            let t = Instant::now();
            let (from, to) = blade.advance(ds);
            let mv = BladeMove {
                blade: &blade,
                from,
                to,
            };
            let r = engine.cut(&lattice, &mut state, mv, &mut sides, alg)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            tracker.after_cut(&lattice, &mut state, &r.broken);
            piece_times.push(t.elapsed().as_secs_f64() * 1e3);
            cut_total += r.springs_cut;
            analysed += r.particles_analysed;
        }
        results.push(CutBench {
            algorithm: alg.name(),
            blade_moves: times.len(),
            median_ms: median(&times),
            mean_ms: times.iter().sum::<f64>() / times.len() as f64,
            max_ms: times.iter().copied().fold(0.0, f64::max),
            springs_cut: cut_total,
            mean_particles_analysed: analysed as f64 / times.len() as f64,
            pieces_median_ms: median(&piece_times),
            pieces_max_ms: piece_times.iter().copied().fold(0.0, f64::max),
            pieces: tracker.count(),
        });
        last = state;
    }
    let obstacle = bench_obstacle(args, &lattice, &fresh, &template, engine)?;
    let mut recount = Vec::new();
    for _ in 0..3 {
        let mut state = last.clone();
        let t = Instant::now();
        PieceTracker::new(&lattice, &mut state);
        recount.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let r = CutBenchAll {
        bench: "cut",
        engine: engine.describe(),
        n,
        particles: lattice.len(),
        brute_over_bounding_volume: results[0].median_ms / results[1].median_ms,
        brute_over_swept: results[0].median_ms / results[2].median_ms,
        algorithms: results,
        recount_ms: median(&recount),
        obstacle,
    };
    if args.json {
        say!("{}", serde_json::to_string(&r)?);
    } else {
        say!(
            "cut   {}³ = {} particles on {}, one blade move (median / mean / max):",
            r.n,
            r.particles,
            r.engine
        );
        for a in &r.algorithms {
            say!(
                "  {:<16} {:>8.3} / {:>8.3} / {:>8.3} ms   {} springs cut in {} blade moves, {:.0} particles analysed per move ({:.2} %)",
                a.algorithm,
                a.median_ms,
                a.mean_ms,
                a.max_ms,
                a.springs_cut,
                a.blade_moves,
                a.mean_particles_analysed,
                100.0 * a.mean_particles_analysed / r.particles as f64
            );
            say!(
                "  {:<16} pieces followed after each move: median {:.3} ms, max {:.1} ms; {} pieces",
                "",
                a.pieces_median_ms,
                a.pieces_max_ms,
                a.pieces
            );
        }
        say!(
            "  brute / bounding-volume = {:.1}×, brute / swept = {:.1}×; recounting the pieces from scratch: {:.1} ms",
            r.brute_over_bounding_volume,
            r.brute_over_swept,
            r.recount_ms
        );
        let o = &r.obstacle;
        say!(
            "  blade as an obstacle, stopped halfway ({} particles passed): step {:.3} ms, with the obstacle {:.3} ms: {:+.3} ms per step ({:+.1} %)",
            o.passed,
            o.step_ms,
            o.step_with_obstacle_ms,
            o.obstacle_ms,
            100.0 * o.obstacle_ms / o.step_ms
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The step with and without the blade holding the material back, the blade stopped
/// halfway down through the lattice (medians over `reps` runs of `steps` steps, both in
/// the same run, alternating).
fn bench_obstacle(
    args: &BenchArgs,
    lattice: &Lattice,
    fresh: &State,
    template: &Blade,
    engine: &mut dyn Engine,
) -> Result<ObstacleBench, Box<dyn std::error::Error + Send + Sync>> {
    let params = peer_params(lattice.dims[0]);
    let mut state = fresh.clone();
    engine.upload(&state)?;
    let mut blade = *template;
    let mut sides = SideLabels::default();
    let half = 0.5 * (lattice.size().y + 2.0 * PEER_SPACING);
    while blade.travel() < half {
        let (from, to) = blade.advance(blade.ds());
        let mv = BladeMove {
            blade: &blade,
            from,
            to,
        };
        engine.cut(lattice, &mut state, mv, &mut sides, CutAlgorithm::Swept)?;
    }
    let held = [Obstacle {
        blade,
        sides: &sides,
        contact: BladeContact::default(),
        room: params.world.room,
    }];
    let steps = args.steps.unwrap_or(10);
    let (mut plain, mut with) = (Vec::new(), Vec::new());
    for _ in 0..args.reps {
        for (obstacles, times) in [(&held[..0], &mut plain), (&held[..], &mut with)] {
            let t = Instant::now();
            for _ in 0..steps {
                engine.step(lattice, &params, &mut state, &[], obstacles, None)?;
            }
            engine.finish()?;
            times.push(1e3 * t.elapsed().as_secs_f64() / steps as f64);
        }
    }
    engine.sync(&mut state)?;
    let (step_ms, step_with_obstacle_ms) = (median(&plain), median(&with));
    Ok(ObstacleBench {
        passed: sides.labelled(),
        step_ms,
        step_with_obstacle_ms,
        obstacle_ms: step_with_obstacle_ms - step_ms,
    })
}

#[derive(Serialize)]
struct RenderBench {
    bench: &'static str,
    engine: String,
    n: usize,
    particles: usize,
    width: u32,
    height: u32,
    frames: usize,
    times_s: Vec<f64>,
    frames_per_s: f64,
}

/// Frames/s of simulating and drawing: each frame is one simulation step and one frame of
/// the viewer's renderer (surface, room) into an offscreen target, waited for. With the
/// GPU backend the engine and the renderer share the device and the frame is drawn from
/// the engine's buffer; with the CPU backend the positions are uploaded every frame.
fn bench_render(args: &BenchArgs, n: usize, size: [u32; 2], backend: Backend) -> CliResult {
    use sectio_render::{Camera, Layers, Painter, Positions};
    let (device, queue, info) = sectio_render::offscreen_device_and_adapter()?;
    let engine = sectio_gpu::engine_on_device(backend, &device, &queue, info)?;
    let feed = engine.as_ref().map(sectio_gpu::GpuEngine::position_feed);
    let (lattice, params, state) = peer_setup(n, 0);
    let mut sim = sectio_core::sim::Simulation::new(
        lattice.clone(),
        params,
        state,
        Vec::new(),
        Vec::new(),
        CutAlgorithm::Swept,
        args.threads,
    )?;
    sectio_gpu::install_engine(&mut sim, engine)?;
    let mut painter = Painter::new(&device, &queue);
    let camera = Camera::framing_lattice(&lattice);
    let mut frame = |sim: &mut sectio_core::sim::Simulation| -> CliResult {
        sim.step()?;
        let gpu = feed.as_ref().and_then(sectio_gpu::PositionFeed::current);
        if gpu.is_none() {
            // As the viewer does: the engine may hold the positions (a packed shape).
            sim.sync()?;
        }
        let positions = match &gpu {
            Some(b) => Positions::Device(b),
            None => Positions::Cpu(&sim.state.pos),
        };
        let scene = crate::pictures::scene_of(sim, positions);
        painter.draw(scene, &camera, size, Layers::default());
        sim.engine_finish()?;
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| format!("waiting for the GPU: {e}"))?;
        Ok(ExitCode::SUCCESS)
    };
    for _ in 0..3 {
        frame(&mut sim)?;
    }
    let mut times = Vec::new();
    for _ in 0..args.reps {
        let t = Instant::now();
        for _ in 0..args.frames {
            frame(&mut sim)?;
        }
        times.push(t.elapsed().as_secs_f64());
    }
    let r = RenderBench {
        bench: "render",
        engine: sim.engine_description(),
        n,
        particles: lattice.len(),
        width: size[0],
        height: size[1],
        frames: args.frames,
        frames_per_s: args.frames as f64 / median(&times),
        times_s: times,
    };
    if args.json {
        say!("{}", serde_json::to_string(&r)?);
    } else {
        say!(
            "render {}³ = {} particles at {}×{} on {}: {:.1} frames/s, one simulation step per frame (median of {} × {} frames)",
            r.n,
            r.particles,
            r.width,
            r.height,
            r.engine,
            r.frames_per_s,
            args.reps,
            args.frames
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Serialize)]
struct RealtimeBench {
    bench: &'static str,
    scene: String,
    integrator: String,
    engine: String,
    particles: usize,
    spacing_m: f32,
    dt_s: f32,
    /// The large-step solver's sweeps per integration; null for an explicit integrator.
    iterations: Option<u32>,
    steps: u64,
    simulated_s: f64,
    wall_s: f64,
    /// Simulated seconds per wall second (1: real time).
    realtime_factor: f64,
    steps_per_s: f64,
}

/// The scene's TOML with every object's spacing scaled by `factor` (sizes rounded to
/// whole cells, at least one) and the solver set to `integrator` at its real-time step.
fn scaled_scene(text: &str, factor: f64, integrator: Integrator) -> Result<String, String> {
    let mut doc: toml::Table = text.parse().map_err(|e| format!("{e}"))?;
    let scale = |object: &mut toml::Table| {
        let Some(step) = object.get("step").and_then(toml::Value::as_float) else {
            return;
        };
        let p = step * factor;
        object.insert("step".into(), toml::Value::Float(p));
        if let Some(size) = object.get_mut("size").and_then(toml::Value::as_array_mut) {
            for v in size.iter_mut() {
                if let Some(l) = v.as_float() {
                    *v = toml::Value::Float((l / p).round().max(1.0) * p);
                }
            }
        }
    };
    if factor != 1.0 {
        if let Some(o) = doc.get_mut("object").and_then(toml::Value::as_table_mut) {
            scale(o);
        }
        if let Some(list) = doc.get_mut("objects").and_then(toml::Value::as_array_mut) {
            for o in list.iter_mut().filter_map(toml::Value::as_table_mut) {
                scale(o);
            }
        }
    }
    let solver = doc
        .entry("solver")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .ok_or("solver is not a table")?;
    solver.insert(
        "integrator".into(),
        toml::Value::String(integrator.name().into()),
    );
    solver.insert("dt".into(), toml::Value::String("auto".into()));
    toml::to_string(&doc).map_err(|e| e.to_string())
}

/// The spacing factor that brings the scene's `own` particles nearest to `target`: the
/// cube root of their ratio, corrected twice for the sizes' rounding to whole cells.
fn spacing_factor_for(
    text: &str,
    path: &std::path::Path,
    name: &str,
    own: usize,
    target: usize,
) -> Result<f64, Box<dyn std::error::Error + Send + Sync>> {
    let mut factor = (own as f64 / target as f64).cbrt();
    for _ in 0..2 {
        let scene = Scene::parse(
            &scaled_scene(text, factor, Integrator::SymplecticEuler)?,
            path,
            name,
        )
        .map_err(|e| {
            format!(
                "{} scaled toward {target} particles (spacing × {factor:.3}): {e} (the line and column are those of the text the bench rewrote, not of the file: the objects keep their origins, so a coarser spacing can bring them within the contact distance; try a larger count)",
                path.display()
            )
        })?;
        let got = scene.lattice.present();
        factor *= (got as f64 / target as f64).cbrt();
    }
    Ok(factor)
}

/// `sectio bench --realtime SCENE`: the real-time factor of the whole loop.
fn bench_realtime(args: &BenchArgs, path: &std::path::Path, backend: Backend) -> CliResult {
    if !(args.seconds > 0.0 && args.seconds <= 3600.0) {
        return Err(format!("--seconds {}: allowed > 0 and <= 3600", args.seconds).into());
    }
    let integrators = args
        .integrators
        .iter()
        .map(|name| {
            Integrator::from_name(name).ok_or_else(|| {
                format!(
                    "--integrators: \"{name}\" is not an integrator: allowed {:?}",
                    Integrator::NAMES
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let name = path
        .file_stem()
        .map_or("scene".into(), |s| s.to_string_lossy().into_owned());
    let base = Scene::parse(&text, path, &name)?;
    let own = base.lattice.present();
    let counts: Vec<Option<usize>> = if args.particles.is_empty() {
        vec![None]
    } else {
        args.particles.iter().map(|&n| Some(n)).collect()
    };
    for count in counts {
        if let Some(n) = count
            && !(1..=50_000_000).contains(&n)
        {
            return Err(format!("--particles {n}: allowed 1 to 50000000").into());
        }
        let factor = match count {
            None => 1.0,
            Some(n) => spacing_factor_for(&text, path, &name, own, n)?,
        };
        for &integrator in &integrators {
            let scaled = scaled_scene(&text, factor, integrator)?;
            let mut scene = Scene::parse(&scaled, path, &name).map_err(|e| {
                format!(
                    "{} {} under {}: {e} (the line and column are those of the text the bench rewrote, not of the file)",
                    path.display(),
                    count.map_or("at its own size".into(), |n| format!("scaled to {n} particles")),
                    integrator.name()
                )
            })?;
            // The blade at the scene's own speed in simulated time, whatever the step.
            scene.actions = base.actions_at_speed();
            crate::run::check_memory(&scene)?;
            let mut sim = scene.simulation(args.threads)?;
            sectio_gpu::install_engine(&mut sim, sectio_gpu::engine_for(backend)?)?;
            let row = realtime_run(args, &name, &mut sim)?;
            if args.json {
                say!("{}", serde_json::to_string(&row)?);
            } else {
                say!(
                    "realtime {}: {} particles (p = {:.4} m), {} on {}, dt = {:.3e} s{}: {} steps, {:.3} s simulated in {:.3} s: {:.3}× real time ({:.1} steps/s)",
                    row.scene,
                    row.particles,
                    row.spacing_m,
                    row.integrator,
                    row.engine,
                    row.dt_s,
                    row.iterations
                        .map_or(String::new(), |n| format!(", {n} sweeps")),
                    row.steps,
                    row.simulated_s,
                    row.wall_s,
                    row.realtime_factor,
                    row.steps_per_s
                );
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `args.seconds` of `sim` as the viewer runs it: every step with the scene's actions,
/// and the positions made current once per 1/60 s of simulated time (a frame).
fn realtime_run(
    args: &BenchArgs,
    name: &str,
    sim: &mut sectio_core::sim::Simulation,
) -> Result<RealtimeBench, sectio_core::engine::EngineError> {
    const FRAME: f64 = 1.0 / 60.0;
    let dt = sim.params.solver.dt;
    let steps = (args.seconds / f64::from(dt)).ceil().max(1.0) as u64;
    let start = Instant::now();
    let (t0, mut next_frame) = (sim.state.time, sim.state.time + FRAME);
    for _ in 0..steps {
        sim.step()?;
        if sim.state.time >= next_frame {
            sim.sync()?;
            next_frame += FRAME;
        }
    }
    sim.sync()?;
    let wall = start.elapsed().as_secs_f64();
    // A stroke the step could not hold at this dt (too many blade moves a step) did not
    // run: say so rather than time a run without its cut.
    for e in &sim.action_errors {
        crate::tell!("warning: {name}: {e}");
    }
    let simulated = sim.state.time - t0;
    Ok(RealtimeBench {
        bench: "realtime",
        scene: name.to_string(),
        integrator: sim.params.solver.integrator.name().to_string(),
        engine: sim.engine_description(),
        particles: sim.lattice.present(),
        spacing_m: sim.lattice.largest_spacing(),
        dt_s: dt,
        iterations: (!sim.params.solver.integrator.is_explicit())
            .then_some(sim.params.solver.iterations),
        steps,
        simulated_s: simulated,
        wall_s: wall,
        realtime_factor: simulated / wall,
        steps_per_s: steps as f64 / wall,
    })
}
