//! What a headless run writes: `summary.json`, and frames as VTK XML unstructured grids
//! (`frames/NNNNNN.vtu`, listed with their times in `frames.pvd`) that ParaView opens.
//!
//! A frame holds the particles as points (point data `velocity` and `piece`) and every
//! alive spring once as a line cell (cell data `kind`: 0 structural, 1 shear, 2 bend).
//!
//! # Decision: streamed, compressed, appended
//!
//! A frame is VTK's binary appended form with zlib compression (`vtkZLibDataCompressor`,
//! 1 MiB blocks), as ParaView writes it. It is written as it is generated: each array's
//! bytes are compressed a few blocks at a time (in parallel) and go straight to the file,
//! and the two things known only at the end (each array's block sizes and its offset in
//! the appended data) are fixed-width placeholders patched in place. So a frame needs a
//! few MiB of memory whatever the lattice (the first version built the whole file in
//! memory: 2.8 GB and 19.5 s at 4M particles). Indices are 32-bit (the particle limit
//! keeps them so), which halves the largest arrays.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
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
    /// The step \[s\] and its integrations (the scene's `solver.dt` and `substeps`); the
    /// step as the f32's shortest decimal (2e-4, not 0.000199999995), so that JSON and
    /// Python read the same number.
    pub dt_s: f64,
    pub substeps: u32,
    /// The large-step solver's sweeps per integration; null for an explicit integrator.
    pub iterations: Option<u32>,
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
        let solver = &sim.params.solver;
        Summary {
            scene: scene.to_string(),
            particles: sim.lattice.present() as u64,
            springs: sim.spring_counts(),
            steps: s.steps,
            sim_time_s: s.time,
            wall_time_s,
            pieces: sim.piece_metrics(),
            max_speed: s.max_speed(),
            kinetic_energy: s.kinetic_energy(),
            finite: s.is_finite(),
            inside_room: s.pos.iter().all(|p| room.contains(p)),
            integrator: solver.integrator.name(),
            dt_s: solver
                .dt
                .to_string()
                .parse()
                .unwrap_or(f64::from(solver.dt)),
            substeps: solver.integrations,
            iterations: (!solver.integrator.is_explicit()).then_some(solver.iterations),
            cut_algorithm: sim.cut_algorithm.name(),
            engine: sim.engine_description(),
            cuts: sim.totals,
            error,
            action_errors: sim.action_errors.clone(),
        }
    }
}

pub fn write_json(path: &Path, value: &impl Serialize) -> std::io::Result<()> {
    write_whole(path, |f| {
        serde_json::to_writer_pretty(f, value).map_err(std::io::Error::other)
    })
}

/// Writes the file at `path` through `write`, all or nothing: into a temporary file beside
/// it (`.NAME.PID.part`), renamed over `path` once complete, so that a write that fails
/// (a full disk, a size limit, an error midway) leaves the file that was there, or none,
/// never part of one. A path that names something other than a regular file (a device
/// such as /dev/null, a pipe, a link) is written in place, as it is. The buffer is
/// flushed here, its error returned: `write` need not flush.
pub fn write_whole<E: From<std::io::Error>>(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), E> {
    let in_place = std::fs::symlink_metadata(path).is_ok_and(|m| !m.is_file());
    let name = path.file_name().filter(|_| !in_place);
    let Some(name) = name else {
        let mut f = BufWriter::with_capacity(1 << 20, File::create(path)?);
        write(&mut f)?;
        return Ok(f.flush()?);
    };
    let mut part = std::ffi::OsString::from(".");
    part.push(name);
    part.push(format!(".{}.part", std::process::id()));
    let part = path.with_file_name(part);
    let result = (|| {
        let mut f = BufWriter::with_capacity(1 << 20, File::create(&part)?);
        write(&mut f)?;
        f.into_inner().map_err(|e| e.into_error())?;
        std::fs::rename(&part, path)?;
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&part);
    }
    result
}

/// Uncompressed bytes per zlib block of a frame's arrays.
const BLOCK: usize = 1 << 20;
/// Blocks compressed at once, on every core, before they are written in order.
const BATCH_BLOCKS: usize = 8;

/// The arrays of one frame, in file order: (VTK type, name, components, uncompressed bytes).
struct ArraySpec {
    vtk_type: &'static str,
    name: &'static str,
    components: usize,
    bytes: u64,
}

/// One array being written: raw bytes come in through [`ArrayWriter::push`], leave as zlib
/// blocks, and the block-size header (written as a placeholder first, since its sizes are
/// known only after compressing) is patched at the end.
struct ArrayWriter<'a> {
    file: &'a mut BufWriter<File>,
    header_at: u64,
    sizes: Vec<u64>,
    raw: Vec<u8>,
    blocks: u64,
    level: flate2::Compression,
}

impl<'a> ArrayWriter<'a> {
    fn start(file: &'a mut BufWriter<File>, bytes: u64) -> std::io::Result<Self> {
        // An empty array has no block (header [0, BLOCK, 0]), as VTK writes it.
        let blocks = bytes.div_ceil(BLOCK as u64);
        let header_at = file.stream_position()?;
        file.write_all(&vec![0u8; 8 * (3 + blocks as usize)])?;
        Ok(ArrayWriter {
            file,
            header_at,
            sizes: Vec::new(),
            raw: Vec::with_capacity(BLOCK * BATCH_BLOCKS),
            blocks,
            level: flate2::Compression::fast(),
        })
    }

    /// A vector array as VTK interleaves it: x, y, z of each point.
    /// The vectors of the particles `present` (those that exist: absent grid positions
    /// are not written).
    fn push_vec3s(&mut self, v: &sectio_core::Vec3s, present: &[u32]) -> std::io::Result<()> {
        for &i in present {
            let i = i as usize;
            let mut point = [0u8; 12];
            for (k, c) in v.get(i).to_array().iter().enumerate() {
                point[4 * k..4 * k + 4].copy_from_slice(&c.to_le_bytes());
            }
            self.push(&point)?;
        }
        Ok(())
    }

    fn push(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.raw.extend_from_slice(bytes);
        if self.raw.len() >= BLOCK * BATCH_BLOCKS {
            self.compress(false)?;
        }
        Ok(())
    }

    /// Compress whole blocks (all that is left when `last`) in parallel and write them.
    fn compress(&mut self, last: bool) -> std::io::Result<()> {
        let whole = if last {
            self.raw.len()
        } else {
            self.raw.len() / BLOCK * BLOCK
        };
        let level = self.level;
        let packed: Vec<std::io::Result<Vec<u8>>> = self.raw[..whole]
            .par_chunks(BLOCK)
            .map(|block| {
                let mut z = flate2::write::ZlibEncoder::new(Vec::new(), level);
                z.write_all(block)?;
                z.finish()
            })
            .collect();
        for block in packed {
            let block = block?;
            self.sizes.push(block.len() as u64);
            self.file.write_all(&block)?;
        }
        self.raw.drain(..whole);
        Ok(())
    }

    fn finish(mut self, bytes: u64) -> std::io::Result<()> {
        self.compress(true)?;
        if self.sizes.len() as u64 != self.blocks {
            return Err(std::io::Error::other(format!(
                "a frame array came out as {} blocks, {} were planned",
                self.sizes.len(),
                self.blocks
            )));
        }
        let last = match self.blocks {
            0 => 0,
            n => bytes - (n - 1) * BLOCK as u64,
        };
        let mut header = vec![self.blocks, BLOCK as u64, last];
        header.extend(&self.sizes);
        let end = self.file.stream_position()?;
        self.file.seek(SeekFrom::Start(self.header_at))?;
        for v in header {
            self.file.write_all(&v.to_le_bytes())?;
        }
        self.file.seek(SeekFrom::Start(end))?;
        Ok(())
    }
}

/// Alive springs of a state, each once (its even bit), as (lower end, higher end, kind).
fn springs(
    lat: &sectio_core::Lattice,
    s: &sectio_core::State,
) -> impl Iterator<Item = (u32, u32, u8)> {
    (0..s.len()).flat_map(move |i| {
        let mut bits = s.alive[i] & EVEN_BITS;
        std::iter::from_fn(move || {
            if bits == 0 {
                return None;
            }
            let b = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let j = (i as isize + lat.index_offset(b)) as usize;
            let kind = match kind_of_bit(b) {
                SpringKind::Structural => 0,
                SpringKind::Shear => 1,
                SpringKind::Bend => 2,
            };
            Some((i as u32, j as u32, kind))
        })
    })
}

/// Each spring once: the bits with an even index.
const EVEN_BITS: u32 = 0x0055_5555;

/// The arrays of a frame with `n` points and `cells` springs; connectivity and offsets are
/// 32-bit while the indices fit (every lattice the limit allows).
fn frame_arrays(n: u64, cells: u64) -> [ArraySpec; 7] {
    let spec = |vtk_type, name, components, bytes| ArraySpec {
        vtk_type,
        name,
        components,
        bytes,
    };
    [
        spec("Float32", "velocity", 3, 12 * n),
        spec("Int32", "piece", 1, 4 * n),
        spec("UInt8", "kind", 1, cells),
        spec("Float32", "Points", 3, 12 * n),
        spec("Int32", "connectivity", 1, 8 * cells),
        spec("Int32", "offsets", 1, 4 * cells),
        spec("UInt8", "types", 1, cells),
    ]
}

/// Write one frame of the simulation as a `.vtu` file: VTK XML, binary appended, zlib
/// compressed, streamed (memory: a few compression blocks, whatever the lattice).
pub fn write_vtu(path: &Path, sim: &Simulation) -> std::io::Result<()> {
    let (lat, s) = (&sim.lattice, &sim.state);
    // Points are the particles that exist, numbered in order (a scene of several objects
    // has grid positions with none: `flags::ABSENT`).
    let present: Vec<u32> = (0..s.len() as u32)
        .filter(|&i| !s.is_absent(i as usize))
        .collect();
    let mut point_of = vec![u32::MAX; s.len()];
    for (k, &i) in present.iter().enumerate() {
        point_of[i as usize] = k as u32;
    }
    let n = present.len() as u64;
    let cells: u64 = s
        .alive
        .iter()
        .map(|m| u64::from((m & EVEN_BITS).count_ones()))
        .sum();
    if n > i32::MAX as u64 || 2 * cells > i32::MAX as u64 {
        return Err(std::io::Error::other(
            "the frame's indices do not fit in 32 bits",
        ));
    }
    let arrays = frame_arrays(n, cells);
    // Offsets are known only as the data is written: the XML gets fixed-width room for
    // them, patched at the end.
    const OFFSET_WIDTH: usize = 20;
    let array_xml = |a: &ArraySpec| {
        format!(
            "<DataArray type=\"{}\" Name=\"{}\" NumberOfComponents=\"{}\" format=\"appended\" offset=\"{}\"/>\n",
            a.vtk_type,
            a.name,
            a.components,
            " ".repeat(OFFSET_WIDTH)
        )
    };
    let mut xml = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\" compressor=\"vtkZLibDataCompressor\">\n<UnstructuredGrid>\n<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{cells}\">\n"
    );
    let mut offset_at = Vec::new();
    let mut add = |xml: &mut String, a: &ArraySpec| {
        let line = array_xml(a);
        let at = xml.len() + line.find("offset=\"").unwrap_or(0) + "offset=\"".len();
        offset_at.push(at);
        xml.push_str(&line);
    };
    xml.push_str("<PointData Vectors=\"velocity\" Scalars=\"piece\">\n");
    add(&mut xml, &arrays[0]);
    add(&mut xml, &arrays[1]);
    xml.push_str("</PointData>\n<CellData Scalars=\"kind\">\n");
    add(&mut xml, &arrays[2]);
    xml.push_str("</CellData>\n<Points>\n");
    add(&mut xml, &arrays[3]);
    xml.push_str("</Points>\n<Cells>\n");
    for a in &arrays[4..] {
        add(&mut xml, a);
    }
    xml.push_str("</Cells>\n</Piece>\n</UnstructuredGrid>\n<AppendedData encoding=\"raw\">\n_");
    write_whole(path, |f| {
        f.write_all(xml.as_bytes())?;
        let data_start = xml.len() as u64;
        let mut offsets = Vec::new();
        for a in &arrays {
            offsets.push(f.stream_position()? - data_start);
            let mut w = ArrayWriter::start(f, a.bytes)?;
            match a.name {
                "velocity" => w.push_vec3s(&s.vel, &present)?,
                "Points" => w.push_vec3s(&s.pos, &present)?,
                "piece" => {
                    for &i in &present {
                        w.push(&(s.piece[i as usize] as i32).to_le_bytes())?;
                    }
                }
                "kind" => {
                    for (_, _, kind) in springs(lat, s) {
                        w.push(&[kind])?;
                    }
                }
                "connectivity" => {
                    for (i, j, _) in springs(lat, s) {
                        w.push(&(point_of[i as usize] as i32).to_le_bytes())?;
                        w.push(&(point_of[j as usize] as i32).to_le_bytes())?;
                    }
                }
                "offsets" => {
                    for c in 1..=cells {
                        w.push(&((2 * c) as i32).to_le_bytes())?;
                    }
                }
                _ => {
                    // "types": VTK_LINE, in pieces of a block.
                    let line = vec![3u8; BLOCK];
                    let mut left = cells as usize;
                    while left > 0 {
                        let k = left.min(BLOCK);
                        w.push(&line[..k])?;
                        left -= k;
                    }
                }
            }
            w.finish(a.bytes)?;
        }
        f.write_all(b"\n</AppendedData>\n</VTKFile>\n")?;
        for (at, offset) in offset_at.iter().zip(offsets) {
            let text = format!("{offset:<OFFSET_WIDTH$}");
            f.seek(SeekFrom::Start(*at as u64))?;
            f.write_all(text.as_bytes())?;
        }
        Ok(())
    })
}

/// One array as VTK's zlib-compressed binary form (`vtkZLibDataCompressor`): the block
/// header (count, block size, last block's size, each block's compressed size, UInt64)
/// and the blocks.
fn compressed_array(bytes: &[u8]) -> std::io::Result<Vec<u8>> {
    let blocks: Vec<Vec<u8>> = bytes
        .par_chunks(BLOCK)
        .map(|block| {
            let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
            z.write_all(block)?;
            z.finish()
        })
        .collect::<std::io::Result<_>>()?;
    let last = match blocks.len() {
        0 => 0,
        n => bytes.len() - (n - 1) * BLOCK,
    };
    let mut out = Vec::new();
    for v in [blocks.len(), BLOCK, last] {
        out.extend((v as u64).to_le_bytes());
    }
    for b in &blocks {
        out.extend((b.len() as u64).to_le_bytes());
    }
    for b in blocks {
        out.extend(b);
    }
    Ok(out)
}

/// Write a surface as a `.vtp` file (VTK XML PolyData, binary appended, zlib compressed,
/// as the frames): points, each once, with their normals (`normal`), triangles with their
/// piece (`piece`) and whether each is a cut face (`cut_face`, 0 or 1).
pub fn write_vtp(path: &Path, frame: &crate::meshes::SurfaceFrame) -> std::io::Result<()> {
    let surface = frame.shared_points();
    let (n, m) = (surface.positions.len(), surface.triangles.len());
    if 3 * m > i32::MAX as usize {
        return Err(std::io::Error::other(
            "the surface's indices do not fit in 32 bits",
        ));
    }
    let vec3 = |v: &[glam::Vec3]| -> Vec<u8> {
        v.iter()
            .flat_map(|p| p.to_array())
            .flat_map(f32::to_le_bytes)
            .collect()
    };
    let int32 =
        |v: &mut dyn Iterator<Item = i32>| -> Vec<u8> { v.flat_map(i32::to_le_bytes).collect() };
    // (section, VTK type, name, components, raw bytes), in file order.
    let arrays: [(&str, &str, &str, usize, Vec<u8>); 6] = [
        ("PointData", "Float32", "normal", 3, vec3(&surface.normals)),
        (
            "CellData",
            "Int32",
            "piece",
            1,
            int32(&mut frame.piece.iter().map(|&p| p as i32)),
        ),
        (
            "CellData",
            "UInt8",
            "cut_face",
            1,
            frame.cut.iter().map(|&c| u8::from(c)).collect(),
        ),
        ("Points", "Float32", "Points", 3, vec3(&surface.positions)),
        (
            "Polys",
            "Int32",
            "connectivity",
            1,
            int32(&mut surface.triangles.iter().flatten().map(|&v| v as i32)),
        ),
        (
            "Polys",
            "Int32",
            "offsets",
            1,
            int32(&mut (1..=m as i32).map(|k| 3 * k)),
        ),
    ];
    let mut xml = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\" compressor=\"vtkZLibDataCompressor\">\n<PolyData>\n<Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"0\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"{m}\">\n"
    );
    let mut data = Vec::new();
    let mut open: Option<&str> = None;
    for (section, vtk_type, name, components, raw) in &arrays {
        if open != Some(section) {
            if let Some(s) = open {
                xml += &format!("</{s}>\n");
            }
            xml += &match *section {
                "PointData" => "<PointData Normals=\"normal\">\n".to_string(),
                "CellData" => "<CellData Scalars=\"piece\">\n".to_string(),
                s => format!("<{s}>\n"),
            };
            open = Some(section);
        }
        xml += &format!(
            "<DataArray type=\"{vtk_type}\" Name=\"{name}\" NumberOfComponents=\"{components}\" format=\"appended\" offset=\"{}\"/>\n",
            data.len()
        );
        data.extend(compressed_array(raw)?);
    }
    if let Some(s) = open {
        xml += &format!("</{s}>\n");
    }
    xml += "</Piece>\n</PolyData>\n<AppendedData encoding=\"raw\">\n_";
    write_whole(path, |f| {
        f.write_all(xml.as_bytes())?;
        f.write_all(&data)?;
        f.write_all(b"\n</AppendedData>\n</VTKFile>\n")
    })
}

/// Frames written so far, for `frames.pvd`.
#[derive(Default)]
pub struct FrameLog {
    pub entries: Vec<(f64, PathBuf)>,
}

impl FrameLog {
    pub fn write_pvd(&self, path: &Path) -> std::io::Result<()> {
        write_whole(path, |f| {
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
            writeln!(f, "</Collection>\n</VTKFile>")
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_that_fails_midway_leaves_the_file_that_was_there() {
        let dir = std::env::temp_dir().join(format!("sectio-whole-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("keep.obj");
        std::fs::write(&path, "the user's work").expect("old");
        let failed = write_whole(&path, |f| {
            f.write_all(b"half of a new ")?;
            Err(std::io::Error::other("the disk is full"))
        });
        assert!(failed.is_err());
        assert_eq!(
            std::fs::read_to_string(&path).expect("read"),
            "the user's work"
        );
        let left: Vec<_> = std::fs::read_dir(&dir).expect("list").collect();
        assert_eq!(left.len(), 1, "no part file left behind");
        write_whole(&path, |f| f.write_all(b"new")).expect("write");
        assert_eq!(std::fs::read_to_string(&path).expect("read"), "new");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
