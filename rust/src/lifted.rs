//! Beyond the paper: the lifted (trial-domain) view of law (3) along a trajectory.
//!
//! Linearised about (x_bar, u_bar), a trial maps input deviations to output deviations,
//! `dx(k+1) = F_k dx(k) + G_k du(k)`, `dy(k) = H_k dx(k)`, with F_k = d step / d x,
//! G_k = B(x_bar(k), k), H_k = A(k). Stacking du(0..n-1) and dy(1..n) gives the lifted
//! map P (block lower triangular), and law (3) becomes `du_{i+1} = (I - L P) du_i` with
//! L = blockdiag(L(0), ..., L(n-1)).
//!
//! * The spectral radius of M = I - L P is the largest spectral radius of its diagonal
//!   blocks I - L(k) A(k+1) B(x_bar(k), k): the paper's asymptotic condition (4) is about
//!   these blocks.
//! * sigma_max(M) < 1 means monotonic convergence of ||du|| (2-norm over the trial).
//! * The learning transient is ||M^j|| over j; its peak can be huge even when (4) holds.
//!
//! P is never formed: products with P and P^T are forward and adjoint sweeps, so memory
//! and time per product are linear in the horizon n.

use nalgebra::{DMatrix, DVector, DVectorView, DVectorViewMut};

use crate::error::{check_finite, check_finite_at, check_len, check_memory, product, IlcError};
use crate::laws::LearningGain;
use crate::plant::Plant;

/// A plant linearised along a trajectory (x_bar, u_bar): F_k = d step / d x,
/// G_k = B(x_bar(k), k) and H_{k+1} = A(k+1), k = 0..n-1. It applies the lifted map T
/// (du(0..n-1) to dy(1..n)) and its transpose by sweeps through the model, and solves
/// the quadratic problems of the model-based laws by a Riccati recursion: time and
/// memory linear in n, never an n x n matrix.
#[derive(Debug, Clone)]
pub struct Linearization {
    n: usize,
    p: usize,
    r: usize,
    m: usize,
    f: Vec<DMatrix<f64>>, // F_k, k = 0..n-1
    g: Vec<DMatrix<f64>>, // G_k, k = 0..n-1
    h: Vec<DMatrix<f64>>, // H_k, k = 1..n (stored at k-1)
}

/// F_k, G_k and H_{k+1} of a [`Linearization`], k = 0..n-1.
pub(crate) type Parts<'a> = (&'a [DMatrix<f64>], &'a [DMatrix<f64>], &'a [DMatrix<f64>]);

/// The linearisation of a plant along a trajectory, with the gain of law (3).
#[derive(Debug, Clone)]
pub struct LiftedSystem {
    lin: Linearization,
    gain: LearningGain,
}

/// What [`LiftedSystem::analyze`] finds.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftedReport {
    /// sigma_max(I - L P), by Lanczos (a lower estimate that converges to it).
    pub sigma_max: f64,
    /// max_k spectral radius of I - L(k) A(k+1) B(x_bar(k), k) = spectral radius of M.
    pub spectral_radius: f64,
    /// Lower bounds of ||M^j||_2 for j = 0..=max_power (1 at j = 0), as
    /// [`LiftedSystem::analyze`] describes.
    pub power_norms: Vec<f64>,
    /// max_j ||M^j||_2 and the j where it is reached.
    pub peak_norm: f64,
    pub peak_power: usize,
    /// The powers where Lanczos ran (step 3 of [`LiftedSystem::analyze`]).
    pub refined_powers: Vec<usize>,
}

impl Linearization {
    /// Linearises `plant` along states `x_bar` ((n+1) x p) and inputs `u_bar` (n x r).
    pub fn new<P: Plant + ?Sized>(plant: &P, x_bar: &[f64], u_bar: &[f64]) -> Result<Self, IlcError> {
        let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
        if r == 0 || !u_bar.len().is_multiple_of(r) || u_bar.is_empty() {
            return Err(IlcError::DimensionMismatch {
                what: "inputs",
                expected: format!("n x r values with r = {r} and n >= 1"),
                got: format!("{} values", u_bar.len()),
            });
        }
        let n = u_bar.len() / r;
        crate::rollout::check_horizon(plant, n)?;
        check_len("states", x_bar.len(), (n + 1) * p)?;
        check_finite("states", x_bar)?;
        check_finite("inputs", u_bar)?;
        // F_k, G_k and H_k of every step.
        let per_step = product(&[p, p]).zip(product(&[p, r])).zip(product(&[m, p])).and_then(|((a, b), c)| a.checked_add(b)?.checked_add(c));
        check_memory("horizon", per_step.and_then(|s| s.checked_mul(n)))?;
        let mut f = Vec::with_capacity(n);
        let mut g = Vec::with_capacity(n);
        let mut h = Vec::with_capacity(n);
        for k in 0..n {
            let xk = &x_bar[k * p..(k + 1) * p];
            let mut fk = DMatrix::zeros(p, p);
            plant.state_jacobian(k, xk, &u_bar[k * r..(k + 1) * r], &mut fk);
            let mut gk = DMatrix::zeros(p, r);
            plant.input_matrix(k, xk, &mut gk);
            let mut hk = DMatrix::zeros(m, p);
            plant.output_matrix(k + 1, &mut hk);
            check_finite_at("plant jacobian", k, fk.as_slice())?;
            check_finite_at("plant input matrix B", k, gk.as_slice())?;
            check_finite_at("plant output matrix A", k + 1, hk.as_slice())?;
            f.push(fk);
            g.push(gk);
            h.push(hk);
        }
        Ok(Linearization { n, p, r, m, f, g, h })
    }

    /// Linearises `plant` along its own trial from `x0` with input `u` (no disturbance):
    /// the model's prediction of the trial, as the model-based laws use it.
    pub fn along_trial<P: Plant + ?Sized>(plant: &P, x0: &[f64], u: &[f64]) -> Result<Self, IlcError> {
        let (p, r, m) = (plant.state_dim(), plant.input_dim(), plant.output_dim());
        let n = u.len() / r.max(1);
        let (mut x, mut y) = (vec![0.0; (n + 1) * p], vec![0.0; (n + 1) * m]);
        crate::rollout(plant, x0, u, None, None, &mut x, &mut y)?;
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(IlcError::InvalidParameter {
                what: "model",
                message: format!("the model's prediction of the trial is not finite at k = {}", i / p),
            });
        }
        Linearization::new(plant, &x, u)
    }

    /// n, the horizon.
    pub fn horizon(&self) -> usize {
        self.n
    }

    /// F_k, G_k (k = 0..n-1) and H_{k+1} (stored at k).
    pub(crate) fn parts(&self) -> Parts<'_> {
        (&self.f, &self.g, &self.h)
    }

    /// (p, r, m).
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.p, self.r, self.m)
    }

    /// `out = T v`: v is du(0..n-1) (n x r), out is dy(1..n) (n x m). No allocation per
    /// step: the products go into buffers (gemv, the arithmetic of `*`).
    pub fn apply_t(&self, v: &[f64], out: &mut [f64]) {
        let (p, r, m) = (self.p, self.r, self.m);
        let (mut dx, mut fdx, mut gv) = (DVector::<f64>::zeros(p), DVector::<f64>::zeros(p), DVector::<f64>::zeros(p));
        for k in 0..self.n {
            // dx(k+1) = F_k dx(k) + G_k du(k)
            fdx.gemv(1.0, &self.f[k], &dx, 0.0);
            gv.gemv(1.0, &self.g[k], &DVectorView::from_slice(&v[k * r..(k + 1) * r], r), 0.0);
            dx.iter_mut().zip(fdx.iter().zip(gv.iter())).for_each(|(d, (a, b))| *d = a + b);
            DVectorViewMut::from_slice(&mut out[k * m..(k + 1) * m], m).gemv(1.0, &self.h[k], &dx, 0.0);
        }
    }

    /// `out = T^T w` by the adjoint sweep backwards in time: w is (n x m), out is (n x r).
    pub fn apply_tt(&self, w: &[f64], out: &mut [f64]) {
        let (p, r, m) = (self.p, self.r, self.m);
        let (mut lambda, mut hw) = (DVector::<f64>::zeros(p), DVector::<f64>::zeros(p));
        for k in (0..self.n).rev() {
            // lambda(k+1) = H_{k+1}^T w(k+1) + F_{k+1}^T lambda(k+2)
            hw.gemv_tr(1.0, &self.h[k], &DVectorView::from_slice(&w[k * m..(k + 1) * m], m), 0.0);
            lambda.iter_mut().zip(hw.iter()).for_each(|(l, h)| *l += h);
            DVectorViewMut::from_slice(&mut out[k * r..(k + 1) * r], r).gemv_tr(1.0, &self.g[k], &lambda, 0.0);
            hw.gemv_tr(1.0, &self.f[k], &lambda, 0.0);
            std::mem::swap(&mut lambda, &mut hw);
        }
    }

    /// ||Q^(1/2) T||_2^2, the largest eigenvalue of T^T Q T, by `iterations` steps of the
    /// power method from a fixed start (a lower estimate that converges to it from below).
    pub fn gain_squared(&self, q: &DMatrix<f64>, iterations: usize) -> f64 {
        let (r, m) = (self.r, self.m);
        let mut v: Vec<f64> = (0..self.n * r).map(|i| 1.0 + 0.5 * ((i as f64) * 0.7).sin()).collect();
        let (mut tv, mut w) = (vec![0.0; self.n * m], vec![0.0; self.n * r]);
        let mut estimate = 0.0;
        for _ in 0..iterations {
            let norm = crate::norms::euclidean(&v);
            if norm == 0.0 || !norm.is_finite() {
                return estimate;
            }
            v.iter_mut().for_each(|x| *x /= norm);
            self.apply_t(&v, &mut tv);
            let mut qtv = tv.clone();
            for (chunk, out) in tv.chunks_exact(m).zip(qtv.chunks_exact_mut(m)) {
                out.copy_from_slice((q * DVectorView::from_slice(chunk, m)).as_slice());
            }
            estimate = dot(&tv, &qtv);
            self.apply_tt(&qtv, &mut w);
            std::mem::swap(&mut v, &mut w);
        }
        estimate
    }

    /// The du (n x r) that minimises
    /// `sum_k ||e(k) - (T du)(k)||^2_Q + ||du(k)||^2_R + ||u(k) + du(k)||^2_S`
    /// over k = 0..n-1, with `e` the lifted error e(1..n) (n x m) and `u` (n x r) the
    /// current input (S may be zero). Solved as the LQ tracking problem it is, by a
    /// backward Riccati recursion and a forward pass: O(n p^3) time, O(n r p) memory.
    /// Where a stage's Hessian is singular (R = S = 0 and an input that moves no output
    /// within the trial, as the last d-1 of relative degree d), that stage takes the
    /// least-norm step.
    pub fn solve_quadratic(
        &self,
        e: &[f64],
        u: &[f64],
        q: &DMatrix<f64>,
        r_weight: &DMatrix<f64>,
        s_weight: &DMatrix<f64>,
        du: &mut [f64],
    ) -> Result<(), IlcError> {
        let (p, r, m, n) = (self.p, self.r, self.m, self.n);
        let mut gains: Vec<DMatrix<f64>> = Vec::with_capacity(n); // K_k, r x p
        let mut feed: Vec<DVector<f64>> = Vec::with_capacity(n); // k_k, r
        let mut big_p = DMatrix::<f64>::zeros(p, p);
        let mut small_p = DVector::<f64>::zeros(p);
        for k in (0..n).rev() {
            let (fk, gk, hk) = (&self.f[k], &self.g[k], &self.h[k]);
            let ek = DVectorView::from_slice(&e[k * m..(k + 1) * m], m);
            let uk = DVectorView::from_slice(&u[k * r..(k + 1) * r], r);
            // The cost of dx(k+1) = z: z' M z - 2 c' z.
            let qh = q * hk;
            let mut mm = hk.tr_mul(&qh) + &big_p;
            mm = (&mm + mm.transpose()) * 0.5;
            let c = qh.tr_mul(&ek) + &small_p;
            let mg = &mm * gk;
            let mut w = gk.tr_mul(&mg) + r_weight + s_weight;
            w = (&w + w.transpose()) * 0.5;
            let winv = symmetric_pseudo_inverse(&w).ok_or_else(|| IlcError::InvalidParameter {
                what: "model",
                message: format!("the quadratic problem of the law is not finite at k = {k} (a model or weight too large)"),
            })?;
            let gain = &winv * mg.tr_mul(fk); // W^-1 G' M F
            let ff = &winv * (gk.tr_mul(&c) - s_weight * uk); // W^-1 (G' c - S u)
                                                              // P_k = F' M (F - G K), p_k = F' (c - M G k)
            big_p = fk.tr_mul(&(&mm * (fk - gk * &gain)));
            big_p = (&big_p + big_p.transpose()) * 0.5;
            small_p = fk.tr_mul(&(&c - &mg * &ff));
            gains.push(gain);
            feed.push(ff);
        }
        gains.reverse();
        feed.reverse();
        let mut dx = DVector::<f64>::zeros(p);
        for k in 0..n {
            let step = &feed[k] - &gains[k] * &dx;
            du[k * r..(k + 1) * r].copy_from_slice(step.as_slice());
            dx = &self.f[k] * &dx + &self.g[k] * &step;
        }
        if let Some(i) = du.iter().position(|v| !v.is_finite()) {
            return Err(IlcError::InvalidParameter {
                what: "model",
                message: format!("the law's quadratic problem gave a non-finite input at k = {}", i / r),
            });
        }
        Ok(())
    }
}

/// The pseudo-inverse of a symmetric positive semi-definite matrix, eigenvalues below
/// 1e-12 of the largest taken as 0 (an all-zero matrix gives zero); `None` when it is not
/// finite or its eigendecomposition does not converge (see norms::symmetric_eigen).
fn symmetric_pseudo_inverse(w: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let eig = crate::norms::symmetric_eigen("W", w).ok()?;
    let largest = eig.eigenvalues.iter().fold(0.0_f64, |a, &b| a.max(b.abs()));
    let cut = 1e-12 * largest;
    let mut out = DMatrix::zeros(w.nrows(), w.ncols());
    for (i, &lambda) in eig.eigenvalues.iter().enumerate() {
        if lambda > cut && lambda > 0.0 {
            let v = eig.eigenvectors.column(i);
            out += (v * v.transpose()) / lambda;
        }
    }
    Some(out)
}

impl LiftedSystem {
    /// Linearises `plant` along states `x_bar` ((n+1) x p) and inputs `u_bar` (n x r).
    pub fn new<P: Plant + ?Sized>(plant: &P, x_bar: &[f64], u_bar: &[f64], gain: &LearningGain) -> Result<Self, IlcError> {
        let (r, m) = (plant.input_dim(), plant.output_dim());
        let lin = Linearization::new(plant, x_bar, u_bar)?;
        gain.validate(r, m, lin.n)?;
        Ok(LiftedSystem { lin, gain: gain.clone() })
    }

    /// n r, the dimension of the lifted input.
    pub fn dim(&self) -> usize {
        self.lin.n * self.lin.r
    }

    /// `out = P v`: v is du(0..n-1) (n x r), out is dy(1..n) (n x m).
    pub fn apply_p(&self, v: &[f64], out: &mut [f64]) {
        self.lin.apply_t(v, out)
    }

    /// `out = P^T w` by the adjoint sweep: w is (n x m), out is (n x r).
    pub fn apply_pt(&self, w: &[f64], out: &mut [f64]) {
        self.lin.apply_tt(w, out)
    }

    /// `out = (I - L P) v`.
    pub fn apply_m(&self, v: &[f64], out: &mut [f64], scratch: &mut [f64]) {
        let (r, m) = (self.lin.r, self.lin.m);
        self.apply_p(v, scratch);
        for k in 0..self.lin.n {
            let lz = &mut out[k * r..(k + 1) * r];
            DVectorViewMut::from_slice(lz, r).gemv(1.0, self.gain.at(k), &DVectorView::from_slice(&scratch[k * m..(k + 1) * m], m), 0.0);
            lz.iter_mut().zip(&v[k * r..(k + 1) * r]).for_each(|(o, vi)| *o = vi - *o);
        }
    }

    /// `out = (I - L P)^T v = v - P^T L^T v`.
    pub fn apply_mt(&self, v: &[f64], out: &mut [f64], scratch: &mut [f64]) {
        let (r, m) = (self.lin.r, self.lin.m);
        for k in 0..self.lin.n {
            DVectorViewMut::from_slice(&mut scratch[k * m..(k + 1) * m], m).gemv_tr(
                1.0,
                self.gain.at(k),
                &DVectorView::from_slice(&v[k * r..(k + 1) * r], r),
                0.0,
            );
        }
        self.apply_pt(scratch, out);
        for (o, vi) in out.iter_mut().zip(v) {
            *o = vi - *o;
        }
    }

    /// ||M^j du0|| for j = 0..=max_power: the transient law (3) follows from the initial
    /// input error du0 (length n r), one product with M per power, so linear in
    /// max_power (see [`propagated_norms`]).
    pub fn input_error_norms(&self, du0: &[f64], max_power: usize) -> Result<Vec<f64>, IlcError> {
        if du0.len() != self.dim() {
            return Err(IlcError::DimensionMismatch {
                what: "initial_error",
                expected: format!("{} values (n x r)", self.dim()),
                got: format!("{}", du0.len()),
            });
        }
        let mut scratch = vec![0.0; self.lin.n * self.lin.m];
        propagated_norms(du0, max_power, |v, out| self.apply_m(v, out, &mut scratch), crate::norms::euclidean)
    }

    /// The learning transient of a run predicted before it starts: from the error of the
    /// plant's first trial from `x0` with input `u0` (n x r, no disturbance) against
    /// `reference` ((n+1) x m), [`error_transient`](Self::error_transient) in the
    /// linearisation along the trajectory the run comes to rest on, law (3)'s rest point
    /// ([`law_fixed_point`](crate::law_fixed_point), x_d itself for a reachable reference),
    /// or along the first trial where that does not exist (relative degree above 1,
    /// L A B singular) or is not to be trusted (its inversion amplifies round-off by
    /// more than 1e6). Returns max_k |e_j(k)| for j = 0..trials-1 (e(0) is left out, no
    /// input moves it), exact for a linear plant without disturbance, and the rest point
    /// when it was used (its residual is the error floor of an unreachable reference).
    pub fn predicted_transient<P: Plant + ?Sized>(
        plant: &P,
        x0: &[f64],
        u0: &[f64],
        reference: &[f64],
        gain: &LearningGain,
        relative_degree: usize,
        trials: usize,
    ) -> Result<(Vec<f64>, Option<crate::Inversion>), IlcError> {
        let (p, m) = (plant.state_dim(), plant.output_dim());
        let n = u0.len() / plant.input_dim().max(1);
        check_len("reference", reference.len(), (n + 1) * m)?;
        check_memory("horizon", product(&[n + 1, p + m]))?;
        let (mut x, mut y) = (vec![0.0; (n + 1) * p], vec![0.0; (n + 1) * m]);
        crate::rollout(plant, x0, u0, None, None, &mut x, &mut y)?;
        if let Some(i) = x.iter().chain(&y).position(|v| !v.is_finite()) {
            return Err(IlcError::InvalidParameter {
                what: "u0",
                message: format!("the first trial is not finite at k = {}", if i < x.len() { i / p } else { (i - x.len()) / m.max(1) }),
            });
        }
        let e0: Vec<f64> = reference[m..].iter().zip(&y[m..]).map(|(r, y)| r - y).collect();
        // Along the rest point, its sweep's own Jacobians (the plant is not evaluated again).
        let rest = if relative_degree == 1 { crate::reachability::law_fixed_point_steps(plant, reference, x0, gain).ok() } else { None };
        let rest = rest.filter(|(r, _)| r.amplification <= 1e6 && r.x.iter().chain(&r.u).all(|v| v.is_finite()));
        let (errors, rest) = match rest {
            Some((rest, steps)) => (FlatSteps::new((p, plant.input_dim(), m), &steps, gain, 1).error_transient(&e0, trials)?, Some(rest)),
            None => (LiftedSystem::new(plant, &x, u0, gain)?.error_transient(&e0, relative_degree, trials)?, None),
        };
        Ok((errors, rest))
    }

    /// max_k |e_j(k)| (over outputs and k = 1..n) for j = 0..trials-1: the errors law (3)
    /// gives in the linearisation from the first trial's error e0 (n x m, k = 1..n),
    /// e_{j+1} = e_j - P z_j with z_j(k) = L(k) e_j(k+d) for k <= n-d and 0 after (the
    /// last d-1 inputs stay as they are, as in the law). One product with P per trial.
    pub fn error_transient(&self, e0: &[f64], relative_degree: usize, trials: usize) -> Result<Vec<f64>, IlcError> {
        let (n, m) = (self.lin.n, self.lin.m);
        check_len("first error", e0.len(), n * m)?;
        crate::laws::check_relative_degree(relative_degree, n)?;
        FlatSteps::from_linearization(&self.lin, &self.gain, relative_degree).error_transient(e0, trials)
    }

    /// max_k spectral radius of the diagonal blocks I - L(k) A(k+1) B; an error when a
    /// block is not finite (its eigenvalues would be NaN, and a maximum would drop them).
    pub fn spectral_radius(&self) -> Result<f64, IlcError> {
        let identity = DMatrix::<f64>::identity(self.lin.r, self.lin.r);
        (0..self.lin.n).try_fold(0.0_f64, |sup, k| {
            let block = &identity - self.gain.at(k) * (&self.lin.h[k] * &self.lin.g[k]);
            Ok(sup.max(crate::norms::spectral_radius("I - L(k) A(k+1) B(x, k)", k, &block)?))
        })
    }

    /// sigma_max(M) and lower bounds of ||M^j||_2 for j = 1..=max_power, in time linear
    /// in max_power (and in n):
    ///
    /// 1. sigma_max by Lanczos on M^T M (`iterations` Krylov vectors at most, fewer once
    ///    the top Ritz value has converged), which also gives M's top right singular
    ///    vector.
    /// 2. A scan: a block Q_0 of [`SCAN_DIRECTIONS`] orthonormal directions (that
    ///    singular vector and random ones from `seed`) is followed through the powers,
    ///    M Q_{j-1} = Q_j R_j, so M^j Q_0 = Q_j S_j with S_j = R_j S_{j-1} and
    ///    ||M^j Q_0||_2 = ||S_j||_2 <= ||M^j||_2: one product with M per direction and
    ///    power. It equals ||M^j||_2 when the block spans the input space (n r <= 8).
    /// 3. At the power where the bounds peak, Lanczos on (M^j)^T M^j started from the
    ///    scan's best direction there (exact once `iterations` >= n r); its Ritz vector
    ///    is followed through every power too (one product per power). Repeated at the
    ///    new peak, or when the peak is refined at its neighbour with the larger bound,
    ///    [`REFINEMENTS`] times in all.
    ///
    /// Every value is raised to rho(M)^j, itself a lower bound. Products are kept in
    /// range by exact powers of two, so a huge transient neither overflows nor
    /// underflows before the floating-point range does.
    pub fn analyze(&self, max_power: usize, iterations: usize, seed: u64) -> Result<LiftedReport, IlcError> {
        if max_power == 0 || iterations == 0 {
            return Err(IlcError::InvalidParameter { what: if max_power == 0 { "max_power" } else { "iterations" }, message: "must be >= 1".into() });
        }
        // One norm and one b x b block per power: sized by the user.
        check_memory("max_power", max_power.checked_add(1).and_then(|j| j.checked_mul(1 + SCAN_DIRECTIONS * SCAN_DIRECTIONS)))?;
        let d = self.dim();
        let k = iterations.min(d);
        let spectral_radius = self.spectral_radius()?;
        let mut rng = crate::noise::SplitMix64::new(seed);
        let random: Vec<f64> = (0..d).map(|_| rng.next_f64() - 0.5).collect();
        let (sigma, top) = self.lanczos(1, &random, k)?;
        let mut norms = vec![1.0; max_power + 1];
        let mut refined = Vec::new();
        let scan = if sigma.is_finite() { self.scan(&top, &mut rng, max_power)? } else { None };
        match scan {
            None => norms[1..].fill(f64::INFINITY),
            Some(scan) => {
                norms[1..].copy_from_slice(&scan.bounds[1..]);
                norms[1] = norms[1].max(sigma);
                while refined.len() < REFINEMENTS {
                    let mut j = peak(&norms).0;
                    if refined.contains(&j) {
                        // the peak is refined: the bound of a neighbour may be further
                        // below its norm than the peak's (the true peak may be there)
                        let neighbours = [j - 1, j + 1].into_iter().filter(|i| (1..=max_power).contains(i) && !refined.contains(i));
                        match neighbours.max_by(|a, b| norms[*a].total_cmp(&norms[*b])) {
                            Some(i) => j = i,
                            None => break,
                        }
                    }
                    if j == 0 || !norms[j].is_finite() {
                        break;
                    }
                    refined.push(j);
                    let (norm, v) = self.lanczos(j, &scan.direction(j), k)?;
                    norms[j] = norms[j].max(norm);
                    for (b, along) in norms.iter_mut().zip(self.input_error_norms(&v, max_power)?) {
                        *b = b.max(along);
                    }
                }
            }
        }
        for (j, b) in norms.iter_mut().enumerate() {
            // ||M^j|| >= rho(M)^j
            *b = b.max(spectral_radius.powi(j.min(i32::MAX as usize) as i32));
        }
        let (peak_power, peak_norm) = peak(&norms);
        Ok(LiftedReport { sigma_max: norms[1], spectral_radius, power_norms: norms, peak_norm, peak_power, refined_powers: refined })
    }

    /// Step 2 of [`analyze`](Self::analyze): the block of directions followed through
    /// `max_power` powers. None when a product is not finite (M is beyond the range).
    /// Each direction is propagated on its own (kept in range by exact powers of two),
    /// as law (3) itself propagates an input error: re-orthonormalising the block at
    /// every power (a QR per step) lost all accuracy after a large transient peak.
    fn scan(&self, top: &[f64], rng: &mut crate::noise::SplitMix64, max_power: usize) -> Result<Option<Scan>, IlcError> {
        let d = self.dim();
        let b = SCAN_DIRECTIONS.min(d);
        let mut start = DMatrix::<f64>::zeros(d, b);
        start.column_mut(0).copy_from_slice(top);
        for c in 1..b {
            start.column_mut(c).iter_mut().for_each(|v| *v = rng.next_f64() - 0.5);
        }
        let q0 = start.qr().q();
        // column c of M^j Q_0 is columns[c] 2^exponents[c]
        let mut columns: Vec<Vec<f64>> = (0..b).map(|c| q0.column(c).as_slice().to_vec()).collect();
        let mut exponents = vec![0_i64; b];
        let (mut tmp, mut scratch) = (vec![0.0; d], vec![0.0; self.lin.n * self.lin.m]);
        let mut bounds = vec![1.0; max_power + 1];
        let mut grams = Vec::with_capacity(max_power + 1);
        grams.push(DMatrix::<f64>::identity(b, b));
        for j in 1..=max_power {
            for (column, exponent) in columns.iter_mut().zip(exponents.iter_mut()) {
                self.apply_m(column, &mut tmp, &mut scratch);
                std::mem::swap(column, &mut tmp);
                let norm = crate::norms::euclidean(column);
                if !norm.is_finite() {
                    return Ok(None);
                }
                if norm > 0.0 {
                    let e = norm.log2().floor() as i32;
                    column.iter_mut().for_each(|v| *v *= 2.0_f64.powi(-e));
                    *exponent += i64::from(e);
                }
            }
            // (M^j Q_0)^T (M^j Q_0) / 4^top: its largest eigenvalue is ||M^j Q_0||^2 / 4^top
            let live: Vec<bool> = columns.iter().map(|c| c.iter().any(|v| *v != 0.0)).collect();
            let top = exponents.iter().zip(&live).filter(|(_, l)| **l).map(|(e, _)| *e).max();
            let Some(top) = top else {
                // M^j Q_0 = 0: so is every later power's
                bounds[j..].fill(0.0);
                grams.resize(max_power + 1, DMatrix::zeros(b, b));
                break;
            };
            let gram = DMatrix::<f64>::from_fn(b, b, |a, c| {
                if !(live[a] && live[c]) {
                    return 0.0;
                }
                times_power_of_two(dot(&columns[a], &columns[c]), exponents[a] + exponents[c] - 2 * top)
            });
            let largest = crate::norms::symmetric_eigenvalues("lifted view: the scan's Gram matrix", &gram)?.max();
            bounds[j] = times_power_of_two(largest.max(0.0).sqrt(), top);
            grams.push(gram);
        }
        Ok(Some(Scan { q0, grams, bounds }))
    }

    /// ||M^j||_2 and the top right singular vector of M^j (unit norm), by Lanczos with
    /// full reorthogonalisation on (M^j)^T M^j from `start`, with at most `k` Krylov
    /// vectors: fewer once the top Ritz value has settled to 1e-13. The products are
    /// kept in range by exact powers of two (so the digits are those of the unscaled
    /// arithmetic); infinite when they overflow all the same.
    fn lanczos(&self, j: usize, start: &[f64], k: usize) -> Result<(f64, Vec<f64>), IlcError> {
        let d = start.len();
        let (mut tmp, mut scratch) = (vec![0.0; d], vec![0.0; self.lin.n * self.lin.m]);
        // w = (M^j)^T M^j q / 2^reference, with the reference fixed by the first product
        let mut reference: Option<i64> = None;
        let mut apply = |q: &[f64], w: &mut Vec<f64>| -> bool {
            w.copy_from_slice(q);
            let mut exponent: i64 = 0;
            for step in 0..2 * j {
                if step < j {
                    self.apply_m(w, &mut tmp, &mut scratch);
                } else {
                    self.apply_mt(w, &mut tmp, &mut scratch);
                }
                std::mem::swap(w, &mut tmp);
                let norm = crate::norms::euclidean(w);
                if !norm.is_finite() {
                    return false;
                }
                if norm > 0.0 {
                    let e = norm.log2().floor() as i32;
                    w.iter_mut().for_each(|v| *v *= 2.0_f64.powi(-e));
                    exponent += i64::from(e);
                }
            }
            let shift = exponent - *reference.get_or_insert(exponent);
            w.iter_mut().for_each(|v| *v = times_power_of_two(*v, shift));
            true
        };
        let mut q = start.to_vec();
        if normalize(&mut q) == 0.0 {
            return Ok((0.0, q));
        }
        let mut basis: Vec<Vec<f64>> = Vec::with_capacity(k);
        let (mut alphas, mut betas) = (Vec::with_capacity(k), Vec::with_capacity(k));
        let mut w = vec![0.0; d];
        let mut settled = None;
        let mut next_check = 2;
        for i in 0..k {
            if !apply(&q, &mut w) {
                return Ok((f64::INFINITY, q));
            }
            let a = dot(&q, &w);
            alphas.push(a);
            basis.push(q.clone());
            // full reorthogonalisation (twice is enough) keeps the Ritz values honest
            for _ in 0..2 {
                for b in &basis {
                    let c = dot(b, &w);
                    for (wi, bi) in w.iter_mut().zip(b) {
                        *wi -= c * bi;
                    }
                }
            }
            let beta = crate::norms::euclidean(&w);
            if i + 1 == k || beta <= 1e-14 * a.abs().max(f64::MIN_POSITIVE) {
                break;
            }
            if i + 1 == next_check {
                // the top Ritz value, checked at geometrically spaced sizes (each check
                // costs an eigendecomposition of the tridiagonal matrix)
                next_check += next_check.div_ceil(2);
                let top = tridiagonal(&alphas, &betas)
                    .map(|t| crate::norms::symmetric_eigenvalues("lifted view: the Lanczos tridiagonal matrix", &t).map(|e| e.max()));
                if let Some(top) = top.transpose()? {
                    if settled.is_some_and(|before: f64| (top - before).abs() <= 1e-13 * top.abs()) {
                        break;
                    }
                    settled = Some(top);
                }
            }
            betas.push(beta);
            q.iter_mut().zip(&w).for_each(|(qi, wi)| *qi = wi / beta);
        }
        betas.truncate(alphas.len() - 1);
        let tri = tridiagonal(&alphas, &betas).unwrap_or_else(|| DMatrix::zeros(0, 0));
        let eig = crate::norms::symmetric_eigen("lifted view: the Lanczos tridiagonal matrix", &tri)?;
        let top = eig.eigenvalues.imax();
        let mut ritz = vec![0.0; d];
        for (b, c) in basis.iter().zip(eig.eigenvectors.column(top).iter()) {
            ritz.iter_mut().zip(b).for_each(|(r, bi)| *r += c * bi);
        }
        normalize(&mut ritz);
        let squared = eig.eigenvalues[top].max(0.0);
        let e = reference.unwrap_or(0);
        // ||M^j|| = sqrt(squared 2^e), e split so that the square root is exact
        let norm = times_power_of_two((squared * if e.rem_euclid(2) == 1 { 2.0 } else { 1.0 }).sqrt(), e.div_euclid(2));
        Ok((norm, ritz))
    }
}

/// How many directions [`LiftedSystem::analyze`]'s scan follows through the powers.
pub const SCAN_DIRECTIONS: usize = 8;
/// How many powers [`LiftedSystem::analyze`] runs Lanczos at, beyond sigma_max's.
pub const REFINEMENTS: usize = 3;

/// The scan of [`LiftedSystem::analyze`]: `grams[j]` is (M^j Q_0)^T (M^j Q_0) over a
/// power of two and `bounds[j]` = ||M^j Q_0||_2.
struct Scan {
    q0: DMatrix<f64>,
    grams: Vec<DMatrix<f64>>,
    bounds: Vec<f64>,
}

impl Scan {
    /// Q_0 w, w the top eigenvector of the Gram matrix at power j: the direction in the
    /// block that M^j stretches most.
    fn direction(&self, j: usize) -> Vec<f64> {
        let gram = &self.grams[j];
        let w = crate::norms::symmetric_eigen("lifted view: the scan's Gram matrix", gram)
            .map(|eig| eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned())
            .unwrap_or_else(|_| DVector::from_element(gram.ncols(), 1.0));
        (&self.q0 * w).as_slice().to_vec()
    }
}

/// (the index, the value) of the largest entry, the first on ties.
fn peak(norms: &[f64]) -> (usize, f64) {
    norms.iter().copied().enumerate().fold((0, 0.0), |best, (j, s)| if s > best.1 { (j, s) } else { best })
}

/// The symmetric tridiagonal matrix with diagonal `alphas` and off-diagonal `betas`
/// (one shorter); None when empty.
fn tridiagonal(alphas: &[f64], betas: &[f64]) -> Option<DMatrix<f64>> {
    let t = alphas.len();
    if t == 0 {
        return None;
    }
    let mut tri = DMatrix::<f64>::zeros(t, t);
    for i in 0..t {
        tri[(i, i)] = alphas[i];
        if i + 1 < t {
            tri[(i, i + 1)] = betas[i];
            tri[(i + 1, i)] = betas[i];
        }
    }
    Some(tri)
}

/// F_k, G_k, H_{k+1} and L(k) of every step, each step's four contiguous in one flat
/// column-major array, so that the sweeps of the error transient run on contiguous
/// memory, on fixed sizes where the plant is small (the compiler then keeps the state
/// in registers).
pub(crate) struct FlatSteps {
    dims: (usize, usize, usize, usize, usize), // (n, p, r, m, d)
    data: Vec<f64>,
}

/// `out = e - P z` with z(k) = L(k) e(k+d), one forward sweep (see [`FlatSteps`]).
type ErrorProduct = fn(&FlatSteps, &[f64], &mut [f64]);

impl FlatSteps {
    /// From `parts`, F_k, G_k and H_{k+1} of each step k one after the other (p p + p r + m p
    /// values per step), and the gain.
    pub(crate) fn new(dims: (usize, usize, usize), parts: &[f64], gain: &LearningGain, d: usize) -> Self {
        let (p, r, m) = dims;
        let stride = p * p + p * r + m * p;
        let n = parts.len() / stride;
        let mut data = Vec::with_capacity(n * (stride + r * m));
        for (k, step) in parts.chunks_exact(stride).enumerate() {
            data.extend_from_slice(step);
            data.extend_from_slice(gain.at(k).as_slice());
        }
        FlatSteps { dims: (n, p, r, m, d), data }
    }

    fn from_linearization(lin: &Linearization, gain: &LearningGain, d: usize) -> Self {
        let mut parts = Vec::with_capacity(lin.n * (lin.p * lin.p + lin.p * lin.r + lin.m * lin.p));
        for k in 0..lin.n {
            parts.extend_from_slice(lin.f[k].as_slice());
            parts.extend_from_slice(lin.g[k].as_slice());
            parts.extend_from_slice(lin.h[k].as_slice());
        }
        FlatSteps::new((lin.p, lin.r, lin.m), &parts, gain, d)
    }

    /// (F_k, G_k, H_{k+1}, L(k)).
    #[inline(always)]
    fn step(&self, k: usize) -> (&[f64], &[f64], &[f64], &[f64]) {
        let (_, p, r, m, _) = self.dims;
        let stride = p * p + p * r + m * p + r * m;
        let (f, rest) = self.data[k * stride..(k + 1) * stride].split_at(p * p);
        let (g, rest) = rest.split_at(p * r);
        let (h, l) = rest.split_at(m * p);
        (f, g, h, l)
    }

    /// max_k |e_j(k)| for j = 0..trials-1 from e0 (see [`LiftedSystem::error_transient`]).
    pub(crate) fn error_transient(&self, e0: &[f64], trials: usize) -> Result<Vec<f64>, IlcError> {
        if trials == 0 {
            return Ok(Vec::new());
        }
        let product = self.error_product();
        propagated_norms(e0, trials - 1, |e, out| product(self, e, out), |e| e.iter().fold(0.0_f64, |a, v| a.max(v.abs())))
    }

    /// The product for this plant's sizes: fixed sizes up to p = 4, r = 2, m = 4.
    fn error_product(&self) -> ErrorProduct {
        fn by_m<const P: usize, const R: usize>(m: usize) -> ErrorProduct {
            match m {
                1 => error_product_fixed::<P, R, 1>,
                2 => error_product_fixed::<P, R, 2>,
                3 => error_product_fixed::<P, R, 3>,
                4 => error_product_fixed::<P, R, 4>,
                _ => error_product_any,
            }
        }
        fn by_r<const P: usize>(r: usize, m: usize) -> ErrorProduct {
            match r {
                1 => by_m::<P, 1>(m),
                2 => by_m::<P, 2>(m),
                _ => error_product_any,
            }
        }
        let (_, p, r, m, _) = self.dims;
        match p {
            1 => by_r::<1>(r, m),
            2 => by_r::<2>(r, m),
            3 => by_r::<3>(r, m),
            4 => by_r::<4>(r, m),
            _ => error_product_any,
        }
    }
}

/// [`ErrorProduct`] on any sizes.
fn error_product_any(flat: &FlatSteps, e: &[f64], out: &mut [f64]) {
    let (n, p, r, m, d) = flat.dims;
    let (mut dx, mut fdx, mut gz, mut z) = (vec![0.0; p], vec![0.0; p], vec![0.0; p], vec![0.0; r]);
    for k in 0..n {
        // dx(k+1) = F_k dx(k) + G_k z(k), out(k) = e(k) - H_{k+1} dx(k+1)
        let (f, g, h, l) = flat.step(k);
        if k <= n - d {
            mat_vec(l, r, &e[(k + d - 1) * m..(k + d) * m], &mut z);
        } else {
            z.fill(0.0); // the last d-1 inputs stay as they are
        }
        mat_vec(f, p, &dx, &mut fdx);
        mat_vec(g, p, &z, &mut gz);
        dx.iter_mut().zip(fdx.iter().zip(&gz)).for_each(|(x, (a, b))| *x = a + b);
        let row = &mut out[k * m..(k + 1) * m];
        mat_vec(h, m, &dx, row);
        row.iter_mut().zip(&e[k * m..(k + 1) * m]).for_each(|(o, ei)| *o = ei - *o);
    }
}

/// [`error_product_any`] on fixed sizes: the same arithmetic in the same order.
fn error_product_fixed<const P: usize, const R: usize, const M: usize>(flat: &FlatSteps, e: &[f64], out: &mut [f64]) {
    let (n, _, _, _, d) = flat.dims;
    let mut dx = [0.0; P];
    for k in 0..n {
        let (f, g, h, l) = flat.step(k);
        let z = if k <= n - d { mat_vec_fixed::<R, M>(l, &e[(k + d - 1) * M..(k + d) * M]) } else { [0.0; R] };
        let fdx = mat_vec_fixed::<P, P>(f, &dx);
        let gz = mat_vec_fixed::<P, R>(g, &z);
        dx.iter_mut().zip(fdx.iter().zip(&gz)).for_each(|(x, (a, b))| *x = a + b);
        let hdx = mat_vec_fixed::<M, P>(h, &dx);
        for (i, o) in out[k * M..(k + 1) * M].iter_mut().enumerate() {
            *o = e[k * M + i] - hdx[i];
        }
    }
}

/// y = A x, A column-major with `rows` rows and x.len() columns (at least one), summed
/// column by column as nalgebra's gemv sums: the same numbers bit for bit.
#[inline]
fn mat_vec(a: &[f64], rows: usize, x: &[f64], y: &mut [f64]) {
    let (first, rest) = a.split_at(rows);
    y.iter_mut().zip(first).for_each(|(yi, aij)| *yi = aij * x[0]);
    for (col, xj) in rest.chunks_exact(rows).zip(&x[1..]) {
        y.iter_mut().zip(col).for_each(|(yi, aij)| *yi += aij * xj);
    }
}

/// [`mat_vec`] on fixed sizes.
#[inline(always)]
fn mat_vec_fixed<const ROWS: usize, const COLS: usize>(a: &[f64], x: &[f64]) -> [f64; ROWS] {
    let (a, x) = (&a[..ROWS * COLS], &x[..COLS]);
    let mut y = [0.0; ROWS];
    y.iter_mut().zip(a).for_each(|(yi, aij)| *yi = aij * x[0]);
    for (col, xj) in a.chunks_exact(ROWS).zip(x).skip(1) {
        y.iter_mut().zip(col).for_each(|(yi, aij)| *yi += aij * xj);
    }
    y
}

/// norm(A^j v) for j = 0..=powers, where `apply(v, out)` is out = A v: the iterate is
/// kept at a norm in [1, 2) by exact powers of two and the norms scaled back, so a large
/// transient neither overflows (its norm is inf only beyond the floating-point range)
/// nor turns into NaN; the digits are those of the unscaled products. `norm` must be
/// absolutely homogeneous (the Euclidean or the max norm).
fn propagated_norms(
    v0: &[f64],
    powers: usize,
    mut apply: impl FnMut(&[f64], &mut [f64]),
    norm: impl Fn(&[f64]) -> f64,
) -> Result<Vec<f64>, IlcError> {
    check_memory("max_power", powers.checked_add(1))?;
    let mut v = v0.to_vec();
    let mut tmp = vec![0.0; v.len()];
    let mut norms = Vec::with_capacity(powers + 1);
    let mut exponent: i64 = 0; // v = A^j v0 / 2^exponent
    for j in 0..=powers {
        if j > 0 {
            apply(&v, &mut tmp);
            std::mem::swap(&mut v, &mut tmp);
        }
        let size = norm(&v);
        if !size.is_finite() {
            // A itself is beyond the range: so is every later power's product
            norms.resize(powers + 1, f64::INFINITY);
            break;
        }
        norms.push(times_power_of_two(size, exponent));
        if size == 0.0 {
            norms.resize(powers + 1, 0.0);
            break;
        }
        let e = size.log2().floor() as i32;
        if e != 0 {
            let scale = 2.0_f64.powi(-e);
            v.iter_mut().for_each(|x| *x *= scale);
            exponent += i64::from(e);
        }
    }
    Ok(norms)
}

/// x 2^e, in steps that cannot overflow or underflow before the result does.
fn times_power_of_two(mut x: f64, mut e: i64) -> f64 {
    while e != 0 && x.is_finite() && x != 0.0 {
        let part = e.clamp(-1000, 1000);
        x *= 2.0_f64.powi(part as i32);
        e -= part;
    }
    x
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn normalize(v: &mut [f64]) -> f64 {
    let n = crate::norms::euclidean(v);
    if n > 0.0 {
        for x in v.iter_mut() {
            *x /= n;
        }
    }
    n
}
