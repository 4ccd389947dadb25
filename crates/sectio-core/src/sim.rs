//! The simulation: a lattice, its parameters and state, its blades, and the order things
//! happen in during one step.
//!
//! # One step, in order
//!
//! 1. physics (`Stepper::step`: springs, integration, walls; `substeps` times);
//! 2. scripted actions whose time has come (start a stroke, reposition, re-aim, change Δs);
//! 3. strokes in progress advance their blade by one Δs every `every` steps and cut;
//! 4. pieces are recomputed if a spring broke.
//!
//! The step and the cut run on an [`Engine`] (CPU or GPU, see `engine.rs`). With the GPU
//! engine, `state.pos` and `state.vel` are current only after [`Simulation::sync`]; the
//! masks, flags and pieces always are.
//!
//! The viewer and scripted actions use the same blade API ([`Simulation::move_blade`],
//! [`Simulation::reposition_blade`], [`Simulation::aim_blade`], [`Simulation::set_blade_step`]).

use glam::Vec3;

use crate::blade::{Blade, BladeError};
use crate::cut::{BladeStep, CutAlgorithm, CutReport};
use crate::engine::{CpuEngine, Engine, EngineError};
use crate::lattice::{Lattice, SpringCounts};
use crate::params::Params;
use crate::pieces::{Piece, PieceMetrics, PieceTracker, piece_metrics};
use crate::state::State;
use crate::step::ExternalForce;

/// A blade with the name scenes and actions refer to it by.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedBlade {
    pub name: String,
    pub blade: Blade,
}

/// What a scripted action does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ActionKind {
    /// A stroke of this length along −d, cutting.
    Cut(f32),
    /// A stroke of this length along +d, never cutting.
    Retract(f32),
    /// Put the blade somewhere else (never cuts).
    Reposition { a: Vec3, b: Vec3, d: Vec3 },
    /// New direction point D.
    Aim(Vec3),
}

/// A scripted action of a scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Action {
    /// Simulated time it starts at [s].
    pub at: f64,
    /// Index into the simulation's blades.
    pub blade: usize,
    pub kind: ActionKind,
    /// New Δs, applied first.
    pub step: Option<f32>,
    /// Simulation steps per blade step of a stroke (≥ 1).
    pub every: u32,
}

#[derive(Clone, Copy, Debug)]
struct Stroke {
    blade: usize,
    /// Distance still to go; positive cuts, negative retracts.
    remaining: f32,
    every: u32,
    wait: u32,
}

/// The next blade step of a move with `remaining` still to go: Δs, with the sign of the
/// move, or what is left. A leftover below 10⁻⁴·Δs is rounding (0.1 m is not ten steps of
/// 0.01 m in f32) and goes with this step rather than making a step of its own.
fn next_blade_step(remaining: f32, ds: f32) -> f32 {
    let left = remaining.abs();
    remaining.signum() * if left <= ds * (1.0 + 1e-4) { left } else { ds }
}

/// Errors of the blade API.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("no blade number {0} (the scene has {1})")]
    NoBlade(usize, usize),
    #[error(transparent)]
    Blade(#[from] BladeError),
    #[error(transparent)]
    Engine(#[from] EngineError),
}

/// Totals since the start, for summaries.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CutTotals {
    pub blade_steps: u64,
    pub springs_cut: u64,
}

pub struct Simulation {
    pub lattice: Lattice,
    pub params: Params,
    pub state: State,
    pub blades: Vec<NamedBlade>,
    pub cut_algorithm: CutAlgorithm,
    /// Forces applied during every step until changed (the drag tool).
    pub external: Vec<ExternalForce>,
    pub totals: CutTotals,
    /// Scripted actions that could not be carried out, with why.
    pub action_errors: Vec<String>,
    actions: Vec<Action>,
    next_action: usize,
    strokes: Vec<Stroke>,
    engine: Box<dyn Engine>,
    pieces: PieceTracker,
    pool: Option<rayon::ThreadPool>,
}

impl Simulation {
    /// A simulation on the CPU engine with `threads` worker threads (None: one per core).
    pub fn new(
        lattice: Lattice,
        params: Params,
        mut state: State,
        blades: Vec<NamedBlade>,
        mut actions: Vec<Action>,
        cut_algorithm: CutAlgorithm,
        threads: Option<usize>,
    ) -> Result<Self, rayon::ThreadPoolBuildError> {
        let pool = match threads {
            Some(t) => Some(rayon::ThreadPoolBuilder::new().num_threads(t).build()?),
            None => None,
        };
        actions.sort_by(|a, b| a.at.total_cmp(&b.at));
        let pieces = PieceTracker::new(&lattice, &mut state);
        Ok(Simulation {
            lattice,
            params,
            state,
            blades,
            cut_algorithm,
            external: Vec::new(),
            totals: CutTotals::default(),
            action_errors: Vec::new(),
            actions,
            next_action: 0,
            strokes: Vec::new(),
            engine: Box::new(CpuEngine::new(None)?),
            pieces,
            pool,
        })
    }

    /// Run on another engine from now on; it takes the current state.
    pub fn with_engine(mut self, engine: Box<dyn Engine>) -> Result<Self, EngineError> {
        self.set_engine(engine)?;
        Ok(self)
    }

    /// Switch engines in place. The current state is read back first (a blow-up the old
    /// engine reports does not stop the switch: its state is what there is); if the new
    /// engine cannot take it, the old engine stays and nothing is lost.
    pub fn set_engine(&mut self, mut engine: Box<dyn Engine>) -> Result<(), EngineError> {
        match self.engine.sync(&mut self.state) {
            Ok(()) | Err(EngineError::BlowUp(_)) => {}
            Err(e) => return Err(e),
        }
        // The GPU engine keeps no row bounds; the CPU cut needs them current.
        self.state.refresh_bounds(&self.lattice);
        engine.upload(&self.state)?;
        self.engine = engine;
        Ok(())
    }

    /// The engine, for callers that know its type.
    pub fn engine(&self) -> &dyn Engine {
        self.engine.as_ref()
    }

    /// Which backend and device run the step and the cut.
    pub fn engine_description(&self) -> String {
        self.engine.describe()
    }

    /// The alive masks as the engine holds them, if it keeps its own copy (GPU).
    pub fn device_masks(&mut self) -> Result<Option<Vec<u32>>, EngineError> {
        self.engine.device_masks()
    }

    /// Wait until the engine's device has done what it was given (for timing).
    pub fn engine_finish(&mut self) -> Result<(), EngineError> {
        self.engine.finish()
    }

    /// Make `state.pos` and `state.vel` current (a read-back with the GPU engine).
    pub fn sync(&mut self) -> Result<(), EngineError> {
        self.engine.sync(&mut self.state)
    }

    /// After editing `state.flags` by hand (pins): tell the engine.
    pub fn flags_changed(&mut self) -> Result<(), EngineError> {
        self.engine.upload_flags(&self.state)
    }

    /// After replacing or editing the state by hand (call [`Simulation::sync`] first
    /// when only some of it changes): tell the engine and recount the pieces.
    pub fn state_changed(&mut self) -> Result<(), EngineError> {
        self.relabel_pieces();
        self.engine.upload(&self.state)
    }

    fn run<R: Send>(pool: &Option<rayon::ThreadPool>, f: impl FnOnce() -> R + Send) -> R {
        match pool {
            Some(p) => p.install(f),
            None => f(),
        }
    }

    /// One simulation step (see the module docs for the order).
    pub fn step(&mut self) -> Result<(), EngineError> {
        let (lattice, params, state, external, engine) = (
            &self.lattice,
            &self.params,
            &mut self.state,
            &self.external,
            &mut self.engine,
        );
        Self::run(&self.pool, || engine.step(lattice, params, state, external))?;
        while self.next_action < self.actions.len()
            && self.actions[self.next_action].at <= self.state.time + 1e-9
        {
            let action = self.actions[self.next_action];
            self.next_action += 1;
            // Scenes check actions when they load; what can still fail (an aim whose D lies
            // on the edge's line where the blade is by then) is kept for the summary.
            if let Err(e) = self.start_action(action) {
                self.action_errors
                    .push(format!("action at t = {} s: {e}", action.at));
            }
        }
        self.advance_strokes()
    }

    fn start_action(&mut self, a: Action) -> Result<(), SimError> {
        if let Some(ds) = a.step {
            self.set_blade_step(a.blade, ds)?;
        }
        let distance = match a.kind {
            ActionKind::Cut(d) => d,
            ActionKind::Retract(d) => -d,
            ActionKind::Reposition { a: pa, b, d } => {
                return self.reposition_blade(a.blade, pa, b, d);
            }
            ActionKind::Aim(d) => return self.aim_blade(a.blade, d),
        };
        self.blade(a.blade)?;
        self.strokes.retain(|s| s.blade != a.blade);
        self.strokes.push(Stroke {
            blade: a.blade,
            remaining: distance,
            every: a.every.max(1),
            wait: 0,
        });
        Ok(())
    }

    fn advance_strokes(&mut self) -> Result<(), EngineError> {
        let mut strokes = std::mem::take(&mut self.strokes);
        let mut result = Ok(());
        for s in &mut strokes {
            if s.wait > 0 {
                s.wait -= 1;
                continue;
            }
            s.wait = s.every - 1;
            let ds = self.blades[s.blade].blade.step();
            let d = next_blade_step(s.remaining, ds);
            s.remaining -= d;
            if let Err(e) = self.blade_move_once(s.blade, d) {
                result = Err(e);
                break;
            }
        }
        strokes.retain(|s| s.remaining != 0.0);
        self.strokes = strokes;
        result
    }

    /// True while a scripted or started stroke is still moving a blade.
    pub fn stroke_in_progress(&self) -> bool {
        !self.strokes.is_empty() || self.next_action < self.actions.len()
    }

    fn blade(&self, i: usize) -> Result<&Blade, SimError> {
        self.blades
            .get(i)
            .map(|b| &b.blade)
            .ok_or(SimError::NoBlade(i, self.blades.len()))
    }

    fn blade_mut(&mut self, i: usize) -> Result<&mut Blade, SimError> {
        let n = self.blades.len();
        self.blades
            .get_mut(i)
            .map(|b| &mut b.blade)
            .ok_or(SimError::NoBlade(i, n))
    }

    /// One blade step of at most Δs: cuts if `distance > 0`.
    fn blade_move_once(&mut self, blade: usize, distance: f32) -> Result<CutReport, EngineError> {
        let (lattice, state, alg) = (&self.lattice, &mut self.state, self.cut_algorithm);
        let b = &mut self.blades[blade].blade;
        let (from, to) = b.advance(distance);
        let step = BladeStep { blade: b, from, to };
        let engine = &mut self.engine;
        let report = if to > from {
            Self::run(&self.pool, || engine.cut(lattice, state, step, alg))?
        } else {
            CutReport::default()
        };
        self.totals.blade_steps += 1;
        if report.springs_cut > 0 {
            self.totals.springs_cut += report.springs_cut;
            self.pieces
                .after_cut(&self.lattice, &mut self.state, &report.broken);
        }
        Ok(report)
    }

    /// Move a blade by `distance` along −d in steps of at most Δs: cuts when positive, only
    /// moves when negative. Returns what the steps cut together.
    pub fn move_blade(&mut self, blade: usize, distance: f32) -> Result<CutReport, SimError> {
        let ds = self.blade(blade)?.step();
        let mut left = distance;
        let mut total = CutReport::default();
        while left != 0.0 {
            let d = next_blade_step(left, ds);
            left -= d;
            let r = self.blade_move_once(blade, d)?;
            total.springs_cut += r.springs_cut;
            total.particles_analysed += r.particles_analysed;
            total.broken.extend(r.broken);
        }
        Ok(total)
    }

    /// Place a blade anywhere (never cuts).
    pub fn reposition_blade(
        &mut self,
        blade: usize,
        a: Vec3,
        b: Vec3,
        d: Vec3,
    ) -> Result<(), SimError> {
        Ok(self.blade_mut(blade)?.reposition(a, b, d)?)
    }

    /// Re-aim a blade with a new direction point D.
    pub fn aim_blade(&mut self, blade: usize, d: Vec3) -> Result<(), SimError> {
        Ok(self.blade_mut(blade)?.aim(d)?)
    }

    /// Change a blade's Δs (0 < Δs < w).
    pub fn set_blade_step(&mut self, blade: usize, ds: f32) -> Result<(), SimError> {
        Ok(self.blade_mut(blade)?.set_step(ds)?)
    }

    pub fn pieces(&self) -> Vec<Piece> {
        self.pieces.pieces()
    }

    /// Centroid, orientation and shape of every piece (positions as of the last
    /// [`Simulation::sync`]).
    pub fn piece_metrics(&self) -> Vec<PieceMetrics> {
        let (lattice, state) = (&self.lattice, &self.state);
        Self::run(&self.pool, || piece_metrics(lattice, state))
    }

    pub fn spring_counts(&self) -> SpringCounts {
        SpringCounts::of_masks(&self.state.alive)
    }

    /// Recount pieces from scratch (after editing masks by hand).
    pub fn relabel_pieces(&mut self) {
        self.pieces = PieceTracker::new(&self.lattice, &mut self.state);
    }
}
