//! Twists between the end-effector (finger) frame and the robot base frame.
//!
//! With `R_e` the orientation of the end effector in the base frame, a twist `[v; w]` expressed in
//! the end-effector frame is `x_dot_b = blockdiag(R_e, R_e) x_dot_e` in the base frame, and back
//! `x_dot_e = blockdiag(R_e^T, R_e^T) x_dot_b` (the paper's action conversion, after Siciliano).
//! Both halves rotate alike: the twist is of the end-effector point, not moved to another point.

use nalgebra::{Matrix3, Vector3};

use crate::Action;

/// End-effector twist to base twist: `blockdiag(R_e, R_e) x_dot_e`.
#[inline]
pub fn ee_to_base(r_e: &Matrix3<f64>, twist_ee: &Action) -> Action {
    rotate(r_e, twist_ee)
}

/// Base twist to end-effector twist: `blockdiag(R_e^T, R_e^T) x_dot_b`.
#[inline]
pub fn base_to_ee(r_e: &Matrix3<f64>, twist_base: &Action) -> Action {
    rotate(&r_e.transpose(), twist_base)
}

#[inline]
fn rotate(r: &Matrix3<f64>, t: &Action) -> Action {
    let v = r * Vector3::new(t[0], t[1], t[2]);
    let w = r * Vector3::new(t[3], t[4], t[5]);
    Action::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// How far `r` is from a rotation: `max(max_ij |R^T R - I|_ij, |det R - 1|)`; `inf` if not finite.
///
/// A driver's `R_e` passes through floating point and a wire; the daemon refuses one whose error
/// exceeds a tolerance rather than rotating commands by a matrix that is not a rotation.
pub fn rotation_error(r: &Matrix3<f64>) -> f64 {
    if !r.iter().all(|v| v.is_finite()) {
        return f64::INFINITY;
    }
    let ortho = (r.transpose() * r - Matrix3::identity()).amax();
    ortho.max((r.determinant() - 1.0).abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn twist_conversion_round_trips(
            roll in -3.2f64..3.2, pitch in -1.5f64..1.5, yaw in -3.2f64..3.2,
            t in proptest::array::uniform6(-2.0f64..2.0),
        ) {
            let r = Rotation3::from_euler_angles(roll, pitch, yaw).into_inner();
            let t = Action::from_column_slice(&t);
            let back = base_to_ee(&r, &ee_to_base(&r, &t));
            prop_assert!((back - t).amax() < 1e-12);
            // Rotation preserves the norm of each half.
            let b = ee_to_base(&r, &t);
            prop_assert!((b.fixed_rows::<3>(0).norm() - t.fixed_rows::<3>(0).norm()).abs() < 1e-12);
            prop_assert!((b.fixed_rows::<3>(3).norm() - t.fixed_rows::<3>(3).norm()).abs() < 1e-12);
            prop_assert!(rotation_error(&r) < 1e-12);
        }
    }

    #[test]
    fn a_known_rotation() {
        // End effector turned 90 degrees about base z: its x axis is the base y axis.
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2)
            .into_inner();
        let t = Action::new(1.0, 0.0, 0.0, 0.0, 0.0, 2.0);
        let b = ee_to_base(&r, &t);
        assert!((b - Action::new(0.0, 1.0, 0.0, 0.0, 0.0, 2.0)).amax() < 1e-12);
    }

    #[test]
    fn non_rotations_are_detected() {
        assert!(rotation_error(&(Matrix3::identity() * 1.1)) > 0.1);
        let mut m = Matrix3::identity();
        m[(0, 0)] = -1.0; // a reflection is orthonormal but not a rotation
        assert!(rotation_error(&m) > 1.0);
        m[(0, 0)] = f64::NAN;
        assert_eq!(rotation_error(&m), f64::INFINITY);
    }
}
