//! Sectio's core: the particle mass-spring lattice, its physics on all CPU cores, the blade
//! and the cut, pieces and their metrics, scene files.
//!
//! Data flows one way: scene → [`Lattice`] + [`Params`] → [`State`] → step and cut stages →
//! pieces, metrics, frames. Nothing here knows about screens or GPUs: the GPU
//! backend (`sectio-gpu`) implements the same [`Engine`] contract.

pub mod alloc;
pub mod bench;
pub mod blade;
pub mod contact;
pub mod cut;
pub mod engine;
pub mod lattice;
pub mod obstacle;
pub mod params;
pub mod pieces;
pub mod ranges;
pub mod scene;
pub mod shape;
pub mod sim;
pub mod state;
pub mod step;
pub mod surface;

pub use contact::{Candidates, Contacts};
pub use engine::{Backend, CpuEngine, Engine, EngineError};
pub use lattice::{Body, Lattice, SpringCounts, SpringKind};
pub use params::{Integrator, Material, MaterialPreset, Params, Room, Solver, SpringParams, World};
pub use state::{State, Vec3s};
pub use step::{BlowUp, ExternalForce, Stepper};
