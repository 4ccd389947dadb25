//! `sectio._sectio`: the native half of the Python package (the pure-Python half, `sweeps`
//! and the re-exports, is `python/sectio/`).
//!
//! Three classes, `PyScene`, `PySimulation`, `PyBlade`, and `run`, each a thin skin
//! over the Rust API the command line uses: a scene is parsed by `Scene::parse`, `run` is
//! `sectio::run::simulate`, summaries are `sectio::output::Summary` as JSON. Nothing is
//! computed twice, so Python and the command line agree by construction.
//!
//! # Decisions
//!
//! - **The GIL is released for everything that takes time** (stepping, runs, read-backs).
//!   A simulation lives in a `Mutex`; every method takes that lock *without* the GIL
//!   (inside `Python::detach`) and converts to Python objects after letting it go. A thread
//!   never waits for the lock while holding the GIL, so a second Python thread calling into
//!   a simulation that is stepping waits for it instead of deadlocking with it.
//! - **Long steps stay interruptible**: `step(n)` runs in slices of about 50 ms and checks
//!   for Ctrl+C between them (the GIL is taken only there).
//! - **Arrays are copied once**: the state is struct-of-arrays (x, y, z), NumPy wants
//!   `(N, 3)` rows, so `positions()` interleaves into one new `Vec` that NumPy adopts
//!   without a second copy (`PyArray1::from_vec`, then a reshape, which is a view).
//! - **Dictionaries go through JSON values** (`serde_json::Value`), the same serialisation
//!   as `summary.json`, so `summary()` and `run()` (the `Summary` that `simulate` wrote,
//!   returned, not read back) give that file's dictionary key for key.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use glam::Vec3;
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use sectio::meshes::{MeshFormat, SurfaceFrame};
use sectio::output::Summary;
use sectio::run::{RunArgs, check_threads, parse_backend, simulate};
use sectio_core::blade::Blade;
use sectio_core::engine::Backend;
use sectio_core::obstacle::BladeContact;
use sectio_core::ranges;
use sectio_core::scene::Scene;
use sectio_core::sim::{NamedBlade, Pace, Simulation, Stroke};
use sectio_core::state::flags;
use sectio_core::step::{DEFAULT_GRAB_STRENGTH, ExternalForce};
use sectio_core::surface::SurfaceBuilder;

/// Large arrays at staggered cache-line offsets, as in the `sectio` binary
/// (`sectio_core::alloc`). Only this module's own (Rust) allocations go through it.
#[global_allocator]
static ALLOC: sectio_core::alloc::Staggered = sectio_core::alloc::Staggered;

create_exception!(
    _sectio,
    SceneError,
    PyValueError,
    "A scene that cannot be used: the message names the file, line and column, the field, the value and what is allowed."
);
create_exception!(
    _sectio,
    BladeError,
    PyValueError,
    "A blade or blade move that breaks the rules a scene's blades follow."
);
create_exception!(
    _sectio,
    SimulationError,
    PyRuntimeError,
    "The simulation could not go on (it blew up, or the GPU failed)."
);

// ---------------------------------------------------------------------------------------
// Conversions

/// A JSON value as the Python object `json.loads` would give.
fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Number(n) => match (n.as_i64(), n.as_u64(), n.as_f64()) {
            (Some(i), _, _) => i.into_pyobject(py)?.into_any(),
            (None, Some(u), _) => u.into_pyobject(py)?.into_any(),
            (_, _, f) => PyFloat::new(py, f.unwrap_or(f64::NAN)).into_any(),
        },
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(json_to_py(py, item)?)?;
            }
            list.into_any()
        }
        Value::Object(map) => {
            let dict = PyDict::new(py);
            for (k, item) in map {
                dict.set_item(k, json_to_py(py, item)?)?;
            }
            dict.into_any()
        }
    })
}

/// Anything serde can write, as Python objects.
fn to_py<'py>(py: Python<'py>, value: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let v = serde_json::to_value(value).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    json_to_py(py, &v)
}

/// A Python value (dict, list, tuple, str, bool, int, float) as a TOML value; `at` names
/// where it sits, for the error.
fn py_to_toml(v: &Bound<'_, PyAny>, at: &str) -> PyResult<toml::Value> {
    if let Ok(d) = v.cast::<PyDict>() {
        let mut table = toml::Table::new();
        for (k, item) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                SceneError::new_err(format!("{at}: keys must be strings, not {k:?}"))
            })?;
            let inner = if at.is_empty() {
                key.clone()
            } else {
                format!("{at}.{key}")
            };
            table.insert(key, py_to_toml(&item, &inner)?);
        }
        return Ok(toml::Value::Table(table));
    }
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        let i: i64 = v.extract().map_err(|_| {
            SceneError::new_err(format!("{at}: value {v} does not fit a 64-bit integer"))
        })?;
        return Ok(toml::Value::Integer(i));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (k, item) in v.try_iter()?.enumerate() {
            items.push(py_to_toml(&item?, &format!("{at}.{k}"))?);
        }
        return Ok(toml::Value::Array(items));
    }
    // NumPy scalars and arrays: through Python's own numbers and lists.
    if v.hasattr("tolist")? {
        return py_to_toml(&v.call_method0("tolist")?, at);
    }
    Err(SceneError::new_err(format!(
        "{at}: value {v} of type {} cannot go into a scene: allowed dict, list, str, bool, int, float",
        v.get_type().name()?
    )))
}

/// A point in f32, as the simulation holds it (callers check it is finite).
fn vec3(v: [f64; 3]) -> Vec3 {
    Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

fn scene_error(e: impl std::fmt::Display) -> PyErr {
    SceneError::new_err(e.to_string())
}

fn sim_error(e: impl std::fmt::Display) -> PyErr {
    SimulationError::new_err(e.to_string())
}

// ---------------------------------------------------------------------------------------
// Scenes

/// A scene: the lattice, material, world, solver, blades and actions of a scene file.
#[pyclass(name = "Scene", module = "sectio", frozen)]
struct PyScene {
    scene: Scene,
    /// The TOML it was read from (for `with_values` and `to_toml`).
    text: String,
    /// Where it came from: the file, or `<toml>` / `<dict>`.
    source: PathBuf,
}

impl PyScene {
    fn parse(text: String, source: PathBuf, name: &str) -> PyResult<PyScene> {
        let scene = Scene::parse(&text, &source, name).map_err(scene_error)?;
        Ok(PyScene {
            scene,
            text,
            source,
        })
    }

    /// A scene from TOML this package wrote (from a dict, or with values set): its lines
    /// are not the user's, so an error names `label` and the field, without line:column.
    /// Mesh files are found relative to `base`.
    fn parse_generated(text: String, label: String, name: &str, base: &Path) -> PyResult<PyScene> {
        match Scene::parse_from(&text, Path::new(&label), name, base) {
            Ok(scene) => Ok(PyScene {
                scene,
                text,
                source: PathBuf::from(label),
            }),
            Err(e) if e.field.is_empty() => {
                Err(SceneError::new_err(format!("{label}: {}", e.message)))
            }
            Err(e) => Err(SceneError::new_err(format!(
                "{label}: {}: {}",
                e.field, e.message
            ))),
        }
    }
}

/// Set `value` at the dotted `key` (`material.youngs_modulus`, `blades.0.d`) of a TOML
/// document, tables by name, arrays by index; `None` removes the key. A missing key is
/// added (the scene's parser then says whether such a field exists, and which do); an
/// index past a list's end, a list the scene lacks, or a key below a plain value is an
/// error that says what is there.
fn set_dotted(doc: &mut toml::Table, key: &str, value: Option<toml::Value>) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!(
            "{key}: not a dotted scene key such as material.youngs_modulus or blades.0.d"
        ));
    }
    let mut whole = toml::Value::Table(std::mem::take(doc));
    let result = set_in(&mut whole, &parts, key, value);
    if let toml::Value::Table(t) = whole {
        *doc = t;
    }
    result
}

/// `set_dotted` below `here`, the value at the key's first parts (all but `parts`).
fn set_in(
    here: &mut toml::Value,
    parts: &[&str],
    key: &str,
    value: Option<toml::Value>,
) -> Result<(), String> {
    let (part, rest) = parts.split_first().expect("at least one part");
    let above = key[..key.len() - parts.join(".").len()].trim_end_matches('.');
    let here_path = |p: &str| {
        if above.is_empty() {
            p.to_string()
        } else {
            format!("{above}.{p}")
        }
    };
    let child = match here {
        toml::Value::Table(t) => {
            if rest.is_empty() {
                match value {
                    Some(v) => t.insert((*part).to_string(), v),
                    None => t.remove(*part),
                };
                return Ok(());
            }
            if !t.contains_key(*part) {
                if rest[0].parse::<usize>().is_ok() {
                    return Err(format!("{key}: the scene has no list {}", here_path(part)));
                }
                t.insert((*part).to_string(), toml::Value::Table(toml::Table::new()));
            }
            t.get_mut(*part).expect("present")
        }
        toml::Value::Array(items) => {
            let n = items.len();
            let range = format!("index 0 to {}", n.saturating_sub(1));
            let index: usize = part
                .parse()
                .map_err(|_| format!("{key}: {above} is a list of {n}: give an index ({range})"))?;
            if index >= n {
                return Err(format!(
                    "{key}: {above} has {n} entr{} ({range})",
                    if n == 1 { "y" } else { "ies" }
                ));
            }
            if rest.is_empty() {
                match value {
                    Some(v) => items[index] = v,
                    None => {
                        items.remove(index);
                    }
                }
                return Ok(());
            }
            &mut items[index]
        }
        other => {
            return Err(format!(
                "{key}: {above} is a value ({other}), not a table or a list"
            ));
        }
    };
    set_in(child, rest, key, value)
}

#[pymethods]
impl PyScene {
    /// Read a scene file (TOML). Raises SceneError with file:line:column on a bad scene.
    #[staticmethod]
    fn from_file(path: PathBuf) -> PyResult<PyScene> {
        let text = sectio_core::scene::read_text(&path).map_err(scene_error)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        PyScene::parse(text, path, &name)
    }

    /// A scene from TOML text.
    #[staticmethod]
    #[pyo3(signature = (text, name = "scene"))]
    fn from_toml(text: String, name: &str) -> PyResult<PyScene> {
        PyScene::parse(text, PathBuf::from("<toml>"), name)
    }

    /// A scene from a dictionary shaped like the TOML file (`{"object": {"size": [...]}}`).
    #[staticmethod]
    #[pyo3(signature = (d, name = "scene"))]
    fn from_dict(d: &Bound<'_, PyDict>, name: &str) -> PyResult<PyScene> {
        let toml::Value::Table(table) = py_to_toml(d.as_any(), "")? else {
            unreachable!("a dict becomes a table")
        };
        let text = toml::to_string(&table).map_err(scene_error)?;
        PyScene::parse_generated(text, "<dict>".to_string(), name, Path::new(""))
    }

    /// A copy with some fields set, by dotted key: `{"material.youngs_modulus": 5e4,
    /// "blades.0.d": [0, 1, 0]}`; a value of None removes the key (`"material.preset":
    /// None`). Raises SceneError naming the key and what the scene has.
    #[pyo3(signature = (values, name = None))]
    fn with_values(&self, values: &Bound<'_, PyDict>, name: Option<&str>) -> PyResult<PyScene> {
        let mut doc: toml::Table = self.text.parse().map_err(scene_error)?;
        let mut shown = Vec::new();
        for (k, v) in values.iter() {
            let key: String = k
                .extract()
                .map_err(|_| SceneError::new_err(format!("scene keys are strings, not {k}")))?;
            let value = match v.is_none() {
                true => None,
                false => Some(py_to_toml(&v, &key)?),
            };
            set_dotted(&mut doc, &key, value).map_err(SceneError::new_err)?;
            shown.push(format!("{key} = {}", v.repr()?));
        }
        let text = toml::to_string(&doc).map_err(scene_error)?;
        let label = format!("{} with {}", self.source.display(), shown.join(", "));
        let base = self.source.parent().unwrap_or(Path::new(""));
        PyScene::parse_generated(text, label, name.unwrap_or(&self.scene.name), base)
    }

    /// The scene as TOML text (what `with_values` and `from_dict` parsed).
    fn to_toml(&self) -> String {
        self.text.clone()
    }

    #[getter]
    fn name(&self) -> String {
        self.scene.name.clone()
    }

    /// Where it came from: its file, `<toml>` or `<dict>`.
    #[getter]
    fn source(&self) -> PathBuf {
        self.source.clone()
    }

    /// Particles of the lattice (present ones).
    #[getter]
    fn particles(&self) -> usize {
        self.scene.lattice.present()
    }

    /// The integration step [s].
    #[getter]
    fn dt(&self) -> f64 {
        f64::from(self.scene.params.solver.dt)
    }

    /// The lattice spacing p [m].
    #[getter]
    fn spacing(&self) -> f64 {
        f64::from(self.scene.lattice.spacing)
    }

    /// The blades' names, in order (a blade's index is its place here).
    #[getter]
    fn blades(&self) -> Vec<String> {
        self.scene.blades.iter().map(|b| b.name.clone()).collect()
    }

    fn __repr__(&self) -> String {
        format!(
            "Scene({:?}, {} particles, dt = {} s, from {})",
            self.scene.name,
            self.scene.lattice.present(),
            self.scene.params.solver.dt,
            self.source.display()
        )
    }
}

/// A scene given as a Scene or as a path to a scene file.
fn scene_arg(scene: &Bound<'_, PyAny>) -> PyResult<Py<PyScene>> {
    if let Ok(s) = scene.cast::<PyScene>() {
        return Ok(s.clone().unbind());
    }
    match scene.extract::<PathBuf>() {
        Ok(path) => Py::new(scene.py(), PyScene::from_file(path)?),
        Err(_) => Err(PyTypeError::new_err(format!(
            "expected a sectio.Scene or a path to a scene file, not {}",
            scene.get_type().name()?
        ))),
    }
}

// ---------------------------------------------------------------------------------------
// Blades

/// A blade: the edge from A to B, its body `width` deep towards the direction point D
/// (behind the edge: it cuts moving away from D), moving in steps of `ds` (the same rules
/// as a scene's [[blades]]: width > 0, 0 < ds < width, A ≠ B, D off the edge's line).
#[pyclass(name = "Blade", module = "sectio", frozen)]
#[derive(Clone)]
struct PyBlade {
    blade: Blade,
    name: String,
    /// How it holds the material back while inside it (scenes' obstacle, friction,
    /// compliance).
    contact: BladeContact,
}

/// A blade's contact from the scene's keys and ranges (None: the scene's default).
fn make_contact(
    obstacle: bool,
    friction: Option<f64>,
    compliance: Option<f64>,
) -> PyResult<BladeContact> {
    let d = BladeContact::default();
    let within = |range: &ranges::FieldRange, name: &str, v: Option<f64>, default: f32| {
        v.map_or(Ok(default), |v| {
            range
                .check(v)
                .map(|v| v as f32)
                .map_err(|m| BladeError::new_err(format!("blade {name}: {m}")))
        })
    };
    Ok(BladeContact {
        enabled: obstacle,
        friction: within(&ranges::BLADE_FRICTION, "friction", friction, d.friction)?,
        compliance: within(
            &ranges::BLADE_COMPLIANCE,
            "compliance",
            compliance,
            d.compliance,
        )?,
    })
}

fn make_blade(a: [f64; 3], b: [f64; 3], d: [f64; 3], width: f64, ds: f64) -> PyResult<Blade> {
    ranges::BLADE_WIDTH
        .check(width)
        .map_err(|m| BladeError::new_err(format!("blade width: {m}")))?;
    Blade::new(vec3(a), vec3(b), vec3(d), width as f32, ds as f32)
        .map_err(|e| BladeError::new_err(e.to_string()))
}

#[pymethods]
impl PyBlade {
    /// obstacle: whether it holds the material back while inside it; friction (≥ 0, default
    /// 0.1) and compliance [m/N] (≥ 0, default 0: rigid) of that contact, as a scene's
    /// blades[i].obstacle, .friction and .compliance.
    #[new]
    #[pyo3(signature = (a, b, d, width = 0.05, ds = 0.005, name = "blade", obstacle = true, friction = None, compliance = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        a: [f64; 3],
        b: [f64; 3],
        d: [f64; 3],
        width: f64,
        ds: f64,
        name: &str,
        obstacle: bool,
        friction: Option<f64>,
        compliance: Option<f64>,
    ) -> PyResult<Self> {
        Ok(PyBlade {
            blade: make_blade(a, b, d, width, ds)?,
            name: name.to_string(),
            contact: make_contact(obstacle, friction, compliance)?,
        })
    }

    /// A preset placed for `scene`'s object: "above-diagonal" (over the top face, its edge
    /// along the top face's diagonal, cutting down), as scenes' `preset = ...`.
    #[staticmethod]
    #[pyo3(signature = (preset, scene, width = 0.05, ds = 0.005))]
    fn preset(preset: &str, scene: &Bound<'_, PyAny>, width: f64, ds: f64) -> PyResult<Self> {
        if preset != "above-diagonal" {
            return Err(BladeError::new_err(format!(
                "preset \"{preset}\" is not a blade preset: allowed [\"above-diagonal\"]"
            )));
        }
        let scene = scene_arg(scene)?;
        let (a, b, d) = sectio_core::scene::above_diagonal(&scene.get().scene.lattice);
        let f = |v: Vec3| [v.x as f64, v.y as f64, v.z as f64];
        Ok(PyBlade {
            blade: make_blade(f(a), f(b), f(d), width, ds)?,
            name: preset.to_string(),
            contact: BladeContact::default(),
        })
    }

    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }
    /// Edge end A (where the blade is now) [m].
    #[getter]
    fn a(&self) -> [f32; 3] {
        self.blade.a().to_array()
    }
    /// Edge end B [m].
    #[getter]
    fn b(&self) -> [f32; 3] {
        self.blade.b().to_array()
    }
    /// The unit direction d from the edge into the blade's body (it cuts along −d).
    #[getter]
    fn direction(&self) -> [f32; 3] {
        self.blade.direction().to_array()
    }
    /// The unit normal of its plane.
    #[getter]
    fn normal(&self) -> [f32; 3] {
        self.blade.normal().to_array()
    }
    #[getter]
    fn width(&self) -> f32 {
        self.blade.width()
    }
    #[getter]
    fn ds(&self) -> f32 {
        self.blade.ds()
    }
    /// How far it has moved along its direction since placed [m].
    #[getter]
    fn travel(&self) -> f32 {
        self.blade.travel()
    }
    /// Whether it holds the material back while inside it.
    #[getter]
    fn obstacle(&self) -> bool {
        self.contact.enabled
    }
    #[getter]
    fn friction(&self) -> f32 {
        self.contact.friction
    }
    /// [m/N]
    #[getter]
    fn compliance(&self) -> f32 {
        self.contact.compliance
    }

    fn __repr__(&self) -> String {
        format!(
            "Blade({:?}, a={:?}, b={:?}, direction={:?}, width={}, ds={})",
            self.name,
            self.blade.a().to_array(),
            self.blade.b().to_array(),
            self.blade.direction().to_array(),
            self.blade.width(),
            self.blade.ds()
        )
    }
}

// ---------------------------------------------------------------------------------------
// Simulations

struct Inner {
    sim: Simulation,
    /// The pieces' surface as last built: `surface()` remakes only the cells whose
    /// springs changed since.
    surfaces: SurfaceBuilder,
    scene: String,
    /// Wall time spent stepping [s], for the summary.
    wall: f64,
    /// Why stepping stopped, once it has (the summary's `error`).
    error: Option<String>,
}

impl Inner {
    /// The pieces' surface now, read back from the engine first.
    fn surface_frame(&mut self) -> Result<SurfaceFrame, sectio_core::EngineError> {
        self.sim.sync()?;
        Ok(SurfaceFrame::of_simulation(&self.sim, &mut self.surfaces))
    }
}

/// A running simulation of a scene.
#[pyclass(name = "Simulation", module = "sectio", frozen)]
struct PySimulation {
    inner: Mutex<Inner>,
}

impl PySimulation {
    /// Run `f` on the simulation with the GIL released (see the module docs). A
    /// simulation a panic interrupted is refused from then on: its state is half-updated.
    fn with<T: Send>(&self, py: Python<'_>, f: impl FnOnce(&mut Inner) -> T + Send) -> PyResult<T> {
        py.detach(|| match self.inner.lock() {
            Ok(mut guard) => Ok(f(&mut guard)),
            Err(_) => Err("the simulation stopped in the middle of a step (a panic, reported then): make a new one".to_string()),
        })
        .map_err(SimulationError::new_err)
    }

    /// The index of a blade given by index or name; a Blade is added under its name
    /// (refused if the simulation has a blade of that name: pass the name to move it).
    fn blade_index(&self, py: Python<'_>, blade: &Bound<'_, PyAny>) -> PyResult<usize> {
        if let Ok(b) = blade.cast::<PyBlade>() {
            let b = b.get().clone();
            return self
                .with(py, |s| {
                    if s.sim.blades.iter().any(|nb| nb.name == b.name) {
                        return Err(format!(
                            "the simulation already has a blade named {:?}: pass that name (or its index) to use it, or give the new Blade another name",
                            b.name
                        ));
                    }
                    s.sim.blades.push(NamedBlade {
                        name: b.name,
                        blade: b.blade,
                        contact: b.contact,
                    });
                    Ok(s.sim.blades.len() - 1)
                })?
                .map_err(BladeError::new_err);
        }
        let names: Vec<String> = self.with(py, |s| {
            s.sim.blades.iter().map(|b| b.name.clone()).collect()
        })?;
        if blade.is_instance_of::<PyBool>() {
            return Err(PyTypeError::new_err(
                "a blade is given by its index, its name or a sectio.Blade, not a bool",
            ));
        }
        if let Ok(i) = blade.extract::<i64>() {
            return match usize::try_from(i) {
                Ok(u) if u < names.len() => Ok(u),
                _ => Err(BladeError::new_err(format!(
                    "no blade number {i}: the simulation has {} ({names:?})",
                    names.len()
                ))),
            };
        }
        if let Ok(name) = blade.extract::<String>() {
            return names.iter().position(|n| *n == name).ok_or_else(|| {
                BladeError::new_err(format!("no blade named {name:?}: there are {names:?}"))
            });
        }
        Err(PyTypeError::new_err(
            "a blade is given by its index, its name or a sectio.Blade",
        ))
    }

    /// Particle indices, each checked against the lattice.
    fn particles(&self, py: Python<'_>, indices: Vec<i64>) -> PyResult<Vec<u32>> {
        let n = self.with(py, |s| s.sim.lattice.len())?;
        indices
            .into_iter()
            .map(|i| match usize::try_from(i) {
                Ok(u) if u < n => Ok(u as u32),
                _ => Err(PyValueError::new_err(format!(
                    "particle {i}: out of range: allowed 0 to {}",
                    n.saturating_sub(1)
                ))),
            })
            .collect()
    }

    /// Start `stroke` (its blade already resolved by `blade_index`).
    fn stroke(&self, py: Python<'_>, stroke: Stroke) -> PyResult<()> {
        self.with(py, |s| s.sim.start_stroke(stroke))?
            .map_err(|e| BladeError::new_err(e.to_string()))
    }
}

/// Interleave struct-of-arrays into (x, y, z) rows: the one copy of positions().
fn rows(v: &sectio_core::Vec3s) -> Vec<f32> {
    let mut out = vec![0.0; v.x.len() * 3];
    for (row, ((x, y), z)) in out.chunks_exact_mut(3).zip(v.x.iter().zip(&v.y).zip(&v.z)) {
        row.copy_from_slice(&[*x, *y, *z]);
    }
    out
}

fn to_array2<'py>(py: Python<'py>, flat: Vec<f32>) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let n = flat.len() / 3;
    PyArray1::from_vec(py, flat).reshape([n, 3])
}

/// `threads` as the command line checks `--threads`.
fn threads_arg(threads: Option<i64>) -> PyResult<Option<usize>> {
    let Some(t) = threads else { return Ok(None) };
    let err = |m: String| PyValueError::new_err(m.replace("--threads ", "threads "));
    let t = usize::try_from(t).map_err(|_| err(format!("--threads {t}: allowed 1 to 1024")))?;
    check_threads(Some(t)).map_err(err)?;
    Ok(Some(t))
}

/// `backend` by name; None: the scene's `solver.backend` (auto unless it says).
fn backend_arg(backend: Option<&str>, scene: &Scene) -> PyResult<Backend> {
    match backend {
        None => Ok(scene.backend),
        Some(name) => parse_backend(name)
            .map_err(|m| PyValueError::new_err(m.replace("--backend ", "backend "))),
    }
}

#[pymethods]
impl PySimulation {
    /// A simulation of `scene` (a Scene or a scene file) on `backend` ("cpu", "gpu" or
    /// "auto": a hardware GPU if there is one, else the CPU; None: the scene's
    /// solver.backend, auto unless it says) with `threads` CPU workers (None: the scene's
    /// solver.threads, else one per core).
    #[new]
    #[pyo3(signature = (scene, backend = None, threads = None))]
    fn new(
        py: Python<'_>,
        scene: &Bound<'_, PyAny>,
        backend: Option<&str>,
        threads: Option<i64>,
    ) -> PyResult<Self> {
        let scene = scene_arg(scene)?;
        let scene = &scene.get().scene;
        let backend = backend_arg(backend, scene)?;
        let threads = threads_arg(threads)?;
        let sim = py.detach(|| -> Result<Simulation, String> {
            sectio::run::check_memory(scene)?;
            let mut sim = scene.simulation(threads).map_err(|e| e.to_string())?;
            let engine = sectio_gpu::engine_for(backend).map_err(|e| e.to_string())?;
            sectio_gpu::install_engine(&mut sim, engine).map_err(|e| e.to_string())?;
            Ok(sim)
        });
        Ok(PySimulation {
            inner: Mutex::new(Inner {
                sim: sim.map_err(sim_error)?,
                surfaces: SurfaceBuilder::new(),
                scene: scene.name.clone(),
                wall: 0.0,
                error: None,
            }),
        })
    }

    /// Take `n` steps (the GIL is released; Ctrl+C stops between slices of about 50 ms).
    /// Raises SimulationError if it blows up; the simulation then stays where it stopped.
    #[pyo3(signature = (n = 1))]
    fn step(&self, py: Python<'_>, n: i64) -> PyResult<()> {
        let mut left = u64::try_from(n)
            .map_err(|_| PyValueError::new_err(format!("n {n}: allowed a whole number >= 0")))?;
        while left > 0 {
            let (done, result) = self.with(py, |s| {
                if let Some(e) = &s.error {
                    return (0, Err(format!("it stopped earlier: {e}")));
                }
                let started = Instant::now();
                let mut done = 0;
                let mut result = Ok(());
                while done < left {
                    if let Err(e) = s.sim.step() {
                        let e = e.to_string();
                        s.error = Some(e.clone());
                        result = Err(e);
                        break;
                    }
                    done += 1;
                    if started.elapsed() > Duration::from_millis(50) {
                        break;
                    }
                }
                s.wall += started.elapsed().as_secs_f64();
                (done, result)
            })?;
            result.map_err(sim_error)?;
            left -= done;
            if left > 0 {
                py.check_signals()?;
            }
        }
        Ok(())
    }

    /// Simulated time [s].
    #[getter]
    fn time(&self, py: Python<'_>) -> PyResult<f64> {
        self.with(py, |s| s.sim.state.time)
    }

    /// Steps taken.
    #[getter]
    fn steps(&self, py: Python<'_>) -> PyResult<u64> {
        self.with(py, |s| s.sim.state.steps)
    }

    /// The integration step [s].
    #[getter]
    fn dt(&self, py: Python<'_>) -> PyResult<f64> {
        self.with(py, |s| f64::from(s.sim.params.solver.dt))
    }

    /// Rows of positions() and the other per-particle arrays: every place of the lattice,
    /// absent ones included (see present()), so that a row's index is its particle's.
    #[getter]
    fn particles_count(&self, py: Python<'_>) -> PyResult<usize> {
        self.with(py, |s| s.sim.lattice.len())
    }

    /// Backend and device it runs on.
    #[getter]
    fn engine(&self, py: Python<'_>) -> PyResult<String> {
        self.with(py, |s| s.sim.engine_description())
    }

    /// Particle positions [m], an (N, 3) float32 array (a new array each call).
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let flat = self.with(py, |s| s.sim.sync().map(|()| rows(&s.sim.state.pos)))?;
        to_array2(py, flat.map_err(sim_error)?)
    }

    /// Particle velocities [m/s], an (N, 3) float32 array.
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let flat = self.with(py, |s| s.sim.sync().map(|()| rows(&s.sim.state.vel)))?;
        to_array2(py, flat.map_err(sim_error)?)
    }

    /// Each particle's mass [kg], an (N,) float32 array (0 at absent places).
    fn masses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let m = self.with(py, |s| s.sim.state.mass().to_vec())?;
        Ok(PyArray1::from_vec(py, m))
    }

    /// Which rows are particles, an (N,) bool array: a scene of several objects, or a
    /// shape, leaves places of its lattice empty (no mass, no springs, never drawn).
    fn present<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let p = self.with(py, |s| {
            (0..s.sim.lattice.len())
                .map(|i| s.sim.state.flags[i] & flags::ABSENT == 0)
                .collect::<Vec<bool>>()
        })?;
        Ok(PyArray1::from_vec(py, p))
    }

    /// Each particle's piece id, an (N,) uint32 array (4294967295 at absent places).
    fn piece_ids<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<u32>>> {
        let ids = self.with(py, |s| s.sim.state.piece.clone())?;
        Ok(PyArray1::from_vec(py, ids))
    }

    /// The pieces' surface now, as `sectio export` writes it: a dict of NumPy arrays,
    /// "points" (P, 3) float32 [m], each point once, "normals" (P, 3) float32 (unit; where
    /// faces meet at an angle, the mean of theirs), "triangles" (T, 3) uint32 indices into
    /// points, counter-clockwise seen from outside, and per triangle "piece" (T,) uint32
    /// (piece_ids()'s numbers) and "cut_face" (T,) bool. Each piece's triangles are a
    /// closed surface.
    fn surface<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let frame = self.with(py, Inner::surface_frame)?.map_err(sim_error)?;
        let shared = frame.shared_points();
        let flat = |v: &[Vec3]| v.iter().flat_map(|p| p.to_array()).collect::<Vec<f32>>();
        let triangles: Vec<u32> = shared.triangles.iter().flatten().copied().collect();
        let d = PyDict::new(py);
        d.set_item("points", to_array2(py, flat(&shared.positions))?)?;
        d.set_item("normals", to_array2(py, flat(&shared.normals))?)?;
        d.set_item(
            "triangles",
            PyArray1::from_vec(py, triangles).reshape([shared.triangles.len(), 3])?,
        )?;
        d.set_item("piece", PyArray1::from_vec(py, frame.piece))?;
        d.set_item("cut_face", PyArray1::from_vec(py, frame.cut))?;
        Ok(d)
    }

    /// Write the pieces' surface now to `path`, as `sectio export` does: VTP, OBJ, PLY or
    /// glTF (`format` "vtp", "obj", "ply" or "gltf"; None: the one `path`'s extension
    /// names). A file there is replaced only once the new one is whole.
    #[pyo3(signature = (path, format = None))]
    fn export(&self, py: Python<'_>, path: PathBuf, format: Option<&str>) -> PyResult<()> {
        let format =
            MeshFormat::choose(format, &path, "format", "path").map_err(PyValueError::new_err)?;
        let written = self.with(py, |s| s.surface_frame().map(|f| f.write(&path, format)))?;
        written.map_err(sim_error)?.map_err(PyOSError::new_err)
    }

    /// Alive springs by kind: {"structural": n, "shear": n, "bend": n}.
    fn alive_springs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let counts = self.with(py, |s| s.sim.spring_counts())?;
        to_py(py, &counts)
    }

    /// The pieces with their metrics (id, particles, centroid_shift, centroid_shift_m,
    /// rotation_deg, shape_error), largest first.
    fn pieces<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let metrics = self.with(py, |s| s.sim.sync().map(|()| s.sim.piece_metrics()))?;
        to_py(py, &metrics.map_err(sim_error)?)
    }

    /// The same dictionary as `sectio run`'s summary.json (wall_time_s: time spent in
    /// step(); error: why stepping stopped, if it did).
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let summary = self.with(py, |s| {
            // After a blow-up the engine may not read back; the summary says what it knows.
            let _ = s.sim.sync();
            Summary::of(&s.sim, &s.scene, s.wall, s.error.clone())
        })?;
        to_py(py, &summary)
    }

    /// A constant force [N] on each of the particles `indices`, every step until
    /// clear_forces() (a force already on a particle is replaced).
    fn apply_force(&self, py: Python<'_>, indices: Vec<i64>, force: [f64; 3]) -> PyResult<()> {
        let particles = self.particles(py, indices)?;
        let f = vec3(force);
        if !f.is_finite() {
            return Err(PyValueError::new_err(format!(
                "force {force:?}: not finite (as float32)"
            )));
        }
        self.with(py, |s| {
            for p in particles {
                set_external(&mut s.sim.external, ExternalForce::constant(p, f));
            }
        })
    }

    /// Pull the particles `indices` towards `target` [m] as the viewer's drag does: a
    /// spring of `strength` [N/m per kg] times each particle's mass, critically damped,
    /// until clear_forces().
    #[pyo3(signature = (indices, target, strength = DEFAULT_GRAB_STRENGTH as f64))]
    fn pull(
        &self,
        py: Python<'_>,
        indices: Vec<i64>,
        target: [f64; 3],
        strength: f64,
    ) -> PyResult<()> {
        let particles = self.particles(py, indices)?;
        let target = vec3(target);
        let k = strength as f32;
        if !(k.is_finite() && k > 0.0) {
            return Err(PyValueError::new_err(format!(
                "strength {strength}: allowed a finite number > 0 [N/m per kg] (as float32)"
            )));
        }
        if !target.is_finite() {
            return Err(PyValueError::new_err(format!(
                "target {target}: not finite (as float32)"
            )));
        }
        self.with(py, |s| {
            for p in particles {
                let mass = s.sim.state.mass()[p as usize];
                let pull = ExternalForce::grab(p, target, k, mass);
                set_external(&mut s.sim.external, pull);
            }
        })
    }

    /// Remove every force and pull.
    fn clear_forces(&self, py: Python<'_>) -> PyResult<()> {
        self.with(py, |s| s.sim.external.clear())
    }

    /// Pin the particles `indices` where they are (pinned=False frees them).
    #[pyo3(signature = (indices, pinned = true))]
    fn pin(&self, py: Python<'_>, indices: Vec<i64>, pinned: bool) -> PyResult<()> {
        let particles = self.particles(py, indices)?;
        let result = self.with(py, |s| {
            s.sim.sync()?;
            for &p in &particles {
                let p = p as usize;
                if s.sim.state.flags[p] & flags::ABSENT != 0 {
                    continue;
                }
                if pinned {
                    s.sim.state.flags[p] |= flags::PINNED;
                    s.sim.state.vel.x[p] = 0.0;
                    s.sim.state.vel.y[p] = 0.0;
                    s.sim.state.vel.z[p] = 0.0;
                } else {
                    s.sim.state.flags[p] &= !flags::PINNED;
                }
            }
            s.sim.state_changed()
        })?;
        result.map_err(sim_error)
    }

    /// Indices of the pinned particles.
    fn pinned(&self, py: Python<'_>) -> PyResult<Vec<u32>> {
        self.with(py, |s| {
            (0..s.sim.lattice.len())
                .filter(|&i| s.sim.state.is_pinned(i))
                .map(|i| i as u32)
                .collect()
        })
    }

    /// The simulation's blades (their state now), in index order.
    fn blades(&self, py: Python<'_>) -> PyResult<Vec<PyBlade>> {
        self.with(py, |s| {
            s.sim
                .blades
                .iter()
                .map(|b| PyBlade {
                    blade: b.blade,
                    name: b.name.clone(),
                    contact: b.contact,
                })
                .collect()
        })
    }

    /// Add a blade under its name (refused if one of that name exists); returns its index.
    fn add_blade(&self, py: Python<'_>, blade: &Bound<'_, PyBlade>) -> PyResult<usize> {
        self.blade_index(py, blade.as_any())
    }

    /// Start cutting with `blade` (index, name, or a new Blade, which is added): it moves
    /// `distance` [m] along −d (away from D) during the following step() calls, one ds
    /// every `every` steps or at `speed` [m/s] of simulated time (one of them; neither:
    /// every step), as a scene's `cut = ...` action. distance=None: until it is through.
    #[pyo3(signature = (blade, distance = None, every = None, speed = None))]
    fn cut(
        &self,
        py: Python<'_>,
        blade: &Bound<'_, PyAny>,
        distance: Option<f64>,
        every: Option<i64>,
        speed: Option<f64>,
    ) -> PyResult<()> {
        let pace = check_pace(every, speed)?;
        let distance = distance.map(check_distance).transpose()?;
        let i = self.blade_index(py, blade)?;
        let stroke = match distance {
            Some(d) => Stroke::cut(i, d),
            None => Stroke::cut_through(i),
        };
        self.stroke(py, stroke.paced(pace))
    }

    /// Back `blade` off by `distance` [m] (never cuts), paced as `cut`.
    #[pyo3(signature = (blade, distance, every = None, speed = None))]
    fn retract(
        &self,
        py: Python<'_>,
        blade: &Bound<'_, PyAny>,
        distance: f64,
        every: Option<i64>,
        speed: Option<f64>,
    ) -> PyResult<()> {
        let stroke = |i| -> PyResult<Stroke> {
            Ok(Stroke::retract(i, check_distance(distance)?).paced(check_pace(every, speed)?))
        };
        let i = self.blade_index(py, blade)?;
        self.stroke(py, stroke(i)?)
    }

    /// Stop the blade's stroke in progress, if any.
    fn stop(&self, py: Python<'_>, blade: &Bound<'_, PyAny>) -> PyResult<()> {
        let i = self.blade_index(py, blade)?;
        self.with(py, |s| s.sim.stop_stroke(i))
    }

    /// True while a blade is moving by itself (a stroke started by cut() or retract(), or
    /// by one of the scene's actions, is in progress).
    #[getter]
    fn cutting(&self, py: Python<'_>) -> PyResult<bool> {
        self.with(py, |s| !s.sim.strokes().is_empty())
    }

    /// Aim `blade` at a new direction point `d` (the edge stays).
    fn aim(&self, py: Python<'_>, blade: &Bound<'_, PyAny>, d: [f64; 3]) -> PyResult<()> {
        let i = self.blade_index(py, blade)?;
        self.with(py, |s| s.sim.aim_blade(i, vec3(d)))?
            .map_err(|e| BladeError::new_err(e.to_string()))
    }

    /// Put `blade` somewhere else: edge A–B, direction point D (never cuts).
    fn reposition(
        &self,
        py: Python<'_>,
        blade: &Bound<'_, PyAny>,
        a: [f64; 3],
        b: [f64; 3],
        d: [f64; 3],
    ) -> PyResult<()> {
        let i = self.blade_index(py, blade)?;
        self.with(py, |s| s.sim.reposition_blade(i, vec3(a), vec3(b), vec3(d)))?
            .map_err(|e| BladeError::new_err(e.to_string()))
    }

    /// Move `blade` by `distance` [m] now (> 0 cuts, < 0 backs off), without stepping the
    /// physics, cutting what it passes; returns {"broken": springs broken}.
    fn move_blade<'py>(
        &self,
        py: Python<'py>,
        blade: &Bound<'_, PyAny>,
        distance: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = check_distance(distance.abs())? * distance.signum() as f32;
        let i = self.blade_index(py, blade)?;
        let broken = self
            .with(py, |s| s.sim.move_blade(i, d).map(|r| r.broken.len()))?
            .map_err(|e| BladeError::new_err(e.to_string()))?;
        let out = PyDict::new(py);
        out.set_item("broken", broken)?;
        Ok(out.into_any())
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        self.with(py, |s| {
            format!(
                "Simulation({:?}, {} particles, t = {} s, {} steps, on {})",
                s.scene,
                s.sim.lattice.present(),
                s.sim.state.time,
                s.sim.state.steps,
                s.sim.engine_description()
            )
        })
    }
}

fn check_distance(d: f64) -> PyResult<f32> {
    ranges::ACTION_DISTANCE
        .check(d)
        .map(|v| v as f32)
        .map_err(|m| BladeError::new_err(format!("distance: {m}")))
}

/// A stroke's pace from `every` (steps per move) or `speed` [m/s]; neither: every step
/// ([`Pace::from_keys`], the scenes' rule).
fn check_pace(every: Option<i64>, speed: Option<f64>) -> PyResult<Pace> {
    Pace::from_keys(every, speed).map_err(|(key, m)| BladeError::new_err(format!("{key}: {m}")))
}

/// Put `force` on its particle, replacing what that particle had.
fn set_external(list: &mut Vec<ExternalForce>, force: ExternalForce) {
    match list.iter_mut().find(|f| f.particle == force.particle) {
        Some(f) => *f = force,
        None => list.push(force),
    }
}

// ---------------------------------------------------------------------------------------
// Runs

/// A whole number >= 1 for `name`, or None.
fn count_arg(name: &str, v: Option<i64>) -> PyResult<Option<u64>> {
    v.map(|n| {
        u64::try_from(n).ok().filter(|&n| n >= 1).ok_or_else(|| {
            PyValueError::new_err(format!("{name} {n}: allowed a whole number >= 1"))
        })
    })
    .transpose()
}

/// Run a scene as `sectio run` does and return its summary (the dictionary of
/// OUT/summary.json; OUT defaults to out/<scene name>, as on the command line).
/// steps or duration [s] override the scene's [output]; frames_every K writes
/// frames/*.vtu and frames.pvd every K steps, surface_every K the pieces' surface,
/// surfaces/*.vtp and surfaces.pvd (`sectio run --surface-every`); the GIL is released meanwhile and
/// Ctrl+C stops the run (its summary is written, with the error "interrupted").
/// A run that blows up returns its summary with "error" set.
#[pyfunction]
#[pyo3(signature = (scene, steps = None, duration = None, out = None, threads = None, backend = None, frames_every = None, surface_every = None))]
#[allow(clippy::too_many_arguments)]
fn run<'py>(
    py: Python<'py>,
    scene: &Bound<'py, PyAny>,
    steps: Option<i64>,
    duration: Option<f64>,
    out: Option<PathBuf>,
    threads: Option<i64>,
    backend: Option<String>,
    frames_every: Option<i64>,
    surface_every: Option<i64>,
) -> PyResult<Bound<'py, PyAny>> {
    if steps.is_some() && duration.is_some() {
        return Err(PyValueError::new_err("give steps or duration, not both"));
    }
    let steps = count_arg("steps", steps)?;
    let frames_every = count_arg("frames_every", frames_every)?;
    let surface_every = count_arg("surface_every", surface_every)?;
    let threads = threads_arg(threads)?;
    let scene = scene_arg(scene)?;
    let scene = scene.get();
    if let Some(d) = duration
        && !(d.is_finite() && d >= f64::from(scene.scene.params.solver.dt))
    {
        return Err(PyValueError::new_err(format!(
            "duration {d}: allowed at least one step, solver.dt = {} s",
            scene.scene.params.solver.dt
        )));
    }
    backend_arg(backend.as_deref(), &scene.scene)?;
    let out = out.unwrap_or_else(|| Path::new("out").join(&scene.scene.name));
    let cancel = Arc::new(AtomicBool::new(false));
    let args = RunArgs {
        scene: scene.source.clone(),
        steps,
        duration,
        out: Some(out),
        frames_every,
        surface_every,
        threads,
        cut: None,
        png_every: None,
        png_size: "1280x720".into(),
        backend,
        strict: false,
        quiet: true,
        cancel: Some(cancel.clone()),
    };
    // The run on a thread of its own; this one waits without the GIL in slices of 50 ms
    // and looks for Ctrl+C between them.
    let result = std::thread::scope(|scope| -> PyResult<Result<Summary, String>> {
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let (scene, args) = (&scene.scene, &args);
        scope.spawn(move || {
            let _ = done_tx.send(simulate(scene, args).map_err(|e| e.to_string()));
        });
        // (A Receiver is not Sync: the waits borrow it through a mutex.)
        let done_rx = Mutex::new(done_rx);
        let wait = |timeout: Duration| {
            py.detach(|| match done_rx.lock() {
                Ok(rx) => rx.recv_timeout(timeout),
                Err(_) => Err(RecvTimeoutError::Disconnected),
            })
        };
        loop {
            match wait(Duration::from_millis(50)) {
                Ok(result) => return Ok(result),
                Err(RecvTimeoutError::Disconnected) => {
                    return Ok(Err("the run stopped without a result (a panic)".into()));
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            if let Err(interrupt) = py.check_signals() {
                cancel.store(true, Ordering::Relaxed);
                let _ = wait(Duration::MAX);
                return Err(interrupt);
            }
        }
    })?;
    // A flag's error (`--frames-every ...: ...`) is the caller's argument.
    let summary = result.map_err(|m| match m.strip_prefix("--") {
        Some(arg) => PyValueError::new_err(arg.replace('-', "_")),
        None => SimulationError::new_err(m),
    })?;
    to_py(py, &summary)
}

#[pymodule]
fn _sectio(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("SceneError", py.get_type::<SceneError>())?;
    m.add("BladeError", py.get_type::<BladeError>())?;
    m.add("SimulationError", py.get_type::<SimulationError>())?;
    m.add_class::<PyScene>()?;
    m.add_class::<PyBlade>()?;
    m.add_class::<PySimulation>()?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
