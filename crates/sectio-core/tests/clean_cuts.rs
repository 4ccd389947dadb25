//! Clean cuts on moving, deforming bodies (issue 12), seeded and reproducible: random
//! strokes through the paper's soft and very soft boxes, started at rest, while falling,
//! after settling and while dragged, through and partial; the blade as an obstacle, held
//! still inside a body and with the body pushed against it.
//!
//! `cargo test -p sectio-core --test clean_cuts -- --nocapture` prints the suite's tally
//! (the README quotes it). `SECTIO_CUT_CASES` sets the number of random strokes (200).

use glam::Vec3;
use sectio_core::bench::SplitMix64;
use sectio_core::blade::Blade;
use sectio_core::scene::Scene;
use sectio_core::sim::{NamedBlade, Simulation, Stroke};
use sectio_core::step::ExternalForce;

/// The paper's box on the floor of its room, with a material preset and `extra` lines.
fn paper_box(preset: &str, origin_y: f32) -> Scene {
    let text = format!(
        "[object]\nsize = [0.25, 0.4, 0.2]\nstep = 0.025\norigin = [-0.125, {origin_y}, -0.1]\n[material]\npreset = \"{preset}\"\n[world]\nroom = {{ min = [-0.5, 0.0, -0.5], max = [0.5, 1.2, 0.5] }}\n[solver]\ndt = \"auto\"\n"
    );
    Scene::parse(&text, std::path::Path::new("clean.toml"), "clean")
        .unwrap_or_else(|e| panic!("{e}"))
}

/// When the stroke starts and what the body is doing.
#[derive(Clone, Copy, Debug)]
enum Moment {
    AtRest,
    Falling,
    Settled,
    Dragged,
}

/// One random stroke: an edge 2 m long (longer than the room's diagonal, so that it spans
/// the body however far a very soft one spreads on the floor), horizontal in a random
/// direction through a point
/// near the body's axis, the blade tilted sideways by up to ±0.6 rad, cutting down from
/// above the body, through it or to a random depth.
#[derive(Clone, Copy, Debug)]
struct Stroke1 {
    angle: f32,
    tilt: f32,
    offset: Vec3,
    through: bool,
    depth: f32,
}

impl Stroke1 {
    fn random(rng: &mut SplitMix64) -> Self {
        Stroke1 {
            angle: rng.uniform(0.0, std::f32::consts::PI),
            tilt: rng.uniform(-0.6, 0.6),
            offset: Vec3::new(rng.uniform(-0.04, 0.04), 0.0, rng.uniform(-0.04, 0.04)),
            through: !rng.next_u64().is_multiple_of(4),
            depth: rng.uniform(0.08, 0.3),
        }
    }

    /// The blade over a body whose top centre is `top`.
    fn blade(&self, top: Vec3) -> Blade {
        let u = Vec3::new(self.angle.cos(), 0.0, self.angle.sin());
        let side = Vec3::Y.cross(u).normalize();
        // D up and tilted about the edge.
        let d = Vec3::Y * self.tilt.cos() + side * self.tilt.sin();
        let centre = top + self.offset + Vec3::Y * 0.05;
        let a = centre - u;
        let b = centre + u;
        Blade::new(a, b, a + d * 0.3, 0.05, 0.005).expect("valid blade")
    }
}

/// Piece sizes, largest first.
fn piece_sizes(sim: &Simulation) -> Vec<u64> {
    sim.pieces().iter().map(|p| p.particles).collect()
}

/// Run the stroke on a simulation until it ends (through: until the blade has passed
/// every particle), then 0.1 s more; the blade moves Δs = 5 mm every 5 steps.
fn cut(sim: &mut Simulation, s: &Stroke1, drag: bool) {
    let top = {
        let (lo, hi) = sim.state.pos.bounds().expect("particles");
        Vec3::new((lo.x + hi.x) * 0.5, hi.y, (lo.z + hi.z) * 0.5)
    };
    sim.blades = vec![NamedBlade::new("knife", s.blade(top))];
    let stroke = if s.through {
        Stroke::cut_through(0)
    } else {
        Stroke::cut(0, 0.05 + s.depth)
    };
    sim.start_stroke(stroke.every(5)).expect("blade 0");
    if drag {
        // Pull one top corner sideways, as the grab tool does.
        let n = sim.state.len();
        let m = sim.state.mass()[n - 1];
        let target = sim.state.pos.get(n - 1) + Vec3::new(0.15, 0.05, 0.1);
        sim.external = vec![ExternalForce::pull(
            (n - 1) as u32,
            target,
            400.0 * m,
            2.0 * m,
        )];
    }
    let mut steps = 0;
    while sim.stroke(0).is_some() {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        steps += 1;
        assert!(steps < 20_000, "the stroke never ended: {s:?}");
    }
    for _ in 0..(0.1 / f64::from(sim.params.solver.dt)) as usize {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
    }
}

/// The same stroke on the body's rest shape, with nothing moving: what pieces the
/// geometry itself gives.
fn at_rest(preset: &str, s: &Stroke1, top: Vec3) -> Vec<u64> {
    let scene = paper_box(preset, 0.0);
    let mut sim = scene.simulation(Some(1)).expect("pool");
    sim.params.world.gravity = Vec3::ZERO;
    let bottom = top - Vec3::Y * 0.4;
    let _ = bottom;
    cut(&mut sim, s, false);
    piece_sizes(&sim)
}

#[test]
fn random_strokes_on_soft_bodies_leave_no_debris() {
    let cases: usize = std::env::var("SECTIO_CUT_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let mut rng = SplitMix64(2026);
    let moments = [
        Moment::AtRest,
        Moment::Falling,
        Moment::Settled,
        Moment::Dragged,
    ];
    // The settled bodies, once per material: 1 s on the floor.
    let settled: Vec<(&str, Simulation)> = ["soft", "very-soft"]
        .into_iter()
        .map(|preset| {
            let mut sim = paper_box(preset, 0.0).simulation(Some(2)).expect("pool");
            for _ in 0..(1.0 / f64::from(sim.params.solver.dt)) as usize {
                sim.step().unwrap_or_else(|e| panic!("{e}"));
            }
            (preset, sim)
        })
        .collect();
    let (mut through, mut split, mut partial, mut smallest) = (0, 0, 0, u64::MAX);
    for case in 0..cases {
        let (preset, settled_sim) = &settled[case % 2];
        let moment = moments[(case / 2) % 4];
        let stroke = Stroke1::random(&mut rng);
        let mut sim = match moment {
            Moment::AtRest | Moment::Dragged => {
                paper_box(preset, 0.0).simulation(Some(2)).expect("pool")
            }
            Moment::Falling => paper_box(preset, 0.5).simulation(Some(2)).expect("pool"),
            Moment::Settled => {
                let mut sim = paper_box(preset, 0.0).simulation(Some(2)).expect("pool");
                sim.state = settled_sim.state.clone();
                sim.state_changed().expect("state");
                sim
            }
        };
        if let Moment::Falling = moment {
            // Let it fall a little before the blade comes.
            for _ in 0..(0.1 / f64::from(sim.params.solver.dt)) as usize {
                sim.step().unwrap_or_else(|e| panic!("{e}"));
            }
        }
        cut(&mut sim, &stroke, matches!(moment, Moment::Dragged));
        let sizes = piece_sizes(&sim);
        let label = format!("case {case}: {preset}, {moment:?}, {stroke:?}: pieces {sizes:?}");
        // A through-cut that went through the body's bulk (each side of its plane holds
        // at least a quarter of the particles it passed; a tilted plane through a body
        // that falls, lands and slumps meanwhile can also just clip its surface, or pass
        // beside it) leaves exactly two pieces.
        let sides = sim.side_labels(0).map_or(&[][..], |s| s.sides());
        let count = |side: i8| sides.iter().filter(|&&s| s == side).count();
        let passed = count(1) + count(-1);
        let spans = 4 * count(1).min(count(-1)) >= passed && passed > 0;
        if stroke.through {
            through += 1;
            if spans {
                split += 1;
                assert_eq!(sizes.len(), 2, "{label}");
            }
        } else {
            partial += 1;
        }
        let small = *sizes.last().expect("a piece");
        smallest = smallest.min(small);
        if small < 8 {
            let rest = at_rest(preset, &stroke, Vec3::new(0.0, 0.4, 0.0));
            assert!(
                rest.contains(&small),
                "{label}: a piece of {small} particles the rest shape does not have ({rest:?})"
            );
        }
    }
    println!(
        "clean cuts: {cases} random strokes ({through} through, {split} of them through the body's bulk, {partial} partial) on soft and very-soft, at rest, falling, settled and dragged: every through-cut of the bulk two pieces, smallest piece {smallest} particles"
    );
}

/// Whether any particle the blade passed crossed its body to the wrong side between two
/// states (within rounding of the plane).
fn crossed(sim: &Simulation, before: &[Vec3]) -> Option<usize> {
    let blade = &sim.blades[0].blade;
    let sides = sim.side_labels(0)?;
    sides.passed().iter().map(|&i| i as usize).find(|&i| {
        let s = f32::from(sides.sides()[i]);
        let (f0, f1) = (blade.frame(before[i]), blade.frame(sim.state.pos.get(i)));
        if s * f1.z >= -1e-6 || s * f0.z < 0.0 {
            return false;
        }
        let t = f0.z / (f0.z - f1.z);
        let c = f0 + (f1 - f0) * t;
        c.x >= 0.0
            && c.x <= blade.length()
            && c.y <= blade.travel()
            && c.y >= blade.travel() - blade.width()
    })
}

/// A blade cuts halfway down into a settled box and stays there for 3 s, the box pushed
/// against it from each side in turn for the last 2 s. With the blade as an obstacle no particle
/// crosses the blade's body; without it (`obstacle = false`) the pushed material does.
#[test]
fn a_blade_inside_a_body_keeps_the_two_sides_apart() {
    for preset in ["rigid", "soft", "very-soft"] {
        for obstacle in [true, false] {
            let crossings = hold_and_push(preset, obstacle);
            println!("blade held inside {preset}, obstacle {obstacle}: {crossings} crossings");
            if obstacle {
                assert_eq!(crossings, 0, "{preset}: particles crossed the blade");
            } else {
                assert!(
                    crossings > 0,
                    "{preset}: the push should cross a blade that does not hold"
                );
            }
        }
    }
}

/// The steps at which some particle crossed the blade's body: the box settles for 1 s, the
/// blade cuts down to half its height and stays; from 2 s on the box is pushed toward the
/// blade from one side, from 3 s on from the other.
fn hold_and_push(preset: &str, obstacle: bool) -> usize {
    let mut sim = paper_box(preset, 0.0).simulation(Some(2)).expect("pool");
    let dt = f64::from(sim.params.solver.dt);
    for _ in 0..(1.0 / dt) as usize {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
    }
    let (lo, hi) = sim.state.pos.bounds().expect("particles");
    let top = Vec3::new((lo.x + hi.x) * 0.5, hi.y, (lo.z + hi.z) * 0.5);
    let stroke = Stroke1 {
        angle: 0.3,
        tilt: 0.2,
        offset: Vec3::ZERO,
        through: false,
        depth: 0.0,
    };
    let mut knife = NamedBlade::new("knife", stroke.blade(top));
    knife.contact.enabled = obstacle;
    sim.blades = vec![knife];
    let depth = 0.05 + 0.5 * (hi.y - lo.y);
    sim.start_stroke(Stroke::cut(0, depth).every(5))
        .expect("blade 0");
    let n = sim.state.len();
    let (mut held, mut crossings) = (0, 0);
    let steps = |t: f64| (t / dt) as usize;
    for k in 0..steps(3.0) {
        if k == steps(1.0) {
            sim.external = push_toward_plane(&sim, 1, 3.0);
        } else if k == steps(2.0) {
            sim.external = push_toward_plane(&sim, -1, 3.0);
        }
        let before: Vec<Vec3> = (0..n).map(|i| sim.state.pos.get(i)).collect();
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        crossings += usize::from(crossed(&sim, &before).is_some());
        held += usize::from(sim.stroke(0).is_none());
    }
    assert!(
        held > steps(2.0),
        "{preset}: the blade should have stopped inside"
    );
    assert_eq!(
        piece_sizes(&sim).len(),
        1,
        "{preset}: a partial cut is one piece"
    );
    crossings
}

/// Forces of `per_kg` N/kg on the particles labelled `side`, toward the blade's plane.
fn push_toward_plane(sim: &Simulation, side: i8, per_kg: f32) -> Vec<ExternalForce> {
    let n = sim.blades[0].blade.normal();
    let sides = sim.side_labels(0).expect("labels");
    (0..sim.state.len())
        .filter(|&i| sides.sides()[i] == side)
        .map(|i| {
            let f = -n * f32::from(side) * per_kg * sim.state.mass()[i];
            ExternalForce::constant(i as u32, f)
        })
        .collect()
}

/// No alive spring joins two particles that one stroke labelled on opposite sides, and no
/// piece is smaller than a cell.
fn clean(sim: &Simulation, what: &str) {
    for k in 0..sim.blades.len() {
        let Some(sides) = sim.side_labels(k) else {
            continue;
        };
        let s = sides.sides();
        for i in 0..sim.lattice.len() {
            for b in 0..sectio_core::lattice::BITS {
                if sim.state.alive[i] & (1 << b) != 0 {
                    let j = sim
                        .lattice
                        .neighbour(i, b)
                        .expect("alive springs have two ends");
                    assert!(
                        s[i] * s[j] >= 0,
                        "{what}: blade {k} left spring {i}-{j} across"
                    );
                }
            }
        }
    }
    let sizes = piece_sizes(sim);
    assert!(sizes.iter().all(|&p| p >= 8), "{what}: pieces {sizes:?}");
}

/// Every way a blade moves, on a settled soft box: a stroke re-aimed halfway, a stroke
/// that starts inside the body (the viewer's three clicks on the object), two blades at
/// once, and a blade that backs off and cuts again.
#[test]
fn every_way_a_blade_moves_cuts_cleanly() {
    let settled = || {
        let mut sim = paper_box("soft", 0.0).simulation(Some(2)).expect("pool");
        for _ in 0..(1.0 / f64::from(sim.params.solver.dt)) as usize {
            sim.step().unwrap_or_else(|e| panic!("{e}"));
        }
        sim
    };
    let run_until_still = |sim: &mut Simulation| {
        let mut steps = 0;
        while !sim.strokes().is_empty() {
            sim.step().unwrap_or_else(|e| panic!("{e}"));
            steps += 1;
            assert!(steps < 20_000);
        }
    };
    // Re-aimed halfway: down, then tilted 0.5 rad, through.
    let mut sim = settled();
    let top = Vec3::new(0.0, 0.4, 0.0);
    let a = top + Vec3::new(-1.0, 0.05, 0.01);
    let b = top + Vec3::new(1.0, 0.05, -0.02);
    let blade = Blade::new(a, b, a + Vec3::Y, 0.05, 0.005).expect("blade");
    sim.blades = vec![NamedBlade::new("knife", blade)];
    sim.start_stroke(Stroke::cut(0, 0.2).every(5))
        .expect("stroke");
    run_until_still(&mut sim);
    let here = sim.blades[0].blade.a();
    let tilt = Vec3::new(0.0, 0.5f32.cos(), 0.5f32.sin());
    sim.aim_blade(0, here + tilt).expect("aim");
    sim.start_stroke(Stroke::cut_through(0).every(5))
        .expect("stroke");
    run_until_still(&mut sim);
    clean(&sim, "re-aimed");
    assert_eq!(piece_sizes(&sim).len(), 2, "re-aimed through-cut");

    // Started inside the body: the edge 0.1 m below the top, cutting down through.
    let mut sim = settled();
    let inside = top - Vec3::Y * 0.1;
    let a = inside + Vec3::new(0.01, 0.0, -1.0);
    let b = inside + Vec3::new(-0.02, 0.0, 1.0);
    let blade = Blade::new(a, b, a + Vec3::new(0.3, 1.0, 0.0), 0.05, 0.005).expect("blade");
    sim.blades = vec![NamedBlade::new("inside", blade)];
    sim.start_stroke(Stroke::cut_through(0).every(5))
        .expect("stroke");
    run_until_still(&mut sim);
    clean(&sim, "started inside");

    // Two blades at once, crossing, both through.
    let mut sim = settled();
    let one = Blade::new(
        top + Vec3::new(-1.0, 0.05, 0.03),
        top + Vec3::new(1.0, 0.05, 0.03),
        top + Vec3::new(0.0, 1.0, 0.2),
        0.05,
        0.005,
    )
    .expect("blade");
    let two = Blade::new(
        top + Vec3::new(0.04, 0.05, -1.0),
        top + Vec3::new(0.04, 0.05, 1.0),
        top + Vec3::new(-0.3, 1.0, 0.0),
        0.05,
        0.005,
    )
    .expect("blade");
    sim.blades = vec![NamedBlade::new("one", one), NamedBlade::new("two", two)];
    sim.start_stroke(Stroke::cut_through(0).every(5))
        .expect("stroke");
    sim.start_stroke(Stroke::cut_through(1).every(3))
        .expect("stroke");
    run_until_still(&mut sim);
    clean(&sim, "two blades");
    assert_eq!(piece_sizes(&sim).len(), 4, "two crossing through-cuts");

    // Back off and cut again along the same plane: nothing cut twice, nothing left.
    let mut sim = settled();
    let blade = Blade::new(
        top + Vec3::new(-1.0, 0.05, 0.02),
        top + Vec3::new(1.0, 0.05, 0.0),
        top + Vec3::new(0.0, 1.0, 0.1),
        0.05,
        0.005,
    )
    .expect("blade");
    sim.blades = vec![NamedBlade::new("knife", blade)];
    sim.start_stroke(Stroke::cut(0, 0.25).every(5))
        .expect("stroke");
    run_until_still(&mut sim);
    let first = sim.totals.springs_cut;
    sim.start_stroke(Stroke::retract(0, 0.15).every(2))
        .expect("stroke");
    run_until_still(&mut sim);
    assert_eq!(sim.totals.springs_cut, first, "backing off cuts nothing");
    for _ in 0..(0.3 / f64::from(sim.params.solver.dt)) as usize {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
    }
    sim.start_stroke(Stroke::cut_through(0).every(5))
        .expect("stroke");
    run_until_still(&mut sim);
    clean(&sim, "backed off and cut again");
    assert_eq!(piece_sizes(&sim).len(), 2, "cut again through");
}
