//! The scene of DESIGN.md §4 in world coordinates: table, goal button, stick.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::kinematics::{Arm, Pose, RobotState};

/// Table top extent (world frame, origin at the top's centre) and thickness.
pub const TABLE_X_M: [f64; 2] = [-1.15, 1.15];
pub const TABLE_Y_M: [f64; 2] = [-0.9, 0.9];
pub const TABLE_THICKNESS_M: f64 = 0.1;
pub const FLOOR_Z_M: f64 = -0.6;
pub const BUTTON_RADIUS_M: f64 = 0.03;
/// The goal is the top of the button: this far above the table.
pub const GOAL_HEIGHT_M: f64 = 0.02;
pub const STICK_RADIUS_M: f64 = 0.015;
/// Length of each stick end's mask region.
pub const STICK_END_M: f64 = 0.05;

/// One scene's parameters (the 6-D sample of the `scenes` stage).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    pub goal_xy_m: [f64; 2],
    pub stick_xy_m: [f64; 2],
    pub stick_yaw_rad: f64,
    pub stick_length_m: f64,
    pub stick_radius_m: f64,
}

impl Scene {
    pub fn new(
        goal_xy_m: [f64; 2],
        stick_xy_m: [f64; 2],
        stick_yaw_rad: f64,
        stick_length_m: f64,
    ) -> Self {
        Self {
            goal_xy_m,
            stick_xy_m,
            stick_yaw_rad,
            stick_length_m,
            stick_radius_m: STICK_RADIUS_M,
        }
    }

    /// The goal point (top of the button).
    pub fn goal(&self) -> Vector3<f64> {
        Vector3::new(self.goal_xy_m[0], self.goal_xy_m[1], GOAL_HEIGHT_M)
    }

    /// The button as a (degenerate) capsule axis from the table to the goal height.
    pub fn goal_button_axis(&self) -> (Vector3<f64>, Vector3<f64>) {
        let g = self.goal();
        (Vector3::new(g.x, g.y, 0.0), g)
    }

    /// The stick lying where the scene put it.
    pub fn stick_resting(&self) -> StickPose {
        StickPose::Resting {
            xy_m: self.stick_xy_m,
            yaw_rad: self.stick_yaw_rad,
        }
    }
}

/// Where the stick is: lying on the table, or held by an arm with attachment g = (s, φ):
/// the TCP sits at signed distance `s` from the stick's centre along its axis (towards end 1),
/// the stick's axis runs along the TCP's x axis (across the fingers' closing direction y),
/// and φ is the stick's roll about its own axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StickPose {
    Resting { xy_m: [f64; 2], yaw_rad: f64 },
    Held { arm: Arm, s_m: f64, roll_rad: f64 },
}

impl StickPose {
    pub fn held_by(&self) -> Option<Arm> {
        match self {
            StickPose::Held { arm, .. } => Some(*arm),
            StickPose::Resting { .. } => None,
        }
    }

    /// `world_from_stick`: origin at the centre, x towards end 1.
    pub fn pose(&self, robot: &RobotState, radius_m: f64) -> Pose {
        match *self {
            StickPose::Resting { xy_m, yaw_rad } => Pose {
                rot: *Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad).matrix(),
                pos: Vector3::new(xy_m[0], xy_m[1], radius_m),
            },
            StickPose::Held { arm, s_m, roll_rad } => {
                let tcp = robot.arm(arm).tcp();
                let (s, c) = roll_rad.sin_cos();
                let roll = Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c);
                Pose {
                    rot: tcp.rot * roll,
                    pos: tcp.pos - tcp.rot.column(0) * s_m,
                }
            }
        }
    }

    /// End 1 and end 2 (the axis end points), world frame.
    pub fn ends(&self, robot: &RobotState, scene: &Scene) -> (Vector3<f64>, Vector3<f64>) {
        let p = self.pose(robot, scene.stick_radius_m);
        let half = p.rot.column(0) * (0.5 * scene.stick_length_m);
        (p.pos + half, p.pos - half)
    }
}
