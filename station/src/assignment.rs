//! Which follower takes which slot of a fleet's next shape ([`crate::shapes`]): the
//! assignment of least total squared distance from each follower's slot in the shape before,
//! by the Hungarian method with potentials (Kuhn-Munkres; shortest augmenting paths, O(n^3)
//! at worst).
//!
//! Why squared distances: a change of shape moves every follower's offset along a straight
//! line from its old slot to its new one, all on the same schedule (the blend of
//! [`crate::formation`]). For such synchronised straight-line moves the assignment of least
//! total *squared* distance keeps the paths apart (Turpin, Michael and Kumar, "CAPT:
//! concurrent assignment and planning of trajectories for multiple robots", IJRR 2014): two
//! followers' distance at any moment is at least the smaller of their start and end
//! distances divided by sqrt 2, and no two paths cross. Slot order (follower j takes slot j of
//! every shape) gives no such bound: a wedge that turns into a line sends followers across
//! each other.

use nalgebra::Vector2;

/// For each point of `from`, the index of the point of `to` it takes, so that the sum of
/// squared distances is least; `from` and `to` have the same length. Deterministic: the
/// same points give the same assignment.
pub fn min_total_squared_distance(from: &[Vector2<f64>], to: &[Vector2<f64>]) -> Vec<usize> {
    assert_eq!(from.len(), to.len(), "as many slots as followers");
    hungarian(from.len(), |i, j| (from[i] - to[j]).norm_squared())
}

/// The least-cost perfect assignment of an `n` x `n` cost matrix given by `cost(row, col)`:
/// for each row, its column. Shortest augmenting paths with row and column potentials (the
/// classic O(n^3) form), 1-based internally with column 0 the free one.
pub fn hungarian(n: usize, cost: impl Fn(usize, usize) -> f64) -> Vec<usize> {
    let inf = f64::INFINITY;
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; n + 1];
    // owner[j]: the row assigned to column j (0: none).
    let mut owner = vec![0usize; n + 1];
    let mut way = vec![0usize; n + 1];
    let mut minv = vec![inf; n + 1];
    let mut used = vec![false; n + 1];
    for i in 1..=n {
        owner[0] = i;
        let mut j0 = 0;
        minv.fill(inf);
        used.fill(false);
        loop {
            used[j0] = true;
            let i0 = owner[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=n {
                if used[j] {
                    continue;
                }
                let cur = cost(i0 - 1, j - 1) - u[i0] - v[j];
                if cur < minv[j] {
                    minv[j] = cur;
                    way[j] = j0;
                }
                if minv[j] < delta {
                    delta = minv[j];
                    j1 = j;
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[owner[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if owner[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            owner[j0] = owner[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![0; n];
    for j in 1..=n {
        if owner[j] > 0 {
            out[owner[j] - 1] = j - 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn total(from: &[Vector2<f64>], to: &[Vector2<f64>], a: &[usize]) -> f64 {
        a.iter()
            .enumerate()
            .map(|(i, &j)| (from[i] - to[j]).norm_squared())
            .sum()
    }

    fn permutations(n: usize) -> Vec<Vec<usize>> {
        if n == 0 {
            return vec![vec![]];
        }
        let mut out = Vec::new();
        for p in permutations(n - 1) {
            for k in 0..n {
                let mut q = p.clone();
                q.insert(k, n - 1);
                out.push(q);
            }
        }
        out
    }

    #[test]
    fn followers_that_would_cross_keep_their_sides() {
        // Two followers side by side, sent to slots in the other order: swapped.
        let from = [Vector2::new(0.0, 1.0), Vector2::new(0.0, -1.0)];
        let to = [Vector2::new(1.0, -1.0), Vector2::new(1.0, 1.0)];
        assert_eq!(min_total_squared_distance(&from, &to), vec![1, 0]);
        assert_eq!(min_total_squared_distance(&[], &[]), Vec::<usize>::new());
    }

    proptest! {
        #[test]
        fn no_permutation_costs_less(
            pts in proptest::collection::vec((-5.0f64..5.0, -5.0f64..5.0, -5.0f64..5.0, -5.0f64..5.0), 1..7),
        ) {
            let from: Vec<_> = pts.iter().map(|p| Vector2::new(p.0, p.1)).collect();
            let to: Vec<_> = pts.iter().map(|p| Vector2::new(p.2, p.3)).collect();
            let a = min_total_squared_distance(&from, &to);
            let mut seen = a.clone();
            seen.sort_unstable();
            prop_assert_eq!(seen, (0..from.len()).collect::<Vec<_>>());
            let best = permutations(from.len())
                .iter()
                .map(|p| total(&from, &to, p))
                .fold(f64::INFINITY, f64::min);
            prop_assert!(total(&from, &to, &a) <= best + 1e-9);
        }
    }
}
