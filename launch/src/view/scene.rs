//! One tick's 3-D scene as Foxglove's own `foxglove.SceneUpdate`: robots as spheres coloured by
//! the α in effect (ringed while in contact, grey while down), the obstacle with its δ_s and δ_d
//! shells (or the wall), edges within R, the barycentre and its path. Each mode draws in its own
//! frame, `<mode>`, placed beside the others under `world` ([`transforms`]).

use foxglove::messages::{
    Color, CubePrimitive, Duration, FrameTransform, FrameTransforms, LinePrimitive, Point3, Pose,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
    line_primitive::Type as LineType,
};
use protocol::shm::{SnapshotEntry, ViewEntry};
use protocol::{Environment, Mode, Near, RobotState, Scenario};
use world::view::ViewFrame;

/// The root frame of every mode's frame.
pub const ROOT_FRAME: &str = "world";

/// Robot sphere diameter, m.
const ROBOT_DIAMETER: f64 = 2.0;

/// The most points of the barycentre's path a frame carries (about 50 kB of them).
const PATH_POINTS: usize = 2048;

/// The scene's memory across frames: the barycentre's path and the neighbour grid.
#[derive(Debug, Default)]
pub struct SceneState {
    path: Vec<Point3>,
    near: Near,
    states: Vec<RobotState>,
}

/// Timestamp of simulated time t, s.
pub fn stamp(t: f64) -> Timestamp {
    let ns = (t.max(0.0) * 1e9).round() as u64;
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn v3(x: [f64; 3]) -> Vector3 {
    Vector3 {
        x: x[0],
        y: x[1],
        z: x[2],
    }
}

fn p3(x: [f64; 3]) -> Point3 {
    Point3 {
        x: x[0],
        y: x[1],
        z: x[2],
    }
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn pose(at: [f64; 3]) -> Pose {
    Pose {
        position: Some(v3(at)),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn sphere(at: [f64; 3], diameter: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(pose(at)),
        size: Some(v3([diameter; 3])),
        color: Some(color),
    }
}

/// α on a log scale from α_m (blue) through α_0 (green) to α_M (red).
pub fn alpha_color(alpha: f64, s: &Scenario) -> Color {
    let at = |a: f64| (a.max(s.alpha_min) / s.alpha_min).ln();
    let (lo, mid, hi) = (0.0, at(s.alpha_0), at(s.alpha_max));
    let x = at(alpha);
    if x <= mid {
        let f = if mid > lo { (x - lo) / (mid - lo) } else { 1.0 };
        rgba(0.1, 0.3 + 0.5 * f, 1.0 - 0.8 * f, 1.0)
    } else {
        let f = if hi > mid {
            ((x - mid) / (hi - mid)).min(1.0)
        } else {
            1.0
        };
        rgba(0.1 + 0.85 * f, 0.8 - 0.6 * f, 0.2 - 0.1 * f, 1.0)
    }
}

/// Where mode `mode`'s frame sits under [`ROOT_FRAME`]: the modes side by side along y, far
/// enough apart that formations and obstacle shells do not overlap.
pub fn mode_offset(s: &Scenario, mode: Mode) -> [f64; 3] {
    let side = (s.robots as f64).cbrt().ceil() * s.lattice_spacing();
    let gap = 2.0 * side + 4.0 * s.delta_d;
    let k = Mode::ALL.iter().position(|&m| m == mode).unwrap_or(0) as f64 - 1.0;
    [0.0, k * gap, 0.0]
}

/// The transform from [`ROOT_FRAME`] to the mode's frame.
pub fn transforms(s: &Scenario, mode: Mode, t: f64) -> FrameTransforms {
    FrameTransforms {
        transforms: vec![FrameTransform {
            timestamp: Some(stamp(t)),
            parent_frame_id: ROOT_FRAME.into(),
            child_frame_id: mode.as_str().into(),
            translation: Some(v3(mode_offset(s, mode))),
            rotation: pose([0.0; 3]).orientation,
        }],
    }
}

impl SceneState {
    /// The scene of one frame, in the mode's frame.
    pub fn update(
        &mut self,
        frame: &ViewFrame,
        s: &Scenario,
        mode: Mode,
        obstacle: [f64; 3],
    ) -> SceneUpdate {
        let t = frame.header.t;
        let entity = |id: &str| SceneEntity {
            timestamp: Some(stamp(t)),
            frame_id: mode.as_str().into(),
            id: id.into(),
            lifetime: Some(Duration::new(0, 0)),
            ..Default::default()
        };
        let mut robots = entity("robots");
        let mut contact = entity("contact");
        for r in &frame.robots {
            if r.status == SnapshotEntry::DOWN {
                robots
                    .spheres
                    .push(sphere(r.x, ROBOT_DIAMETER, rgba(0.55, 0.55, 0.55, 0.6)));
                continue;
            }
            robots
                .spheres
                .push(sphere(r.x, ROBOT_DIAMETER, alpha_color(r.alpha, s)));
            if r.contact != 0 {
                contact.spheres.push(sphere(
                    r.x,
                    2.0 * ROBOT_DIAMETER,
                    rgba(1.0, 0.85, 0.1, 0.35),
                ));
            }
        }
        let mut edges = entity("edges");
        edges.lines.push(LinePrimitive {
            r#type: LineType::LineList as i32,
            pose: Some(pose([0.0; 3])),
            thickness: 0.15,
            color: Some(rgba(0.5, 0.5, 0.5, 0.6)),
            points: self.edges(&frame.robots, s.range),
            ..Default::default()
        });
        let barycenter = self.barycenter(entity("barycenter"), &frame.robots);
        SceneUpdate {
            deletions: vec![],
            entities: vec![
                robots,
                contact,
                edges,
                environment(entity("environment"), s, obstacle),
                barycenter,
            ],
        }
    }

    /// The barycentre of the robots up, and its path so far: at most [`PATH_POINTS`] points,
    /// every other one dropped when it is full, so that a frame of a long run stays small (the
    /// path then drawn at half its resolution, its first and newest points kept).
    fn barycenter(&mut self, mut e: SceneEntity, robots: &[ViewEntry]) -> SceneEntity {
        let Some(b) = barycenter_of(robots) else {
            return e;
        };
        e.spheres.push(sphere(b, 1.0, rgba(1.0, 1.0, 1.0, 0.9)));
        if self
            .path
            .last()
            .is_none_or(|p| p.x != b[0] || p.y != b[1] || p.z != b[2])
        {
            if self.path.len() >= PATH_POINTS {
                let mut k = 0;
                self.path.retain(|_| {
                    k += 1;
                    k % 2 == 1
                });
            }
            self.path.push(p3(b));
        }
        e.lines.push(LinePrimitive {
            r#type: LineType::LineStrip as i32,
            pose: Some(pose([0.0; 3])),
            thickness: 0.2,
            color: Some(rgba(1.0, 1.0, 1.0, 0.7)),
            points: self.path.clone(),
            ..Default::default()
        });
        e
    }

    /// Both ends of every edge within R between robots up, as a line list.
    fn edges(&mut self, robots: &[ViewEntry], range: f64) -> Vec<Point3> {
        self.states.clear();
        self.states.extend(robots.iter().map(|r| RobotState {
            x: r.x,
            v: [0.0; 3],
        }));
        let up: Vec<bool> = robots
            .iter()
            .map(|r| r.status == SnapshotEntry::UP)
            .collect();
        self.near
            .rebuild_up(&self.states, &up, protocol::near::reach(range));
        let mut points = Vec::new();
        for (i, j) in self.near.pairs() {
            // The lists name the robots down too: they are no one's neighbour.
            if !(up[i] && up[j]) {
                continue;
            }
            if protocol::near::distance(&self.states, i, j) <= range {
                points.push(p3(robots[i].x));
                points.push(p3(robots[j].x));
            }
        }
        points
    }
}

/// The mean position of the robots up, if any.
pub fn barycenter_of(robots: &[ViewEntry]) -> Option<[f64; 3]> {
    let up: Vec<&ViewEntry> = robots
        .iter()
        .filter(|r| r.status == SnapshotEntry::UP)
        .collect();
    if up.is_empty() {
        return None;
    }
    let n = up.len() as f64;
    Some(up.iter().fold([0.0; 3], |a, r| {
        [a[0] + r.x[0] / n, a[1] + r.x[1] / n, a[2] + r.x[2] / n]
    }))
}

/// The environment: the point obstacle with its δ_s and δ_d shells, or the wall.
fn environment(mut e: SceneEntity, s: &Scenario, at: [f64; 3]) -> SceneEntity {
    if s.k_o == 0.0 {
        return e;
    }
    match s.environment {
        Environment::Point => {
            e.spheres.push(sphere(at, 1.0, rgba(0.1, 0.1, 0.1, 1.0)));
            e.spheres
                .push(sphere(at, 2.0 * s.delta_s, rgba(0.9, 0.2, 0.2, 0.25)));
            e.spheres
                .push(sphere(at, 2.0 * s.delta_d, rgba(0.9, 0.6, 0.2, 0.12)));
        }
        Environment::Wall => {
            let side = 4.0 * (s.robots as f64).cbrt().ceil() * s.lattice_spacing();
            e.cubes.push(CubePrimitive {
                pose: Some(pose(at)),
                size: Some(v3([0.5, side, side])),
                color: Some(rgba(0.3, 0.3, 0.3, 0.5)),
            });
        }
        Environment::Damper | Environment::Spring => {}
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(xs: &[[f64; 3]]) -> ViewFrame {
        ViewFrame {
            robots: xs
                .iter()
                .map(|&x| ViewEntry {
                    x,
                    alpha: 30.0,
                    ..Default::default()
                })
                .collect(),
            ..Default::default()
        }
    }

    #[test]
    fn edges_are_the_pairs_within_r_among_robots_up() {
        let s = Scenario::default();
        let xs: Vec<[f64; 3]> = (0..40)
            .map(|i| {
                let f = i as f64;
                [
                    7.3 * (f * 1.7).sin() * 6.0,
                    5.1 * f % 60.0,
                    (f * 0.37).cos() * 30.0,
                ]
            })
            .collect();
        let mut f = frame(&xs);
        f.robots[3].status = SnapshotEntry::DOWN;
        let mut state = SceneState::default();
        let got = state.edges(&f.robots, s.range);
        let mut want = 0;
        for i in 0..xs.len() {
            for j in i + 1..xs.len() {
                let d = (nalgebra::Vector3::from(xs[i]) - nalgebra::Vector3::from(xs[j])).norm();
                if d <= s.range && i != 3 && j != 3 {
                    want += 1;
                }
            }
        }
        assert!(want > 5, "the case has edges");
        assert_eq!(got.len(), 2 * want);
    }

    #[test]
    fn alpha_runs_blue_to_green_to_red_and_down_robots_are_grey() {
        let s = Scenario::default();
        let low = alpha_color(s.alpha_min, &s);
        let mid = alpha_color(s.alpha_0, &s);
        let high = alpha_color(s.alpha_max, &s);
        assert!(low.b > low.r && low.b > low.g);
        assert!(mid.g > mid.r && mid.g > mid.b);
        assert!(high.r > high.g && high.r > high.b);
        let mut f = frame(&[[0.0; 3], [1.0, 0.0, 0.0]]);
        f.robots[1].status = SnapshotEntry::DOWN;
        f.robots[0].contact = 1;
        let u = SceneState::default().update(&f, &s, Mode::Tunable, [50.0, 0.0, 0.0]);
        let robots = &u.entities[0];
        assert_eq!(robots.id, "robots");
        assert_eq!(robots.frame_id, "tunable");
        let grey = robots.spheres[1].color.unwrap();
        assert_eq!((grey.r, grey.g, grey.b), (0.55, 0.55, 0.55));
        assert_eq!(u.entities[1].spheres.len(), 1, "one contact shell");
    }

    #[test]
    fn the_modes_sit_apart_and_the_path_grows_with_the_barycentre() {
        let s = Scenario::default();
        let side = (s.robots as f64).cbrt().ceil() * s.lattice_spacing();
        let y: Vec<f64> = Mode::ALL.iter().map(|&m| mode_offset(&s, m)[1]).collect();
        assert!(y[1] - y[0] > 2.0 * side && y[2] - y[1] > 2.0 * side);
        let mut state = SceneState::default();
        for k in 0..3 {
            let f = frame(&[[k as f64, 0.0, 0.0], [k as f64 + 2.0, 0.0, 0.0]]);
            state.update(&f, &s, Mode::Nominal, [50.0, 0.0, 0.0]);
        }
        assert_eq!(state.path.len(), 3);
        assert_eq!(state.path[2].x, 3.0);
    }

    #[test]
    fn the_path_of_a_long_run_stays_bounded_from_its_start_to_its_newest_point() {
        let s = Scenario::default();
        let mut state = SceneState::default();
        let mut last = None;
        for k in 0..5 * PATH_POINTS {
            let x = k as f64;
            let f = frame(&[[x, 0.0, 0.0], [x + 2.0, 0.0, 0.0]]);
            last = Some(state.update(&f, &s, Mode::Nominal, [50.0, 0.0, 0.0]));
            assert!(state.path.len() <= PATH_POINTS, "{k}: {}", state.path.len());
        }
        let drawn = &last.unwrap().entities[4];
        assert_eq!(drawn.id, "barycenter");
        let points = &drawn.lines[0].points;
        assert!(points.len() > PATH_POINTS / 2, "{}", points.len());
        assert_eq!(points[0].x, 1.0, "the first barycentre");
        assert_eq!(
            points.last().unwrap().x,
            5.0 * PATH_POINTS as f64,
            "the newest"
        );
        assert!(points.windows(2).all(|w| w[0].x < w[1].x), "in order");
    }
}
