//! The simulated world on one clock: the arm carrying the skin, the handle, the sensor.
//!
//! Time advances in robot ticks (300 Hz by default); every `robot_rate / tactile_rate` ticks the
//! sensor is read. The world knows nothing of services or files: [`crate::demo`] and
//! [`crate::serve`] drive it and pass the time stamps in, so the same world runs faster than real
//! time, in lockstep, or on a real-time clock.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use tactile_config::SimConfig;
use tactile_ipc::{GroundTruth, N_ELECTRODES, RobotState, TactileSample};

use crate::arm::{Arm, Joints, Twist, Unreachable};
use crate::contact::{Contact, ContactSolver, Handle};
use crate::sensor::Sensor;
use crate::skin::{LocationError, SKIN_THICKNESS, Skin};

/// Why the world refused a request.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The arm cannot reach the pose.
    #[error(transparent)]
    Unreachable(#[from] Unreachable),
    /// No such place on the skin.
    #[error(transparent)]
    Location(#[from] LocationError),
    /// The sensor description file of `skin.sensor` is refused.
    #[error("{0}")]
    Sensor(String),
    /// The pose would put the handle through the skin into the rigid core.
    #[error(
        "the handle would be inside the finger {context}: penetration {penetration_mm:.2} mm is \
         deeper than the {skin_mm:.1} mm skin; move the handle or the finger apart"
    )]
    HandleInsideFinger {
        /// Where.
        context: &'static str,
        /// How deep (mm).
        penetration_mm: f64,
        /// Skin thickness (mm).
        skin_mm: f64,
    },
    /// A force the skin cannot carry, or not positive.
    #[error(
        "force {force} N is outside what the {geometry} skin carries at this location \
         (0 < force <= {max:.2} N before the handle reaches the core); ask for less"
    )]
    Force {
        /// Requested (N).
        force: f64,
        /// Largest (N).
        max: f64,
        /// Geometry name.
        geometry: String,
    },
    /// A pose with NaN, infinity, or a matrix that is not a rotation.
    #[error(
        "{what} is not a valid pose ({why}); send a finite position and an orthonormal rotation"
    )]
    BadPose {
        /// Which input.
        what: &'static str,
        /// Why.
        why: String,
    },
}

/// The world.
#[derive(Debug, Clone)]
pub struct World {
    cfg: SimConfig,
    skin: Skin,
    sensor: Sensor,
    solver: ContactSolver,
    probe: ContactSolver,
    handle: Handle,
    arm: Arm,
    tick: u64,
    ticks_per_sample: u64,
    tactile_seq: u64,
    robot_seq: u64,
    executed: Twist,
    contact: Contact,
    /// Robot ticks whose motion was stopped because it would have pushed the handle into the core.
    pub blocked_steps: u64,
}

impl World {
    /// A world from a validated configuration, the arm at its initial joints.
    pub fn new(cfg: &SimConfig) -> Result<Self, SimError> {
        let skin = Skin::from_config(cfg).map_err(SimError::Sensor)?;
        let sensor = Sensor::new(&skin, &cfg.skin, cfg.sim.seed);
        let solver = ContactSolver::new(&skin);
        let probe = solver.clone();
        let handle = Handle::from_config(&cfg.handle);
        let arm = Arm::new(Joints::from(cfg.arm.initial_joints), cfg.arm.dls_damping);
        let ticks_per_sample =
            u64::from((cfg.sim.robot_rate_hz / cfg.sim.tactile_rate_hz.max(1)).max(1));
        let mut world = Self {
            cfg: cfg.clone(),
            skin,
            sensor,
            solver,
            probe,
            handle,
            arm,
            tick: 0,
            ticks_per_sample,
            tactile_seq: 0,
            robot_seq: 0,
            executed: Twist::zeros(),
            contact: Contact::none(),
            blocked_steps: 0,
        };
        let pose = world.arm.pose();
        let c = world.probe.compute(&world.skin, &pose, &world.handle);
        if c.penetration > SKIN_THICKNESS {
            return Err(SimError::HandleInsideFinger {
                context: "at the initial joints (handle.position, arm.initial_joints)",
                penetration_mm: c.penetration * 1e3,
                skin_mm: SKIN_THICKNESS * 1e3,
            });
        }
        world.contact = c;
        Ok(world)
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The skin.
    pub fn skin(&self) -> &Skin {
        &self.skin
    }

    /// The sensor.
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// The handle.
    pub fn handle(&self) -> &Handle {
        &self.handle
    }

    /// The arm.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// Robot ticks since start.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Robot ticks per tactile sample.
    pub fn ticks_per_sample(&self) -> u64 {
        self.ticks_per_sample
    }

    /// Robot control period (s).
    pub fn robot_dt(&self) -> f64 {
        1.0 / f64::from(self.cfg.sim.robot_rate_hz)
    }

    /// Simulated time of tick `k` (ns).
    pub fn time_of_tick(&self, k: u64) -> u64 {
        (u128::from(k) * 1_000_000_000 / u128::from(self.cfg.sim.robot_rate_hz)) as u64
    }

    /// Simulated time now (ns).
    pub fn time_ns(&self) -> u64 {
        self.time_of_tick(self.tick)
    }

    /// Whether the current tick reads the sensor.
    pub fn is_sample_tick(&self) -> bool {
        self.tick.is_multiple_of(self.ticks_per_sample)
    }

    /// Tactile samples taken.
    pub fn tactile_samples(&self) -> u64 {
        self.tactile_seq
    }

    /// The contact at the last sample (or placement).
    pub fn contact(&self) -> &Contact {
        &self.contact
    }

    /// Finger pose now.
    pub fn pose(&self) -> Isometry3<f64> {
        self.arm.pose()
    }

    /// Track the base-frame twist `xi` for one robot period and advance the clock; returns the
    /// twist executed. A motion that would push the handle through the skin into the core is
    /// stopped (zero velocity for this period) and counted in [`World::blocked_steps`].
    pub fn step(&mut self, xi: &Twist) -> Twist {
        let dt = self.robot_dt();
        let before = self.arm.clone();
        let mut done = self.arm.track(xi, dt);
        if self.penetration_at(&self.arm.pose()) > SKIN_THICKNESS {
            self.arm = before;
            self.arm.set_joints(*self.arm.joints());
            self.blocked_steps += 1;
            done = Twist::zeros();
        }
        self.executed = done;
        self.tick += 1;
        done
    }

    /// The robot state now, stamped `timestamp_ns`, taking the next sequence number.
    pub fn robot_state(&mut self, timestamp_ns: u64) -> RobotState {
        let s = self.peek_robot_state(timestamp_ns);
        self.robot_seq += 1;
        s
    }

    /// The robot state now, with the sequence number the next [`World::robot_state`] will take.
    pub fn peek_robot_state(&self, timestamp_ns: u64) -> RobotState {
        let pose = self.arm.pose();
        let r = pose.rotation.to_rotation_matrix();
        let m = r.matrix();
        let mut rot = [0.0; 9];
        for row in 0..3 {
            for col in 0..3 {
                rot[3 * row + col] = m[(row, col)];
            }
        }
        let mut joints = [0.0; 7];
        joints.copy_from_slice(self.arm.joints().as_slice());
        let mut qd = [0.0; 7];
        qd.copy_from_slice(self.arm.joint_velocities().as_slice());
        let mut tw = [0.0; 6];
        tw.copy_from_slice(self.executed.as_slice());
        let p = pose.translation.vector;
        RobotState {
            seq: self.robot_seq,
            timestamp_ns,
            joint_positions: joints,
            ee_position: [p.x, p.y, p.z],
            ee_rotation: rot,
            joint_velocities: qd,
            ee_twist: tw,
        }
    }

    /// Read the sensor now: the sample and the ground truth that goes with it.
    pub fn sample(&mut self, timestamp_ns: u64) -> (TactileSample, GroundTruth) {
        let pose = self.arm.pose();
        self.contact = self.solver.compute(&self.skin, &pose, &self.handle);
        let t_s = self.time_ns() as f64 * 1e-9;
        let counts = self.sensor.read(self.solver.active(), t_s);
        let seq = self.tactile_seq;
        self.tactile_seq += 1;
        let sample = TactileSample {
            seq,
            timestamp_ns,
            counts,
            _reserved: 0,
        };
        (sample, self.truth(seq, timestamp_ns))
    }

    /// The ground truth of the last sample (or placement), for sample `sample_seq`.
    pub fn truth(&self, sample_seq: u64, timestamp_ns: u64) -> GroundTruth {
        let c = &self.contact;
        GroundTruth {
            seq: sample_seq,
            timestamp_ns,
            sample_seq,
            in_contact: u32::from(c.in_contact()),
            contact_regions: c.regions,
            contact_point: [c.point.x, c.point.y, c.point.z],
            contact_normal: [c.normal.x, c.normal.y, c.normal.z],
            normal_force: c.force,
            penetration: c.penetration,
        }
    }

    /// The noise-free tared reading (counts, negative in contact) at the current pose.
    pub fn clean_tared(&mut self) -> [f64; N_ELECTRODES] {
        let pose = self.arm.pose();
        self.probe.compute(&self.skin, &pose, &self.handle);
        let drop = self.sensor.response(self.probe.active());
        drop.map(|d| -d)
    }

    /// The finger pose that puts skin location `(u, v)` `depth` metres into the top of the handle
    /// (negative depth: above it), `along` metres along the handle from its reference point.
    pub fn pose_for(
        &self,
        u: f64,
        v: f64,
        depth: f64,
        along: f64,
    ) -> Result<Isometry3<f64>, SimError> {
        let pl = self.skin.location(u, v)?;
        let n = pl.normal;
        let theta = n.x.clamp(-1.0, 1.0).asin();
        let phi = n.y.atan2(-n.z);
        let local = Rotation3::from_axis_angle(&Vector3::y_axis(), theta)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), -phi);
        let up = self.handle.up();
        let axis = self.handle.axis.into_inner();
        let x_nom = axis.cross(&up);
        let frame = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_nom, axis, up]));
        let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), pl.yaw);
        let r = frame * yaw * local;
        let target = self.handle.top(along) - up * depth;
        let t = target - r * pl.point;
        Ok(Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&r),
        ))
    }

    /// The deepest penetration of the skin into the handle at `pose` (m; negative when apart).
    pub fn penetration_at(&self, pose: &Isometry3<f64>) -> f64 {
        let inv = pose.inverse();
        let c = (inv * nalgebra::Point3::from(self.handle.point)).coords;
        let u = inv.rotation * self.handle.axis.into_inner();
        self.skin.max_penetration(&c, &u, self.handle.radius)
    }

    /// Normal force at a pose (N), without moving the arm.
    pub fn force_at(&mut self, pose: &Isometry3<f64>) -> Contact {
        self.probe.compute(&self.skin, pose, &self.handle)
    }

    /// The depth at skin location `(u, v)` that carries `force` newtons (bisection on the contact
    /// model).
    pub fn depth_for_force(
        &mut self,
        u: f64,
        v: f64,
        force: f64,
        along: f64,
    ) -> Result<f64, SimError> {
        let deepest = SKIN_THICKNESS * 0.95;
        let max = self.force_at(&self.pose_for(u, v, deepest, along)?).force;
        if !(force.is_finite() && force > 0.0 && force <= max) {
            return Err(SimError::Force {
                force,
                max,
                geometry: self.skin.name().to_owned(),
            });
        }
        let (mut lo, mut hi) = (0.0, deepest);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let f = self.force_at(&self.pose_for(u, v, mid, along)?).force;
            if f < force {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(0.5 * (lo + hi))
    }

    /// Move the finger to `goal` at once (inverse kinematics from the current joints).
    pub fn place_pose(&mut self, goal: &Isometry3<f64>) -> Result<(), SimError> {
        let c = self.force_at(goal);
        if c.penetration > SKIN_THICKNESS {
            return Err(SimError::HandleInsideFinger {
                context: "at the requested pose",
                penetration_mm: c.penetration * 1e3,
                skin_mm: SKIN_THICKNESS * 1e3,
            });
        }
        let q = self.arm.solve(goal)?;
        self.arm.set_joints(q);
        self.executed = Twist::zeros();
        self.contact = self.force_at(&self.arm.pose());
        Ok(())
    }

    /// Put skin location `(u, v)` on the handle top with normal force `force` (N).
    pub fn place_contact(&mut self, u: f64, v: f64, force: f64) -> Result<(), SimError> {
        let depth = self.depth_for_force(u, v, force, 0.0)?;
        let goal = self.pose_for(u, v, depth, 0.0)?;
        self.place_pose(&goal)
    }

    /// Back to the initial joints (the clock and sequence numbers go on).
    pub fn reset(&mut self) {
        self.arm
            .set_joints(Joints::from(self.cfg.arm.initial_joints));
        self.executed = Twist::zeros();
        self.contact = self.force_at(&self.arm.pose());
    }
}

/// A pose from wire fields, checked: finite, and `rotation` (row-major) orthonormal with det 1.
pub fn pose_from_wire(
    position: &[f64; 3],
    rotation: &[f64; 9],
) -> Result<Isometry3<f64>, SimError> {
    if !position
        .iter()
        .chain(rotation.iter())
        .all(|v| v.is_finite())
    {
        return Err(SimError::BadPose {
            what: "the requested pose",
            why: "NaN or infinite entries".into(),
        });
    }
    let m = Matrix3::from_row_slice(rotation);
    let err = tactile_core::frames::rotation_error(&m);
    if err > 1e-6 {
        return Err(SimError::BadPose {
            what: "the requested rotation",
            why: format!("not a rotation: |R^T R - I| or |det R - 1| = {err:.2e} > 1e-6"),
        });
    }
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Ok(Isometry3::from_parts(
        Translation3::from(Vector3::from(*position)),
        r,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactile_config::SkinGeometry;

    fn world(g: SkinGeometry) -> World {
        let mut cfg = SimConfig::default();
        cfg.skin.geometry = g;
        World::new(&cfg).expect("default world")
    }

    #[test]
    fn contact_placement_gives_the_force_and_the_location() {
        for g in [SkinGeometry::Biotac, SkinGeometry::Dome, SkinGeometry::Pad] {
            let mut w = world(g);
            let (ur, _) = w.skin().location_range();
            let u = 0.5 * (ur[0] + ur[1]);
            for (v, force) in [(0.0, 1.0), (0.3, 2.5)] {
                w.place_contact(u, v, force).expect("place");
                let (_, truth) = w.sample(0);
                assert!(
                    (truth.normal_force - force).abs() < 0.02 * force,
                    "{g:?}: {truth:?}"
                );
                let want = w.skin().location(u, v).expect("location").point;
                if g != SkinGeometry::Pad {
                    let got = Vector3::from(truth.contact_point);
                    assert!((got - want).norm() < 5e-4, "{g:?}: {got} vs {want}");
                }
            }
        }
    }

    #[test]
    fn nonsense_requests_are_refused() {
        let mut w = world(SkinGeometry::Biotac);
        assert!(matches!(
            w.place_contact(-0.006, 0.0, -1.0),
            Err(SimError::Force { .. })
        ));
        assert!(matches!(
            w.place_contact(-0.006, 0.0, 1e4),
            Err(SimError::Force { .. })
        ));
        assert!(matches!(
            w.place_contact(1.0, 0.0, 1.0),
            Err(SimError::Location(_))
        ));
        let inside = w.pose_for(-0.006, 0.0, 0.004, 0.0).expect("pose");
        let e = w.place_pose(&inside).unwrap_err();
        assert!(e.to_string().contains("inside the finger"), "{e}");
        let far = Isometry3::translation(3.0, 0.0, 0.5);
        assert!(matches!(w.place_pose(&far), Err(SimError::Unreachable(_))));
        assert!(
            pose_from_wire(&[0.0, 0.0, f64::NAN], &[1., 0., 0., 0., 1., 0., 0., 0., 1.]).is_err()
        );
        assert!(pose_from_wire(&[0.0; 3], &[2., 0., 0., 0., 1., 0., 0., 0., 1.]).is_err());
        // A handle configured through the finger at its initial pose is refused at start.
        let mut cfg = SimConfig::default();
        let pose = World::new(&cfg).expect("world").pose();
        let p = pose.translation.vector;
        cfg.handle.position = [p.x - 0.006, p.y, p.z];
        let e = World::new(&cfg).unwrap_err();
        assert!(matches!(e, SimError::HandleInsideFinger { .. }), "{e}");
    }

    #[test]
    fn the_arm_cannot_push_the_handle_into_the_core() {
        let mut w = world(SkinGeometry::Biotac);
        w.place_contact(-0.006, 0.0, 2.0).expect("place");
        let down = Twist::new(0.0, 0.0, -0.05, 0.0, 0.0, 0.0);
        for _ in 0..300 {
            w.step(&down);
            let c = w.force_at(&w.pose());
            assert!(c.penetration <= SKIN_THICKNESS + 1e-9);
        }
        assert!(w.blocked_steps > 0);
    }
}
