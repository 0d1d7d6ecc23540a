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
    let states: Vec<RobotState> = xs
        .iter()
        .map(|x| RobotState {
            x: (*x).into(),
            v: [0.0; 3],
        })
        .collect();
    check_spacing(s, &states)?;
    let obstacle = s.obstacle.unwrap_or_else(|| {
        let front = xs.iter().map(|x| x.x).fold(f64::NEG_INFINITY, f64::max);
        [front + s.obstacle_offset, xs[0].y, xs[0].z]
    });
    check_obstacle(s, &xs, obstacle)?;
    Ok((states, obstacle))
}

/// No two robots start within delta_s of each other; the first such pair (i < j) is named. The
/// pairs are found on a grid of cell size delta_s, linear in N, as every pair compared finds them.
fn check_spacing(s: &Scenario, states: &[RobotState]) -> Result<(), ScenarioError> {
    let mut near = protocol::near::Near::default();
    near.rebuild_all(states, s.delta_s);
    match near.pairs().next() {
        Some((i, j)) => Err(ScenarioError::TooClose {
            i,
            j,
            distance: protocol::near::distance(states, i, j),
            delta_s: s.delta_s,
        }),
        None => Ok(()),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The first pair (i < j) within delta_s, comparing every pair.
    fn first_too_close(xs: &[RobotState], delta_s: f64) -> Option<(usize, usize)> {
        let x = |i: usize| Vector3::from(xs[i].x);
        (0..xs.len())
            .flat_map(|i| (i + 1..xs.len()).map(move |j| (i, j)))
            .find(|&(i, j)| (x(i) - x(j)).norm() <= delta_s)
    }

    #[test]
    fn the_pair_named_too_close_is_the_first_of_every_pair_compared() {
        let (mut refused, mut found) = (0, 0);
        for seed in 1..=12 {
            let s = Scenario {
                robots: 343,
                spacing: Some(6.0),
                jitter: if seed % 2 == 0 { 1.6 } else { 0.4 },
                seed,
                ..Default::default()
            };
            let jittered = Scenario {
                delta_s: 0.0,
                ..s.clone()
            };
            let xs = initial_conditions(&Scenario {
                k_o: 0.0,
                ..jittered
            })
            .unwrap()
            .0;
            let want = first_too_close(&xs, s.delta_s);
            match initial_conditions(&s) {
                Err(ScenarioError::TooClose { i, j, distance, .. }) => {
                    assert_eq!(Some((i, j)), want, "seed {seed}");
                    assert!(distance <= s.delta_s);
                    refused += 1;
                }
                other => {
                    assert_eq!(want, None, "seed {seed}: {other:?}");
                    found += 1;
                }
            }
        }
        assert!(
            refused > 0 && found > 0,
            "{refused} refused, {found} accepted"
        );
    }
}
