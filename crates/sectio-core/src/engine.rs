//! One contract, two backends: where the physics step and the cut run.
//!
//! An [`Engine`] advances a [`State`] and breaks the springs a blade move cuts. The CPU
//! engine ([`CpuEngine`], here) works on the `State` itself, except that it steps a
//! shape's particles in a packed copy of its own (`step/layout.rs`). The GPU engine
//! (`sectio-gpu`) keeps positions, velocities and masks resident on the device. Both treat
//! the `State` as a mirror:
//!
//! - the alive masks, flags, piece ids, `time` and `steps` of the mirror are always
//!   current (the cut reports every broken spring and the engine clears it in the mirror);
//! - positions and velocities are current only after [`Engine::sync`], which reads them
//!   back (or writes a packed copy back). Nothing is read back per step.
//!
//! # Decision: the mirror, not an abstract state handle
//!
//! Everything outside the step (pieces, metrics, output, the blade API) already reads a
//! `State`. Keeping it as the one place the rest of the program looks, with one rule
//! ("call `sync` before reading positions"), keeps both backends behind the same few
//! calls, and lets the pieces follow the cut on the CPU from the broken springs alone.

use std::sync::Arc;

use glam::Vec3;
pub use rayon::ThreadPoolBuildError;
use serde::{Deserialize, Serialize};

use crate::contact::Candidates;
use crate::contact::Placed;
use crate::cut::{BladeMove, CutAlgorithm, CutReport, SideLabels, cut};
use crate::lattice::Lattice;
use crate::obstacle::Obstacle;
use crate::params::Params;
use crate::state::State;
use crate::step::{BlowUp, ExternalForce, Layout, PackedState, Stepper};

/// Which backend runs a simulation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// All CPU cores (rayon).
    Cpu,
    /// wgpu compute on any adapter, software ones (lavapipe) included.
    Gpu,
    /// A hardware GPU adapter if there is one, else the CPU; never a software rasterizer.
    #[default]
    Auto,
}

impl Backend {
    pub const NAMES: [&'static str; 3] = ["cpu", "gpu", "auto"];

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "cpu" => Some(Self::Cpu),
            "gpu" => Some(Self::Gpu),
            "auto" => Some(Self::Auto),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }
}

/// The worker threads of a simulation: `threads` of them, or rayon's global pool (one per
/// core) for None. Built once, by whoever owns the simulation ([`crate::sim::Simulation`]),
/// and shared with its CPU engine, so pools never nest.
pub fn thread_pool(
    threads: Option<usize>,
) -> Result<Option<Arc<rayon::ThreadPool>>, ThreadPoolBuildError> {
    threads
        .map(|t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map(Arc::new)
        })
        .transpose()
}

/// How many threads `pool` has (None: the global pool's).
pub fn threads_of(pool: Option<&rayon::ThreadPool>) -> usize {
    pool.map_or_else(rayon::current_num_threads, |p| p.current_num_threads())
}

/// Run `f` on `pool`'s threads (None: the global pool).
pub fn install<R: Send>(pool: Option<&rayon::ThreadPool>, f: impl FnOnce() -> R + Send) -> R {
    match pool {
        Some(p) => p.install(f),
        None => f(),
    }
}

/// What can go wrong in an engine.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    BlowUp(#[from] BlowUp),
    /// The device failed (lost, out of memory, a validation error).
    #[error("the GPU failed: {0}")]
    Device(String),
}

/// The stepping and cutting contract both backends implement.
pub trait Engine: Send {
    /// Which backend and device, for people ("cpu, 2 threads", "gpu: NVIDIA H100 (Vulkan)").
    fn describe(&self) -> String;

    /// Which backend this is ([`Backend::Cpu`] or [`Backend::Gpu`]).
    fn backend(&self) -> Backend;

    /// The smallest box holding every particle as the engine last saw it: after each step
    /// on the CPU (from the step's row bounds), as of the last [`Engine::sync`] on the GPU.
    /// None for an empty state.
    fn particle_bounds(&self, state: &State) -> Option<(Vec3, Vec3)> {
        state.pos.bounds()
    }

    /// Advance by one step of `params.solver.dt` (all its integrations), with particle
    /// contacts among `contacts` (None: none). `state.time`, `state.steps` and (CPU) the
    /// rows' bounds and the reach advance; the positions and velocities as [`Engine::sync`]
    /// says.
    fn step(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
        obstacles: &[Obstacle<'_>],
        contacts: Option<&Candidates>,
    ) -> Result<(), EngineError>;

    /// Break the springs one blade move cuts; the report lists every broken spring and
    /// `state.alive` has them cleared.
    fn cut(
        &mut self,
        lattice: &Lattice,
        state: &mut State,
        blade_move: BladeMove<'_>,
        sides: &mut SideLabels,
        algorithm: CutAlgorithm,
    ) -> Result<CutReport, EngineError>;

    /// Make `state.pos` and `state.vel` current (a read-back on the GPU; on the CPU a
    /// write-back of a shape's packed copy, nothing for a box). Reports a blow-up that
    /// happened since the last check.
    fn sync(&mut self, state: &mut State) -> Result<(), EngineError>;

    /// The whole state was replaced or edited by hand (positions, masks, flags): take it.
    fn upload(&mut self, state: &State) -> Result<(), EngineError>;

    /// Only `state.flags` changed (pins): take them.
    fn upload_flags(&mut self, state: &State) -> Result<(), EngineError>;

    /// Wait until the work handed to the device is done, without reading anything back
    /// (for timing; nothing to do on the CPU).
    fn finish(&mut self) -> Result<(), EngineError> {
        Ok(())
    }

    /// The alive masks as the engine holds them, when it holds its own copy (GPU), for
    /// checking that the mirror agrees.
    fn device_masks(&mut self) -> Result<Option<Vec<u32>>, EngineError> {
        Ok(None)
    }
}

/// The CPU backend: [`Stepper`] and [`cut`] on a rayon pool it shares with its owner.
///
/// A shape's particles (a lattice whose rows leave a tenth of its grid or more absent)
/// are stepped packed: the engine keeps them in a `PackedState` (`step/layout.rs`),
/// rows without the absent places around them, and writes positions and velocities back
/// into the caller's `State` at [`Engine::sync`] and before a cut, as the GPU engine reads
/// them back. A step with blades inside the body, particle contacts, position stages or
/// the implicit solver looks at particles by their lattice index, so it writes them back
/// and steps the `State` itself.
pub struct CpuEngine {
    stepper: Stepper,
    pool: Option<Arc<rayon::ThreadPool>>,
    packed: Option<PackedState>,
    /// Whether the state's lattice (of these dims) is worth packing: decided once per state
    /// taken, not at every step ([`Layout::worth_packing`] walks every row).
    worth_packing: Option<([usize; 3], bool)>,
}

impl CpuEngine {
    /// On `pool`'s threads (None: rayon's global pool, one per core); see [`thread_pool`].
    pub fn new(pool: Option<Arc<rayon::ThreadPool>>) -> Self {
        CpuEngine {
            stepper: Stepper::new(),
            pool,
            packed: None,
            worth_packing: None,
        }
    }

    /// Whether `lattice` is worth packing, as decided when this state was first stepped.
    fn worth_packing(&mut self, lattice: &Lattice) -> bool {
        match self.worth_packing {
            Some((dims, worth)) if dims == lattice.dims => worth,
            _ => {
                let worth = Layout::worth_packing(lattice);
                self.worth_packing = Some((lattice.dims, worth));
                worth
            }
        }
    }

    /// Positions and velocities back into `state` from the packed copy, if it is newer.
    fn write_back(&mut self, state: &mut State) {
        if let Some(p) = &mut self.packed {
            install(self.pool.as_deref(), || p.write_back(state));
        }
    }

    /// Run `f` on this engine's threads.
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        install(self.pool.as_deref(), f)
    }

    /// The stepper, to put position stages in its slots ([`Stepper::add_stage`]).
    pub fn stepper_mut(&mut self) -> &mut Stepper {
        &mut self.stepper
    }

    pub fn threads(&self) -> usize {
        threads_of(self.pool.as_deref())
    }
}

impl Engine for CpuEngine {
    fn describe(&self) -> String {
        format!("cpu, {} thread(s)", self.threads())
    }

    fn backend(&self) -> Backend {
        Backend::Cpu
    }

    fn particle_bounds(&self, state: &State) -> Option<(Vec3, Vec3)> {
        // The step keeps the bounds of every row; a state not stepped yet has none.
        if state.row_bounds.is_empty() {
            return state.pos.bounds();
        }
        state
            .row_bounds
            .iter()
            .map(|r| (r.min, r.max))
            .reduce(|(lo, hi), (a, b)| (lo.min(a), hi.max(b)))
    }

    fn step(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
        obstacles: &[Obstacle<'_>],
        contacts: Option<&Candidates>,
    ) -> Result<(), EngineError> {
        let packs = obstacles.is_empty()
            && self.stepper.can_step_packed(params)
            && self.worth_packing(lattice);
        if packs {
            let (stepper, slot) = (&mut self.stepper, &mut self.packed);
            let stepped = install(self.pool.as_deref(), || {
                if !slot.as_ref().is_some_and(|p| p.fits(lattice)) {
                    *slot = Some(PackedState::of(lattice, state));
                }
                let p = slot.as_mut()?;
                let PackedState {
                    layout,
                    state: packed,
                    ahead,
                    candidates_at,
                } = p;
                let contacts = match contacts {
                    None => None,
                    // A candidate the layout does not store (none is absent): the lattice's order.
                    Some(c) => Some(Placed {
                        candidates: c,
                        at: Some(place_candidates(layout, c, candidates_at)?),
                        piece: Some(&state.piece),
                    }),
                };
                // The grab tool's particles by their packed index (an absent one is held).
                let external: Vec<ExternalForce> = external
                    .iter()
                    .filter_map(|e| {
                        let k = layout.index_of(e.particle as usize)?;
                        Some(ExternalForce {
                            particle: k as u32,
                            ..*e
                        })
                    })
                    .collect();
                let result =
                    stepper.step_packed(layout, lattice, params, packed, &external, contacts);
                *ahead = true;
                p.report_to(state);
                Some(result)
            });
            if let Some(result) = stepped {
                return result.map_err(EngineError::from);
            }
        }
        self.write_back(state);
        self.packed = None;
        let stepper = &mut self.stepper;
        install(self.pool.as_deref(), || {
            stepper.step_with(lattice, params, state, external, obstacles, contacts)
        })
        .map_err(EngineError::from)
    }

    fn cut(
        &mut self,
        lattice: &Lattice,
        state: &mut State,
        blade_move: BladeMove<'_>,
        sides: &mut SideLabels,
        algorithm: CutAlgorithm,
    ) -> Result<CutReport, EngineError> {
        // The cut reads the positions.
        self.write_back(state);
        let report = self.install(|| cut(lattice, state, blade_move, sides, algorithm));
        if let Some(p) = &mut self.packed {
            let ends = report.broken.iter().flat_map(|&(a, b)| [a, b]);
            p.take_alive(state, ends.map(|i| i as usize));
        }
        Ok(report)
    }

    fn sync(&mut self, state: &mut State) -> Result<(), EngineError> {
        self.write_back(state);
        Ok(())
    }

    fn upload(&mut self, _state: &State) -> Result<(), EngineError> {
        // The state is the caller's own; what the engine keeps about it goes stale.
        self.stepper.state_replaced();
        self.packed = None;
        self.worth_packing = None;
        Ok(())
    }

    fn upload_flags(&mut self, state: &State) -> Result<(), EngineError> {
        if let Some(p) = &mut self.packed {
            install(self.pool.as_deref(), || p.take_flags(state));
        }
        Ok(())
    }
}

/// The packed index of every contact candidate, made again when the candidates change
/// (`cache`: their generation and those indices); None if one is not stored.
fn place_candidates<'a>(
    layout: &Layout,
    candidates: &Candidates,
    cache: &'a mut Option<(u64, Vec<u32>)>,
) -> Option<&'a [u32]> {
    let generation = candidates.generation();
    if cache.as_ref().is_none_or(|(g, _)| *g != generation) {
        let at: Option<Vec<u32>> = candidates
            .list()
            .iter()
            .map(|&i| layout.index_of(i as usize).map(|k| k as u32))
            .collect();
        *cache = Some((generation, at?));
    }
    cache.as_ref().map(|(_, at)| at.as_slice())
}
