//! The viewer window: a side panel of settings and numbers, and the 3D view where the
//! mouse selects, drags and places blades. Panels are functions of their own; the
//! interaction rules live in `tools.rs`, the simulation on its thread (`sim_thread.rs`).

use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::time::Instant;

use egui::{Color32, Key, PointerButton, Pos2, Rect, Sense};
use glam::{Vec2, Vec3};
use sectio_core::engine::Backend;
use sectio_core::pieces::PieceMetrics;
use sectio_core::scene::Scene;
use sectio_core::sim::{NamedBlade, Simulation};
use sectio_core::state::flags;
use sectio_core::{Params, Vec3s};
use sectio_gpu::GpuEngine;
use sectio_render::geometry::{Cached, colour_codes};
use sectio_render::{Camera, Frame, Layers, PlainVertex, Positions, Renderer, shapes};
use serde::{Deserialize, Serialize};

use super::script::{Input, Script, events};
use super::sim_thread::{Continuous, SimThread};
use super::tools::{self, BladeDraft, DraftStep};
use crate::pictures::{BACKGROUND, decorations, particle_radius};

mod panels;

/// What `sectio view` was asked to do.
pub struct ViewOptions {
    pub scene_path: PathBuf,
    pub scene_text: String,
    pub script: Option<Script>,
    pub screenshot: Option<PathBuf>,
    pub quit_after_frames: Option<u64>,
    pub dump_state: Option<PathBuf>,
    pub backend: Backend,
    pub threads: Option<usize>,
    /// Use and keep saved settings (off for scripted runs, which must not depend on them).
    pub persist: bool,
}

/// Settings kept between runs.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    pub layers: Layers,
    /// Stiffness of the grab tool [N/m per kg of particle mass].
    pub drag_strength: f32,
    /// Simulation steps per blade step when cutting continuously.
    pub continuous_every: u32,
    pub hints: bool,
    pub speed: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            layers: Layers::default(),
            drag_strength: 2000.0,
            continuous_every: 20,
            hints: true,
            speed: 1.0,
        }
    }
}

const SETTINGS_KEY: &str = "sectio-settings";

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum View3 {
    Front,
    Side,
    Top,
    Corner,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tool {
    /// Click selects, drag on a particle pulls it, drag elsewhere orbits.
    Select,
    /// Three clicks: A, B, D.
    Blade,
    /// One click: a new D for the active blade.
    Aim,
}

/// Particles being pulled: the one under the cursor and its neighbours within the grab
/// radius, each toward the cursor point plus its offset from the first, so a drag moves
/// a patch of the body rather than tearing one particle out of it.
#[derive(Clone, Debug)]
struct Drag {
    particle: usize,
    members: Vec<(usize, Vec3)>,
    /// Where the pull points to now.
    target: Vec3,
    started_at: Vec3,
}

/// What the last frame read from the simulation.
#[derive(Default)]
struct Snapshot {
    pos: Vec3s,
    piece: Vec<u32>,
    flags: Vec<u8>,
    alive: Vec<u32>,
    topology: u64,
    generation: u64,
    blades: Vec<NamedBlade>,
    params: Option<Params>,
    time: f64,
    steps: u64,
    springs: Option<sectio_core::SpringCounts>,
    pieces: usize,
    steps_per_s: f64,
    realtime: f64,
    running: bool,
    continuous: Option<Continuous>,
    error: Option<String>,
    engine: String,
    device_positions: Option<wgpu::Buffer>,
}

/// The pick of the last click, for `--dump-state`.
#[derive(Clone, Debug, Serialize)]
struct PickRecord {
    /// In the 3D view's pixels (window points minus the view's corner).
    pixel: [f32; 2],
    view_size: [f32; 2],
    particle: usize,
    position: [f32; 3],
    selected: bool,
    camera: Camera,
}

/// One drag, for `--dump-state`: the grabbed particle where it started and ended.
#[derive(Clone, Debug, Serialize)]
struct DragRecord {
    particle: usize,
    start: [f32; 3],
    end: [f32; 3],
    camera: Camera,
}

pub struct ViewerApp {
    opts: ViewOptions,
    scene: Scene,
    thread: SimThread,
    renderer: Renderer,
    texture: Option<egui::TextureId>,
    render_state: egui_wgpu::RenderState,
    geometry: Cached,
    snap: Snapshot,
    camera: Camera,
    settings: Settings,
    tool: Tool,
    draft: BladeDraft,
    active_blade: usize,
    drag: Option<Drag>,
    hovered: Option<usize>,
    cursor_point: Option<Vec3>,
    view_rect: Rect,
    message: Option<(String, Instant)>,
    frames: u64,
    started: Instant,
    frame_times: Vec<f64>,
    last_frame: Instant,
    metrics: Vec<PieceMetrics>,
    metrics_at: Option<Instant>,
    /// Object size and step being edited (applied by Rebuild).
    edit_size: [f32; 3],
    edit_step: f32,
    backend: Backend,
    gpu_name: Option<String>,
    picks: Vec<PickRecord>,
    drags: Vec<DragRecord>,
    screenshot_rx: Option<Receiver<std::sync::Arc<egui::ColorImage>>>,
    screenshot_done: bool,
    quitting: bool,
    /// wgpu errors of the window's device while the CPU engine runs (the GPU engine
    /// takes them over while it runs).
    device_errors: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

/// Keep the window device's uncaptured errors instead of wgpu's default panic.
fn install_error_log(device: &wgpu::Device) -> std::sync::Arc<std::sync::Mutex<Vec<String>>> {
    sectio_gpu::error_log(device, "sectio view: wgpu: ")
}

fn engine_for(
    backend: Backend,
    rs: &egui_wgpu::RenderState,
    threads: Option<usize>,
) -> Result<Box<dyn sectio_core::Engine>, String> {
    sectio_gpu::engine_on_device(
        backend,
        &rs.device,
        &rs.queue,
        rs.adapter.get_info(),
        threads,
    )
    .map_err(|e| e.to_string())
}

fn build_sim(
    scene: &Scene,
    backend: Backend,
    rs: &egui_wgpu::RenderState,
    threads: Option<usize>,
) -> Result<Simulation, String> {
    let sim = scene.simulation(threads).map_err(|e| e.to_string())?;
    let engine = engine_for(backend, rs, threads)?;
    sim.with_engine(engine).map_err(|e| e.to_string())
}

impl ViewerApp {
    pub fn new(
        cc: &eframe::CreationContext<'_>,
        opts: ViewOptions,
        scene: Scene,
    ) -> Result<Self, String> {
        let rs = cc
            .wgpu_render_state
            .clone()
            .ok_or("the viewer needs the wgpu renderer, and eframe did not start it")?;
        let settings: Settings = if opts.persist {
            cc.storage
                .and_then(|s| eframe::get_value(s, SETTINGS_KEY))
                .unwrap_or_default()
        } else {
            Settings::default()
        };
        let backend = opts.backend;
        // Before the GPU engine, which takes the device's errors over while it runs.
        let device_errors = install_error_log(&rs.device);
        let sim = build_sim(&scene, backend, &rs, opts.threads)?;
        let lat = &scene.lattice;
        let camera = Camera::framing_lattice(lat);
        let gpu_name = Some(rs.adapter.get_info()).map(|i| {
            format!(
                "{} ({})",
                i.name,
                if i.device_type == wgpu::DeviceType::Cpu {
                    "software"
                } else {
                    "hardware"
                }
            )
        });
        let renderer = Renderer::new(&rs.device, &rs.queue);
        let thread = SimThread::start(sim);
        thread.lock().speed = settings.speed;
        Ok(ViewerApp {
            edit_size: lat.size().to_array(),
            edit_step: lat.step,
            scene,
            thread,
            renderer,
            texture: None,
            render_state: rs,
            geometry: Cached::default(),
            snap: Snapshot::default(),
            camera,
            settings,
            tool: Tool::Select,
            draft: BladeDraft::default(),
            active_blade: 0,
            drag: None,
            hovered: None,
            cursor_point: None,
            view_rect: Rect::NOTHING,
            message: None,
            frames: 0,
            started: Instant::now(),
            frame_times: Vec::new(),
            last_frame: Instant::now(),
            metrics: Vec::new(),
            metrics_at: None,
            backend,
            gpu_name,
            picks: Vec::new(),
            drags: Vec::new(),
            screenshot_rx: None,
            screenshot_done: false,
            quitting: false,
            device_errors,
            opts,
        })
    }

    /// Over the last 60 frames.
    fn frames_per_s(&self) -> f64 {
        let total: f64 = self.frame_times.iter().sum();
        if total > 0.0 {
            self.frame_times.len() as f64 / total
        } else {
            0.0
        }
    }

    fn say(&mut self, text: impl Into<String>) {
        self.message = Some((text.into(), Instant::now()));
    }

    /// Read what this frame draws; hand over the drag force.
    fn exchange(&mut self) {
        let pulls: Vec<(usize, Vec3)> = self
            .drag
            .as_ref()
            .map(|d| {
                d.members
                    .iter()
                    .map(|&(i, off)| (i, d.target + off))
                    .collect()
            })
            .unwrap_or_default();
        let strength = self.settings.drag_strength;
        let mut s = self.thread.lock();
        let sim_gen = s.generation;
        let on_gpu = s.sim.engine().as_any().is::<GpuEngine>();
        // With the GPU engine the positions stay on the device; they are read back for
        // picking every few frames, and every frame while dragging.
        let want_cpu = !on_gpu
            || self.frames.is_multiple_of(6)
            || self.drag.is_some()
            || self.snap.pos.is_empty();
        if want_cpu {
            if let Err(e) = s.sim.sync() {
                s.error = Some(e.to_string());
            }
            self.snap.pos.clone_from(&s.sim.state.pos);
        }
        let m = s.sim.params.particle_mass;
        let n = s.sim.state.len();
        s.sim.external = pulls
            .into_iter()
            .filter(|&(i, _)| i < n)
            .map(|(i, target)| tools::grab_pull(i as u32, target, strength, m))
            .collect();
        let topology = s.sim.totals.springs_cut;
        if topology != self.snap.topology
            || sim_gen != self.snap.generation
            || self.snap.alive.is_empty()
        {
            // Masks and spring counts change only when springs break or the sim is replaced.
            self.snap.alive.clone_from(&s.sim.state.alive);
            self.snap.springs = Some(s.sim.spring_counts());
        }
        self.snap.piece.clone_from(&s.sim.state.piece);
        self.snap.flags.clone_from(&s.sim.state.flags);
        self.snap.topology = topology;
        self.snap.generation = sim_gen;
        self.snap.blades.clone_from(&s.sim.blades);
        self.snap.params = Some(s.sim.params);
        self.snap.time = s.sim.state.time;
        self.snap.steps = s.sim.state.steps;
        self.snap.pieces = s.sim.pieces().len();
        self.snap.steps_per_s = s.steps_per_s;
        self.snap.realtime = s.realtime;
        self.snap.running = s.running;
        self.snap.continuous = s.continuous;
        self.snap.error.clone_from(&s.error);
        self.snap.engine = s.sim.engine_description();
        self.snap.device_positions = s
            .sim
            .engine()
            .as_any()
            .downcast_ref::<GpuEngine>()
            .and_then(GpuEngine::positions_now);
        let metrics_due = self
            .metrics_at
            .is_none_or(|t| t.elapsed().as_secs_f64() > 0.5);
        if metrics_due && want_cpu {
            self.metrics = s.sim.piece_metrics();
            self.metrics_at = Some(Instant::now());
        }
    }

    fn with_sim<R>(&self, f: impl FnOnce(&mut super::sim_thread::Shared) -> R) -> R {
        let mut s = self.thread.lock();
        f(&mut s)
    }

    fn toggle_selection(&mut self, i: usize) -> bool {
        self.with_sim(|s| {
            let st = &mut s.sim.state;
            if i >= st.len() {
                return false;
            }
            st.flags[i] ^= flags::SELECTED;
            let selected = st.flags[i] & flags::SELECTED != 0;
            if let Err(e) = s.sim.flags_changed() {
                s.error = Some(e.to_string());
            }
            selected
        })
    }

    fn ray_at(&self, window: Pos2) -> sectio_render::Ray {
        let size = Vec2::new(self.view_rect.width(), self.view_rect.height());
        let px = tools::view_pixel(
            Vec2::new(window.x, window.y),
            Vec2::new(self.view_rect.min.x, self.view_rect.min.y),
        );
        self.camera.ray(px, size)
    }

    /// Where a click of the blade tools points: the hit on the object, else the working
    /// plane a quarter step past its centre (see `tools::point_under_cursor`).
    fn point_at(&self, ray: &sectio_render::Ray) -> Option<Vec3> {
        let step = self.scene.lattice.step;
        tools::point_under_cursor(&self.camera, ray, &self.snap.pos, self.radius(), step / 4.0)
    }

    fn radius(&self) -> f32 {
        particle_radius(&self.scene.lattice)
    }

    fn blade_width(&self) -> f32 {
        self.snap
            .blades
            .get(self.active_blade)
            .map_or(2.0 * self.scene.lattice.step, |b| b.blade.width())
    }

    fn blade_ds(&self) -> f32 {
        self.snap
            .blades
            .get(self.active_blade)
            .map_or(self.scene.lattice.step / 2.0, |b| b.blade.step())
    }

    fn add_blade(&mut self, blade: sectio_core::blade::Blade) {
        let index = self.with_sim(|s| {
            let n = s.sim.blades.len();
            s.sim.blades.push(NamedBlade {
                name: format!("blade {}", n + 1),
                blade,
            });
            n
        });
        self.active_blade = index;
        self.say(format!(
            "blade {} ready: Enter cuts one step, C cuts continuously",
            index + 1
        ));
    }

    fn move_active_blade(&mut self, forward: bool) {
        let blade = self.active_blade;
        let result = self.with_sim(|s| {
            let ds = s.sim.blades.get(blade).map(|b| b.blade.step());
            match ds {
                Some(ds) => s
                    .sim
                    .move_blade(blade, if forward { ds } else { -ds })
                    .map(|r| r.springs_cut),
                None => Ok(0),
            }
        });
        match result {
            Ok(n) if forward => self.say(format!("cut {n} springs")),
            Ok(_) => {}
            Err(e) => self.say(e.to_string()),
        }
    }

    fn set_continuous(&mut self, forward: bool) {
        let (blade, every) = (self.active_blade, self.settings.continuous_every);
        let on = self.with_sim(|s| {
            if blade >= s.sim.blades.len() {
                return None;
            }
            let same = s
                .continuous
                .is_some_and(|c| c.forward == forward && c.blade == blade);
            s.continuous = if same {
                None
            } else {
                Some(Continuous::new(blade, forward, every))
            };
            Some(s.continuous.is_some())
        });
        match on {
            None => self.say("no blade yet: press B and click A, B, D"),
            Some(true) if forward => self.say("cutting continuously (C stops)"),
            Some(true) => self.say("backing off continuously (V stops)"),
            Some(false) => self.say("stopped"),
        }
    }

    /// Replace the simulation (reset, rebuild), keeping the edited parameters: all of
    /// them when `keep_material`, else the world and the solver (a new grid step needs
    /// its own spring constants).
    fn replace_sim(&mut self, scene: Scene, keep_material: bool) {
        let params = self.snap.params;
        let blades = self.snap.blades.clone();
        match build_sim(&scene, self.backend, &self.render_state, self.opts.threads) {
            Ok(mut sim) => {
                if let Some(p) = params {
                    sim.params.world = p.world;
                    sim.params.solver = p.solver;
                    if keep_material {
                        sim.params = p;
                    }
                }
                // Blades the user made survive a reset.
                for b in blades.into_iter().skip(sim.blades.len()) {
                    sim.blades.push(b);
                }
                if self.thread.is_alive() {
                    let mut s = self.thread.lock();
                    s.sim = sim;
                    s.error = None;
                    s.continuous = None;
                    s.generation += 1;
                } else {
                    let generation = self.snap.generation + 1;
                    self.thread = SimThread::start(sim);
                    let mut s = self.thread.lock();
                    s.generation = generation;
                    s.speed = self.settings.speed;
                }
                self.engine_changed();
                self.scene = scene;
                self.drag = None;
                self.snap.pos = Vec3s::default();
                self.metrics_at = None;
            }
            Err(e) => self.say(format!("cannot rebuild: {e}")),
        }
    }

    /// The window's device errors come back to the viewer when the CPU engine runs.
    fn engine_changed(&mut self) {
        let on_gpu = self.thread.lock().sim.engine().as_any().is::<GpuEngine>();
        if !on_gpu {
            self.device_errors = install_error_log(&self.render_state.device);
        }
    }

    fn rebuild(&mut self) {
        let text = match tools::resized_scene(&self.opts.scene_text, self.edit_size, self.edit_step)
        {
            Ok(t) => t,
            Err(e) => return self.say(e),
        };
        match Scene::parse(&text, &self.opts.scene_path, &self.scene.name) {
            Ok(scene) => {
                self.opts.scene_text = text;
                let lat = scene.lattice.clone();
                self.edit_size = lat.size().to_array();
                self.replace_sim(scene, false);
                self.camera = Camera::framing_lattice(&lat);
                self.say(format!("rebuilt: {} particles", lat.len()));
            }
            Err(e) => self.say(e.to_string()),
        }
    }

    // ----- the 3D view --------------------------------------------------------------

    fn keys(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        let pressed = |k: Key| ctx.input(|i| i.key_pressed(k));
        if pressed(Key::Space) {
            self.with_sim(|s| s.running = !s.running);
        }
        if pressed(Key::N) {
            self.with_sim(|s| s.step_once += 1);
        }
        if pressed(Key::R) {
            let scene = self.scene.clone();
            self.replace_sim(scene, true);
            self.say("reset");
        }
        if pressed(Key::B) {
            self.start_blade_tool();
        }
        if pressed(Key::D) {
            self.tool = Tool::Aim;
            self.say("re-aim: click the new D");
        }
        if pressed(Key::Escape) {
            self.tool = Tool::Select;
            self.draft = BladeDraft::default();
            self.with_sim(|s| s.continuous = None);
        }
        if pressed(Key::Enter) {
            self.move_active_blade(true);
        }
        if pressed(Key::Backspace) {
            self.move_active_blade(false);
        }
        if pressed(Key::C) {
            self.set_continuous(true);
        }
        if pressed(Key::V) {
            self.set_continuous(false);
        }
        if pressed(Key::H) {
            self.settings.hints = !self.settings.hints;
        }
        let layers = &mut self.settings.layers;
        if pressed(Key::P) {
            layers.particles = !layers.particles;
        }
        if pressed(Key::F) {
            layers.surface = !layers.surface;
        }
        if pressed(Key::S) {
            let on = !layers.springs.iter().any(|&k| k);
            layers.springs = [on; 3];
        }
        if pressed(Key::Home) {
            self.frame_object();
        }
        for (key, view) in [
            (Key::Num1, View3::Front),
            (Key::Num2, View3::Side),
            (Key::Num3, View3::Top),
            (Key::Num0, View3::Corner),
        ] {
            if pressed(key) {
                self.set_view(view);
            }
        }
        if pressed(Key::Tab) && !self.snap.blades.is_empty() {
            self.active_blade = (self.active_blade + 1) % self.snap.blades.len();
        }
    }

    fn view(&mut self, ui: &mut egui::Ui) {
        let (rect, response) = ui.allocate_exact_size(ui.available_size(), Sense::click_and_drag());
        self.view_rect = rect;
        let size = Vec2::new(rect.width(), rect.height());
        let radius = self.radius();
        // The point under the cursor: hover marker, blade preview.
        self.hovered = None;
        self.cursor_point = None;
        if let Some(p) = response.hover_pos() {
            let ray = self.ray_at(p);
            if let Some((i, hit)) = tools::pick(&ray, &self.snap.pos, radius) {
                self.hovered = Some(i);
                self.cursor_point = Some(hit);
            } else {
                self.cursor_point = self.point_at(&ray);
            }
        }
        if response.clicked()
            && let Some(p) = response.interact_pointer_pos()
        {
            self.click(p);
        }
        if response.drag_started_by(PointerButton::Primary) && self.tool == Tool::Select {
            let origin = ui.input(|i| i.pointer.press_origin()).unwrap_or(Pos2::ZERO);
            let ray = self.ray_at(origin);
            if let Some((i, hit)) = tools::pick(&ray, &self.snap.pos, radius) {
                let reach = 1.5 * self.scene.lattice.step;
                let members = tools::grab_patch(&self.snap.pos, i, reach)
                    .into_iter()
                    .map(|j| (j, self.snap.pos.get(j) - self.snap.pos.get(i)))
                    .collect();
                self.drag = Some(Drag {
                    particle: i,
                    members,
                    target: hit,
                    started_at: self.snap.pos.get(i),
                });
            }
        }
        let shift = ui.input(|i| i.modifiers.shift);
        if response.dragged() {
            let d = response.drag_delta();
            let delta = Vec2::new(d.x, d.y);
            if let Some(drag) = self.drag.clone() {
                if let Some(p) = response.interact_pointer_pos() {
                    let ray = self.ray_at(p);
                    if let Some(t) = tools::drag_target(&self.camera, &ray, drag.target)
                        && let Some(d) = self.drag.as_mut()
                    {
                        d.target = t;
                    }
                }
            } else if response.dragged_by(PointerButton::Secondary)
                || response.dragged_by(PointerButton::Middle)
                || shift
            {
                self.camera.pan(delta, size);
            } else {
                self.camera.orbit(delta, size);
            }
        }
        if response.drag_stopped()
            && let Some(d) = self.drag.take()
        {
            let end = self.snap.pos.get(d.particle);
            self.drags.push(DragRecord {
                particle: d.particle,
                start: d.started_at.to_array(),
                end: end.to_array(),
                camera: self.camera,
            });
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            let zoom = ui.input(|i| i.zoom_delta());
            if scroll != 0.0 {
                self.camera.zoom((scroll / 200.0).exp());
            }
            if zoom != 1.0 {
                self.camera.zoom(zoom);
            }
        }
        self.paint(ui, rect);
        self.overlay(ui, rect);
    }

    fn click(&mut self, p: Pos2) {
        let ray = self.ray_at(p);
        let radius = self.radius();
        match self.tool {
            Tool::Select => {
                if let Some((i, _)) = tools::pick(&ray, &self.snap.pos, radius) {
                    let selected = self.toggle_selection(i);
                    let px = tools::view_pixel(
                        Vec2::new(p.x, p.y),
                        Vec2::new(self.view_rect.min.x, self.view_rect.min.y),
                    );
                    self.picks.push(PickRecord {
                        pixel: px.to_array(),
                        view_size: [self.view_rect.width(), self.view_rect.height()],
                        particle: i,
                        position: self.snap.pos.get(i).to_array(),
                        selected,
                        camera: self.camera,
                    });
                    self.say(format!(
                        "particle {i} {}",
                        if selected { "selected" } else { "deselected" }
                    ));
                }
            }
            Tool::Blade => {
                let Some(point) = self.point_at(&ray) else {
                    return;
                };
                let (w, ds) = (self.blade_width(), self.blade_ds());
                match self.draft.click(point, w, ds) {
                    Ok(DraftStep::Point(which)) => {
                        let next = self.draft.next();
                        self.say(format!("{which} set; now click {next}"));
                    }
                    Ok(DraftStep::Done(blade)) => {
                        self.tool = Tool::Select;
                        self.add_blade(blade);
                    }
                    Err(e) => self.say(e.to_string()),
                }
            }
            Tool::Aim => {
                let Some(point) = self.point_at(&ray) else {
                    return;
                };
                let blade = self.active_blade;
                match self.with_sim(|s| s.sim.aim_blade(blade, point)) {
                    Ok(()) => {
                        self.tool = Tool::Select;
                        self.say("re-aimed");
                    }
                    Err(e) => self.say(e.to_string()),
                }
            }
        }
    }

    /// Plain geometry of this frame: room, blades, the draft and the markers.
    fn decorations(&self) -> [Vec<PlainVertex>; 3] {
        let room = self
            .snap
            .params
            .map_or(self.scene.params.world.room, |p| p.world.room);
        let [opaque, mut translucent, mut lines] =
            decorations(&room, &self.snap.blades, Some(self.active_blade));
        let step = self.scene.lattice.step;
        if self.tool == Tool::Blade {
            let cursor = self.cursor_point;
            let preview = [0.4, 1.0, 0.6, 1.0];
            match (self.draft.a, self.draft.b, cursor) {
                (Some(a), None, Some(c)) => lines.extend(shapes::segment(a, c, preview)),
                (Some(_), Some(_), Some(c)) => {
                    if let Some(b) = self.draft.preview(c, self.blade_width(), self.blade_ds()) {
                        let (t, l) = shapes::blade(&b, [0.4, 1.0, 0.6], true);
                        translucent.extend(t);
                        lines.extend(l);
                    }
                }
                _ => {}
            }
            for p in [self.draft.a, self.draft.b].into_iter().flatten() {
                lines.extend(shapes::marker(p, step, preview));
            }
        }
        if let Some(c) = self.cursor_point.filter(|_| self.tool != Tool::Select) {
            lines.extend(shapes::marker(c, step * 0.7, [1.0, 1.0, 1.0, 0.9]));
        }
        if let Some(d) = &self.drag {
            let p = self.snap.pos.get(d.particle);
            lines.extend(shapes::segment(p, d.target, [1.0, 0.5, 0.2, 1.0]));
            lines.extend(shapes::marker(d.target, step * 0.5, [1.0, 0.5, 0.2, 1.0]));
        }
        [opaque, translucent, lines]
    }

    fn paint(&mut self, ui: &mut egui::Ui, rect: Rect) {
        let ppp = ui.ctx().pixels_per_point();
        let size = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let kinds = self.settings.layers.springs;
        self.geometry.update(
            &self.scene.lattice,
            &self.snap.alive,
            self.snap.topology.wrapping_add(self.snap.generation << 40),
            kinds,
        );
        if self.snap.alive.len() != self.scene.lattice.len()
            || self.snap.pos.len() != self.scene.lattice.len()
        {
            return;
        }
        let codes = colour_codes(
            &self.snap.piece,
            &self.snap.flags,
            self.hovered,
            self.drag.as_ref().map(|d| d.particle),
        );
        let [opaque, translucent, lines] = self.decorations();
        let positions = match &self.snap.device_positions {
            Some(b) => Positions::Device(b),
            None => Positions::Cpu(&self.snap.pos),
        };
        self.renderer.render(&Frame {
            camera: &self.camera,
            size,
            positions,
            particles: self.snap.pos.len(),
            codes: &codes,
            surface: &self.geometry.surface,
            springs: &self.geometry.springs,
            geometry_version: self.geometry.version,
            layers: Layers {
                // A sheet or a rod has no cells, hence no surface: show its particles.
                particles: self.settings.layers.particles || self.geometry.surface.is_empty(),
                ..self.settings.layers
            },
            particle_radius: self.radius(),
            opaque: &opaque,
            translucent: &translucent,
            lines: &lines,
            background: BACKGROUND,
        });
        let Some(view) = self.renderer.colour_view() else {
            return;
        };
        let rs = &self.render_state;
        let mut r = rs.renderer.write();
        let id = match self.texture {
            Some(id) => {
                r.update_egui_texture_from_wgpu_texture(
                    &rs.device,
                    view,
                    wgpu::FilterMode::Linear,
                    id,
                );
                id
            }
            None => {
                let id = r.register_native_texture(&rs.device, view, wgpu::FilterMode::Linear);
                self.texture = Some(id);
                id
            }
        };
        drop(r);
        ui.painter().image(
            id,
            rect,
            Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)),
            Color32::WHITE,
        );
    }

    fn overlay(&self, ui: &egui::Ui, rect: Rect) {
        let painter = ui.painter_at(rect);
        let font = egui::FontId::proportional(14.0);
        let status = match self.tool {
            Tool::Select => match &self.drag {
                Some(d) => format!(
                    "pulling particle {} and {} around it",
                    d.particle,
                    d.members.len() - 1
                ),
                None => "select / drag".to_string(),
            },
            Tool::Blade => format!("new blade: click {}", self.draft.next()),
            Tool::Aim => "re-aim: click the new D".to_string(),
        };
        painter.text(
            rect.left_top() + egui::vec2(10.0, 8.0),
            egui::Align2::LEFT_TOP,
            status,
            font.clone(),
            Color32::from_rgb(230, 235, 245),
        );
        if let Some((m, at)) = &self.message
            && at.elapsed().as_secs_f32() < 4.0
        {
            painter.text(
                rect.center_top() + egui::vec2(0.0, 8.0),
                egui::Align2::CENTER_TOP,
                m,
                font.clone(),
                Color32::from_rgb(255, 220, 120),
            );
        }
        if self.settings.hints {
            let hints = "left drag: orbit · on a particle: pull it · click: select\n\
                         right drag / shift drag: pan · wheel: zoom · Home: frame · 1 2 3 0: front, side, top, corner\n\
                         B: new blade (A, B, D) · D: re-aim · Enter / Backspace: cut / back one Δs\n\
                         C / V: cut / back off continuously · Tab: next blade · Esc: cancel\n\
                         P / F / S: particles / surface / springs · Space: pause · N: one step · R: reset · H: hide these hints";
            painter.text(
                rect.left_bottom() + egui::vec2(10.0, -10.0),
                egui::Align2::LEFT_BOTTOM,
                hints,
                egui::FontId::proportional(13.0),
                Color32::from_rgb(170, 180, 195),
            );
        }
    }

    // ----- scripted runs -----------------------------------------------------------

    fn dump_state(&mut self) {
        let Some(path) = self.opts.dump_state.clone() else {
            return;
        };
        let fps = self.frames_per_s();
        let mut s = self.thread.lock();
        let _ = s.sim.sync();
        let st = &s.sim.state;
        let selection: Vec<usize> = (0..st.len()).filter(|&i| st.is_selected(i)).collect();
        let blades: Vec<serde_json::Value> = s
            .sim
            .blades
            .iter()
            .map(|b| {
                let bl = &b.blade;
                serde_json::json!({
                    "name": b.name, "a": bl.a().to_array(), "b": bl.b().to_array(),
                    "direction": bl.direction().to_array(), "width": bl.width(),
                    "step": bl.step(), "travel": bl.travel(),
                })
            })
            .collect();
        let pieces: Vec<serde_json::Value> = s
            .sim
            .piece_metrics()
            .iter()
            .map(|m| serde_json::json!({"id": m.id, "particles": m.particles, "centroid_shift": m.centroid_shift}))
            .collect();
        // Small pieces by their particles, to see what a cut left behind.
        let mut small: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
        for m in s.sim.piece_metrics().iter().filter(|m| m.particles < 5) {
            small.insert(m.id, Vec::new());
        }
        for (i, p) in st.piece.iter().enumerate() {
            if let Some(v) = small.get_mut(p) {
                v.push(i);
            }
        }
        let n = st.len().max(1) as f32;
        let centroid = st.pos.iter().fold(Vec3::ZERO, |a, p| a + p) / n;
        let v = serde_json::json!({
            "scene": self.scene.name,
            "frames": self.frames,
            "steps": st.steps,
            "time": st.time,
            "particles": st.len(),
            "selection": selection,
            "picks": self.picks,
            "drags": self.drags,
            "blades": blades,
            "pieces": pieces,
            "small_pieces": small,
            "springs": s.sim.spring_counts(),
            "centroid": centroid.to_array(),
            "camera": self.camera,
            "view_rect": [self.view_rect.min.x, self.view_rect.min.y, self.view_rect.max.x, self.view_rect.max.y],
            "engine": s.sim.engine_description(),
            "error": s.error,
            "frames_per_s": fps,
            "wall_s": self.started.elapsed().as_secs_f64(),
        });
        drop(s);
        match serde_json::to_string_pretty(&v) {
            Ok(text) => {
                if let Err(e) = std::fs::write(&path, text) {
                    eprintln!("sectio view: cannot write {}: {e}", path.display());
                }
            }
            Err(e) => eprintln!("sectio view: {e}"),
        }
    }

    /// Screenshot, state dump and close, once the frames are done or the script says quit.
    fn finish_if_due(&mut self, ctx: &egui::Context) {
        let frames_done = self
            .opts
            .quit_after_frames
            .is_some_and(|n| self.frames >= n);
        if !(frames_done || self.quitting) {
            return;
        }
        if self.opts.screenshot.is_some() && !self.screenshot_done {
            if self.screenshot_rx.is_none() {
                let (tx, rx) = std::sync::mpsc::channel();
                ctx.request_screenshot(move |img| {
                    let _ = tx.send(img);
                });
                self.screenshot_rx = Some(rx);
            }
            if let Some(rx) = &self.screenshot_rx
                && let Ok(img) = rx.try_recv()
            {
                if let Some(path) = &self.opts.screenshot {
                    let rgba: Vec<u8> = img
                        .pixels
                        .iter()
                        .flat_map(|c| c.to_srgba_unmultiplied())
                        .collect();
                    let size = [img.width() as u32, img.height() as u32];
                    if let Err(e) = sectio_render::write_png(path, &rgba, size) {
                        eprintln!("sectio view: {e}");
                    }
                }
                self.screenshot_done = true;
            }
            ctx.request_repaint();
            if !self.screenshot_done {
                return;
            }
        }
        self.dump_state();
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
    }
}

impl eframe::App for ViewerApp {
    fn raw_input_hook(&mut self, ctx: &egui::Context, raw: &mut egui::RawInput) {
        let Some(script) = self.opts.script.as_mut() else {
            return;
        };
        let now = self.started.elapsed().as_secs_f64();
        if let Some(input) = script.due(now) {
            if input == Input::Quit {
                self.quitting = true;
            }
            raw.events.extend(events(&input));
            if let Input::Key(key) = input {
                // The release comes with the same frame's events after the press.
                raw.events.push(egui::Event::Key {
                    key,
                    physical_key: Some(key),
                    pressed: false,
                    repeat: false,
                    modifiers: egui::Modifiers::NONE,
                });
            }
        }
        ctx.request_repaint();
    }

    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let now = Instant::now();
        self.frame_times.push((now - self.last_frame).as_secs_f64());
        if self.frame_times.len() > 60 {
            self.frame_times.remove(0);
        }
        self.last_frame = now;
        self.exchange();
        let ctx = ui.ctx().clone();
        self.keys(&ctx);
        // A fixed width in scripted runs, so that window coordinates mean the same place.
        let panel = egui::Panel::left("controls");
        let panel = if self.opts.persist {
            panel
                .resizable(true)
                .default_size(330.0)
                .size_range(240.0..=560.0)
        } else {
            panel.resizable(false).exact_size(330.0)
        };
        panel.show(ui, |ui| self.side_panel(ui));
        egui::CentralPanel::no_frame().show(ui, |ui| self.view(ui));
        self.frames += 1;
        self.finish_if_due(&ctx);
        ctx.request_repaint();
    }

    fn save(&mut self, storage: &mut dyn eframe::Storage) {
        if self.opts.persist {
            eframe::set_value(storage, SETTINGS_KEY, &self.settings);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Settings;

    #[test]
    fn settings_survive_a_round_trip_and_old_files_get_defaults() {
        let mut s = Settings {
            drag_strength: 123.0,
            ..Settings::default()
        };
        s.layers.springs = [true, false, true];
        let text = serde_json::to_string(&s).expect("serialize");
        let back: Settings = serde_json::from_str(&text).expect("deserialize");
        assert_eq!(back.drag_strength, 123.0);
        assert_eq!(back.layers.springs, [true, false, true]);
        // A file from an older version, with fields missing, still loads.
        let old: Settings = serde_json::from_str(r#"{"hints": false}"#).expect("partial");
        assert!(!old.hints);
        assert_eq!(old.continuous_every, Settings::default().continuous_every);
    }
}
