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

use glam::DVec3;
use sectio_core::bench::SplitMix64;
use sectio_core::scene::Scene;
use sectio_core::shape::mesh::TriMesh;
use sectio_core::surface::SurfaceBuilder;

/// The largest lattice a case simulates (bigger ones are only voxelised and checked).
const RUN_PARTICLES: usize = 6_000;
const RUN_STEPS: usize = 40;

fn pick(rng: &mut SplitMix64, n: usize) -> usize {
    (rng.next_u64() % n as u64) as usize
}

fn uniform(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    f64::from(rng.uniform(lo as f32, hi as f32))
}

/// One part: a tetrahedron, a cube or loose triangles, at a random corner and size.
fn part(rng: &mut SplitMix64) -> TriMesh {
    let corner = DVec3::from_array([0; 3].map(|_| uniform(rng, -1.0, 1.0)));
    let size = uniform(rng, 0.05, 1.0);
    let mut part = match pick(rng, 4) {
        0 => TriMesh {
            vertices: vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        },
        1 | 2 => TriMesh::unit_cube(),
        _ => {
            let n = 3 + pick(rng, 10);
            let vertices = (0..n)
                .map(|_| DVec3::from_array([0; 3].map(|_| uniform(rng, -1.0, 1.0))))
                .collect();
            let triangles = (0..1 + pick(rng, 15))
                .map(|_| [0; 3].map(|_| pick(rng, n) as u32))
                .collect();
            return flawed(
                rng,
                TriMesh {
                    vertices,
                    triangles,
                },
            );
        }
    };
    part = part.placed(size, DVec3::ZERO, corner);
    flawed(rng, part)
}

/// `mesh`, at random turned inside out or with a triangle taken out.
fn flawed(rng: &mut SplitMix64, mut mesh: TriMesh) -> TriMesh {
    if pick(rng, 4) == 0 {
        mesh.triangles.iter_mut().for_each(|t| t.swap(1, 2));
    }
    if pick(rng, 5) == 0 && mesh.triangles.len() > 1 {
        mesh.triangles.pop();
    }
    mesh
}

fn soup(rng: &mut SplitMix64) -> TriMesh {
    let mut soup = TriMesh::default();
    for _ in 0..1 + pick(rng, 3) {
        let part = part(rng);
        let base = soup.vertices.len() as u32;
        soup.vertices.extend(part.vertices);
        soup.triangles
            .extend(part.triangles.into_iter().map(|t| t.map(|k| k + base)));
    }
    soup
}

/// The soup as the text of an OBJ, an ASCII STL or an ASCII PLY file.
fn file_text(mesh: &TriMesh, format: &str) -> String {
    let (vertices, triangles) = (&mesh.vertices, &mesh.triangles);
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
                    let v = vertices[k as usize];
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
