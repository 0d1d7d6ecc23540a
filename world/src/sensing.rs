//! The obstacle's simulated sensor: the environment force F^e on each robot and whether it is
//! in contact.

use super::*;

/// The obstacle sensor: F^e_i = -(dV_o/dd)(x_i - x_o)/d_i, d_i, and the contact flag.
pub fn sense(x: &[f64; 3], obstacle: &[f64; 3], field: &ObstacleField) -> Sensed {
    let dx = Vector3::from(*x) - Vector3::from(*obstacle);
    let d = dx.norm();
    let fe = if field.in_contact(d) {
        -field.dv(d) * dx / d
    } else {
        Vector3::zeros()
    };
    Sensed {
        fe: fe.into(),
        obstacle_distance: d,
        in_contact: field.in_contact(d) as u32,
        reserved: 0,
    }
}

/// The wall sensor: the plane through x_o normal to x; d_i = |x_i - x_o| along x and
/// F^e_i = -(dV_o/dd) along the normal, away from the wall.
pub fn sense_wall(x: &[f64; 3], obstacle: &[f64; 3], field: &ObstacleField) -> Sensed {
    let along = x[0] - obstacle[0];
    let d = along.abs();
    let fe = if field.in_contact(d) {
        [-field.dv(d) * along.signum(), 0.0, 0.0]
    } else {
        [0.0; 3]
    };
    Sensed {
        fe,
        obstacle_distance: d,
        in_contact: field.in_contact(d) as u32,
        reserved: 0,
    }
}

/// The sensor of robot 0 held by a damper (F^e = -c_e v) or a spring (F^e = -k_e (x - x(0))).
pub fn held(env: Environment, s: &RobotState, anchor: &[f64; 3], sc: &Scenario) -> Sensed {
    let fe = match env {
        Environment::Damper => -sc.c_e * Vector3::from(s.v),
        Environment::Spring => -sc.k_e * (Vector3::from(s.x) - Vector3::from(*anchor)),
        Environment::Point | Environment::Wall => Vector3::zeros(),
    };
    Sensed {
        fe: fe.into(),
        obstacle_distance: f64::INFINITY,
        in_contact: 1,
        reserved: 0,
    }
}
