//! The implicit (backward-Euler) discretization of the super-twisting algorithm, in the line
//! of Acary and Brogliato, *Implicit Euler numerical scheme and chattering-free implementation
//! of sliding mode systems* (Systems and Control Letters 59, 2010) and of Brogliato, Polyakov
//! and Efimov, *The implicit discretization of the super-twisting sliding-mode control
//! algorithm* (IEEE Transactions on Automatic Control, 2020); see also Brogliato and Polyakov,
//! *Digital implementation of sliding-mode control via the implicit method: a tutorial*
//! (International Journal of Robust and Nonlinear Control 31, 2021).
//!
//! The continuous law is the paper's eq. (23) on the nominal sliding dynamics `s' = Omega`:
//! `Omega = -k1 |s|^{1/2} sgn(s) + nu`, `nu' = -c2 sgn(s)` with `c2 = k2 / 2`, `sgn` the
//! set-valued sign (`sgn(0) = [-1, 1]`). Its backward-Euler step over `h` evaluates the
//! right-hand side at the end of the step, on the controller's own one-step model
//! `s~ = s_k + h Omega_k` (the perturbation is unknown, so it is left out of the model, as in
//! Acary and Brogliato's implementation):
//!
//! ```text
//! s~      = s_k + h (-k1 |s~|^{1/2} sigma + nu_{k+1})
//! nu_{k+1} = nu_k - h c2 sigma,          sigma in sgn(s~)
//! Omega_k = (s~ - s_k) / h = -k1 |s~|^{1/2} sigma + nu_{k+1}
//! ```
//!
//! With `a = s_k + h nu_k` and `g = h^2 c2` this is the generalized equation
//! `s~ + (h k1 |s~|^{1/2} + g) sgn(s~) ∋ a`, whose solution is unique and in closed form:
//!
//! - `|a| <= g`: `s~ = 0` and the multiplier is `sigma = a / g`, inside [-1, 1];
//! - `|a| > g`: `sigma = sgn(a)` and `x = |s~|^{1/2} >= 0` solves `x^2 + h k1 x = |a| - g`,
//!   `x = 2 (|a| - g) / (h k1 + sqrt(h^2 k1^2 + 4 (|a| - g)))` (the root written without
//!   cancellation, so it stays accurate when `h k1` dominates).
//!
//! On the sliding set (`|a| <= g`) the input is `Omega_k = -s_k / h = nu_{k+1}`: the step
//! cancels what the model sees, and the true sliding variable lands on `s_{k+1} = h p_k`, the
//! perturbation over one step (O(h)). The input then follows the perturbation smoothly
//! instead of switching `k1 |s|^{1/2}` sign by sign from one step to the next: no numerical
//! chattering. Without a step (`h = 0`) it reduces to the explicit law. The gains are the
//! paper's, unchanged.

/// One axis of the implicit super-twisting step: from `s_k` and `nu_k`, the input `Omega_k`
/// held over the step and `nu_{k+1}`. `c2` is the integral gain of `nu' = -c2 sgn(s)` (the
/// paper's `k2 / 2`).
pub fn step(s: f64, nu: f64, k1: f64, c2: f64, h: f64) -> (f64, f64) {
    let (_, sigma, x) = solve(s + h * nu, k1, c2, h);
    let nu_next = nu - h * c2 * sigma;
    (-k1 * x * sigma + nu_next, nu_next)
}

/// Solves `y + (h k1 |y|^{1/2} + h^2 c2) sgn(y) ∋ a` for `y`: returns `(y, sigma, |y|^{1/2})`
/// with `sigma` the selected element of `sgn(y)`.
pub fn solve(a: f64, k1: f64, c2: f64, h: f64) -> (f64, f64, f64) {
    let g = h * h * c2;
    if a.abs() <= g {
        // The set-valued branch: y = 0 and the multiplier takes up all of a.
        let sigma = if g > 0.0 { a / g } else { 0.0 };
        return (0.0, sigma, 0.0);
    }
    let sigma = a.signum();
    let c = a.abs() - g;
    let b = h * k1;
    let x = 2.0 * c / (b + (b * b + 4.0 * c).sqrt());
    (sigma * x * x, sigma, x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn zero_step_is_the_explicit_law() {
        let (omega, nu) = step(0.04, 0.3, 100.0, 50.0, 0.0);
        assert!((omega - (-100.0 * 0.2 + 0.3)).abs() < 1e-12);
        assert_eq!(nu, 0.3);
    }

    #[test]
    fn inside_the_set_valued_branch_the_step_lands_on_zero() {
        let h = 1e-3;
        // a = s + h nu = 1e-5 <= g = h^2 c2 = 5e-5.
        let (omega, nu) = step(1e-5, 0.0, 100.0, 50.0, h);
        assert!(
            (1e-5 + h * omega).abs() < 1e-15,
            "s~ = {}",
            1e-5 + h * omega
        );
        assert!((nu - (-1e-5 / h)).abs() < 1e-12);
        assert_eq!(step(0.0, 0.0, 100.0, 50.0, h), (0.0, 0.0));
    }

    proptest! {
        #[test]
        fn the_solution_satisfies_the_generalized_equation(
            a in -1e3f64..1e3, k1 in 1e-6f64..1e6, c2 in 1e-6f64..1e6, h in 1e-5f64..0.1,
        ) {
            let (y, sigma, x) = solve(a, k1, c2, h);
            prop_assert!(y.is_finite() && sigma.is_finite() && x >= 0.0);
            prop_assert!(sigma.abs() <= 1.0 + 1e-12);
            if y != 0.0 {
                prop_assert_eq!(sigma, y.signum());
            }
            let residual = y + (h * k1 * x + h * h * c2) * sigma - a;
            prop_assert!(residual.abs() <= 1e-9 * (1.0 + a.abs()), "residual {}", residual);
        }
    }
}
