//! The viewer window: a side panel of settings and numbers, and the 3D view where the
//! mouse selects, drags and places blades. The rules of the tools live in `tools.rs`, the
//! simulation on its thread (`sim_thread.rs`); this file holds the window's state and
//! its life cycle (start, reset, rebuild, quit), and each concern has a file of its own:
//!
//! - `app/snapshot.rs`: what a frame reads from the simulation under the lock;
//! - `app/interaction.rs`: keys, clicks, selection, the grab, the blade tools;
//! - `app/viewport.rs`: the camera, drawing the 3D view (through `sectio_render::Painter`)
//!   and the text over it;
//! - `app/records.rs`: what scripted runs record, the screenshot and `--dump-state`;
//! - `app/panels.rs`: the side panel.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::time::Instant;

use egui::Rect;
use glam::Vec3;
use sectio_core::Vec3s;
use sectio_core::engine::Backend;
use sectio_core::pieces::PieceMetrics;
use sectio_core::scene::Scene;
use sectio_core::sim::{NamedBlade, Simulation};
use sectio_gpu::{GpuEngine, PositionFeed};
use sectio_render::{Camera, Layers, Painter};
use serde::{Deserialize, Serialize};

use super::script::{Input, Script, events};
use super::sim_thread::SimThread;
use super::tools::{self, BladeDraft};
use interaction::Drag;
use records::{DragRecord, PickRecord};
use snapshot::Snapshot;

mod interaction;
mod panels;
mod records;
mod snapshot;
mod viewport;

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
    /// Set when the screenshot or the state dump could not be written: `sectio view`
    /// then exits with an error.
    pub write_failed: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// Settings kept between runs.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    pub layers: Layers,
    /// Stiffness of the grab tool [N/m per kg of particle mass].
    pub drag_strength: f32,
    /// How fast C drives a blade [m/s]: slow enough to watch a cut.
    pub blade_pace: f32,
    pub hints: bool,
    pub speed: f64,
    /// The format E and the Export button write (a name of `MeshFormat::NAMES`).
    pub export_format: String,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            layers: Layers::default(),
            drag_strength: sectio_core::step::DEFAULT_GRAB_STRENGTH,
            blade_pace: 0.1,
            hints: true,
            speed: 1.0,
            export_format: "gltf".into(),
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

/// What the user is doing in the 3D view (`interaction.rs`).
struct UserInput {
    tool: Tool,
    draft: BladeDraft,
    active_blade: usize,
    drag: Option<Drag>,
    /// The user's selection: the viewer's own, never the simulation's.
    selection: BTreeSet<usize>,
    hovered: Option<usize>,
    cursor_point: Option<Vec3>,
    /// The blades the user drew, as drawn: a reset puts them back there.
    drawn: Vec<NamedBlade>,
    /// The blade whose continuous cut the user started, to report when it is through.
    watching: Option<usize>,
}

/// Where and how the 3D view is drawn (`viewport.rs`).
struct Viewport {
    camera: Camera,
    view_rect: Rect,
    painter: Painter,
    texture: Option<egui::TextureId>,
}

/// What a scripted run records and how it ends (`records.rs`).
#[derive(Default)]
struct Records {
    picks: Vec<PickRecord>,
    drags: Vec<DragRecord>,
    screenshot_rx: Option<Receiver<std::sync::Arc<egui::ColorImage>>>,
    screenshot_done: bool,
    quitting: bool,
    /// `--dump-state` has been written (once, on whichever exit comes first).
    dumped: bool,
    /// Surfaces written by E or the Export button.
    exported: Vec<std::path::PathBuf>,
    /// Every message the status line showed, in order (kept for `--dump-state`).
    messages: Vec<String>,
    /// A scripted key's release and its modifiers' release, for the next frame.
    next_frame: Vec<egui::Event>,
}

pub struct ViewerApp {
    opts: ViewOptions,
    scene: Scene,
    thread: SimThread,
    render_state: egui_wgpu::RenderState,
    /// The GPU engine's positions, while the simulation runs on it.
    feed: Option<PositionFeed>,
    snap: Snapshot,
    viewport: Viewport,
    settings: Settings,
    input: UserInput,
    message: Option<(String, Instant)>,
    /// What the lattice makes of the scene's shapes that the user should know
    /// (`shape_notice`), shown in the side panel for as long as this simulation runs: the
    /// message above lasts seconds, and a reset's own message replaces it at once.
    shape_warning: Option<String>,
    frames: u64,
    started: Instant,
    frame_times: Vec<f64>,
    last_frame: Instant,
    metrics: Vec<PieceMetrics>,
    metrics_at: Option<Instant>,
    /// Object size and spacing being edited (applied by Rebuild).
    edit_size: [f32; 3],
    edit_spacing: f32,
    backend: Backend,
    gpu_name: Option<String>,
    records: Records,
    /// wgpu errors of the window's device while the CPU engine runs (the GPU engine
    /// takes them over while it runs).
    device_errors: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

/// Keep the window device's uncaptured errors instead of wgpu's default panic.
fn install_error_log(device: &wgpu::Device) -> std::sync::Arc<std::sync::Mutex<Vec<String>>> {
    sectio_gpu::error_log(device, "sectio view: wgpu: ")
}

/// The GPU engine a backend choice gives on the window's device, or None for the
/// simulation's own CPU engine.
fn gpu_engine_for(
    backend: Backend,
    rs: &egui_wgpu::RenderState,
) -> Result<Option<GpuEngine>, String> {
    sectio_gpu::engine_on_device(backend, &rs.device, &rs.queue, rs.adapter.get_info())
        .map_err(|e| e.to_string())
}

/// What the lattice makes of the scene's shapes that the user should know (parts it
/// joins, `sectio::run::joined_parts_warnings`): in full on standard error, as a short
/// line for the screen.
fn shape_notice(scene: &Scene, sim: &Simulation) -> Option<String> {
    let joined = sectio_core::pieces::joined_parts(&scene.lattice, &sim.state.alive);
    for &j in &joined {
        let warning = sectio::run::joined_parts_warning(scene, j);
        sectio::tell!("sectio view: warning: {warning}");
    }
    joined.first().map(|j| {
        format!(
            "object {}: the lattice joins parts of its mesh that lie closer than ~2 spacings ({} parts, {} piece{}): a smaller step keeps them apart",
            j.body,
            j.parts,
            j.pieces,
            if j.pieces == 1 { "" } else { "s" }
        )
    })
}

/// The scene's simulation on the backend's engine, and the GPU engine's position feed.
fn build_sim(
    scene: &Scene,
    backend: Backend,
    rs: &egui_wgpu::RenderState,
    threads: Option<usize>,
) -> Result<(Simulation, Option<PositionFeed>), String> {
    sectio::run::check_memory(scene)?;
    let mut sim = scene.simulation(threads).map_err(|e| e.to_string())?;
    let engine = gpu_engine_for(backend, rs)?;
    let feed = engine.as_ref().map(GpuEngine::position_feed);
    sectio_gpu::install_engine(&mut sim, engine).map_err(|e| e.to_string())?;
    Ok((sim, feed))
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
        let (sim, feed) = build_sim(&scene, backend, &rs, opts.threads)?;
        let notice = shape_notice(&scene, &sim);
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
        let painter = Painter::new(&rs.device, &rs.queue);
        let thread = SimThread::start(sim);
        thread.lock().speed = settings.speed;
        Ok(ViewerApp {
            edit_size: lat.size().to_array(),
            edit_spacing: lat.bodies()[0].spacing,
            scene,
            thread,
            feed,
            render_state: rs,
            snap: Snapshot::default(),
            viewport: Viewport {
                camera,
                view_rect: Rect::NOTHING,
                painter,
                texture: None,
            },
            settings,
            input: UserInput {
                tool: Tool::Select,
                draft: BladeDraft::default(),
                active_blade: 0,
                drag: None,
                selection: BTreeSet::new(),
                hovered: None,
                cursor_point: None,
                drawn: Vec::new(),
                watching: None,
            },
            message: notice.clone().map(|n| (n, Instant::now())),
            shape_warning: notice,
            frames: 0,
            started: Instant::now(),
            frame_times: Vec::new(),
            last_frame: Instant::now(),
            metrics: Vec::new(),
            metrics_at: None,
            backend,
            gpu_name,
            records: Records::default(),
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
        let text = text.into();
        if self.opts.dump_state.is_some() {
            self.records.messages.push(text.clone());
        }
        self.message = Some((text, Instant::now()));
    }

    fn with_sim<R>(&self, f: impl FnOnce(&mut super::sim_thread::Shared) -> R) -> R {
        let mut s = self.thread.lock();
        f(&mut s)
    }

    /// Replace the simulation (reset, rebuild), keeping the edited parameters: all of
    /// them when `keep_material`, else the world and the solver (a new spacing needs
    /// its own spring constants).
    fn replace_sim(&mut self, scene: Scene, keep_material: bool) {
        let params = self.snap.params;
        let drawn = self.input.drawn.clone();
        match build_sim(&scene, self.backend, &self.render_state, self.opts.threads) {
            Ok((mut sim, feed)) => {
                self.shape_warning = shape_notice(&scene, &sim);
                if let Some(p) = params {
                    let mut q = sim.params;
                    q.world = p.world;
                    q.solver = p.solver;
                    q.contacts = p.contacts;
                    if keep_material {
                        q = p;
                    }
                    // An automatic step follows the new lattice and material.
                    q.follow_auto_dt(&scene.lattice);
                    sim.set_params(q);
                }
                // Blades the user drew survive a reset, back where they were drawn (the
                // scene's own come back where the scene puts them).
                sim.blades.extend(drawn);
                // A cut in progress is gone with the old simulation: nothing to report.
                self.input.watching = None;
                if self.thread.is_alive() {
                    let mut s = self.thread.lock();
                    s.sim = sim;
                    s.error = None;
                    s.generation += 1;
                } else {
                    let generation = self.snap.generation + 1;
                    self.thread = SimThread::start(sim);
                    let mut s = self.thread.lock();
                    s.generation = generation;
                    s.speed = self.settings.speed;
                }
                self.feed = feed;
                self.engine_changed();
                if scene.lattice != self.scene.lattice {
                    self.input.selection.clear();
                }
                self.scene = scene;
                self.input.drag = None;
                self.snap.pos = Vec3s::default();
                self.metrics_at = None;
            }
            Err(e) => self.say(format!("cannot rebuild: {e}")),
        }
    }

    /// The window's device errors come back to the viewer when the CPU engine runs.
    fn engine_changed(&mut self) {
        let on_gpu = self.thread.lock().sim.engine().backend() == Backend::Gpu;
        if !on_gpu {
            self.device_errors = install_error_log(&self.render_state.device);
        }
    }

    fn rebuild(&mut self) {
        let text =
            match tools::resized_scene(&self.opts.scene_text, self.edit_size, self.edit_spacing) {
                Ok(t) => t,
                Err(e) => return self.say(e),
            };
        match Scene::parse(&text, &self.opts.scene_path, &self.scene.name) {
            Ok(scene) => {
                self.opts.scene_text = text;
                let lat = scene.lattice.clone();
                self.edit_size = lat.size().to_array();
                self.replace_sim(scene, false);
                self.viewport.camera = Camera::framing_lattice(&lat);
                self.say(format!("rebuilt: {} particles", lat.len()));
            }
            Err(e) => self.say(e.to_string()),
        }
    }
}

impl eframe::App for ViewerApp {
    fn raw_input_hook(&mut self, ctx: &egui::Context, raw: &mut egui::RawInput) {
        let Some(script) = self.opts.script.as_mut() else {
            return;
        };
        let now = self.started.elapsed().as_secs_f64();
        raw.events.append(&mut self.records.next_frame);
        if let Some(input) = script.due(now) {
            if input == Input::Quit {
                self.records.quitting = true;
            }
            raw.events.extend(events(&input));
            if let Input::Key(key, modifiers) = input {
                let release = egui::Event::Key {
                    key,
                    physical_key: Some(key),
                    pressed: false,
                    repeat: false,
                    modifiers,
                };
                if modifiers.is_none() {
                    // The release with the same frame's events, after the press.
                    raw.events.push(release);
                } else {
                    // Held through this frame (the modifiers a frame reports are those
                    // after its last event), let go of on the next.
                    raw.events.insert(
                        raw.events.len() - 1,
                        egui::Event::ModifiersChanged(modifiers),
                    );
                    self.records.next_frame.push(release);
                    self.records
                        .next_frame
                        .push(egui::Event::ModifiersChanged(egui::Modifiers::NONE));
                }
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
        self.report_finished_cut();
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

    /// However the window closes (the close button, Ctrl+Q, the end of a script),
    /// `--dump-state` is written.
    fn on_exit(&mut self) {
        self.dump_state();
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
        assert_eq!(old.blade_pace, Settings::default().blade_pace);
    }
}
