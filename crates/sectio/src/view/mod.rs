//! `sectio view SCENE`: the interactive viewer (eframe with the wgpu renderer).
//!
//! - `app.rs` and `app/`: the window, split by concern (snapshot, interaction, viewport,
//!   records of scripted runs, panels);
//! - `tools.rs`: picking, the drag force, the three-click blade, Δs bounds (unit-tested);
//! - `sim_thread.rs`: the simulation at its own rate on a thread of its own;
//! - `script.rs`: timed input for end-to-end tests (`--script`).

mod app;
mod script;
mod sim_thread;
mod tools;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;
use sectio_core::scene::Scene;

use sectio::run::CliResult;

/// Whether a window can open: a display to draw on (always on Windows and macOS).
pub fn has_display() -> bool {
    cfg!(any(target_os = "windows", target_os = "macos"))
        || ["DISPLAY", "WAYLAND_DISPLAY"]
            .iter()
            .any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
}

/// The window's size on a first start (`--window-size`).
const DEFAULT_WINDOW: &str = "1280x800";

#[derive(Args, Default)]
pub struct ViewArgs {
    /// Scene file (TOML); default: the built-in default scene.
    pub scene: Option<PathBuf>,
    /// Backend: cpu, gpu or auto (default: the scene's).
    #[arg(long)]
    pub backend: Option<String>,
    /// Worker threads of the CPU backend.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Timed input events to play, one per line: `TIME EVENT ARGS`, TIME in seconds since
    /// the first frame; EVENT one of `move X Y`, `press [right] X Y`, `release [right] X Y`,
    /// `click X Y`, `drag X0 Y0 X1 Y1`, `key NAME` (egui's key names: B, Space,
    /// Enter…), `scroll LINES`, `quit`; `#` starts a comment.
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Save a screenshot of the window here before quitting (with --quit-after-frames or
    /// the script's quit).
    #[arg(long)]
    pub screenshot: Option<PathBuf>,
    /// Quit after this many frames.
    #[arg(long)]
    pub quit_after_frames: Option<u64>,
    /// On exit, write the selection, the blades and the pieces here (JSON).
    #[arg(long)]
    pub dump_state: Option<PathBuf>,
    /// Window size, WIDTHxHEIGHT (default: the size the window had when last closed, at
    /// first 1280x800). Given, it wins over the remembered size.
    #[arg(long)]
    pub window_size: Option<String>,
}

/// A file the viewer writes when it quits (`flag`'s `file`) must have a folder to go
/// into: checked before the window opens rather than found out at the end of a run.
fn writable_place(flag: &str, file: &Path) -> Result<(), String> {
    let folder = match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if file.is_dir() {
        return Err(format!(
            "{flag} {}: is a directory; give a file name",
            file.display()
        ));
    }
    if !folder.is_dir() {
        return Err(format!(
            "{flag} {}: the folder {} does not exist",
            file.display(),
            folder.display()
        ));
    }
    Ok(())
}

pub fn view(args: &ViewArgs) -> CliResult {
    // Before the scene is read: parsing it voxelises its meshes on rayon's pool.
    sectio::run::use_threads(args.threads)?;
    let (path, text) = match &args.scene {
        Some(p) => (p.clone(), sectio_core::scene::read_text(p)?),
        None => (
            PathBuf::from("scenes/default.toml"),
            sectio::run::DEFAULT_SCENE.to_string(),
        ),
    };
    let name = path
        .file_stem()
        .map_or("scene".into(), |s| s.to_string_lossy().to_string());
    let scene = Scene::parse(&text, &path, &name)?;
    let backend = match &args.backend {
        None => scene.backend,
        Some(b) => sectio::run::parse_backend(b)?,
    };
    let script = match &args.script {
        Some(p) => {
            // A script is as short a text as a scene, and read the same way.
            let t = sectio_core::scene::read_text(p)
                .map_err(|e| format!("the script {}: {}", p.display(), e.message))?;
            Some(script::Script::parse(&t).map_err(|e| format!("{}: {e}", p.display()))?)
        }
        None => None,
    };
    for (flag, file) in [
        ("--screenshot", &args.screenshot),
        ("--dump-state", &args.dump_state),
    ] {
        if let Some(file) = file {
            writable_place(flag, file)?;
        }
    }
    let [w, h] = sectio::run::parse_size(
        args.window_size.as_deref().unwrap_or(DEFAULT_WINDOW),
        "--window-size",
    )?;
    // A script must see the same window every time: no saved settings, a fixed layout.
    let scripted = script.is_some();
    let opts = app::ViewOptions {
        scene_path: path,
        scene_text: text,
        script,
        screenshot: args.screenshot.clone(),
        quit_after_frames: args.quit_after_frames,
        dump_state: args.dump_state.clone(),
        backend,
        threads: args.threads,
        persist: !scripted,
        write_failed: Default::default(),
    };
    let write_failed = opts.write_failed.clone();
    if !has_display() {
        return Err(
            "sectio view needs a display: none is set (DISPLAY or WAYLAND_DISPLAY). On a machine without one, run `xvfb-run -a sectio view …` for a virtual display, or `sectio run` for a headless run".into(),
        );
    }
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    setup.power_preference = wgpu::PowerPreference::HighPerformance;
    // The GPU engine shares the viewer's device: ask for what the adapter can do.
    setup.device_descriptor =
        std::sync::Arc::new(|adapter: &wgpu::Adapter| wgpu::DeviceDescriptor {
            label: Some("sectio viewer"),
            required_limits: adapter.limits(),
            ..wgpu::DeviceDescriptor::default()
        });
    // A scripted run keeps its settings in a file of its own, removed when it ends.
    let scratch_settings = scripted
        .then(|| std::env::temp_dir().join(format!("sectio-view-{}.ron", std::process::id())));
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([w as f32, h as f32])
            .with_title(format!("Sectio — {name}"))
            .with_app_id("sectio"),
        renderer: eframe::Renderer::Wgpu,
        // A size given on the command line is the size wanted, not the one remembered.
        persist_window: !scripted && args.window_size.is_none(),
        // Scripted runs must not depend on, or change, what a person saved.
        persistence_path: scratch_settings.clone(),
        wgpu_options: egui_wgpu::WgpuConfiguration {
            wgpu_setup: egui_wgpu::WgpuSetup::CreateNew(setup),
            ..Default::default()
        },
        ..Default::default()
    };
    let ran = eframe::run_native(
        "sectio",
        native,
        Box::new(move |cc| {
            let app = app::ViewerApp::new(cc, opts, scene)?;
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| format!("the viewer could not run: {e}"));
    if let Some(path) = scratch_settings {
        let _ = std::fs::remove_file(path);
    }
    ran?;
    if write_failed.load(std::sync::atomic::Ordering::Relaxed) {
        return Err("the viewer could not write its screenshot or state dump (above)".into());
    }
    Ok(ExitCode::SUCCESS)
}
