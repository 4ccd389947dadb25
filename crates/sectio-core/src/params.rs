//! The one parameter struct: material, world and solver, every field with its default
//! and its allowed range. Scene files fill it (`scene.rs`), the CLI and the viewer edit it,
//! the step reads it.
//!
//! # Materials: from Young's modulus and Poisson's ratio to three springs
//!
//! The lattice's continuum limit gives its elastic constants. Under a homogeneous strain ε
//! a spring of rest length L along the unit vector n stores ½·k·L²·(n·ε·n)², so the
//! stiffness tensor is C_ijkl = (1/p³)·Σ k·L²·n_i·n_j·n_k·n_l over the springs one particle
//! owns (3 structural, 6 shear, 3 bend). The lattice is cubic, with
//!
//! ```text
//! C11 = (k_s + 4·k_b + 2·k_sh) / p,    C12 = C44 = k_sh / p
//! ```
//!
//! (central forces always give C12 = C44: Cauchy's relation). Write a = (k_s + 4·k_b)/p
//! and c = k_sh/p. A bar pulled along a lattice axis then has Young's modulus and
//! Poisson's ratio
//!
//! ```text
//! E = (a + c)(a + 4c) / (a + 3c),    ν = c / (a + 3c),
//! ```
//!
//! so a lattice of central springs represents 0 < ν ≤ 1/3 (ν = 0 would leave no shear
//! stiffness, ν = 1/3 puts everything in the shear springs). Scenes may ask for up to
//! [`MAX_POISSON_RATIO`] = 0.3: the structural springs alone join the lattice's two
//! sublattices of even and odd ix + iy + iz, and near 1/3 they vanish, leaving two lattices
//! that slide through each other. Solving for the springs:
//!
//! ```text
//! k_sh = p·E·ν / ((1 + ν)(1 − 2ν))           (c is Lamé's λ)
//! k_s + 4·k_b = p·E·(1 − 3ν) / ((1 + ν)(1 − 2ν))
//! ```
//!
//! and the bend springs take a fifth of the structural ones (the peers' ratio 5 : 1; only
//! k_s + 4·k_b reaches the continuum, the split sets how thin plates resist folding).
//! At ν = 1/4, a = c and C11 − C12 = 2·C44: the lattice is isotropic, and the shear
//! modulus is E / (2(1 + ν)). Elsewhere it is cubic: C44 = λ is the shear modulus in
//! the lattice planes. [`Material::elastic`] inverts the map for springs set by hand.
//!
//! Those constants are a particle's inside the body. On a face or an edge a spring
//! borders fewer cells; its constants are scaled by its share of the cells
//! ([`crate::Lattice::spring_share`]) and a particle's mass by its share of the cells
//! around it ([`crate::Lattice::cell_share`]), so every cell holds the same springs and
//! mass, a body weighs ρ·V, and a bar as thin as one cell has the modulus of a thick
//! one. The uniaxial-tension, hanging-bar and cantilever tests (`tests/materials.rs`)
//! measure E and ν back from the simulated lattice.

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

/// Named materials of the paper's Figure 12, by their Young's modulus and Poisson's ratio
/// ([`MaterialPreset::elastic_and_damping`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MaterialPreset {
    Rigid,
    Soft,
    VerySoft,
}

/// Poisson's ratio of the presets and the default of `material.poisson_ratio`: the
/// isotropic point of the lattice (module docs).
pub const DEFAULT_POISSON_RATIO: f32 = 0.25;

/// The largest Poisson's ratio scenes may ask for (module docs): the continuum limit
/// allows up to 1/3, where the structural and bend springs vanish; but only the structural
/// springs join the lattice's two sublattices (shear and bend springs keep the parity of
/// ix + iy + iz), so near 1/3 those slide through each other almost freely. At 0.3 the
/// structural springs keep a tenth of E·p.
pub const MAX_POISSON_RATIO: f64 = 0.3;

/// The damping ratio ζ of `material.damping_ratio` when a scene gives none.
pub const DEFAULT_DAMPING_RATIO: f32 = 0.05;

/// Bend over structural stiffness in [`Material::from_elastic`] (the peers' 1000 : 5000).
pub const BEND_PER_STRUCTURAL: f32 = 0.2;

impl MaterialPreset {
    pub const NAMES: [&'static str; 3] = ["rigid", "soft", "very-soft"];
    pub const ALL: [MaterialPreset; 3] = [Self::Rigid, Self::Soft, Self::VerySoft];

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "rigid" => Some(Self::Rigid),
            "soft" => Some(Self::Soft),
            "very-soft" => Some(Self::VerySoft),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// Young's modulus E \[Pa\], Poisson's ratio ν and damping ratio ζ of the preset.
    ///
    /// Chosen for a body of water's density (1000 kg/m³) some decimetres tall: gravity
    /// compresses a column of height h by about ρgh/(2E) on average; for the paper's box
    /// (h = 0.4 m) 0.25 % (rigid, like a firm rubber) and 2.5 % (soft, like a soft
    /// silicone), while the very soft one (like soft tissue) sags to about half its
    /// height (measured: 0.21 m after 2 s; a lattice of springs collapses in compression
    /// well before linear theory says, and at 1 kPa the box flattens to one layer, 2.5 cm).
    pub fn elastic_and_damping(self) -> (f32, f32, f32) {
        match self {
            Self::Rigid => (8.0e5, DEFAULT_POISSON_RATIO, 0.08),
            Self::Soft => (8.0e4, DEFAULT_POISSON_RATIO, 0.05),
            Self::VerySoft => (1.0e4, DEFAULT_POISSON_RATIO, 0.05),
        }
    }

    /// `rigid (E = 800 kPa, ν = 0.25)`: the name with what it means.
    pub fn label(self) -> String {
        let (e, nu, _) = self.elastic_and_damping();
        format!("{} (E = {}, ν = {nu})", self.name(), show_pascals(e))
    }

    /// Spring constants for spacing `p` and interior particle mass `m`; see
    /// [`Material::from_elastic`].
    pub fn material(self, spacing: f32, interior_mass: f32) -> Material {
        let (e, nu, zeta) = self.elastic_and_damping();
        Material::from_elastic(e, nu, zeta, spacing, interior_mass)
    }
}

/// A modulus in Pa, kPa or MPa, as people write it.
pub fn show_pascals(e: f32) -> String {
    let e = f64::from(e);
    if e >= 1e9 {
        format!("{} GPa", e / 1e9)
    } else if e >= 1e6 {
        format!("{} MPa", e / 1e6)
    } else if e >= 1e3 {
        format!("{} kPa", e / 1e3)
    } else {
        format!("{e} Pa")
    }
}

/// The elastic constants of a lattice's material along its axes (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Elastic {
    /// Young's modulus E of a bar pulled along a lattice axis \[Pa\].
    pub youngs_modulus: f64,
    /// Poisson's ratio ν of that bar.
    pub poisson_ratio: f64,
    /// Shear modulus in the lattice planes, C44 \[Pa\].
    pub shear_modulus: f64,
}

impl Material {
    /// Spring constants from Young's modulus `e` \[Pa\], Poisson's ratio `nu` (0 < ν ≤ 1/3)
    /// and damping ratio `zeta` for spacing `spacing` (module docs).
    ///
    /// Damping of each kind is ζ times the critical damping 2·√(k·m) of one spring
    /// between two interior particles of mass `interior_mass`, so behaviour changes
    /// little with p.
    pub fn from_elastic(e: f32, nu: f32, zeta: f32, spacing: f32, interior_mass: f32) -> Material {
        let spring = |k: f32| SpringParams {
            stiffness: k,
            damping: zeta * 2.0 * (k * interior_mass).sqrt(),
        };
        let (e, nu, p) = (f64::from(e), f64::from(nu), f64::from(spacing));
        let scale = p * e / ((1.0 + nu) * (1.0 - 2.0 * nu));
        let shear = scale * nu;
        let axial = (scale * (1.0 - 3.0 * nu)).max(0.0);
        let structural = axial / (1.0 + 4.0 * f64::from(BEND_PER_STRUCTURAL));
        Material {
            structural: spring(structural as f32),
            shear: spring(shear as f32),
            bend: spring((structural * f64::from(BEND_PER_STRUCTURAL)) as f32),
        }
    }

    /// The damping ratio ζ that [`Material::from_elastic`] gave these springs: the
    /// structural springs' damping over their critical damping 2·√(k·m) for interior
    /// particles of mass `interior_mass`; None without structural stiffness.
    pub fn damping_ratio(&self, interior_mass: f32) -> Option<f32> {
        let s = self.structural;
        let critical = 2.0 * (s.stiffness * interior_mass).sqrt();
        (critical > 0.0).then(|| s.damping / critical)
    }

    /// The effective E, ν and shear modulus of these springs at spacing `spacing`: the
    /// inverse of [`Material::from_elastic`], for any springs (module docs). A lattice
    /// without shear springs has ν = 0 and no shear stiffness.
    pub fn elastic(&self, spacing: f32) -> Elastic {
        let p = f64::from(spacing);
        let k = |s: SpringParams| f64::from(s.stiffness);
        let a = (k(self.structural) + 4.0 * k(self.bend)) / p;
        let c = k(self.shear) / p;
        let (youngs_modulus, poisson_ratio) = if a + 3.0 * c > 0.0 {
            ((a + c) * (a + 4.0 * c) / (a + 3.0 * c), c / (a + 3.0 * c))
        } else {
            (0.0, 0.0)
        };
        Elastic {
            youngs_modulus,
            poisson_ratio,
            shear_modulus: c,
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

    /// Sum over the 24 springs of one interior particle of (stiffness, damping). With the
    /// shares of masses and springs, no particle's sums over its mass exceed these over
    /// the interior mass: summed per kind, a particle's spring shares come to 6, 12 and 6
    /// times its own cell share at most (fewer near a face one particle in).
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
    /// Vertex Block Descent (Chen et al. 2024; `step/vbd.rs`): implicit Euler solved by
    /// per-particle 3×3 Newton steps in Gauss-Seidel order over 27 colours of the
    /// lattice, `solver.iterations` sweeps per integration. Stable at large steps (1/60 s
    /// on every preset and at 100× rigid, tested); unconverged sweeps make a stiff body
    /// softer while it moves (its resting shape is the explicit one's).
    Vbd,
}

impl Integrator {
    pub const NAMES: [&'static str; 3] = ["paper", "symplectic-euler", "vbd"];
    pub const ALL: [Integrator; 3] = [
        Integrator::Paper,
        Integrator::SymplecticEuler,
        Integrator::Vbd,
    ];

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "paper" => Some(Self::Paper),
            "symplectic-euler" => Some(Self::SymplecticEuler),
            "vbd" => Some(Self::Vbd),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::SymplecticEuler => "symplectic-euler",
            Self::Vbd => "vbd",
        }
    }

    /// Whether the scheme is explicit (its step is bounded by the stability estimate).
    pub fn is_explicit(self) -> bool {
        self != Self::Vbd
    }

    /// The number the GPU kernels know this scheme by (`INTEGRATOR_*` in the WGSL
    /// prelude).
    pub const fn code(self) -> u32 {
        match self {
            Self::SymplecticEuler => 0,
            Self::Paper => 1,
            Self::Vbd => 2,
        }
    }
}

/// How time advances.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Solver {
    pub integrator: Integrator,
    /// One simulation step \[s\], in (0, 0.1]. Default 2e-4. Blade moves and scripted
    /// actions happen once per step.
    pub dt: f32,
    /// Whether `dt` follows the stability estimate (`dt = "auto"` in scenes): then it is
    /// [`Params::auto_dt`], recomputed whenever the material, the mass, the world or the
    /// spacing changes ([`Params::follow_auto_dt`]).
    pub auto_dt: bool,
    /// Integrations per simulation step, each of dt/integrations, in [1, 1000]. Default 1.
    /// Scenes call them `substeps`; the code says *integration* so that "step" means only
    /// a simulation step.
    pub integrations: u32,
    /// Gauss-Seidel sweeps per integration of [`Integrator::Vbd`], in [1, 1000]. Default
    /// [`DEFAULT_VBD_ITERATIONS`]. The explicit schemes ignore it.
    pub iterations: u32,
}

/// Sweeps per integration of [`Integrator::Vbd`] when a scene gives none (`step/vbd.rs`
/// says how it was chosen).
pub const DEFAULT_VBD_ITERATIONS: u32 = 10;

/// The step `dt = "auto"` gives [`Integrator::Vbd`]: a display frame at 60 Hz. The scheme
/// is stable at any step; one frame per step is what real time needs.
pub const VBD_AUTO_DT: f32 = 1.0 / 60.0;

impl Default for Solver {
    fn default() -> Self {
        Solver {
            integrator: Integrator::SymplecticEuler,
            dt: 2e-4,
            auto_dt: false,
            integrations: 1,
            iterations: DEFAULT_VBD_ITERATIONS,
        }
    }
}

impl Solver {
    /// Length of one integration \[s\].
    pub fn h(&self) -> f32 {
        self.dt / self.integrations as f32
    }
}

/// The whole parameter set of a simulation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// The spring constants of a spring inside the body; the state scales each by its
    /// share of the cells ([`crate::state::SpringShares`]).
    pub material: Material,
    /// Mass of a particle inside the body, ρ·p³ \[kg\], > 0: the scale of the springs'
    /// damping and of the stability estimate. Each particle's own mass (its share of the
    /// cells times this) is in the state.
    pub interior_mass: f32,
    pub world: World,
    pub solver: Solver,
    /// Particle contacts (`[contacts]`).
    #[serde(default)]
    pub contacts: crate::contact::Contacts,
}

/// Stability estimate of the explicit step for the stiffest particle.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct StabilityEstimate {
    /// Upper bound of the highest angular frequency of the lattice [rad/s]
    /// (Gershgorin: ω²_max ≤ 2·Σk/m over one particle's 24 springs).
    pub omega_max: f32,
    /// Largest integration length h = dt/integrations that the estimate calls stable \[s\].
    pub max_h: f32,
}

/// The part of the stability estimate's largest step that `dt = "auto"` takes.
///
/// The estimate bounds the highest frequency from above (Gershgorin), so the true limit
/// lies beyond it; 0.8 leaves room for what the estimate does not see (a grab pull's
/// spring). Measured: every preset dropped, cut and landed at this step stays stable
/// (`tests/materials.rs`).
pub const AUTO_DT_SAFETY: f32 = 0.8;

/// The most a landing may close two neighbours in one integration under `dt = "auto"`,
/// in spacings.
///
/// A soft material's stability estimate allows long steps (11 ms for `very-soft` at
/// p = 0.025 m), in which a body that lands at a few m/s has its bottom layer stopped by
/// the floor while the next layer moves on by more than half a spacing: the springs
/// cannot act in time, and the step stops as unstable. So `auto` also keeps the
/// relative motion of such a landing below a quarter spacing per integration.
pub const AUTO_DT_LANDING_CLOSURE: f32 = 0.25;

/// The slowest impact `dt = "auto"` provides for [m/s]: a hand dragging the body.
pub const AUTO_DT_MIN_IMPACT_SPEED: f32 = 1.0;

impl Params {
    /// The step `dt = "auto"` gives for a lattice of spacing `spacing`: the smaller of
    /// [`AUTO_DT_SAFETY`] of the stability estimate's largest integration and the
    /// integration in which a landing at the impact speed closes neighbours by
    /// [`AUTO_DT_LANDING_CLOSURE`] spacings, times the integrations per step, within
    /// `solver.dt`'s range (at most 0.1 s). The impact speed is that of a fall from the
    /// room's ceiling to its floor, √(2·|g|·height), and at least
    /// [`AUTO_DT_MIN_IMPACT_SPEED`].
    pub fn auto_dt(&self, spacing: f32) -> f32 {
        if !self.solver.integrator.is_explicit() {
            return VBD_AUTO_DT;
        }
        let by_stability = AUTO_DT_SAFETY * self.stability().max_h;
        let height = (self.world.room.max - self.world.room.min).y;
        let impact = (2.0 * self.world.gravity.length() * height)
            .sqrt()
            .max(AUTO_DT_MIN_IMPACT_SPEED);
        let by_landing = AUTO_DT_LANDING_CLOSURE * spacing / impact;
        let dt = by_stability.min(by_landing) * self.solver.integrations as f32;
        let most = crate::ranges::SOLVER_DT.max as f32;
        if dt.is_finite() { dt.min(most) } else { most }
    }

    /// With `solver.auto_dt`, set dt to [`crate::Lattice::auto_dt`] (the smallest of its
    /// bodies'); call after changing the material, the mass, the world or the
    /// integrations.
    pub fn follow_auto_dt(&mut self, lattice: &crate::Lattice) {
        lattice.follow_auto_dt(self);
    }

    /// Whether one integration, h = dt / integrations, lies inside [`Params::stability`]
    /// of every body of `lattice`.
    pub fn inside_stability_estimate(&self, lattice: &crate::Lattice) -> bool {
        self.solver.h() <= lattice.stable_h(self)
    }

    /// Stable-step estimate for the chosen integrator.
    ///
    /// Symplectic Euler: ω·h < 2 for the stiffness, and Σc·h/m < 1 for the explicit damping.
    /// Paper: the same, and more: it multiplies an undamped mode's amplitude by
    /// ≈ 1 + ¼ω²h² per step, while damping γ ≈ Σc/m takes ≈ ½γh out, so the highest mode
    /// stays bounded only for h < 2γ/ω² = 2Σc/(m·ω²).
    /// The implicit scheme ([`Integrator::Vbd`]) has no bound: `max_h` is infinite.
    pub fn stability(&self) -> StabilityEstimate {
        let (k, c) = self.material.per_particle_sums();
        let m = self.interior_mass;
        let omega = (2.0 * k / m).sqrt();
        if !self.solver.integrator.is_explicit() {
            return StabilityEstimate {
                omega_max: omega,
                max_h: f32::INFINITY,
            };
        }
        let by_stiffness = if omega > 0.0 {
            2.0 / omega
        } else {
            f32::INFINITY
        };
        // Air drag acts per particle, whatever its mass: a corner particle (an eighth of
        // the interior mass, an eighth of its springs' damping) feels it eight times.
        let damping = c + 8.0 * self.world.drag;
        let by_damping = if damping > 0.0 {
            m / damping
        } else {
            f32::INFINITY
        };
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
