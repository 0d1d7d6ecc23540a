//! Initial conditions: the lattice, its jitter, and the obstacle placed ahead of the group.

use super::*;

/// The lattice dimensions for N robots: the smallest near-cubic (c, c-1, c-1), (c, c, c-1), (c, c, c).
pub fn lattice_dims(n: usize) -> [usize; 3] {
    let mut c = 1;
    while c * c * c < n {
        c += 1;
    }
    [[c, c - 1, c - 1], [c, c, c - 1], [c, c, c]]
        .into_iter()
        .find(|d| d[0] * d[1] * d[2] >= n)
        .expect("c^3 >= n")
}

/// Initial positions (jittered lattice, barycentre at the origin, zero velocity) and the obstacle x_o.
pub fn initial_conditions(s: &Scenario) -> Result<(Vec<RobotState>, [f64; 3]), ScenarioError> {
    let [nx, ny, _] = lattice_dims(s.robots);
    let spacing = s.lattice_spacing();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed);
    let mut jitter = || {
        if s.jitter > 0.0 {
            rng.random_range(-s.jitter..=s.jitter)
        } else {
            0.0
        }
    };
    let mut xs: Vec<Vector3<f64>> = (0..s.robots)
        .map(|i| {
            let idx = [i % nx, (i / nx) % ny, i / (nx * ny)];
            let mut x = Vector3::zeros();
            for (c, k) in idx.iter().enumerate() {
                x[c] = spacing * *k as f64 + jitter();
            }
            x
        })
        .collect();
    let bary = xs.iter().sum::<Vector3<f64>>() / s.robots as f64;
    for x in &mut xs {
        *x -= bary;
    }
    for i in 0..xs.len() {
        for j in i + 1..xs.len() {
            let r = (xs[i] - xs[j]).norm();
            if r <= s.delta_s {
                return Err(ScenarioError::TooClose {
                    i,
                    j,
                    distance: r,
                    delta_s: s.delta_s,
                });
            }
        }
    }
    let obstacle = s.obstacle.unwrap_or_else(|| {
        let front = xs.iter().map(|x| x.x).fold(f64::NEG_INFINITY, f64::max);
        [front + s.obstacle_offset, xs[0].y, xs[0].z]
    });
    check_obstacle(s, &xs, obstacle)?;
    let states = xs
        .into_iter()
        .map(|x| RobotState {
            x: x.into(),
            v: [0.0; 3],
        })
        .collect();
    Ok((states, obstacle))
}

/// A point obstacle must start outside the group and out of contact; a wall, out of contact.
pub(crate) fn check_obstacle(
    s: &Scenario,
    xs: &[Vector3<f64>],
    o: [f64; 3],
) -> Result<(), ScenarioError> {
    if s.k_o == 0.0 || !matches!(s.environment, Environment::Point | Environment::Wall) {
        return Ok(());
    }
    let field = ObstacleField::new(s);
    let nearest = xs
        .iter()
        .enumerate()
        .map(|(i, x)| {
            let se = match s.environment {
                Environment::Wall => sense_wall(&(*x).into(), &o, &field),
                _ => sense(&(*x).into(), &o, &field),
            };
            (i, se.obstacle_distance, se.contact())
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("at least two robots");
    let err = |reason| ScenarioError::ObstacleInside {
        obstacle: o,
        robot: nearest.0,
        distance: nearest.1,
        delta_d: s.delta_d,
        reason,
    };
    if nearest.2 {
        return Err(err("touches the group at the start"));
    }
    if s.environment == Environment::Point {
        let inside = (0..3).all(|c| {
            let lo = xs.iter().map(|x| x[c]).fold(f64::INFINITY, f64::min);
            let hi = xs.iter().map(|x| x[c]).fold(f64::NEG_INFINITY, f64::max);
            lo < o[c] && o[c] < hi
        });
        if inside {
            return Err(err("lies inside the group"));
        }
    }
    Ok(())
}
