//! Nonlinear least squares and the paper's fits.
//!
//! * A small bounded **Levenberg–Marquardt** solver over nalgebra's `DMatrix`/`DVector`
//!   ([`lm_fit`], [`lm_fit_with_jacobian`]) returning parameters, their standard errors from the
//!   covariance `s² (JᵀJ)⁻¹` with `s² = SSR/(n − p)`, the SSR, the iteration count and a
//!   convergence flag.
//! * Straight-line fits ([`linear_fit`], [`weighted_linear_fit`]).
//! * The centroid rise of the paper,
//!   `y′_G(t′) = y′_G0 + (y′_Gf − y′_G0)[1 − exp(−t′/τ_c)]` ([`fit_centroid`]).
//! * The steady segregation profile of Gray & Chugunov (2006) in its numerically stable form
//!   (docs/physics.md §3) ([`concentration_small`], [`concentration_large`], [`fit_peclet`],
//!   [`centroid_from_pe`]).
//! * The rheology laws `μ(I) = μ_s + (μ_m − μ_s)/(1 + I₀/I)` and `φ(I) = φ_max − b Iⁿ`
//!   ([`fit_mu_i`], [`fit_phi_i`]), the paper's volume-average mixture rule and its parameter table.
//!
//! Everything here is deterministic: no random numbers, no hash maps, fixed summation order.

use nalgebra::{DMatrix, DVector, Dyn, SVD};
use serde::{Deserialize, Serialize};
use thiserror::Error;

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// Why a fit failed.
#[derive(Debug, Clone, PartialEq, Error, Serialize)]
pub enum FitError {
    /// Fewer data points than the fit needs (a fit of `p` parameters needs at least `p + 1`).
    #[error("too few points for the fit: need at least {needed}, got {got}")]
    TooFewPoints {
        /// Minimum number of points.
        needed: usize,
        /// Number of points given.
        got: usize,
    },
    /// Two input arrays that must pair up have different lengths.
    #[error("input arrays differ in length: {left} vs {right}")]
    LengthMismatch {
        /// Length of the first array.
        left: usize,
        /// Length of the second array.
        right: usize,
    },
    /// A NaN or infinity in the input data, the initial parameters, the residuals or the Jacobian.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which quantity was not finite.
        what: String,
    },
    /// The Jacobian is rank-deficient (a parameter is not determined by the data), so the
    /// covariance `s² (JᵀJ)⁻¹` does not exist.
    #[error("singular Jacobian: {reason}")]
    SingularJacobian {
        /// What was found.
        reason: String,
    },
    /// The iteration limit was reached before any convergence test was met.
    #[error("no convergence after {iterations} iterations (SSR = {ssr:e})")]
    NoConvergence {
        /// Iterations performed.
        iterations: usize,
        /// Sum of squared residuals at the last accepted parameters.
        ssr: f64,
    },
    /// An argument outside its allowed range (bounds, weights, `f̄`, `I ≤ 0`, …).
    #[error("invalid input: {0}")]
    InvalidInput(String),
}

fn check_finite(what: &str, v: &[f64]) -> Result<(), FitError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(FitError::NonFinite {
            what: what.to_string(),
        })
    }
}

fn check_pair(x: &[f64], y: &[f64], needed: usize) -> Result<(), FitError> {
    if x.len() != y.len() {
        return Err(FitError::LengthMismatch {
            left: x.len(),
            right: y.len(),
        });
    }
    if x.len() < needed {
        return Err(FitError::TooFewPoints {
            needed,
            got: x.len(),
        });
    }
    check_finite("x data", x)?;
    check_finite("y data", y)
}

// ---------------------------------------------------------------------------------------------
// Levenberg–Marquardt
// ---------------------------------------------------------------------------------------------

/// Settings of the Levenberg–Marquardt solver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmOptions {
    /// Maximum number of outer iterations (Jacobian evaluations).
    pub max_iter: usize,
    /// Converged when an accepted step reduces the SSR, actually and as predicted by the linear
    /// model, by at most `ftol · SSR`.
    pub ftol: f64,
    /// Converged when every component of the proposed step satisfies `|δᵢ| ≤ xtol (|pᵢ| + xtol)`.
    pub xtol: f64,
    /// Converged when `maxᵢ |(Jᵀr)ᵢ| / (‖Jᵢ‖ ‖r‖) ≤ gtol` over the free parameters (the cosine of
    /// the angle between the residual and each Jacobian column).
    pub gtol: f64,
    /// Initial damping, relative to the column-scaled `JᵀJ` (whose diagonal is ≤ 1).
    pub lambda0: f64,
    /// Relative forward-difference step `h = fd_rel_step · |pᵢ|` (`fd_rel_step` if `pᵢ = 0`);
    /// used only by [`lm_fit`].
    pub fd_rel_step: f64,
    /// Optional box constraints `(lower, upper)` for each parameter (use ±∞ for none). Handled by
    /// projection: the trial point is clamped into the box, and a parameter sitting on a bound
    /// whose gradient points outwards is frozen for that iteration (a projected LM step).
    pub bounds: Option<Vec<(f64, f64)>>,
    /// If true (the default), reaching `max_iter` returns [`FitError::NoConvergence`]; if false it
    /// returns the last iterate with `converged = false`.
    pub fail_on_no_convergence: bool,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iter: 200,
            ftol: 1e-15,
            xtol: 1e-12,
            gtol: 1e-13,
            lambda0: 1e-3,
            fd_rel_step: f64::EPSILON.sqrt(),
            bounds: None,
            fail_on_no_convergence: true,
        }
    }
}

/// Which test stopped the solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Termination {
    /// The residual vector is exactly zero.
    ZeroResidual,
    /// The relative SSR reduction fell below `ftol`.
    SmallReduction,
    /// The step fell below `xtol`.
    SmallStep,
    /// The gradient cosine fell below `gtol` (or every parameter is frozen on a bound).
    SmallGradient,
    /// `max_iter` was reached (only with `fail_on_no_convergence = false`).
    MaxIterations,
}

/// Result of a Levenberg–Marquardt fit.
#[derive(Debug, Clone, Serialize)]
pub struct LmResult {
    /// Fitted parameters.
    pub params: Vec<f64>,
    /// Standard errors `sqrt(diag(s² (JᵀJ)⁻¹))`, with `s² = SSR/(n − p)` and `J` evaluated at the
    /// solution (parameters on a bound get the unconstrained value).
    pub std_errors: Vec<f64>,
    /// The covariance matrix `s² (JᵀJ)⁻¹`, row-major `p × p`.
    pub covariance: Vec<Vec<f64>>,
    /// Sum of squared residuals at the solution.
    pub ssr: f64,
    /// Number of residuals `n`.
    pub n_points: usize,
    /// Degrees of freedom `n − p`.
    pub dof: usize,
    /// Outer iterations (Jacobian evaluations) performed.
    pub iterations: usize,
    /// Residual evaluations performed (excluding those of the finite-difference Jacobian).
    pub evaluations: usize,
    /// Whether a convergence test was met.
    pub converged: bool,
    /// Which test stopped the iteration.
    pub termination: Termination,
}

/// Levenberg–Marquardt fit with a **forward-difference** Jacobian.
///
/// Minimises `SSR(p) = Σᵢ rᵢ(p)²` starting from `p0`. `residual(p)` returns the residual vector
/// (its length `n` must not change between calls). See [`LmOptions`] for the stopping rules and
/// the bounds, and [`LmResult`] for what is returned.
pub fn lm_fit<R>(residual: R, p0: &[f64], opts: &LmOptions) -> Result<LmResult, FitError>
where
    R: Fn(&DVector<f64>) -> DVector<f64>,
{
    let h_rel = opts.fd_rel_step;
    let bounds = opts.bounds.clone();
    let jac = |p: &DVector<f64>, r0: &DVector<f64>| -> DMatrix<f64> {
        let mut j = DMatrix::zeros(r0.len(), p.len());
        let mut q = p.clone();
        for k in 0..p.len() {
            let mut h = h_rel * p[k].abs();
            if h == 0.0 {
                h = h_rel;
            }
            if let Some(b) = &bounds {
                if p[k] + h > b[k].1 {
                    h = -h;
                }
            }
            q[k] = p[k] + h;
            let h_eff = q[k] - p[k];
            let rk = residual(&q);
            q[k] = p[k];
            let mut col = j.column_mut(k);
            for (c, (a, b)) in col.iter_mut().zip(rk.iter().zip(r0.iter())) {
                *c = (a - b) / h_eff;
            }
        }
        j
    };
    lm_core(&residual, &jac, p0, opts)
}

/// Levenberg–Marquardt fit with an **analytic** Jacobian `jacobian(p)`, an `n × p` matrix with
/// `J[i][k] = ∂rᵢ/∂p_k`. Otherwise as [`lm_fit`].
pub fn lm_fit_with_jacobian<R, J>(
    residual: R,
    jacobian: J,
    p0: &[f64],
    opts: &LmOptions,
) -> Result<LmResult, FitError>
where
    R: Fn(&DVector<f64>) -> DVector<f64>,
    J: Fn(&DVector<f64>) -> DMatrix<f64>,
{
    let jac = |p: &DVector<f64>, _r: &DVector<f64>| jacobian(p);
    lm_core(&residual, &jac, p0, opts)
}

fn clamp_into(p: &mut DVector<f64>, bounds: &Option<Vec<(f64, f64)>>) {
    if let Some(b) = bounds {
        for (x, &(lo, hi)) in p.iter_mut().zip(b.iter()) {
            *x = x.clamp(lo, hi);
        }
    }
}

fn column_norms(j: &DMatrix<f64>) -> Vec<f64> {
    j.column_iter().map(|c| c.norm()).collect()
}

/// `s² (JᵀJ)⁻¹` from an SVD of the column-scaled Jacobian.
fn covariance(j: &DMatrix<f64>, s2: f64) -> Result<DMatrix<f64>, FitError> {
    let p = j.ncols();
    let norms = column_norms(j);
    if let Some(k) = norms.iter().position(|&c| c == 0.0 || !c.is_finite()) {
        return Err(FitError::SingularJacobian {
            reason: format!("column {k} of the Jacobian is zero at the solution"),
        });
    }
    let mut js = j.clone();
    for (k, &c) in norms.iter().enumerate() {
        js.column_mut(k).scale_mut(1.0 / c);
    }
    let svd = js
        .try_svd(false, true, f64::EPSILON, 10_000)
        .ok_or_else(|| FitError::SingularJacobian {
            reason: "SVD of the Jacobian did not converge".into(),
        })?;
    let sv = &svd.singular_values;
    let smax = sv.iter().cloned().fold(0.0, f64::max);
    let smin = sv.iter().cloned().fold(f64::INFINITY, f64::min);
    if smin.is_nan() || smin <= 1e-12 * smax {
        return Err(FitError::SingularJacobian {
            reason: format!(
                "rank-deficient Jacobian (scaled condition number {:.3e})",
                smax / smin
            ),
        });
    }
    let vt = svd.v_t.expect("v_t requested");
    let mut cov = DMatrix::zeros(p, p);
    for a in 0..p {
        for b in 0..p {
            let mut acc = 0.0;
            for (k, &s) in sv.iter().enumerate() {
                acc += vt[(k, a)] * vt[(k, b)] / (s * s);
            }
            cov[(a, b)] = s2 * acc / (norms[a] * norms[b]);
        }
    }
    Ok(cov)
}

fn lm_core<R, J>(residual: &R, jac: &J, p0: &[f64], opts: &LmOptions) -> Result<LmResult, FitError>
where
    R: Fn(&DVector<f64>) -> DVector<f64>,
    J: Fn(&DVector<f64>, &DVector<f64>) -> DMatrix<f64>,
{
    check_lm_inputs(p0, opts)?;
    let mut st = LmState::start(residual, p0, opts)?;
    let mut iterations = 0usize;
    let mut termination = Termination::MaxIterations;
    while iterations < opts.max_iter {
        iterations += 1;
        if let Some(t) = lm_iteration(residual, jac, &mut st, opts)? {
            termination = t;
            break;
        }
    }
    lm_result(jac, st, iterations, termination, opts)
}

/// At least one parameter, finite initial parameters, and (if given) one `(lower, upper)` pair
/// per parameter with `lower ≤ upper`.
fn check_lm_inputs(p0: &[f64], opts: &LmOptions) -> Result<(), FitError> {
    let np = p0.len();
    if np == 0 {
        return Err(FitError::InvalidInput("no parameters to fit".into()));
    }
    check_finite("initial parameters", p0)?;
    if let Some(b) = &opts.bounds {
        if b.len() != np {
            return Err(FitError::InvalidInput(format!(
                "{} bounds given for {} parameters",
                b.len(),
                np
            )));
        }
        if b.iter()
            .any(|&(lo, hi)| lo.is_nan() || hi.is_nan() || lo > hi)
        {
            return Err(FitError::InvalidInput(
                "bounds must satisfy lower ≤ upper".into(),
            ));
        }
    }
    Ok(())
}

/// The iterate of the Levenberg–Marquardt solver, carried between iterations.
struct LmState {
    /// Parameters `p` (inside the bounds).
    p: DVector<f64>,
    /// Residuals `r(p)` (their count `n` is fixed).
    r: DVector<f64>,
    /// `SSR = ‖r‖²`.
    ssr: f64,
    /// Residual evaluations so far.
    evaluations: usize,
    /// Damping `λ`, relative to the column-scaled `JᵀJ`.
    lambda: f64,
    /// Growth factor of `λ` after a rejected step.
    nu: f64,
    /// Column scaling `D`: the largest norm met so far of each Jacobian column (empty before
    /// the first Jacobian).
    diag: Vec<f64>,
}

impl LmState {
    /// The start: `p0` clamped into the bounds and its residuals, which must be finite and at
    /// least `p + 1`.
    fn start<R>(residual: &R, p0: &[f64], opts: &LmOptions) -> Result<LmState, FitError>
    where
        R: Fn(&DVector<f64>) -> DVector<f64>,
    {
        let np = p0.len();
        let mut p = DVector::from_column_slice(p0);
        clamp_into(&mut p, &opts.bounds);
        let r = residual(&p);
        let n = r.len();
        if n < np + 1 {
            return Err(FitError::TooFewPoints {
                needed: np + 1,
                got: n,
            });
        }
        if !r.iter().all(|v| v.is_finite()) {
            return Err(FitError::NonFinite {
                what: "residuals at the initial parameters".into(),
            });
        }
        let ssr = r.norm_squared();
        Ok(LmState {
            p,
            r,
            ssr,
            evaluations: 1,
            lambda: opts.lambda0.max(1e-30),
            nu: 2.0,
            diag: Vec::new(),
        })
    }
}

/// One outer iteration: the Jacobian, the convergence tests on the residual and the gradient,
/// the SVD of the scaled Jacobian of the free parameters, then damped steps until one is
/// accepted. Returns the test that stops the solver, if one did.
fn lm_iteration<R, J>(
    residual: &R,
    jac: &J,
    st: &mut LmState,
    opts: &LmOptions,
) -> Result<Option<Termination>, FitError>
where
    R: Fn(&DVector<f64>) -> DVector<f64>,
    J: Fn(&DVector<f64>, &DVector<f64>) -> DMatrix<f64>,
{
    if st.ssr == 0.0 {
        return Ok(Some(Termination::ZeroResidual));
    }
    let (n, np) = (st.r.len(), st.p.len());
    let j = jac(&st.p, &st.r);
    if j.nrows() != n || j.ncols() != np {
        return Err(FitError::InvalidInput(format!(
            "Jacobian is {}×{}, expected {}×{}",
            j.nrows(),
            j.ncols(),
            n,
            np
        )));
    }
    if !j.iter().all(|v| v.is_finite()) {
        return Err(FitError::NonFinite {
            what: "Jacobian".into(),
        });
    }
    let g = j.tr_mul(&st.r);
    let norms = column_norms(&j);
    update_scaling(&mut st.diag, &norms);
    let free = free_parameters(&st.p, &g, &opts.bounds);
    if free.is_empty() {
        return Ok(Some(Termination::SmallGradient));
    }
    if gradient_cosine(&free, &g, &norms, st.ssr.sqrt()) <= opts.gtol {
        return Ok(Some(Termination::SmallGradient));
    }
    let mut js = DMatrix::zeros(n, free.len());
    for (c, &k) in free.iter().enumerate() {
        js.column_mut(c).copy_from(&j.column(k));
        js.column_mut(c).scale_mut(1.0 / st.diag[k]);
    }
    let svd = js
        .try_svd(true, true, f64::EPSILON, 10_000)
        .ok_or_else(|| FitError::SingularJacobian {
            reason: "SVD of the Jacobian did not converge".into(),
        })?;
    Ok(damped_steps(residual, &j, &free, &svd, st, opts))
}

/// `D ← max(D, ‖Jₖ‖)` column by column; the first Jacobian sets `D = ‖Jₖ‖` (1 for a zero
/// column).
fn update_scaling(diag: &mut Vec<f64>, norms: &[f64]) {
    if diag.is_empty() {
        *diag = norms
            .iter()
            .map(|&c| if c > 0.0 { c } else { 1.0 })
            .collect();
    } else {
        for (d, &c) in diag.iter_mut().zip(norms.iter()) {
            *d = d.max(c);
        }
    }
}

/// Free parameters: not pinned on a bound by an outward-pointing descent direction (gradient
/// `g = Jᵀr`).
fn free_parameters(
    p: &DVector<f64>,
    g: &DVector<f64>,
    bounds: &Option<Vec<(f64, f64)>>,
) -> Vec<usize> {
    let at_lower = |x: f64, k: usize| bounds.as_ref().is_some_and(|b| x <= b[k].0);
    let at_upper = |x: f64, k: usize| bounds.as_ref().is_some_and(|b| x >= b[k].1);
    (0..p.len())
        .filter(|&k| !((at_lower(p[k], k) && g[k] >= 0.0) || (at_upper(p[k], k) && g[k] <= 0.0)))
        .collect()
}

/// `maxₖ |gₖ| / (‖Jₖ‖ ‖r‖)` over the free parameters (0 for a zero column): the cosine of the
/// angle between the residual and each Jacobian column.
fn gradient_cosine(free: &[usize], g: &DVector<f64>, norms: &[f64], rnorm: f64) -> f64 {
    free.iter()
        .map(|&k| {
            if norms[k] > 0.0 {
                g[k].abs() / (norms[k] * rnorm)
            } else {
                0.0
            }
        })
        .fold(0.0, f64::max)
}

/// Trial steps at growing damping until one lowers the SSR (accepted into `st`, `λ` lowered by
/// the gain ratio ρ: `λ ← λ max(1/3, 1 − (2ρ − 1)³)`), or a stop: the step below `xtol`, the
/// SSR reduction below `ftol`, `λ` overflowing or 500 tries (these two as `MaxIterations`).
fn damped_steps<R>(
    residual: &R,
    j: &DMatrix<f64>,
    free: &[usize],
    svd: &SVD<f64, Dyn, Dyn>,
    st: &mut LmState,
    opts: &LmOptions,
) -> Option<Termination>
where
    R: Fn(&DVector<f64>) -> DVector<f64>,
{
    let n = st.r.len();
    let u = svd.u.as_ref().expect("u requested");
    let utr = u.tr_mul(&st.r);
    let mut tries = 0usize;
    loop {
        tries += 1;
        if tries > 500 {
            return Some(Termination::MaxIterations);
        }
        let delta = lm_step(free, svd, &utr, st.lambda, &st.diag, st.p.len());
        let mut p_trial = &st.p + &delta;
        clamp_into(&mut p_trial, &opts.bounds);
        let step = &p_trial - &st.p;
        let small_step = step
            .iter()
            .zip(st.p.iter())
            .all(|(d, x)| d.abs() <= opts.xtol * (x.abs() + opts.xtol));
        if small_step {
            return Some(Termination::SmallStep);
        }
        let r_trial = residual(&p_trial);
        st.evaluations += 1;
        let ssr_trial = if r_trial.len() == n {
            r_trial.norm_squared()
        } else {
            f64::NAN
        };
        let jd = j * &step;
        let pred = -(2.0 * jd.dot(&st.r) + jd.norm_squared());
        let actual = st.ssr - ssr_trial;
        if ssr_trial.is_finite() && actual > 0.0 {
            let rho = if pred > 0.0 { actual / pred } else { 1.0 };
            let small_red = actual <= opts.ftol * st.ssr && pred <= opts.ftol * st.ssr;
            st.p = p_trial;
            st.r = r_trial;
            st.ssr = ssr_trial;
            let f = 1.0 - (2.0 * rho - 1.0).powi(3);
            st.lambda = (st.lambda * f.max(1.0 / 3.0)).max(1e-30);
            st.nu = 2.0;
            return small_red.then_some(Termination::SmallReduction);
        }
        st.lambda *= st.nu;
        st.nu *= 2.0;
        if !st.lambda.is_finite() {
            return Some(Termination::MaxIterations);
        }
    }
}

/// The damped step of the free parameters from the SVD `J D⁻¹ = U S Vᵀ` of the scaled Jacobian:
/// scaled `z = −V diag(s/(s² + λ)) Uᵀr`, unscaled `δ = z / D` (zero for the pinned parameters).
fn lm_step(
    free: &[usize],
    svd: &SVD<f64, Dyn, Dyn>,
    utr: &DVector<f64>,
    lambda: f64,
    diag: &[f64],
    np: usize,
) -> DVector<f64> {
    let vt = svd.v_t.as_ref().expect("v_t requested");
    let sv = &svd.singular_values;
    let mut delta = DVector::zeros(np);
    for (c, &k) in free.iter().enumerate() {
        let mut z = 0.0;
        for (m, &s) in sv.iter().enumerate() {
            z -= vt[(m, c)] * s / (s * s + lambda) * utr[m];
        }
        delta[k] = z / diag[k];
    }
    delta
}

/// The result at the last iterate: with `fail_on_no_convergence`, an error if no test was met;
/// the standard errors and covariance `s² (JᵀJ)⁻¹` (`s² = SSR/(n − p)`) from the Jacobian there.
fn lm_result<J>(
    jac: &J,
    st: LmState,
    iterations: usize,
    termination: Termination,
    opts: &LmOptions,
) -> Result<LmResult, FitError>
where
    J: Fn(&DVector<f64>, &DVector<f64>) -> DMatrix<f64>,
{
    let LmState {
        p,
        r,
        ssr,
        evaluations,
        ..
    } = st;
    let (n, np) = (r.len(), p.len());
    let converged = termination != Termination::MaxIterations;
    if !converged && opts.fail_on_no_convergence {
        return Err(FitError::NoConvergence { iterations, ssr });
    }
    let j = jac(&p, &r);
    if !j.iter().all(|v| v.is_finite()) {
        return Err(FitError::NonFinite {
            what: "Jacobian at the solution".into(),
        });
    }
    let dof = n - np;
    let s2 = ssr / dof as f64;
    let cov = covariance(&j, s2)?;
    let std_errors = (0..np).map(|k| cov[(k, k)].max(0.0).sqrt()).collect();
    let covariance = (0..np)
        .map(|a| (0..np).map(|b| cov[(a, b)]).collect())
        .collect();
    Ok(LmResult {
        params: p.iter().cloned().collect(),
        std_errors,
        covariance,
        ssr,
        n_points: n,
        dof,
        iterations,
        evaluations,
        converged,
        termination,
    })
}

// ---------------------------------------------------------------------------------------------
// Straight lines
// ---------------------------------------------------------------------------------------------

/// Result of a straight-line fit `y = slope · x + intercept`.
#[derive(Debug, Clone, Serialize)]
pub struct LinearFit {
    /// Fitted slope.
    pub slope: f64,
    /// Fitted intercept.
    pub intercept: f64,
    /// Standard error of the slope, `sqrt(s²/Sxx)`.
    pub slope_err: f64,
    /// Standard error of the intercept, `sqrt(s² (1/Σw + x̄²/Sxx))`.
    pub intercept_err: f64,
    /// Covariance of slope and intercept, `−x̄ s²/Sxx`.
    pub cov_slope_intercept: f64,
    /// Coefficient of determination `1 − SSR/Syy` (1 when all y are equal and fitted exactly).
    pub r_squared: f64,
    /// (Weighted) sum of squared residuals.
    pub ssr: f64,
    /// Number of points used (points with zero weight excluded).
    pub n_points: usize,
}

/// Ordinary least-squares straight line `y = a x + b`, with `s² = SSR/(n − 2)`.
///
/// Needs at least 3 points and at least two distinct `x` values
/// ([`FitError::SingularJacobian`] otherwise).
pub fn linear_fit(x: &[f64], y: &[f64]) -> Result<LinearFit, FitError> {
    check_pair(x, y, 3)?;
    let w = vec![1.0; x.len()];
    linear_core(x, y, &w)
}

/// Weighted least-squares straight line minimising `Σ wᵢ (yᵢ − a xᵢ − b)²` (use `wᵢ = 1/σᵢ²`).
///
/// The weights are taken as relative: the errors are scaled by the reduced chi-square
/// `s² = Σ wᵢ rᵢ²/(n − 2)`. For absolute `σᵢ`, divide the errors by `sqrt(s²)`.
/// Weights must be finite and `≥ 0`; points of zero weight are ignored.
pub fn weighted_linear_fit(x: &[f64], y: &[f64], w: &[f64]) -> Result<LinearFit, FitError> {
    check_pair(x, y, 3)?;
    if w.len() != x.len() {
        return Err(FitError::LengthMismatch {
            left: x.len(),
            right: w.len(),
        });
    }
    check_finite("weights", w)?;
    if w.iter().any(|&v| v < 0.0) {
        return Err(FitError::InvalidInput("negative weight".into()));
    }
    linear_core(x, y, w)
}

fn linear_core(x: &[f64], y: &[f64], w: &[f64]) -> Result<LinearFit, FitError> {
    let used = w.iter().filter(|&&v| v > 0.0).count();
    if used < 3 {
        return Err(FitError::TooFewPoints {
            needed: 3,
            got: used,
        });
    }
    let mut sw = 0.0;
    let mut swx = 0.0;
    let mut swy = 0.0;
    for ((&xi, &yi), &wi) in x.iter().zip(y).zip(w) {
        sw += wi;
        swx += wi * xi;
        swy += wi * yi;
    }
    let xm = swx / sw;
    let ym = swy / sw;
    let mut sxx = 0.0;
    let mut sxy = 0.0;
    let mut syy = 0.0;
    for ((&xi, &yi), &wi) in x.iter().zip(y).zip(w) {
        let dx = xi - xm;
        let dy = yi - ym;
        sxx += wi * dx * dx;
        sxy += wi * dx * dy;
        syy += wi * dy * dy;
    }
    if sxx.is_nan() || sxx <= 0.0 {
        return Err(FitError::SingularJacobian {
            reason: "all x values are equal".into(),
        });
    }
    let slope = sxy / sxx;
    let intercept = ym - slope * xm;
    let mut ssr = 0.0;
    for ((&xi, &yi), &wi) in x.iter().zip(y).zip(w) {
        let e = yi - slope * xi - intercept;
        ssr += wi * e * e;
    }
    let s2 = ssr / (used - 2) as f64;
    let r_squared = if syy > 0.0 { 1.0 - ssr / syy } else { 1.0 };
    Ok(LinearFit {
        slope,
        intercept,
        slope_err: (s2 / sxx).sqrt(),
        intercept_err: (s2 * (1.0 / sw + xm * xm / sxx)).sqrt(),
        cov_slope_intercept: -xm * s2 / sxx,
        r_squared,
        ssr,
        n_points: used,
    })
}

// ---------------------------------------------------------------------------------------------
// Centroid rise
// ---------------------------------------------------------------------------------------------

/// Result of [`fit_centroid`]: `y′(t′) = y′₀ + (y′_f − y′₀)(1 − exp(−t′/τ_c))`.
#[derive(Debug, Clone, Serialize)]
pub struct CentroidFit {
    /// Initial normalised centroid `y′_G0 = y_G0/δ`.
    pub y0: f64,
    /// Standard error of `y0`.
    pub y0_err: f64,
    /// Final normalised centroid `y′_Gf = y_Gf/δ`.
    pub yf: f64,
    /// Standard error of `yf`.
    pub yf_err: f64,
    /// Segregation time scale `τ_c` (units of `√(δ/g)` when `t′ = t/√(δ/g)`).
    pub tau_c: f64,
    /// Standard error of `tau_c`.
    pub tau_c_err: f64,
    /// Segregation index `ξ_s = y′_f − y′₀`.
    pub xi_s: f64,
    /// Standard error of `xi_s` (including the `y0`–`yf` covariance).
    pub xi_s_err: f64,
    /// Sum of squared residuals.
    pub ssr: f64,
    /// Number of points.
    pub n_points: usize,
    /// LM iterations.
    pub iterations: usize,
}

/// `y′(t′) = y′₀ + (y′_f − y′₀)(1 − exp(−t′/τ_c))`.
pub fn centroid_model(t_prime: f64, y0: f64, yf: f64, tau_c: f64) -> f64 {
    y0 + (yf - y0) * (-(-t_prime / tau_c).exp_m1())
}

/// Fits the paper's centroid rise `y′(t′) = y′₀ + (y′_f − y′₀)(1 − exp(−t′/τ_c))` (τ_c > 0).
///
/// The time origin of `t_prime` is the start of the segregation run. Initial guesses: `y′₀` from
/// the earliest point, `y′_f` the mean of the last 10 % of points, `τ_c` the time at which a
/// running mean first crosses `y′₀ + 0.632 (y′_f − y′₀)`. Needs at least 4 points; the points need
/// not be sorted.
pub fn fit_centroid(t_prime: &[f64], y_prime: &[f64]) -> Result<CentroidFit, FitError> {
    check_pair(t_prime, y_prime, 4)?;
    let n = t_prime.len();
    let (ts, ys) = sorted_by_time(t_prime, y_prime);
    let span = ts[n - 1] - ts[0];
    if span.is_nan() || span <= 0.0 {
        return Err(FitError::SingularJacobian {
            reason: "all times are equal".into(),
        });
    }
    let tau_min = 1e-9 * span;
    let guess = centroid_guess(&ts, &ys, span, tau_min);
    let model_res = |p: &DVector<f64>| {
        DVector::from_iterator(
            n,
            ts.iter()
                .zip(&ys)
                .map(|(&t, &y)| centroid_model(t, p[0], p[1], p[2]) - y),
        )
    };
    let model_jac = |p: &DVector<f64>| {
        let mut j = DMatrix::zeros(n, 3);
        for (k, &t) in ts.iter().enumerate() {
            let e = (-t / p[2]).exp();
            j[(k, 0)] = e;
            j[(k, 1)] = 1.0 - e;
            j[(k, 2)] = -(p[1] - p[0]) * e * t / (p[2] * p[2]);
        }
        j
    };
    let opts = LmOptions {
        bounds: Some(vec![
            (f64::NEG_INFINITY, f64::INFINITY),
            (f64::NEG_INFINITY, f64::INFINITY),
            (tau_min, f64::INFINITY),
        ]),
        ..LmOptions::default()
    };
    let res = lm_fit_with_jacobian(model_res, model_jac, &guess, &opts)?;
    let c = &res.covariance;
    let xi_var = c[0][0] + c[1][1] - 2.0 * c[0][1];
    Ok(CentroidFit {
        y0: res.params[0],
        y0_err: res.std_errors[0],
        yf: res.params[1],
        yf_err: res.std_errors[1],
        tau_c: res.params[2],
        tau_c_err: res.std_errors[2],
        xi_s: res.params[1] - res.params[0],
        xi_s_err: xi_var.max(0.0).sqrt(),
        ssr: res.ssr,
        n_points: n,
        iterations: res.iterations,
    })
}

/// The points `(t′, y′)` sorted by time (a stable sort: equal times keep their order).
fn sorted_by_time(t_prime: &[f64], y_prime: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut order: Vec<usize> = (0..t_prime.len()).collect();
    order.sort_by(|&a, &b| t_prime[a].total_cmp(&t_prime[b]));
    let ts: Vec<f64> = order.iter().map(|&k| t_prime[k]).collect();
    let ys: Vec<f64> = order.iter().map(|&k| y_prime[k]).collect();
    (ts, ys)
}

/// Start values `[y′₀, y′_f, τ_c]` of the centroid fit over time-sorted points spanning `span`:
/// `y′₀` the earliest point, `y′_f` the mean of the last 10 %, `τ_c` the time at which a running
/// mean (half-width n/25) first crosses `y′₀ + (1 − e⁻¹)(y′_f − y′₀)` (span/3 if it never does,
/// span/10 if that is not above `tau_min`).
fn centroid_guess(ts: &[f64], ys: &[f64], span: f64, tau_min: f64) -> [f64; 3] {
    let n = ts.len();
    let y0g = ys[0];
    let tail = (n / 10).max(1);
    let yfg = ys[n - tail..].iter().sum::<f64>() / tail as f64;
    let w = (n / 25).max(1);
    let smooth: Vec<f64> = (0..n)
        .map(|k| {
            let lo = k.saturating_sub(w);
            let hi = (k + w + 1).min(n);
            ys[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect();
    let target = y0g + (1.0 - (-1.0f64).exp()) * (yfg - y0g);
    let rising = yfg >= y0g;
    let mut tau_g = span / 3.0;
    for k in 1..n {
        let (a, b) = (smooth[k - 1], smooth[k]);
        let crossed = if rising { b >= target } else { b <= target };
        if crossed {
            let frac = if b != a {
                ((target - a) / (b - a)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            tau_g = ts[k - 1] + frac * (ts[k] - ts[k - 1]);
            break;
        }
    }
    if tau_g.is_nan() || tau_g <= tau_min {
        tau_g = span / 10.0;
    }
    [y0g, yfg, tau_g]
}

// ---------------------------------------------------------------------------------------------
// Segregation theory (Gray & Chugunov 2006), numerically stable form of docs/physics.md §3
// ---------------------------------------------------------------------------------------------

/// Logistic `1/(1 + eᶻ)` without overflow.
fn logistic_neg(z: f64) -> f64 {
    if z >= 0.0 {
        let e = (-z).exp();
        e / (1.0 + e)
    } else {
        1.0 / (1.0 + z.exp())
    }
}

/// `c(Pe, f̄) = ln(−expm1(−Pe(1 − f̄))) − ln(−expm1(−Pe f̄))` for `Pe > 0`, and its `Pe → 0`
/// limit `ln((1 − f̄)/f̄)`.
fn shift_c(pe: f64, fbar: f64) -> f64 {
    let a = pe * (1.0 - fbar);
    let b = pe * fbar;
    if a == 0.0 || b == 0.0 {
        return ((1.0 - fbar) / fbar).ln();
    }
    (-(-a).exp_m1()).ln() - (-(-b).exp_m1()).ln()
}

/// `dc/dPe = (1 − f̄)/expm1(Pe(1 − f̄)) − f̄/expm1(Pe f̄)`, with its small-Pe series.
fn shift_c_dpe(pe: f64, fbar: f64) -> f64 {
    let a = 1.0 - fbar;
    let b = fbar;
    if pe * a.max(b) < 1e-5 {
        return 0.5 * (b - a) + pe * (a * a - b * b) / 12.0;
    }
    a / (pe * a).exp_m1() - b / (pe * b).exp_m1()
}

/// Steady concentration of the **small (sinking)** species, `φ_s(y*)`, whose layer mean is
/// `f̄_s = fbar_small`; solution of `dφ_s/dy* = −Pe φ_s(1 − φ_s)` with `∫₀¹ φ_s dy* = f̄_s`.
///
/// Stable form (docs/physics.md §3):
/// `c = ln(−expm1(−Pe(1 − f̄_s))) − ln(−expm1(−Pe f̄_s))`,
/// `φ_s = 1/(1 + exp(Pe(y* − f̄_s) + c)) = ½[1 − tanh((Pe(y* − f̄_s) + c)/2)]`.
///
/// `Pe = 0` gives the uniform `f̄_s`; `Pe = ∞` a step at `y* = f̄_s` (½ on the step). No overflow
/// for any finite `Pe`. A negative `Pe` (small species rising) uses `φ_s(y*; Pe) = φ_s(1 − y*; −Pe)`.
/// `f̄ ≤ 0` gives 0 and `f̄ ≥ 1` gives 1.
pub fn concentration_small(y_star: f64, pe: f64, fbar_small: f64) -> f64 {
    if y_star.is_nan() || pe.is_nan() || fbar_small.is_nan() {
        return f64::NAN;
    }
    if fbar_small <= 0.0 {
        return 0.0;
    }
    if fbar_small >= 1.0 {
        return 1.0;
    }
    if pe < 0.0 {
        return concentration_small(1.0 - y_star, -pe, fbar_small);
    }
    if pe.is_infinite() {
        return match y_star.partial_cmp(&fbar_small) {
            Some(std::cmp::Ordering::Less) => 1.0,
            Some(std::cmp::Ordering::Greater) => 0.0,
            _ => 0.5,
        };
    }
    logistic_neg(pe * (y_star - fbar_small) + shift_c(pe, fbar_small))
}

/// Steady concentration of the **large (rising)** species, `φ_l(y*)`, with layer mean
/// `f̄_l = fbar_large`: `φ_l(y*; f̄_l) = 1 − φ_s(y*; 1 − f̄_l)` (the correct form for any `f̄`,
/// docs/physics.md §3; the paper's "−" branch agrees only for `f̄ = ½`). For `f̄_l = ½` this is
/// `½[1 + tanh(Pe(y* − ½)/2)]`.
pub fn concentration_large(y_star: f64, pe: f64, fbar_large: f64) -> f64 {
    1.0 - concentration_small(y_star, pe, 1.0 - fbar_large)
}

/// `∂φ_s/∂Pe = −φ_s(1 − φ_s)(y* − f̄_s + dc/dPe)` for `Pe ≥ 0`.
fn dphis_dpe(y_star: f64, pe: f64, fbar_small: f64) -> f64 {
    let phi = concentration_small(y_star, pe, fbar_small);
    -phi * (1.0 - phi) * (y_star - fbar_small + shift_c_dpe(pe, fbar_small))
}

/// `∂φ/∂y* = ∓Pe φ(1 − φ)` of the profile (− for the sinking, + for the rising species).
fn profile_slope(y_star: f64, pe: f64, fbar: f64, species_rises: bool) -> f64 {
    if species_rises {
        let phi = concentration_large(y_star, pe, fbar);
        pe * phi * (1.0 - phi)
    } else {
        let phi = concentration_small(y_star, pe, fbar);
        -pe * phi * (1.0 - phi)
    }
}

/// Adaptive Simpson quadrature on `[a, b]`.
fn adaptive_simpson<F: Fn(f64) -> f64>(f: &F, a: f64, b: f64, tol: f64) -> f64 {
    /// One panel `[a, b]` with `fs = [f(a), f(m), f(b)]` and its Simpson estimate `whole`.
    fn rec<F: Fn(f64) -> f64>(
        f: &F,
        (a, b): (f64, f64),
        [fa, fm, fb]: [f64; 3],
        whole: f64,
        tol: f64,
        depth: u32,
    ) -> f64 {
        let m = 0.5 * (a + b);
        let lm = 0.5 * (a + m);
        let rm = 0.5 * (m + b);
        let flm = f(lm);
        let frm = f(rm);
        let left = (m - a) / 6.0 * (fa + 4.0 * flm + fm);
        let right = (b - m) / 6.0 * (fm + 4.0 * frm + fb);
        let diff = left + right - whole;
        if depth == 0 || diff.abs() <= 15.0 * tol {
            left + right + diff / 15.0
        } else {
            rec(f, (a, m), [fa, flm, fm], left, 0.5 * tol, depth - 1)
                + rec(f, (m, b), [fm, frm, fb], right, 0.5 * tol, depth - 1)
        }
    }
    if b <= a {
        return 0.0;
    }
    let fa = f(a);
    let fb = f(b);
    let m = 0.5 * (a + b);
    let fm = f(m);
    let whole = (b - a) / 6.0 * (fa + 4.0 * fm + fb);
    rec(f, (a, b), [fa, fm, fb], whole, tol, 48)
}

/// `∫₀¹ f dy*` for a profile with a (possibly sharp) transition at `y_mid`.
fn integrate_profile<F: Fn(f64) -> f64>(f: &F, y_mid: f64) -> f64 {
    let tol = 1e-13;
    if y_mid > 0.0 && y_mid < 1.0 {
        adaptive_simpson(f, 0.0, y_mid, tol) + adaptive_simpson(f, y_mid, 1.0, tol)
    } else {
        adaptive_simpson(f, 0.0, 1.0, tol)
    }
}

/// Position of the transition (`φ = ½`) of `φ_s(·; Pe, f̄_s)`: `y* = f̄_s − c/Pe`.
fn transition_small(pe: f64, fbar_small: f64) -> f64 {
    if pe > 0.0 && pe.is_finite() {
        fbar_small - shift_c(pe, fbar_small) / pe
    } else {
        fbar_small
    }
}

/// Centroid of the **rising** species over the layer, taking `φ` uniform over `δ`:
/// `y_G/δ = ∫₀¹ y* φ_l(y*) dy* / ∫₀¹ φ_l(y*) dy*`, with `φ_l = concentration_large(·, pe, fbar)`
/// and `fbar` the rising species' layer mean. For `f̄ = ½`: 0.5 at `Pe = 0`, 0.541 at 1, 0.663 at
/// 5, 0.719 at 10, → 0.75 as `Pe → ∞` (docs/physics.md §3).
pub fn centroid_from_pe(pe: f64, fbar: f64) -> f64 {
    let pe = pe.abs();
    let ym = transition_small(pe, 1.0 - fbar);
    let phi = |y: f64| concentration_large(y, pe, fbar);
    let num = integrate_profile(&|y: f64| y * phi(y), ym);
    let den = integrate_profile(&phi, ym);
    num / den
}

/// Result of [`fit_peclet`].
#[derive(Debug, Clone, Serialize)]
pub struct PecletFit {
    /// Fitted Péclet number `Pe = q δ/D ≥ 0`.
    pub pe: f64,
    /// Standard error of `pe`.
    pub pe_err: f64,
    /// `d(conc)/dy*` of the fitted profile at `y* = ½` (per `δ`); `±Pe/4` for `f̄ = ½`
    /// (positive for the rising species).
    pub mid_slope_per_delta: f64,
    /// Standard error of `mid_slope_per_delta`, propagated from `pe_err`.
    pub mid_slope_err: f64,
    /// `y_G/δ` of the rising species implied by the fitted `Pe` ([`centroid_from_pe`]).
    pub centroid_rising: f64,
    /// The layer mean `f̄` of the fitted species, as given.
    pub fbar: f64,
    /// Whether the fitted species is the rising (large) one.
    pub species_rises: bool,
    /// Sum of squared residuals.
    pub ssr: f64,
    /// Number of points.
    pub n_points: usize,
    /// LM iterations.
    pub iterations: usize,
}

/// Fits the Péclet number of a steady concentration profile `conc(y*)` (`y* = y/δ`) of the
/// species whose layer mean is `fbar`: the rising (large) species' profile
/// [`concentration_large`] if `species_rises`, otherwise the sinking (small) species'
/// [`concentration_small`]. `Pe` is constrained to `[0, 10⁶]`; its start value is the best of a
/// logarithmic grid. Needs at least 2 points and `0 < fbar < 1`.
pub fn fit_peclet(
    y_star: &[f64],
    conc: &[f64],
    fbar: f64,
    species_rises: bool,
) -> Result<PecletFit, FitError> {
    check_pair(y_star, conc, 2)?;
    if !(fbar > 0.0 && fbar < 1.0) {
        return Err(FitError::InvalidInput(format!(
            "fbar must lie in (0, 1), got {fbar}"
        )));
    }
    let n = y_star.len();
    let model = |y: f64, pe: f64| peclet_profile(y, pe, fbar, species_rises);
    let pe_start = peclet_start(y_star, conc, &model);
    let res_fn = |p: &DVector<f64>| {
        DVector::from_iterator(
            n,
            y_star.iter().zip(conc).map(|(&y, &c)| model(y, p[0]) - c),
        )
    };
    let jac_fn = |p: &DVector<f64>| {
        DMatrix::from_iterator(
            n,
            1,
            y_star.iter().map(|&y| {
                if species_rises {
                    -dphis_dpe(y, p[0], 1.0 - fbar)
                } else {
                    dphis_dpe(y, p[0], fbar)
                }
            }),
        )
    };
    let opts = LmOptions {
        bounds: Some(vec![(0.0, 1e6)]),
        ..LmOptions::default()
    };
    let res = lm_fit_with_jacobian(res_fn, jac_fn, &[pe_start], &opts)?;
    let pe = res.params[0];
    let pe_err = res.std_errors[0];
    let slope = profile_slope(0.5, pe, fbar, species_rises);
    let dslope = mid_slope_derivative(pe, fbar, species_rises);
    let fbar_rising = if species_rises { fbar } else { 1.0 - fbar };
    Ok(PecletFit {
        pe,
        pe_err,
        mid_slope_per_delta: slope,
        mid_slope_err: dslope.abs() * pe_err,
        centroid_rising: centroid_from_pe(pe, fbar_rising),
        fbar,
        species_rises,
        ssr: res.ssr,
        n_points: n,
        iterations: res.iterations,
    })
}

/// The fitted species' steady profile `conc(y*; Pe, f̄)`: [`concentration_large`] for the rising
/// species, [`concentration_small`] for the sinking one.
fn peclet_profile(y: f64, pe: f64, fbar: f64, species_rises: bool) -> f64 {
    if species_rises {
        concentration_large(y, pe, fbar)
    } else {
        concentration_small(y, pe, fbar)
    }
}

/// The start value of the Péclet fit: the `Pe` of least SSR among 0 and the logarithmic grid
/// `10^(−2 + 0.1 k)`, k = 0..=70 (the first of equal SSRs).
fn peclet_start(y_star: &[f64], conc: &[f64], model: &impl Fn(f64, f64) -> f64) -> f64 {
    let ssr_at = |pe: f64| -> f64 {
        y_star
            .iter()
            .zip(conc)
            .map(|(&y, &c)| (model(y, pe) - c).powi(2))
            .sum()
    };
    let mut best = (0.0, ssr_at(0.0));
    for k in 0..=70 {
        let pe = 10f64.powf(-2.0 + k as f64 * 0.1);
        let s = ssr_at(pe);
        if s < best.1 {
            best = (pe, s);
        }
    }
    best.0
}

/// `∂(d conc/dy*)/∂Pe` at `y* = ½` by a central difference of step `h = 10⁻⁶ max(Pe, 1)`
/// (one-sided at `Pe = 0`), to propagate the error of `Pe` to the mid-layer slope.
fn mid_slope_derivative(pe: f64, fbar: f64, species_rises: bool) -> f64 {
    let h = 1e-6 * pe.max(1.0);
    let lo = (pe - h).max(0.0);
    (profile_slope(0.5, pe + h, fbar, species_rises) - profile_slope(0.5, lo, fbar, species_rises))
        / (pe + h - lo)
}

// ---------------------------------------------------------------------------------------------
// Rheology: μ(I) and φ(I)
// ---------------------------------------------------------------------------------------------

/// Parameters of `μ(I) = μ_s + (μ_m − μ_s)/(1 + I₀/I)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MuIParams {
    /// Static friction coefficient `μ_s` (the `I → 0` limit).
    pub mu_s: f64,
    /// Limiting friction coefficient `μ_m` (the `I → ∞` limit).
    pub mu_m: f64,
    /// Inertial-number scale `I₀`.
    pub i0: f64,
}

/// Parameters of the dilatancy law `φ(I) = φ_max − b Iⁿ`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhiIParams {
    /// Volume fraction at `I → 0`.
    pub phi_max: f64,
    /// Prefactor `b`.
    pub b: f64,
    /// Exponent `n`.
    pub n: f64,
}

/// `μ(I) = μ_s + (μ_m − μ_s)/(1 + I₀/I)`, evaluated as `μ_s + (μ_m − μ_s) I/(I + I₀)`;
/// `μ_s` for `I ≤ 0`.
pub fn mu_of_i(p: &MuIParams, i: f64) -> f64 {
    if i <= 0.0 {
        return p.mu_s;
    }
    p.mu_s + (p.mu_m - p.mu_s) * i / (i + p.i0)
}

/// `φ(I) = φ_max − b Iⁿ`; `φ_max` for `I ≤ 0`.
pub fn phi_of_i(p: &PhiIParams, i: f64) -> f64 {
    if i <= 0.0 {
        return p.phi_max;
    }
    p.phi_max - p.b * i.powf(p.n)
}

/// Volume-weighted mean of parameter sets: `X = Σ φ_k X_k / Σ φ_k` for each parameter (the paper's
/// mixture rule, e.g. `μ_s = (φ^A μ_s^A + φ^B μ_s^B)/(φ^A + φ^B)`, and the same for `μ_m`, `I₀`).
/// The volume fractions need not sum to one. NaN parameters if they sum to zero.
pub fn mixture_rule(params: &[(f64, MuIParams)]) -> MuIParams {
    let w: f64 = params.iter().map(|(f, _)| f).sum();
    let avg = |g: &dyn Fn(&MuIParams) -> f64| params.iter().map(|(f, p)| f * g(p)).sum::<f64>() / w;
    MuIParams {
        mu_s: avg(&|p| p.mu_s),
        mu_m: avg(&|p| p.mu_m),
        i0: avg(&|p| p.i0),
    }
}

/// The paper's mixture rule for `φ(I)`: volume-weighted means of `φ_max`, `b` and `n`
/// (see [`mixture_rule`]).
pub fn mixture_rule_phi(params: &[(f64, PhiIParams)]) -> PhiIParams {
    let w: f64 = params.iter().map(|(f, _)| f).sum();
    let avg =
        |g: &dyn Fn(&PhiIParams) -> f64| params.iter().map(|(f, p)| f * g(p)).sum::<f64>() / w;
    PhiIParams {
        phi_max: avg(&|p| p.phi_max),
        b: avg(&|p| p.b),
        n: avg(&|p| p.n),
    }
}

/// Result of [`fit_mu_i`].
#[derive(Debug, Clone, Serialize)]
pub struct MuIFit {
    /// Fitted parameters.
    pub params: MuIParams,
    /// Standard error of `μ_s`.
    pub mu_s_err: f64,
    /// Standard error of `μ_m`.
    pub mu_m_err: f64,
    /// Standard error of `I₀`.
    pub i0_err: f64,
    /// Covariance matrix of `(μ_s, μ_m, I₀)`.
    pub covariance: Vec<Vec<f64>>,
    /// Sum of squared residuals.
    pub ssr: f64,
    /// Number of points.
    pub n_points: usize,
    /// LM iterations.
    pub iterations: usize,
}

/// Result of [`fit_phi_i`].
#[derive(Debug, Clone, Serialize)]
pub struct PhiIFit {
    /// Fitted parameters.
    pub params: PhiIParams,
    /// Standard error of `φ_max`.
    pub phi_max_err: f64,
    /// Standard error of `b`.
    pub b_err: f64,
    /// Standard error of `n`.
    pub n_err: f64,
    /// Covariance matrix of `(φ_max, b, n)`.
    pub covariance: Vec<Vec<f64>>,
    /// Sum of squared residuals.
    pub ssr: f64,
    /// Number of points.
    pub n_points: usize,
    /// LM iterations.
    pub iterations: usize,
}

fn check_positive_i(i: &[f64]) -> Result<(), FitError> {
    if i.iter().any(|&v| v <= 0.0) {
        return Err(FitError::InvalidInput(
            "inertial numbers must be positive".into(),
        ));
    }
    Ok(())
}

/// Least-squares fit of `μ(I) = μ_s + (μ_m − μ_s)/(1 + I₀/I)` (`I₀ > 0`) to points `(I, μ)`.
///
/// The start is found by scanning `I₀` on a logarithmic grid and solving the (then linear)
/// problem for `μ_s`, `μ_m` at each; LM with an analytic Jacobian then refines all three.
/// Needs at least 4 points with `I > 0`.
pub fn fit_mu_i(i: &[f64], mu: &[f64]) -> Result<MuIFit, FitError> {
    check_pair(i, mu, 4)?;
    check_positive_i(i)?;
    let n = i.len();
    let mut best: Option<(f64, f64, f64, f64)> = None;
    for k in 0..=80 {
        let i0 = 10f64.powf(-4.0 + k as f64 * 0.1);
        let g: Vec<f64> = i.iter().map(|&x| x / (x + i0)).collect();
        if let Ok(lf) = linear_fit(&g, mu) {
            if best.is_none_or(|b| lf.ssr < b.3) {
                best = Some((lf.intercept, lf.intercept + lf.slope, i0, lf.ssr));
            }
        }
    }
    let (mu_s0, mu_m0, i00, _) = best.ok_or_else(|| FitError::SingularJacobian {
        reason: "all I values are equal".into(),
    })?;
    let res_fn = |p: &DVector<f64>| {
        let q = MuIParams {
            mu_s: p[0],
            mu_m: p[1],
            i0: p[2],
        };
        DVector::from_iterator(n, i.iter().zip(mu).map(|(&x, &y)| mu_of_i(&q, x) - y))
    };
    let jac_fn = |p: &DVector<f64>| {
        let mut j = DMatrix::zeros(n, 3);
        for (k, &x) in i.iter().enumerate() {
            let g = x / (x + p[2]);
            j[(k, 0)] = 1.0 - g;
            j[(k, 1)] = g;
            j[(k, 2)] = -(p[1] - p[0]) * x / ((x + p[2]) * (x + p[2]));
        }
        j
    };
    let opts = LmOptions {
        bounds: Some(vec![
            (f64::NEG_INFINITY, f64::INFINITY),
            (f64::NEG_INFINITY, f64::INFINITY),
            (1e-12, f64::INFINITY),
        ]),
        ..LmOptions::default()
    };
    let res = lm_fit_with_jacobian(res_fn, jac_fn, &[mu_s0, mu_m0, i00], &opts)?;
    Ok(MuIFit {
        params: MuIParams {
            mu_s: res.params[0],
            mu_m: res.params[1],
            i0: res.params[2],
        },
        mu_s_err: res.std_errors[0],
        mu_m_err: res.std_errors[1],
        i0_err: res.std_errors[2],
        covariance: res.covariance,
        ssr: res.ssr,
        n_points: n,
        iterations: res.iterations,
    })
}

/// Least-squares fit of `φ(I) = φ_max − b Iⁿ` (`0 < n ≤ 50`) to points `(I, φ)`.
///
/// The start is found by scanning `n` on a grid and solving the (then linear) problem for
/// `φ_max`, `b` at each; LM with an analytic Jacobian then refines all three.
/// Needs at least 4 points with `I > 0`.
pub fn fit_phi_i(i: &[f64], phi: &[f64]) -> Result<PhiIFit, FitError> {
    check_pair(i, phi, 4)?;
    check_positive_i(i)?;
    let n = i.len();
    let mut best: Option<(f64, f64, f64, f64)> = None;
    for k in 1..=100 {
        let e = 0.05 * k as f64;
        let g: Vec<f64> = i.iter().map(|&x| x.powf(e)).collect();
        if let Ok(lf) = linear_fit(&g, phi) {
            if best.is_none_or(|b| lf.ssr < b.3) {
                best = Some((lf.intercept, -lf.slope, e, lf.ssr));
            }
        }
    }
    let (phi0, b0, n0, _) = best.ok_or_else(|| FitError::SingularJacobian {
        reason: "all I values are equal".into(),
    })?;
    let res_fn = |p: &DVector<f64>| {
        let q = PhiIParams {
            phi_max: p[0],
            b: p[1],
            n: p[2],
        };
        DVector::from_iterator(n, i.iter().zip(phi).map(|(&x, &y)| phi_of_i(&q, x) - y))
    };
    let jac_fn = |p: &DVector<f64>| {
        let mut j = DMatrix::zeros(n, 3);
        for (k, &x) in i.iter().enumerate() {
            let xn = x.powf(p[2]);
            j[(k, 0)] = 1.0;
            j[(k, 1)] = -xn;
            j[(k, 2)] = -p[1] * xn * x.ln();
        }
        j
    };
    let opts = LmOptions {
        bounds: Some(vec![
            (f64::NEG_INFINITY, f64::INFINITY),
            (f64::NEG_INFINITY, f64::INFINITY),
            (1e-6, 50.0),
        ]),
        ..LmOptions::default()
    };
    let res = lm_fit_with_jacobian(res_fn, jac_fn, &[phi0, b0, n0], &opts)?;
    Ok(PhiIFit {
        params: PhiIParams {
            phi_max: res.params[0],
            b: res.params[1],
            n: res.params[2],
        },
        phi_max_err: res.std_errors[0],
        b_err: res.std_errors[1],
        n_err: res.std_errors[2],
        covariance: res.covariance,
        ssr: res.ssr,
        n_points: n,
        iterations: res.iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::analysis::testutil::Rng;

    fn linspace(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|k| a + (b - a) * k as f64 / (n - 1) as f64)
            .collect()
    }

    fn expo(p: &[f64], x: f64) -> f64 {
        p[0] * (-p[1] * x).exp() + p[2]
    }

    #[allow(clippy::type_complexity)]
    fn expo_problem(
        x: Vec<f64>,
        y: Vec<f64>,
    ) -> (
        impl Fn(&DVector<f64>) -> DVector<f64>,
        impl Fn(&DVector<f64>) -> DMatrix<f64>,
    ) {
        let (x1, y1) = (x.clone(), y);
        let res = move |p: &DVector<f64>| {
            DVector::from_iterator(
                x1.len(),
                x1.iter()
                    .zip(&y1)
                    .map(|(&xi, &yi)| expo(p.as_slice(), xi) - yi),
            )
        };
        let jac = move |p: &DVector<f64>| {
            let mut j = DMatrix::zeros(x.len(), 3);
            for (k, &xi) in x.iter().enumerate() {
                let e = (-p[1] * xi).exp();
                j[(k, 0)] = e;
                j[(k, 1)] = -p[0] * xi * e;
                j[(k, 2)] = 1.0;
            }
            j
        };
        (res, jac)
    }

    fn assert_close(got: &[f64], want: &[f64], tol: f64) {
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g - w).abs() <= tol * w.abs().max(1.0),
                "got {got:?}, want {want:?}"
            );
        }
    }

    #[test]
    fn lm_exponential_noiseless_analytic_and_fd() {
        let truth = [2.5, 1.3, 0.4];
        let x = linspace(0.0, 5.0, 40);
        let y: Vec<f64> = x.iter().map(|&xi| expo(&truth, xi)).collect();
        let (res, jac) = expo_problem(x, y);
        let opts = LmOptions::default();
        let a = lm_fit_with_jacobian(&res, &jac, &[1.0, 0.3, 0.0], &opts).unwrap();
        assert!(a.converged);
        assert_close(&a.params, &truth, 1e-8);
        assert!(a.ssr < 1e-20, "ssr {}", a.ssr);
        let b = lm_fit(&res, &[1.0, 0.3, 0.0], &opts).unwrap();
        assert!(b.converged);
        assert_close(&b.params, &truth, 1e-8);
    }

    #[test]
    fn lm_logistic_noiseless_fd() {
        let truth = [3.0, 2.0, 1.0];
        let f = |p: &[f64], x: f64| p[0] / (1.0 + (-p[1] * (x - p[2])).exp());
        let x = linspace(-2.0, 4.0, 50);
        let y: Vec<f64> = x.iter().map(|&xi| f(&truth, xi)).collect();
        let res = |p: &DVector<f64>| {
            DVector::from_iterator(
                x.len(),
                x.iter().zip(&y).map(|(&xi, &yi)| f(p.as_slice(), xi) - yi),
            )
        };
        let r = lm_fit(res, &[1.0, 0.5, 0.0], &LmOptions::default()).unwrap();
        assert!(r.converged);
        assert_close(&r.params, &truth, 1e-8);
    }

    #[test]
    fn lm_noisy_within_standard_errors() {
        let truth = [2.5, 1.3, 0.4];
        let sigma = 0.01;
        let mut rng = Rng(7);
        let x = linspace(0.0, 5.0, 200);
        let y: Vec<f64> = x
            .iter()
            .map(|&xi| expo(&truth, xi) + sigma * rng.normal())
            .collect();
        let (res, jac) = expo_problem(x, y);
        let r = lm_fit_with_jacobian(&res, &jac, &[1.0, 0.3, 0.0], &LmOptions::default()).unwrap();
        let fd = lm_fit(&res, &[1.0, 0.3, 0.0], &LmOptions::default()).unwrap();
        for (k, &want) in truth.iter().enumerate() {
            let z = (r.params[k] - want) / r.std_errors[k];
            assert!(z.abs() < 3.0, "param {k}: z = {z}");
            assert!((fd.params[k] - r.params[k]).abs() < 1e-3 * r.std_errors[k]);
            assert!((fd.std_errors[k] / r.std_errors[k] - 1.0).abs() < 1e-4);
        }
        // s² = SSR/(n − p) estimates σ².
        let s2 = r.ssr / r.dof as f64;
        assert!((s2 / (sigma * sigma) - 1.0).abs() < 0.25, "s2 {s2}");
        assert_eq!(r.dof, 197);
        // Covariance is symmetric and matches the standard errors.
        assert!((r.covariance[0][1] - r.covariance[1][0]).abs() < 1e-18);
        assert!((r.covariance[2][2].sqrt() - r.std_errors[2]).abs() < 1e-15);
    }

    #[test]
    fn lm_standard_errors_match_closed_form_line() {
        // For a straight line, s² (JᵀJ)⁻¹ with s² = SSR/(n − 2) is the textbook result.
        let mut rng = Rng(21);
        let x = linspace(-1.0, 3.0, 37);
        let y: Vec<f64> = x
            .iter()
            .map(|&v| 0.7 * v - 0.2 + 0.05 * rng.normal())
            .collect();
        let res = |p: &DVector<f64>| {
            DVector::from_iterator(
                x.len(),
                x.iter().zip(&y).map(|(&a, &b)| p[0] * a + p[1] - b),
            )
        };
        let r = lm_fit(res, &[0.0, 0.0], &LmOptions::default()).unwrap();
        let l = linear_fit(&x, &y).unwrap();
        assert!((r.params[0] - l.slope).abs() < 1e-6 * l.slope_err);
        assert!((r.params[1] - l.intercept).abs() < 1e-6 * l.intercept_err);
        assert!((r.std_errors[0] / l.slope_err - 1.0).abs() < 1e-6);
        assert!((r.std_errors[1] / l.intercept_err - 1.0).abs() < 1e-6);
        assert!((r.covariance[0][1] / l.cov_slope_intercept - 1.0).abs() < 1e-6);
        assert!((r.ssr - l.ssr).abs() < 1e-12);
    }

    #[test]
    fn lm_bounds_are_respected() {
        // y = a x with a true slope of −1, but a ≥ 0: the solution is a = 0 on the bound.
        let x = linspace(1.0, 2.0, 10);
        let y: Vec<f64> = x.iter().map(|&v| -v + 0.01 * v.sin()).collect();
        let res = |p: &DVector<f64>| {
            DVector::from_iterator(x.len(), x.iter().zip(&y).map(|(&xi, &yi)| p[0] * xi - yi))
        };
        let opts = LmOptions {
            bounds: Some(vec![(0.0, 10.0)]),
            ..LmOptions::default()
        };
        let r = lm_fit(res, &[3.0], &opts).unwrap();
        assert!(r.converged);
        assert_eq!(r.params[0], 0.0);
        // An interior optimum is unaffected by a loose bound.
        let y2: Vec<f64> = x.iter().map(|&v| 2.0 * v).collect();
        let res2 = |p: &DVector<f64>| {
            DVector::from_iterator(x.len(), x.iter().zip(&y2).map(|(&xi, &yi)| p[0] * xi - yi))
        };
        let r2 = lm_fit(res2, &[9.0], &opts).unwrap();
        assert!((r2.params[0] - 2.0).abs() < 1e-10);
    }

    #[test]
    fn lm_error_paths() {
        let x = linspace(0.0, 1.0, 5);
        let y: Vec<f64> = x.iter().map(|&v| 1.0 + v).collect();
        // Too few points: 2 residuals for 2 parameters.
        let r2 = |p: &DVector<f64>| DVector::from_vec(vec![p[0] - 1.0, p[1] - 2.0]);
        assert_eq!(
            lm_fit(r2, &[0.0, 0.0], &LmOptions::default()).unwrap_err(),
            FitError::TooFewPoints { needed: 3, got: 2 }
        );
        // Non-finite data.
        let mut ybad = y.clone();
        ybad[2] = f64::NAN;
        let rn = |p: &DVector<f64>| {
            DVector::from_iterator(5, x.iter().zip(&ybad).map(|(&a, &b)| p[0] + p[1] * a - b))
        };
        assert!(matches!(
            lm_fit(rn, &[0.0, 0.0], &LmOptions::default()),
            Err(FitError::NonFinite { .. })
        ));
        // Non-finite start.
        let rl = |p: &DVector<f64>| {
            DVector::from_iterator(5, x.iter().zip(&y).map(|(&a, &b)| p[0] + p[1] * a - b))
        };
        assert!(matches!(
            lm_fit(rl, &[f64::INFINITY, 0.0], &LmOptions::default()),
            Err(FitError::NonFinite { .. })
        ));
        // Singular: y = a + b is not identifiable in a and b separately.
        let rs = |p: &DVector<f64>| DVector::from_iterator(5, y.iter().map(|&b| p[0] + p[1] - b));
        assert!(matches!(
            lm_fit(rs, &[0.0, 0.0], &LmOptions::default()),
            Err(FitError::SingularJacobian { .. })
        ));
        // A parameter with no effect at all.
        let rz = |p: &DVector<f64>| DVector::from_iterator(5, y.iter().map(|&b| p[0] - b));
        assert!(matches!(
            lm_fit(rz, &[0.0, 0.0], &LmOptions::default()),
            Err(FitError::SingularJacobian { .. })
        ));
        // No convergence within 2 iterations from a poor start.
        let truth = [2.5, 1.3, 0.4];
        let xe = linspace(0.0, 5.0, 40);
        let ye: Vec<f64> = xe.iter().map(|&xi| expo(&truth, xi)).collect();
        let (res, jac) = expo_problem(xe, ye);
        let opts = LmOptions {
            max_iter: 2,
            ..LmOptions::default()
        };
        let e = lm_fit_with_jacobian(&res, &jac, &[10.0, 5.0, -3.0], &opts).unwrap_err();
        assert!(matches!(e, FitError::NoConvergence { iterations: 2, .. }));
        assert!(e.to_string().contains("no convergence after 2 iterations"));
        let soft = LmOptions {
            fail_on_no_convergence: false,
            ..opts
        };
        let r = lm_fit_with_jacobian(&res, &jac, &[10.0, 5.0, -3.0], &soft).unwrap();
        assert!(!r.converged);
        assert_eq!(r.termination, Termination::MaxIterations);
        // Bad bounds.
        let bad = LmOptions {
            bounds: Some(vec![(1.0, 0.0), (0.0, 1.0)]),
            ..LmOptions::default()
        };
        assert!(matches!(
            lm_fit(rl, &[0.5, 0.5], &bad),
            Err(FitError::InvalidInput(_))
        ));
    }

    #[test]
    fn linear_fit_exact_noisy_weighted_and_errors() {
        let x = linspace(0.0, 10.0, 11);
        let y: Vec<f64> = x.iter().map(|&v| 3.0 * v - 2.0).collect();
        let f = linear_fit(&x, &y).unwrap();
        assert!((f.slope - 3.0).abs() < 1e-14 && (f.intercept + 2.0).abs() < 1e-13);
        assert!((f.r_squared - 1.0).abs() < 1e-15);
        // Noisy: standard errors against the textbook formulas.
        let mut rng = Rng(11);
        let x = linspace(0.0, 1.0, 1000);
        let y: Vec<f64> = x
            .iter()
            .map(|&v| 0.5 * v + 1.0 + 0.1 * rng.normal())
            .collect();
        let f = linear_fit(&x, &y).unwrap();
        let sxx: f64 = x.iter().map(|&v| (v - 0.5) * (v - 0.5)).sum();
        let want_se = 0.1 / sxx.sqrt();
        assert!((f.slope_err / want_se - 1.0).abs() < 0.1);
        assert!((f.slope - 0.5).abs() < 3.0 * f.slope_err);
        assert!((f.intercept - 1.0).abs() < 3.0 * f.intercept_err);
        // Equal weights reproduce the unweighted fit; zero weights drop points.
        let w = vec![2.0; x.len()];
        let g = weighted_linear_fit(&x, &y, &w).unwrap();
        assert!((g.slope - f.slope).abs() < 1e-12 && (g.slope_err - f.slope_err).abs() < 1e-12);
        let xs = [0.0, 1.0, 2.0, 3.0];
        let ys = [0.0, 1.0, 2.0, 100.0];
        let h = weighted_linear_fit(&xs, &ys, &[1.0, 1.0, 1.0, 0.0]).unwrap();
        assert!((h.slope - 1.0).abs() < 1e-14 && h.n_points == 3);
        // Errors.
        assert_eq!(
            linear_fit(&[1.0, 2.0], &[1.0, 2.0]).unwrap_err(),
            FitError::TooFewPoints { needed: 3, got: 2 }
        );
        assert!(matches!(
            linear_fit(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]),
            Err(FitError::SingularJacobian { .. })
        ));
        assert!(matches!(
            linear_fit(&[1.0, 2.0, 3.0], &[1.0, 2.0]),
            Err(FitError::LengthMismatch { left: 3, right: 2 })
        ));
        assert!(matches!(
            linear_fit(&[1.0, f64::NAN, 3.0], &[1.0, 2.0, 3.0]),
            Err(FitError::NonFinite { .. })
        ));
        assert!(matches!(
            weighted_linear_fit(&xs, &ys, &[1.0, -1.0, 1.0, 1.0]),
            Err(FitError::InvalidInput(_))
        ));
    }

    #[test]
    fn centroid_fit_recovers_parameters() {
        let mut rng = Rng(3);
        for &(y0, yf, tau) in &[
            (0.25, 0.62, 3.0),
            (0.5, 0.58, 1.2),
            (0.25, 0.7, 8.0),
            (0.6, 0.4, 2.0),
        ] {
            let t = linspace(0.0, 40.0, 200);
            let y: Vec<f64> = t
                .iter()
                .map(|&ti| centroid_model(ti, y0, yf, tau) + 0.002 * rng.normal())
                .collect();
            let f = fit_centroid(&t, &y).unwrap();
            let rel = |a: f64, b: f64| (a / b - 1.0).abs();
            assert!(rel(f.tau_c, tau) < 0.05, "tau {} vs {tau}", f.tau_c);
            assert!(rel(f.y0, y0) < 0.05 && rel(f.yf, yf) < 0.05, "{f:?}");
            assert!((f.tau_c - tau).abs() < 4.0 * f.tau_c_err);
            assert!((f.xi_s - (yf - y0)).abs() < 4.0 * f.xi_s_err);
        }
        // Shuffled input gives the same answer.
        let t = linspace(0.0, 20.0, 30);
        let y: Vec<f64> = t
            .iter()
            .map(|&ti| centroid_model(ti, 0.3, 0.6, 2.0))
            .collect();
        let mut ts = t.clone();
        let mut ys = y.clone();
        ts.reverse();
        ys.reverse();
        let f = fit_centroid(&ts, &ys).unwrap();
        assert!((f.tau_c - 2.0).abs() < 1e-8 && (f.y0 - 0.3).abs() < 1e-8);
        assert!(matches!(
            fit_centroid(&t[..3], &y[..3]),
            Err(FitError::TooFewPoints { needed: 4, got: 3 })
        ));
    }

    /// The paper's raw eq:f, "+" branch (small species), valid only for moderate Pe.
    fn raw_small(y: f64, pe: f64, f: f64) -> f64 {
        let a = (1.0 - (-f * pe).exp()) * ((f - y) * pe).exp();
        a / (1.0 - (-(1.0 - f) * pe).exp() + a)
    }

    #[test]
    fn concentration_stable_form_matches_raw_and_ode() {
        for &f in &[0.3, 0.5, 0.7] {
            for &pe in &[0.1, 1.0, 5.0, 20.0, 100.0] {
                for k in 0..=20 {
                    let y = k as f64 / 20.0;
                    let s = concentration_small(y, pe, f);
                    assert!((s - raw_small(y, pe, f)).abs() < 1e-12);
                    // dφ_s/dy* = −Pe φ_s(1 − φ_s) (central difference).
                    let h = 1e-6;
                    let d = (concentration_small(y + h, pe, f) - concentration_small(y - h, pe, f))
                        / (2.0 * h);
                    assert!((d + pe * s * (1.0 - s)).abs() < 1e-5 * pe.max(1.0));
                    // Large species: dφ_l/dy* = +Pe φ_l(1 − φ_l).
                    let l = concentration_large(y, pe, f);
                    let dl = (concentration_large(y + h, pe, f)
                        - concentration_large(y - h, pe, f))
                        / (2.0 * h);
                    assert!((dl - pe * l * (1.0 - l)).abs() < 1e-5 * pe.max(1.0));
                }
            }
        }
        // f̄ = ½: plain logistic ½[1 + tanh(Pe(y* − ½)/2)].
        for &y in &[0.1f64, 0.45, 0.8] {
            let want = 0.5 * (1.0 + (3.0 * (y - 0.5) / 2.0).tanh());
            assert!((concentration_large(y, 3.0, 0.5) - want).abs() < 1e-15);
        }
    }

    #[test]
    fn concentration_mass_conservation_and_limits() {
        for &f in &[0.3, 0.5, 0.7] {
            for &pe in &[
                0.0, 1e-300, 1e-9, 0.01, 1.0, 5.0, 20.0, 100.0, 1000.0, 5000.0, 1e4,
            ] {
                let ym = transition_small(pe, f);
                let ms = integrate_profile(&|y| concentration_small(y, pe, f), ym);
                assert!((ms - f).abs() < 1e-6, "small f={f} pe={pe}: {ms}");
                let yl = transition_small(pe, 1.0 - f);
                let ml = integrate_profile(&|y| concentration_large(y, pe, f), yl);
                assert!((ml - f).abs() < 1e-6, "large f={f} pe={pe}: {ml}");
            }
            // Pe → 0: uniform, no NaN.
            assert!((concentration_small(0.2, 0.0, f) - f).abs() < 1e-15);
            assert!((concentration_large(0.9, 0.0, f) - f).abs() < 1e-15);
            // Negative Pe: mirror image, still conserving mass.
            let m = integrate_profile(&|y| concentration_small(y, -7.0, f), 0.5);
            assert!((m - f).abs() < 1e-6);
        }
        // No NaN or overflow for very large Pe (the raw form is NaN here).
        assert!(raw_small(0.2, 5000.0, 0.5).is_nan());
        for &pe in &[2000.0, 5000.0, 1e4, 1e8, f64::INFINITY] {
            for k in 0..=100 {
                let y = k as f64 / 100.0;
                for &f in &[0.3, 0.5] {
                    for v in [concentration_small(y, pe, f), concentration_large(y, pe, f)] {
                        assert!(v.is_finite() && (0.0..=1.0).contains(&v), "pe {pe} y {y}");
                    }
                }
            }
        }
        assert_eq!(concentration_small(0.2, 5000.0, 0.5), 1.0);
        assert!(concentration_small(0.8, 5000.0, 0.5) < 1e-300);
        // Slope derivative: analytic ∂φ/∂Pe against a central difference, incl. tiny Pe.
        for &pe in &[0.0f64, 1e-7, 0.3, 4.0, 60.0] {
            for &y in &[0.1, 0.5, 0.9] {
                let h = 1e-5;
                let lo = (pe - h).max(0.0);
                let num = (concentration_small(y, pe + h, 0.3) - concentration_small(y, lo, 0.3))
                    / (pe + h - lo);
                assert!((dphis_dpe(y, pe, 0.3) - num).abs() < 1e-6, "pe {pe} y {y}");
            }
        }
    }

    #[test]
    fn centroid_from_pe_reproduces_table() {
        let table = [
            (0.0, 0.500),
            (1.0, 0.541),
            (2.0, 0.579),
            (2.5, 0.597),
            (3.0, 0.613),
            (4.0, 0.641),
            (5.0, 0.663),
            (6.0, 0.680),
            (8.0, 0.704),
            (10.0, 0.719),
            (15.0, 0.736),
            (20.0, 0.742),
            (1e4, 0.750),
        ];
        for &(pe, want) in &table {
            let got = centroid_from_pe(pe, 0.5);
            assert!((got - want).abs() < 1e-3, "Pe {pe}: {got} vs {want}");
        }
        // Complete segregation of a rising species of mean f̄: centroid (1 + (1 − f̄))/2.
        assert!((centroid_from_pe(1e5, 0.3) - 0.85).abs() < 1e-3);
        assert!((centroid_from_pe(0.0, 0.3) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn fit_peclet_recovers_pe() {
        let mut rng = Rng(42);
        let y: Vec<f64> = (0..25).map(|k| (k as f64 + 0.5) / 25.0).collect();
        let sigma = 0.005;
        for &pe in &[0.5, 2.0, 10.0, 50.0] {
            for &f in &[0.3, 0.5] {
                for &rises in &[true, false] {
                    let c: Vec<f64> = y
                        .iter()
                        .map(|&yy| {
                            let v = if rises {
                                concentration_large(yy, pe, f)
                            } else {
                                concentration_small(yy, pe, f)
                            };
                            v + sigma * rng.normal()
                        })
                        .collect();
                    let fit = fit_peclet(&y, &c, f, rises).unwrap();
                    let z = (fit.pe - pe) / fit.pe_err;
                    assert!(z.abs() < 4.0, "Pe {pe} f {f} rises {rises}: {fit:?}");
                    assert!(
                        (fit.pe / pe - 1.0).abs() < 0.15,
                        "Pe {pe} f {f} rises {rises}: {fit:?}"
                    );
                    if f == 0.5 {
                        let want = if rises { fit.pe / 4.0 } else { -fit.pe / 4.0 };
                        assert!((fit.mid_slope_per_delta - want).abs() < 1e-12);
                        assert!((fit.mid_slope_err - fit.pe_err / 4.0).abs() < 1e-6 * fit.pe_err);
                        assert!(
                            (fit.centroid_rising - centroid_from_pe(fit.pe, 0.5)).abs() < 1e-12
                        );
                    }
                }
            }
        }
        // Errors.
        assert!(matches!(
            fit_peclet(&y, &y, 1.0, true),
            Err(FitError::InvalidInput(_))
        ));
        assert!(matches!(
            fit_peclet(&y[..1], &y[..1], 0.5, true),
            Err(FitError::TooFewPoints { .. })
        ));
    }

    #[test]
    fn fit_peclet_mixed_profile_gives_zero() {
        // A uniform profile (plus a tiny anti-segregating tilt) pins Pe on its bound at 0.
        let y: Vec<f64> = (0..25).map(|k| (k as f64 + 0.5) / 25.0).collect();
        let c: Vec<f64> = y.iter().map(|&v| 0.5 - 0.01 * (v - 0.5)).collect();
        let fit = fit_peclet(&y, &c, 0.5, true).unwrap();
        assert_eq!(fit.pe, 0.0);
        assert!((fit.centroid_rising - 0.5).abs() < 1e-9);
    }

    /// The paper's fitted parameters of spheres (its Table III, first row).
    fn sphere() -> (MuIParams, PhiIParams) {
        (
            MuIParams {
                mu_s: 0.37,
                mu_m: 0.74,
                i0: 0.38,
            },
            PhiIParams {
                phi_max: 0.59,
                b: 0.17,
                n: 1.18,
            },
        )
    }

    #[test]
    fn fit_mu_i_recovers_sphere_parameters() {
        let (truth, _) = sphere();
        let mut rng = Rng(5);
        let i: Vec<f64> = (0..40)
            .map(|k| 0.01 * 40f64.powf(k as f64 / 39.0))
            .collect();
        let mu: Vec<f64> = i
            .iter()
            .map(|&x| mu_of_i(&truth, x) + 0.002 * rng.normal())
            .collect();
        let f = fit_mu_i(&i, &mu).unwrap();
        let got = [f.params.mu_s, f.params.mu_m, f.params.i0];
        let want = [truth.mu_s, truth.mu_m, truth.i0];
        let err = [f.mu_s_err, f.mu_m_err, f.i0_err];
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 3.0 * err[k], "{f:?}");
            assert!((got[k] / want[k] - 1.0).abs() < 0.05, "{f:?}");
        }
        // Noiseless: exact.
        let mu0: Vec<f64> = i.iter().map(|&x| mu_of_i(&truth, x)).collect();
        let f0 = fit_mu_i(&i, &mu0).unwrap();
        assert!((f0.params.mu_m - 0.74).abs() < 1e-8 && (f0.params.i0 - 0.38).abs() < 1e-8);
        assert!(matches!(
            fit_mu_i(&[0.0, 0.1, 0.2, 0.3], &[0.4; 4]),
            Err(FitError::InvalidInput(_))
        ));
    }

    #[test]
    fn fit_phi_i_recovers_sphere_parameters() {
        let (_, truth) = sphere();
        let mut rng = Rng(9);
        let i: Vec<f64> = (0..40)
            .map(|k| 0.01 * 40f64.powf(k as f64 / 39.0))
            .collect();
        let phi: Vec<f64> = i
            .iter()
            .map(|&x| phi_of_i(&truth, x) + 0.0005 * rng.normal())
            .collect();
        let f = fit_phi_i(&i, &phi).unwrap();
        let got = [f.params.phi_max, f.params.b, f.params.n];
        let want = [truth.phi_max, truth.b, truth.n];
        let err = [f.phi_max_err, f.b_err, f.n_err];
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 3.0 * err[k], "{f:?}");
            assert!((got[k] / want[k] - 1.0).abs() < 0.05, "{f:?}");
        }
        let phi0: Vec<f64> = i.iter().map(|&x| phi_of_i(&truth, x)).collect();
        let f0 = fit_phi_i(&i, &phi0).unwrap();
        assert!((f0.params.n - 1.18).abs() < 1e-8 && (f0.params.b - 0.17).abs() < 1e-8);
    }
}
