//! Two-Panda forward kinematics with analytic Jacobians (DESIGN.md §4).
//!
//! Joint order: `q[0..7]` is the left arm (base at (−0.4, −0.3, 0)), `q[7..14]` the right arm
//! (base at (0.4, −0.3, 0)); both bases are turned +90° about z. Each arm follows the Panda's
//! modified (Craig) DH parameters; the TCP is 0.2105 m beyond the joint-7 frame along its z
//! axis, with the hand turned −45° about that axis.

use nalgebra::{Matrix3, Rotation3, Vector3};

pub const DOF_ARM: usize = 7;
pub const DOF: usize = 14;

/// Modified DH: a_{i−1}, d_i, α_{i−1} for joints 1..7 (m, m, rad).
pub const DH_A_M: [f64; 7] = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088];
pub const DH_D_M: [f64; 7] = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0];
const H: f64 = std::f64::consts::FRAC_PI_2;
pub const DH_ALPHA_RAD: [f64; 7] = [0.0, -H, H, H, -H, H, H];
/// Flange offset along joint-7's z.
pub const FLANGE_M: f64 = 0.107;
/// TCP (gripper centre) offset along joint-7's z.
pub const TCP_M: f64 = 0.2105;
/// The hand's turn about joint-7's z.
pub const HAND_YAW_RAD: f64 = -std::f64::consts::FRAC_PI_4;

/// Joint limits: Franka's FCI ranges, except joint 6 (index 5), which has the paper's robot
/// model's [0.5, 3.0] (rai's `panda.g`) instead of [−0.0175, 3.7525]: at q6 = 0 and π joints 5
/// and 7 align (test `joint_6_range_keeps_the_wrist_off_its_singularities`), and below about
/// 0.3 the hand also folds into link5b, a capsule pair exempt from collision checks.
pub const Q_MIN: [f64; 7] = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, 0.5, -2.8973];
pub const Q_MAX: [f64; 7] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.0, 2.8973];
pub const Q_HOME_ARM: [f64; 7] = [0.0, -0.5, 0.0, -2.0, 0.0, 2.0, -0.5];

/// Base positions (left, right), world frame.
pub const BASE_M: [[f64; 3]; 2] = [[-0.4, -0.3, 0.0], [0.4, -0.3, 0.0]];
pub const BASE_YAW_RAD: f64 = std::f64::consts::FRAC_PI_2;

/// Which arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Arm {
    Left = 0,
    Right = 1,
}

impl Arm {
    pub const BOTH: [Arm; 2] = [Arm::Left, Arm::Right];
    /// Offset of this arm's joints in the 14-vector.
    pub fn offset(self) -> usize {
        self as usize * DOF_ARM
    }
}

/// The 14-D home configuration.
pub fn q_home() -> [f64; DOF] {
    let mut q = [0.0; DOF];
    q[..7].copy_from_slice(&Q_HOME_ARM);
    q[7..].copy_from_slice(&Q_HOME_ARM);
    q
}

/// Joint limits of the 14-vector.
pub fn q_limits() -> ([f64; DOF], [f64; DOF]) {
    let mut lo = [0.0; DOF];
    let mut hi = [0.0; DOF];
    for a in 0..2 {
        lo[a * 7..a * 7 + 7].copy_from_slice(&Q_MIN);
        hi[a * 7..a * 7 + 7].copy_from_slice(&Q_MAX);
    }
    (lo, hi)
}

/// A rigid pose: `world_from_frame`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rot: Matrix3<f64>,
    pub pos: Vector3<f64>,
}

impl Pose {
    pub fn identity() -> Self {
        Self {
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
        }
    }
    pub fn transform(&self, p_local: &Vector3<f64>) -> Vector3<f64> {
        self.rot * p_local + self.pos
    }
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rot: self.rot * other.rot,
            pos: self.rot * other.pos + self.pos,
        }
    }
}

/// One arm's kinematic state: joint frames 1..7 and the TCP, each with its Jacobians.
///
/// `frames[k]` (k = 0..7) is link k+1's frame (after joint k+1); `frames[7]` is the TCP
/// frame. `jac_pos[k][j]` is ∂p_k/∂q_j and `jac_rot[k][j]` the angular-velocity column
/// (world frame); columns j > k are zero (the TCP depends on all seven joints).
#[derive(Debug, Clone)]
pub struct ArmState {
    pub frames: [Pose; 8],
    /// World-frame joint axes z_j and joint origins p_j (j = 0..7).
    pub axes: [Vector3<f64>; 7],
    pub origins: [Vector3<f64>; 7],
}

impl ArmState {
    pub fn tcp(&self) -> &Pose {
        &self.frames[7]
    }

    /// ∂p/∂q_arm (3 × 7) of a world point p rigidly attached to frame `k` (0..=7).
    /// Joints after k do not move it.
    pub fn point_jacobian(&self, k: usize, p: &Vector3<f64>) -> [Vector3<f64>; 7] {
        let mut j = [Vector3::zeros(); 7];
        let last = k.min(6);
        for i in 0..=last {
            j[i] = self.axes[i].cross(&(p - self.origins[i]));
        }
        j
    }

    /// Angular Jacobian columns of frame k.
    pub fn rot_jacobian(&self, k: usize) -> [Vector3<f64>; 7] {
        let mut j = [Vector3::zeros(); 7];
        let n = k.min(6) + 1;
        j[..n].copy_from_slice(&self.axes[..n]);
        j
    }

    /// Positional Jacobian of the origin of frame k.
    pub fn frame_jacobian(&self, k: usize) -> [Vector3<f64>; 7] {
        self.point_jacobian(k, &self.frames[k].pos)
    }
}

/// The base pose of an arm, `world_from_base`.
pub fn base_pose(arm: Arm) -> Pose {
    let b = BASE_M[arm as usize];
    Pose {
        rot: *Rotation3::from_axis_angle(&Vector3::z_axis(), BASE_YAW_RAD).matrix(),
        pos: Vector3::new(b[0], b[1], b[2]),
    }
}

fn rot_x(c: f64, s: f64) -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

fn rot_z(c: f64, s: f64) -> Matrix3<f64> {
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Forward kinematics of one arm from its 7 joint angles.
pub fn arm_fk(arm: Arm, q: &[f64]) -> ArmState {
    let base = base_pose(arm);
    let mut rot = base.rot;
    let mut pos = base.pos;
    let mut frames = [Pose::identity(); 8];
    let mut axes = [Vector3::zeros(); 7];
    let mut origins = [Vector3::zeros(); 7];
    for i in 0..7 {
        let (sa, ca) = DH_ALPHA_RAD[i].sin_cos();
        let (st, ct) = q[i].sin_cos();
        // T_i = T_{i−1} · RotX(α_{i−1}) · TransX(a_{i−1}) · RotZ(θ_i) · TransZ(d_i)
        let r_alpha = rot * rot_x(ca, sa);
        pos += r_alpha.column(0) * DH_A_M[i];
        rot = r_alpha * rot_z(ct, st);
        pos += rot.column(2) * DH_D_M[i];
        axes[i] = rot.column(2).into_owned();
        origins[i] = pos;
        frames[i] = Pose { rot, pos };
    }
    let (sh, ch) = HAND_YAW_RAD.sin_cos();
    let tcp_rot = rot * rot_z(ch, sh);
    let tcp_pos = pos + rot.column(2) * TCP_M;
    frames[7] = Pose {
        rot: tcp_rot,
        pos: tcp_pos,
    };
    ArmState {
        frames,
        axes,
        origins,
    }
}

/// Both arms.
#[derive(Debug, Clone)]
pub struct RobotState {
    pub arms: [ArmState; 2],
}

impl RobotState {
    pub fn arm(&self, a: Arm) -> &ArmState {
        &self.arms[a as usize]
    }
}

pub fn fk(q: &[f64; DOF]) -> RobotState {
    RobotState {
        arms: [arm_fk(Arm::Left, &q[..7]), arm_fk(Arm::Right, &q[7..])],
    }
}

/// All Jacobians of both arms: every link frame's position and rotation and the TCP's,
/// as dense 3 × 7 blocks (what the benchmark measures and the optimiser consumes).
#[derive(Debug, Clone)]
pub struct AllJacobians {
    /// `[arm][frame k][joint j]`: ∂p_k/∂q_j.
    pub pos: [[[Vector3<f64>; 7]; 8]; 2],
    /// `[arm][frame k][joint j]`: angular-velocity column.
    pub rot: [[[Vector3<f64>; 7]; 8]; 2],
}

pub fn all_jacobians(s: &RobotState) -> AllJacobians {
    let mut pos = [[[Vector3::zeros(); 7]; 8]; 2];
    let mut rot = [[[Vector3::zeros(); 7]; 8]; 2];
    for a in 0..2 {
        let arm = &s.arms[a];
        for k in 0..8 {
            pos[a][k] = arm.frame_jacobian(k);
            rot[a][k] = arm.rot_jacobian(k);
        }
    }
    AllJacobians { pos, rot }
}

/// A second formulation of the same kinematics, from the URDF's joint origins (xyz, rpy) and
/// z axes. Only for tests and cross-checks: it shares no code with [`arm_fk`].
pub mod urdf {
    use super::*;

    /// (xyz, rpy) of joints 1..7, then the flange, from franka_description's panda URDF.
    pub const JOINTS: [([f64; 3], [f64; 3]); 7] = [
        ([0.0, 0.0, 0.333], [0.0, 0.0, 0.0]),
        ([0.0, 0.0, 0.0], [-H, 0.0, 0.0]),
        ([0.0, -0.316, 0.0], [H, 0.0, 0.0]),
        ([0.0825, 0.0, 0.0], [H, 0.0, 0.0]),
        ([-0.0825, 0.384, 0.0], [-H, 0.0, 0.0]),
        ([0.0, 0.0, 0.0], [H, 0.0, 0.0]),
        ([0.088, 0.0, 0.0], [H, 0.0, 0.0]),
    ];
    pub const FLANGE_XYZ: [f64; 3] = [0.0, 0.0, 0.107];
    /// TCP relative to the hand: DESIGN.md fixes the TCP at 0.2105 m past joint 7 (0.107 +
    /// 0.1035; franka_description's panda_hand_tcp says 0.1034).
    pub const HAND_TCP_Z: f64 = 0.1035;

    fn rpy(r: [f64; 3]) -> Matrix3<f64> {
        *Rotation3::from_euler_angles(r[0], r[1], r[2]).matrix()
    }

    /// TCP pose by chaining URDF transforms (base → joints → flange → hand → tcp).
    pub fn tcp(arm: Arm, q: &[f64]) -> Pose {
        let mut t = base_pose(arm);
        for (i, (xyz, r)) in JOINTS.iter().enumerate() {
            let joint = Pose {
                rot: rpy(*r),
                pos: Vector3::from(*xyz),
            };
            let turn = Pose {
                rot: *Rotation3::from_axis_angle(&Vector3::z_axis(), q[i]).matrix(),
                pos: Vector3::zeros(),
            };
            t = t.compose(&joint).compose(&turn);
        }
        let flange = Pose {
            rot: Matrix3::identity(),
            pos: Vector3::from(FLANGE_XYZ),
        };
        let hand = Pose {
            rot: rpy([0.0, 0.0, HAND_YAW_RAD]),
            pos: Vector3::zeros(),
        };
        let tcp = Pose {
            rot: Matrix3::identity(),
            pos: Vector3::new(0.0, 0.0, HAND_TCP_Z),
        };
        t.compose(&flange).compose(&hand).compose(&tcp)
    }
}
