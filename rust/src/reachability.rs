//! Assumption A1: is the reference y_d produced by some input u_d from x_d(0)?
//!
//! [`invert_reference`] inverts the plant step by step where A(k+1) B(x, k) has full
//! column rank: `u_d(k) = (A(k+1) B)^+ (y_d(k+1) - A(k+1) f(x_d(k), k))`, then
//! `x_d(k+1) = f + B u_d(k)`. The residual y_d - A x_d is zero (to round-off) exactly
//! when the reference is reachable.
//!
//! [`law_fixed_point`] is where law (3) can come to rest when it is not: the input with
//! `L(k) e(k+1) = 0` for every k, `u(k) = (L A B)^-1 L (y_d(k+1) - A f)`. Its error is
//! the floor that no number of trials removes (docs/theory.md, "Reachability (A1)").

use nalgebra::{DMatrix, DVector};

use crate::error::{check_finite, check_finite_at, check_len, IlcError};
use crate::laws::LearningGain;
use crate::plant::Plant;

/// A state and input trajectory computed from a reference.
#[derive(Debug, Clone, PartialEq)]
pub struct Inversion {
    /// n x r, time-major.
    pub u: Vec<f64>,
    /// (n+1) x p.
    pub x: Vec<f64>,
    /// y_d - A(k) x(k), (n+1) x m.
    pub residual: Vec<f64>,
    /// max over k of ||residual(k)||.
    pub max_residual: f64,
    /// The step where that maximum is reached.
    pub worst_step: usize,
    /// The largest factor by which the inversion itself magnifies a deviation of the
    /// state from one step to a later one: max over j <= k of ||Phi(k, j)|| (estimated
    /// along one direction) for the linearised inverse dynamics
    /// dx(k+1) = (I - B K A(k+1)) F_k dx(k), K the matrix that gives u(k). Far above 1
    /// (unstable inverse or zero dynamics) the computed x_d drifts from the exact one by
    /// round-off magnified this much, and a residual of that size says nothing about
    /// reachability. Infinite where the inverse dynamics overflow; NaN where a
    /// Jacobian was NaN (the growth is then unknown).
    pub amplification: f64,
}

/// Tracks how the inverse dynamics magnify one deviation direction: the running log
/// growth and its lowest value so far give max over j <= k of the growth from j to k.
struct Drift {
    direction: DVector<f64>,
    moved: DVector<f64>,
    log_growth: f64,
    lowest: f64,
    largest: f64,
}

impl Drift {
    fn new(p: usize) -> Self {
        // A fixed pseudo-random direction: one that no structured plant singles out.
        let mut rng = crate::noise::SplitMix64::new(0x1dc);
        let mut direction = DVector::from_fn(p, |_, _| rng.next_f64() - 0.5);
        direction /= direction.norm();
        Drift { moved: DVector::zeros(p), direction, log_growth: 0.0, lowest: 0.0, largest: 0.0 }
    }

    fn step(&mut self, transition: &DMatrix<f64>) {
        if !self.largest.is_finite() {
            return;
        }
        if transition.iter().any(|v| v.is_nan()) {
            self.largest = f64::NAN;
            return;
        }
        transition.mul_to(&self.direction, &mut self.moved);
        let norm = self.moved.norm();
        if !norm.is_finite() {
            // finite Jacobians whose product overflows: a growth beyond the f64 range
            self.largest = f64::INFINITY;
            return;
        }
        if norm == 0.0 {
            // The deviation is removed entirely: growth from here on starts afresh.
            self.lowest = f64::INFINITY;
            return;
        }
        self.direction.iter_mut().zip(self.moved.iter()).for_each(|(d, m)| *d = m / norm);
        self.log_growth += norm.ln();
        self.lowest = self.lowest.min(self.log_growth - norm.ln());
        self.largest = self.largest.max(self.log_growth - self.lowest);
    }

    fn amplification(&self) -> f64 {
        self.largest.exp()
    }
}

enum Solve<'a> {
    LeastSquares,
    Law(&'a LearningGain),
}

/// Relative singular-value tolerance below which A(k+1) B counts as rank deficient.
const RANK_TOL: f64 = 1e-12;

/// The horizon n of `values`, (n+1) x width time-major output values (`width` = (its
/// letter, its size)), after checking them and `x0` for `plant`: the shared start of
/// [`sweep`] and [`reachable_reference`].
fn checked_profile<P: Plant + ?Sized>(plant: &P, what: &'static str, values: &[f64], width: (&str, usize), x0: &[f64]) -> Result<usize, IlcError> {
    let (letter, w) = width;
    if w == 0 || !values.len().is_multiple_of(w) || values.len() < 2 * w {
        return Err(IlcError::DimensionMismatch {
            what,
            expected: format!("(n+1) x {letter} values with {letter} = {w} and n >= 1"),
            got: format!("{} values", values.len()),
        });
    }
    let n = values.len() / w - 1;
    crate::rollout::check_horizon(plant, n)?;
    check_finite(what, values)?;
    check_len("x0", x0.len(), plant.state_dim())?;
    check_finite("x0", x0)?;
    Ok(n)
}

/// The inversion of `plant` towards `reference` (module docs). With `steps`, F_k, G_k and
/// H_{k+1} of the inverted trajectory are appended to it step after step (as
/// [`crate::lifted::FlatSteps::new`] takes them), checked finite: the linearisation
/// along it, without evaluating the plant again.
fn sweep<P: Plant + ?Sized>(
    plant: &P,
    reference: &[f64],
    x0: &[f64],
    how: Solve<'_>,
    mut steps: Option<&mut Vec<f64>>,
) -> Result<Inversion, IlcError> {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    let n = checked_profile(plant, "reference", reference, ("m", m), x0)?;
    if let Solve::Law(gain) = &how {
        gain.validate(r, m, n)?;
    }
    crate::rollout::check_dims(plant)?;
    crate::rollout::check_jacobian(plant)?;
    crate::error::check_memory("horizon", crate::error::product(&[n + 1, p + r + m]))?;
    let mut x = vec![0.0; (n + 1) * p];
    let mut u = vec![0.0; n * r];
    x[..p].copy_from_slice(x0);
    let zero_u = vec![0.0; r];
    // Buffers of every step (the products are nalgebra's `*` written in place: the same
    // numbers without an allocation each).
    let (mut a, mut b, mut jac) = (DMatrix::zeros(m, p), DMatrix::zeros(p, r), DMatrix::zeros(p, p));
    let (mut ab, mut lab, mut gain_k) = (DMatrix::zeros(m, r), DMatrix::zeros(r, r), DMatrix::zeros(r, m));
    let (mut b_gain, mut b_gain_a, mut transition) = (DMatrix::zeros(p, m), DMatrix::zeros(p, p), DMatrix::zeros(p, p));
    let (mut xk, mut f, mut af, mut target) = (vec![0.0; p], DVector::zeros(p), DVector::zeros(m), DVector::zeros(m));
    let (mut uk, mut bu, mut xn) = (DVector::zeros(r), DVector::zeros(p), DVector::zeros(p));
    let mut drift = Drift::new(p);
    for k in 0..n {
        xk.copy_from_slice(&x[k * p..(k + 1) * p]);
        plant.output_matrix(k + 1, &mut a);
        plant.input_matrix(k, &xk, &mut b);
        a.mul_to(&b, &mut ab);
        check_finite_at("plant: A(k+1) B(x, k)", k, ab.as_slice())?;
        // B first: the step with u = 0 is f + B 0, NaN where B is infinite.
        plant.step(k, &xk, &zero_u, f.as_mut_slice());
        check_finite_at("plant: f(x, k)", k, f.as_slice())?;
        a.mul_to(&f, &mut af);
        target.iter_mut().zip(&reference[(k + 1) * m..(k + 2) * m]).zip(&af).for_each(|((t, y), af)| *t = y - af);
        check_finite_at("plant: A(k+1) f(x, k)", k, target.as_slice())?;
        // u(k) = K target; K (gain_k) also carries a deviation of x(k) into x(k+1) (see Drift).
        match &how {
            Solve::LeastSquares => {
                // On A(k+1) B divided by a power of two (exact), so the SVD cannot overflow.
                let scale = crate::norms::scale_below(ab.amax());
                let svd = crate::norms::svd("plant: A(k+1) B(x, k)", k, &ab / scale, true)?;
                let (smax, smin) = (svd.singular_values.max(), if m >= r { svd.singular_values.min() } else { 0.0 });
                if !(smin > RANK_TOL * smax) {
                    return Err(IlcError::InvalidParameter {
                        what: "plant",
                        message: format!(
                            "A(k+1) B(x, k) has no full column rank at k = {k} (singular values {:?}): assumption A3 fails",
                            (&svd.singular_values * scale).as_slice()
                        ),
                    });
                }
                let solve_err =
                    |e: &str| IlcError::InvalidParameter { what: "plant", message: format!("least-squares inversion failed at k = {k}: {e}") };
                uk.copy_from(&(svd.solve(&target, RANK_TOL * smax).map_err(solve_err)? / scale));
                gain_k.copy_from(&(svd.pseudo_inverse(RANK_TOL * smax).map_err(solve_err)? / scale));
            }
            Solve::Law(gain) => {
                let l = gain.at(k);
                let singular = || IlcError::InvalidParameter {
                    what: "learning_gain",
                    message: format!("L(k) A(k+1) B(x, k) is singular at k = {k}: law (3) has no rest point there"),
                };
                l.mul_to(&ab, &mut lab);
                let lu = lab.clone().lu();
                l.mul_to(&target, &mut uk);
                if !lu.solve_mut(&mut uk) {
                    return Err(singular());
                }
                gain_k.copy_from(l);
                if !lu.solve_mut(&mut gain_k) {
                    return Err(singular());
                }
            }
        }
        u[k * r..(k + 1) * r].copy_from_slice(uk.as_slice());
        b.mul_to(&uk, &mut bu);
        xn.iter_mut().zip(f.iter().zip(&bu)).for_each(|(x, (f, bu))| *x = f + bu);
        if !xn.iter().all(|v| v.is_finite()) {
            return Err(IlcError::Divergence { trial: 0, step: k + 1, what: "the inverted state", completed: 0 });
        }
        plant.state_jacobian(k, &xk, uk.as_slice(), &mut jac);
        if let Some(steps) = steps.as_deref_mut() {
            check_finite_at("plant jacobian", k, jac.as_slice())?;
            check_finite_at("plant input matrix B", k, b.as_slice())?;
            check_finite_at("plant output matrix A", k + 1, a.as_slice())?;
            steps.extend_from_slice(jac.as_slice());
            steps.extend_from_slice(b.as_slice());
            steps.extend_from_slice(a.as_slice());
        }
        // the inverse dynamics' transition (I - B K A(k+1)) F_k
        b.mul_to(&gain_k, &mut b_gain);
        b_gain.mul_to(&a, &mut b_gain_a);
        for ((i, j), v) in (0..p).flat_map(|j| (0..p).map(move |i| (i, j))).zip(b_gain_a.iter_mut()) {
            *v = if i == j { 1.0 } else { 0.0 } - *v;
        }
        b_gain_a.mul_to(&jac, &mut transition);
        drift.step(&transition);
        x[(k + 1) * p..(k + 2) * p].copy_from_slice(xn.as_slice());
    }
    let mut residual = vec![0.0; (n + 1) * m];
    let mut y = vec![0.0; m];
    let (mut max_residual, mut worst_step) = (0.0_f64, 0);
    for k in 0..=n {
        plant.output(k, &x[k * p..(k + 1) * p], &mut y);
        for j in 0..m {
            residual[k * m + j] = reference[k * m + j] - y[j];
        }
        let norm = crate::norms::euclidean(&residual[k * m..(k + 1) * m]);
        if !norm.is_finite() {
            return Err(IlcError::InvalidParameter {
                what: "plant",
                message: format!("the output A(k) x(k) of the inverted trajectory is not finite at k = {k}"),
            });
        }
        if norm > max_residual {
            max_residual = norm;
            worst_step = k;
        }
    }
    let amplification = drift.amplification();
    Ok(Inversion { u, x, residual, max_residual, worst_step, amplification })
}

/// u_d and x_d from y_d by least-squares inversion of the plant (see the module docs).
/// Errors when A(k+1) B(x_d(k), k) has no full column rank (A3).
pub fn invert_reference<P: Plant + ?Sized>(plant: &P, reference: &[f64], x0: &[f64]) -> Result<Inversion, IlcError> {
    sweep(plant, reference, x0, Solve::LeastSquares, None)
}

/// The rest point of law (3) with gain `gain`: the input with L(k) e(k+1) = 0 for all k,
/// its states, and its error (the residual), which is the error floor when the
/// reference is not reachable. Errors when L(k) A(k+1) B is singular.
pub fn law_fixed_point<P: Plant + ?Sized>(plant: &P, reference: &[f64], x0: &[f64], gain: &LearningGain) -> Result<Inversion, IlcError> {
    sweep(plant, reference, x0, Solve::Law(gain), None)
}

/// [`law_fixed_point`] and the linearisation along it, F_k, G_k and H_{k+1} of each step
/// one after the other (for [`crate::lifted::FlatSteps::new`]).
pub(crate) fn law_fixed_point_steps<P: Plant + ?Sized>(
    plant: &P,
    reference: &[f64],
    x0: &[f64],
    gain: &LearningGain,
) -> Result<(Inversion, Vec<f64>), IlcError> {
    let mut steps = Vec::new();
    let rest = sweep(plant, reference, x0, Solve::Law(gain), Some(&mut steps))?;
    Ok((rest, steps))
}

/// The gain L(k) = gamma (A(k+1) B(x(k), k))^+ along states x ((n or n+1) x p), for
/// k = 0..n-1. Where B does not depend on x, I - L(k) A(k+1) B = (1 - gamma) I, so
/// condition (4) holds with rho = |1 - gamma| for all x (when A(k+1) B has full column
/// rank, A3). Where B depends on x, that rho holds along the given states only.
pub fn inverse_gain<P: Plant + ?Sized>(plant: &P, states: &[f64], horizon: usize, gamma: f64) -> Result<LearningGain, IlcError> {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    crate::rollout::check_horizon(plant, horizon)?;
    if states.len() != (horizon + 1) * p {
        check_len("states", states.len(), horizon * p)?;
    }
    check_finite("states", states)?;
    if !gamma.is_finite() {
        return Err(IlcError::InvalidParameter { what: "gamma", message: format!("must be finite, got {gamma}") });
    }
    crate::rollout::check_dims(plant)?;
    crate::error::check_memory("horizon", crate::error::product(&[horizon, r, m]))?;
    let mut a = DMatrix::zeros(m, p);
    let mut b = DMatrix::zeros(p, r);
    let mut gains = Vec::with_capacity(horizon);
    for k in 0..horizon {
        plant.output_matrix(k + 1, &mut a);
        plant.input_matrix(k, &states[k * p..(k + 1) * p], &mut b);
        let ab = &a * &b;
        let sv = crate::norms::singular_values("plant: A(k+1) B(x, k)", k, &ab)?;
        let (smax, smin) = (sv.max(), if m >= r { sv.min() } else { 0.0 });
        if !(smin > RANK_TOL * smax) {
            return Err(IlcError::InvalidParameter {
                what: "plant",
                message: format!("A(k+1) B(x, k) has no full column rank at k = {k}: assumption A3 fails"),
            });
        }
        // On A(k+1) B over a power of two (exact), so the SVD inside cannot overflow.
        let scale = crate::norms::scale_below(ab.amax());
        let pinv = crate::norms::svd("plant: A(k+1) B(x, k)", k, &ab / scale, true)?
            .pseudo_inverse(RANK_TOL * smax / scale)
            .map_err(|e| IlcError::InvalidParameter { what: "plant", message: format!("pseudo-inverse failed at k = {k}: {e}") })?
            / scale;
        gains.push(pinv * gamma);
    }
    Ok(LearningGain::TimeVarying(gains))
}

/// A reference the plant can produce, built by [`reachable_reference`].
#[derive(Debug, Clone, PartialEq)]
pub struct Reachable {
    /// n x r, time-major: the input that produces it from `x[0]`.
    pub u: Vec<f64>,
    /// (n+1) x p: its states.
    pub x: Vec<f64>,
    /// (n+1) x m: every output, A(k) x(k): the reachable reference.
    pub y: Vec<f64>,
    /// (n+1) x q: the desired selected outputs minus those produced (zero where they can
    /// be followed: from k = d on, to the Newton tolerance).
    pub residual: Vec<f64>,
    /// max over k of ||residual(k)||.
    pub max_residual: f64,
    /// d: the first step at which u(k) moves the selected outputs.
    pub relative_degree: usize,
}

/// Largest number of Newton steps per k in [`reachable_reference`].
const NEWTON_STEPS: usize = 50;

/// Beyond the paper: a reference the model can produce from a desired profile of some of
/// its outputs (`outputs`, q indices into y; `desired` (n+1) x q, time-major), as
/// `SingleLink.reference()` does for the paper's plant. With d the relative degree of
/// the selected outputs (the first d with A_sel(d) F..F B(x0, 0) != 0), u(k) makes
/// A_sel(k+d) x(k+d) = desired(k+d) for k = 0..n-d, solved by Newton steps (at most 50,
/// to 1e-14 relative) on the d-step map from x(k) with the later inputs at zero (they do
/// not reach y_sel(k+d)), its Jacobian A_sel(k+d) F_{k+d-1}..F_{k+1} B(x(k), k) in least
/// squares (more outputs than inputs: the closest in the 2-norm). The last d-1 inputs
/// move no selected output within the horizon and hold the one before. The outputs up to
/// k = d-1 are fixed by x(0) = `x0`: a desired value there that x0 does not give stays
/// in the residual.
pub fn reachable_reference<P: Plant + ?Sized>(plant: &P, desired: &[f64], outputs: &[usize], x0: &[f64]) -> Result<Reachable, IlcError> {
    let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
    let q = outputs.len();
    if q == 0 || outputs.iter().any(|&j| j >= m) {
        return Err(IlcError::InvalidParameter { what: "outputs", message: format!("expected indices of the plant's {m} outputs, got {outputs:?}") });
    }
    let n = checked_profile(plant, "desired", desired, ("q", q), x0)?;
    crate::rollout::check_dims(plant)?;
    crate::rollout::check_jacobian(plant)?;
    crate::error::check_memory("horizon", crate::error::product(&[n + 1, p + r + m + q]))?;
    let selected = |k: usize, a: &mut DMatrix<f64>| -> DMatrix<f64> {
        plant.output_matrix(k, a);
        a.select_rows(outputs.iter())
    };
    let zero_u = vec![0.0; r];
    // The d-step map from x at step k with input u (later inputs zero): the selected
    // outputs at k + d and, with `jacobian`, their derivative in u.
    let ahead = |k: usize, x: &[f64], u: &[f64], d: usize, jacobian: bool| -> (DVector<f64>, Option<DMatrix<f64>>) {
        let mut b = DMatrix::zeros(p, r);
        plant.input_matrix(k, x, &mut b);
        let mut xs = vec![0.0; p];
        plant.step(k, x, u, &mut xs);
        let mut chain = b; // d x(k+j) / d u(k)
        let mut jac = DMatrix::zeros(p, p);
        let mut next = vec![0.0; p];
        for j in 1..d {
            if jacobian {
                plant.state_jacobian(k + j, &xs, &zero_u, &mut jac);
                chain = &jac * chain;
            }
            plant.step(k + j, &xs, &zero_u, &mut next);
            std::mem::swap(&mut xs, &mut next);
        }
        let mut a = DMatrix::zeros(m, p);
        let a_sel = selected(k + d, &mut a);
        let y = &a_sel * DVector::from_column_slice(&xs);
        (y, jacobian.then(|| a_sel * chain))
    };
    // d from x0 at k = 0: the first step the input reaches
    let mut d = 0;
    for j in 1..=n {
        let (_, jac) = ahead(0, x0, &zero_u, j, true);
        let jac = jac.unwrap_or_else(|| DMatrix::zeros(q, r));
        check_finite_at("the selected outputs' Markov parameter", j, jac.as_slice())?;
        if jac.amax() > 0.0 {
            d = j;
            break;
        }
    }
    if d == 0 {
        return Err(IlcError::InvalidParameter { what: "outputs", message: "no input moves the selected outputs within the horizon".into() });
    }
    let mut x = vec![0.0; (n + 1) * p];
    let mut u = vec![0.0; n * r];
    x[..p].copy_from_slice(x0);
    for k in 0..n {
        let xk = x[k * p..(k + 1) * p].to_vec();
        let mut uk = if k > 0 { u[(k - 1) * r..k * r].to_vec() } else { vec![0.0; r] };
        if k + d <= n {
            let target = DVector::from_column_slice(&desired[(k + d) * q..(k + d + 1) * q]);
            let tolerance = 1e-14 * target.amax().max(1.0);
            for _ in 0..NEWTON_STEPS {
                let (y, jac) = ahead(k, &xk, &uk, d, true);
                let miss = &target - y;
                check_finite_at("the d-step prediction of the selected outputs", k, miss.as_slice())?;
                if miss.amax() <= tolerance {
                    break;
                }
                let jac = jac.unwrap_or_else(|| DMatrix::zeros(q, r));
                check_finite_at("the selected outputs' Markov parameter", k, jac.as_slice())?;
                let scale = crate::norms::scale_below(jac.amax().max(f64::MIN_POSITIVE));
                let svd = crate::norms::svd("the selected outputs' Markov parameter", k, &jac / scale, true)?;
                let tol = RANK_TOL * svd.singular_values.max();
                let step = svd
                    .solve(&miss, tol)
                    .map_err(|e| IlcError::InvalidParameter { what: "outputs", message: format!("the Newton step at k = {k} failed: {e}") })?
                    / scale;
                if step.iter().all(|s| *s == 0.0) {
                    break;
                }
                uk.iter_mut().zip(step.iter()).for_each(|(ui, si)| *ui += si);
            }
        }
        u[k * r..(k + 1) * r].copy_from_slice(&uk);
        let mut next = vec![0.0; p];
        plant.step(k, &xk, &uk, &mut next);
        if !next.iter().all(|v| v.is_finite()) {
            return Err(IlcError::Divergence { trial: 0, step: k + 1, what: "the reachable reference's state", completed: 0 });
        }
        x[(k + 1) * p..(k + 2) * p].copy_from_slice(&next);
    }
    let mut y = vec![0.0; (n + 1) * m];
    let mut residual = vec![0.0; (n + 1) * q];
    let mut max_residual = 0.0_f64;
    for k in 0..=n {
        plant.output(k, &x[k * p..(k + 1) * p], &mut y[k * m..(k + 1) * m]);
        for (i, &j) in outputs.iter().enumerate() {
            residual[k * q + i] = desired[k * q + i] - y[k * m + j];
        }
        max_residual = max_residual.max(crate::norms::euclidean(&residual[k * q..(k + 1) * q]));
    }
    Ok(Reachable { u, x, y, residual, max_residual, relative_degree: d })
}
