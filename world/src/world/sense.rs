//! What the world senses and measures of a state: the environment's force on every robot
//! (and the barrier of robots that are down), the trajectory's hash, the barycentre and the
//! obstacle distance.

use super::*;

impl World {
    /// Senses, hashes and measures the current state (tick `self.tick`).
    pub(super) fn observe_state(&mut self) {
        self.resense();
        self.measure_state();
    }

    /// Hashes and measures the current state (tick `self.tick`), once sensed.
    pub(super) fn measure_state(&mut self) {
        for s in &self.states {
            for c in s.x.iter().chain(&s.v) {
                self.hasher.update(&c.to_bits().to_le_bytes());
            }
        }
        let n = self.states.len() as f64;
        let mut bary = Vector3::zeros();
        for s in &self.states {
            bary += Vector3::from(s.x);
        }
        self.barycenter.push((bary / n).into());
        for s in &self.sensed {
            self.min_obstacle = self.min_obstacle.min(s.obstacle_distance);
        }
    }

    /// The simulated sensors at the current state: the environment, and robots that are down.
    pub(super) fn resense(&mut self) {
        self.sensed = match self.scenario.environment {
            Environment::Point => self
                .states
                .iter()
                .map(|s| sense(&s.x, &self.obstacle, &self.field))
                .collect(),
            Environment::Wall => self
                .states
                .iter()
                .map(|s| sense_wall(&s.x, &self.obstacle, &self.field))
                .collect(),
            env => {
                let mut sensed = vec![
                    Sensed {
                        fe: [0.0; 3],
                        obstacle_distance: f64::INFINITY,
                        in_contact: 0,
                        reserved: 0,
                    };
                    self.states.len()
                ];
                sensed[0] = held(env, &self.states[0], &self.anchor, &self.scenario);
                sensed
            }
        };
        self.sense_down();
    }

    /// A robot that is down is part of the environment: within δ_d, it and any other robot
    /// push each other apart with the barrier of the coupling at α_0, -α_0 κ(r) (x_j - x_i),
    /// sensed as F^e at both, so that no one runs into a robot whose controller is gone.
    fn sense_down(&mut self) {
        if self.up.iter().all(|&u| u) {
            return;
        }
        let a0 = self.scenario.alpha_0;
        let delta_d = self.scenario.delta_d;
        for i in (0..self.states.len()).filter(|&i| !self.up[i]) {
            let xi = Vector3::from(self.states[i].x);
            for j in 0..self.states.len() {
                if j == i || (!self.up[j] && j < i) {
                    continue;
                }
                let d = Vector3::from(self.states[j].x) - xi;
                let r = d.norm();
                if r >= delta_d {
                    continue;
                }
                let f = -a0 * self.coupling.kappa(r) * d;
                let fj = Vector3::from(self.sensed[j].fe) + f;
                let fi = Vector3::from(self.sensed[i].fe) - f;
                self.sensed[j].fe = fj.into();
                self.sensed[i].fe = fi.into();
            }
        }
    }
}
