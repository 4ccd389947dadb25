//! The simulation: a lattice, its parameters and state, its blades, and the order things
//! happen in during one step.
//!
//! # One step, in order
//!
//! 1. physics on the engine (`Stepper::step` on the CPU: the stages of
//!    [`crate::step::Stage::ORDER`], `solver.integrations` times);
//! 2. scripted actions whose time has come (start a stroke, reposition, re-aim, change Δs);
//! 3. strokes in progress advance their blade and cut: one Δs every so many steps, or
//!    at a speed in simulated time ([`Pace`]);
//! 4. pieces are recomputed if a spring broke.
//!
//! The step and the cut run on an [`Engine`] (CPU or GPU, see `engine.rs`). With either
//! engine, `state.pos` and `state.vel` are current only after [`Simulation::sync`] (the
//! GPU keeps them on the device, the CPU engine a shape's packed); the masks, flags,
//! pieces, time and step count always are.
//!
//! # Decision: one owner for threads and strokes
//!
//! The simulation owns the worker pool (rapier's `Option<Arc<ThreadPool>>`) and hands the
//! same pool to its CPU engine, so the step, the cut and the piece metrics run on one set
//! of threads and never nest pools. Strokes ([`Stroke`]) are the simulation's too: scenes'
//! scripted actions and the viewer's continuous cut start and stop them through the same
//! calls ([`Simulation::start_stroke`], [`Simulation::stop_stroke`]), and "the blade is
//! through" asks the engine for the particles' bounds ([`Engine::particle_bounds`]).
//!
//! The viewer and scripted actions use the same blade API ([`Simulation::move_blade`],
//! [`Simulation::reposition_blade`], [`Simulation::aim_blade`], [`Simulation::set_blade_ds`]).

use std::sync::Arc;

use glam::Vec3;

use crate::blade::{Blade, BladeError};
use crate::contact::Candidates;
use crate::cut::{BladeMove, CutAlgorithm, CutReport, SideLabels};
use crate::engine::{Backend, CpuEngine, Engine, EngineError, install, thread_pool, threads_of};
use crate::lattice::{Lattice, SpringCounts};
use crate::obstacle::{BladeContact, Obstacle};
use crate::params::{Params, Room};
use crate::pieces::{Piece, PieceMetrics, PieceTracker, piece_metrics};
use crate::state::State;
use crate::step::ExternalForce;
use crate::surface::Crossings;

/// A blade with the name scenes and actions refer to it by.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedBlade {
    pub name: String,
    pub blade: Blade,
    /// How it holds the material back while inside it ([`crate::obstacle`]).
    pub contact: BladeContact,
}

impl NamedBlade {
    /// A blade with the default contact.
    pub fn new(name: impl Into<String>, blade: Blade) -> Self {
        NamedBlade {
            name: name.into(),
            blade,
            contact: BladeContact::default(),
        }
    }
}

/// The blades that hold the material back in the next step: those whose stroke has
/// passed particles and whose body meets the box around the particles. `bounds` is asked
/// only when some blade has passed particles (None: not known, every such blade holds).
fn obstacles<'a>(
    blades: &[NamedBlade],
    sides: &'a [SideLabels],
    bounds: impl FnOnce() -> Option<(Vec3, Vec3)>,
    room: Room,
) -> Vec<Obstacle<'a>> {
    let holding: Vec<(&NamedBlade, &SideLabels)> = blades
        .iter()
        .zip(sides)
        .filter(|(b, s)| b.contact.enabled && s.belong_to(&b.blade) && s.labelled() > 0)
        .collect();
    if holding.is_empty() {
        return Vec::new();
    }
    let (lo, hi) = bounds().unwrap_or((Vec3::NEG_INFINITY, Vec3::INFINITY));
    holding
        .into_iter()
        .filter(|(b, _)| {
            let bl = &b.blade;
            let (b_lo, b_hi) = bl.swept_box(bl.travel() - bl.width(), bl.travel());
            b_hi.cmpge(lo).all() && b_lo.cmple(hi).all()
        })
        .map(|(b, sides)| Obstacle {
            blade: b.blade,
            sides,
            contact: b.contact,
            room,
        })
        .collect()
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
    /// Simulated time it starts at \[s\].
    pub at: f64,
    /// Index into the simulation's blades.
    pub blade: usize,
    pub kind: ActionKind,
    /// New Δs, applied first.
    pub ds: Option<f32>,
    /// How fast a stroke's blade goes.
    pub pace: Pace,
}

/// How fast a stroke's blade goes.
///
/// # Decision: a speed in simulated time beside steps per move
///
/// The paper paces its blade in steps (Δs every so many steps of 0.2 ms), and scenes
/// keep that: [`Pace::Steps`] moves on exactly those steps, so a scene's cut is the
/// same step for step. But a step is 10⁻⁴ s under the explicit schemes and 1/60 s under
/// the large-step solver, so the same `every` is 100 times slower in simulated time
/// under one than the other. [`Pace::Speed`] is metres per simulated second whatever
/// the step: each step the stroke is owed speed × dt of travel and makes as many moves
/// of Δs as it is owed (the first at once, as with steps), so at a large step several
/// moves fall in one step, each a whole blade move that cuts and splits as any other.
/// The viewer's blade and `sectio bench --realtime` (which changes the step) use it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// One blade move every this many simulation steps (≥ 1).
    Steps(u32),
    /// Metres per simulated second (> 0).
    Speed(f32),
}

impl Default for Pace {
    fn default() -> Self {
        Pace::Steps(1)
    }
}

impl Pace {
    /// The blade's speed [m/s] with moves of `ds` and steps of `dt`.
    pub fn speed(self, ds: f32, dt: f32) -> f32 {
        match self {
            Pace::Steps(n) => ds / (n.max(1) as f32 * dt),
            Pace::Speed(v) => v,
        }
    }

    /// The most blade moves of `ds` one step of `dt` needs at this pace (steps: one).
    pub fn moves_per_step(self, ds: f32, dt: f32) -> f32 {
        match self {
            Pace::Steps(_) => 1.0,
            Pace::Speed(v) => (v * dt / ds).ceil(),
        }
    }

    /// Whether one step of `dt` holds this pace's moves of `ds` ([`MAX_MOVES_PER_STEP`]).
    pub fn fits_a_step(self, ds: f32, dt: f32) -> bool {
        self.moves_per_step(ds, dt) <= MAX_MOVES_PER_STEP
    }

    /// The fastest speed a step of `dt` holds at moves of `ds` [m/s], just under the most
    /// so that its rounding never passes it.
    pub fn fastest(ds: f32, dt: f32) -> f32 {
        0.999 * MAX_MOVES_PER_STEP * ds / dt
    }

    /// A stroke's pace from its `every` (steps per move, in the scenes' range) or its
    /// `speed` [m/s] (the same): one of them, or neither (every step). The one rule of
    /// scenes' actions and the Python API; an error names the key at fault and why.
    pub fn from_keys(
        every: Option<i64>,
        speed: Option<f64>,
    ) -> Result<Pace, (&'static str, String)> {
        match (every, speed) {
            (Some(_), Some(_)) => Err((
                "speed",
                "give either every (steps per blade move) or speed (m/s), not both".into(),
            )),
            (_, Some(v)) => crate::ranges::ACTION_SPEED
                .check(v)
                .map(|v| Pace::Speed(v as f32))
                .map_err(|m| ("speed", m)),
            (every, None) => crate::ranges::ACTION_EVERY
                .check_int(every.unwrap_or(1))
                .map(|n| Pace::Steps(n as u32))
                .map_err(|m| ("every", m)),
        }
    }
}

/// The most blade moves a stroke makes in one step ([`Pace::Speed`] at a large step):
/// a scene whose speed would need more is refused, and the viewer's pace is held to it.
pub const MAX_MOVES_PER_STEP: f32 = 256.0;

/// When a stroke ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StrokeEnd {
    /// After this distance \[m\].
    After(f32),
    /// Cutting: once the blade's back has passed every particle (the cut is over).
    /// Retracting: when stopped.
    Through,
    /// When [`Simulation::stop_stroke`] is called.
    WhenStopped,
}

/// A blade moving by itself at its [`Pace`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stroke {
    pub blade: usize,
    /// True: along −d, cutting; false: along +d, backing off.
    pub cutting: bool,
    pub end: StrokeEnd,
    pub pace: Pace,
    /// [`Pace::Steps`]: steps to wait before the next blade move.
    wait: u32,
    /// [`Pace::Speed`]: the travel owed and not yet made [m].
    owed: f64,
}

impl Stroke {
    /// A cutting stroke of `distance` \[m\].
    pub fn cut(blade: usize, distance: f32) -> Self {
        Self::new(blade, true, StrokeEnd::After(distance))
    }

    /// A cutting stroke that stops once the blade is through the body.
    pub fn cut_through(blade: usize) -> Self {
        Self::new(blade, true, StrokeEnd::Through)
    }

    /// Backing off by `distance` \[m\].
    pub fn retract(blade: usize, distance: f32) -> Self {
        Self::new(blade, false, StrokeEnd::After(distance))
    }

    /// Backing off until stopped.
    pub fn retract_until_stopped(blade: usize) -> Self {
        Self::new(blade, false, StrokeEnd::WhenStopped)
    }

    /// One blade move every `every` simulation steps (at least 1).
    pub fn every(self, every: u32) -> Self {
        self.paced(Pace::Steps(every.max(1)))
    }

    /// At `speed` metres per simulated second, whatever the step.
    pub fn at_speed(self, speed: f32) -> Self {
        self.paced(Pace::Speed(speed))
    }

    /// At `pace`.
    pub fn paced(mut self, pace: Pace) -> Self {
        self.pace = pace;
        self
    }

    /// The blade's moves in the step just taken, of length `dt`, at moves of `ds`.
    fn moves_now(&mut self, ds: f32, dt: f32) -> usize {
        match self.pace {
            Pace::Steps(n) => {
                if self.wait > 0 {
                    self.wait -= 1;
                    return 0;
                }
                self.wait = n.max(1) - 1;
                1
            }
            Pace::Speed(v) => {
                // The moves owed by the step's start (a move is due once nearly a
                // whole Δs is owed: v·dt summed over n steps falls short of n·v·dt by
                // rounding), then this step's travel, owed from the next.
                let due = (self.owed / f64::from(ds) + 1e-4).floor();
                // A started stroke owes at most MAX_MOVES_PER_STEP per step (checked at
                // its start); what a Δs made smaller later would owe beyond that is
                // dropped, not carried into the next steps.
                let moves = due.clamp(0.0, f64::from(MAX_MOVES_PER_STEP));
                self.owed = if due > moves {
                    0.0
                } else {
                    (self.owed - moves * f64::from(ds)).max(0.0)
                };
                self.owed += f64::from(v) * f64::from(dt);
                moves as usize
            }
        }
    }

    fn new(blade: usize, cutting: bool, end: StrokeEnd) -> Self {
        Stroke {
            blade,
            cutting,
            end,
            pace: Pace::default(),
            wait: 0,
            owed: 0.0,
        }
    }

    /// The signed distance of the next blade move (positive cuts), given Δs.
    fn next_move(&self, ds: f32) -> f32 {
        let sign = if self.cutting { 1.0 } else { -1.0 };
        match self.end {
            StrokeEnd::After(left) => next_blade_move(sign * left, ds),
            StrokeEnd::Through | StrokeEnd::WhenStopped => sign * ds,
        }
    }
}

/// The next blade move of a move with `remaining` still to go: Δs, with the sign of the
/// move, or what is left. A leftover below 10⁻⁴·Δs is rounding (0.1 m is not ten moves of
/// 0.01 m in f32) and goes with this move rather than making a move of its own.
fn next_blade_move(remaining: f32, ds: f32) -> f32 {
    let left = remaining.abs();
    remaining.signum() * if left <= ds * (1.0 + 1e-4) { left } else { ds }
}

/// The most blade moves one stroke or one `move_blade` may take: 2²², so that the
/// distance left, counted down in f32 by Δs, always shrinks.
pub const MAX_BLADE_MOVES: f32 = 4_194_304.0;

/// A move of `distance` in moves of `ds` can be carried out.
fn check_moves(distance: f32, ds: f32) -> Result<(), SimError> {
    let moves = distance.abs() / ds;
    if distance.is_finite() && moves <= MAX_BLADE_MOVES {
        Ok(())
    } else {
        Err(SimError::Moves { distance, ds })
    }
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
    #[error(
        "a blade move of {distance} m in steps of Δs = {ds} m: it must be finite and at most {MAX_BLADE_MOVES} moves of Δs"
    )]
    Moves { distance: f32, ds: f32 },
    #[error("a blade speed of {0} m/s: it must be finite and above 0")]
    Speed(f32),
    #[error(
        "a blade speed of {speed} m/s at Δs = {ds} m is more than {MAX_MOVES_PER_STEP} blade moves in one step of {dt} s (lower the speed or raise Δs)"
    )]
    TooFast { speed: f32, ds: f32, dt: f32 },
}

/// Totals since the start, for summaries.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CutTotals {
    pub blade_moves: u64,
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
    /// Per blade, the side labels of its current stroke (`cut.rs`); a blade that starts
    /// another stroke (new, repositioned) finds them cleared.
    sides: Vec<SideLabels>,
    engine: Box<dyn Engine>,
    pieces: PieceTracker,
    /// The particles that can touch ([`crate::contact`]).
    candidates: Candidates,
    /// Where every spring a blade broke crossed it ([`crate::surface`]).
    crossings: Crossings,
    pool: Option<Arc<rayon::ThreadPool>>,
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
        let pool = thread_pool(threads)?;
        actions.sort_by(|a, b| a.at.total_cmp(&b.at));
        let pieces = install(pool.as_deref(), || PieceTracker::new(&lattice, &mut state));
        let candidates = install(pool.as_deref(), || {
            Candidates::of_state(&lattice, &params, &state)
        });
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
            sides: Vec::new(),
            engine: Box::new(CpuEngine::new(pool.clone())),
            pieces,
            candidates,
            crossings: Crossings::default(),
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

    /// Back to the CPU engine, on this simulation's threads.
    pub fn use_cpu(&mut self) -> Result<(), EngineError> {
        self.set_engine(Box::new(CpuEngine::new(self.pool.clone())))
    }

    /// The engine the step and the cut run on.
    pub fn engine(&self) -> &dyn Engine {
        self.engine.as_ref()
    }

    /// The worker threads (None: rayon's global pool, one per core).
    pub fn thread_pool(&self) -> Option<&Arc<rayon::ThreadPool>> {
        self.pool.as_ref()
    }

    /// How many worker threads the CPU work runs on.
    pub fn threads(&self) -> usize {
        threads_of(self.pool.as_deref())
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
        // The blades' side labels stay: they say which side of each stroke's swept
        // surface a particle belongs to, which editing positions does not change.
        self.relabel_pieces();
        self.engine.upload(&self.state)
    }

    /// One simulation step (see the module docs for the order).
    pub fn step(&mut self) -> Result<(), EngineError> {
        // The CPU knows the particles' bounds after every step; the GPU's mirror may be
        // old, so there every blade that has passed particles holds (the kernel looks only
        // at those).
        let (engine, state) = (&self.engine, &self.state);
        let bounds = || {
            (engine.backend() == Backend::Cpu)
                .then(|| engine.particle_bounds(state))
                .flatten()
        };
        let obstacles = obstacles(&self.blades, &self.sides, bounds, self.params.world.room);
        let contacts = self.params.contacts.enabled.then_some(&self.candidates);
        self.engine.step(
            &self.lattice,
            &self.params,
            &mut self.state,
            &self.external,
            &obstacles,
            contacts,
        )?;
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
        if let Some(ds) = a.ds {
            self.set_blade_ds(a.blade, ds)?;
        }
        let stroke = match a.kind {
            ActionKind::Cut(d) => Stroke::cut(a.blade, d),
            ActionKind::Retract(d) => Stroke::retract(a.blade, d),
            ActionKind::Reposition { a: pa, b, d } => {
                return self.reposition_blade(a.blade, pa, b, d);
            }
            ActionKind::Aim(d) => return self.aim_blade(a.blade, d),
        };
        self.start_stroke(stroke.paced(a.pace))
    }

    /// Start a stroke; it replaces the blade's stroke in progress, if any. The blade moves
    /// for the first time in the next step.
    pub fn start_stroke(&mut self, stroke: Stroke) -> Result<(), SimError> {
        let ds = self.blade(stroke.blade)?.ds();
        if let StrokeEnd::After(d) = stroke.end {
            check_moves(d, ds)?;
        }
        self.strokes.retain(|s| s.blade != stroke.blade);
        let pace = match stroke.pace {
            Pace::Steps(n) => Pace::Steps(n.max(1)),
            Pace::Speed(v) if !(v.is_finite() && v > 0.0) => return Err(SimError::Speed(v)),
            Pace::Speed(v) => {
                let dt = self.params.solver.dt;
                if !stroke.pace.fits_a_step(ds, dt) {
                    return Err(SimError::TooFast { speed: v, ds, dt });
                }
                Pace::Speed(v)
            }
        };
        self.strokes.push(Stroke {
            pace,
            wait: 0,
            // The first move comes at once, as with steps.
            owed: f64::from(ds),
            ..stroke
        });
        Ok(())
    }

    /// Stop the blade's stroke, if it has one; the blade stays where it is.
    pub fn stop_stroke(&mut self, blade: usize) {
        self.strokes.retain(|s| s.blade != blade);
    }

    /// The blade's stroke in progress.
    pub fn stroke(&self, blade: usize) -> Option<&Stroke> {
        self.strokes.iter().find(|s| s.blade == blade)
    }

    /// Every stroke in progress.
    pub fn strokes(&self) -> &[Stroke] {
        &self.strokes
    }

    fn advance_strokes(&mut self) -> Result<(), EngineError> {
        let mut strokes = std::mem::take(&mut self.strokes);
        let mut result = Ok(());
        let mut done = vec![false; strokes.len()];
        let dt = self.params.solver.dt;
        'strokes: for (k, s) in strokes.iter_mut().enumerate() {
            let Some(ds) = self.blades.get(s.blade).map(|b| b.blade.ds()) else {
                done[k] = true;
                continue;
            };
            for _ in 0..s.moves_now(ds, dt) {
                let d = s.next_move(ds);
                if let Err(e) = self.blade_move_once(s.blade, d) {
                    result = Err(e);
                    break 'strokes;
                }
                done[k] = match &mut s.end {
                    StrokeEnd::After(left) => {
                        *left -= d.abs();
                        *left <= 0.0
                    }
                    StrokeEnd::Through => s.cutting && self.blade_through(s.blade),
                    StrokeEnd::WhenStopped => false,
                };
                if done[k] {
                    break;
                }
            }
        }
        let mut done = done.into_iter();
        strokes.retain(|_| !done.next().unwrap_or(false));
        self.strokes = strokes;
        result
    }

    /// Whether the blade's back edge is past every particle (a cut is over): the corners of
    /// the particles' bounds, as the engine knows them, all lie behind it along −d.
    pub fn blade_through(&self, blade: usize) -> bool {
        let Some(b) = self.blades.get(blade).map(|b| b.blade) else {
            return true;
        };
        let Some((lo, hi)) = self.engine.particle_bounds(&self.state) else {
            return true;
        };
        let back = b.travel() - b.width();
        (0..8).all(|k| {
            let c = Vec3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            b.frame(c).y < back
        })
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

    /// One blade move of at most Δs: cuts if `distance > 0`.
    fn blade_move_once(&mut self, blade: usize, distance: f32) -> Result<CutReport, EngineError> {
        if self.sides.len() < self.blades.len() {
            self.sides
                .resize_with(self.blades.len(), SideLabels::default);
        }
        let b = &mut self.blades[blade].blade;
        let (from, to) = b.advance(distance);
        let mv = BladeMove { blade: b, from, to };
        let report = if crate::cut::moves_cut(from, to) {
            // The engine's decision (`cut::label_and_break`) starts the labels afresh
            // when the blade began another stroke.
            self.engine.cut(
                &self.lattice,
                &mut self.state,
                mv,
                &mut self.sides[blade],
                self.cut_algorithm,
            )?
        } else {
            CutReport::default()
        };
        self.totals.blade_moves += 1;
        if report.springs_cut > 0 {
            self.totals.springs_cut += report.springs_cut;
            self.crossings.record(&self.lattice, &report);
            let (pieces, lattice, state) = (&mut self.pieces, &self.lattice, &mut self.state);
            let split = install(self.pool.as_deref(), || {
                pieces.after_cut(lattice, state, &report.broken)
            });
            self.candidates.add_ends(&report.broken);
            if split {
                self.candidates.pieces_changed();
            }
        }
        Ok(report)
    }

    /// Move a blade by `distance` along −d in moves of at most Δs: cuts when positive, only
    /// backs off when negative. Returns what the moves cut together.
    pub fn move_blade(&mut self, blade: usize, distance: f32) -> Result<CutReport, SimError> {
        let ds = self.blade(blade)?.ds();
        check_moves(distance, ds)?;
        let mut left = distance;
        let mut total = CutReport::default();
        while left != 0.0 {
            let d = next_blade_move(left, ds);
            left -= d;
            let r = self.blade_move_once(blade, d)?;
            total.springs_cut += r.springs_cut;
            total.particles_analysed += r.particles_analysed;
            total.broken.extend(r.broken);
            total.crossings.extend(r.crossings);
        }
        Ok(total)
    }

    /// The side labels of a blade's current stroke (None before it has cut, or once it
    /// started another stroke).
    pub fn side_labels(&self, blade: usize) -> Option<&SideLabels> {
        let b = self.blades.get(blade)?;
        self.sides.get(blade).filter(|s| s.belong_to(&b.blade))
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
    pub fn set_blade_ds(&mut self, blade: usize, ds: f32) -> Result<(), SimError> {
        Ok(self.blade_mut(blade)?.set_ds(ds)?)
    }

    pub fn pieces(&self) -> Vec<Piece> {
        self.pieces.pieces()
    }

    /// Centroid, orientation and shape of every piece (positions as of the last
    /// [`Simulation::sync`]).
    pub fn piece_metrics(&self) -> Vec<PieceMetrics> {
        let (lattice, state) = (&self.lattice, &self.state);
        install(self.pool.as_deref(), || piece_metrics(lattice, state))
    }

    pub fn spring_counts(&self) -> SpringCounts {
        SpringCounts::of_masks(&self.state.alive)
    }

    /// Recount pieces, and the particles that can touch, from scratch (after editing
    /// masks by hand).
    pub fn relabel_pieces(&mut self) {
        let (lattice, state) = (&self.lattice, &mut self.state);
        self.pieces = install(self.pool.as_deref(), || PieceTracker::new(lattice, state));
        self.recount_candidates();
    }

    /// Take new parameters. A material or gravity change can make a body soft enough
    /// for its height that its inside takes part in contacts
    /// ([`crate::contact::crushable`]), so the particles that can touch are recounted
    /// when either changes.
    pub fn set_params(&mut self, params: Params) {
        let key = |p: &Params| (p.material, p.interior_mass, p.world.gravity);
        let before = key(&self.params);
        self.params = params;
        if before != key(&params) {
            self.recount_candidates();
        }
    }

    /// The particles that can touch, from scratch (a new list generation).
    fn recount_candidates(&mut self) {
        let (lattice, params, state) = (&self.lattice, &self.params, &self.state);
        self.candidates = install(self.pool.as_deref(), || {
            Candidates::of_state(lattice, params, state)
        });
    }

    /// The particles that can touch ([`crate::contact::Candidates`]).
    pub fn contact_candidates(&self) -> &Candidates {
        &self.candidates
    }

    /// Where every spring a blade broke crossed it ([`crate::surface`]).
    pub fn crossings(&self) -> &Crossings {
        &self.crossings
    }
}
