//! What a headless run writes: `summary.json`, and frames as VTK XML unstructured grids
//! (`frames/NNNNNN.vtu`, listed with their times in `frames.pvd`) that ParaView opens.
//!
//! A frame holds the particles as points (point data `velocity` and `piece`) and every
//! alive spring once as a line cell (cell data `kind`: 0 structural, 1 shear, 2 bend).
//! Arrays go in one raw appended block with 64-bit length headers: compact and fast to
//! write, and read by ParaView and by `vtk`/`meshio`.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use sectio_core::SpringCounts;
use sectio_core::lattice::{SpringKind, kind_of_bit};
use sectio_core::pieces::PieceMetrics;
use sectio_core::sim::{CutTotals, Simulation};
use serde::Serialize;

#[derive(Serialize)]
pub struct Summary {
    pub scene: String,
    pub particles: u64,
    pub springs: SpringCounts,
    pub steps: u64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub pieces: Vec<PieceMetrics>,
    pub max_speed: f64,
    pub kinetic_energy: f64,
    pub finite: bool,
    pub inside_room: bool,
    pub integrator: &'static str,
    pub cut_algorithm: &'static str,
    /// Backend and device that ran it.
    pub engine: String,
    pub cuts: CutTotals,
    /// Why the run stopped early, if it did.
    pub error: Option<String>,
    /// Scripted actions that could not be carried out.
    pub action_errors: Vec<String>,
}

impl Summary {
    pub fn of(sim: &Simulation, scene: &str, wall_time_s: f64, error: Option<String>) -> Summary {
        let s = &sim.state;
        let room = sim.params.world.room;
        Summary {
            scene: scene.to_string(),
            particles: s.len() as u64,
            springs: sim.spring_counts(),
            steps: s.steps,
            sim_time_s: s.time,
            wall_time_s,
            pieces: sim.piece_metrics(),
            max_speed: s.max_speed(),
            kinetic_energy: s.kinetic_energy(sim.params.particle_mass),
            finite: s.is_finite(),
            inside_room: s.pos.iter().all(|p| room.contains(p)),
            integrator: sim.params.solver.integrator.name(),
            cut_algorithm: sim.cut_algorithm.name(),
            engine: sim.engine_description(),
            cuts: sim.totals,
            error,
            action_errors: sim.action_errors.clone(),
        }
    }
}

pub fn write_json(path: &Path, value: &impl Serialize) -> std::io::Result<()> {
    let f = BufWriter::new(std::fs::File::create(path)?);
    serde_json::to_writer_pretty(f, value).map_err(std::io::Error::other)
}

/// Appended binary arrays with their XML descriptions.
struct Appended {
    xml: String,
    data: Vec<u8>,
}

impl Appended {
    fn array(&mut self, vtk_type: &str, name: &str, components: usize, bytes: &[u8]) {
        self.xml.push_str(&format!(
            "<DataArray type=\"{vtk_type}\" Name=\"{name}\" NumberOfComponents=\"{components}\" format=\"appended\" offset=\"{}\"/>\n",
            self.data.len()
        ));
        self.data
            .extend_from_slice(&(bytes.len() as u64).to_le_bytes());
        self.data.extend_from_slice(bytes);
    }
}

fn f32_bytes(v: impl Iterator<Item = f32>) -> Vec<u8> {
    v.flat_map(f32::to_le_bytes).collect()
}

/// Write one frame of the simulation as a `.vtu` file.
pub fn write_vtu(path: &Path, sim: &Simulation) -> std::io::Result<()> {
    let (lat, s) = (&sim.lattice, &sim.state);
    let n = s.len();
    let mut conn: Vec<u8> = Vec::new();
    let mut kinds: Vec<u8> = Vec::new();
    for i in 0..n {
        let mut bits = s.alive[i] & 0x0055_5555; // even bits: each spring once
        while bits != 0 {
            let b = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let j = (i as isize + lat.index_offset(b)) as usize;
            conn.extend_from_slice(&(i as i64).to_le_bytes());
            conn.extend_from_slice(&(j as i64).to_le_bytes());
            kinds.push(match kind_of_bit(b) {
                SpringKind::Structural => 0,
                SpringKind::Shear => 1,
                SpringKind::Bend => 2,
            });
        }
    }
    let cells = kinds.len();
    let mut ap = Appended {
        xml: String::new(),
        data: Vec::new(),
    };
    let mut xml = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n<UnstructuredGrid>\n<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{cells}\">\n"
    );
    ap.array(
        "Float32",
        "velocity",
        3,
        &f32_bytes(s.vel.iter().flat_map(|v| v.to_array())),
    );
    let pieces: Vec<u8> = s
        .piece
        .iter()
        .flat_map(|p| (*p as i32).to_le_bytes())
        .collect();
    ap.array("Int32", "piece", 1, &pieces);
    xml.push_str("<PointData Vectors=\"velocity\" Scalars=\"piece\">\n");
    xml.push_str(&std::mem::take(&mut ap.xml));
    xml.push_str("</PointData>\n<CellData Scalars=\"kind\">\n");
    ap.array("UInt8", "kind", 1, &kinds);
    xml.push_str(&std::mem::take(&mut ap.xml));
    xml.push_str("</CellData>\n<Points>\n");
    ap.array(
        "Float32",
        "Points",
        3,
        &f32_bytes(s.pos.iter().flat_map(|v| v.to_array())),
    );
    xml.push_str(&std::mem::take(&mut ap.xml));
    xml.push_str("</Points>\n<Cells>\n");
    ap.array("Int64", "connectivity", 1, &conn);
    let offsets: Vec<u8> = (1..=cells)
        .flat_map(|c| (2 * c as i64).to_le_bytes())
        .collect();
    ap.array("Int64", "offsets", 1, &offsets);
    ap.array("UInt8", "types", 1, &vec![3u8; cells]); // VTK_LINE
    xml.push_str(&std::mem::take(&mut ap.xml));
    xml.push_str("</Cells>\n</Piece>\n</UnstructuredGrid>\n<AppendedData encoding=\"raw\">\n_");
    let mut f = BufWriter::new(std::fs::File::create(path)?);
    f.write_all(xml.as_bytes())?;
    f.write_all(&ap.data)?;
    f.write_all(b"\n</AppendedData>\n</VTKFile>\n")?;
    f.flush()
}

/// Frames written so far, for `frames.pvd`.
#[derive(Default)]
pub struct FrameLog {
    pub entries: Vec<(f64, PathBuf)>,
}

impl FrameLog {
    pub fn write_pvd(&self, path: &Path) -> std::io::Result<()> {
        let mut f = BufWriter::new(std::fs::File::create(path)?);
        writeln!(
            f,
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n<Collection>"
        )?;
        for (t, file) in &self.entries {
            writeln!(
                f,
                "<DataSet timestep=\"{t}\" part=\"0\" file=\"{}\"/>",
                file.display()
            )?;
        }
        writeln!(f, "</Collection>\n</VTKFile>")?;
        f.flush()
    }
}
