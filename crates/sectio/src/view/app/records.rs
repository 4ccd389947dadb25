//! What scripted runs leave behind: the picks and drags they made, a screenshot, and the
//! state at the end (`--dump-state`), so that the end-to-end test can check what a user
//! would have seen.

use std::sync::atomic::Ordering;

use glam::Vec3;
use sectio_render::Camera;
use serde::Serialize;

use super::ViewerApp;

/// The pick of the last click, for `--dump-state`.
#[derive(Clone, Debug, Serialize)]
pub struct PickRecord {
    /// In the 3D view's pixels (window points minus the view's corner).
    pub pixel: [f32; 2],
    pub view_size: [f32; 2],
    pub particle: usize,
    pub position: [f32; 3],
    pub selected: bool,
    pub camera: Camera,
}

/// One drag, for `--dump-state`: the grabbed particle where it started and ended.
#[derive(Clone, Debug, Serialize)]
pub struct DragRecord {
    pub particle: usize,
    pub start: [f32; 3],
    pub end: [f32; 3],
    pub camera: Camera,
}

impl ViewerApp {
    // ----- scripted runs -----------------------------------------------------------

    pub(super) fn dump_state(&mut self) {
        let Some(path) = self.opts.dump_state.clone() else {
            return;
        };
        if self.records.dumped {
            return;
        }
        self.records.dumped = true;
        let fps = self.frames_per_s();
        let mut s = self.thread.lock();
        let _ = s.sim.sync();
        let st = &s.sim.state;
        let selection: Vec<usize> = self.input.selection.iter().copied().collect();
        let blades: Vec<serde_json::Value> = s
            .sim
            .blades
            .iter()
            .map(|b| {
                let bl = &b.blade;
                serde_json::json!({
                    "name": b.name, "a": bl.a().to_array(), "b": bl.b().to_array(),
                    "direction": bl.direction().to_array(), "width": bl.width(),
                    "ds": bl.ds(), "travel": bl.travel(),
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
            "picks": self.records.picks,
            "drags": self.records.drags,
            "blades": blades,
            "pieces": pieces,
            "small_pieces": small,
            "springs": s.sim.spring_counts(),
            "centroid": centroid.to_array(),
            "camera": self.viewport.camera,
            "view_rect": [self.viewport.view_rect.min.x, self.viewport.view_rect.min.y, self.viewport.view_rect.max.x, self.viewport.view_rect.max.y],
            "engine": s.sim.engine_description(),
            "error": s.error,
            "frames_per_s": fps,
            "sim_steps_per_s": s.steps_per_s,
            "sim_realtime": s.realtime,
            "message": self.message.as_ref().map(|(m, _)| m.clone()),
            "messages": self.records.messages,
            "exported": self.records.exported,
            "wall_s": self.started.elapsed().as_secs_f64(),
        });
        drop(s);
        match serde_json::to_string_pretty(&v) {
            Ok(text) => {
                if let Err(e) = std::fs::write(&path, text) {
                    sectio::tell!("sectio view: cannot write {}: {e}", path.display());
                    self.opts.write_failed.store(true, Ordering::Relaxed);
                }
            }
            Err(e) => sectio::tell!("sectio view: {e}"),
        }
    }

    /// Screenshot, state dump and close, once the frames are done or the script says quit.
    pub(super) fn finish_if_due(&mut self, ctx: &egui::Context) {
        let frames_done = self
            .opts
            .quit_after_frames
            .is_some_and(|n| self.frames >= n);
        if !(frames_done || self.records.quitting) {
            return;
        }
        if self.opts.screenshot.is_some() && !self.records.screenshot_done {
            if self.records.screenshot_rx.is_none() {
                let (tx, rx) = std::sync::mpsc::channel();
                ctx.request_screenshot(move |img| {
                    let _ = tx.send(img);
                });
                self.records.screenshot_rx = Some(rx);
            }
            if let Some(rx) = &self.records.screenshot_rx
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
                        sectio::tell!("sectio view: {e}");
                        self.opts.write_failed.store(true, Ordering::Relaxed);
                    }
                }
                self.records.screenshot_done = true;
            }
            ctx.request_repaint();
            if !self.records.screenshot_done {
                return;
            }
        }
        self.dump_state();
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
    }
}

impl ViewerApp {
    /// Write each piece's surface as it is now into the current directory
    /// (`SCENE-t1.234.EXT`, in the Display panel's format) and say where.
    pub(super) fn export_surface(&mut self) {
        let format = sectio::meshes::MeshFormat::from_name(&self.settings.export_format)
            .unwrap_or(sectio::meshes::MeshFormat::Gltf);
        let result = {
            let mut s = self.thread.lock();
            s.sim.sync().map_err(|e| e.to_string()).and_then(|()| {
                let sim = &s.sim;
                let path = std::path::PathBuf::from(format!(
                    "{}-t{:.3}.{}",
                    self.scene.name,
                    sim.state.time,
                    format.extension()
                ));
                let frame = sectio::meshes::SurfaceFrame::of_simulation(
                    sim,
                    &mut sectio_core::surface::SurfaceBuilder::new(),
                );
                frame
                    .write(&path, format)
                    .map(|()| (path, frame.triangles.len()))
            })
        };
        match result {
            Ok((path, triangles)) => {
                self.records.exported.push(path.clone());
                self.say(format!(
                    "surface written: {} ({triangles} triangles)",
                    path.display()
                ));
            }
            Err(e) => self.say(format!("export failed: {e}")),
        }
    }
}
