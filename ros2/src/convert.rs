//! ROS 2 messages to the wire contract's and back. Every check that refuses a message is here;
//! a refused message is never passed on (the bridge logs it and counts it).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3 as V3};
use tactile_ipc::{N_ELECTRODES, TwistCommand};

use crate::msgs::{BioTacHand, BiotacAll, JointState, Quaternion, TfMessage, Time, Twist, Vector3};
use tactile_ipc::N_JOINTS;

/// The largest electrode count (12-bit converter).
pub const MAX_COUNT: u16 = 4095;
/// How far from 1 a quaternion's norm may be (ROS publishers normalise in floats).
pub const QUATERNION_TOLERANCE: f64 = 1e-3;

/// The electrodes of BioTac `finger` of `hand`.
///
/// # Errors
///
/// The hand has no such BioTac, or a count is above [`MAX_COUNT`].
pub fn counts_of(hand: &BioTacHand, finger: usize) -> Result<[u16; N_ELECTRODES], String> {
    let Some(bt) = hand.bt_data.get(finger) else {
        return Err(format!(
            "the hand message has {} BioTac(s), not finger {finger} (tactile.finger)",
            hand.bt_data.len()
        ));
    };
    if let Some((i, c)) = bt
        .electrode_data
        .iter()
        .enumerate()
        .find(|(_, c)| **c > MAX_COUNT)
    {
        return Err(format!(
            "electrode E{} of BioTac {finger} reads {c}, above {MAX_COUNT} (a 12-bit count)",
            i + 1
        ));
    }
    Ok(bt.electrode_data)
}

/// The electrodes of BioTac `finger` of a Shadow Hand's message.
///
/// # Errors
///
/// No such finger, not 19 electrodes, or a count outside 0..=[`MAX_COUNT`].
pub fn counts_of_all(all: &BiotacAll, finger: usize) -> Result<[u16; N_ELECTRODES], String> {
    let Some(bt) = all.tactiles.get(finger) else {
        return Err(format!(
            "a BiotacAll has 5 BioTacs, not finger {finger} (tactile.finger)"
        ));
    };
    if bt.electrodes.len() != N_ELECTRODES {
        return Err(format!(
            "BioTac {finger} has {} electrodes, not {N_ELECTRODES}",
            bt.electrodes.len()
        ));
    }
    let mut out = [0u16; N_ELECTRODES];
    for (i, (o, c)) in out.iter_mut().zip(&bt.electrodes).enumerate() {
        *o = u16::try_from(*c)
            .ok()
            .filter(|c| *c <= MAX_COUNT)
            .ok_or_else(|| {
                format!(
                    "electrode E{} of BioTac {finger} reads {c}, outside 0..={MAX_COUNT} (a \
                     12-bit count)",
                    i + 1
                )
            })?;
    }
    Ok(out)
}

/// The joint positions and velocities (up to 7, zero-filled) of `names` in `js` (empty: its
/// first 7; a message without velocities gives zeros).
///
/// # Errors
///
/// A named joint missing, lengths that differ, or a value not finite.
pub fn joints_of(
    js: &JointState,
    names: &[String],
) -> Result<([f64; N_JOINTS], [f64; N_JOINTS]), String> {
    if js.position.len() != js.name.len()
        || !(js.velocity.is_empty() || js.velocity.len() == js.name.len())
    {
        return Err(format!(
            "{} names, {} positions and {} velocities",
            js.name.len(),
            js.position.len(),
            js.velocity.len()
        ));
    }
    let index: Vec<usize> = if names.is_empty() {
        (0..js.name.len().min(N_JOINTS)).collect()
    } else {
        names
            .iter()
            .map(|n| {
                js.name
                    .iter()
                    .position(|m| m == n)
                    .ok_or_else(|| format!("no joint {n:?} in the message (joints.names)"))
            })
            .collect::<Result<_, _>>()?
    };
    let (mut q, mut qd) = ([0.0; N_JOINTS], [0.0; N_JOINTS]);
    for (k, i) in index.into_iter().enumerate().take(N_JOINTS) {
        q[k] = js.position[i];
        qd[k] = js.velocity.get(i).copied().unwrap_or(0.0);
        if !q[k].is_finite() || !qd[k].is_finite() {
            return Err(format!("joint {:?} is not finite", js.name[i]));
        }
    }
    Ok((q, qd))
}

/// The row-major rotation matrix of `q`.
///
/// # Errors
///
/// A component not finite, or a norm off 1 by more than [`QUATERNION_TOLERANCE`].
pub fn rotation_of(q: &Quaternion) -> Result<[f64; 9], String> {
    let v = [q.x, q.y, q.z, q.w];
    if v.iter().any(|c| !c.is_finite()) {
        return Err(format!("quaternion {v:?} is not finite"));
    }
    let norm = v.iter().map(|c| c * c).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(format!(
            "quaternion {v:?} has norm {norm:.4}, not 1 (within {QUATERNION_TOLERANCE})"
        ));
    }
    let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z))
        .to_rotation_matrix();
    let m = r.matrix();
    Ok(std::array::from_fn(|k| m[(k / 3, k % 3)]))
}

/// A position, refused when not finite.
///
/// # Errors
///
/// A component not finite.
pub fn position_of(p: &Vector3) -> Result<[f64; 3], String> {
    let v = [p.x, p.y, p.z];
    if v.iter().all(|c| c.is_finite()) {
        Ok(v)
    } else {
        Err(format!("position {v:?} is not finite"))
    }
}

/// A pose: position (m) and row-major rotation, both in the base frame.
pub type PoseArrays = ([f64; 3], [f64; 9]);

/// The tool frame in the base frame from a TF message: the transform whose parent is `base`
/// and child `tool` (`None`: the message has none).
pub fn tool_in_base(tf: &TfMessage, base: &str, tool: &str) -> Option<Result<PoseArrays, String>> {
    let t = tf
        .transforms
        .iter()
        .find(|t| t.header.frame_id == base && t.child_frame_id == tool)?;
    Some(
        position_of(&t.transform.translation)
            .and_then(|p| Ok((p, rotation_of(&t.transform.rotation)?))),
    )
}

/// The end-effector twist (base frame) between two poses `dt` seconds apart: the position's
/// difference over `dt` and the rotation vector of `R_now R_before^T` over `dt`.
pub fn executed_twist(before: PoseArrays, now: PoseArrays, dt: f64) -> [f64; 6] {
    if dt.is_nan() || dt <= 0.0 {
        return [0.0; 6];
    }
    let r = |m: &[f64; 9]| Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(m));
    let w = (r(&now.1) * r(&before.1).inverse()).scaled_axis() / dt;
    let v = (V3::from(now.0) - V3::from(before.0)) / dt;
    [v.x, v.y, v.z, w.x, w.y, w.z]
}

/// The arm's limits the bridge enforces on the daemon's commands (`docs/HARDWARE.md`, "What the
/// driver must enforce itself").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// m/s.
    pub linear_speed: f64,
    /// rad/s.
    pub angular_speed: f64,
    /// m/s².
    pub linear_accel: f64,
    /// rad/s².
    pub angular_accel: f64,
}

fn norm3(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// A daemon's command checked against the contract and the arm's speed limits.
///
/// # Errors
///
/// Another protocol version (`_reserved` not 0), a component not finite, or a speed over the
/// limit (the daemon never sends one; a refusal, not a pass-on, should one come).
pub fn checked(cmd: &TwistCommand, limits: &Limits) -> Result<[f64; 6], String> {
    let t = cmd.twist;
    if cmd._reserved != 0 {
        return Err(format!(
            "command {} is of another protocol version (_reserved {})",
            cmd.seq, cmd._reserved
        ));
    }
    if t.iter().any(|c| !c.is_finite()) {
        return Err(format!(
            "command {} has a twist that is not finite: {t:?}",
            cmd.seq
        ));
    }
    let (v, w) = (norm3(&t[..3]), norm3(&t[3..]));
    if v > limits.linear_speed || w > limits.angular_speed {
        return Err(format!(
            "command {} asks {v:.4} m/s and {w:.3} rad/s, over the arm's {} m/s or {} rad/s \
             (twist.max_linear_speed, twist.max_angular_speed)",
            cmd.seq, limits.linear_speed, limits.angular_speed
        ));
    }
    Ok(t)
}

/// From the twist last published, `prev`, toward `target` over `dt` seconds within the
/// acceleration limits; a stop (a zero target) at once.
pub fn ramp(prev: [f64; 6], target: [f64; 6], dt: f64, limits: &Limits) -> [f64; 6] {
    if target.iter().all(|c| *c == 0.0) {
        return target;
    }
    let mut out = target;
    for (lo, step) in [
        (0, limits.linear_accel * dt.max(0.0)),
        (3, limits.angular_accel * dt.max(0.0)),
    ] {
        let d: Vec<f64> = (lo..lo + 3).map(|i| target[i] - prev[i]).collect();
        let n = norm3(&d);
        let s = if n > step { step / n } else { 1.0 };
        for j in 0..3 {
            out[lo + j] = prev[lo + j] + d[j] * s;
        }
    }
    out
}

/// A ROS twist of a base-frame twist.
pub fn twist_of(t: [f64; 6]) -> Twist {
    Twist {
        linear: Vector3 {
            x: t[0],
            y: t[1],
            z: t[2],
        },
        angular: Vector3 {
            x: t[3],
            y: t[4],
            z: t[5],
        },
    }
}

/// ROS time now (the system clock, as ROS 2 stamps headers).
pub fn ros_now() -> Time {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    Time {
        sec: i32::try_from(d.as_secs()).unwrap_or(i32::MAX),
        nanosec: d.subsec_nanos(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{BioTacData, Header, Transform, TransformStamped};

    #[test]
    fn a_hand_gives_its_fingers_counts_and_refuses_what_is_not_a_count() {
        let mut hand = BioTacHand::default();
        assert!(counts_of(&hand, 0).expect_err("empty").contains("0 BioTac"));
        let bt = BioTacData {
            electrode_data: std::array::from_fn(|i| 2000 + i as u16),
            ..BioTacData::default()
        };
        hand.bt_data = vec![BioTacData::default(), bt.clone()];
        assert_eq!(counts_of(&hand, 1).expect("counts"), bt.electrode_data);
        hand.bt_data[1].electrode_data[4] = 5000;
        let e = counts_of(&hand, 1).expect_err("5000");
        assert!(e.contains("E5") && e.contains("5000"), "{e}");
    }

    #[test]
    fn a_shadow_hand_gives_its_fingers_counts_and_refuses_what_is_not_19_counts() {
        let mut all = BiotacAll::default();
        assert!(
            counts_of_all(&all, 1)
                .expect_err("none")
                .contains("0 electrodes")
        );
        all.tactiles[1].electrodes = (0..19).map(|i| 2000 + i).collect();
        let c = counts_of_all(&all, 1).expect("counts");
        assert_eq!(c[18], 2018);
        assert!(counts_of_all(&all, 5).is_err());
        all.tactiles[1].electrodes[2] = -3;
        let e = counts_of_all(&all, 1).expect_err("negative");
        assert!(e.contains("E3") && e.contains("-3"), "{e}");
        all.tactiles[1].electrodes.push(1);
        assert!(
            counts_of_all(&all, 1)
                .expect_err("20")
                .contains("20 electrodes")
        );
    }

    #[test]
    fn joints_are_taken_by_name_and_bad_ones_refused() {
        let js = JointState {
            name: vec!["a".into(), "b".into(), "c".into()],
            position: vec![0.1, 0.2, 0.3],
            velocity: vec![1.0, 2.0, 3.0],
            ..JointState::default()
        };
        let (q, qd) = joints_of(&js, &["c".into(), "a".into()]).expect("by name");
        assert_eq!((q[0], q[1], q[2], qd[0]), (0.3, 0.1, 0.0, 3.0));
        let (q, _) = joints_of(&js, &[]).expect("in order");
        assert_eq!(&q[..3], &[0.1, 0.2, 0.3]);
        assert!(
            joints_of(&js, &["d".into()])
                .expect_err("missing")
                .contains("\"d\"")
        );
        let mut bad = js.clone();
        bad.position.pop();
        assert!(joints_of(&bad, &[]).is_err());
        let mut nan = js;
        nan.velocity[1] = f64::NAN;
        assert!(joints_of(&nan, &[]).is_err());
    }

    #[test]
    fn quaternions_become_rotations_and_bad_ones_are_refused() {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        // 90 degrees about z.
        let r = rotation_of(&Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: s,
        })
        .expect("rotation");
        let expected = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        assert!(
            r.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-12),
            "{r:?}"
        );
        assert!(
            rotation_of(&Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 2.0
            })
            .is_err()
        );
        assert!(
            rotation_of(&Quaternion {
                x: f64::NAN,
                y: 0.0,
                z: 0.0,
                w: 1.0
            })
            .is_err()
        );
    }

    #[test]
    fn commands_over_the_arms_limits_or_of_another_version_are_refused_and_steps_ramped() {
        let limits = Limits {
            linear_speed: 0.05,
            angular_speed: 1.0,
            linear_accel: 2.0,
            angular_accel: 50.0,
        };
        let mut cmd = TwistCommand {
            seq: 7,
            timestamp_ns: 0,
            sample_seq: 0,
            sample_timestamp_ns: 0,
            twist: [0.03, 0.0, 0.0, 0.0, 0.0, 0.5],
            state: 1,
            _reserved: 0,
        };
        assert_eq!(checked(&cmd, &limits), Ok(cmd.twist));
        cmd.twist[1] = 0.04; // 0.05 m/s exactly
        assert!(checked(&cmd, &limits).is_ok());
        cmd.twist[1] = 0.041;
        let e = checked(&cmd, &limits).expect_err("fast");
        assert!(e.contains("max_linear_speed"), "{e}");
        cmd.twist = [0.0, 0.0, 0.0, 0.0, 1.5, 0.0];
        assert!(checked(&cmd, &limits).is_err());
        cmd.twist = [0.0; 6];
        cmd._reserved = 1;
        assert!(checked(&cmd, &limits).expect_err("v2").contains("protocol"));
        cmd._reserved = 0;
        cmd.twist[0] = f64::NAN;
        assert!(checked(&cmd, &limits).is_err());
        // A step of 0.05 m/s in 10 ms is ramped to 0.02; a stop is not ramped.
        let r = ramp([0.0; 6], [0.05, 0.0, 0.0, 0.0, 0.0, 0.0], 0.01, &limits);
        assert!((r[0] - 0.02).abs() < 1e-12, "{r:?}");
        assert_eq!(ramp(r, [0.0; 6], 0.01, &limits), [0.0; 6]);
        let small = [0.001, 0.0, 0.0, 0.0, 0.0, 0.1];
        assert_eq!(ramp([0.0; 6], small, 0.01, &limits), small);
    }

    #[test]
    fn the_tool_transform_is_found_by_its_frames_and_differences_give_the_twist() {
        let tf = TfMessage {
            transforms: vec![TransformStamped {
                header: Header {
                    frame_id: "base_link".into(),
                    ..Header::default()
                },
                child_frame_id: "tool0".into(),
                transform: Transform {
                    translation: Vector3 {
                        x: 0.5,
                        y: 0.0,
                        z: 0.3,
                    },
                    rotation: Quaternion::default(),
                },
            }],
        };
        let (p, r) = tool_in_base(&tf, "base_link", "tool0")
            .expect("found")
            .expect("valid");
        assert_eq!(p, [0.5, 0.0, 0.3]);
        assert!(tool_in_base(&tf, "base_link", "other").is_none());
        // 1 mm along x and 0.01 rad about z in 10 ms.
        let rz = Rotation3::from_axis_angle(&V3::z_axis(), 0.01);
        let m = rz.matrix();
        let r2: [f64; 9] = std::array::from_fn(|k| m[(k / 3, k % 3)]);
        let t = executed_twist((p, r), ([0.501, 0.0, 0.3], r2), 0.01);
        let expected = [0.1, 0.0, 0.0, 0.0, 0.0, 1.0];
        assert!(
            t.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-9),
            "{t:?}"
        );
    }
}
