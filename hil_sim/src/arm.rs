//! The Barrett WAM 7-DoF arm: forward kinematics from its DH table, the geometric Jacobian, joint
//! limits, damped-least-squares twist tracking and a numerical inverse kinematics for placing the
//! finger.
//!
//! The DH table is `../shared/data/wam7_dh.txt` (Barrett manual D1001, Table 5, standard
//! convention `A_i = Rot_z(q_i) Trans_z(d_i) Trans_x(a_i) Rot_x(alpha_i)`); the base frame sits on
//! the mounting surface, 0.346 m below the shoulder; the tool transform mounts the finger so that
//! its x axis (toward the fingertip) is the flange's z axis and its pad (`-z`) faces the flange's
//! `+x`, 65 mm out from the flange (the BioTac's mount plus its body behind the finger origin).

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

/// Joint vector.
pub type Joints = SVector<f64, 7>;
/// 6x7 Jacobian: rows `[v; w]` of the finger frame's origin, in the base frame.
pub type Jacobian = SMatrix<f64, 6, 7>;
/// Twist `[v; w]` (m/s, rad/s).
pub type Twist = SVector<f64, 6>;

/// One row of the DH table.
#[derive(Debug, Clone, Copy)]
struct Dh {
    a: f64,
    alpha: f64,
    d: f64,
}

/// Rows of Table 5 (a, alpha, d); theta is the joint position.
const DH: [Dh; 7] = [
    Dh {
        a: 0.0,
        alpha: -FRAC_PI_2,
        d: 0.0,
    },
    Dh {
        a: 0.0,
        alpha: FRAC_PI_2,
        d: 0.0,
    },
    Dh {
        a: 0.045,
        alpha: -FRAC_PI_2,
        d: 0.55,
    },
    Dh {
        a: -0.045,
        alpha: FRAC_PI_2,
        d: 0.0,
    },
    Dh {
        a: 0.0,
        alpha: -FRAC_PI_2,
        d: 0.30,
    },
    Dh {
        a: 0.0,
        alpha: FRAC_PI_2,
        d: 0.0,
    },
    Dh {
        a: 0.0,
        alpha: 0.0,
        d: 0.06,
    },
];

/// Height of the shoulder (J1/J2 intersection) above the mounting surface (m).
pub const BASE_HEIGHT: f64 = 0.346;
/// Distance from the flange to the finger frame's origin along the flange z axis (m).
pub const TOOL_OFFSET: f64 = 0.065;
/// Joint limits (rad), Table 6 of the manual: `(lower, upper)`.
pub const JOINT_LIMITS: [(f64, f64); 7] = [
    (-2.60, 2.60),
    (-2.00, 2.00),
    (-2.80, 2.80),
    (-0.90, 3.10),
    (-4.76, 1.24),
    (-1.60, 1.60),
    (-3.00, 3.00),
];
/// Largest joint speed the simulated arm moves at (rad/s); faster requests are scaled down.
pub const MAX_JOINT_SPEED: f64 = 2.0;

/// Homogeneous transform of one DH row at joint position `q`.
fn dh_transform(row: &Dh, q: f64) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), row.alpha);
    // Rot_z(q) Trans_z(d) Trans_x(a) Rot_x(alpha): translation (a cos q, a sin q, d), rotation Rz Rx.
    let t = Translation3::new(row.a * q.cos(), row.a * q.sin(), row.d);
    Isometry3::from_parts(t, rz * rx)
}

/// The tool transform: flange to finger frame.
pub fn tool_transform() -> Isometry3<f64> {
    // The finger axes in flange coordinates are x_f = z_7, y_f = y_7, z_f = -x_7: the matrix
    // [[0, 0, -1], [0, 1, 0], [1, 0, 0]], a rotation of -90 degrees about the flange's y axis.
    let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -FRAC_PI_2);
    Isometry3::from_parts(Translation3::new(0.0, 0.0, TOOL_OFFSET), rot)
}

/// The frames of the chain: `frames[0]` is the shoulder frame (base frame raised by
/// [`BASE_HEIGHT`]), `frames[i]` is after joint `i`, `frames[8]` is the finger frame.
pub fn frames(q: &Joints) -> [Isometry3<f64>; 9] {
    let mut out = [Isometry3::identity(); 9];
    out[0] = Isometry3::translation(0.0, 0.0, BASE_HEIGHT);
    for i in 0..7 {
        out[i + 1] = out[i] * dh_transform(&DH[i], q[i]);
    }
    out[8] = out[7] * tool_transform();
    out
}

/// Pose of the finger frame in the base frame.
pub fn forward(q: &Joints) -> Isometry3<f64> {
    frames(q)[8]
}

/// Geometric Jacobian of the finger frame's origin in the base frame, with its pose.
pub fn jacobian(q: &Joints) -> (Jacobian, Isometry3<f64>) {
    let f = frames(q);
    let pe = f[8].translation.vector;
    let mut j = Jacobian::zeros();
    for (i, frame) in f.iter().take(7).enumerate() {
        // Joint i + 1 turns about the z axis of the frame before it.
        let z = frame.rotation * Vector3::z();
        let o = frame.translation.vector;
        let v = z.cross(&(pe - o));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    (j, f[8])
}

/// Damped least squares: `q_dot = J^T (J J^T + lambda^2 I)^-1 xi`.
pub fn dls(j: &Jacobian, xi: &Twist, damping: f64) -> Joints {
    let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * (damping * damping);
    // J J^T + lambda^2 I is symmetric positive definite for lambda > 0.
    match jjt.cholesky() {
        Some(c) => j.transpose() * c.solve(xi),
        None => Joints::zeros(),
    }
}

/// Pose error `[p_goal - p; rotation vector of R_goal R^T]` in the base frame.
pub fn pose_error(goal: &Isometry3<f64>, current: &Isometry3<f64>) -> Twist {
    let dp = goal.translation.vector - current.translation.vector;
    let dr = (goal.rotation * current.rotation.inverse()).scaled_axis();
    Twist::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Whether `q` is within the joint limits.
pub fn within_limits(q: &Joints) -> bool {
    q.iter()
        .zip(JOINT_LIMITS.iter())
        .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi)
}

/// Why the inverse kinematics found no solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "pose unreachable: after {iterations} iterations the finger is still {position_error_m:.4} m \
     and {rotation_error_rad:.4} rad from it (joint limits or workspace); choose a pose nearer the \
     arm's workspace"
)]
pub struct Unreachable {
    /// Iterations run.
    pub iterations: u32,
    /// Remaining position error (m).
    pub position_error_m: f64,
    /// Remaining rotation error (rad).
    pub rotation_error_rad: f64,
}

/// The arm: joint positions, their last velocities, and the tracking settings.
#[derive(Debug, Clone)]
pub struct Arm {
    q: Joints,
    q_dot: Joints,
    damping: f64,
    /// Steps at which a joint hit a limit (counted).
    pub limit_hits: u64,
}

impl Arm {
    /// An arm at `q` (clamped into the limits).
    pub fn new(q: Joints, damping: f64) -> Self {
        Self {
            q: clamp_to_limits(q),
            q_dot: Joints::zeros(),
            damping,
            limit_hits: 0,
        }
    }

    /// Joint positions.
    pub fn joints(&self) -> &Joints {
        &self.q
    }

    /// Joint velocities of the last step.
    pub fn joint_velocities(&self) -> &Joints {
        &self.q_dot
    }

    /// Pose of the finger frame.
    pub fn pose(&self) -> Isometry3<f64> {
        forward(&self.q)
    }

    /// Set the joints directly (placement); clamped into the limits, velocities zeroed.
    pub fn set_joints(&mut self, q: Joints) {
        self.q = clamp_to_limits(q);
        self.q_dot = Joints::zeros();
    }

    /// Track the base-frame twist `xi` for `dt` seconds by damped least squares on the geometric
    /// Jacobian, with joint speed and position limits; returns the twist actually executed
    /// (`J q_dot` after the limits).
    pub fn track(&mut self, xi: &Twist, dt: f64) -> Twist {
        let (j, _) = jacobian(&self.q);
        let mut q_dot = dls(&j, xi, self.damping);
        let fastest = q_dot.amax();
        if fastest > MAX_JOINT_SPEED {
            q_dot *= MAX_JOINT_SPEED / fastest;
        }
        let mut hit = false;
        for i in 0..7 {
            let next = self.q[i] + q_dot[i] * dt;
            let (lo, hi) = JOINT_LIMITS[i];
            if next < lo || next > hi {
                hit = true;
                let clamped = next.clamp(lo, hi);
                q_dot[i] = (clamped - self.q[i]) / dt;
            }
        }
        if hit {
            self.limit_hits += 1;
        }
        self.q += q_dot * dt;
        self.q_dot = q_dot;
        j * q_dot
    }

    /// Find joints that put the finger at `goal`, starting from the current joints, by damped
    /// least squares on the pose error, within the joint limits. The arm is not moved.
    pub fn solve(&self, goal: &Isometry3<f64>) -> Result<Joints, Unreachable> {
        inverse_kinematics(&self.q, goal)
    }
}

/// Numerical inverse kinematics from `seed` (see [`Arm::solve`]).
pub fn inverse_kinematics(seed: &Joints, goal: &Isometry3<f64>) -> Result<Joints, Unreachable> {
    const ITERATIONS: u32 = 400;
    let mut q = clamp_to_limits(*seed);
    let mut err = Twist::zeros();
    for _ in 0..ITERATIONS {
        let (j, pose) = jacobian(&q);
        err = pose_error(goal, &pose);
        let (ep, er) = split_norms(&err);
        if ep < 1e-7 && er < 1e-6 {
            return Ok(q);
        }
        // Limit the step so the linearisation holds.
        let scale = (0.05 / ep.max(1e-12)).min(0.3 / er.max(1e-12)).min(1.0);
        let dq = dls(&j, &(err * scale), 1e-3);
        q = clamp_to_limits(q + dq);
    }
    let (ep, er) = split_norms(&err);
    if ep < 1e-5 && er < 1e-4 {
        return Ok(q);
    }
    Err(Unreachable {
        iterations: ITERATIONS,
        position_error_m: ep,
        rotation_error_rad: er,
    })
}

fn split_norms(e: &Twist) -> (f64, f64) {
    (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm())
}

fn clamp_to_limits(mut q: Joints) -> Joints {
    for i in 0..7 {
        let (lo, hi) = JOINT_LIMITS[i];
        q[i] = if q[i].is_finite() {
            q[i].clamp(lo, hi)
        } else {
            0.0_f64.clamp(lo, hi)
        };
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn q(v: [f64; 7]) -> Joints {
        Joints::from_column_slice(&v)
    }

    #[test]
    fn the_tool_maps_finger_axes_onto_the_flange() {
        let r = tool_transform().rotation;
        assert!((r * Vector3::x() - Vector3::z()).norm() < 1e-12);
        assert!((r * Vector3::y() - Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::z() + Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn the_dh_table_matches_the_published_file() {
        let text = include_str!("../data/wam7_dh.txt");
        let rows: Vec<Vec<String>> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.starts_with('#') && !l.is_empty())
            .map(|l| l.split_whitespace().map(str::to_owned).collect())
            .collect();
        let angle = |s: &str| match s {
            "-pi/2" => -FRAC_PI_2,
            "+pi/2" => FRAC_PI_2,
            "0" => 0.0,
            other => panic!("angle {other}"),
        };
        let dh_rows: Vec<_> = rows
            .iter()
            .filter(|r| r.len() >= 5 && r[4].starts_with('q'))
            .collect();
        assert_eq!(dh_rows.len(), 7);
        for (i, r) in dh_rows.iter().enumerate() {
            assert_eq!(r[1].parse::<f64>().expect("a"), DH[i].a, "a{}", i + 1);
            assert_eq!(angle(&r[2]), DH[i].alpha, "alpha{}", i + 1);
            assert_eq!(r[3].parse::<f64>().expect("d"), DH[i].d, "d{}", i + 1);
        }
        let limit_rows: Vec<_> = rows
            .iter()
            .filter(|r| r.len() == 5 && r[2].starts_with('('))
            .collect();
        assert_eq!(limit_rows.len(), 7);
        for (i, r) in limit_rows.iter().enumerate() {
            assert_eq!(r[1].parse::<f64>().expect("lo"), JOINT_LIMITS[i].0);
            assert_eq!(
                r[3].trim_start_matches('+').parse::<f64>().expect("hi"),
                JOINT_LIMITS[i].1
            );
        }
    }

    #[test]
    fn zero_pose_is_the_arm_straight_up() {
        // At q = 0 the WAM points straight up: shoulder 0.346, upper arm 0.55, forearm 0.30,
        // flange 0.06, then the tool offset; J3/J4 offsets of +0.045 and -0.045 cancel.
        let f = forward(&Joints::zeros());
        let p = f.translation.vector;
        let z = BASE_HEIGHT + 0.55 + 0.30 + 0.06 + TOOL_OFFSET;
        assert!((p - Vector3::new(0.0, 0.0, z)).norm() < 1e-12, "{p}");
        // Finger x along the flange z (up).
        let x = f.rotation * Vector3::x();
        assert!((x - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn elbow_at_ninety_degrees_matches_the_table() {
        // q4 = pi/2: the forearm (d5 = 0.30 along the new z) turns; computed by hand from the table:
        // frame 3 origin at (0.045, 0, 0.346 + 0.55); joint 4 with a4 = -0.045, alpha4 = +pi/2.
        let f = frames(&q([0.0, 0.0, 0.0, FRAC_PI_2, 0.0, 0.0, 0.0]));
        let p3 = f[3].translation.vector;
        assert!(
            (p3 - Vector3::new(0.045, 0.0, BASE_HEIGHT + 0.55)).norm() < 1e-12,
            "{p3}"
        );
        // After joint 4 (rotated pi/2 about z3 = world -y... computed by the chain itself):
        let p4 = f[4].translation.vector;
        // a4 cos(q4) along x3, a4 sin(q4) along y3: x3 = world x, y3 = world -z? Check only the
        // distance, which is independent of the frame's orientation: |p4 - p3| = |a4|.
        assert!(((p4 - p3).norm() - 0.045).abs() < 1e-12);
        // Forearm length: from frame 4 to frame 5 is d5 = 0.30 along z4.
        let p5 = f[5].translation.vector;
        assert!(((p5 - p4).norm() - 0.30).abs() < 1e-12);
        // With the elbow at 90 deg the forearm is horizontal.
        assert!(
            (p5.z - p4.z).abs() < 1e-12,
            "forearm not horizontal: {p4} {p5}"
        );
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let qs = [
            q([0.1, 0.6, -0.2, 1.6, 0.3, -0.6, 0.2]),
            q([-0.7, -0.4, 0.9, 2.2, -1.0, 0.8, -1.5]),
        ];
        for q0 in qs {
            let (j, pose) = jacobian(&q0);
            let h = 1e-6;
            for i in 0..7 {
                let mut qp = q0;
                qp[i] += h;
                let mut qm = q0;
                qm[i] -= h;
                let (pp, pm) = (forward(&qp), forward(&qm));
                let v = (pp.translation.vector - pm.translation.vector) / (2.0 * h);
                let w = (pp.rotation * pm.rotation.inverse()).scaled_axis() / (2.0 * h);
                let col = j.column(i);
                for k in 0..3 {
                    assert!(
                        (col[k] - v[k]).abs() < 1e-7,
                        "J[{k},{i}] {} vs {}",
                        col[k],
                        v[k]
                    );
                    assert!((col[k + 3] - w[k]).abs() < 1e-7);
                }
            }
            let _ = pose;
        }
    }

    #[test]
    fn ik_reaches_a_pose_over_the_handle_and_respects_limits() {
        // Finger horizontal along base x, pad down, on a handle at x = 0.75, z = 0.53 (the default).
        let goal = Isometry3::from_parts(
            Translation3::new(0.756, 0.0, 0.549),
            UnitQuaternion::identity(),
        );
        let seed = q([0.0, 0.6, 0.0, 1.6, 0.0, -0.6, 0.0]);
        let sol = inverse_kinematics(&seed, &goal).expect("reachable");
        assert!(within_limits(&sol));
        let e = pose_error(&goal, &forward(&sol));
        assert!(e.norm() < 1e-5, "{e}");
    }

    #[test]
    fn unreachable_pose_is_an_error() {
        let goal =
            Isometry3::from_parts(Translation3::new(2.0, 0.0, 0.3), UnitQuaternion::identity());
        let err = inverse_kinematics(&Joints::zeros(), &goal).unwrap_err();
        assert!(err.position_error_m > 0.5, "{err}");
        assert!(err.to_string().contains("unreachable"));
    }

    #[test]
    fn twist_tracking_error_is_small_and_limits_hold() {
        let goal = Isometry3::from_parts(
            Translation3::new(0.756, 0.0, 0.57),
            UnitQuaternion::identity(),
        );
        let q0 = inverse_kinematics(&q([0.0, 0.6, 0.0, 1.6, 0.0, -0.6, 0.0]), &goal).expect("ik");
        let mut arm = Arm::new(q0, 0.01);
        let dt = 1.0 / 300.0;
        // 2 s of a combined twist: 2 cm/s along x, 0.3 rad/s about the finger axis.
        let xi = Twist::new(0.02, 0.0, 0.0, 0.3, 0.0, 0.0);
        let mut worst = 0.0_f64;
        for _ in 0..600 {
            let done = arm.track(&xi, dt);
            worst = worst.max((done - xi).norm());
            assert!(within_limits(arm.joints()));
        }
        assert!(worst < 1e-3, "twist tracking error {worst}");
        // Drive joint 6 into its limit: the arm stops there, and the hit is counted.
        let mut arm = Arm::new(q([0.0, 0.6, 0.0, 1.6, 0.0, 1.55, 0.0]), 0.01);
        let (j, _) = jacobian(arm.joints());
        let push = j.column(5).into_owned() * 1.0;
        for _ in 0..300 {
            arm.track(&push, dt);
            assert!(within_limits(arm.joints()));
        }
        assert!(arm.limit_hits > 0);
        let _ = Point3::<f64>::origin();
    }
}
