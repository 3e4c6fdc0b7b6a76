//! The car of gym's `car_dynamics.py` on rapier2d: a hull of four convex polygons (density 1)
//! carrying four wheel boxes (density 0.1), rear-wheel drive, engine, brake, steering with the
//! original's motor law and ±0.4 rad limits, and its hand-made tyre model (per-wheel forces with a
//! friction limit of 400 on road and 240 on grass), integrated at dt = 1/50 s.
//!
//! **Steering joints are kinematic.** In Box2D (180 velocity iterations) the revolute joints are
//! rigid and the tyre force acts at the joint anchor, so the joint angle simply follows the motor
//! speed `sign(err)·min(50·|err|, 3)` up to the limits. Rapier's impulse joints are soft and
//! solved in a fixed order: on the straight full-gas trace the hull yawed 0.15 rad by step 60
//! (4 iterations), and its multibody joints delay external forces by one substep. So each car is
//! one rapier rigid body (hull + wheel colliders, the same mass and inertia as the Box2D bodies
//! together) and each wheel's force is applied at its position; the steering angle is integrated
//! with the motor law and clamped to the limits. The tyre model reads each wheel's velocity as
//! Box2D's separate wheel bodies have it after a step (the rigid velocity before the step's
//! rotation, [`box2d_wheel_velocity`]). This matches gymnasium's traces (tests/golden.rs).
//!
//! Also the [`Physics`] world that holds every car of an env (serialisable, for snapshots).
//! Which surface a wheel is on is decided by the env (tiles are geometry, not rapier bodies);
//! this module only takes each wheel's friction limit.

use rapier2d::prelude::*;
use serde::{Deserialize, Serialize};

/// Car scale of the original (`SIZE`).
pub const SIZE: f64 = 0.02;
/// Engine power, `1e8 · SIZE²`.
pub const ENGINE_POWER: f64 = 100_000_000.0 * SIZE * SIZE;
/// Wheel moment of inertia of the tyre model, `4000 · SIZE²`.
pub const WHEEL_MOMENT_OF_INERTIA: f64 = 4000.0 * SIZE * SIZE;
/// Tyre friction limit on road, `1e6 · SIZE²` (grass is × 0.6).
pub const FRICTION_LIMIT: f64 = 1_000_000.0 * SIZE * SIZE;
/// Friction limit on grass (no tile under the wheel).
pub const GRASS_FRICTION_LIMIT: f64 = FRICTION_LIMIT * 0.6;
/// Wheel radius (half-length of the wheel box), world units.
pub const WHEEL_R: f64 = 27.0 * SIZE;
/// Wheel half-width, world units.
pub const WHEEL_W: f64 = 14.0 * SIZE;
/// Wheel positions relative to the hull (front left, front right, rear left, rear right).
pub const WHEELPOS: [[f64; 2]; 4] = [[-55.0, 80.0], [55.0, 80.0], [-55.0, -82.0], [55.0, -82.0]];
/// Hull polygons in units of `SIZE`.
pub const HULL_POLY: [&[[f64; 2]]; 4] = [
    &[[-60.0, 130.0], [60.0, 130.0], [60.0, 110.0], [-60.0, 110.0]],
    &[[-15.0, 120.0], [15.0, 120.0], [20.0, 20.0], [-20.0, 20.0]],
    &[
        [25.0, 20.0],
        [50.0, -10.0],
        [50.0, -40.0],
        [20.0, -90.0],
        [-20.0, -90.0],
        [-50.0, -40.0],
        [-50.0, -10.0],
        [-25.0, 20.0],
    ],
    &[
        [-50.0, -120.0],
        [50.0, -120.0],
        [50.0, -90.0],
        [-50.0, -90.0],
    ],
];
/// Steering joint limit, rad.
pub const STEER_LIMIT_RAD: f32 = 0.4;
/// Steering motor torque limit of the original, `180 · 900 · SIZE²` (never binding: a wheel's
/// inertia is ~0.007, so the motor reaches its speed within a step).
pub const STEER_MAX_TORQUE: f64 = 180.0 * 900.0 * SIZE * SIZE;
/// The tyre force gain of the original, `205000 · SIZE²`.
pub const TYRE_GAIN: f64 = 205_000.0 * SIZE * SIZE;
/// Box2D's angular slop (2°), the tolerance of its joint limits.
pub const ANGULAR_SLOP: f64 = 2.0 / 180.0 * std::f64::consts::PI;
/// Box2D caps a body's translation at 2 units per step: 100 units/s at 50 Hz.
pub const MAX_SPEED: f32 = 100.0;

/// Collision group of hulls (Box2D category 0x0001).
const HULL_GROUP: Group = Group::GROUP_1;
/// Collision group of wheels (Box2D category 0x0020, mask 0x0001).
const WHEEL_GROUP: Group = Group::GROUP_6;

/// The rapier world of one env. Everything but the pipeline (a scratch workspace) is state and
/// is cloned or serialised by snapshots.
#[derive(Serialize, Deserialize)]
pub struct Physics {
    /// Integration parameters (dt = 1/50 s).
    pub params: IntegrationParameters,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    /// Contacts (read for hull–hull hits).
    pub narrow_phase: NarrowPhase,
    /// Bodies.
    pub bodies: RigidBodySet,
    /// Colliders.
    pub colliders: ColliderSet,
    joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    #[serde(skip, default = "PhysicsPipeline::new")]
    pipeline: PhysicsPipeline,
}

impl Clone for Physics {
    fn clone(&self) -> Self {
        Physics {
            params: self.params,
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            joints: self.joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            soft_bodies: self.soft_bodies.clone(),
            ccd: self.ccd.clone(),
            pipeline: PhysicsPipeline::new(),
        }
    }
}

impl std::fmt::Debug for Physics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Physics")
            .field("bodies", &self.bodies.len())
            .finish_non_exhaustive()
    }
}

/// Solver settings of the car world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolverConfig {
    /// Simulated seconds per physics step (1/50 s: no frame skip).
    pub dt_secs: f32,
    /// Rapier solver iterations per step.
    pub solver_iterations: usize,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig {
            dt_secs: 1.0 / 50.0,
            solver_iterations: 1,
        }
    }
}

impl Physics {
    /// An empty world without gravity.
    pub fn new(cfg: SolverConfig) -> Physics {
        let mut params = IntegrationParameters {
            dt: cfg.dt_secs,
            ..Default::default()
        };
        params.num_solver_iterations = cfg.solver_iterations.max(1);
        params.normalized_max_linear_velocity = MAX_SPEED;
        Physics {
            params,
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::default(),
            narrow_phase: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            pipeline: PhysicsPipeline::new(),
        }
    }

    /// One physics step (Box2D's `world.Step(1/50, …)`).
    pub fn step(&mut self) {
        self.pipeline.step(
            Vector::ZERO,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }
}

/// One wheel's state (the Python attributes `gas`, `brake`, `steer`, `omega`, `phase` and the
/// joint angle). Kept in f64 like the original's Python floats.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WheelState {
    /// Wheel centre in hull coordinates, world units.
    pub offset: [f32; 2],
    /// Steering joint angle (wheel − hull), rad, within ±0.4.
    pub joint_angle_rad: f64,
    /// Engine input 0..1 (rear wheels only; ramps up by ≤ 0.1 per call).
    pub gas: f64,
    /// Brake input 0..1.
    pub brake: f64,
    /// Target joint angle, rad (front wheels only).
    pub steer: f64,
    /// Wheel spin, rad/s.
    pub omega_radps: f64,
    /// Spin phase for drawing the stripe, rad.
    pub phase_rad: f64,
}

/// A car: one rigid body (hull and wheels) and the wheels' state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Car {
    /// The car's rigid body.
    pub hull: RigidBodyHandle,
    /// Hull polygon colliders (for hull–hull contact queries).
    pub hull_colliders: Vec<ColliderHandle>,
    /// Wheels: front left, front right, rear left, rear right.
    pub wheels: [WheelState; 4],
}

/// Kinematic state of the hull, read after a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HullState {
    /// Position, world units.
    pub x: f32,
    /// Position, world units.
    pub y: f32,
    /// Angle, rad, CCW positive.
    pub angle_rad: f32,
    /// Linear velocity, world units/s.
    pub vx: f32,
    /// Linear velocity, world units/s.
    pub vy: f32,
    /// Angular velocity, rad/s.
    pub angvel_radps: f32,
}

impl HullState {
    /// Norm of the linear velocity.
    pub fn speed(&self) -> f32 {
        (self.vx * self.vx + self.vy * self.vy).sqrt()
    }
}

/// Car construction failed (a hull polygon was degenerate).
#[derive(Debug, thiserror::Error)]
#[error("bad car geometry: {0}")]
pub struct CarError(pub String);

impl Car {
    /// Places a car at (x, y) with hull angle `angle_rad` in `phys`.
    pub fn new(phys: &mut Physics, angle_rad: f32, x: f32, y: f32) -> Result<Car, CarError> {
        let hull_rb = RigidBodyBuilder::dynamic()
            .translation(Vector::new(x, y))
            .rotation(angle_rad)
            .can_sleep(false)
            .build();
        let hull = phys.bodies.insert(hull_rb);
        let mut hull_colliders = Vec::new();
        for poly in HULL_POLY {
            let pts: Vec<Vector> = poly
                .iter()
                .map(|p| Vector::new((p[0] * SIZE) as f32, (p[1] * SIZE) as f32))
                .collect();
            let col = ColliderBuilder::convex_hull(&pts)
                .ok_or_else(|| CarError("hull polygon".into()))?
                .density(1.0)
                .friction(0.2)
                .restitution(0.0)
                .collision_groups(InteractionGroups::new(
                    HULL_GROUP,
                    Group::ALL,
                    InteractionTestMode::And,
                ))
                .build();
            hull_colliders.push(
                phys.colliders
                    .insert_with_parent(col, hull, &mut phys.bodies),
            );
        }
        let mut wheels = Vec::with_capacity(4);
        for wp in WHEELPOS {
            let offset = [(wp[0] * SIZE) as f32, (wp[1] * SIZE) as f32];
            let col = ColliderBuilder::cuboid(WHEEL_W as f32, WHEEL_R as f32)
                .translation(Vector::new(offset[0], offset[1]))
                .density(0.1)
                .friction(0.2)
                .restitution(0.0)
                .collision_groups(InteractionGroups::new(
                    WHEEL_GROUP,
                    HULL_GROUP,
                    InteractionTestMode::And,
                ))
                .build();
            phys.colliders
                .insert_with_parent(col, hull, &mut phys.bodies);
            wheels.push(WheelState {
                offset,
                joint_angle_rad: 0.0,
                gas: 0.0,
                brake: 0.0,
                steer: 0.0,
                omega_radps: 0.0,
                phase_rad: 0.0,
            });
        }
        let wheels: [WheelState; 4] = wheels
            .try_into()
            .map_err(|_| CarError("expected four wheels".into()))?;
        Ok(Car {
            hull,
            hull_colliders,
            wheels,
        })
    }

    /// `car.gas(g)`: rear wheels ramp towards `gas` by at most +0.1 per call; decreases are immediate.
    pub fn gas(&mut self, gas: f64) {
        let gas = gas.clamp(0.0, 1.0);
        for w in &mut self.wheels[2..4] {
            let diff = (gas - w.gas).min(0.1);
            w.gas += diff;
        }
    }

    /// `car.brake(b)` on all wheels.
    pub fn brake(&mut self, brake: f64) {
        for w in &mut self.wheels {
            w.brake = brake;
        }
    }

    /// `car.steer(s)`: target angle of the front joints (the env passes `-action.steer`).
    pub fn steer(&mut self, steer: f64) {
        self.wheels[0].steer = steer;
        self.wheels[1].steer = steer;
    }

    /// Hull state.
    pub fn hull_state(&self, phys: &Physics) -> HullState {
        body_state(phys, self.hull)
    }

    /// Joint angle of wheel `i` (wheel − hull), rad.
    pub fn joint_angle(&self, _phys: &Physics, i: usize) -> f32 {
        self.wheels[i].joint_angle_rad as f32
    }

    /// Pose (x, y, angle_rad) of wheel `i` in the world.
    pub fn wheel_pose(&self, phys: &Physics, i: usize) -> [f32; 3] {
        let h = self.hull_state(phys);
        let w = &self.wheels[i];
        let (s, c) = h.angle_rad.sin_cos();
        [
            h.x + c * w.offset[0] - s * w.offset[1],
            h.y + s * w.offset[0] + c * w.offset[1],
            h.angle_rad + w.joint_angle_rad as f32,
        ]
    }

    /// Wheel `i` as a world-space quad (for tile contacts and drawing).
    pub fn wheel_quad(&self, phys: &Physics, i: usize) -> [[f32; 2]; 4] {
        let [x, y, a] = self.wheel_pose(phys, i);
        let (s, c) = a.sin_cos();
        let (w, r) = (WHEEL_W as f32, WHEEL_R as f32);
        [[-w, r], [w, r], [w, -r], [-w, -r]]
            .map(|p| [x + c * p[0] - s * p[1], y + s * p[0] + c * p[1]])
    }

    /// `car.step(dt)`: steering motors, engine, brakes and tyre forces, with each wheel's
    /// friction limit given by the env (`FRICTION_LIMIT` on road, `GRASS_FRICTION_LIMIT` off).
    pub fn step(&mut self, phys: &mut Physics, dt: f64, friction_limits: [f64; 4]) {
        let Some(body) = phys.bodies.get_mut(self.hull) else {
            return;
        };
        body.reset_forces(false);
        body.reset_torques(false);
        let pose = *body.position();
        for (i, w) in self.wheels.iter_mut().enumerate() {
            let rot = pose.rotation * Rotation::from_angle(w.joint_angle_rad as f32);
            let forw = rot * Vector::Y;
            let side = rot * Vector::X;
            let p = pose.rotation * Vector::new(w.offset[0], w.offset[1]) + pose.translation;
            let v = box2d_wheel_velocity(body, p, dt);
            let vf = (forw.x * v.x + forw.y * v.y) as f64;
            let vs = (side.x * v.x + side.y * v.y) as f64;
            w.omega_radps +=
                dt * ENGINE_POWER * w.gas / WHEEL_MOMENT_OF_INERTIA / (w.omega_radps.abs() + 5.0);
            if w.brake >= 0.9 {
                w.omega_radps = 0.0;
            } else if w.brake > 0.0 {
                let dir = -sign(w.omega_radps);
                let val = (15.0 * w.brake).min(w.omega_radps.abs());
                w.omega_radps += dir * val;
            }
            w.phase_rad += w.omega_radps * dt;
            let vr = w.omega_radps * WHEEL_R;
            let mut f_force = (-vf + vr) * TYRE_GAIN;
            let mut p_force = -vs * TYRE_GAIN;
            let force = (f_force * f_force + p_force * p_force).sqrt();
            let limit = friction_limits[i];
            if force.abs() > limit {
                f_force = f_force / force * limit;
                p_force = p_force / force * limit;
            }
            w.omega_radps -= dt * f_force * WHEEL_R / WHEEL_MOMENT_OF_INERTIA;
            let f = Vector::new(
                (p_force * side.x as f64 + f_force * forw.x as f64) as f32,
                (p_force * side.y as f64 + f_force * forw.y as f64) as f32,
            );
            body.add_force_at_point(f, p, true);
            // Steering, after the forces (which used the current wheel angle, as in the
            // original, where the world step turns the wheel afterwards): the motor speed law;
            // the joint reaches the motor speed within the step. Box2D's limit only acts when a
            // step starts at or beyond it and corrects positions only past the angular slop, so
            // the angle settles up to one step's motion (≤ 0.035 rad) outside ±0.4, as in the traces.
            let err = w.steer - w.joint_angle_rad;
            let mut joint_speed = sign(err) * (50.0 * err.abs()).min(3.0);
            let limit = STEER_LIMIT_RAD as f64;
            if (w.joint_angle_rad <= -limit && joint_speed < 0.0)
                || (w.joint_angle_rad >= limit && joint_speed > 0.0)
            {
                joint_speed = 0.0;
            }
            w.joint_angle_rad = (w.joint_angle_rad + joint_speed * dt)
                .clamp(-limit - ANGULAR_SLOP, limit + ANGULAR_SLOP);
        }
    }

    /// Multiplies the car's linear velocity by `k` (the chuckhole slowdown; in Box2D only the
    /// hull is scaled and the light wheels pull it back by ~2 %).
    pub fn scale_hull_velocity(&self, phys: &mut Physics, k: f32) {
        if let Some(b) = phys.bodies.get_mut(self.hull) {
            let v = b.linvel();
            b.set_linvel(v * k, true);
        }
    }

    /// Box2D's speed cap: a body moves at most 2 units per step (100 units/s at 50 Hz).
    pub fn cap_speed(&self, phys: &mut Physics) {
        let max = MAX_SPEED.min(2.0 / phys.params.dt);
        let Some(b) = phys.bodies.get(self.hull) else {
            return;
        };
        let speed = b.linvel().length();
        if speed > max {
            self.scale_hull_velocity(phys, max / speed);
        }
    }
}

/// The velocity Box2D's car reads for a wheel at world point `p` after a world step.
///
/// In Box2D each wheel is its own body; the joints' velocity constraints are solved before the
/// positions are integrated, so after a step a wheel's velocity is the hull's rigid velocity at
/// the wheel's position *before* the step's rotation: `v_c + ω × R(−ω·dt)·(p − c)`. On a
/// spinning car that adds a radial ω²·dt·r (2 units/s at ω = 7.6 rad/s) to the tyre model's
/// input — measured on gymnasium's car, and the reason the flat-road turn trace drifted when
/// the rigid velocity at `p` was used.
pub fn box2d_wheel_velocity(body: &RigidBody, p: Vector, dt: f64) -> Vector {
    let w = body.angvel();
    let r = p - body.center_of_mass();
    let (s, c) = (-(w as f64) * dt).sin_cos();
    let (s, c) = (s as f32, c as f32);
    let r_old = Vector::new(c * r.x - s * r.y, s * r.x + c * r.y);
    body.linvel() + Vector::new(-w * r_old.y, w * r_old.x)
}

/// Position, angle and velocities of a body.
pub fn body_state(phys: &Physics, h: RigidBodyHandle) -> HullState {
    let Some(b) = phys.bodies.get(h) else {
        return HullState::default();
    };
    let t = b.translation();
    let v = b.linvel();
    HullState {
        x: t.x,
        y: t.y,
        angle_rad: b.rotation().angle(),
        vx: v.x,
        vy: v.y,
        angvel_radps: b.angvel(),
    }
}

fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}
