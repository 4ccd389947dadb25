//! Hostile meshes: random soups of tetrahedra, cubes and loose triangles (some with a
//! face taken out, some turned inside out), written as OBJ, STL or PLY, at random scales,
//! turns and spacings, with a blade cutting from the first step. Each must either fail
//! with an error that names a field and a position, or voxelise into a lattice that
//! steps to a finite state (or reports a blow-up), in pieces whose surface is closed.
//! Never a panic.
//!
//! `cargo test` runs 48 cases. For a longer hunt:
//! `SECTIO_FUZZ_CASES=2000 cargo test --release -p sectio-core --test fuzz_meshes`.

use std::fmt::Write as _;
use std::path::Path;

use sectio_core::bench::SplitMix64;
use sectio_core::scene::Scene;
use sectio_core::surface::SurfaceBuilder;

/// The largest lattice a case simulates (bigger ones are only voxelised and checked).
const RUN_PARTICLES: usize = 6_000;
const RUN_STEPS: usize = 40;

type Soup = (Vec<[f64; 3]>, Vec<[usize; 3]>);

fn pick(rng: &mut SplitMix64, n: usize) -> usize {
    (rng.next_u64() % n as u64) as usize
}

fn uniform(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    f64::from(rng.uniform(lo as f32, hi as f32))
}

/// One part: a tetrahedron, a cube or loose triangles, at `c` with side `s`.
fn part(rng: &mut SplitMix64) -> Soup {
    let c = [0; 3].map(|_| uniform(rng, -1.0, 1.0));
    let s = uniform(rng, 0.05, 1.0);
    let at = |d: [f64; 3]| [c[0] + s * d[0], c[1] + s * d[1], c[2] + s * d[2]];
    let (vertices, mut triangles): Soup = match pick(rng, 4) {
        0 => (
            [
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ]
            .map(at)
            .to_vec(),
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        ),
        1 | 2 => (
            (0..8)
                .map(|i| at([(i & 1) as f64, ((i >> 1) & 1) as f64, (i >> 2) as f64]))
                .collect(),
            vec![
                [0, 2, 1],
                [1, 2, 3],
                [4, 5, 6],
                [5, 7, 6],
                [0, 1, 4],
                [1, 5, 4],
                [2, 6, 3],
                [3, 6, 7],
                [0, 4, 2],
                [2, 4, 6],
                [1, 3, 5],
                [3, 7, 5],
            ],
        ),
        _ => {
            let n = 3 + pick(rng, 10);
            let v = (0..n)
                .map(|_| [0; 3].map(|_| uniform(rng, -1.0, 1.0)))
                .collect();
            let t = (0..1 + pick(rng, 15))
                .map(|_| [0; 3].map(|_| pick(rng, n)))
                .collect();
            (v, t)
        }
    };
    if pick(rng, 4) == 0 {
        triangles.iter_mut().for_each(|t| t.swap(1, 2));
    }
    if pick(rng, 5) == 0 && triangles.len() > 1 {
        triangles.pop();
    }
    (vertices, triangles)
}

fn soup(rng: &mut SplitMix64) -> Soup {
    let (mut vertices, mut triangles) = (Vec::new(), Vec::new());
    for _ in 0..1 + pick(rng, 3) {
        let (v, t) = part(rng);
        let base = vertices.len();
        vertices.extend(v);
        triangles.extend(t.into_iter().map(|t| t.map(|k| k + base)));
    }
    (vertices, triangles)
}

/// The soup as the text of an OBJ, an ASCII STL or an ASCII PLY file.
fn file_text((vertices, triangles): &Soup, format: &str) -> String {
    let mut out = String::new();
    match format {
        "obj" => {
            for v in vertices {
                let _ = writeln!(out, "v {} {} {}", v[0], v[1], v[2]);
            }
            for t in triangles {
                let _ = writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
            }
        }
        "ply" => {
            let _ = write!(
                out,
                "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
                vertices.len(),
                triangles.len()
            );
            for v in vertices {
                let _ = writeln!(out, "{} {} {}", v[0], v[1], v[2]);
            }
            for t in triangles {
                let _ = writeln!(out, "3 {} {} {}", t[0], t[1], t[2]);
            }
        }
        _ => {
            out.push_str("solid fuzz\n");
            for t in triangles {
                out.push_str("facet normal 0 0 0\nouter loop\n");
                for &k in t {
                    let v = vertices[k];
                    let _ = writeln!(out, "vertex {} {} {}", v[0], v[1], v[2]);
                }
                out.push_str("endloop\nendfacet\n");
            }
            out.push_str("endsolid fuzz\n");
        }
    }
    out
}

/// A scene of the mesh at `path`, turned and scaled at random, cut from the first step.
fn scene_text(rng: &mut SplitMix64, path: &Path) -> String {
    let scale = [0.02, 0.05, 0.1, 0.2][pick(rng, 4)];
    let step = [0.005, 0.01, 0.02, 0.03][pick(rng, 4)];
    let turn = [0; 3].map(|_| uniform(rng, -360.0, 360.0));
    let preset = ["soft", "rigid"][pick(rng, 2)];
    let integrator = ["symplectic-euler", "vbd", "paper"][pick(rng, 3)];
    format!(
        r#"[object]
mesh = {path:?}
scale = {scale}
step = {step}
rotation = [{}, {}, {}]

[material]
preset = "{preset}"

[solver]
integrator = "{integrator}"
dt = "auto"

[[blades]]
name = "knife"
a = [-0.5, 0.3, 0.001]
b = [0.5, 0.3, 0.001]
d = [0.0, 1.0, 0.0]
width = 0.05
step = 0.01

[[actions]]
at = 0.0
blade = "knife"
cut = 0.4
every = 1
"#,
        turn[0], turn[1], turn[2]
    )
}

fn cases() -> u64 {
    std::env::var("SECTIO_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(48)
}

#[test]
fn random_meshes_voxelise_step_and_cut_or_fail_with_a_located_error() {
    let dir = std::env::temp_dir().join(format!("sectio-fuzz-meshes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let (mut refused, mut simulated, mut cut) = (0, 0, 0);
    for case in 0..cases() {
        let mut rng = SplitMix64(0x5eed_0000 + case);
        let mesh = soup(&mut rng);
        let format = ["obj", "stl", "ply"][pick(&mut rng, 3)];
        let path = dir.join(format!("case-{case}.{format}"));
        std::fs::write(&path, file_text(&mesh, format)).expect("write");
        let text = scene_text(&mut rng, &path);
        let scene = match Scene::parse(&text, Path::new("fuzz.toml"), "fuzz") {
            Err(e) => {
                assert!(e.field.starts_with("object."), "case {case}: {e}\n{text}");
                assert!(e.line >= 1 && !e.message.is_empty(), "case {case}: {e}");
                refused += 1;
                continue;
            }
            Ok(s) => s,
        };
        assert!(
            scene.lattice.present() > 0,
            "case {case}: no particles\n{text}"
        );
        if scene.lattice.len() > RUN_PARTICLES {
            continue;
        }
        simulated += 1;
        let mut sim = scene.simulation(Some(1)).expect("one thread");
        for _ in 0..RUN_STEPS {
            if let Err(e) = sim.step() {
                let e = e.to_string();
                assert!(e.contains("blew up"), "case {case}: {e}\n{text}");
                break;
            }
        }
        assert!(
            sim.state.is_finite(),
            "case {case}: a non-finite state\n{text}"
        );
        assert!(!sim.pieces().is_empty(), "case {case}: no pieces\n{text}");
        cut += u64::from(sim.pieces().len() > 1);
        let mut surface = SurfaceBuilder::new();
        surface.update(&sim.lattice, &sim.state.alive, sim.crossings());
        let open = surface.mesh().open_edges();
        assert!(
            open.is_empty(),
            "case {case}: the surface has {} open edges\n{text}",
            open.len()
        );
    }
    eprintln!(
        "{} random meshes: {refused} refused with a located error, {simulated} stepped and cut, {cut} of them in more than one piece",
        cases()
    );
    // The generator must reach both ends, or the test checks little.
    assert!(simulated * 4 >= cases(), "only {simulated} were simulated");
    assert!(
        cut * 4 >= simulated,
        "only {cut} of {simulated} ended in more than one piece"
    );
    std::fs::remove_dir_all(&dir).ok();
}
