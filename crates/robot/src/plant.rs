//! The physical arm: five series-elastic actuators driving the links, a pen tip pressed
//! on paper with LuGre friction, joint encoders with noise. Integrated with fixed
//! substeps inside each 1 kHz control tick, deterministic for a seed.
//!
//! Each joint: the motor follows its velocity command through a first-order lag (the
//! actuator's own velocity loop; commands clamped to the velocity limit), a spring with
//! damping couples motor and link (its torque clamped to the effort limit), and the link
//! has an inertia and viscous damping. The links are treated as decoupled, with the
//! inertia each joint sees at the start pose (the arm moves a few centimetres while
//! writing); gravity is taken as compensated by the actuators, as HEBI's are.

use serde::{Deserialize, Serialize};
use tvsyn_rng::Rng;

use crate::kinematics::{Chain, DOF};

/// Every physical parameter, with the defaults documented in docs/robot.md. Serialised
/// as the robot config file (`--config FILE.json`); absent fields take the defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlantParams {
    /// Series-spring stiffness per joint, N m / rad (X8 units stiffer than X5).
    pub spring_stiffness: [f64; DOF],
    /// Damping ratio of each spring with its link inertia.
    pub spring_damping_ratio: f64,
    /// Viscous link damping, N m s / rad.
    pub link_damping: [f64; DOF],
    /// Time constant of the actuators' velocity loop, s.
    pub motor_time_constant: f64,
    /// Encoder noise, rad (standard deviation).
    pub encoder_noise: f64,
    /// Integration substeps per 1 kHz tick.
    pub substeps: usize,
    pub contact: ContactParams,
}

/// The paper under the pen: a stiff, damped surface and LuGre friction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ContactParams {
    /// Height of the paper in the base frame, m.
    pub paper_height: f64,
    /// Normal stiffness (N/m) and damping (N s/m) of the contact.
    pub stiffness: f64,
    pub damping: f64,
    /// Friction on or off (off: frictionless paper, for testing the controller alone).
    pub friction: bool,
    pub mu_static: f64,
    pub mu_kinetic: f64,
    /// Stribeck velocity, m/s.
    pub stribeck_velocity: f64,
    /// LuGre bristle stiffness (N/m), bristle damping (N s/m), viscous friction (N s/m).
    pub sigma0: f64,
    pub sigma1: f64,
    pub sigma2: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        ContactParams {
            paper_height: -0.025,
            stiffness: 2000.0,
            damping: 20.0,
            friction: true,
            mu_static: 0.5,
            mu_kinetic: 0.3,
            stribeck_velocity: 1e-3,
            sigma0: 1e5,
            sigma1: 316.0,
            sigma2: 0.4,
        }
    }
}

impl Default for PlantParams {
    fn default() -> Self {
        PlantParams {
            spring_stiffness: [150.0, 300.0, 150.0, 60.0, 60.0],
            spring_damping_ratio: 0.7,
            link_damping: [0.5, 0.5, 0.3, 0.05, 0.05],
            motor_time_constant: 0.005,
            encoder_noise: 2e-5,
            substeps: 20,
            contact: ContactParams::default(),
        }
    }
}

/// The arm's state and what the sensors and the log see.
#[derive(Clone, Debug)]
pub struct Plant {
    pub params: PlantParams,
    pub chain: Chain,
    /// Link angles and velocities.
    pub q: [f64; DOF],
    pub qd: [f64; DOF],
    /// Motor angles and velocities (spring inputs).
    pub motor: [f64; DOF],
    pub motor_velocity: [f64; DOF],
    /// LuGre bristle deflection (x, y), m.
    bristle: [f64; 2],
    /// Effective inertia per joint, kg m^2.
    pub inertia: [f64; DOF],
    /// Last substep's contact force on the tip (x, y, z), N.
    pub contact_force: [f64; 3],
    rng: Rng,
    /// Simulated time, s.
    pub time: f64,
}

/// The control tick.
pub const TICK: f64 = 1e-3;

impl Plant {
    /// The arm at rest at `q`, springs unloaded.
    pub fn new(chain: Chain, params: PlantParams, q: [f64; DOF], seed: u64) -> Self {
        let inertia = joint_inertia(&chain, &q);
        Plant {
            params,
            chain,
            q,
            qd: [0.0; DOF],
            motor: q,
            motor_velocity: [0.0; DOF],
            bristle: [0.0; 2],
            inertia,
            contact_force: [0.0; 3],
            rng: Rng::new(seed),
            time: 0.0,
        }
    }

    /// Joint angles as the encoders report them.
    pub fn measure(&mut self) -> [f64; DOF] {
        let noise = self.params.encoder_noise;
        std::array::from_fn(|i| self.q[i] + noise * self.rng.normal())
    }

    /// One 1 kHz tick with the velocity commands `omega` (clamped to the joints' limits).
    pub fn tick(&mut self, omega: &[f64; DOF]) {
        let substeps = self.params.substeps.max(1);
        let dt = TICK / substeps as f64;
        let command: [f64; DOF] = std::array::from_fn(|i| {
            let limit = self.chain.joints[i].velocity_limit;
            omega[i].clamp(-limit, limit)
        });
        for _ in 0..substeps {
            self.substep(&command, dt);
        }
        self.time += TICK;
    }

    fn substep(&mut self, command: &[f64; DOF], dt: f64) {
        let (tip, jac) = self.chain.tip_and_jacobian(&self.q);
        let tip = tip.translation;
        let v: [f64; 3] = std::array::from_fn(|r| (0..DOF).map(|i| jac[r][i] * self.qd[i]).sum());
        let force = self.contact(tip, v, dt);
        self.contact_force = force;
        let p = &self.params;
        let lag = (dt / p.motor_time_constant).min(1.0);
        for i in 0..DOF {
            self.motor_velocity[i] += (command[i] - self.motor_velocity[i]) * lag;
            self.motor[i] += self.motor_velocity[i] * dt;
            let k = p.spring_stiffness[i];
            // The actuator cannot push harder than its effort limit: at the limit the motor
            // stops winding the spring further and follows the link instead.
            let max_deflection = self.chain.joints[i].effort_limit / k;
            let deflection = self.motor[i] - self.q[i];
            if deflection.abs() > max_deflection {
                self.motor[i] = self.q[i] + max_deflection.copysign(deflection);
                self.motor_velocity[i] = self.qd[i];
            }
            let c = 2.0 * p.spring_damping_ratio * (k * self.inertia[i]).sqrt();
            let spring = k * (self.motor[i] - self.q[i]) + c * (self.motor_velocity[i] - self.qd[i]);
            let external: f64 = (0..3).map(|r| jac[r][i] * force[r]).sum();
            let qdd = (spring - p.link_damping[i] * self.qd[i] + external) / self.inertia[i];
            // Semi-implicit Euler: velocity first, then position with the new velocity.
            self.qd[i] += qdd * dt;
            self.q[i] += self.qd[i] * dt;
        }
    }

    /// Force of the paper on the tip at position `tip` moving at `v`: a penalty normal
    /// force and LuGre friction in the paper's plane. The bristle state is updated
    /// implicitly, stable at any step.
    fn contact(&mut self, tip: [f64; 3], v: [f64; 3], dt: f64) -> [f64; 3] {
        let c = &self.params.contact;
        let depth = c.paper_height - tip[2];
        let normal = if depth > 0.0 { (c.stiffness * depth - c.damping * v[2]).max(0.0) } else { 0.0 };
        if normal == 0.0 || !c.friction {
            self.bristle = [0.0; 2];
            return [0.0, 0.0, normal];
        }
        let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
        let (coulomb, stiction) = (c.mu_kinetic * normal, c.mu_static * normal);
        let g = coulomb + (stiction - coulomb) * (-(speed / c.stribeck_velocity).powi(2)).exp();
        let mut force = [0.0, 0.0, normal];
        for axis in 0..2 {
            let z = self.bristle[axis];
            let z_new = (z + v[axis] * dt) / (1.0 + c.sigma0 * speed * dt / g);
            let z_rate = (z_new - z) / dt;
            self.bristle[axis] = z_new;
            force[axis] = -(c.sigma0 * z_new + c.sigma1 * z_rate + c.sigma2 * v[axis]);
        }
        force
    }

    /// The pen tip's velocity (x, y, z), m/s.
    pub fn tip_velocity(&self) -> [f64; 3] {
        let jac = self.chain.jacobian(&self.q);
        std::array::from_fn(|r| (0..DOF).map(|i| jac[r][i] * self.qd[i]).sum())
    }
}

/// The inertia each joint sees at `q`: every link after it as a point mass at its
/// frame's origin, plus a small rotor term so that no joint is massless.
fn joint_inertia(chain: &Chain, q: &[f64; DOF]) -> [f64; DOF] {
    let (frames, tip) = chain.frames(q);
    let mut origins: Vec<[f64; 3]> = frames.iter().skip(1).map(|f| f.translation).collect();
    origins.push(tip.translation);
    std::array::from_fn(|i| {
        let axis = frames[i].z_axis();
        let o = frames[i].translation;
        let rotor = 2e-4;
        rotor
            + (i..DOF)
                .map(|link| {
                    let p = origins[link];
                    let r = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
                    let along = r[0] * axis[0] + r[1] * axis[1] + r[2] * axis[2];
                    let dist2 = r.iter().map(|x| x * x).sum::<f64>() - along * along;
                    chain.masses[link] * dist2.max(0.0)
                })
                .sum::<f64>()
    })
}
