//! A scenario's range constraints: every field checked before anything starts, the first
//! violation named with its field, its value and the rule.

use super::{Scenario, ScenarioError};

impl Scenario {
    /// Checks every range constraint; the first violation names its field and value.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.check_numbers()?;
        self.check_signs()?;
        self.check_orders()?;
        self.check_steps()
    }

    /// Every number finite, the spacing and obstacle well-formed, a sensible number of robots.
    fn check_numbers(&self) -> Result<(), ScenarioError> {
        let finite = [
            ("delta_s", self.delta_s),
            ("delta_d", self.delta_d),
            ("range", self.range),
            ("alpha_0", self.alpha_0),
            ("kappa_d", self.kappa_d),
            ("delta", self.delta),
            ("alpha_min", self.alpha_min),
            ("alpha_max", self.alpha_max),
            ("mass", self.mass),
            ("b", self.b),
            ("beta", self.beta),
            ("f_c", self.f_c),
            ("k_o", self.k_o),
            ("t_bar", self.t_bar),
            ("dt", self.dt),
            ("duration", self.duration),
            ("beta_d", self.beta_d),
            ("delta_v", self.delta_v),
            ("gamma_min", self.gamma_min),
            ("gamma_max", self.gamma_max),
            ("jitter", self.jitter),
            ("obstacle_offset", self.obstacle_offset),
            ("c_e", self.c_e),
            ("k_e", self.k_e),
            ("tank_initial", self.tank_initial),
            ("tank_max", self.tank_max),
            ("tank_fill", self.tank_fill),
        ];
        for (field, value) in finite {
            if !value.is_finite() {
                return Err(fail(field, value, "is not a finite number"));
            }
        }
        if let Some(s) = self.spacing
            && !(s.is_finite() && s > 0.0)
        {
            return Err(fail("spacing", s, "must be a positive number"));
        }
        if let Some(o) = self.obstacle
            && o.iter().any(|c| !c.is_finite())
        {
            return Err(ScenarioError::OutOfRange {
                field: "obstacle",
                value: format!("{o:?}"),
                reason: "must be three finite numbers".into(),
            });
        }
        if self.robots < 2 {
            return Err(ScenarioError::OutOfRange {
                field: "robots",
                value: self.robots.to_string(),
                reason: "must be at least 2".into(),
            });
        }
        if self.robots > 1 << 20 {
            return Err(ScenarioError::OutOfRange {
                field: "robots",
                value: self.robots.to_string(),
                reason: "must be at most 1048576".into(),
            });
        }
        Ok(())
    }

    /// What must be positive, and what must not be negative.
    fn check_signs(&self) -> Result<(), ScenarioError> {
        let positive = [
            ("mass", self.mass),
            ("dt", self.dt),
            ("duration", self.duration),
            ("t_bar", self.t_bar),
            ("delta", self.delta),
            ("delta_v", self.delta_v),
            ("alpha_0", self.alpha_0),
            ("alpha_min", self.alpha_min),
        ];
        for (field, value) in positive {
            if value <= 0.0 {
                return Err(fail(field, value, "must be positive"));
            }
        }
        let non_negative = [
            ("delta_s", self.delta_s),
            ("b", self.b),
            ("beta", self.beta),
            ("k_o", self.k_o),
            ("kappa_d", self.kappa_d),
            ("beta_d", self.beta_d),
            ("gamma_min", self.gamma_min),
            ("jitter", self.jitter),
            ("c_e", self.c_e),
            ("k_e", self.k_e),
            ("tank_initial", self.tank_initial),
            ("tank_max", self.tank_max),
        ];
        for (field, value) in non_negative {
            if value < 0.0 {
                return Err(fail(field, value, "must not be negative"));
            }
        }
        Ok(())
    }

    /// The orderings between fields: δ_s < δ_d < R, α_m ≤ α_0 ≤ α_M, the tanks, dt against
    /// T̄ and the duration.
    fn check_orders(&self) -> Result<(), ScenarioError> {
        self.check_distances()?;
        self.check_scales()?;
        self.check_tanks()?;
        self.check_times()
    }

    /// δ_s < δ_d < R, and the lattice: jitter below its spacing, at most 1e6 m.
    fn check_distances(&self) -> Result<(), ScenarioError> {
        if self.delta_d <= self.delta_s {
            return Err(fail(
                "delta_d",
                self.delta_d,
                format!("must be greater than delta_s = {}", num(self.delta_s)),
            ));
        }
        if self.range <= self.delta_d {
            return Err(fail(
                "range",
                self.range,
                format!("must be greater than delta_d = {}", num(self.delta_d)),
            ));
        }
        if self.jitter >= self.lattice_spacing() {
            return Err(fail(
                "jitter",
                self.jitter,
                format!(
                    "must be smaller than the lattice spacing {}",
                    num(self.lattice_spacing())
                ),
            ));
        }
        if self.lattice_spacing() > 1e6 {
            return Err(fail(
                "spacing",
                self.lattice_spacing(),
                "must be at most 1e6 m",
            ));
        }
        Ok(())
    }

    /// α_m < α_M, α_0 in [α_m, α_M]; γ_m < γ_M, and γ_m > 0 when γ is tuned.
    fn check_scales(&self) -> Result<(), ScenarioError> {
        if self.alpha_max <= self.alpha_min {
            return Err(fail(
                "alpha_max",
                self.alpha_max,
                format!("must be greater than alpha_min = {}", num(self.alpha_min)),
            ));
        }
        if !(self.alpha_min..=self.alpha_max).contains(&self.alpha_0) {
            return Err(fail(
                "alpha_0",
                self.alpha_0,
                format!(
                    "must lie in [alpha_min, alpha_max] = [{}, {}]",
                    num(self.alpha_min),
                    num(self.alpha_max)
                ),
            ));
        }
        if self.gamma_tuning && self.gamma_min <= 0.0 {
            return Err(fail(
                "gamma_min",
                self.gamma_min,
                "must be positive when gamma_tuning is on",
            ));
        }
        if self.gamma_max <= self.gamma_min {
            return Err(fail(
                "gamma_max",
                self.gamma_max,
                format!("must be greater than gamma_min = {}", num(self.gamma_min)),
            ));
        }
        Ok(())
    }

    /// The tank's fill share in [0, 1], its initial energy at most its capacity.
    fn check_tanks(&self) -> Result<(), ScenarioError> {
        if !(0.0..=1.0).contains(&self.tank_fill) {
            return Err(fail("tank_fill", self.tank_fill, "must be between 0 and 1"));
        }
        if self.tank_initial > self.tank_max {
            return Err(fail(
                "tank_initial",
                self.tank_initial,
                format!("must not exceed tank_max = {}", num(self.tank_max)),
            ));
        }
        Ok(())
    }

    /// T̄ and the duration at least dt, and at most 2^32 ticks.
    fn check_times(&self) -> Result<(), ScenarioError> {
        if self.t_bar < self.dt {
            return Err(fail(
                "t_bar",
                self.t_bar,
                format!("must not be shorter than dt = {}", num(self.dt)),
            ));
        }
        if self.duration < self.dt {
            return Err(fail(
                "duration",
                self.duration,
                format!("must not be shorter than dt = {}", num(self.dt)),
            ));
        }
        if self.ticks() > 1 << 32 {
            return Err(fail(
                "duration",
                self.duration,
                format!("gives more than 2^32 ticks at dt = {}", num(self.dt)),
            ));
        }
        Ok(())
    }

    /// The damping and the environment's spring against dt: one step of semi-implicit Euler
    /// multiplies a velocity damped by c by 1 − dt c / m, so beyond dt c / m = 2 every step
    /// amplifies what it should damp (and an undamped spring k beyond dt √(k / m) = 2). A
    /// coupled pair's relative velocity is damped by b + 2 γ β, γ up to γ_M when it is tuned.
    fn check_steps(&self) -> Result<(), ScenarioError> {
        let per_mass = self.dt / self.mass;
        // γ is 1 until a robot tunes it, then within [γ_m, γ_M].
        let (gamma_top, pair) = if self.gamma_tuning {
            let pair = "a coupled pair's relative velocity by c = b + 2 γ_M β";
            (self.gamma_max.max(1.0), pair)
        } else {
            (1.0, "a coupled pair's relative velocity by c = b + 2 β")
        };
        let held = match self.environment {
            super::Environment::Damper => self.c_e,
            _ => 0.0,
        };
        let dampings = [
            ("b", self.b, self.b, "a robot's velocity by c = b"),
            (
                "beta",
                self.beta,
                self.b + 2.0 * gamma_top * self.beta,
                pair,
            ),
            (
                "c_e",
                self.c_e,
                self.b + held,
                "the held robot's velocity by c = b + c_e",
            ),
        ];
        for (field, value, c, what) in dampings {
            if per_mass * c > 2.0 {
                return Err(fail(
                    field,
                    value,
                    format!(
                        "damps {what}, and dt c / mass = {} is above 2: each step of dt = {} would amplify it",
                        num(per_mass * c),
                        num(self.dt)
                    ),
                ));
            }
        }
        // f_i = (κ_d Δ - α |S_i|)^2 is at least (κ_d Δ)^2 for a robot presenting no coupling.
        if !(self.kappa_d * self.delta).powi(2).is_finite() {
            return Err(fail(
                "kappa_d",
                self.kappa_d,
                format!(
                    "makes κ_d Δ = {} with delta = {}, whose square, the cost f_i of a robot in contact presenting no coupling, is past the range of f64 numbers",
                    num(self.kappa_d * self.delta),
                    num(self.delta)
                ),
            ));
        }
        let spring = self.dt * (self.k_e / self.mass).sqrt();
        if self.environment == super::Environment::Spring && spring >= 2.0 {
            return Err(fail(
                "k_e",
                self.k_e,
                format!(
                    "makes dt √(k_e / mass) = {}, at least 2: each step of dt = {} would amplify the held robot's oscillation",
                    num(spring),
                    num(self.dt)
                ),
            ));
        }
        Ok(())
    }
}

/// An out-of-range field, with its value and the rule it breaks.
fn fail(field: &'static str, value: f64, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::OutOfRange {
        field,
        value: num(value),
        reason: reason.into(),
    }
}

/// A number as a message gives it: as written for everyday magnitudes (`0.005`, `4`), in
/// exponent form for very small or large ones (`1e-300`), where the plain form runs to hundreds
/// of digits.
pub fn num(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-6..1e15).contains(&x.abs()) {
        x.to_string()
    } else {
        format!("{x:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refusal(set: &str) -> String {
        let b = crate::ScenarioBuilder::from_preset("paper-64").unwrap();
        let s = b.set(set).unwrap().build().unwrap_err().to_string();
        assert!(!s.contains('\n'), "one line: {s}");
        s
    }

    #[test]
    fn numbers_read_as_written_and_extremes_in_exponent_form() {
        assert_eq!(
            refusal("delta_d=4"),
            "delta_d = 4 must be greater than delta_s = 5"
        );
        assert_eq!(
            refusal("dt=1e-300"),
            "duration = 150 gives more than 2^32 ticks at dt = 1e-300"
        );
        assert_eq!(num(0.005), "0.005");
        assert_eq!(
            refusal("beta=1e100"),
            "beta = 1e100 damps a coupled pair's relative velocity by c = b + 2 β, and dt c / mass = 1e98 is above 2: each step of dt = 0.005 would amplify it"
        );
        assert_eq!(num(-2.5e20), "-2.5e20");
        assert_eq!(num(f64::NAN), "NaN");
    }

    /// paper-64 with `sets` (`--set` pairs), built and validated: the first violation's line.
    fn paper_with(sets: &[&str]) -> Result<(), String> {
        let mut b = crate::ScenarioBuilder::from_preset("paper-64").unwrap();
        for set in sets {
            b = b.set(set).unwrap();
        }
        b.build().map(|_| ()).map_err(|e| e.to_string())
    }

    /// Each damping is allowed up to dt c / mass = 2 and refused beyond, naming its field; the
    /// spring up to dt √(k_e / mass) < 2. paper-64: dt = 0.005, mass = 1, b = 0.5, β = 0.5.
    #[test]
    fn a_damping_that_a_step_would_amplify_is_refused() {
        let field = |sets: &[&str]| {
            paper_with(sets)
                .unwrap_err()
                .split(' ')
                .next()
                .unwrap()
                .to_string()
        };
        assert_eq!(paper_with(&["b=400", "beta=0"]), Ok(()));
        assert_eq!(field(&["b=400.001", "beta=0"]), "b");
        // b + 2 β = 400 with b = 0.5.
        assert_eq!(paper_with(&["beta=199.75"]), Ok(()));
        assert_eq!(field(&["beta=199.76"]), "beta");
        // Tuned, γ up to γ_M = 10: b + 20 β = 400.
        assert_eq!(
            paper_with(&["gamma_tuning=true", "gamma_min=0.1", "beta=19.975"]),
            Ok(())
        );
        assert_eq!(
            field(&["gamma_tuning=true", "gamma_min=0.1", "beta=19.98"]),
            "beta"
        );
        // c_e counts only where a damper holds robot 0.
        assert_eq!(paper_with(&["c_e=1000"]), Ok(()));
        assert_eq!(paper_with(&["environment=\"damper\"", "c_e=399.5"]), Ok(()));
        assert_eq!(field(&["environment=\"damper\"", "c_e=399.6"]), "c_e");
        // dt √(k_e / mass) = 2 at k_e = 160,000.
        assert_eq!(
            paper_with(&["environment=\"spring\"", "k_e=159999"]),
            Ok(())
        );
        assert_eq!(field(&["environment=\"spring\"", "k_e=160000"]), "k_e");
        assert_eq!(paper_with(&["k_e=1e9"]), Ok(()));
    }

    /// κ_d Δ up to √f64::MAX (about 1.34e154) is allowed: the cost of a robot presenting no
    /// coupling, (κ_d Δ)², stays finite. paper-64: Δ = 1.
    #[test]
    fn a_desired_stiffness_whose_cost_leaves_f64_is_refused() {
        assert_eq!(paper_with(&["kappa_d=1.3e154"]), Ok(()));
        let e = paper_with(&["kappa_d=1.4e154"]).unwrap_err();
        assert!(
            e.starts_with("kappa_d = 1.4e154 makes κ_d Δ = 1.4e154"),
            "{e}"
        );
        assert_eq!(paper_with(&["kappa_d=1e150", "delta=100"]), Ok(()));
        let e = paper_with(&["kappa_d=1e150", "delta=1e5"]).unwrap_err();
        assert!(e.contains("with delta = 100000"), "{e}");
    }
}
