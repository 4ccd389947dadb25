//! The side panel: run controls, numbers, blades, display, object, material, world and
//! solver, each a function of its own; and the camera presets its buttons share with the
//! keys.

use egui::Color32;
use sectio_core::engine::Backend;
use sectio_core::lattice::SpringKind;
use sectio_core::ranges::{self, FieldRange};
use sectio_core::{Integrator, MaterialPreset, Params, Vec3s};
use sectio_render::Camera;

use super::{Tool, View3, ViewerApp, gpu_engine_for};
use crate::view::tools::{self, BladeDraft};

/// A slider over `range`'s typical span that also takes any typed value the range allows,
/// and nothing else: the widget reads the same range as the scene checks. True if changed.
fn ranged<T: egui::emath::Numeric>(
    ui: &mut egui::Ui,
    value: &mut T,
    range: &FieldRange,
    text: impl Into<egui::WidgetText>,
    logarithmic: bool,
) -> bool {
    let (lo, hi) = range.typical;
    let changed = ui
        .add(
            egui::Slider::new(value, T::from_f64(lo)..=T::from_f64(hi))
                .clamping(egui::SliderClamping::Never)
                .logarithmic(logarithmic)
                .text(text),
        )
        .changed();
    if changed {
        *value = T::from_f64(range.clamp(value.to_f64()));
    }
    changed
}

impl ViewerApp {
    pub(super) fn side_panel(&mut self, ui: &mut egui::Ui) {
        egui::ScrollArea::vertical().show(ui, |ui| {
            ui.heading("Sectio");
            ui.label(format!(
                "{} — {}",
                self.scene.name,
                self.opts.scene_path.display()
            ));
            ui.separator();
            self.run_controls(ui);
            ui.separator();
            self.stats_panel(ui);
            self.blade_panel(ui);
            self.display_panel(ui);
            self.object_panel(ui);
            self.material_panel(ui);
            self.world_panel(ui);
            self.solver_panel(ui);
        });
    }

    fn run_controls(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            let running = self.snap.running;
            if ui.button(if running { "Pause" } else { "Run" }).clicked() {
                self.with_sim(|s| s.running = !s.running);
            }
            if ui
                .add_enabled(!running, egui::Button::new("Step"))
                .clicked()
            {
                self.with_sim(|s| s.step_once += 1);
            }
            if ui.button("Reset").clicked() {
                let scene = self.scene.clone();
                self.replace_sim(scene, true);
                self.say("reset");
            }
        });
        let mut speed = self.settings.speed;
        if ui
            .add(
                egui::Slider::new(&mut speed, 0.01..=4.0)
                    .logarithmic(true)
                    .text("speed (× real time)"),
            )
            .changed()
        {
            self.settings.speed = speed;
            self.with_sim(|s| s.speed = speed);
        }
        if let Some(e) = &self.snap.error {
            ui.colored_label(Color32::from_rgb(255, 110, 90), e);
        }
        if let Some(w) = &self.shape_warning {
            ui.colored_label(Color32::from_rgb(240, 190, 90), w);
        }
        if let Some(e) = self
            .device_errors
            .lock()
            .ok()
            .and_then(|v| v.last().cloned())
        {
            ui.colored_label(Color32::from_rgb(255, 110, 90), format!("GPU: {e}"));
        }
        if !self.thread.is_alive() {
            ui.colored_label(
                Color32::from_rgb(255, 110, 90),
                "the simulation thread stopped; Reset starts a new one",
            );
        }
        if self.opts.script.as_ref().is_some_and(|s| !s.is_done()) {
            ui.label("playing a script");
        }
    }

    fn stats_panel(&mut self, ui: &mut egui::Ui) {
        egui::CollapsingHeader::new("Numbers")
            .default_open(true)
            .show(ui, |ui| {
                let fps = self.frames_per_s();
                egui::Grid::new("stats").num_columns(2).show(ui, |ui| {
                    let row = |ui: &mut egui::Ui, k: &str, v: String| {
                        ui.label(k);
                        ui.label(v);
                        ui.end_row();
                    };
                    row(ui, "frames/s", format!("{fps:.1}"));
                    row(ui, "steps/s", format!("{:.0}", self.snap.steps_per_s));
                    row(ui, "real time", format!("{:.2}×", self.snap.realtime));
                    row(
                        ui,
                        "time",
                        format!("{:.3} s ({} steps)", self.snap.time, self.snap.steps),
                    );
                    let present = self.scene.lattice.present();
                    let places = self.snap.pos.len();
                    let particles = if present == places {
                        format!("{present}")
                    } else {
                        format!("{present} (of {places} grid places)")
                    };
                    row(ui, "particles", particles);
                    if let Some(c) = self.snap.springs {
                        row(
                            ui,
                            "springs",
                            format!(
                                "{} ({} / {} / {})",
                                c.total(),
                                c.structural,
                                c.shear,
                                c.bend
                            ),
                        );
                    }
                    row(ui, "pieces", format!("{}", self.snap.pieces));
                    row(ui, "engine", self.snap.engine.clone());
                });
                if !self.metrics.is_empty() {
                    egui::Grid::new("pieces")
                        .num_columns(4)
                        .striped(true)
                        .show(ui, |ui| {
                            ui.label("piece");
                            ui.label("particles");
                            ui.label("shift").on_hover_text(
                                "how far the piece's centroid moved from its rest place: in metres, and as a fraction of its rest size (bounding-box diagonal)",
                            );
                            ui.label("shape err").on_hover_text(
                                "RMS distance left after the best rigid alignment, as a fraction of the rest size",
                            );
                            ui.end_row();
                            for m in self.metrics.iter().take(12) {
                                ui.horizontal(|ui| {
                                    let [r, g, b] = sectio_render::geometry::piece_colour(m.id);
                                    let (rect, _) = ui.allocate_exact_size(
                                        egui::vec2(12.0, 12.0),
                                        egui::Sense::hover(),
                                    );
                                    ui.painter().rect_filled(
                                        rect,
                                        2.0,
                                        egui::Color32::from(egui::Rgba::from_rgb(r, g, b)),
                                    );
                                    ui.label(format!("{}", m.id));
                                });
                                ui.label(format!("{}", m.particles));
                                ui.label(format!(
                                    "{:.3} m ({:.1} %)",
                                    m.centroid_shift_m,
                                    100.0 * m.centroid_shift
                                ));
                                ui.label(format!("{:.4}", m.shape_error));
                                ui.end_row();
                            }
                        });
                }
            });
    }

    fn blade_panel(&mut self, ui: &mut egui::Ui) {
        egui::CollapsingHeader::new("Blade")
            .default_open(true)
            .show(ui, |ui| {
                ui.horizontal(|ui| {
                    if ui
                        .selectable_label(self.input.tool == Tool::Blade, "New (B)")
                        .clicked()
                    {
                        self.start_blade_tool();
                    }
                    if ui
                        .selectable_label(self.input.tool == Tool::Aim, "Re-aim (D)")
                        .clicked()
                    {
                        self.input.tool = if self.input.tool == Tool::Aim {
                            Tool::Select
                        } else {
                            Tool::Aim
                        };
                    }
                });
                let names: Vec<String> = self.snap.blades.iter().map(|b| b.name.clone()).collect();
                if names.is_empty() {
                    ui.label("No blade: press B and click A, B, then D.");
                    return;
                }
                self.input.active_blade = self.input.active_blade.min(names.len() - 1);
                egui::ComboBox::from_label("active")
                    .selected_text(names[self.input.active_blade].clone())
                    .show_ui(ui, |ui| {
                        for (k, n) in names.iter().enumerate() {
                            ui.selectable_value(&mut self.input.active_blade, k, n);
                        }
                    });
                let b = self.snap.blades[self.input.active_blade].blade;
                let mut ds = b.ds();
                let range = tools::ds_range(b.width());
                if ui
                    .add(
                        egui::Slider::new(&mut ds, range)
                            // A scene's Δs outside the slider's span stays as it is.
                            .clamping(egui::SliderClamping::Never)
                            .text("Δs [m]")
                            .logarithmic(true),
                    )
                    .changed()
                {
                    let blade = self.input.active_blade;
                    let ds = tools::clamp_ds(ds, b.width());
                    if let Err(e) = self.with_sim(|s| s.sim.set_blade_ds(blade, ds)) {
                        self.say(e.to_string());
                    }
                }
                ui.label(format!(
                    "width w = {:.3} m, travelled {:.3} m",
                    b.width(),
                    b.travel()
                ));
                ui.horizontal(|ui| {
                    if ui.button("Cut one Δs (Enter)").clicked() {
                        self.move_active_blade(true);
                    }
                    if ui.button("Back one Δs (Backspace)").clicked() {
                        self.move_active_blade(false);
                    }
                });
                ui.horizontal(|ui| {
                    let c = self.snap.stroke_of(self.input.active_blade);
                    let cutting = c.is_some_and(|c| c.cutting);
                    let backing = c.is_some_and(|c| !c.cutting);
                    if ui
                        .selectable_label(cutting, "Cut continuously (C)")
                        .clicked()
                    {
                        self.set_continuous(true);
                    }
                    if ui.selectable_label(backing, "Back off (V)").clicked() {
                        self.set_continuous(false);
                    }
                });
                ranged(
                    ui,
                    &mut self.settings.blade_pace,
                    &ranges::VIEWER_BLADE_PACE,
                    "pace [m/s] of C and V",
                    true,
                );
            });
    }

    fn display_panel(&mut self, ui: &mut egui::Ui) {
        egui::CollapsingHeader::new("Display").show(ui, |ui| {
            let l = &mut self.settings.layers;
            ui.checkbox(&mut l.surface, "surface (F)");
            ui.checkbox(&mut l.cut_faces, "cut faces show the inside (I)");
            ui.checkbox(&mut l.particles, "particles (P)");
            ui.horizontal(|ui| {
                ui.label("springs (S):");
                ui.checkbox(&mut l.springs[0], "structural");
                ui.checkbox(&mut l.springs[1], "shear");
                ui.checkbox(&mut l.springs[2], "bend");
            });
            ui.add(
                egui::Slider::new(&mut self.settings.drag_strength, 10.0..=1e5)
                    .logarithmic(true)
                    .text("drag strength [N/m per kg]"),
            );
            ui.checkbox(&mut self.settings.hints, "hints on screen (H)");
            ui.horizontal(|ui| {
                egui::ComboBox::from_id_salt("export format")
                    .selected_text(self.settings.export_format.as_str())
                    .show_ui(ui, |ui| {
                        for name in sectio::meshes::MeshFormat::NAMES {
                            ui.selectable_value(
                                &mut self.settings.export_format,
                                name.to_string(),
                                name,
                            );
                        }
                    });
                if ui
                    .button("Export surface (E)")
                    .on_hover_text("each piece's surface now, into the current directory")
                    .clicked()
                {
                    self.export_surface();
                }
            });
            ui.horizontal(|ui| {
                if ui.button("Frame (Home)").clicked() {
                    self.frame_object();
                }
                for (label, v) in [
                    ("Front 1", View3::Front),
                    ("Side 2", View3::Side),
                    ("Top 3", View3::Top),
                    ("Corner 0", View3::Corner),
                ] {
                    if ui.button(label).clicked() {
                        self.set_view(v);
                    }
                }
            });
        });
    }

    fn object_panel(&mut self, ui: &mut egui::Ui) {
        let objects = self.scene.objects.len();
        let title = if objects > 1 {
            format!("Object (the first of {objects})")
        } else {
            "Object".to_string()
        };
        let mesh = self.scene.objects.first().and_then(|o| o.mesh.clone());
        egui::CollapsingHeader::new(title).show(ui, |ui| {
            match &mesh {
                // A mesh object keeps its mesh and scale: only its spacing changes.
                Some(file) => {
                    ui.label(format!("mesh {file}"));
                    if let Some(shape) = &self.scene.lattice.bodies()[0].shape {
                        ui.label(format!(
                            "{} triangles, {} particles of {} places",
                            shape.triangles,
                            shape.particles(),
                            shape.dims.iter().product::<usize>()
                        ));
                    }
                }
                None => {
                    for (k, axis) in ["L (x)", "h (y)", "l (z)"].iter().enumerate() {
                        ranged(
                            ui,
                            &mut self.edit_size[k],
                            &ranges::OBJECT_SIZE,
                            format!("{axis} [m]"),
                            false,
                        );
                    }
                }
            }
            ranged(
                ui,
                &mut self.edit_spacing,
                &ranges::OBJECT_STEP,
                "spacing p [m]",
                true,
            );
            let n: f64 = self
                .edit_size
                .iter()
                .map(|s| f64::from((s / self.edit_spacing).round() + 1.0))
                .product();
            ui.label(format!(
                "≈ {n:.0} {}",
                if mesh.is_some() {
                    "places"
                } else {
                    "particles"
                }
            ));
            if n > 4e6 {
                ui.colored_label(
                    Color32::from_rgb(255, 170, 60),
                    "over 4M particles: building and drawing will be slow on this machine's CPU",
                );
            }
            if ui.button("Rebuild").clicked() {
                self.rebuild();
            }
        });
    }

    /// A parameter edit applied to the running simulation.
    fn edit_params(&mut self, f: impl FnOnce(&mut Params)) {
        if let Some(mut p) = self.snap.params {
            f(&mut p);
            self.snap.params = Some(p);
            self.with_sim(|s| s.sim.set_params(p));
        }
    }

    fn material_panel(&mut self, ui: &mut egui::Ui) {
        let title = if self.scene.objects.len() > 1 {
            "Material (the first object's)"
        } else {
            "Material"
        };
        egui::CollapsingHeader::new(title).show(ui, |ui| {
            let Some(mut p) = self.snap.params else {
                return;
            };
            // The first object's own spacing: its springs follow from it.
            let spacing = self.scene.lattice.bodies()[0].spacing;
            let mut changed = false;
            ui.horizontal_wrapped(|ui| {
                for preset in MaterialPreset::ALL {
                    if ui
                        .button(preset.name())
                        .on_hover_text(preset.label())
                        .clicked()
                    {
                        p.material = preset.material(spacing, p.interior_mass);
                        changed = true;
                    }
                }
            });
            // Young's modulus and Poisson's ratio of whatever springs are set; editing
            // them sets all three kinds, keeping the structural springs' damping ratio.
            let elastic = p.material.elastic(spacing);
            let (mut e, mut nu) = (elastic.youngs_modulus as f32, elastic.poisson_ratio as f32);
            let edited_e = ranged(ui, &mut e, &ranges::MATERIAL_YOUNGS_MODULUS, "E [Pa]", true);
            let edited_nu = ranged(
                ui,
                &mut nu,
                &ranges::MATERIAL_POISSON_RATIO,
                "ν (0.25: isotropic)",
                false,
            );
            if edited_e || edited_nu {
                let zeta = p
                    .material
                    .damping_ratio(p.interior_mass)
                    .unwrap_or(sectio_core::params::DEFAULT_DAMPING_RATIO);
                let nu = nu.max(1e-3);
                p.material =
                    sectio_core::Material::from_elastic(e, nu, zeta, spacing, p.interior_mass);
                changed = true;
            }
            ui.collapsing("springs (inside the body)", |ui| {
                for kind in SpringKind::ALL {
                    let s = p.material.of_kind_mut(kind);
                    ui.label(kind.name());
                    changed |= ranged(
                        ui,
                        &mut s.stiffness,
                        &ranges::SPRING_STIFFNESS,
                        "k [N/m]",
                        true,
                    );
                    changed |= ranged(
                        ui,
                        &mut s.damping,
                        &ranges::SPRING_DAMPING,
                        "c [N·s/m]",
                        true,
                    );
                }
            });
            if changed {
                p.follow_auto_dt(&self.scene.lattice);
            }
            if !p.inside_stability_estimate(&self.scene.lattice) {
                ui.colored_label(
                    Color32::from_rgb(255, 170, 60),
                    format!(
                        "unstable: h must be ≲ {:.2e} s (try dt auto)",
                        self.scene.lattice.stable_h(&p)
                    ),
                );
            }
            if changed {
                self.edit_params(|q| {
                    q.material = p.material;
                    q.solver = p.solver;
                });
            }
        });
    }

    fn world_panel(&mut self, ui: &mut egui::Ui) {
        egui::CollapsingHeader::new("World").show(ui, |ui| {
            let Some(mut p) = self.snap.params else {
                return;
            };
            let w = &mut p.world;
            let mut changed = ranged(
                ui,
                &mut w.gravity.y,
                &ranges::WORLD_GRAVITY,
                "gravity y [m/s²]",
                false,
            );
            for (k, axis) in ["x", "y", "z"].iter().enumerate() {
                changed |= ranged(
                    ui,
                    &mut w.wind[k],
                    &ranges::WORLD_WIND,
                    format!("wind {axis} [m/s]"),
                    false,
                );
            }
            changed |= ranged(
                ui,
                &mut w.drag,
                &ranges::WORLD_DRAG,
                "air drag [N·s/m]",
                false,
            );
            changed |= ranged(
                ui,
                &mut w.restitution,
                &ranges::WORLD_RESTITUTION,
                "restitution",
                false,
            );
            changed |= ranged(
                ui,
                &mut w.friction,
                &ranges::WORLD_FRICTION,
                "friction μ",
                false,
            );
            ui.separator();
            let c = &mut p.contacts;
            changed |= ui
                .checkbox(&mut c.enabled, "contacts between particles")
                .on_hover_text("pieces and objects collide, a body does not pass through itself")
                .changed();
            ui.add_enabled_ui(c.enabled, |ui| {
                changed |= ranged(
                    ui,
                    &mut c.friction,
                    &ranges::CONTACTS_FRICTION,
                    "contact friction μ",
                    false,
                );
                changed |= ranged(
                    ui,
                    &mut c.compliance,
                    &ranges::CONTACTS_COMPLIANCE,
                    "contact compliance [m/N]",
                    false,
                );
                changed |= ranged(
                    ui,
                    &mut c.iterations,
                    &ranges::CONTACTS_ITERATIONS,
                    "contact passes",
                    false,
                );
                ui.label(format!(
                    "radius {:.4} m: particles touch at {:.4} m",
                    c.radius_on(&self.scene.lattice),
                    c.distance(&self.scene.lattice)
                ));
            });
            if changed {
                // Gravity sets the landing speed `dt = "auto"` provides for.
                p.follow_auto_dt(&self.scene.lattice);
                let (world, solver, contacts) = (p.world, p.solver, p.contacts);
                self.edit_params(|q| {
                    q.world = world;
                    q.solver = solver;
                    q.contacts = contacts;
                });
            }
        });
    }

    fn solver_panel(&mut self, ui: &mut egui::Ui) {
        egui::CollapsingHeader::new("Solver").show(ui, |ui| {
            let Some(mut p) = self.snap.params else {
                return;
            };
            let mut changed = false;
            egui::ComboBox::from_label("integrator")
                .selected_text(p.solver.integrator.name())
                .show_ui(ui, |ui| {
                    for i in [
                        Integrator::SymplecticEuler,
                        Integrator::Paper,
                        Integrator::Vbd,
                    ] {
                        if ui
                            .selectable_value(&mut p.solver.integrator, i, i.name())
                            .on_hover_text(
                                "dt follows the scheme (auto): its stable step, or 1/60 s for vbd",
                            )
                            .changed()
                        {
                            // A step fit for one scheme can be far outside another's.
                            p.solver.auto_dt = true;
                            changed = true;
                        }
                    }
                });
            if p.solver.integrator == Integrator::Vbd {
                changed |= ranged(
                    ui,
                    &mut p.solver.iterations,
                    &ranges::SOLVER_ITERATIONS,
                    "sweeps per integration (vbd)",
                    false,
                );
            }
            ui.horizontal(|ui| {
                changed |= ui
                    .checkbox(&mut p.solver.auto_dt, "auto dt")
                    .on_hover_text(format!(
                        "{} of the stability estimate's step, following the material",
                        sectio_core::params::AUTO_DT_SAFETY
                    ))
                    .changed();
                ui.add_enabled_ui(!p.solver.auto_dt, |ui| {
                    changed |= ranged(ui, &mut p.solver.dt, &ranges::SOLVER_DT, "dt [s]", true);
                });
            });
            changed |= ranged(
                ui,
                &mut p.solver.integrations,
                &ranges::SOLVER_SUBSTEPS,
                "integrations per step (substeps)",
                false,
            );
            if changed {
                p.follow_auto_dt(&self.scene.lattice);
                let solver = p.solver;
                self.edit_params(|q| q.solver = solver);
            }
            let mut backend = self.backend;
            egui::ComboBox::from_label("backend")
                .selected_text(backend.name())
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut backend, Backend::Cpu, "cpu");
                    let gpu = format!("gpu: {}", self.gpu_name.as_deref().unwrap_or("?"));
                    ui.selectable_value(&mut backend, Backend::Gpu, gpu);
                    ui.selectable_value(&mut backend, Backend::Auto, "auto");
                });
            if backend != self.backend {
                self.switch_backend(backend);
            }
        });
    }

    fn switch_backend(&mut self, backend: Backend) {
        let engine = match gpu_engine_for(backend, &self.render_state) {
            Ok(e) => e,
            Err(e) => return self.say(format!("backend {}: {e}", backend.name())),
        };
        let feed = engine.as_ref().map(sectio_gpu::GpuEngine::position_feed);
        let result = {
            let mut s = self.thread.lock();
            let result = match engine {
                Some(e) => s.sim.set_engine(Box::new(e)),
                None => s.sim.use_cpu(),
            }
            .map_err(|e| e.to_string());
            if result.is_ok() {
                s.error = None;
                s.generation += 1;
            }
            result
        };
        match result {
            Ok(()) => {
                self.feed = feed;
                self.engine_changed();
                self.backend = backend;
                self.snap.pos = Vec3s::default();
                self.say(format!("now on {}", backend.name()));
            }
            Err(e) => self.say(format!("backend {}: {e}", backend.name())),
        }
    }

    pub(super) fn frame_object(&mut self) {
        let Some((lo, hi)) = tools::present_bounds(&self.snap.pos, &self.snap.piece) else {
            return;
        };
        let keep = self.viewport.camera;
        self.viewport.camera = Camera {
            yaw: keep.yaw,
            pitch: keep.pitch,
            ..Camera::framing(lo, hi)
        };
    }

    /// Look from the front (along −z), the side (along −x), the top, or the corner.
    pub(super) fn set_view(&mut self, view: View3) {
        let (yaw, pitch) = match view {
            View3::Front => (0.0, 0.0),
            View3::Side => (std::f32::consts::FRAC_PI_2, 0.0),
            View3::Top => (0.0, 89f32.to_radians()),
            View3::Corner => (Camera::default().yaw, Camera::default().pitch),
        };
        self.viewport.camera.yaw = yaw;
        self.viewport.camera.pitch = pitch;
    }

    pub(super) fn start_blade_tool(&mut self) {
        self.input.tool = Tool::Blade;
        self.input.draft = BladeDraft::default();
        self.say("blade: click A, then B, then D");
    }
}
