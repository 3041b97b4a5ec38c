//! The fixed camera and a ray-casting renderer of depth and object masks (DESIGN.md §4).
//!
//! Camera frame: z along the optical axis, x right, y down (image rows grow downwards), as
//! Rerun's pinhole and OpenCV expect. Depth is the distance along the optical axis in metres.
//! Masks are amodal: a pixel belongs to an object's mask whenever its ray meets the object,
//! visible or not, so a goal hidden behind an arm is absent from the depth but present in its
//! mask. The stick-end masks are the last [`STICK_END_M`] of each end of the stick.

use nalgebra::{Matrix3, Vector3};

use crate::collision::arm_capsules;
use crate::kinematics::RobotState;
use crate::scene::{
    BUTTON_RADIUS_M, FLOOR_Z_M, GOAL_HEIGHT_M, STICK_END_M, Scene, StickPose, TABLE_THICKNESS_M,
    TABLE_X_M, TABLE_Y_M,
};

/// Camera position and optical axis (world frame), from rai's scene.
pub const CAMERA_POS_M: [f64; 3] = [-0.01, -0.2, 1.4];
pub const CAMERA_AXIS: [f64; 3] = [0.0, 0.5, -0.866];
/// Focal length in units of the image height (rai's 0.895: vertical field of view ≈ 58.4°).
pub const FOCAL_PER_HEIGHT: f64 = 0.895;

/// A pinhole camera, `world_from_camera` plus intrinsics.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    pub rot: Matrix3<f64>,
    pub pos: Vector3<f64>,
    pub width: usize,
    pub height: usize,
    pub focal_px: f64,
}

impl Camera {
    pub fn new(width: usize, height: usize) -> Self {
        let z = Vector3::from(CAMERA_AXIS).normalize();
        let x = z.cross(&Vector3::z()).normalize();
        let y = z.cross(&x);
        Self {
            rot: Matrix3::from_columns(&[x, y, z]),
            pos: Vector3::from(CAMERA_POS_M),
            width,
            height,
            focal_px: FOCAL_PER_HEIGHT * height as f64,
        }
    }

    /// Ray direction (world frame) through the centre of pixel (col, row), scaled so that its
    /// component along the optical axis is 1 (so a ray parameter is a depth).
    pub fn ray(&self, col: usize, row: usize) -> Vector3<f64> {
        let u = (col as f64 + 0.5 - 0.5 * self.width as f64) / self.focal_px;
        let v = (row as f64 + 0.5 - 0.5 * self.height as f64) / self.focal_px;
        self.rot * Vector3::new(u, v, 1.0)
    }

    /// Pixel coordinates (col, row, as floats) and depth of a world point.
    pub fn project(&self, p: &Vector3<f64>) -> (f64, f64, f64) {
        let c = self.rot.transpose() * (p - self.pos);
        (
            c.x / c.z * self.focal_px + 0.5 * self.width as f64,
            c.y / c.z * self.focal_px + 0.5 * self.height as f64,
            c.z,
        )
    }

    pub fn vertical_fov_rad(&self) -> f64 {
        2.0 * (0.5 * self.height as f64 / self.focal_px).atan()
    }
}

/// One rendered view: depth (m, f32) and masks (0/1), row-major, `height × width`.
#[derive(Debug, Clone, PartialEq)]
pub struct Images {
    pub width: usize,
    pub height: usize,
    pub depth_m: Vec<f32>,
    pub goal: Vec<u8>,
    pub stick: Vec<u8>,
    pub stick_end1: Vec<u8>,
    pub stick_end2: Vec<u8>,
}

impl Images {
    /// The mask of a named object: `goal`, `stick`, `stick_end1` or `stick_end2`.
    pub fn mask(&self, object: &str) -> Option<&[u8]> {
        match object {
            "goal" => Some(&self.goal),
            "stick" => Some(&self.stick),
            "stick_end1" => Some(&self.stick_end1),
            "stick_end2" => Some(&self.stick_end2),
            _ => None,
        }
    }

    /// The action-object image of §IV-A: three channels `[depth, mask(o1), mask(o2)]`,
    /// channel-major (3 × height × width); unused object slots are zero. At most two objects.
    pub fn action_object_image(&self, objects: &[&str]) -> Result<Vec<f32>, String> {
        if objects.len() > 2 {
            return Err(format!(
                "an action operates on at most two objects, got {objects:?}"
            ));
        }
        let n = self.width * self.height;
        let mut out = vec![0.0f32; 3 * n];
        out[..n].copy_from_slice(&self.depth_m);
        for (slot, o) in objects.iter().enumerate() {
            let m = self.mask(o).ok_or_else(|| {
                format!("unknown object `{o}`; objects: goal, stick, stick_end1, stick_end2")
            })?;
            for (dst, v) in out[(slot + 1) * n..(slot + 2) * n].iter_mut().zip(m) {
                *dst = f32::from(*v);
            }
        }
        Ok(out)
    }
}

/// Smallest t > 0 where the ray o + t·d meets the capsule, if any.
pub fn ray_capsule(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    r: f64,
) -> Option<f64> {
    let ba = b - a;
    let oa = o - a;
    let baba = ba.dot(&ba);
    let bard = ba.dot(d);
    let baoa = ba.dot(&oa);
    let rdoa = d.dot(&oa);
    let oaoa = oa.dot(&oa);
    let dd = d.dot(d);
    let qa = baba * dd - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    if qa > 1e-18 {
        let h = qb * qb - qa * qc;
        if h >= 0.0 {
            let t = (-qb - h.sqrt()) / qa;
            let y = baoa + t * bard;
            if t > 0.0 && y > 0.0 && y < baba {
                return Some(t);
            }
        }
    }
    // The caps: spheres at a and b.
    let mut best: Option<f64> = None;
    for c in [a, b] {
        let oc = o - c;
        let hb = oc.dot(d);
        let hc = oc.dot(&oc) - r * r;
        let h = hb * hb - dd * hc;
        if h >= 0.0 {
            let t = (-hb - h.sqrt()) / dd;
            if t > 0.0 && best.is_none_or(|bt| t < bt) {
                best = Some(t);
            }
        }
    }
    best
}

/// Ray against an axis-aligned box: entry t > 0.
pub fn ray_box(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
) -> Option<f64> {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if o[k] < lo[k] || o[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        t0 = t0.max(a);
        t1 = t1.min(b);
    }
    (t1 >= t0 && t0 > 0.0).then_some(t0)
}

/// Ray against a vertical, capped cylinder (centre xy, radius, z range).
pub fn ray_cylinder_z(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    xy: [f64; 2],
    r: f64,
    z: [f64; 2],
) -> Option<f64> {
    let mut best: Option<f64> = None;
    let mut consider = |t: f64| {
        if t > 0.0 && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    };
    let (ox, oy) = (o.x - xy[0], o.y - xy[1]);
    let qa = d.x * d.x + d.y * d.y;
    if qa > 1e-18 {
        let qb = ox * d.x + oy * d.y;
        let qc = ox * ox + oy * oy - r * r;
        let h = qb * qb - qa * qc;
        if h >= 0.0 {
            let t = (-qb - h.sqrt()) / qa;
            let zt = o.z + t * d.z;
            if zt >= z[0] && zt <= z[1] {
                consider(t);
            }
        }
    }
    if d.z.abs() > 1e-15 {
        for zc in z {
            let t = (zc - o.z) / d.z;
            let (px, py) = (ox + t * d.x, oy + t * d.y);
            if px * px + py * py <= r * r {
                consider(t);
            }
        }
    }
    best
}

/// Renders depth and masks of a scene with the arms in configuration `robot` and the stick at
/// `stick`.
pub fn render(camera: &Camera, scene: &Scene, robot: &RobotState, stick: &StickPose) -> Images {
    let (w, h) = (camera.width, camera.height);
    let n = w * h;
    let mut img = Images {
        width: w,
        height: h,
        depth_m: vec![0.0; n],
        goal: vec![0; n],
        stick: vec![0; n],
        stick_end1: vec![0; n],
        stick_end2: vec![0; n],
    };
    let arms = arm_capsules(robot);
    // Bounding spheres let most rays skip most capsules.
    let spheres: Vec<(Vector3<f64>, f64)> = arms
        .iter()
        .map(|c| {
            (
                0.5 * (c.a + c.b),
                (0.5 * (c.b - c.a).norm() + c.radius_m).powi(2),
            )
        })
        .collect();
    let (e1, e2) = stick.ends(robot, scene);
    let stick_axis = (e1 - e2).normalize();
    let stick_mid = 0.5 * (e1 + e2);
    let half = 0.5 * scene.stick_length_m;
    let table_lo = Vector3::new(TABLE_X_M[0], TABLE_Y_M[0], -TABLE_THICKNESS_M);
    let table_hi = Vector3::new(TABLE_X_M[1], TABLE_Y_M[1], 0.0);
    let o = camera.pos;
    for row in 0..h {
        for col in 0..w {
            let d = camera.ray(col, row);
            let dd = d.dot(&d);
            let mut t_min = if d.z < 0.0 {
                (FLOOR_Z_M - o.z) / d.z
            } else {
                f64::INFINITY
            };
            if let Some(t) = ray_box(&o, &d, &table_lo, &table_hi) {
                t_min = t_min.min(t);
            }
            for (c, (centre, r2)) in arms.iter().zip(&spheres) {
                let oc = o - centre;
                let hb = oc.dot(&d);
                if hb * hb - dd * (oc.dot(&oc) - r2) < 0.0 {
                    continue;
                }
                if let Some(t) = ray_capsule(&o, &d, &c.a, &c.b, c.radius_m) {
                    t_min = t_min.min(t);
                }
            }
            let i = row * w + col;
            if let Some(t) = ray_capsule(&o, &d, &e1, &e2, scene.stick_radius_m) {
                t_min = t_min.min(t);
                img.stick[i] = 1;
                let u = (o + t * d - stick_mid).dot(&stick_axis);
                if u > half - STICK_END_M {
                    img.stick_end1[i] = 1;
                } else if u < -(half - STICK_END_M) {
                    img.stick_end2[i] = 1;
                }
            }
            if let Some(t) = ray_cylinder_z(
                &o,
                &d,
                scene.goal_xy_m,
                BUTTON_RADIUS_M,
                [0.0, GOAL_HEIGHT_M],
            ) {
                t_min = t_min.min(t);
                img.goal[i] = 1;
            }
            img.depth_m[i] = t_min as f32;
        }
    }
    img
}
