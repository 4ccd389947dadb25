//! What the user does in the 3D view and with the keys: select, grab and pull, draw a
//! blade with three clicks, re-aim it, move it one Δs or continuously.

use egui::{Key, Pos2};
use glam::{Vec2, Vec3};
use sectio_core::sim::{NamedBlade, Pace, Stroke};
use sectio_render::particle_radius;

use super::records::PickRecord;
use super::{Tool, View3, ViewerApp};
use crate::view::tools::{self, BladeDraft, DraftStep};

/// Particles being pulled: the one under the cursor and its neighbours within the grab
/// radius, each toward the cursor point plus its offset from the first, so a drag moves
/// a patch of the body rather than tearing one particle out of it.
#[derive(Clone, Debug)]
pub struct Drag {
    pub particle: usize,
    pub members: Vec<(usize, Vec3)>,
    /// Where the pull points to now.
    pub target: Vec3,
    pub started_at: Vec3,
}

impl ViewerApp {
    // ----- the 3D view --------------------------------------------------------------

    pub(super) fn keys(&mut self, ctx: &egui::Context) {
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
        if ctx.input(|i| i.modifiers.command && i.key_pressed(Key::Q)) {
            // Ctrl+Q (⌘Q): quit, with the screenshot and state dump a script asked for.
            self.records.quitting = true;
            return;
        }
        if pressed(Key::R) {
            let scene = self.scene.clone();
            self.replace_sim(scene, true);
            self.say("reset: the body as it started, every blade back where it began");
        }
        if pressed(Key::B) {
            self.start_blade_tool();
        }
        if pressed(Key::D) {
            self.input.tool = Tool::Aim;
            self.say("re-aim: click the new D");
        }
        if pressed(Key::Escape) {
            self.cancel();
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
        if pressed(Key::I) {
            layers.cut_faces = !layers.cut_faces;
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
        if pressed(Key::X) {
            self.flip_active_blade();
        }
        if pressed(Key::E) {
            self.export_surface();
        }
        if pressed(Key::Tab) && !self.snap.blades.is_empty() {
            self.input.active_blade = (self.input.active_blade + 1) % self.snap.blades.len();
        }
    }

    pub(super) fn click(&mut self, p: Pos2) {
        let ray = self.ray_at(p);
        let radius = self.radius();
        match self.input.tool {
            Tool::Select => {
                if let Some((i, _)) = tools::pick(&ray, &self.snap.pos, &self.snap.piece, radius) {
                    let selected = self.toggle_selection(i);
                    let px = tools::view_pixel(
                        Vec2::new(p.x, p.y),
                        Vec2::new(self.viewport.view_rect.min.x, self.viewport.view_rect.min.y),
                    );
                    self.records.picks.push(PickRecord {
                        pixel: px.to_array(),
                        view_size: [
                            self.viewport.view_rect.width(),
                            self.viewport.view_rect.height(),
                        ],
                        particle: i,
                        position: self.snap.pos.get(i).to_array(),
                        selected,
                        camera: self.viewport.camera,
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
                match self.input.draft.click(point, w, ds) {
                    Ok(DraftStep::Point(which)) => {
                        let next = self.input.draft.next();
                        self.say(format!("{which} set; now click {next}"));
                    }
                    Ok(DraftStep::Done(blade)) => {
                        self.input.tool = Tool::Select;
                        self.add_blade(blade);
                    }
                    Err(e) => self.say(e.to_string()),
                }
            }
            Tool::Aim => {
                let Some(point) = self.point_at(&ray) else {
                    return;
                };
                let blade = self.input.active_blade;
                match self.with_sim(|s| s.sim.aim_blade(blade, point)) {
                    Ok(()) => {
                        self.input.tool = Tool::Select;
                        let away = self.blade_faces_away(blade);
                        self.say(if away {
                            "re-aimed; it faces away from the object: X flips it"
                        } else {
                            "re-aimed"
                        });
                    }
                    Err(e) => self.say(e.to_string()),
                }
            }
        }
    }

    /// Select or deselect particle `i`; returns whether it is selected now. The selection
    /// is the viewer's: the simulation (and the GPU) never hear of it.
    fn toggle_selection(&mut self, i: usize) -> bool {
        if i >= self.snap.pos.len() {
            return false;
        }
        if self.input.selection.remove(&i) {
            return false;
        }
        self.input.selection.insert(i);
        true
    }

    pub(super) fn ray_at(&self, window: Pos2) -> sectio_render::Ray {
        let size = Vec2::new(
            self.viewport.view_rect.width(),
            self.viewport.view_rect.height(),
        );
        let px = tools::view_pixel(
            Vec2::new(window.x, window.y),
            Vec2::new(self.viewport.view_rect.min.x, self.viewport.view_rect.min.y),
        );
        self.viewport.camera.ray(px, size)
    }

    /// Where a click of the blade tools points: the hit on the object, else the working
    /// plane a quarter spacing past its centre (see `tools::point_under_cursor`).
    pub(super) fn point_at(&self, ray: &sectio_render::Ray) -> Option<Vec3> {
        // D, of a blade being drawn or re-aimed, goes on a plane through its edge A B.
        let edge = match self.input.tool {
            Tool::Blade => self.input.draft.a.zip(self.input.draft.b),
            Tool::Aim => self
                .snap
                .blades
                .get(self.input.active_blade)
                .map(|nb| (nb.blade.a(), nb.blade.b())),
            _ => None,
        };
        if let Some((a, b)) = edge {
            return tools::d_point_under_cursor(
                &self.viewport.camera,
                ray,
                &self.snap.pos,
                &self.snap.piece,
                self.radius(),
                a,
                b,
            );
        }
        let spacing = self.scene.lattice.spacing;
        tools::point_under_cursor(
            &self.viewport.camera,
            ray,
            &self.snap.pos,
            &self.snap.piece,
            self.radius(),
            spacing / 4.0,
        )
    }

    pub(super) fn radius(&self) -> f32 {
        particle_radius(&self.scene.lattice)
    }

    pub(super) fn blade_width(&self) -> f32 {
        self.snap
            .blades
            .get(self.input.active_blade)
            .map_or(2.0 * self.scene.lattice.spacing, |b| b.blade.width())
    }

    pub(super) fn blade_ds(&self) -> f32 {
        self.snap
            .blades
            .get(self.input.active_blade)
            .map_or(self.scene.lattice.spacing / 2.0, |b| b.blade.ds())
    }

    pub(super) fn add_blade(&mut self, blade: sectio_core::blade::Blade) {
        let (index, named) = self.with_sim(|s| {
            let index = s.sim.blades.len();
            let named = NamedBlade::new(format!("blade {}", index + 1), blade);
            s.sim.blades.push(named.clone());
            (index, named)
        });
        self.input.drawn.push(named);
        self.input.active_blade = index;
        if tools::faces_away(&blade, &self.snap.pos, &self.snap.piece) {
            self.say(format!(
                "blade {} faces away from the object: X flips it",
                index + 1
            ));
        } else {
            self.say(format!(
                "blade {} ready: Enter cuts one Δs, C cuts continuously",
                index + 1
            ));
        }
    }

    pub(super) fn move_active_blade(&mut self, forward: bool) {
        let blade = self.input.active_blade;
        let result = self.with_sim(|s| {
            let ds = s.sim.blades.get(blade).map(|b| b.blade.ds());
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

    /// Start the active blade cutting until it is through (`forward`) or backing off until
    /// stopped; the same key again stops it.
    pub(super) fn set_continuous(&mut self, forward: bool) {
        let (blade, pace) = (self.input.active_blade, self.settings.blade_pace);
        let on = self.with_sim(|s| {
            if blade >= s.sim.blades.len() {
                return None;
            }
            let ds = s.sim.blades[blade].blade.ds();
            let speed = pace_within_a_step(ds, pace, s.sim.params.solver.dt);
            let same = s.sim.stroke(blade).is_some_and(|c| c.cutting == forward);
            if same {
                s.sim.stop_stroke(blade);
                return Some(None);
            }
            let stroke = if forward {
                Stroke::cut_through(blade)
            } else {
                Stroke::retract_until_stopped(blade)
            };
            Some(
                s.sim
                    .start_stroke(stroke.at_speed(speed))
                    .ok()
                    .map(|()| speed),
            )
        });
        let held = |speed: f32| {
            if speed < pace {
                ", the most at this Δs and step".to_string()
            } else {
                String::new()
            }
        };
        match on {
            None => self.say("no blade yet: press B and click A, B, D"),
            Some(Some(speed)) if forward => {
                self.input.watching = Some(blade);
                self.say(format!("cutting at {speed} m/s{} (C stops)", held(speed)))
            }
            Some(Some(speed)) => self.say(format!(
                "backing off at {speed} m/s{} (V stops)",
                held(speed)
            )),
            Some(None) => {
                self.input.watching = None;
                self.say("stopped")
            }
        }
    }

    /// Esc: the blade being drawn or re-aimed is dropped and the active blade stops,
    /// saying which (the prompt it replaces would otherwise stay on screen).
    fn cancel(&mut self) {
        let tool = std::mem::replace(&mut self.input.tool, Tool::Select);
        self.input.draft = BladeDraft::default();
        let blade = self.input.active_blade;
        let moving = self.with_sim(|s| {
            let moving = s.sim.stroke(blade).is_some();
            s.sim.stop_stroke(blade);
            moving
        });
        match tool {
            Tool::Blade => self.say("new blade cancelled"),
            Tool::Aim => self.say("re-aim cancelled"),
            Tool::Select if moving => self.say("stopped"),
            Tool::Select => {}
        }
    }

    /// Whether the simulation's blade `blade` cuts away from the object
    /// ([`tools::faces_away`]).
    fn blade_faces_away(&mut self, blade: usize) -> bool {
        self.with_sim(|s| s.sim.blades.get(blade).map(|b| b.blade))
            .is_some_and(|b| tools::faces_away(&b, &self.snap.pos, &self.snap.piece))
    }

    /// X: the active blade cuts the other way (D mirrored through its edge).
    fn flip_active_blade(&mut self) {
        let blade = self.input.active_blade;
        let flipped = self.with_sim(|s| {
            let b = s.sim.blades.get_mut(blade)?;
            Some(tools::flipped(&b.blade).map(|f| b.blade = f))
        });
        match flipped {
            None => self.say("no blade to flip"),
            Some(Ok(())) => {
                // A blade the user drew is reset to where it was drawn, flipped.
                let drawn = blade.wrapping_sub(self.scene.blades.len());
                if let Some(d) = self.input.drawn.get_mut(drawn)
                    && let Ok(f) = tools::flipped(&d.blade)
                {
                    d.blade = f;
                }
                let away = self.blade_faces_away(blade);
                self.say(if away {
                    "flipped; it now faces away from the object: X flips it back"
                } else {
                    "flipped: the blade cuts the other way"
                })
            }
            Some(Err(e)) => self.say(e.to_string()),
        }
    }

    /// After each frame's exchange: a cut the user started that has just ended says how
    /// it ended.
    pub(super) fn report_finished_cut(&mut self) {
        let Some(blade) = self.input.watching else {
            return;
        };
        if self.snap.stroke_of(blade).is_some() {
            return;
        }
        self.input.watching = None;
        let pieces = self.snap.pieces;
        self.say(format!(
            "the cut is through: {pieces} piece{}",
            if pieces == 1 { "" } else { "s" }
        ));
    }
}

/// The blade's speed for a pace of `pace` m/s with moves of `ds` and steps of `dt`: the
/// pace, held to what a step holds ([`Pace::fastest`]).
pub fn pace_within_a_step(ds: f32, pace: f32, dt: f32) -> f32 {
    pace.min(Pace::fastest(ds, dt))
}
