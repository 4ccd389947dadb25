//! The blade (SPEC §3): one cutting edge A→B, a direction point D and a width w.
//!
//! C is the foot of the perpendicular from D onto line AB, d = (D − C)/|D − C| points from
//! the edge into the blade's body, A' = A + d·w and B' = B + d·w close the rectangle
//! A B B' A', and the blade plane has normal n = u × d with u = (B − A)/|B − A|.
//! The blade cuts only when it moves edge first, along −d, in moves of Δs with 0 < Δs < w;
//! moved along +d or repositioned it never cuts.
//!
//! # Decision: a stroke is measured from an anchor
//!
//! The blade keeps the edge's start point where the current aim began (`anchor`) and the
//! distance travelled along −d since then (`travel`). The edge is at `anchor − d·travel`.
//! A blade move covers the travel interval [from, to), and every test compares a point's
//! coordinate along −d, measured from the same anchor, with those two numbers. So the
//! intervals of consecutive moves tile exactly, without rounding gaps, and a stroke cut in
//! one move equals the same stroke cut in many.

use glam::Vec3;
use serde::Serialize;

/// Why a blade cannot be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BladeError {
    #[error("blade {field} is not finite: {value:?}")]
    NotFinite {
        field: &'static str,
        value: [f32; 3],
    },
    #[error(
        "blade points A {a:?} and B {b:?} coincide or nearly ({length:e} m apart): the edge needs two points at least {least:e} m apart"
    )]
    EdgeDegenerate {
        a: [f32; 3],
        b: [f32; 3],
        length: f32,
        least: f32,
    },
    #[error(
        "blade point D {d:?} lies on the line through A and B: it must be off the edge to give a direction"
    )]
    DirectionDegenerate { d: [f32; 3] },
    #[error("blade width is {0}: it must be a finite number > 0")]
    Width(f32),
    #[error("blade Δs is {ds}: it must satisfy 0 < Δs < width = {width}")]
    Ds { ds: f32, width: f32 },
}

/// The blade and where it is.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Blade {
    /// Edge start where the current aim began [m].
    anchor: Vec3,
    /// Edge length |B − A| [m].
    length: f32,
    /// Unit vector along the edge, A → B.
    u: Vec3,
    /// Unit blade direction, from the edge into the blade (D − C normalised).
    d: Vec3,
    /// Unit plane normal u × d.
    n: Vec3,
    /// Width w [m].
    width: f32,
    /// Advance per blade move Δs [m].
    ds: f32,
    /// Distance travelled along −d since `anchor` [m].
    travel: f32,
    /// Which stroke this is: a new blade or a repositioned one starts a new stroke (and
    /// the cut's side labels afresh, `cut.rs`); moving, re-aiming or changing Δs does not.
    #[serde(skip)]
    stroke: u64,
}

/// Blades are equal when they lie and move alike, whichever stroke they belong to.
impl PartialEq for Blade {
    fn eq(&self, o: &Self) -> bool {
        (self.anchor, self.length, self.u, self.d, self.n) == (o.anchor, o.length, o.u, o.d, o.n)
            && (self.width, self.ds, self.travel) == (o.width, o.ds, o.travel)
    }
}

/// A new stroke's number, unique in this process.
fn next_stroke() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

fn finite(field: &'static str, v: Vec3) -> Result<Vec3, BladeError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(BladeError::NotFinite {
            field,
            value: v.to_array(),
        })
    }
}

impl Blade {
    /// Build a blade from A, B, D, width w and advance Δs (SPEC §3).
    pub fn new(a: Vec3, b: Vec3, d_point: Vec3, width: f32, ds: f32) -> Result<Blade, BladeError> {
        let (a, b, dp) = (finite("A", a)?, finite("B", b)?, finite("D", d_point)?);
        if !(width.is_finite() && width > 0.0) {
            return Err(BladeError::Width(width));
        }
        check_ds(ds, width)?;
        let ab = b - a;
        let length = ab.length();
        let scale = a.abs().max(b.abs()).max_element().max(1.0);
        if length <= 1e-6 * scale {
            return Err(BladeError::EdgeDegenerate {
                a: a.to_array(),
                b: b.to_array(),
                length,
                least: 1e-6 * scale,
            });
        }
        let u = ab / length;
        let d = direction(a, u, dp, scale)
            .ok_or(BladeError::DirectionDegenerate { d: dp.to_array() })?;
        Ok(Blade {
            anchor: a,
            length,
            u,
            d,
            n: u.cross(d).normalize(),
            width,
            ds,
            travel: 0.0,
            stroke: next_stroke(),
        })
    }

    /// Current edge start A.
    pub fn a(&self) -> Vec3 {
        self.anchor - self.d * self.travel
    }

    /// Current edge end B.
    pub fn b(&self) -> Vec3 {
        self.a() + self.u * self.length
    }

    /// A' = A + d·w.
    pub fn a_back(&self) -> Vec3 {
        self.a() + self.d * self.width
    }

    /// B' = B + d·w.
    pub fn b_back(&self) -> Vec3 {
        self.b() + self.d * self.width
    }

    /// The blade direction d (from the edge into the blade; it cuts moving along −d).
    pub fn direction(&self) -> Vec3 {
        self.d
    }

    pub fn normal(&self) -> Vec3 {
        self.n
    }

    pub fn edge_dir(&self) -> Vec3 {
        self.u
    }

    pub fn length(&self) -> f32 {
        self.length
    }

    pub fn width(&self) -> f32 {
        self.width
    }

    /// Δs: how far one blade move advances the blade \[m\].
    pub fn ds(&self) -> f32 {
        self.ds
    }

    pub fn anchor(&self) -> Vec3 {
        self.anchor
    }

    pub fn travel(&self) -> f32 {
        self.travel
    }

    /// Change Δs; refused unless 0 < Δs < w.
    pub fn set_ds(&mut self, ds: f32) -> Result<(), BladeError> {
        check_ds(ds, self.width)?;
        self.ds = ds;
        Ok(())
    }

    /// Re-aim: a new D gives a new direction; the edge stays where it is.
    pub fn aim(&mut self, d_point: Vec3) -> Result<(), BladeError> {
        let a = self.a();
        let next = Blade::new(a, self.b(), d_point, self.width, self.ds)?;
        *self = Blade {
            stroke: self.stroke,
            ..next
        };
        Ok(())
    }

    /// The stroke this blade belongs to (see the field's docs).
    pub fn stroke(&self) -> u64 {
        self.stroke
    }

    /// Move the blade anywhere (never cuts): a new edge A→B and direction point D.
    pub fn reposition(&mut self, a: Vec3, b: Vec3, d_point: Vec3) -> Result<(), BladeError> {
        *self = Blade::new(a, b, d_point, self.width, self.ds)?;
        Ok(())
    }

    /// Move along −d by `distance` (> 0 cuts, < 0 retracts) and return the travel interval
    /// covered, `[from, to)`.
    pub fn advance(&mut self, distance: f32) -> (f32, f32) {
        let from = self.travel;
        self.travel += distance;
        (from, self.travel)
    }

    /// Set the travel directly (the tests use it to make one long move).
    pub fn set_travel(&mut self, travel: f32) {
        self.travel = travel;
    }

    /// Coordinates of a point in the blade's frame, measured from the anchor: along the
    /// edge, along −d (the travel axis) and along n (signed distance to the plane).
    #[inline]
    pub fn frame(&self, p: Vec3) -> Vec3 {
        let r = p - self.anchor;
        Vec3::new(r.dot(self.u), -r.dot(self.d), r.dot(self.n))
    }

    /// Signed distance of `p` to the blade plane.
    #[inline]
    pub fn side(&self, p: Vec3) -> f32 {
        (p - self.anchor).dot(self.n)
    }

    /// The axis-aligned box around the area the edge sweeps while travel goes from `from`
    /// to `to`, as (min, max). With `from = travel − width, to = travel` it is the box
    /// around the blade's own body.
    pub fn swept_box(&self, from: f32, to: f32) -> (Vec3, Vec3) {
        let corners = self.swept_corners(from, to);
        corners
            .iter()
            .fold((corners[0], corners[0]), |(lo, hi), &c| {
                (lo.min(c), hi.max(c))
            })
    }

    /// The four corners of the area the edge sweeps while travel goes from `from` to `to`.
    pub fn swept_corners(&self, from: f32, to: f32) -> [Vec3; 4] {
        let e0 = self.anchor - self.d * from;
        let e1 = self.anchor - self.d * to;
        [e0, e0 + self.u * self.length, e1, e1 + self.u * self.length]
    }
}

fn check_ds(ds: f32, width: f32) -> Result<(), BladeError> {
    if ds.is_finite() && ds > 0.0 && ds < width {
        Ok(())
    } else {
        Err(BladeError::Ds { ds, width })
    }
}

/// d = (D − C)/|D − C| with C the foot of the perpendicular from D on the line (a, u).
fn direction(a: Vec3, u: Vec3, dp: Vec3, scale: f32) -> Option<Vec3> {
    let c = a + u * (dp - a).dot(u);
    let dc = dp - c;
    let len = dc.length();
    (len > 1e-6 * scale.max(dp.abs().max_element())).then(|| dc / len)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_follows_the_paper() {
        let a = Vec3::new(0.0, 1.0, 0.0);
        let b = Vec3::new(2.0, 1.0, 0.0);
        let d = Vec3::new(0.5, 3.0, 0.0);
        let blade = Blade::new(a, b, d, 0.1, 0.01).expect("valid");
        assert_eq!(blade.direction(), Vec3::Y);
        assert!((blade.a_back() - Vec3::new(0.0, 1.1, 0.0)).length() < 1e-6);
        assert!((blade.b_back() - Vec3::new(2.0, 1.1, 0.0)).length() < 1e-6);
        assert!((blade.normal() - Vec3::Z).length() < 1e-6);
        let mut moved = blade;
        moved.advance(0.25);
        assert!((moved.a() - Vec3::new(0.0, 0.75, 0.0)).length() < 1e-6);
    }

    #[test]
    fn degenerate_blades_say_why() {
        let p = Vec3::ONE;
        assert!(matches!(
            Blade::new(p, p, Vec3::ZERO, 0.1, 0.01),
            Err(BladeError::EdgeDegenerate { .. })
        ));
        assert!(matches!(
            Blade::new(Vec3::ZERO, Vec3::X, Vec3::X * 3.0, 0.1, 0.01),
            Err(BladeError::DirectionDegenerate { .. })
        ));
        assert!(matches!(
            Blade::new(Vec3::ZERO, Vec3::X, Vec3::Y, 0.0, 0.01),
            Err(BladeError::Width(_))
        ));
        assert!(matches!(
            Blade::new(Vec3::ZERO, Vec3::X, Vec3::Y, 0.1, 0.1),
            Err(BladeError::Ds { .. })
        ));
        assert!(matches!(
            Blade::new(Vec3::ZERO, Vec3::X, Vec3::Y, 0.1, 0.0),
            Err(BladeError::Ds { .. })
        ));
        assert!(matches!(
            Blade::new(Vec3::NAN, Vec3::X, Vec3::Y, 0.1, 0.01),
            Err(BladeError::NotFinite { field: "A", .. })
        ));
        let msg = Blade::new(Vec3::ZERO, Vec3::X, Vec3::Y, 0.1, 0.2)
            .expect_err("Δs ≥ w")
            .to_string();
        assert!(msg.contains("0 < Δs < width"), "{msg}");
    }
}
