//! The orbit camera and the rays it casts.
//!
//! The camera looks at `target` from `distance` away, turned by `yaw` about +y and
//! tilted by `pitch` (positive: from above). Orbit changes the angles, pan moves the
//! target in the view plane, zoom scales the distance. Depth is wgpu's [0, 1].

use glam::{Mat4, Vec2, Vec3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub target: Vec3,
    /// Radians about +y; 0 looks along −z.
    pub yaw: f32,
    /// Radians above the horizon, within ±89°.
    pub pitch: f32,
    pub distance: f32,
    /// Vertical field of view \[rad\].
    pub fov_y: f32,
}

/// A ray from `origin` along the unit vector `dir`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
}

impl Ray {
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }

    /// Where the ray meets the plane through `point` with normal `normal` (None if
    /// parallel or behind the origin).
    pub fn hit_plane(&self, point: Vec3, normal: Vec3) -> Option<Vec3> {
        let denom = self.dir.dot(normal);
        if denom.abs() < 1e-9 {
            return None;
        }
        let t = (point - self.origin).dot(normal) / denom;
        (t > 0.0).then(|| self.at(t))
    }

    /// Distance along the ray to the first hit of the sphere (None if missed).
    pub fn hit_sphere(&self, center: Vec3, radius: f32) -> Option<f32> {
        let oc = self.origin - center;
        let b = oc.dot(self.dir);
        let c = oc.length_squared() - radius * radius;
        let disc = b * b - c;
        if disc < 0.0 {
            return None;
        }
        let s = disc.sqrt();
        let t = if -b - s > 0.0 { -b - s } else { -b + s };
        (t > 0.0).then_some(t)
    }
}

const MAX_PITCH: f32 = 89.0 * std::f32::consts::PI / 180.0;

impl Default for Camera {
    fn default() -> Self {
        Camera {
            target: Vec3::new(0.0, 0.1, 0.0),
            yaw: 0.6,
            pitch: 0.45,
            distance: 1.2,
            fov_y: 45f32.to_radians(),
        }
    }
}

impl Camera {
    /// A camera that shows a box from `min` to `max` whole, from the default angles.
    pub fn framing(min: Vec3, max: Vec3) -> Self {
        let c = Camera::default();
        let radius = (max - min).length() * 0.5;
        Camera {
            target: (min + max) * 0.5,
            distance: (radius / (c.fov_y * 0.5).tan() * 1.4).max(0.05),
            ..c
        }
    }

    /// A camera that shows a lattice at rest whole (every object of it).
    pub fn framing_lattice(lattice: &sectio_core::Lattice) -> Self {
        let (lo, hi) = lattice.rest_bounds();
        Camera::framing(lo, hi)
    }

    /// Unit vector from the target to the eye.
    pub fn back(&self) -> Vec3 {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        Vec3::new(sy * cp, sp, cy * cp)
    }

    pub fn eye(&self) -> Vec3 {
        self.target + self.back() * self.distance
    }

    /// Unit vectors of the view: right, up and forward.
    pub fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let forward = -self.back();
        let right = forward.cross(Vec3::Y).normalize_or(Vec3::X);
        let up = right.cross(forward);
        (right, up, forward)
    }

    pub fn view(&self) -> Mat4 {
        Mat4::look_at_rh(self.eye(), self.target, Vec3::Y)
    }

    pub fn projection(&self, aspect: f32) -> Mat4 {
        let near = (self.distance * 0.01).max(1e-4);
        let far = self.distance * 100.0 + 10.0;
        Mat4::perspective_rh(self.fov_y, aspect.max(1e-3), near, far)
    }

    pub fn view_projection(&self, aspect: f32) -> Mat4 {
        self.projection(aspect) * self.view()
    }

    /// The ray through pixel `pos` of a viewport of `size` pixels (origin top left).
    pub fn ray(&self, pos: Vec2, size: Vec2) -> Ray {
        let ndc = Vec2::new(
            2.0 * pos.x / size.x.max(1.0) - 1.0,
            1.0 - 2.0 * pos.y / size.y.max(1.0),
        );
        let (right, up, forward) = self.basis();
        let half_h = (self.fov_y * 0.5).tan();
        let half_w = half_h * size.x / size.y.max(1.0);
        let dir = (forward + right * (ndc.x * half_w) + up * (ndc.y * half_h)).normalize();
        Ray {
            origin: self.eye(),
            dir,
        }
    }

    /// Pixel position of a world point (None behind the camera).
    pub fn project(&self, p: Vec3, size: Vec2) -> Option<Vec2> {
        let clip = self.view_projection(size.x / size.y.max(1.0)) * p.extend(1.0);
        if clip.w <= 0.0 {
            return None;
        }
        let ndc = clip.truncate() / clip.w;
        Some(Vec2::new(
            (ndc.x + 1.0) * 0.5 * size.x,
            (1.0 - ndc.y) * 0.5 * size.y,
        ))
    }

    /// Turn by pixel deltas (a full viewport width is about one turn).
    pub fn orbit(&mut self, delta: Vec2, size: Vec2) {
        let k = std::f32::consts::TAU / size.x.max(1.0);
        self.yaw -= delta.x * k;
        self.pitch = (self.pitch + delta.y * k).clamp(-MAX_PITCH, MAX_PITCH);
    }

    /// Move the target so the point under the cursor follows it.
    pub fn pan(&mut self, delta: Vec2, size: Vec2) {
        let (right, up, _) = self.basis();
        let per_pixel = 2.0 * self.distance * (self.fov_y * 0.5).tan() / size.y.max(1.0);
        self.target += (-right * delta.x + up * delta.y) * per_pixel;
    }

    /// Zoom by a factor (> 1 moves closer).
    pub fn zoom(&mut self, factor: f32) {
        if factor.is_finite() && factor > 0.0 {
            self.distance = (self.distance / factor).clamp(1e-3, 1e3);
        }
    }

    /// Zoom by a factor toward `focus` (the point under the cursor): eye and target move
    /// toward it together, so it stays where it is on the screen.
    pub fn zoom_toward(&mut self, factor: f32, focus: Vec3) {
        if !(factor.is_finite() && factor > 0.0) {
            return;
        }
        let distance = (self.distance / factor).clamp(1e-3, 1e3);
        let k = distance / self.distance;
        self.target = focus + (self.target - focus) * k;
        self.distance = distance;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zooming_toward_a_point_keeps_it_on_the_same_pixel() {
        let mut c = Camera {
            yaw: 0.7,
            pitch: 0.4,
            ..Camera::default()
        };
        let size = Vec2::new(1280.0, 720.0);
        let px = Vec2::new(900.0, 250.0);
        let ray = c.ray(px, size);
        let focus = ray.origin + ray.dir * 0.8;
        c.zoom_toward(1.3, focus);
        let after = c.ray(px, size);
        let off = (focus - after.origin).cross(after.dir).length();
        assert!(off < 1e-4, "the focus left its pixel by {off}");
        assert!(c.eye().distance(focus) < 0.8);
    }

    #[test]
    fn the_centre_ray_goes_through_the_target() {
        let c = Camera::default();
        let size = Vec2::new(800.0, 600.0);
        let r = c.ray(size * 0.5, size);
        let to_target = (c.target - r.origin).normalize();
        assert!(r.dir.dot(to_target) > 0.99999);
    }

    #[test]
    fn rays_and_projection_agree() {
        let c = Camera {
            yaw: -1.1,
            pitch: 0.3,
            ..Camera::default()
        };
        let size = Vec2::new(1280.0, 720.0);
        for px in [
            Vec2::new(10.0, 20.0),
            Vec2::new(900.0, 700.0),
            Vec2::new(640.0, 1.0),
        ] {
            let r = c.ray(px, size);
            let back = c.project(r.at(0.7), size).expect("in front");
            assert!((back - px).length() < 0.05, "{px} → {back}");
        }
    }

    #[test]
    fn orbit_keeps_the_distance_and_limits_the_pitch() {
        let mut c = Camera::default();
        let d = c.eye().distance(c.target);
        c.orbit(Vec2::new(123.0, 5000.0), Vec2::new(800.0, 600.0));
        assert!((c.eye().distance(c.target) - d).abs() < 1e-5);
        assert!(c.pitch <= MAX_PITCH);
        c.zoom(2.0);
        assert!((c.distance - d / 2.0).abs() < 1e-5);
    }

    #[test]
    fn sphere_and_plane_hits() {
        let r = Ray {
            origin: Vec3::new(0.0, 0.0, 5.0),
            dir: -Vec3::Z,
        };
        assert!((r.hit_sphere(Vec3::ZERO, 1.0).expect("hit") - 4.0).abs() < 1e-6);
        assert!(r.hit_sphere(Vec3::new(3.0, 0.0, 0.0), 1.0).is_none());
        let p = r.hit_plane(Vec3::ZERO, Vec3::Z).expect("hit");
        assert!(p.length() < 1e-6);
        assert!(r.hit_plane(Vec3::new(0.0, 0.0, 9.0), Vec3::Z).is_none());
    }
}
