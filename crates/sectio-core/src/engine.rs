//! One contract, two backends: where the physics step and the cut run.
//!
//! An [`Engine`] advances a [`State`] and breaks the springs a blade move cuts. The CPU
//! engine ([`CpuEngine`], here) works on the `State` itself. The GPU engine
//! (`sectio-gpu`) keeps positions, velocities and masks resident on the device and treats
//! the `State` as a mirror:
//!
//! - the alive masks, flags, piece ids, `time` and `steps` of the mirror are always
//!   current (the cut reports every broken spring and the engine clears it in the mirror);
//! - positions and velocities are current only after [`Engine::sync`], which reads them
//!   back. Nothing is read back per step.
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
use crate::cut::{BladeMove, CutAlgorithm, CutReport, SideLabels, cut};
use crate::lattice::Lattice;
use crate::obstacle::Obstacle;
use crate::params::Params;
use crate::state::State;
use crate::step::{BlowUp, ExternalForce, Stepper};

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
    /// contacts among `contacts` (None: none). `state.time` and `state.steps` advance; on
    /// the CPU everything else does too.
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

    /// Make `state.pos` and `state.vel` current (a read-back on the GPU; nothing on the
    /// CPU). Reports a blow-up that happened since the last check.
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
pub struct CpuEngine {
    stepper: Stepper,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl CpuEngine {
    /// On `pool`'s threads (None: rayon's global pool, one per core); see [`thread_pool`].
    pub fn new(pool: Option<Arc<rayon::ThreadPool>>) -> Self {
        CpuEngine {
            stepper: Stepper::new(),
            pool,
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
        Ok(self.install(|| cut(lattice, state, blade_move, sides, algorithm)))
    }

    fn sync(&mut self, _state: &mut State) -> Result<(), EngineError> {
        Ok(())
    }

    fn upload(&mut self, _state: &State) -> Result<(), EngineError> {
        // The state is the caller's own; only what the stepper keeps about it goes stale.
        self.stepper.state_replaced();
        Ok(())
    }

    fn upload_flags(&mut self, _state: &State) -> Result<(), EngineError> {
        Ok(())
    }
}
