//! The energy a coupling-scale change puts into the group, and who pays for it: one set of
//! formulas for the world's ledger and the robots' energy tanks, so that what the tanks pay is
//! what the ledger books as injected.
//!
//! A pair stores α_ij V(r_ij) within R and α_0 V(R) beyond. Over a step k → k+1 the scales
//! inject, on a pair within R at k+1, (α_ij(k+1) − α_ij(k)) V(r_ij(k+1)) (a *change*), and on a
//! pair that crosses R, ±(α_ij(k) − α_0) V(R) (a *crossing*: + entering, − leaving).
//!
//! Who pays (guarded mode):
//! - a change is split between the ends that publish at k+1, by each end's own move (the
//!   Shapley split of the two-player game), so that an end holding its scale pays nothing and an
//!   end that stops publishing pays nothing; one publishing end pays it all;
//! - a crossing is paid by the ends whose own scale set α_ij(k) (the lower one; both halves when
//!   they are equal). Those ends publish at k+1 whenever the crossing is not zero.
//!
//! Each end's bill is then bounded by what it alone decided: a change by (α' − ᾱ)⁺ V, with ᾱ its
//! own scale before (α_0 when it did not publish), and a crossing by (α_0 − α)⁺ V(R) leaving and
//! (α − α_0)⁺ V(R) entering, with α its own scale in effect. The tank reserves exactly these.

use crate::message::Scale;
use crate::model::edge_scale;

/// One end's own published α at k and at k+1 (None: not publishing).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Own {
    pub before: Option<f64>,
    pub after: Option<f64>,
}

/// α_ij from each end's own published α: [`edge_scale`]'s rule (the lower of those published,
/// α_0 if neither publishes), for α alone.
pub fn edge_alpha(a: Option<f64>, b: Option<f64>, alpha_0: f64) -> f64 {
    let scale = |alpha| Scale { alpha, gamma: 1.0 };
    edge_scale(a.map(scale), b.map(scale), alpha_0).alpha
}

/// A change on a pair within R at k+1: (α_ij(k+1) − α_ij(k)) V(r_ij(k+1)).
pub fn change(old: f64, new: f64, v: f64) -> f64 {
    if old == new { 0.0 } else { (new - old) * v }
}

/// A crossing of R between k and k+1: (α_ij(k) − α_0) V(R) entering, its negative leaving.
pub fn crossing(old: f64, alpha_0: f64, v_range: f64, entering: bool) -> f64 {
    let jump = (old - alpha_0) * v_range;
    if entering { jump } else { -jump }
}

/// End i's share of the α change on its edge with j, in units of V (multiply by V(r(k+1))).
pub fn change_share(i: Own, j: Own, alpha_0: f64) -> f64 {
    let e = |a: Option<f64>, b: Option<f64>| edge_alpha(a, b, alpha_0);
    match (i.after, j.after) {
        (None, _) => 0.0,
        (Some(_), None) => e(i.after, j.after) - e(i.before, j.before),
        (Some(_), Some(_)) => {
            let first = e(i.after, j.before) - e(i.before, j.before);
            let second = e(i.after, j.after) - e(i.before, j.after);
            0.5 * (first + second)
        }
    }
}

/// End i's share of a crossing of its pair with j: 1 when its own α at k set α_ij(k) alone, ½
/// when both ends set it, 0 otherwise.
pub fn crossing_share(i: Option<f64>, j: Option<f64>, alpha_0: f64) -> f64 {
    let Some(a) = i else {
        return 0.0;
    };
    let e = edge_alpha(i, j, alpha_0);
    match j {
        _ if a != e => 0.0,
        Some(b) if b == e => 0.5,
        _ => 1.0,
    }
}

/// What end i pays for a pair's step: its share of the change (when within R at k+1, with
/// V(r(k+1)) = `v`) and of the crossing (when `was != is`).
pub fn bill(
    i: Own,
    j: Own,
    (was, is): (bool, bool),
    (v, v_range): (f64, f64),
    alpha_0: f64,
) -> f64 {
    let mut total = 0.0;
    if is {
        let share = change_share(i, j, alpha_0);
        if share != 0.0 {
            total += share * v;
        }
    }
    if was != is {
        let share = crossing_share(i.before, j.before, alpha_0);
        if share != 0.0 {
            let old = edge_alpha(i.before, j.before, alpha_0);
            total += share * crossing(old, alpha_0, v_range, is);
        }
    }
    total
}

/// What a pair's step injects in all (the ledger's figure).
pub fn injected(
    i: Own,
    j: Own,
    (was, is): (bool, bool),
    (v, v_range): (f64, f64),
    alpha_0: f64,
) -> f64 {
    let old = edge_alpha(i.before, j.before, alpha_0);
    let mut total = 0.0;
    if is {
        total += change(old, edge_alpha(i.after, j.after, alpha_0), v);
    }
    if was != is {
        total += crossing(old, alpha_0, v_range, is);
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn own() -> impl Strategy<Value = Option<f64>> {
        prop_oneof![
            Just(None),
            Just(Some(30.0)),
            Just(Some(1.0)),
            (1.0f64..100.0).prop_map(Some),
        ]
    }

    /// Whether a pair's scales may stand: an end publishes α ≠ α_0 at k only if it publishes at
    /// k+1 too (it returns to α_0 before it stops), and stops only when the other end, if it
    /// publishes, is not above α_0 (it holds its edge down).
    fn may_stand(i: Own, j: Own, a0: f64) -> bool {
        let ok = |x: Own, y: Own| {
            x.after.is_some()
                || x.before
                    .is_none_or(|a| a == a0 && y.before.is_none_or(|b| b <= a0))
        };
        ok(i, j) && ok(j, i)
    }

    proptest! {
        #[test]
        fn both_bills_add_up_to_what_the_step_injects(
            (ib, ia, jb, ja) in (own(), own(), own(), own()),
            was in any::<bool>(), is in any::<bool>(), v in 0.0f64..50.0,
        ) {
            let a0 = 30.0;
            let (i, j) = (Own { before: ib, after: ia }, Own { before: jb, after: ja });
            prop_assume!(may_stand(i, j, a0));
            let vr = 3.0;
            let total = injected(i, j, (was, is), (v, vr), a0);
            let paid = bill(i, j, (was, is), (v, vr), a0) + bill(j, i, (was, is), (v, vr), a0);
            prop_assert!((total - paid).abs() <= 1e-12 * (1.0 + total.abs()), "{total} vs {paid}");
        }

        #[test]
        fn an_end_pays_at_most_what_it_alone_decided(
            (ib, ia, jb, ja) in (own(), own(), own(), own()), v in 0.0f64..50.0,
        ) {
            let a0 = 30.0;
            let (i, j) = (Own { before: ib, after: ia }, Own { before: jb, after: ja });
            prop_assume!(may_stand(i, j, a0));
            let vr = 3.0;
            let own_before = ib.unwrap_or(a0);
            let raise = ia.map_or(0.0, |a| (a - own_before).max(0.0)) * v;
            prop_assert!(bill(i, j, (true, true), (v, vr), a0) <= raise + 1e-12);
            let a = ib.unwrap_or(a0);
            prop_assert!(bill(i, j, (true, false), (v, vr), a0) <= (a0 - a).max(0.0) * vr + 1e-12);
            prop_assert!(
                bill(i, j, (false, true), (v, vr), a0)
                    <= (a - a0).max(0.0) * vr + raise + 1e-12
            );
        }
    }

    #[test]
    fn an_end_that_holds_or_stops_pays_nothing_for_its_neighbours_move() {
        let a0 = 30.0;
        let held = Own {
            before: Some(10.0),
            after: Some(10.0),
        };
        let raised = Own {
            before: Some(5.0),
            after: Some(20.0),
        };
        assert_eq!(change_share(held, raised, a0), 0.0);
        assert_eq!(change_share(raised, held, a0), 5.0);
        // Stopping from α_0 while the neighbour starts publishing a raise.
        let stops = Own {
            before: Some(a0),
            after: None,
        };
        let starts = Own {
            before: None,
            after: Some(60.0),
        };
        assert_eq!(change_share(stops, starts, a0), 0.0);
        assert_eq!(change_share(starts, stops, a0), 30.0);
    }

    #[test]
    fn a_weakened_edge_leaving_r_is_paid_by_the_end_that_weakened_it() {
        let a0 = 30.0;
        assert_eq!(crossing_share(Some(10.0), Some(20.0), a0), 1.0);
        assert_eq!(crossing_share(Some(20.0), Some(10.0), a0), 0.0);
        assert_eq!(crossing_share(Some(10.0), Some(10.0), a0), 0.5);
        assert_eq!(crossing_share(Some(10.0), None, a0), 1.0);
        assert_eq!(crossing_share(None, Some(10.0), a0), 0.0);
        let i = Own {
            before: Some(10.0),
            after: Some(10.0),
        };
        assert_eq!(bill(i, Own::default(), (true, false), (0.0, 2.0), a0), 40.0);
    }
}
