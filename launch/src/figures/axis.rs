//! The ranges a figure's axes may take. plotters looks for an axis's key points in a loop that
//! never ends on a range with an end or a width past f64 (inf, NaN, −1e308..1e308), so every
//! range goes through here and a figure that cannot be drawn says why.

use std::ops::Range;

/// `lo..hi` for a linear axis: both ends and the width finite, `lo < hi`.
pub(crate) fn linear(axis: &str, lo: f64, hi: f64) -> Result<Range<f64>, String> {
    if lo.is_finite() && hi.is_finite() && (hi - lo).is_finite() && lo < hi {
        Ok(lo..hi)
    } else {
        Err(cannot(axis, lo, hi))
    }
}

/// `lo..hi` for a log axis: `0 < lo < hi` and `hi / lo` finite (plotters counts the decades
/// from that ratio).
pub(crate) fn log(axis: &str, lo: f64, hi: f64) -> Result<Range<f64>, String> {
    if lo > 0.0 && (hi / lo).is_finite() && lo < hi {
        Ok(lo..hi)
    } else {
        Err(cannot(axis, lo, hi))
    }
}

fn cannot(axis: &str, lo: f64, hi: f64) -> String {
    format!("its {axis} axis would run from {lo:e} to {hi:e}, which cannot be drawn")
}

/// `lo..hi` widened by `share` of its width on each side, where the result stays drawable;
/// else as given (for [`linear`] to judge).
pub(crate) fn padded(lo: f64, hi: f64, share: f64) -> (f64, f64) {
    let pad = share * (hi - lo);
    match (lo - pad, hi + pad) {
        (a, b) if a.is_finite() && b.is_finite() && (b - a).is_finite() => (a, b),
        _ => (lo, hi),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_range_past_f64_is_refused_naming_the_axis() {
        for (lo, hi) in [
            (0.0, f64::INFINITY),
            (f64::NAN, 1.0),
            (-1e308, 1e308),
            (1.0, 1.0),
            (2.0, 1.0),
        ] {
            let e = linear("y", lo, hi).unwrap_err();
            assert!(e.starts_with("its y axis would run from "), "{e}");
        }
        for (lo, hi) in [
            (0.0, 1.0),
            (-1.0, 1.0),
            (1.0, f64::INFINITY),
            (f64::NAN, 1.0),
            (1e-320, 1e300),
            (5e-5, f64::MAX),
        ] {
            assert!(log("y", lo, hi).is_err(), "{lo}..{hi}");
        }
        assert_eq!(linear("x", -1e307, 1e307), Ok(-1e307..1e307));
        assert_eq!(log("y", 1e-150, 1e150), Ok(1e-150..1e150));
    }

    #[test]
    fn padding_keeps_a_range_drawable() {
        assert_eq!(padded(0.0, 10.0, 0.05), (-0.5, 10.5));
        assert_eq!(padded(-8e307, 8e307, 0.05), (-8.8e307, 8.8e307));
        assert_eq!(padded(-1.7e308, 1.7e308, 0.05), (-1.7e308, 1.7e308));
    }

    /// plotters itself, with ranges these functions let through: its key points come back.
    #[test]
    fn plotters_finds_key_points_on_every_range_let_through() {
        use plotters::coord::combinators::{IntoLogRange, LogCoord};
        use plotters::coord::ranged1d::Ranged;
        use plotters::coord::types::RangedCoordf64;
        for (lo, hi) in [
            (-1e307, 1e307),
            (0.0, 1e-300),
            (1e15, 1e15 + 1.0),
            (-5.0, 5.0),
        ] {
            let r: RangedCoordf64 = linear("y", lo, hi).unwrap().into();
            assert!(!r.key_points(10usize).is_empty(), "{lo}..{hi}");
        }
        for (lo, hi) in [(1e-150, 1e150), (5e-5, 2e2), (1.0, 1.0 + 1e-12)] {
            let r: LogCoord<f64> = log("y", lo, hi).unwrap().log_scale().into();
            assert!(!r.key_points(10usize).is_empty(), "log {lo}..{hi}");
        }
    }
}
