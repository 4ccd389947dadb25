//! What the mouse does in the 3D view, without a window: picking a particle under the
//! cursor, the drag force, the three-click blade, Δs bounds. The viewer calls these; the
//! unit tests below drive them directly.

use glam::{Vec2, Vec3};
use sectio_core::Vec3s;
use sectio_core::blade::{Blade, BladeError};
use sectio_render::{Camera, Ray};

/// Whether grid position `i` holds a particle (an absent one, piece `NO_PIECE`, is in
/// no object). An empty `pieces` counts every position.
fn present(pieces: &[u32], i: usize) -> bool {
    pieces.get(i) != Some(&sectio_core::pieces::NO_PIECE)
}

/// The particle whose sphere (radius `radius`) the ray meets first, and the hit point.
pub fn pick(ray: &Ray, pos: &Vec3s, pieces: &[u32], radius: f32) -> Option<(usize, Vec3)> {
    let mut best: Option<(usize, f32)> = None;
    for i in 0..pos.len() {
        // A grid position with no particle is not there to pick.
        if !present(pieces, i) {
            continue;
        }
        let c = pos.get(i);
        // Cheap reject: distance from the line.
        let oc = c - ray.origin;
        let along = oc.dot(ray.dir);
        if along <= 0.0 || oc.length_squared() - along * along > radius * radius {
            continue;
        }
        if let Some(t) = ray.hit_sphere(c, radius)
            && best.is_none_or(|(_, bt)| t < bt)
        {
            best = Some((i, t));
        }
    }
    best.map(|(i, t)| (i, ray.at(t)))
}

/// The bounds of the particles that exist (an absent grid position, piece
/// `NO_PIECE`, stays where its body was built and is no part of any object).
pub fn present_bounds(pos: &Vec3s, pieces: &[u32]) -> Option<(Vec3, Vec3)> {
    (0..pos.len())
        .filter(|&i| present(pieces, i))
        .map(|i| pos.get(i))
        .fold(None, |b, p| match b {
            None => Some((p, p)),
            Some((lo, hi)) => Some((lo.min(p), hi.max(p))),
        })
}

/// The centre of the particles' bounds.
pub fn centre(pos: &Vec3s, pieces: &[u32]) -> Vec3 {
    present_bounds(pos, pieces).map_or(Vec3::ZERO, |(lo, hi)| (lo + hi) * 0.5)
}

/// Where a click points in space: the hit on the object, else the working plane through
/// the object's centre facing the camera, moved by `offset` along the view direction.
///
/// The viewer passes a quarter of the spacing, as the above-diagonal preset does: the
/// centre of a lattice is often a particle, and a blade plane through particles leaves
/// some of them on it, to be cut loose from both sides.
pub fn point_under_cursor(
    camera: &Camera,
    ray: &Ray,
    pos: &Vec3s,
    pieces: &[u32],
    radius: f32,
    offset: f32,
) -> Option<Vec3> {
    if let Some((_, hit)) = pick(ray, pos, pieces, radius) {
        return Some(hit);
    }
    let (_, _, forward) = camera.basis();
    ray.hit_plane(centre(pos, pieces) + forward * offset, forward)
}

/// Where the click for D points: the hit on the object, else the plane through the edge
/// A B that faces the camera as squarely as a plane holding the edge can, so that the
/// blade comes out as drawn on the screen (a plane through the object's centre would
/// turn it away from what the user drew when A and B lie on the object's surface).
pub fn d_point_under_cursor(
    camera: &Camera,
    ray: &Ray,
    pos: &Vec3s,
    pieces: &[u32],
    radius: f32,
    a: Vec3,
    b: Vec3,
) -> Option<Vec3> {
    if let Some((_, hit)) = pick(ray, pos, pieces, radius) {
        return Some(hit);
    }
    let (_, _, forward) = camera.basis();
    let u = (b - a).normalize_or_zero();
    let normal = (forward - u * forward.dot(u)).normalize_or_zero();
    if normal == Vec3::ZERO {
        // The edge points at the camera: any plane holding it is seen edge on.
        return ray.hit_plane(a, forward);
    }
    ray.hit_plane(a, normal)
}

/// Whether a blade cuts away from the particles: their centre lies behind its edge along
/// its cutting direction −d, so moving it cuts nothing it is not already past.
pub fn faces_away(blade: &Blade, pos: &Vec3s, pieces: &[u32]) -> bool {
    let c = centre(pos, pieces);
    (c - blade.a()).dot(-blade.direction()) < 0.0
}

/// The same blade cutting the other way: D mirrored through the edge.
pub fn flipped(blade: &Blade) -> Result<Blade, BladeError> {
    let a = blade.a();
    let mut b = *blade;
    b.aim(a - blade.direction())?;
    Ok(b)
}

/// The particles within `reach` of particle `i` (itself first): what one grab pulls.
pub fn grab_patch(pos: &Vec3s, pieces: &[u32], i: usize, reach: f32) -> Vec<usize> {
    let c = pos.get(i);
    let mut out = vec![i];
    out.extend((0..pos.len()).filter(|&j| {
        j != i && present(pieces, j) && pos.get(j).distance_squared(c) <= reach * reach
    }));
    out
}

/// Where the grabbed particle is pulled to: the cursor's point on the plane through the
/// grab point that faces the camera.
pub fn drag_target(camera: &Camera, ray: &Ray, grab_point: Vec3) -> Option<Vec3> {
    let (_, _, forward) = camera.basis();
    ray.hit_plane(grab_point, forward)
}

/// The largest allowed Δs slider range for a blade of width `w`: strictly inside (0, w).
pub fn ds_range(width: f32) -> std::ops::RangeInclusive<f32> {
    (width * 0.01)..=(width * 0.99)
}

/// Δs brought into the allowed range.
pub fn clamp_ds(ds: f32, width: f32) -> f32 {
    let r = ds_range(width);
    if ds.is_finite() {
        ds.clamp(*r.start(), *r.end())
    } else {
        *r.start()
    }
}

/// The three-click blade: A, then B, then D.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BladeDraft {
    pub a: Option<Vec3>,
    pub b: Option<Vec3>,
}

/// What a click of the blade tool did.
#[derive(Debug, PartialEq)]
pub enum DraftStep {
    /// A or B recorded; more clicks to come.
    Point(&'static str),
    /// D: the blade is complete.
    Done(Blade),
}

impl BladeDraft {
    /// Which point the next click gives.
    pub fn next(&self) -> &'static str {
        match (self.a, self.b) {
            (None, _) => "A (edge start)",
            (Some(_), None) => "B (edge end)",
            _ => "D (direction)",
        }
    }

    /// Record a click at `p`. The third click makes the blade with width `w` and step
    /// `ds`; if that fails (D on the edge's line, A = B) the draft keeps A and B and the
    /// error says why, so the user clicks D again.
    pub fn click(&mut self, p: Vec3, width: f32, ds: f32) -> Result<DraftStep, BladeError> {
        match (self.a, self.b) {
            (None, _) => {
                self.a = Some(p);
                Ok(DraftStep::Point("A"))
            }
            (Some(a), None) => {
                if (p - a).length() < 1e-6 {
                    return Err(BladeError::EdgeDegenerate {
                        a: a.to_array(),
                        b: p.to_array(),
                        length: (p - a).length(),
                        least: 1e-6,
                    });
                }
                self.b = Some(p);
                Ok(DraftStep::Point("B"))
            }
            (Some(a), Some(b)) => {
                let blade = Blade::new(a, b, p, width, clamp_ds(ds, width))?;
                *self = BladeDraft::default();
                Ok(DraftStep::Done(blade))
            }
        }
    }

    /// The blade as it would be with the cursor at `p` (the live preview).
    pub fn preview(&self, p: Vec3, width: f32, ds: f32) -> Option<Blade> {
        let (a, b) = (self.a?, self.b?);
        Blade::new(a, b, p, width, clamp_ds(ds, width)).ok()
    }
}

/// The scene text with a new object size and spacing (`object.step`): each side snapped
/// to a whole number of spacings (at least one), in decimals without f32 noise, so the
/// scene's own validation accepts it. Everything else in the text is kept.
/// With several objects (`[[objects]]`), the first one.
pub fn resized_scene(text: &str, size: [f32; 3], spacing: f32) -> Result<String, String> {
    if !(spacing.is_finite() && spacing > 0.0) {
        return Err(format!("spacing p = {spacing}: must be a number > 0"));
    }
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| format!("the scene text does not parse: {e}"))?;
    let decimal = |v: f64| (v * 1e6).round() / 1e6;
    let p = decimal(f64::from(spacing));
    let sides: Vec<toml::Value> = size
        .iter()
        .map(|&s| {
            let n = (f64::from(s) / p).round().max(1.0);
            toml::Value::Float(decimal(n * p))
        })
        .collect();
    // A scene of several objects has the first one resized.
    let object = match table.get_mut("objects") {
        Some(toml::Value::Array(list)) => list
            .first_mut()
            .ok_or("the scene's [[objects]] list is empty")?,
        _ => table
            .entry("object")
            .or_insert_with(|| toml::Value::Table(toml::Table::new())),
    };
    let o = object
        .as_table_mut()
        .ok_or("the scene's object is not a table")?;
    // A mesh object keeps its mesh and scale: only its spacing changes.
    if !o.contains_key("mesh") {
        o.insert("size".into(), toml::Value::Array(sides));
    }
    o.insert("step".into(), toml::Value::Float(p));
    toml::to_string(&table).map_err(|e| e.to_string())
}

/// Pixel position inside the 3D view from window coordinates.
pub fn view_pixel(window: Vec2, view_min: Vec2) -> Vec2 {
    window - view_min
}

#[cfg(test)]
mod tests {
    use super::*;
    use sectio_core::{Lattice, State};

    fn lattice_state() -> (Lattice, State) {
        let l = Lattice::new([5, 4, 3], 0.1, Vec3::new(-0.2, 0.0, -0.1));
        let s = State::at_rest(&l, 1.0);
        (l, s)
    }

    #[test]
    fn a_ray_through_a_particle_picks_it_and_the_nearest_one_wins() {
        let (l, s) = lattice_state();
        let target = l.index([2, 1, 2]);
        let p = s.pos.get(target);
        // From in front (+z), straight at it: the front particle of that column is hit.
        let ray = Ray {
            origin: p + Vec3::new(0.0, 0.0, 2.0),
            dir: -Vec3::Z,
        };
        let (i, hit) = pick(&ray, &s.pos, &s.piece, 0.03).expect("hit");
        assert_eq!(i, target, "the particle nearest the eye");
        assert!((hit.z - (p.z + 0.03)).abs() < 1e-5);
        let miss = Ray {
            origin: Vec3::new(5.0, 5.0, 5.0),
            dir: Vec3::X,
        };
        assert!(pick(&miss, &s.pos, &s.piece, 0.03).is_none());
    }

    #[test]
    fn camera_rays_pick_what_is_drawn_at_that_pixel() {
        let (_, s) = lattice_state();
        let cam = Camera::framing(Vec3::new(-0.2, 0.0, -0.1), Vec3::new(0.2, 0.3, 0.1));
        let size = Vec2::new(900.0, 700.0);
        for i in [0, 17, 59] {
            let px = cam.project(s.pos.get(i), size).expect("visible");
            let (j, _) = pick(&cam.ray(px, size), &s.pos, &s.piece, 0.03).expect("hit");
            // The pick is i or a particle in front of it along that ray.
            let eye = cam.eye();
            assert!(s.pos.get(j).distance(eye) <= s.pos.get(i).distance(eye) + 1e-4);
        }
    }

    #[test]
    fn a_grab_takes_the_neighbours_within_reach() {
        let (l, s) = lattice_state();
        let i = l.index([2, 1, 1]);
        let patch = grab_patch(&s.pos, &s.piece, i, 0.15);
        assert_eq!(patch[0], i);
        // Within 1.5 steps of an interior particle: itself, 6 faces and 12 edges.
        assert_eq!(patch.len(), 19);
        assert_eq!(grab_patch(&s.pos, &s.piece, i, 0.05), vec![i]);
    }

    #[test]
    fn d_off_the_object_lies_on_the_edge_s_plane_facing_the_camera() {
        let cam = Camera::default();
        let size = Vec2::new(800.0, 600.0);
        let (a, b) = (Vec3::new(-0.1, 0.3, 0.05), Vec3::new(0.1, 0.3, 0.05));
        let ray = cam.ray(Vec2::new(400.0, 100.0), size);
        let d = d_point_under_cursor(&cam, &ray, &Vec3s::zeros(0), &[], 0.01, a, b).expect("hit");
        let (_, _, forward) = cam.basis();
        let u = (b - a).normalize();
        let n = (forward - u * forward.dot(u)).normalize();
        assert!((d - a).dot(n).abs() < 1e-4, "D off the plane through A B");
        let blade = Blade::new(a, b, d, 0.05, 0.01).expect("blade");
        // A blade drawn upward from an edge above nothing faces away from a body below…
        let pos = Vec3s::from_fn(1, |_| Vec3::new(0.0, 0.0, 0.05));
        let flipped_blade = flipped(&blade).expect("flip");
        assert_ne!(
            faces_away(&blade, &pos, &[]),
            faces_away(&flipped_blade, &pos, &[])
        );
        assert!((flipped_blade.direction() + blade.direction()).length() < 1e-5);
    }

    #[test]
    fn the_drag_target_stays_on_the_plane_facing_the_camera() {
        let cam = Camera::default();
        let size = Vec2::new(800.0, 600.0);
        let grab = cam.target;
        let t = drag_target(&cam, &cam.ray(Vec2::new(600.0, 200.0), size), grab).expect("hit");
        let (_, _, forward) = cam.basis();
        assert!((t - grab).dot(forward).abs() < 1e-5);
    }

    #[test]
    fn three_clicks_make_a_blade_and_a_bad_d_keeps_the_edge() {
        let mut draft = BladeDraft::default();
        assert_eq!(draft.next(), "A (edge start)");
        let (w, ds) = (0.1, 0.02);
        assert_eq!(
            draft.click(Vec3::new(0.0, 1.0, 0.0), w, ds),
            Ok(DraftStep::Point("A"))
        );
        assert!(
            draft.click(Vec3::new(0.0, 1.0, 0.0), w, ds).is_err(),
            "B = A"
        );
        assert_eq!(
            draft.click(Vec3::new(1.0, 1.0, 0.0), w, ds),
            Ok(DraftStep::Point("B"))
        );
        assert!(draft.preview(Vec3::new(0.5, 2.0, 0.0), w, ds).is_some());
        // D on the edge's line: refused, A and B kept.
        assert!(draft.click(Vec3::new(3.0, 1.0, 0.0), w, ds).is_err());
        assert_eq!(draft.next(), "D (direction)");
        match draft.click(Vec3::new(0.5, 2.0, 0.0), w, ds) {
            Ok(DraftStep::Done(b)) => {
                assert_eq!(b.direction(), Vec3::Y);
                assert_eq!(b.a(), Vec3::new(0.0, 1.0, 0.0));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(draft, BladeDraft::default(), "ready for the next blade");
    }

    #[test]
    fn ds_bounds_stay_strictly_inside_zero_and_the_width() {
        for w in [0.01, 0.05, 1.0] {
            let r = ds_range(w);
            assert!(*r.start() > 0.0 && *r.end() < w);
            assert!(clamp_ds(0.0, w) > 0.0);
            assert!(clamp_ds(w, w) < w);
            assert!(clamp_ds(f32::NAN, w) > 0.0);
            assert_eq!(clamp_ds(w / 2.0, w), w / 2.0);
            assert!(Blade::new(Vec3::ZERO, Vec3::X, Vec3::Y, w, clamp_ds(5.0, w)).is_ok());
        }
    }

    #[test]
    fn a_rebuild_snaps_the_size_to_the_step_and_keeps_the_rest() {
        let text =
            "[object]\nsize = [0.3, 0.15, 0.2]\nstep = 0.025\n[material]\npreset = \"soft\"\n";
        let out = resized_scene(text, [0.2837, 0.1, 0.001], 0.02).expect("resized");
        let scene = sectio_core::scene::Scene::parse(&out, std::path::Path::new("x.toml"), "x")
            .expect(&out);
        assert_eq!(scene.lattice.dims, [15, 6, 2]);
        assert_eq!(scene.preset.as_deref(), Some("soft"));
        assert!(resized_scene(text, [0.1; 3], 0.0).is_err());
        assert!(resized_scene("object = 3", [0.1; 3], 0.01).is_err());
    }

    #[test]
    fn a_click_off_the_object_lands_on_the_working_plane() {
        let (_, s) = lattice_state();
        let cam = Camera::framing(Vec3::new(-0.2, 0.0, -0.1), Vec3::new(0.2, 0.3, 0.1));
        let size = Vec2::new(800.0, 600.0);
        let ray = cam.ray(Vec2::new(5.0, 5.0), size);
        let p = point_under_cursor(&cam, &ray, &s.pos, &s.piece, 0.03, 0.025).expect("plane");
        let (_, _, forward) = cam.basis();
        assert!(((p - centre(&s.pos, &s.piece)).dot(forward) - 0.025).abs() < 1e-4);
    }
}
