//! φ(q) ∈ R^18: three points on each end-effector (DESIGN.md §8), the input of the energy
//! network ψ, and its Jacobian ∂φ/∂q (18 × 14).
//!
//! Per arm (left first): the TCP, a point 0.1 m back along the approach axis (TCP z), and a
//! point 0.05 m along the finger axis (TCP y).

use nalgebra::{SMatrix, SVector, Vector3};

use crate::kinematics::{Arm, DOF, RobotState};

pub const N_FEATURES: usize = 18;
/// The three points in the TCP frame.
pub const POINTS_TCP: [[f64; 3]; 3] = [[0.0, 0.0, 0.0], [0.0, 0.0, -0.1], [0.0, 0.05, 0.0]];

pub type Phi = SVector<f64, N_FEATURES>;
pub type PhiJacobian = SMatrix<f64, N_FEATURES, DOF>;

/// φ(q) and ∂φ/∂q from a computed kinematic state.
pub fn phi(robot: &RobotState) -> (Phi, PhiJacobian) {
    let mut f = Phi::zeros();
    let mut j = PhiJacobian::zeros();
    for arm in Arm::BOTH {
        let st = robot.arm(arm);
        for (k, p_local) in POINTS_TCP.iter().enumerate() {
            let p = st.tcp().transform(&Vector3::from(*p_local));
            let row = arm as usize * 9 + k * 3;
            f.fixed_rows_mut::<3>(row).copy_from(&p);
            for (c, col) in st.point_jacobian(7, &p).iter().enumerate() {
                j.fixed_view_mut::<3, 1>(row, arm.offset() + c)
                    .copy_from(col);
            }
        }
    }
    (f, j)
}
