//! Every parameter's allowed range, defined once. The scene checks (`scene.rs`), the
//! command line's flags, the viewer's widgets and the README's table all read these
//! constants, so they cannot disagree (a test compares the README's table with
//! [`markdown_table`]).
//!
//! A range also names the span a slider covers by default (`FieldRange::typical`): the
//! viewer's sliders show that span and accept any typed value inside the allowed range.

/// The largest f32, as f64: a range that allows any finite model value.
const F32_MAX: f64 = f32::MAX as f64;

/// A number as people read it: plain (`0.1`, `1024`), or in exponent form when very
/// large or small (`1e12`, `1e300`, `2e-7`).
pub fn show(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && a.is_finite() && !(1e-4..1e7).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Whether `v` survives as a 32-bit float, the model's precision: not beyond f32's range
/// (it would become infinite) and not so small that it becomes 0 or subnormal.
pub fn fits_f32(v: f64) -> Result<(), String> {
    let f = v as f32;
    if f.is_infinite() {
        Err(format!(
            "value {} is beyond what 32-bit floats hold (|v| ≤ 3.4e38)",
            show(v)
        ))
    } else if v != 0.0 && f.abs() < f32::MIN_POSITIVE {
        // Zero, or subnormal: too few digits left, and a reciprocal would overflow.
        Err(format!(
            "value {} is below what 32-bit floats hold (|v| ≥ 1.2e-38)",
            show(v)
        ))
    } else {
        Ok(())
    }
}

/// The allowed values of one parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldRange {
    /// The scene key, as a dotted path (`solver.dt`); `[kind]` stands for each spring kind.
    pub key: &'static str,
    pub min: f64,
    /// `min` itself is not allowed.
    pub min_open: bool,
    /// Inclusive; may be infinite.
    pub max: f64,
    /// Whole numbers only.
    pub integer: bool,
    pub unit: &'static str,
    /// What a slider spans by default (inside `[min, max]`).
    pub typical: (f64, f64),
    pub doc: &'static str,
}

impl FieldRange {
    const fn real(key: &'static str, min: f64, min_open: bool, max: f64) -> Self {
        FieldRange {
            key,
            min,
            min_open,
            max,
            integer: false,
            unit: "",
            typical: (min, max),
            doc: "",
        }
    }

    const fn int(key: &'static str, min: f64, max: f64) -> Self {
        FieldRange {
            integer: true,
            ..Self::real(key, min, false, max)
        }
    }

    const fn unit(self, unit: &'static str) -> Self {
        FieldRange { unit, ..self }
    }

    const fn typical(self, lo: f64, hi: f64) -> Self {
        FieldRange {
            typical: (lo, hi),
            ..self
        }
    }

    const fn doc(self, doc: &'static str) -> Self {
        FieldRange { doc, ..self }
    }

    pub fn contains(&self, v: f64) -> bool {
        let above = if self.min_open {
            v > self.min
        } else {
            v >= self.min
        };
        above && v <= self.max && (!self.integer || v.fract() == 0.0)
    }

    /// The allowed values in words: `> 0 and <= 0.1`, `1 to 1000`.
    pub fn allowed(&self) -> String {
        if self.integer {
            return if self.max.is_finite() {
                format!("{} to {}", show(self.min), show(self.max))
            } else {
                format!(">= {}", show(self.min))
            };
        }
        let lo = if self.min_open {
            format!("> {}", show(self.min))
        } else {
            format!(">= {}", show(self.min))
        };
        if self.max.is_finite() {
            format!("{lo} and <= {}", show(self.max))
        } else {
            lo
        }
    }

    /// `v` if allowed, else the message the scene checks and the command line give.
    pub fn check(&self, v: f64) -> Result<f64, String> {
        if !v.is_finite() {
            return Err(format!("value {v} is not a finite number"));
        }
        if self.contains(v) {
            if !self.integer {
                fits_f32(v)?;
            }
            Ok(v)
        } else {
            Err(format!(
                "value {} is out of range: allowed {}",
                show(v),
                self.allowed()
            ))
        }
    }

    /// A whole number `v` if allowed.
    pub fn check_int(&self, v: i64) -> Result<i64, String> {
        self.check(v as f64)
            .map(|_| v)
            .map_err(|_| format!("value {v} is out of range: allowed {}", self.allowed()))
    }

    /// The closest allowed value (for widgets, which may overshoot). An open minimum is
    /// replaced by the smallest value above it at f32's precision.
    pub fn clamp(&self, v: f64) -> f64 {
        let lo = if self.min_open {
            let m = self.min.max(0.0) as f32;
            f64::from(if m == 0.0 {
                f32::MIN_POSITIVE
            } else {
                m.next_up()
            })
        } else {
            self.min
        };
        let v = if v.is_nan() {
            lo
        } else {
            v.clamp(lo, self.max)
        };
        if self.integer { v.round() } else { v }
    }
}

pub const OBJECT_STEP: FieldRange = FieldRange::real("object.step", 0.0, true, 10.0)
    .unit("m")
    .typical(0.002, 0.1)
    .doc("spacing p between neighbouring particles");
pub const OBJECT_SIZE: FieldRange = FieldRange::real("object.size", 0.0, false, 1000.0)
    .unit("m")
    .typical(0.01, 1.0)
    .doc("each of L, h, l; a whole number of spacings");
pub const OBJECT_SCALE: FieldRange = FieldRange::real("object.scale", 0.0, true, 1e6)
    .typical(1e-3, 10.0)
    .doc("factor on a mesh's coordinates (default 1)");
pub const OBJECT_ROTATION: FieldRange = FieldRange::real("object.rotation", -360.0, false, 360.0)
    .unit("°")
    .doc("a mesh's turn about x, then y, then z (default 0)");
pub const OBJECT_MASS: FieldRange = FieldRange::real("object.mass", 0.0, true, f64::INFINITY)
    .unit("kg")
    .doc("total mass (or give object.density)");
pub const OBJECT_DENSITY: FieldRange = FieldRange::real("object.density", 0.0, true, f64::INFINITY)
    .unit("kg/m³")
    .doc("default 1000");
pub const MATERIAL_YOUNGS_MODULUS: FieldRange =
    FieldRange::real("material.youngs_modulus", 0.0, false, 1e12)
        .unit("Pa")
        .typical(1e2, 1e7)
        .doc("instead of a preset, with poisson_ratio");
pub const MATERIAL_POISSON_RATIO: FieldRange =
    FieldRange::real("material.poisson_ratio", 0.0, true, crate::params::MAX_POISSON_RATIO)
        .doc("with youngs_modulus; default 0.25 (isotropic); springs between particle centres cannot represent more than 1/3, and near it the lattice comes apart");
pub const MATERIAL_DAMPING_RATIO: FieldRange =
    FieldRange::real("material.damping_ratio", 0.0, false, 10.0)
        .doc("fraction of one spring's critical damping; default 0.05");
pub const SPRING_STIFFNESS: FieldRange =
    FieldRange::real("material.[kind].stiffness", 0.0, false, 1e12)
        .unit("N/m")
        .typical(0.0, 1e5)
        .doc("kind: structural, shear or bend");
pub const SPRING_DAMPING: FieldRange = FieldRange::real("material.[kind].damping", 0.0, false, 1e9)
    .unit("N·s/m")
    .typical(0.0, 100.0);
pub const WORLD_GRAVITY: FieldRange = FieldRange::real("world.gravity", -F32_MAX, false, F32_MAX)
    .unit("m/s²")
    .typical(-30.0, 30.0)
    .doc("each component; default [0, -9.81, 0]");
pub const WORLD_WIND: FieldRange = FieldRange::real("world.wind", -F32_MAX, false, F32_MAX)
    .unit("m/s")
    .typical(-20.0, 20.0)
    .doc("each component: the air's velocity; default 0");
pub const WORLD_DRAG: FieldRange = FieldRange::real("world.drag", 0.0, false, 1e6)
    .unit("N·s/m")
    .typical(0.0, 1.0)
    .doc("air drag per particle; default 0.01");
pub const WORLD_RESTITUTION: FieldRange = FieldRange::real("world.restitution", 0.0, false, 1.0)
    .doc("of the walls, per particle; default 0.3");
pub const WORLD_FRICTION: FieldRange = FieldRange::real("world.friction", 0.0, false, 100.0)
    .typical(0.0, 2.0)
    .doc("Coulomb coefficient of the walls; default 0.5");
pub const SOLVER_DT: FieldRange = FieldRange::real("solver.dt", 0.0, true, 0.1)
    .unit("s")
    .typical(1e-6, 1e-2)
    .doc("one simulation step, or \"auto\" (the stability estimate's, `sectio info` prints it); default 2e-4");
pub const SOLVER_SUBSTEPS: FieldRange = FieldRange::int("solver.substeps", 1.0, 1000.0)
    .typical(1.0, 64.0)
    .doc("integrations per step; default 1");
pub const SOLVER_ITERATIONS: FieldRange = FieldRange::int("solver.iterations", 1.0, 1000.0)
    .typical(1.0, 100.0)
    .doc("Gauss-Seidel sweeps per integration of the \"vbd\" integrator; default 10");
pub const SOLVER_THREADS: FieldRange = FieldRange::int("solver.threads", 1.0, 1024.0)
    .doc("CPU worker threads (`--threads` on the command line, which sizes the loading too: voxelising meshes, building the state; the scene's field sizes the simulation); 0 or absent in a scene: one per core");
pub const OUTPUT_DURATION: FieldRange = FieldRange::real("output.duration", 0.0, true, 1e6)
    .unit("s")
    .doc("simulated time of `sectio run` (`--duration`)");
/// `sectio export --at` (a flag, not a scene key: not in [`ALL`]).
pub const EXPORT_AT: FieldRange = FieldRange::real("--at", 0.0, false, 1e6)
    .unit("s")
    .doc("the simulated moment `sectio export` writes");
pub const OUTPUT_STEPS: FieldRange =
    FieldRange::int("output.steps", 1.0, 1e15).doc("steps of `sectio run` (`--steps`)");
pub const OUTPUT_FRAMES_EVERY: FieldRange = FieldRange::int("output.frames_every", 1.0, 1e15)
    .doc("steps between written frames (`--frames-every`)");
pub const BLADE_WIDTH: FieldRange = FieldRange::real("blades[i].width", 0.0, true, f64::INFINITY)
    .unit("m")
    .doc("default 2p; Δs (`step`) must lie in (0, width)");
pub const BLADE_FRICTION: FieldRange = FieldRange::real("blades[i].friction", 0.0, false, 100.0)
    .typical(0.0, 1.0)
    .doc("Coulomb coefficient of the blade on the material it holds back; default 0.1");
pub const BLADE_COMPLIANCE: FieldRange = FieldRange::real(
    "blades[i].compliance",
    0.0,
    false,
    f64::INFINITY,
)
.unit("m/N")
.typical(0.0, 1e-3)
.doc(
    "of the blade's contact with the material; default 0 (rigid); `obstacle = false` turns it off",
);
pub const CONTACTS_RADIUS: FieldRange =
    FieldRange::real("contacts.radius", 0.0, true, f64::INFINITY)
        .unit("m")
        .doc("each particle's contact sphere; default p/2 (\"auto\"); at most p/2·√3 keeps a body at rest untouched");
pub const CONTACTS_COMPLIANCE: FieldRange =
    FieldRange::real("contacts.compliance", 0.0, false, f64::INFINITY)
        .unit("m/N")
        .typical(0.0, 1e-3)
        .doc("of a contact between particles; default 0 (rigid)");
pub const CONTACTS_DAMPING: FieldRange =
    FieldRange::real("contacts.damping", 0.0, false, f64::INFINITY)
        .unit("N·s/m")
        .doc("of a compliant contact; default 0");
pub const CONTACTS_FRICTION: FieldRange = FieldRange::real("contacts.friction", 0.0, false, 100.0)
    .typical(0.0, 1.0)
    .doc("Coulomb coefficient between particles; default 0.3");
pub const CONTACTS_ITERATIONS: FieldRange = FieldRange::int("contacts.iterations", 1.0, 100.0)
    .typical(1.0, 10.0)
    .doc("Jacobi passes over the contacts per integration; default 4");
pub const ACTION_AT: FieldRange = FieldRange::real("actions[i].at", 0.0, false, 1e9).unit("s");
pub const ACTION_DISTANCE: FieldRange =
    FieldRange::real("actions[i].cut / retract", 0.0, true, 1e6).unit("m");
pub const ACTION_EVERY: FieldRange = FieldRange::int("actions[i].every", 1.0, 1e6)
    .typical(1.0, 50.0)
    .doc("simulation steps per blade move of a stroke; or `speed`");
pub const ACTION_SPEED: FieldRange = FieldRange::real("actions[i].speed", 0.0, true, 1e3)
    .unit("m/s")
    .typical(0.01, 10.0)
    .doc("the stroke's blade speed in simulated time, whatever the step; or `every`");

/// The viewer's blade pace (not a scene field: a scene's strokes say `every` or `speed`).
pub const VIEWER_BLADE_PACE: FieldRange = FieldRange::real("viewer blade pace", 0.0, true, 100.0)
    .unit("m/s")
    .typical(0.01, 5.0)
    .doc("how fast C and V drive the active blade; default 0.1");

/// Every range, in the order of the README's table.
pub const ALL: [FieldRange; 35] = [
    OBJECT_STEP,
    OBJECT_SIZE,
    OBJECT_SCALE,
    OBJECT_ROTATION,
    OBJECT_MASS,
    OBJECT_DENSITY,
    MATERIAL_YOUNGS_MODULUS,
    MATERIAL_POISSON_RATIO,
    MATERIAL_DAMPING_RATIO,
    SPRING_STIFFNESS,
    SPRING_DAMPING,
    WORLD_GRAVITY,
    WORLD_WIND,
    WORLD_DRAG,
    WORLD_RESTITUTION,
    WORLD_FRICTION,
    SOLVER_DT,
    SOLVER_SUBSTEPS,
    SOLVER_ITERATIONS,
    SOLVER_THREADS,
    OUTPUT_DURATION,
    OUTPUT_STEPS,
    OUTPUT_FRAMES_EVERY,
    BLADE_WIDTH,
    BLADE_FRICTION,
    BLADE_COMPLIANCE,
    CONTACTS_RADIUS,
    CONTACTS_COMPLIANCE,
    CONTACTS_DAMPING,
    CONTACTS_FRICTION,
    CONTACTS_ITERATIONS,
    ACTION_AT,
    ACTION_DISTANCE,
    ACTION_EVERY,
    ACTION_SPEED,
];

/// The README's table of ranges, one row per range.
pub fn markdown_table() -> String {
    let mut s = String::from("| key | allowed | unit | notes |\n|---|---|---|---|\n");
    for r in ALL {
        s += &format!(
            "| `{}` | {} | {} | {} |\n",
            r.key,
            r.allowed(),
            r.unit,
            r.doc
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_say_what_they_allow() {
        assert_eq!(SOLVER_DT.allowed(), "> 0 and <= 0.1");
        assert_eq!(SOLVER_SUBSTEPS.allowed(), "1 to 1000");
        assert_eq!(SPRING_STIFFNESS.allowed(), ">= 0 and <= 1e12");
        assert_eq!(show(1e300), "1e300");
        assert_eq!(show(0.025), "0.025");
        assert!(fits_f32(1e-40).is_err() && fits_f32(1e-30).is_ok() && fits_f32(0.0).is_ok());
        assert!(SOLVER_DT.check(0.0).is_err());
        assert!(SOLVER_DT.check(0.1).is_ok());
        assert!(SOLVER_THREADS.check_int(1025).is_err());
        assert!(SOLVER_SUBSTEPS.check(1.5).is_err());
        assert!(WORLD_FRICTION.check(f64::NAN).is_err());
    }

    #[test]
    fn clamping_lands_inside_every_range() {
        for r in ALL {
            for v in [-1e300, -1.0, 0.0, 0.5, 3.0, 1e300, f64::NAN] {
                let c = r.clamp(v);
                assert!(r.contains(c), "{}: {v} clamps to {c}", r.key);
            }
            assert!(r.contains(r.clamp(r.typical.0)) && r.contains(r.clamp(r.typical.1)));
        }
    }
}
