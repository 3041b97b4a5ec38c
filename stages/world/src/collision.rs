//! The collision model: capsules per link group, the table top, the stick and the goal
//! button, with signed distances and their gradients with respect to q (14) and the stick's
//! attachment parameter s of a held stick (see [`crate::scene::StickPose`]).
//!
//! Capsule geometry (segment end points in link frames, radii) approximates the Panda's
//! collision capsules of rai's `panda.g`: one per link group, plus palm and two fingers.
//! Distances between capsules are segment–segment distances minus the radii; the table is the
//! half-space z ≤ 0 (DESIGN.md §4 allows a half-space). Gradients follow the envelope
//! theorem: with closest points p_a, p_b and n = (p_a − p_b)/‖p_a − p_b‖,
//! ∂d/∂θ = nᵀ(∂p_a/∂θ − ∂p_b/∂θ), valid wherever the closest points are unique.

use nalgebra::Vector3;

use crate::kinematics::{Arm, DOF, RobotState};
use crate::scene::{Scene, StickPose};

/// Which body a capsule moves with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Body {
    /// Link group `group` of an arm (see [`ARM_CAPSULES`]).
    Link {
        arm: Arm,
        group: u8,
    },
    Stick,
    Goal,
    Table,
}

/// A capsule of an arm, in the frame of link `frame` (0..=6 the joint frames 1..7, 7 the TCP
/// frame, 255 the base).
#[derive(Debug, Clone, Copy)]
pub struct LinkCapsule {
    pub name: &'static str,
    pub frame: u8,
    pub a: [f64; 3],
    pub b: [f64; 3],
    pub radius_m: f64,
}

pub const BASE_FRAME: u8 = 255;

/// The second index of a capsule–table pair in [`CollisionWorld::near_pairs`].
pub const TABLE: usize = usize::MAX;

/// The arm's collision capsules, in link frames (Craig DH frames = franka URDF link frames).
pub const ARM_CAPSULES: [LinkCapsule; 11] = [
    LinkCapsule {
        name: "link0",
        frame: BASE_FRAME,
        a: [-0.04, 0.0, 0.05],
        b: [0.0, 0.0, 0.2],
        radius_m: 0.1,
    },
    LinkCapsule {
        name: "link1",
        frame: 0,
        a: [0.0, 0.0, -0.19],
        b: [0.0, 0.0, -0.05],
        radius_m: 0.08,
    },
    LinkCapsule {
        name: "link2",
        frame: 1,
        a: [0.0, 0.0, 0.0],
        b: [0.0, -0.2, 0.0],
        radius_m: 0.08,
    },
    LinkCapsule {
        name: "link3",
        frame: 2,
        a: [0.0, 0.0, -0.15],
        b: [0.0, 0.0, -0.02],
        radius_m: 0.07,
    },
    LinkCapsule {
        name: "link4",
        frame: 3,
        a: [0.0, 0.0, 0.0],
        b: [-0.08, 0.1, 0.0],
        radius_m: 0.07,
    },
    LinkCapsule {
        name: "link5",
        frame: 4,
        a: [0.0, 0.0, -0.26],
        b: [0.0, 0.0, -0.1],
        radius_m: 0.06,
    },
    LinkCapsule {
        name: "link5b",
        frame: 4,
        a: [0.0, 0.07, -0.1],
        b: [0.0, 0.07, -0.02],
        radius_m: 0.045,
    },
    LinkCapsule {
        name: "link6",
        frame: 5,
        a: [0.0, 0.0, -0.02],
        b: [0.088, 0.0, 0.0],
        radius_m: 0.06,
    },
    LinkCapsule {
        name: "link7",
        frame: 6,
        a: [0.0, 0.0, -0.03],
        b: [0.0, 0.0, 0.08],
        radius_m: 0.05,
    },
    // In the TCP frame (z along the approach, fingers close along y); the TCP is 0.1035 m
    // past the hand flange.
    LinkCapsule {
        name: "palm",
        frame: 7,
        a: [0.0, -0.075, -0.07],
        b: [0.0, 0.075, -0.07],
        radius_m: 0.03,
    },
    LinkCapsule {
        name: "fingers",
        frame: 7,
        a: [0.0, -0.035, -0.035],
        b: [0.0, 0.035, -0.035],
        radius_m: 0.012,
    },
];

/// Link groups that are adjacent (or share a joint) and so never collide with each other.
fn adjacent(g1: u8, g2: u8) -> bool {
    let (lo, hi) = if g1 < g2 { (g1, g2) } else { (g2, g1) };
    // Up to two groups apart along the chain share a joint or overlap by construction.
    hi - lo <= 2 || (lo >= 6 && hi >= 6)
}

/// Group indices (into [`ARM_CAPSULES`]) of the hand: palm and fingers.
pub const HAND_GROUPS: [u8; 2] = [9, 10];

/// A capsule placed in the world, with how its points move.
#[derive(Debug, Clone, Copy)]
pub struct WorldCapsule {
    pub body: Body,
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
    pub radius_m: f64,
    /// Link frame index for arm bodies; for the stick: the holding arm's TCP frame.
    frame: u8,
}

impl WorldCapsule {
    /// Name of the capsule's link group, or of the object.
    pub fn name(&self) -> &'static str {
        match self.body {
            Body::Link { group, .. } => ARM_CAPSULES[group as usize].name,
            Body::Stick => "stick",
            Body::Goal => "goal",
            Body::Table => "table",
        }
    }
}

/// Every arm capsule placed in the world for a configuration, left arm first.
pub fn arm_capsules(robot: &RobotState) -> Vec<WorldCapsule> {
    let mut out = Vec::with_capacity(2 * ARM_CAPSULES.len() + 2);
    for arm in Arm::BOTH {
        let base = crate::kinematics::base_pose(arm);
        for (g, c) in ARM_CAPSULES.iter().enumerate() {
            let pose = if c.frame == BASE_FRAME {
                base
            } else {
                robot.arm(arm).frames[c.frame as usize]
            };
            out.push(WorldCapsule {
                body: Body::Link {
                    arm,
                    group: g as u8,
                },
                a: pose.transform(&Vector3::from(c.a)),
                b: pose.transform(&Vector3::from(c.b)),
                radius_m: c.radius_m,
                frame: c.frame,
            });
        }
    }
    out
}

/// One pair's signed distance and gradients.
#[derive(Debug, Clone)]
pub struct PairDistance {
    pub a: Body,
    pub b: Body,
    pub distance_m: f64,
    pub grad_q: [f64; DOF],
    pub grad_g: [f64; 2],
    /// Closest points (on the capsule surfaces' axes), world frame.
    pub point_a: Vector3<f64>,
    pub point_b: Vector3<f64>,
}

/// Distance from `p` to the segment [a, b] (to `a` for a segment of zero length).
pub fn point_segment_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

/// Closest points between segments [p1, q1] and [p2, q2]: parameters (s, t) in [0, 1].
pub fn segment_segment(
    p1: &Vector3<f64>,
    q1: &Vector3<f64>,
    p2: &Vector3<f64>,
    q2: &Vector3<f64>,
) -> (f64, f64) {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    const EPS: f64 = 1e-14;
    if a <= EPS && e <= EPS {
        return (0.0, 0.0);
    }
    if a <= EPS {
        return (0.0, (f / e).clamp(0.0, 1.0));
    }
    let c = d1.dot(&r);
    if e <= EPS {
        return ((-c / a).clamp(0.0, 1.0), 0.0);
    }
    let b = d1.dot(&d2);
    let denom = a * e - b * b;
    let mut s = if denom > EPS * a * e {
        ((b * f - c * e) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    (s, t)
}

/// The collision world of one configuration: every capsule placed, ready for distance queries.
pub struct CollisionWorld<'a> {
    pub robot: &'a RobotState,
    pub stick: StickPose,
    pub capsules: Vec<WorldCapsule>,
}

impl<'a> CollisionWorld<'a> {
    pub fn new(scene: &Scene, robot: &'a RobotState, stick: StickPose) -> Self {
        let mut capsules = arm_capsules(robot);
        let (e1, e2) = stick.ends(robot, scene);
        capsules.push(WorldCapsule {
            body: Body::Stick,
            a: e1,
            b: e2,
            radius_m: scene.stick_radius_m,
            frame: 7,
        });
        let g = scene.goal_button_axis();
        capsules.push(WorldCapsule {
            body: Body::Goal,
            a: g.0,
            b: g.1,
            radius_m: crate::scene::BUTTON_RADIUS_M,
            frame: 0,
        });
        Self {
            robot,
            stick,
            capsules,
        }
    }

    /// The pairs that can collide in this configuration, in a fixed order.
    pub fn candidate_pairs(&self) -> Vec<(usize, usize)> {
        let n = self.capsules.len();
        let mut out = Vec::with_capacity(n * n / 2);
        for i in 0..n {
            for j in i + 1..n {
                if self.pair_allowed(i, j) {
                    out.push((i, j));
                }
            }
        }
        out
    }

    fn pair_allowed(&self, i: usize, j: usize) -> bool {
        match (self.capsules[i].body, self.capsules[j].body) {
            (Body::Link { arm: a1, group: g1 }, Body::Link { arm: a2, group: g2 }) => {
                if a1 == a2 {
                    !adjacent(g1, g2)
                } else {
                    g1 >= 2 && g2 >= 2
                }
            }
            (Body::Link { arm, group }, Body::Stick) | (Body::Stick, Body::Link { arm, group }) => {
                // The holding hand and the stick are exempt from each other while attached.
                !(self.stick.held_by() == Some(arm) && HAND_GROUPS.contains(&group))
            }
            // The goal is a target, not an obstacle: touching it is the task.
            (_, Body::Goal) | (Body::Goal, _) => false,
            _ => true,
        }
    }

    /// Signed distances (with gradients) of every candidate pair closer than `cull_m`, plus
    /// the table distance of every arm capsule past the shoulder and of a held stick.
    pub fn distances(&self, cull_m: f64) -> Vec<PairDistance> {
        self.near_pairs(cull_m)
            .into_iter()
            .map(|(i, j)| self.pair_distance(i, j, true))
            .filter(|d| d.distance_m <= cull_m)
            .collect()
    }

    /// The pairs (indices into `capsules`; `j = TABLE` for a capsule and the table) that may be
    /// closer than `cull_m`: allowed pairs whose bounding spheres are within it, and every
    /// table candidate whose lowest point is. Indices are the same for every configuration.
    pub fn near_pairs(&self, cull_m: f64) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let n = self.capsules.len();
        // Bounding spheres, once per capsule: centre and radius.
        let spheres: Vec<(Vector3<f64>, f64)> = self
            .capsules
            .iter()
            .map(|c| (0.5 * (c.a + c.b), 0.5 * (c.b - c.a).norm() + c.radius_m))
            .collect();
        for i in 0..n {
            for j in i + 1..n {
                // Cull by bounding spheres (squared distances, no square root).
                let reach = spheres[i].1 + spheres[j].1 + cull_m;
                if (spheres[i].0 - spheres[j].0).norm_squared() <= reach * reach
                    && self.pair_allowed(i, j)
                {
                    out.push((i, j));
                }
            }
        }
        for (i, c) in self.capsules.iter().enumerate() {
            let include = match c.body {
                Body::Link { group, .. } => group >= 3,
                Body::Stick => self.stick.held_by().is_some(),
                _ => false,
            };
            if include && c.a.z.min(c.b.z) - c.radius_m <= cull_m {
                out.push((i, TABLE));
            }
        }
        out
    }

    /// The signed distance of one pair (as from [`Self::near_pairs`]), with its gradients
    /// when `grad` (zeros otherwise; see [`Self::add_gradients`]).
    pub fn pair_distance(&self, i: usize, j: usize, grad: bool) -> PairDistance {
        let ci = &self.capsules[i];
        if j == TABLE {
            let p = if ci.a.z <= ci.b.z { ci.a } else { ci.b };
            let tp = Vector3::new(p.x, p.y, 0.0);
            let mut pd = PairDistance {
                a: ci.body,
                b: Body::Table,
                distance_m: p.z - ci.radius_m,
                grad_q: [0.0; DOF],
                grad_g: [0.0; 2],
                point_a: p,
                point_b: tp,
            };
            if grad {
                self.add_gradients(i, j, &mut pd);
            }
            return pd;
        }
        let cj = &self.capsules[j];
        let (s, t) = segment_segment(&ci.a, &ci.b, &cj.a, &cj.b);
        let pa = ci.a + s * (ci.b - ci.a);
        let pb = cj.a + t * (cj.b - cj.a);
        let diff = pa - pb;
        let norm = diff.norm();
        let mut pd = PairDistance {
            a: ci.body,
            b: cj.body,
            distance_m: norm - ci.radius_m - cj.radius_m,
            grad_q: [0.0; DOF],
            grad_g: [0.0; 2],
            point_a: pa,
            point_b: pb,
        };
        if grad {
            self.add_gradients(i, j, &mut pd);
        }
        pd
    }

    /// Fills the gradients of a distance computed by `pair_distance(i, j, false)`.
    pub fn add_gradients(&self, i: usize, j: usize, pd: &mut PairDistance) {
        let ci = &self.capsules[i];
        if j == TABLE {
            let p = pd.point_a;
            self.add_point_gradient(ci, &p, &Vector3::z(), 1.0, pd);
            return;
        }
        let diff = pd.point_a - pd.point_b;
        let norm = diff.norm();
        let nrm = if norm > 1e-12 {
            diff / norm
        } else {
            Vector3::z()
        };
        let (pa, pb) = (pd.point_a, pd.point_b);
        self.add_point_gradient(ci, &pa, &nrm, 1.0, pd);
        self.add_point_gradient(&self.capsules[j], &pb, &nrm, -1.0, pd);
    }

    /// Adds sign · nᵀ ∂p/∂(q, g) for a world point p moving with capsule c.
    fn add_point_gradient(
        &self,
        c: &WorldCapsule,
        p: &Vector3<f64>,
        n: &Vector3<f64>,
        sign: f64,
        pd: &mut PairDistance,
    ) {
        match c.body {
            Body::Link { arm, .. } => {
                if c.frame == BASE_FRAME {
                    return;
                }
                let jac = self.robot.arm(arm).point_jacobian(c.frame as usize, p);
                let off = arm.offset();
                for (j, col) in jac.iter().enumerate() {
                    pd.grad_q[off + j] += sign * n.dot(col);
                }
            }
            Body::Stick => {
                if let StickPose::Held { arm, .. } = self.stick {
                    let st = self.robot.arm(arm);
                    let jac = st.point_jacobian(7, p);
                    let off = arm.offset();
                    for (j, col) in jac.iter().enumerate() {
                        pd.grad_q[off + j] += sign * n.dot(col);
                    }
                    // p = p_tcp + (u − s) x_tcp: ∂p/∂s = −x_tcp; φ turns the stick about its own
                    // axis, which moves no point of a capsule.
                    let x_tcp = st.tcp().rot.column(0).into_owned();
                    pd.grad_g[0] += sign * n.dot(&(-x_tcp));
                }
            }
            Body::Goal | Body::Table => {}
        }
    }
}
