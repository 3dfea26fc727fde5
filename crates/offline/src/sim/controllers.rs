//! Fixed, deterministic controllers that stand in for a trained agent: the data they produce
//! is what a GPAction model is trained on and what a monitor watches.
//!
//! A controller is designed once, for the training environment's parameters, and keeps
//! acting the same way after a drift; that mismatch is what the monitors detect.

use super::env::SimError;
use super::kinds::EnvParams;
use super::mountain_car::MountainCarParams;
use super::pendulum::PendulumParams;

/// A deterministic policy: the action for an observation.
pub trait Controller {
    /// The action for `obs`; an observation of the wrong length gets the action 0.
    fn act(&self, obs: &[f64]) -> f64;
}

/// Pendulum: bang-bang energy pumping to the upright energy, and a discrete-time LQR for
/// Pendulum-v1's own cost (`theta^2 + 0.1 theta_dot^2 + 0.001 u^2`) near the top.
///
/// The pendulum is a rod (inertia `m l^2 / 3`) whose energy relative to resting upright is
/// `E = m l^2 / 6 theta_dot^2 + m g l / 2 (cos theta - 1)`; `dE/dt = u theta_dot`, so the full
/// torque in the direction of motion raises E fastest while it is below 0, and brakes above.
/// Within `switch_angle` of upright the LQR takes over; its gains come from the Riccati
/// equation of the semi-implicit Euler step that gymnasium integrates with.
#[derive(Debug, Clone, PartialEq)]
pub struct PendulumSwingUp {
    /// LQR gains on (theta, theta_dot): `u = -(k0 theta + k1 theta_dot)`.
    pub gains: [f64; 2],
    pub switch_angle: f64,
    max_torque: f64,
    half_inertia: f64,
    half_mgl: f64,
}

impl PendulumSwingUp {
    pub fn new(p: &PendulumParams) -> Self {
        Self {
            gains: lqr_gains(p),
            switch_angle: 0.5,
            max_torque: p.max_torque,
            half_inertia: 0.5 * p.m * p.l * p.l / 3.0,
            half_mgl: 0.5 * p.m * p.g * p.l,
        }
    }
}

impl Controller for PendulumSwingUp {
    fn act(&self, obs: &[f64]) -> f64 {
        let [cos, sin, w] = *obs else { return 0.0 };
        let theta = sin.atan2(cos);
        let u = if theta.abs() < self.switch_angle {
            -(self.gains[0] * theta + self.gains[1] * w)
        } else {
            let energy = self.half_inertia * w * w + self.half_mgl * (cos - 1.0);
            let push = -energy * w;
            if push < 0.0 {
                -self.max_torque
            } else {
                self.max_torque
            }
        };
        u.max(-self.max_torque).min(self.max_torque)
    }
}

/// The infinite-horizon discrete LQR gains for the pendulum linearised upright:
/// `w' = w + dt (a theta + b u)`, `theta' = theta + dt w'`, with `a = 3g/(2l)`, `b = 3/(m l^2)`.
fn lqr_gains(p: &PendulumParams) -> [f64; 2] {
    let (a, b, dt) = (3.0 * p.g / (2.0 * p.l), 3.0 / (p.m * p.l * p.l), p.dt);
    let am = [[1.0 + a * dt * dt, dt], [a * dt, 1.0]];
    let bm = [b * dt * dt, b * dt];
    let (q, r) = ([1.0, 0.1], 0.001);
    let mut pm = [[q[0], 0.0], [0.0, q[1]]];
    let mut k = [0.0; 2];
    for _ in 0..10_000 {
        // K = (R + B'PB)^-1 B'PA
        let pb = [
            pm[0][0] * bm[0] + pm[0][1] * bm[1],
            pm[1][0] * bm[0] + pm[1][1] * bm[1],
        ];
        let denom = r + bm[0] * pb[0] + bm[1] * pb[1];
        let bpa = [
            pb[0] * am[0][0] + pb[1] * am[1][0],
            pb[0] * am[0][1] + pb[1] * am[1][1],
        ];
        k = [bpa[0] / denom, bpa[1] / denom];
        // P = Q + A'P(A - BK)
        let acl = [
            [am[0][0] - bm[0] * k[0], am[0][1] - bm[0] * k[1]],
            [am[1][0] - bm[1] * k[0], am[1][1] - bm[1] * k[1]],
        ];
        let mut next = [[0.0; 2]; 2];
        for (i, row) in next.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                let mut s = if i == j { q[i] } else { 0.0 };
                for (l, am_l) in am.iter().enumerate() {
                    for (n, acl_n) in acl.iter().enumerate() {
                        s += am_l[i] * pm[l][n] * acl_n[j];
                    }
                }
                *cell = s;
            }
        }
        let change = (next[0][0] - pm[0][0]).abs() + (next[1][1] - pm[1][1]).abs();
        pm = next;
        if change < 1e-12 * (1.0 + pm[0][0].abs()) {
            break;
        }
    }
    k
}

/// MountainCar: push in the direction of motion, in proportion to the speed,
/// `a = clip(gain * v, -1, 1)`.
///
/// Work done is `power * sum(a v)` and the cost `0.1 sum(a^2)`, so an action proportional to
/// the velocity buys the most energy for its cost; a gain of 30 still reaches the goal
/// against the paper's wind. Its actions vary smoothly, unlike `sign(v)`, much as a trained
/// SAC policy's do.
#[derive(Debug, Clone, PartialEq)]
pub struct MountainCarVelocity {
    pub gain: f64,
}

impl MountainCarVelocity {
    pub fn new(_p: &MountainCarParams) -> Self {
        Self { gain: 30.0 }
    }
}

impl Controller for MountainCarVelocity {
    fn act(&self, obs: &[f64]) -> f64 {
        let [_, v] = *obs else { return 0.0 };
        (self.gain * v).clamp(-1.0, 1.0)
    }
}

/// The controller for each environment.
#[derive(Debug, Clone, PartialEq)]
pub enum Policy {
    Pendulum(PendulumSwingUp),
    MountainCar(MountainCarVelocity),
}

impl Policy {
    /// The controller designed for these (training) parameters.
    pub fn for_params(params: &EnvParams) -> Result<Self, SimError> {
        params.validate()?;
        Ok(match params {
            EnvParams::Pendulum(p) => Policy::Pendulum(PendulumSwingUp::new(p)),
            EnvParams::MountainCar(p) => Policy::MountainCar(MountainCarVelocity::new(p)),
        })
    }
}

impl Controller for Policy {
    fn act(&self, obs: &[f64]) -> f64 {
        match self {
            Policy::Pendulum(c) => c.act(obs),
            Policy::MountainCar(c) => c.act(obs),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lqr_gains_match_a_python_riccati_solve() {
        // numpy, iterating the same Riccati recursion 2000 times: [19.69321655, 5.26250008]
        let k = lqr_gains(&PendulumParams::default());
        assert!((k[0] - 19.693_216_55).abs() < 1e-6, "{k:?}");
        assert!((k[1] - 5.262_500_08).abs() < 1e-6, "{k:?}");
    }

    #[test]
    fn actions_stay_in_range_and_wrong_lengths_get_zero() {
        let c = PendulumSwingUp::new(&PendulumParams::default());
        for obs in [
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.3],
            [0.0, 1.0, -5.0],
            [0.9, 0.1, 8.0],
        ] {
            let u = c.act(&obs);
            assert!((-2.0..=2.0).contains(&u), "{obs:?}: {u}");
        }
        assert_eq!(c.act(&[1.0, 0.0]), 0.0);
        let m = MountainCarVelocity::new(&MountainCarParams::default());
        assert_eq!(m.act(&[-0.5, 0.01]), 0.3);
        assert_eq!(m.act(&[-0.5, -0.07]), -1.0);
        assert_eq!(m.act(&[]), 0.0);
    }
}
