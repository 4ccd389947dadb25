//! The one parameter struct: material, world and solver, every field with its default
//! and its allowed range. Scene files fill it (`scene.rs`), the CLI and the viewer edit it,
//! the step reads it.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::lattice::SpringKind;

/// Stiffness and damping of one spring kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpringParams {
    /// Hooke constant k [N/m], ≥ 0.
    pub stiffness: f32,
    /// Damping along the spring c [N·s/m], ≥ 0: force c·((v_j − v_i)·dir) on particle i.
    pub damping: f32,
}

/// The material: one [`SpringParams`] per kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub structural: SpringParams,
    pub shear: SpringParams,
    pub bend: SpringParams,
}

/// Named materials of the paper's Figure 12.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MaterialPreset {
    Rigid,
    Soft,
    VerySoft,
}

impl MaterialPreset {
    pub const NAMES: [&'static str; 3] = ["rigid", "soft", "very-soft"];

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "rigid" => Some(Self::Rigid),
            "soft" => Some(Self::Soft),
            "very-soft" => Some(Self::VerySoft),
            _ => None,
        }
    }

    /// Young's modulus E [Pa] and damping ratio ζ of the preset.
    ///
    /// Chosen for a body of water's density (1000 kg/m³) some decimetres tall: gravity
    /// strains a column of height h by about ρgh/E, i.e. ≈0.5 % (rigid), ≈5 % (soft) and
    /// ≈50 % (very soft, it slumps) for h = 0.15 m.
    pub fn modulus_and_damping(self) -> (f32, f32) {
        match self {
            Self::Rigid => (3.0e5, 0.08),
            Self::Soft => (3.0e4, 0.05),
            Self::VerySoft => (4.0e2, 0.05),
        }
    }

    /// Spring constants for spacing `p` and particle mass `m`; see [`Material::from_modulus`].
    pub fn material(self, step: f32, particle_mass: f32) -> Material {
        let (e, zeta) = self.modulus_and_damping();
        Material::from_modulus(e, zeta, step, particle_mass)
    }
}

impl Material {
    /// Spring constants from Young's modulus `e` [Pa] and damping ratio `zeta`.
    ///
    /// A cubic lattice of structural springs k at spacing p has modulus ≈ k/p along an axis,
    /// so k_structural = E·p; shear and bend take 1/2 and 1/5 of it (the peers' ratios
    /// 5000 : 2500 : 1000). Damping of each kind is ζ times the critical damping
    /// 2·√(k·m) of one spring between two particles, so behaviour changes little with p.
    pub fn from_modulus(e: f32, zeta: f32, step: f32, particle_mass: f32) -> Material {
        let spring = |k: f32| SpringParams {
            stiffness: k,
            damping: zeta * 2.0 * (k * particle_mass).sqrt(),
        };
        let k = e * step;
        Material {
            structural: spring(k),
            shear: spring(k / 2.0),
            bend: spring(k / 5.0),
        }
    }

    pub fn of_kind(&self, kind: SpringKind) -> SpringParams {
        match kind {
            SpringKind::Structural => self.structural,
            SpringKind::Shear => self.shear,
            SpringKind::Bend => self.bend,
        }
    }

    pub fn of_kind_mut(&mut self, kind: SpringKind) -> &mut SpringParams {
        match kind {
            SpringKind::Structural => &mut self.structural,
            SpringKind::Shear => &mut self.shear,
            SpringKind::Bend => &mut self.bend,
        }
    }

    /// Sum over the 24 springs of one interior particle of (stiffness, damping).
    pub fn per_particle_sums(&self) -> (f32, f32) {
        let k = 6.0 * self.structural.stiffness
            + 12.0 * self.shear.stiffness
            + 6.0 * self.bend.stiffness;
        let c = 6.0 * self.structural.damping + 12.0 * self.shear.damping + 6.0 * self.bend.damping;
        (k, c)
    }
}

/// The room: an axis-aligned box the particles can never leave.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Room {
    pub min: Vec3,
    pub max: Vec3,
}

impl Room {
    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }
}

/// Everything around the object.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct World {
    /// Gravity [m/s²]. Default (0, −9.81, 0).
    pub gravity: Vec3,
    /// Wind: the velocity the air moves with [m/s]. Default 0.
    pub wind: Vec3,
    /// Linear air drag per particle [N·s/m], ≥ 0: force −drag·(v − wind). Default 0.01.
    pub drag: f32,
    /// The room. Default: 2 m × 1 m × 2 m, floor at y = 0, centred on x = z = 0.
    pub room: Room,
    /// Restitution of the walls in [0, 1]: the normal speed kept after a bounce. Default 0.3.
    pub restitution: f32,
    /// Coulomb friction coefficient of the walls, ≥ 0. Default 0.5.
    pub friction: f32,
}

impl Default for World {
    fn default() -> Self {
        World {
            gravity: Vec3::new(0.0, -9.81, 0.0),
            wind: Vec3::ZERO,
            drag: 0.01,
            room: Room {
                min: Vec3::new(-1.0, 0.0, -1.0),
                max: Vec3::new(1.0, 1.0, 1.0),
            },
            restitution: 0.3,
            friction: 0.5,
        }
    }
}

/// Time integration scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    /// The paper's scheme (SPEC §2): x += v·dt + ½·a·dt², v += a·dt. Explicit; it adds a
    /// little energy each step (growth factor 1 + ½ω²dt² for an undamped mode), so it
    /// needs spring damping to stay stable.
    Paper,
    /// Semi-implicit (symplectic) Euler: v += a·dt, x += v·dt. Energy stays bounded for
    /// ω·dt < 2. The default.
    SymplecticEuler,
}

impl Integrator {
    pub const NAMES: [&'static str; 2] = ["paper", "symplectic-euler"];
    pub const ALL: [Integrator; 2] = [Integrator::Paper, Integrator::SymplecticEuler];

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "paper" => Some(Self::Paper),
            "symplectic-euler" => Some(Self::SymplecticEuler),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::SymplecticEuler => "symplectic-euler",
        }
    }

    /// The number the GPU kernels know this scheme by (`INTEGRATOR_*` in the WGSL
    /// prelude).
    pub const fn code(self) -> u32 {
        match self {
            Self::SymplecticEuler => 0,
            Self::Paper => 1,
        }
    }
}

/// How time advances.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Solver {
    pub integrator: Integrator,
    /// One simulation step [s], in (0, 0.1]. Default 2e-4. Blade moves and scripted
    /// actions happen once per step.
    pub dt: f32,
    /// Integrations per simulation step, each of dt/integrations, in [1, 1000]. Default 1.
    /// Scenes call them `substeps`; the code says *integration* so that "step" means only
    /// a simulation step.
    pub integrations: u32,
}

impl Default for Solver {
    fn default() -> Self {
        Solver {
            integrator: Integrator::SymplecticEuler,
            dt: 2e-4,
            integrations: 1,
        }
    }
}

impl Solver {
    /// Length of one integration [s].
    pub fn h(&self) -> f32 {
        self.dt / self.integrations as f32
    }
}

/// The whole parameter set of a simulation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    pub material: Material,
    /// Mass of every particle [kg], > 0.
    pub particle_mass: f32,
    pub world: World,
    pub solver: Solver,
}

/// Stability estimate of the explicit step for the stiffest particle.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct StabilityEstimate {
    /// Upper bound of the highest angular frequency of the lattice [rad/s]
    /// (Gershgorin: ω²_max ≤ 2·Σk/m over one particle's 24 springs).
    pub omega_max: f32,
    /// Largest integration length h = dt/integrations that the estimate calls stable [s].
    pub max_h: f32,
}

impl Params {
    /// Whether one integration, h = dt / integrations, lies inside [`Params::stability`].
    pub fn inside_stability_estimate(&self) -> bool {
        self.solver.h() <= self.stability().max_h
    }

    /// Stable-step estimate for the chosen integrator.
    ///
    /// Symplectic Euler: ω·h < 2 for the stiffness, and Σc·h/m < 1 for the explicit damping.
    /// Paper: the same, and more: it multiplies an undamped mode's amplitude by
    /// ≈ 1 + ¼ω²h² per step, while damping γ ≈ Σc/m takes ≈ ½γh out, so the highest mode
    /// stays bounded only for h < 2γ/ω² = 2Σc/(m·ω²).
    pub fn stability(&self) -> StabilityEstimate {
        let (k, c) = self.material.per_particle_sums();
        let m = self.particle_mass;
        let omega = (2.0 * k / m).sqrt();
        let by_stiffness = if omega > 0.0 {
            2.0 / omega
        } else {
            f32::INFINITY
        };
        let by_damping = if c > 0.0 { m / c } else { f32::INFINITY };
        let mut max_h = by_stiffness.min(by_damping);
        if self.solver.integrator == Integrator::Paper && omega > 0.0 {
            max_h = max_h.min(2.0 * c / (m * omega * omega));
        }
        StabilityEstimate {
            omega_max: omega,
            max_h,
        }
    }
}
