//! Objects of any shape (issue 18): meshes voxelised into the lattice with their true
//! volume, mass and surface, cut, in pieces; bad mesh files get clear errors.

use std::path::{Path, PathBuf};

use glam::{DVec3, Vec3};
use sectio_core::blade::Blade;
use sectio_core::scene::Scene;
use sectio_core::shape::Shape;
use sectio_core::shape::mesh::{Closure, TriMesh};
use sectio_core::sim::{NamedBlade, Simulation};
use sectio_core::surface::{SurfaceBuilder, SurfaceMesh};

fn meshes() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/meshes")
}

/// The radius the tests scale the meshes to [m].
const R: f64 = 0.1;

/// A weightless scene of one mesh object, scaled so that its box's largest side is 2R
/// (`extra`: more keys of the object).
fn scene_of(mesh: &Path, step: f64, extra: &str) -> Result<Scene, String> {
    let scale = TriMesh::read(mesh).map_or(1.0, |m| {
        let (lo, hi) = m.bounds();
        2.0 * R / (hi - lo).max_element()
    });
    let text = format!(
        "[object]\nmesh = {:?}\nscale = {scale}\nstep = {step}\norigin = [0.0, 0.0, 0.0]\n{extra}\n[world]\ngravity = [0.0, 0.0, 0.0]\nroom = {{ min = [-3.0, -3.0, -3.0], max = [3.0, 3.0, 3.0] }}\n",
        mesh.to_string_lossy()
    );
    Scene::parse(&text, Path::new("shape.toml"), "shape").map_err(|e| e.to_string())
}

fn must(scene: Result<Scene, String>) -> Scene {
    scene.unwrap_or_else(|e| panic!("{e}"))
}

fn sphere_radius() -> f64 {
    R
}

fn surface(sim: &Simulation) -> SurfaceBuilder {
    let mut b = SurfaceBuilder::new();
    b.update(&sim.lattice, &sim.state.alive, sim.crossings());
    b
}

/// The distance from `p` to triangle (a, b, c) (Ericson's closest point).
fn point_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (p - a).length();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (p - b).length();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return (p - (a + ab * (d1 / (d1 - d3)))).length();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (p - c).length();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return (p - (a + ac * (d2 / (d2 - d6)))).length();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * w)).length();
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    (p - (a + ab * v + ac * w)).length()
}

fn distance_to(p: DVec3, vertices: &[DVec3], triangles: &[[u32; 3]]) -> f64 {
    triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| vertices[v as usize]);
            point_triangle(p, a, b, c)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Points spread over the triangles: each one's corners, middle and edge midpoints.
fn samples(vertices: &[DVec3], triangles: &[[u32; 3]]) -> Vec<DVec3> {
    triangles
        .iter()
        .flat_map(|t| {
            let [a, b, c] = t.map(|v| vertices[v as usize]);
            [
                a,
                (a + b + c) / 3.0,
                (a + b) * 0.5,
                (b + c) * 0.5,
                (c + a) * 0.5,
            ]
        })
        .collect()
}

/// `mesh` as the text of an OBJ file.
fn obj_text(mesh: &TriMesh) -> String {
    let mut text = String::new();
    for v in &mesh.vertices {
        text += &format!("v {} {} {}\n", v.x, v.y, v.z);
    }
    for t in &mesh.triangles {
        text += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    text
}

/// The Euler characteristic of the surface's welded vertices, edges and triangles.
fn euler_characteristic(m: &SurfaceMesh) -> i64 {
    use std::collections::HashSet;
    let mut edges = HashSet::new();
    let mut vertices = HashSet::new();
    let mut triangles = 0;
    for t in &m.triangles {
        let w = t.map(|v| m.weld[v as usize]);
        if w[0] == w[1] || w[1] == w[2] || w[2] == w[0] {
            continue;
        }
        triangles += 1;
        for e in 0..3 {
            let (a, b) = (w[e], w[(e + 1) % 3]);
            edges.insert((a.min(b), a.max(b)));
            vertices.insert(a);
        }
    }
    vertices.len() as i64 - edges.len() as i64 + triangles
}

#[test]
fn a_voxelised_sphere_has_the_meshs_volume_and_mass() {
    let r = sphere_radius();
    let step = r / 10.0;
    let scene = must(scene_of(
        &meshes().join("sphere.ply"),
        step,
        "density = 1000.0",
    ));
    let shape = scene.lattice.bodies()[0].shape.clone().expect("a shape");
    assert_eq!(shape.closure, Closure::Oriented);
    let volume = scene.lattice.volume();
    let err = (volume / shape.mesh_volume - 1.0).abs();
    assert!(
        err < 0.01,
        "voxelised {volume} m³ against the mesh's {} m³",
        shape.mesh_volume
    );
    let state = scene.initial_state();
    let mass: f64 = state.mass().iter().map(|&m| f64::from(m)).sum();
    let expected = 1000.0 * shape.mesh_volume;
    eprintln!(
        "sphere at r = 10 p: cells' volume {:+.3} % of the mesh's, mass {:+.3} % of ρ·V",
        100.0 * (volume / shape.mesh_volume - 1.0),
        100.0 * (mass / expected - 1.0)
    );
    assert!(
        (mass / expected - 1.0).abs() < 0.01,
        "{mass} kg against ρ·V = {expected} kg"
    );
    // About half the grid is outside the sphere: absent, weightless, springless.
    let absent = (0..scene.lattice.len())
        .filter(|&i| scene.lattice.is_absent(i))
        .count();
    assert!(
        absent > scene.lattice.len() / 3,
        "{absent} of {}",
        scene.lattice.len()
    );
    for i in 0..scene.lattice.len() {
        if scene.lattice.is_absent(i) {
            assert_eq!((state.mass()[i], state.alive[i]), (0.0, 0), "particle {i}");
        }
    }
    // A given mass is spread over the mesh's volume.
    let scene = must(scene_of(&meshes().join("sphere.ply"), step, "mass = 2.5"));
    let mass: f32 = scene.initial_state().mass().iter().sum();
    assert!((mass / 2.5 - 1.0).abs() < 1e-4, "{mass}");
}

#[test]
fn the_surface_is_closed_and_lies_on_the_mesh() {
    let r = sphere_radius();
    let step = r / 10.0;
    let scene = must(scene_of(&meshes().join("sphere.ply"), step, ""));
    let sim = scene.simulation(Some(1)).expect("pool");
    let b = surface(&sim);
    let m = b.mesh();
    assert!(
        m.open_edges().is_empty(),
        "{:?}",
        &m.open_edges()[..4.min(m.open_edges().len())]
    );
    assert_eq!(euler_characteristic(m), 2, "a sphere's surface");
    let mesh = TriMesh::read(&meshes().join("sphere.ply")).expect("sphere.ply");
    let (lo, hi) = mesh.bounds();
    let mesh = mesh.placed(2.0 * R / (hi - lo).max_element(), DVec3::ZERO, DVec3::ZERO);
    let pos: Vec<DVec3> = m
        .positions(&sim.state.pos)
        .iter()
        .map(|p| p.as_dvec3())
        .collect();
    // Sampled Hausdorff distance, both ways, within p/10.
    let to_mesh = samples(&pos, &m.triangles)
        .iter()
        .map(|&p| distance_to(p, &mesh.vertices, &mesh.triangles))
        .fold(0.0, f64::max);
    let to_surface = samples(&mesh.vertices, &mesh.triangles)
        .iter()
        .map(|&p| distance_to(p, &pos, &m.triangles))
        .fold(0.0, f64::max);
    eprintln!(
        "sphere at r = 10 p: surface to mesh {:.4} p, mesh to surface {:.4} p",
        to_mesh / step,
        to_surface / step
    );
    assert!(
        to_mesh.max(to_surface) < step / 10.0,
        "surface to mesh {to_mesh} m, mesh to surface {to_surface} m, p = {step} m"
    );
    let volume = m.volume(&m.positions(&sim.state.pos), |_| true);
    let expected = scene.lattice.bodies()[0]
        .shape
        .as_ref()
        .expect("shape")
        .mesh_volume;
    assert!(
        (volume / expected - 1.0).abs() < 0.01,
        "{volume} against {expected}"
    );
    assert!(m.cut.iter().all(|&c| !c), "no cut face before a cut");
}

#[test]
fn a_sphere_cut_in_two_has_two_closed_halves() {
    let r = sphere_radius();
    let step = r / 8.0;
    let scene = must(scene_of(&meshes().join("sphere.ply"), step, ""));
    let mut sim = scene.simulation(Some(1)).expect("pool");
    let (lo, hi) = sim.lattice.rest_bounds();
    let c = (lo + hi) * 0.5 + Vec3::new(0.013 * step as f32, 0.0, 0.0);
    let top = hi.y + 0.3;
    let blade = Blade::new(
        Vec3::new(c.x, top, lo.z - 1.0),
        Vec3::new(c.x, top, hi.z + 1.0),
        Vec3::new(c.x, top + 0.5, c.z),
        0.05,
        (step * 0.2) as f32,
    )
    .expect("a blade");
    sim.blades = vec![NamedBlade::new("knife", blade)];
    sim.move_blade(0, (hi.y - lo.y) + 1.0).expect("cut");
    assert_eq!(sim.pieces().len(), 2, "a sphere cut through the middle");
    let b = surface(&sim);
    let m = b.mesh();
    assert!(
        m.open_edges().is_empty(),
        "{:?}",
        &m.open_edges()[..4.min(m.open_edges().len())]
    );
    let pos = m.positions(&sim.state.pos);
    for piece in sim.pieces() {
        let of_piece =
            |t: usize| sim.state.piece[m.particle[m.triangles[t][0] as usize] as usize] == piece.id;
        let v = m.volume(&pos, of_piece);
        let cut = m.area(&pos, |t| of_piece(t) && m.is_cut(t));
        // Half a sphere each, and a cut face near the great circle's area.
        let half = scene.lattice.bodies()[0]
            .shape
            .as_ref()
            .expect("shape")
            .mesh_volume
            / 2.0;
        assert!(
            (v / half - 1.0).abs() < 0.05,
            "piece {}: {v} m³ against {half} m³",
            piece.id
        );
        let disc = std::f64::consts::PI * r * r;
        assert!(
            (cut / disc - 1.0).abs() < 0.1,
            "piece {}: cut face {cut} m² against {disc} m²",
            piece.id
        );
    }
}

#[test]
fn a_nut_stays_one_piece_with_its_hole() {
    let scene = must(scene_of(&meshes().join("nut.ply"), 2.0 * R / 24.0, ""));
    let sim = scene.simulation(Some(1)).expect("pool");
    assert_eq!(sim.pieces().len(), 1);
    let b = surface(&sim);
    let s = b.mesh();
    assert!(s.open_edges().is_empty());
    assert_eq!(euler_characteristic(s), 0, "a surface of genus 1 (a torus)");
}

/// `copies` of the sphere side by side, apart, in one file of the given format.
fn write_spheres(dir: &Path, copies: usize, ext: &str) -> PathBuf {
    let one = TriMesh::read(&meshes().join("sphere.ply")).expect("sphere.ply");
    let mut all = TriMesh::default();
    for k in 0..copies {
        let base = all.vertices.len() as u32;
        all.vertices.extend(
            one.vertices
                .iter()
                .map(|&v| v + DVec3::X * (400.0 * k as f64)),
        );
        all.triangles
            .extend(one.triangles.iter().map(|t| t.map(|v| v + base)));
    }
    let path = dir.join(format!("spheres.{ext}"));
    let text = match ext {
        "obj" => obj_text(&all),
        "stl" => {
            let mut text = "solid spheres\n".to_string();
            for t in &all.triangles {
                let [a, b, c] = t.map(|v| all.vertices[v as usize]);
                let n = (b - a).cross(c - a).normalize();
                text += &format!("facet normal {} {} {}\nouter loop\n", n.x, n.y, n.z);
                for p in [a, b, c] {
                    text += &format!("vertex {} {} {}\n", p.x, p.y, p.z);
                }
                text += "endloop\nendfacet\n";
            }
            text + "endsolid spheres\n"
        }
        _ => unreachable!("obj or stl"),
    };
    std::fs::write(&path, text).expect("write the mesh");
    path
}

#[test]
fn a_mesh_of_three_parts_gives_three_pieces_in_obj_and_stl() {
    let dir = std::env::temp_dir().join(format!("sectio-shapes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    // Three spheres in a row 2R long: each of radius R/3.5 or so.
    let step = sphere_radius() / 20.0;
    for ext in ["obj", "stl"] {
        let path = write_spheres(&dir, 3, ext);
        let scene = must(scene_of(&path, step, ""));
        let shape = scene.lattice.bodies()[0].shape.clone().expect("shape");
        assert_eq!(shape.parts, 3, "{ext}");
        let sim = scene.simulation(Some(1)).expect("pool");
        assert_eq!(sim.pieces().len(), 3, "{ext}: one piece per closed part");
        assert!(surface(&sim).mesh().open_edges().is_empty(), "{ext}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_open_mesh_is_filled_by_winding_numbers() {
    // The sphere with a cap of triangles removed: open, yet the inside is the ball's.
    let dir = std::env::temp_dir().join(format!("sectio-open-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let sphere = TriMesh::read(&meshes().join("sphere.ply")).expect("sphere.ply");
    let (lo, hi) = sphere.bounds();
    let r_file = (hi - lo).max_element() / 2.0;
    let r = sphere_radius();
    let mut open = sphere.clone();
    open.triangles.retain(|t| {
        !t.iter()
            .all(|&v| sphere.vertices[v as usize].y > hi.y - 0.15 * r_file)
    });
    let removed = sphere.triangles.len() - open.triangles.len();
    assert!(removed > 4, "a hole of {removed} triangles");
    let path = dir.join("open.obj");
    std::fs::write(&path, obj_text(&open)).expect("write");
    let open = must(scene_of(&path, r / 8.0, ""));
    let closed = must(scene_of(&meshes().join("sphere.ply"), r / 8.0, ""));
    let shape = open.lattice.bodies()[0].shape.clone().expect("shape");
    assert_eq!(shape.closure, Closure::Open);
    let (vo, vc) = (open.lattice.volume(), closed.lattice.volume());
    assert!((vo / vc - 1.0).abs() < 0.02, "open {vo} m³, closed {vc} m³");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_mesh_files_get_clear_errors() {
    let dir = std::env::temp_dir().join(format!("sectio-bad-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("folder.obj")).expect("temp dirs");
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).expect("write");
        p
    };
    // A device and a socket named like meshes: read without end (`/dev/zero` took all
    // memory) or never (a FIFO waited for a writer) before.
    #[cfg(unix)]
    let _listener = {
        std::os::unix::fs::symlink("/dev/zero", dir.join("zero.obj")).expect("a link");
        std::os::unix::net::UnixListener::bind(dir.join("socket.stl")).expect("a socket")
    };
    let mut cases: Vec<(PathBuf, &str)> = vec![
        (dir.join("missing.obj"), "cannot be read"),
        (
            write("garbage.ply", b"not a ply file at all\n"),
            "not a valid PLY file",
        ),
        (
            write("garbage.stl", b"\x01\x02"),
            "not a valid STL file: the file ends before",
        ),
        (write("empty.obj", b"# nothing\n"), "no triangles"),
        // The element and what the header says it holds, not only the reader's line.
        (
            write(
                "word.ply",
                b"ply\nformat ascii 1.0\ncomment a tetrahedron\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 x\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n",
            ),
            "line 13: vertex 2 of 4, counting from 0 (\"0 1 x\"), is not what the header says a vertex holds: float x, float y, float z",
        ),
        (
            write(
                "header.ply",
                b"ply\nformat ascii 1.0\nelement vertex 3\nproperty flaot x\nend_header\n0\n1\n2\n",
            ),
            "line 4 (\"property flaot x\") is not a PLY header line: allowed",
        ),
        (
            write(
                "short.ply",
                b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1\n3 0 3 2\n3 1 2 3\n",
            ),
            "line 15: face 1 of 4, counting from 0 (\"3 0 1\"), is not what the header says a face holds: a list of int vertex_indices",
        ),
        (write("notes.txt", b"v 0 0 0\n"), "not a mesh format"),
        (write("mesh", b"v 0 0 0\n"), "no extension"),
        (dir.join("folder.obj"), "is a directory"),
        // The file's own line and vertex numbers (tobj's were of the vertices in use).
        (
            write(
                "nan.obj",
                b"# a tetrahedron\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 nan\nf 1 3 2\nf 1 2 4\n",
            ),
            "line 5: vertex 4",
        ),
        (
            write("huge.obj", b"v 1e39 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
            "line 1: vertex 1",
        ),
        (
            write("line.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"),
            "no area",
        ),
        (
            write("flat.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
            "flat",
        ),
        (
            write(
                "index.obj",
                b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 9\n",
            ),
            "line 5: a face names vertex 9, but the file has 4 vertices",
        ),
        (
            write("vertex-0.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"),
            "line 4: a face names vertex 0",
        ),
        (
            write("back.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n"),
            "line 4: a face names vertex -4, counting back past the first: 3 vertices",
        ),
        (
            write("word.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 three\n"),
            "line 4: face corner \"three\" is not a vertex number",
        ),
        (
            write("short.obj", b"v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n"),
            "line 2: vertex 2 (\"v 1 0\") is not three numbers",
        ),
        (
            write(
                "typo.stl",
                b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 q\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n",
            ),
            "line 5: \"vertex 1 0 q\" is not vertex x y z",
        ),
        (
            write(
                "two-corners.stl",
                b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\nendfacet\nendsolid t\n",
            ),
            "line 6: a loop ends after 2 vertices",
        ),
        (
            write("binary.obj", b"solid\x00\x9f\x92\x01\x02\n\xff\xfe"),
            "line 1 is not text",
        ),
    ];
    if cfg!(unix) {
        cases.push((dir.join("zero.obj"), "is not a regular file"));
        cases.push((dir.join("socket.stl"), "is not a regular file"));
    }
    for (path, expected) in cases {
        let e = scene_of(&path, 0.1, "").expect_err("a bad mesh is refused");
        assert!(e.contains(expected), "{}: {e}", path.display());
        assert!(e.contains("object.mesh"), "names the field: {e}");
        assert!(
            e.contains(&*path.file_name().expect("name").to_string_lossy()),
            "names the file: {e}"
        );
    }
    let e = Scene::parse(
        "[object]\nmesh = \"\"\nstep = 0.01\n",
        Path::new("e.toml"),
        "e",
    )
    .map(|_| ())
    .expect_err("an empty mesh path is refused")
    .to_string();
    assert!(
        e.contains("object.mesh") && e.contains("the path is empty"),
        "{e}"
    );
    // Too many particles for the limit, and a mesh smaller than a cell's samples.
    let sphere = meshes().join("sphere.ply");
    let e = scene_of(&sphere, 1e-4, "").expect_err("too fine");
    assert!(e.contains("particles"), "{e}");
    let e = scene_of(&sphere, 0.1, "size = [1.0, 1.0, 1.0]").expect_err("both");
    assert!(e.contains("not both"), "{e}");
    let e = scene_of(&sphere, 0.1, "scale = -2.0").expect_err("negative scale");
    assert!(e.contains("object.scale"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_shell_given_twice_is_the_shell_once() {
    let dir = std::env::temp_dir().join(format!("sectio-twice-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let cube = TriMesh::unit_cube();
    let mut twice = cube.clone();
    twice.triangles.extend(cube.triangles.iter().copied());
    let (once_path, twice_path) = (dir.join("once.obj"), dir.join("twice.obj"));
    std::fs::write(&once_path, obj_text(&cube)).expect("write");
    std::fs::write(&twice_path, obj_text(&twice)).expect("write");
    let once = must(scene_of(&once_path, R / 5.0, ""));
    let twice = must(scene_of(&twice_path, R / 5.0, ""));
    let shape = twice.lattice.bodies()[0].shape.clone().expect("shape");
    // Every edge has four triangles, two each way: oriented, wound twice inside.
    assert_eq!(shape.closure, Closure::Oriented);
    assert_eq!(twice.lattice.present(), once.lattice.present());
    assert!((twice.lattice.volume() / once.lattice.volume() - 1.0).abs() < 1e-12);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_mesh_scaled_past_the_range_of_numbers_names_the_scale() {
    let dir = std::env::temp_dir().join(format!("sectio-huge-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n1e308 1e308 1e308\n1.7e308 1e308 1e308\n1e308 1.7e308 1e308\n1e308 1e308 1.7e308\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
    std::fs::write(dir.join("huge.ply"), ply).expect("write");
    let text = format!(
        "[object]\nmesh = {:?}\nscale = 2.0\nstep = 0.01\n",
        dir.join("huge.ply").to_string_lossy()
    );
    let e = Scene::parse(&text, Path::new("huge.toml"), "huge")
        .map(|_| ())
        .expect_err("a mesh past f64's range is refused");
    let e = e.to_string();
    assert!(e.contains("object.scale") && e.contains("huge.ply"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_stiff_shape_steps_stably_at_the_automatic_dt() {
    let r = sphere_radius();
    let scene = must(scene_of(
        &meshes().join("sphere.ply"),
        r / 6.0,
        "[object.material]\npreset = \"rigid\"",
    ));
    let mut text_scene = scene;
    text_scene.params.world.gravity = Vec3::new(0.0, -9.81, 0.0);
    let mut sim = text_scene.simulation(Some(1)).expect("pool");
    for _ in 0..2000 {
        sim.step().expect("a stable step");
    }
}

#[test]
fn a_turned_nut_is_the_same_nut_at_any_angle() {
    // Random turns put rows through the mesh at every angle: the watertight test must
    // neither lose nor double a crossing, so the surface stays a closed torus and the
    // volume the mesh's.
    let mut rng = sectio_core::bench::SplitMix64(18);
    for case in 0..6 {
        let r = [0, 1, 2].map(|_| rng.uniform(-180.0, 180.0) as f64);
        let extra = format!("rotation = [{}, {}, {}]", r[0], r[1], r[2]);
        let scene = must(scene_of(&meshes().join("nut.ply"), 2.0 * R / 20.0, &extra));
        let shape = scene.lattice.bodies()[0].shape.clone().expect("shape");
        let v = scene.lattice.volume();
        assert!(
            (v / shape.mesh_volume - 1.0).abs() < 0.015,
            "case {case}, turned {r:?}: {v} m³ against {} m³",
            shape.mesh_volume
        );
        let sim = scene.simulation(Some(1)).expect("pool");
        assert_eq!(sim.pieces().len(), 1, "case {case}");
        let b = surface(&sim);
        assert!(
            b.mesh().open_edges().is_empty(),
            "case {case}, turned {r:?}"
        );
        assert_eq!(
            euler_characteristic(b.mesh()),
            0,
            "case {case}, turned {r:?}"
        );
    }
}

#[test]
fn two_spheres_dropped_on_each_other_stay_apart() {
    let sphere = meshes().join("sphere.ply");
    let scale = R / 127.0;
    let p = R / 5.0;
    let text = format!(
        "[[objects]]\nname = \"low\"\nmesh = {sphere:?}\nscale = {scale}\nstep = {p}\norigin = [0.0, 0.0, 0.0]\n\
         [[objects]]\nname = \"high\"\nmesh = {sphere:?}\nscale = {scale}\nstep = {p}\norigin = [0.02, {}, 0.01]\n\
         [material]\npreset = \"soft\"\n[world]\nroom = {{ min = [-0.5, 0.0, -0.5], max = [0.5, 1.0, 0.5] }}\n",
        2.0 * R + 3.0 * p
    );
    let scene = Scene::parse(&text, Path::new("two.toml"), "two").unwrap_or_else(|e| panic!("{e}"));
    let mut sim = scene.simulation(Some(2)).expect("pool");
    let l = sim.lattice.clone();
    let of = |k: usize| -> Vec<usize> {
        (0..l.len())
            .filter(|&i| l.body_coords(i).is_some_and(|(b, _)| b == k))
            .collect()
    };
    let (low, high) = (of(0), of(1));
    let touch = sim.params.contacts.distance(&l);
    let mut closest = f32::INFINITY;
    for step in 0..4000 {
        sim.step().expect("step");
        if step % 100 == 99 {
            sim.sync().expect("sync");
            for &i in &high {
                for &j in &low {
                    closest = closest.min(sim.state.pos.get(i).distance(sim.state.pos.get(j)));
                }
            }
        }
    }
    // The top sphere came down onto the bottom one, and no particle went through.
    assert!(closest < 1.5 * touch, "they never touched: {closest} m");
    assert!(
        closest > 0.8 * touch,
        "{closest} m apart at the closest, contact distance {touch} m"
    );
}

#[test]
fn a_cube_from_f32_coordinates_gets_exactly_its_cells() {
    // Mesh files hold f32: a 0.1 m cube is 0.100000001 m long. Its grid has exactly the
    // cells of 0.1 m (it had one more layer on each far face: +4.55 % at 2 cm).
    let mut cube = TriMesh::unit_cube();
    for v in &mut cube.vertices {
        *v = (*v * 0.1).as_vec3().as_dvec3();
    }
    for (p, cells) in [(0.025, 4), (0.02, 5), (0.01, 10), (0.005, 20)] {
        let shape = Shape::of_mesh(&cube, p);
        assert_eq!(shape.dims, [cells + 1; 3], "p = {p}");
        let v = shape.volume();
        assert!((v / 1e-3 - 1.0).abs() < 1e-4, "p = {p}: {v} m³");
    }
}

#[test]
fn a_cube_a_whole_number_of_spacings_wide_at_any_origin() {
    // Its faces lie on lattice planes: grid points on the mesh, rows along its faces and
    // through its edges; the origin, as the scene's f32 gives it, must not change the
    // grid the body gets, and its far faces are where the mesh is.
    let dir = std::env::temp_dir().join(format!("sectio-cube-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("cube.obj");
    let text = obj_text(&TriMesh::unit_cube());
    std::fs::write(&path, text).expect("write");
    let mut rng = sectio_core::bench::SplitMix64(7);
    let p = 0.01;
    for case in 0..12 {
        let o = [0, 1, 2].map(|_| rng.uniform(-0.5, 0.5));
        let text = format!(
            "[object]\nmesh = {path:?}\nscale = 0.1\nstep = {p}\norigin = [{}, {}, {}]\n[world]\ngravity = [0.0, 0.0, 0.0]\nroom = {{ min = [-1.0, -1.0, -1.0], max = [1.0, 1.0, 1.0] }}\n",
            o[0], o[1], o[2]
        );
        let scene = Scene::parse(&text, Path::new("cube.toml"), "cube")
            .unwrap_or_else(|e| panic!("case {case}: {e}"));
        let v = scene.lattice.volume();
        assert!((v / 1e-3 - 1.0).abs() < 0.01, "case {case}: {v} m³");
        let sim = scene.simulation(Some(1)).expect("pool");
        let b = surface(&sim);
        let m = b.mesh();
        assert!(m.open_edges().is_empty(), "case {case}");
        assert_eq!(euler_characteristic(m), 2, "case {case}");
        let pos = m.positions(&sim.state.pos);
        let lo = Vec3::from_array(o);
        let (min, max) = pos.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(a, b), &q| (a.min(q), b.max(q)),
        );
        let tolerance = (p / 10.0) as f32;
        assert!(
            (min - lo).abs().max_element() < tolerance
                && (max - (lo + Vec3::splat(0.1))).abs().max_element() < tolerance,
            "case {case}: the surface spans {min} to {max}, the cube {lo} to {}",
            lo + Vec3::splat(0.1)
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Two boxes 0.1 m wide, the lower 0.102 m tall (its top between two of the grid's planes
/// at a spacing of 5 mm: the grid starts at the mesh's lowest corner), the upper a cube
/// `gap` [m] above it, as an OBJ file.
fn two_cubes(dir: &Path, gap: f64) -> PathBuf {
    let cube = TriMesh::unit_cube();
    let mut both = TriMesh::default();
    for (lift, height) in [(0.0, 0.102), (0.102 + gap, 0.1)] {
        let base = both.vertices.len() as u32;
        both.vertices.extend(
            cube.vertices
                .iter()
                .map(|v| *v * DVec3::new(0.1, height, 0.1) + DVec3::new(0.0, lift, 0.0)),
        );
        both.triangles
            .extend(cube.triangles.iter().map(|t| t.map(|v| v + base)));
    }
    let path = dir.join(format!("two-cubes-{gap}.obj"));
    std::fs::write(&path, obj_text(&both)).expect("write the mesh");
    path
}

/// Parts of a mesh closer than the lattice resolves (here 1.4 spacings apart, a plane of
/// the grid between them with cells holding both) share the
/// particles between them and are one piece: the lattice says so, rather than leave the
/// user to find one cube hanging over the other; parts 3 spacings apart are two pieces,
/// and the shipped shapes (a ball, a ring, an organ-like body) are parts of their own.
#[test]
fn parts_closer_than_the_lattice_resolves_are_reported_joined() {
    use sectio_core::pieces::{JoinedParts, joined_parts};
    let dir = std::env::temp_dir().join(format!("sectio-joined-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let p = 0.005;
    let scene = |gap: f64| {
        let text = format!(
            "[object]\nmesh = {:?}\nstep = {p}\norigin = [0.0, 0.0, 0.0]\n[world]\nroom = {{ min = [-1.0, -1.0, -1.0], max = [1.0, 1.0, 1.0] }}\n",
            two_cubes(&dir, gap).to_string_lossy()
        );
        must(Scene::parse(&text, Path::new("two.toml"), "two").map_err(|e| e.to_string()))
    };
    let close = scene(1.4 * p);
    let sim = close.simulation(Some(1)).expect("pool");
    assert_eq!(
        sim.pieces().len(),
        1,
        "joined through the particles in the gap"
    );
    assert_eq!(
        joined_parts(&sim.lattice, &sim.state.alive),
        [JoinedParts {
            body: 0,
            parts: 2,
            pieces: 1
        }]
    );
    let apart = scene(3.0 * p);
    let sim = apart.simulation(Some(1)).expect("pool");
    assert_eq!(sim.pieces().len(), 2);
    assert!(joined_parts(&sim.lattice, &sim.state.alive).is_empty());
    for name in ["sphere-cut.toml", "nut.toml", "organ.toml"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenes")
            .join(name);
        let sim = must(Scene::load(&path).map_err(|e| e.to_string()))
            .simulation(Some(1))
            .expect("pool");
        assert!(
            joined_parts(&sim.lattice, &sim.state.alive).is_empty(),
            "{name}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Objects start the contact distance apart; for shapes, their particles, not their
/// boxes: two balls whose boxes overlap at a corner are apart (refused before), two balls
/// that overlap are refused.
#[test]
fn shapes_start_apart_by_their_particles_not_their_boxes() {
    let sphere = meshes().join("sphere.ply");
    let scale = R / 2.0 / 127.0; // the file's radius is 127 units: a ball of 5 cm
    let two = |offset: [f64; 3]| {
        let text = format!(
            "[[objects]]\nmesh = {sphere:?}\nscale = {scale}\nstep = 0.01\norigin = [0.0, 0.0, 0.0]\n\
             [[objects]]\nmesh = {sphere:?}\nscale = {scale}\nstep = 0.01\norigin = {offset:?}\n\
             [world]\nroom = {{ min = [-1.0, -1.0, -1.0], max = [1.0, 1.0, 1.0] }}\n"
        );
        Scene::parse(&text, Path::new("two.toml"), "two").map_err(|e| e.to_string())
    };
    // Boxes 0.1 m wide, overlapping by 1 cm along each axis; the balls' centres 15.6 cm
    // apart, their particles at least 5 cm.
    let corner = must(two([0.09, 0.09, 0.09]));
    assert_eq!(corner.simulation(Some(1)).expect("pool").pieces().len(), 2);
    let e = two([0.06, 0.0, 0.0]).expect_err("overlapping balls");
    assert!(
        e.contains("objects[1].origin") && e.contains("has particles") && e.contains("objects[0]"),
        "{e}"
    );
}
