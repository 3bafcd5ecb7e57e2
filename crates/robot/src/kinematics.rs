//! The arm's kinematic chain from its URDF: forward kinematics of the pen tip, the task
//! vector (x, y, z, pitch, yaw) and its 5 x 5 Jacobian, a damped inverse, and inverse
//! kinematics for a start pose.
//!
//! pitch and yaw describe the tool frame through its x axis e (perpendicular to the pen,
//! which is the frame's z axis): yaw = atan2(e_y, e_x) is its heading in the horizontal
//! plane, pitch = atan2(e_z, |e_xy|) its elevation, the pen's tilt in the arm's vertical
//! plane. The pen is perpendicular to the paper at pitch 0; this arm's joint axes (J1 and
//! J5 vertical there, J2-J4 horizontal) keep its sideways tilt at zero by construction,
//! which is why five joints can hold five task coordinates.

use std::path::Path;

use crate::{Error, Result};

pub type Vec3 = [f64; 3];
type Mat3 = [[f64; 3]; 3];

/// A rigid transform: rotation then translation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub rotation: Mat3,
    pub translation: Vec3,
}

#[inline]
fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

#[inline]
fn mat_vec(a: &Mat3, v: &Vec3) -> Vec3 {
    let row = |r: &[f64; 3]| r[0] * v[0] + r[1] * v[1] + r[2] * v[2];
    [row(&a[0]), row(&a[1]), row(&a[2])]
}

#[inline]
pub fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// URDF's roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll).
fn rpy(r: f64, p: f64, y: f64) -> Mat3 {
    let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

fn rot_z(q: f64) -> Mat3 {
    let (s, c) = (q.sin(), q.cos());
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

impl Pose {
    pub const IDENTITY: Pose =
        Pose { rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], translation: [0.0; 3] };

    #[inline]
    fn then(&self, other: &Pose) -> Pose {
        let t = mat_vec(&self.rotation, &other.translation);
        let p = self.translation;
        Pose {
            rotation: mat_mul(&self.rotation, &other.rotation),
            translation: [p[0] + t[0], p[1] + t[1], p[2] + t[2]],
        }
    }

    /// The rotation's z axis (the joint axis, or the pen direction for the tip frame).
    pub fn z_axis(&self) -> Vec3 {
        [self.rotation[0][2], self.rotation[1][2], self.rotation[2][2]]
    }

    pub fn x_axis(&self) -> Vec3 {
        [self.rotation[0][0], self.rotation[1][0], self.rotation[2][0]]
    }
}

/// One revolute joint: the fixed transform from the previous frame, then a turn about z.
#[derive(Clone, Debug)]
pub struct Joint {
    pub name: String,
    pub origin: Pose,
    pub lower: f64,
    pub upper: f64,
    pub velocity_limit: f64,
    pub effort_limit: f64,
}

/// The serial chain base -> pen tip.
#[derive(Clone, Debug)]
pub struct Chain {
    pub joints: Vec<Joint>,
    /// Fixed transform from the last joint's frame to the pen tip.
    pub tool: Pose,
    /// Link masses after each joint (for the plant's inertia estimate).
    pub masses: Vec<f64>,
}

/// The arm's URDF, shipped with the crate.
pub const ARM_URDF: &str = include_str!("../data/arm5.urdf");

/// Number of joints and of task coordinates.
pub const DOF: usize = 5;

impl Chain {
    /// The bundled 5-DoF arm.
    pub fn arm5() -> Chain {
        Chain::from_urdf_str(ARM_URDF).expect("the bundled URDF is a 5-joint chain")
    }

    pub fn from_urdf_file(path: &Path) -> Result<Chain> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        Chain::from_urdf_str(&text).map_err(|e| match e {
            Error::Urdf { message, .. } => Error::Urdf { in_file: Some(path.to_path_buf()), message },
            other => other,
        })
    }

    /// Follows the joints from the root link to the leaf: revolute joints become
    /// [`Joint`]s, fixed ones fold into the next origin (or the tool).
    pub fn from_urdf_str(text: &str) -> Result<Chain> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| urdf(e.to_string()))?;
        let children: std::collections::HashSet<&str> = robot.joints.iter().map(|j| j.child.link.as_str()).collect();
        let roots: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).filter(|l| !children.contains(l)).collect();
        let [root] = roots[..] else {
            return Err(urdf(format!("a chain has one root link, this one has {roots:?}")));
        };
        let mass = |link: &str| robot.links.iter().find(|l| l.name == link).map_or(0.0, |l| l.inertial.mass.value);
        let (mut joints, mut masses, mut pending, mut link) =
            (Vec::new(), Vec::new(), Pose::IDENTITY, root.to_string());
        loop {
            let next: Vec<&urdf_rs::Joint> = robot.joints.iter().filter(|j| j.parent.link == link).collect();
            let j = match next[..] {
                [] => break,
                [j] => j,
                _ => return Err(urdf(format!("link {link} branches; a serial chain is expected"))),
            };
            let o = &j.origin;
            let origin = pending.then(&Pose { rotation: rpy(o.rpy[0], o.rpy[1], o.rpy[2]), translation: o.xyz.0 });
            match j.joint_type {
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    if (j.axis.xyz[0].abs() + j.axis.xyz[1].abs()) > 1e-9 || j.axis.xyz[2] <= 0.0 {
                        return Err(urdf(format!("joint {} must turn about its local +z", j.name)));
                    }
                    let (lower, upper) = if j.joint_type == urdf_rs::JointType::Continuous {
                        (f64::NEG_INFINITY, f64::INFINITY)
                    } else {
                        (j.limit.lower, j.limit.upper)
                    };
                    joints.push(Joint {
                        name: j.name.clone(),
                        origin,
                        lower,
                        upper,
                        velocity_limit: j.limit.velocity,
                        effort_limit: j.limit.effort,
                    });
                    masses.push(mass(&j.child.link));
                    pending = Pose::IDENTITY;
                }
                urdf_rs::JointType::Fixed => pending = origin,
                _ => return Err(urdf(format!("joint {} is neither revolute nor fixed", j.name))),
            }
            link = j.child.link.clone();
        }
        if joints.len() != DOF {
            return Err(urdf(format!("{} revolute joints, the controller needs {DOF}", joints.len())));
        }
        Ok(Chain { joints, tool: pending, masses })
    }

    /// The frame of each joint (its axis is the frame's z) and the pen tip's frame.
    pub fn frames(&self, q: &[f64; DOF]) -> ([Pose; DOF], Pose) {
        let mut frames = [Pose::IDENTITY; DOF];
        let mut pose = Pose::IDENTITY;
        for (i, joint) in self.joints.iter().enumerate() {
            pose = pose.then(&joint.origin);
            frames[i] = pose;
            pose = pose.then(&Pose { rotation: rot_z(q[i]), translation: [0.0; 3] });
        }
        (frames, pose.then(&self.tool))
    }

    pub fn tip(&self, q: &[f64; DOF]) -> Pose {
        self.frames(q).1
    }

    /// (x, y, z, pitch, yaw) of the pen tip.
    pub fn task(&self, q: &[f64; DOF]) -> [f64; DOF] {
        let tip = self.tip(q);
        let (p, e) = (tip.translation, tip.x_axis());
        [p[0], p[1], p[2], e[2].atan2(e[0].hypot(e[1])), e[1].atan2(e[0])]
    }

    /// d task / d q, analytically: a revolute joint with world axis a through o moves the
    /// tip by a x (p - o) and turns the tool's x axis e by a x e.
    pub fn jacobian(&self, q: &[f64; DOF]) -> [[f64; DOF]; DOF] {
        self.tip_and_jacobian(q).1
    }

    /// The tip's pose and the Jacobian from one pass over the chain (the plant's substep).
    pub fn tip_and_jacobian(&self, q: &[f64; DOF]) -> (Pose, [[f64; DOF]; DOF]) {
        let (frames, tip) = self.frames(q);
        let (p, e) = (tip.translation, tip.x_axis());
        let mut jac = [[0.0; DOF]; DOF];
        let h2 = e[0] * e[0] + e[1] * e[1];
        let h = h2.sqrt();
        for (i, frame) in frames.iter().enumerate() {
            let a = frame.z_axis();
            let lever = [p[0] - frame.translation[0], p[1] - frame.translation[1], p[2] - frame.translation[2]];
            let dp = cross(&a, &lever);
            let de = cross(&a, &e);
            jac[0][i] = dp[0];
            jac[1][i] = dp[1];
            jac[2][i] = dp[2];
            // pitch = atan2(e_z, h), h = |e_xy|: d = (h de_z - e_z dh) / (h^2 + e_z^2).
            let dh = (e[0] * de[0] + e[1] * de[1]) / h;
            jac[3][i] = (h * de[2] - e[2] * dh) / (h2 + e[2] * e[2]);
            // yaw = atan2(e_y, e_x): d = (e_x de_y - e_y de_x) / h^2.
            jac[4][i] = (e[0] * de[1] - e[1] * de[0]) / h2;
        }
        (tip, jac)
    }

    /// Joint angles that put the tip at `target` (x, y, z, pitch, yaw), by damped Newton
    /// steps from `seed`. Fails if it does not get within 1e-6 (m, rad).
    pub fn inverse(&self, target: &[f64; DOF], seed: &[f64; DOF]) -> Result<[f64; DOF]> {
        let mut q = *seed;
        for _ in 0..200 {
            let task = self.task(&q);
            let error: [f64; DOF] = std::array::from_fn(|i| target[i] - task[i]);
            if error.iter().map(|e| e * e).sum::<f64>().sqrt() < 1e-6 {
                return Ok(q);
            }
            let step = damped_solve(&self.jacobian(&q), &error, 1e-3);
            for i in 0..DOF {
                q[i] += step[i].clamp(-0.2, 0.2);
            }
        }
        Err(Error::Unreachable { target: *target, seed: *seed })
    }
}

/// A URDF that cannot be this crate's chain (the file is named by the caller that read it).
fn urdf(message: String) -> Error {
    Error::Urdf { in_file: None, message }
}

/// x minimising |J x - b|^2 + lambda^2 |x|^2: (J^T J + lambda^2 I) x = J^T b. Exact
/// inverse as lambda -> 0 away from singularities, bounded near them.
pub fn damped_solve(jac: &[[f64; DOF]; DOF], b: &[f64; DOF], lambda: f64) -> [f64; DOF] {
    let mut a = [[0.0; DOF]; DOF];
    let mut rhs = [0.0; DOF];
    for i in 0..DOF {
        for j in 0..DOF {
            a[i][j] = (0..DOF).map(|k| jac[k][i] * jac[k][j]).sum::<f64>() + if i == j { lambda * lambda } else { 0.0 };
        }
        rhs[i] = (0..DOF).map(|k| jac[k][i] * b[k]).sum();
    }
    // Cholesky: A is symmetric positive definite for lambda > 0.
    let mut l = [[0.0; DOF]; DOF];
    for i in 0..DOF {
        for j in 0..=i {
            let s: f64 = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            l[i][j] = if i == j { s.max(1e-300).sqrt() } else { s / l[j][j] };
        }
    }
    let mut y = [0.0; DOF];
    for i in 0..DOF {
        y[i] = (rhs[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
    }
    let mut x = [0.0; DOF];
    for i in (0..DOF).rev() {
        x[i] = (y[i] - (i + 1..DOF).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    x
}

/// det J by Gaussian elimination with partial pivoting: zero at a singular pose.
pub fn determinant(jac: &[[f64; DOF]; DOF]) -> f64 {
    let mut a = *jac;
    let mut det = 1.0;
    for col in 0..DOF {
        let pivot = (col..DOF).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).expect("rows");
        if a[pivot][col] == 0.0 {
            return 0.0;
        }
        if pivot != col {
            a.swap(pivot, col);
            det = -det;
        }
        det *= a[col][col];
        let pivot_row = a[col];
        for row in a.iter_mut().skip(col + 1) {
            let f = row[col] / pivot_row[col];
            for (x, p) in row.iter_mut().zip(&pivot_row).skip(col) {
                *x -= f * p;
            }
        }
    }
    det
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEED_POSE: [f64; DOF] = [0.01, 1.0, 2.5, 1.5, -1.5];

    #[test]
    fn the_seed_pose_puts_the_pen_down_where_the_kit_says() {
        let chain = Chain::arm5();
        let tip = chain.tip(&SEED_POSE);
        eprintln!("tip at the seed pose: {:?}, pen axis {:?}", tip.translation, tip.z_axis());
        let expected = [0.20, -0.107, -0.025];
        for i in 0..3 {
            assert!((tip.translation[i] - expected[i]).abs() < 0.01, "tip {:?} vs {expected:?}", tip.translation);
        }
        assert!(tip.z_axis()[2] < -0.95, "the pen points down: {:?}", tip.z_axis());
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let chain = Chain::arm5();
        let mut rng = tvsyn_rng::Rng::new(3);
        for _ in 0..20 {
            let q: [f64; DOF] = std::array::from_fn(|i| SEED_POSE[i] + rng.uniform_in(-0.4, 0.4));
            let jac = chain.jacobian(&q);
            for j in 0..DOF {
                let h = 1e-6;
                let (mut plus, mut minus) = (q, q);
                plus[j] += h;
                minus[j] -= h;
                let (tp, tm) = (chain.task(&plus), chain.task(&minus));
                for r in 0..DOF {
                    let fd = (tp[r] - tm[r]) / (2.0 * h);
                    assert!((fd - jac[r][j]).abs() < 1e-6, "d task[{r}] / d q[{j}]: analytic {} vs {fd}", jac[r][j]);
                }
            }
        }
    }

    #[test]
    fn inverse_kinematics_reaches_a_pen_down_pose_and_round_trips() {
        let chain = Chain::arm5();
        let yaw = chain.task(&SEED_POSE)[4];
        let target = [0.25, -0.08, -0.025, 0.0, yaw];
        let q = chain.inverse(&target, &SEED_POSE).unwrap();
        let reached = chain.task(&q);
        for i in 0..DOF {
            assert!((reached[i] - target[i]).abs() < 1e-6);
        }
        assert!(chain.inverse(&[2.0, 0.0, 0.0, 0.0, yaw], &SEED_POSE).is_err(), "out of reach");
    }

    #[test]
    fn near_a_singularity_the_jacobian_loses_rank_and_the_damped_inverse_stays_bounded() {
        let chain = Chain::arm5();
        let regular = determinant(&chain.jacobian(&SEED_POSE)).abs();
        // Elbow straight: upper arm and forearm in line, the arm cannot move along itself.
        let stretched = [0.01, 1.0, 0.0, 1.5, -1.5];
        let singular = determinant(&chain.jacobian(&stretched)).abs();
        assert!(regular > 1e-4 && singular < 1e-6 * regular, "det {regular} at the seed, {singular} stretched");
        let b = [0.01, 0.01, 0.0, 0.0, 0.0];
        let near = [0.01, 1.0, 1e-4, 1.5, -1.5];
        for lambda in [1e-3, 1e-2] {
            let x = damped_solve(&chain.jacobian(&near), &b, lambda);
            let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
            let bound = b.iter().map(|v| v * v).sum::<f64>().sqrt() / (2.0 * lambda);
            assert!(norm <= bound * 1.0001, "damping {lambda}: |x| {norm} above |b| / 2 lambda = {bound}");
        }
        // Away from it the damped solution is the exact inverse.
        let jac = chain.jacobian(&SEED_POSE);
        let x = damped_solve(&jac, &b, 1e-6);
        for r in 0..DOF {
            let jx: f64 = (0..DOF).map(|i| jac[r][i] * x[i]).sum();
            assert!((jx - b[r]).abs() < 1e-9);
        }
    }

    #[test]
    fn a_branching_or_short_urdf_is_refused() {
        let short = ARM_URDF.replace(
            "type=\"revolute\">\n    <parent link=\"wrist\"/>",
            "type=\"fixed\">\n    <parent link=\"wrist\"/>",
        );
        let err = Chain::from_urdf_str(&short).unwrap_err().to_string();
        assert!(err.contains("4 revolute joints"), "{err}");
        assert!(Chain::from_urdf_str("<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/></robot>").is_err());
    }
}
