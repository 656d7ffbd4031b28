"""Pure numpy/scipy replica of the test suite of the Julia package
IterativeLearningControl2.jl (``test/runtests.jl``), written from the maths of that
package and of ControlSystemsBase.jl, in *their* conventions, so that tests of ``ilc``
can be checked against the numbers the Julia suite asserts.

Conventions (all taken from the Julia sources; docs/laws.md lists them with the sources):

* Signals are ``(n_signals, N)`` arrays, ``N = len(t)``, ``t = 0:Ts:3pi`` (472 samples).
* Discrete simulation (ControlSystemsBase ``lsim``/``ltitr``): ``x[0] = 0``,
  ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``.
* ``c2d`` is zero-order hold: ``expm([[A, B], [0, 0]] * Ts)``, ``C``, ``D`` unchanged.
* ``feedback(G1, G2) = G1 / (1 + G1 G2)`` (negative feedback), ``feedback(L) = feedback(L, I)``.
* ``G1 * G2`` is the series connection *u -> G2 -> G1*.
* ``pid(10, 1, 1, form=:series)`` is ``Kc (1 + 1/(ti s)) (td s + 1)`` = ``10 (s+1)^2 / s``
  (no derivative filter); the suite multiplies it by ``1/(0.02 s + 1)``.
* ``tf(ss)`` is ``num = charpoly(A - B C) - charpoly(A) + D charpoly(A)``,
  ``den = charpoly(A)``; an exactly-zero leading coefficient is dropped (Polynomials.jl).
* ``hankel_operator(G, N)`` is the lower-triangular Toeplitz matrix of the Markov
  parameters ``h0 = D, h_k = C A^(k-1) B`` (Julia: ``impulse(G, N*Ts).y * Ts``, the discrete
  impulse having height ``1/Ts``); for MIMO systems the ``(ny*N, nu*N)`` block matrix acting
  on ``hv(u) = vec(u')`` (signal-major stacking).
* ``lsim_noncausal(L, u)``: with ``d = len(num) - len(den) > 0`` simulate ``L z^-d``, then
  shift the output ``d`` samples left; the last ``d`` samples keep their (unshifted) values.
* ``lsim_zerophase(Q, u)``: filter the time-reversed signal, reverse the result, filter it
  forwards (zero initial state both passes).
* ``ilc``: ``a = zeros(nu, N)``; every iteration simulates ``actual``, records ``e = r - y``
  and then updates ``a`` from the *model* ``prob``.  ``E[-1]`` is thus the error of the last
  experiment (made with the second-to-last ``a``); the returned ``a`` is the last update.
* ``norm(E)`` of a matrix is the Frobenius norm.

Nothing runs at import time.  Typical use::

    import julia_reference as jr
    b = jr.siso_benchmark()
    norms, a = jr.heuristic_ilc(b.model, b.actual, b.r, b.Q1, b.L1, "ref")
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.signal import lfilter

# ---------------------------------------------------------------------------------------
# Minimal LTI containers
# ---------------------------------------------------------------------------------------


@dataclass
class StateSpace:
    """``x+ = A x + B u, y = C x + D u`` (``Ts=None`` means continuous time)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ts: float = None

    @property
    def nx(self):
        return self.A.shape[0]

    @property
    def nu(self):
        return self.B.shape[1]

    @property
    def ny(self):
        return self.C.shape[0]

    def sub(self, i, j):
        """SISO subsystem from input ``j`` to output ``i`` (keeps all states, as Julia's ``sys[i, j]``)."""
        return StateSpace(self.A, self.B[:, j : j + 1], self.C[i : i + 1, :], self.D[i : i + 1, j : j + 1], self.Ts)


@dataclass
class TransferFunction:
    """SISO rational ``num(z)/den(z)``; coefficient vectors in descending powers."""

    num: np.ndarray
    den: np.ndarray
    Ts: float = None

    def __mul__(self, k):
        return TransferFunction(k * self.num, self.den.copy(), self.Ts)

    __rmul__ = __mul__

    def inv(self):
        return TransferFunction(self.den.copy(), self.num.copy(), self.Ts)

    def zeros(self):
        return np.roots(self.num)

    def poles(self):
        return np.roots(self.den)


def _trim(p):
    """Drop exactly-zero leading coefficients (what Polynomials.jl does on construction)."""
    p = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(p != 0.0)
    return p[nz[0] :] if nz.size else np.zeros(1)


def ss(A, B, C, D, Ts=None):
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1) if n else np.zeros((0, np.atleast_2d(D).shape[1]))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    D = np.atleast_2d(np.asarray(D, dtype=float))
    if D.shape != (C.shape[0], B.shape[1]):
        D = np.broadcast_to(D, (C.shape[0], B.shape[1])).copy()
    return StateSpace(A, B, C, D, Ts)


def tf2ss(G):
    """Controllable-canonical realisation of a proper SISO transfer function."""
    num, den = _trim(G.num), _trim(G.den)
    if len(num) > len(den):
        raise ValueError("improper transfer function")
    num, den = num / den[0], den / den[0]
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    d = num[0]
    if n == 0:
        return ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[d]], G.Ts)
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (num[1:] - d * den[1:]).reshape(1, n)
    return ss(A, B, C, [[d]], G.Ts)


def ss2tf(sys):
    """ControlSystemsBase's SISO ``tf(ss)``: charpoly difference formula (no minimal realisation)."""
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    pA = np.poly(A) if sys.nx else np.ones(1)
    pAB = np.poly(A - B @ C) if sys.nx else np.ones(1)
    num = pAB - pA + D[0, 0] * pA
    return TransferFunction(_trim(num), _trim(pA), sys.Ts)


def series(G1, G2):
    """Julia ``G1 * G2``: the signal passes G2 first, then G1."""
    A = np.block([[G1.A, G1.B @ G2.C], [np.zeros((G2.nx, G1.nx)), G2.A]])
    B = np.vstack([G1.B @ G2.D, G2.B])
    C = np.hstack([G1.C, G1.D @ G2.C])
    return ss(A, B, C, G1.D @ G2.D, G1.Ts)


def feedback(G1, G2=None):
    """Negative feedback ``G1 / (1 + G2 G1)``; ``G2=None`` means unit feedback ``I``."""
    if G2 is None:
        if G1.nu != G1.ny:
            raise ValueError("feedback(G) needs a square G")
        G2 = ss(np.zeros((0, 0)), np.zeros((0, G1.ny)), np.zeros((G1.nu, 0)), np.eye(G1.ny), G1.Ts)
    X = np.linalg.inv(np.eye(G2.ny) + G2.D @ G1.D)  # (I + D2 D1)^-1, u1 = r - y2
    # u1 = X (r - C2 x2 - D2 C1 x1), u2 = y1 = C1 x1 + D1 u1
    Ku_x1 = -X @ G2.D @ G1.C
    Ku_x2 = -X @ G2.C
    Ku_r = X
    A = np.block(
        [
            [G1.A + G1.B @ Ku_x1, G1.B @ Ku_x2],
            [G2.B @ (G1.C + G1.D @ Ku_x1), G2.A + G2.B @ G1.D @ Ku_x2],
        ]
    )
    B = np.vstack([G1.B @ Ku_r, G2.B @ G1.D @ Ku_r])
    C = np.hstack([G1.C + G1.D @ Ku_x1, G1.D @ Ku_x2])
    D = G1.D @ Ku_r
    return ss(A, B, C, D, G1.Ts)


def c2d(sys, Ts):
    """Zero-order-hold discretisation (ControlSystemsBase default ``method=:zoh``)."""
    n, m = sys.nx, sys.nu
    M = np.zeros((n + m, n + m))
    M[:n, :n] = sys.A * Ts
    M[:n, n:] = sys.B * Ts
    E = expm(M)
    return ss(E[:n, :n], E[:n, n:], sys.C, sys.D, Ts)


def c2d_tf(G, Ts):
    """``c2d(tf, Ts)``: ss -> ZOH -> tf, as ControlSystemsBase does."""
    return ss2tf(c2d(tf2ss(G), Ts))


# ---------------------------------------------------------------------------------------
# Simulation and lifted operators
# ---------------------------------------------------------------------------------------


def lsim(sys, u):
    """Discrete ``lsim``: x0 = 0, y[k] = C x[k] + D u[k].  ``u`` is ``(nu, N)``; returns ``(ny, N)``."""
    if isinstance(sys, TransferFunction):
        return lsim_tf(sys, u)
    u = np.atleast_2d(u)
    N = u.shape[1]
    x = np.zeros((sys.nx, N))
    Bu = sys.B @ u
    for k in range(N - 1):
        x[:, k + 1] = sys.A @ x[:, k] + Bu[:, k]
    return sys.C @ x + sys.D @ u


def lsim_tf(G, u):
    """Zero-initial-state simulation of a proper SISO discrete transfer function."""
    num, den = _trim(G.num), _trim(G.den)
    if len(num) > len(den):
        raise ValueError("improper transfer function; use lsim_noncausal")
    b = np.concatenate([np.zeros(len(den) - len(num)), num])
    return lfilter(b, den, np.atleast_2d(u), axis=1)


def lsim_noncausal(L, u):
    """``lsim_noncausal``: simulate ``L z^-d`` (``d`` = zero excess) and advance the output by ``d``.

    The last ``d`` samples are not overwritten (they keep the unshifted values), exactly as
    ``res.y[1:end-d] .= res.y[1+d:end]`` in the Julia code.
    """
    if isinstance(L, StateSpace):
        return lsim(L, u)
    d = len(_trim(L.num)) - len(_trim(L.den))
    if d <= 0:
        return lsim_tf(L, u)
    y = lsim_tf(TransferFunction(L.num, np.concatenate([_trim(L.den), np.zeros(d)]), L.Ts), u)
    y[:, :-d] = y[:, d:].copy()
    return y


def lsim_zerophase(Q, u):
    """``lsim_zerophase``: backward pass on the reversed signal, reverse back, forward pass."""
    y1 = lsim(Q, np.atleast_2d(u)[:, ::-1])
    return lsim(Q, y1[:, ::-1])


def markov_parameters(sys, n):
    """``h[0] = D, h[k] = C A^(k-1) B`` for k < n, shape ``(n, ny, nu)``."""
    h = np.zeros((n, sys.ny, sys.nu))
    h[0] = sys.D
    X = sys.B.copy()
    for k in range(1, n):
        h[k] = sys.C @ X
        X = sys.A @ X
    return h


def hankel_operator(sys, N):
    """Lifted (lower-triangular Toeplitz) operator with ``hv(lsim(sys, u)) == H @ hv(u)``.

    SISO: ``(N, N)``.  MIMO: ``(ny*N, nu*N)`` block matrix, block ``(i, j)`` from input j to
    output i, signals stacked signal-major (``hv(u) = u.reshape(-1)`` for a ``(nu, N)`` array).
    """
    h = markov_parameters(sys, N)
    idx = np.arange(N)
    lag = idx[:, None] - idx[None, :]
    H = np.zeros((sys.ny * N, sys.nu * N))
    for i in range(sys.ny):
        for j in range(sys.nu):
            Hij = np.where(lag >= 0, h[np.clip(lag, 0, None), i, j], 0.0)
            H[i * N : (i + 1) * N, j * N : (j + 1) * N] = Hij
    return H


def hv(x):
    """Julia ``hv(x) = vec(x')``: signal-major stacking of a ``(n, N)`` array."""
    return np.asarray(x).reshape(-1)


# ---------------------------------------------------------------------------------------
# Benchmark
# ---------------------------------------------------------------------------------------


def double_mass_model(Jm=1.0, Jl=1.0, k=100.0, c0=1.0, c1=1.0, c2=1.0, outputs=(0,)):
    """Continuous double-mass model (states: motor pos, motor vel, load pos, load vel).

    ``outputs`` are 0-based state indices (Julia's ``outputs=1:2`` is ``(0, 1)``).
    """
    A = np.array(
        [
            [0.0, 1, 0, 0],
            [-k / Jm, -(c1 + c0) / Jm, k / Jm, c1 / Jm],
            [0, 0, 0, 1],
            [k / Jl, c1 / Jl, -k / Jl, -(c1 + c2) / Jl],
        ]
    )
    B = np.array([[0.0], [1 / Jm], [0], [0]])
    C = np.eye(4)[list(outputs), :]
    return ss(A, B, C, np.zeros((len(outputs), 1)))


def controller_tf():
    """``pid(10, 1, 1, form=:series) * tf(1, [0.02, 1])`` = ``(10 s^2 + 20 s + 10) / (0.02 s^2 + s)``."""
    Kc, ti, td = 10.0, 1.0, 1.0
    Kp, Ti, Td = Kc * (ti + td) / ti, ti + td, ti * td / (ti + td)  # series -> standard
    pid_num, pid_den = np.array([Kp * Td, Kp, Kp / Ti]), np.array([1.0, 0.0])
    return TransferFunction(np.polymul(pid_num, [1.0]), np.polymul(pid_den, [0.02, 1.0]))


def funnysin(x):
    s = np.sin(x)
    return np.sign(s) * ((np.abs(s) + 0.01) ** 0.2 - 0.01**0.2)


def centraldiff(v):
    """Julia test helper ``centraldiff`` (one-sided differences at the ends)."""
    dv = np.diff(v) / 2
    return np.concatenate([[dv[0]], dv]) + np.concatenate([dv, [dv[-1]]])


@dataclass
class Plant:
    """Closed-loop models of one ILCProblem: ``y = Gr r + Gu a``."""

    Gr: StateSpace
    Gu: StateSpace

    def simulate(self, r, a_ref=None, a_in=None):
        y = lsim(self.Gr, r if a_ref is None else r + a_ref)
        if a_in is not None:
            y = y + lsim(self.Gu, a_in)
        return y


@dataclass
class Benchmark:
    Ts: float
    t: np.ndarray
    r: np.ndarray  # (ny, N)
    model: Plant
    actual: Plant
    Gr_tf: TransferFunction = None  # SISO only: tf(Gr) as the suite uses it
    Gu_tf: TransferFunction = None
    Q1: TransferFunction = None
    Q3: TransferFunction = None
    L1: TransferFunction = None
    L3: TransferFunction = None

    @property
    def N(self):
        return self.t.size


def _time(Ts, T=3 * np.pi):
    N = int(np.floor(T / Ts + 1e-9)) + 1  # length(0:Ts:T)
    return np.arange(N) * Ts


def siso_benchmark(Ts=0.02):
    """First block of the suite: SISO double mass (Jl=1 model, Jl=1.5 actual), PID + filter."""
    C = tf2ss(controller_tf())
    G, Gact = double_mass_model(Jl=1.0), double_mass_model(Jl=1.5)
    Gr = c2d(feedback(series(G, C)), Ts)
    Gu = c2d(feedback(G, C), Ts)
    Gract = c2d(feedback(series(Gact, C)), Ts)
    Guact = c2d(feedback(Gact, C), Ts)
    t = _time(Ts)
    r = funnysin(t)[None, :]
    Gr_tf, Gu_tf = ss2tf(Gr), ss2tf(Gu)
    return Benchmark(
        Ts=Ts,
        t=t,
        r=r,
        model=Plant(Gr, Gu),
        actual=Plant(Gract, Guact),
        Gr_tf=Gr_tf,
        Gu_tf=Gu_tf,
        Q1=c2d_tf(TransferFunction(np.array([1.0]), np.array([0.05, 1.0])), Ts),
        Q3=c2d_tf(TransferFunction(np.array([1.0]), np.array([0.1, 1.0])), Ts),
        L1=0.5 * Gr_tf.inv(),
        L3=0.5 * Gu_tf.inv(),
    )


def mimo_benchmark(Ts=0.02):
    """'LTVSystem and MIMO' block: outputs motor position and velocity, C = [pid*filter 0].

    Gr is 2x2 (its second column is identically zero), Gu is 2x1, r = [funnysin; centraldiff/Ts].
    The block has no ``actual`` (model = actual).
    """
    C1 = tf2ss(controller_tf())
    C = ss(C1.A, np.hstack([C1.B, np.zeros_like(C1.B)]), C1.C, np.hstack([C1.D, [[0.0]]]))
    P = double_mass_model(Jl=1.0, outputs=(0, 1))
    Gr = c2d(feedback(series(P, C)), Ts)
    Gu = c2d(feedback(P, C), Ts)
    t = _time(Ts)
    r1 = funnysin(t)
    r = np.vstack([r1, centraldiff(r1) / Ts])
    plant = Plant(Gr, Gu)
    return Benchmark(Ts=Ts, t=t, r=r, model=plant, actual=plant)


# ---------------------------------------------------------------------------------------
# ILC algorithms (each returns (list of ||E_k||_F, final a))
# ---------------------------------------------------------------------------------------


def _fro(e):
    return float(np.linalg.norm(e))


def heuristic_ilc(model, actual, r, Q, L, location="ref", iters=5):
    """``HeuristicILC(Q, L, location)``: a <- Qzerophase(a + Lnoncausal e).

    ``location="ref"`` simulates ``Gr (r + a)``; ``"input"`` simulates ``Gr r + Gu a``.
    ``model`` is unused (the filters carry the model); kept for a uniform signature.
    """
    a = np.zeros((1, r.shape[1]))
    norms = []
    for _ in range(iters):
        y = actual.simulate(r, a_ref=a) if location == "ref" else actual.simulate(r, a_in=a)
        e = r - y
        norms.append(_fro(e))
        a = lsim_zerophase(Q, a + lsim_noncausal(L, e))
    return norms, a


def optimization_ilc(model, actual, r, rho=1e-3, lam=1e-3, iters=5):
    """``OptimizationILC(rho, lam)`` (Norrlöf): a <- Qo (a + Lo e), Tu = hankel_operator(model.Gu)."""
    N = r.shape[1]
    Tu = hankel_operator(model.Gu, N)
    TT = Tu.T @ Tu
    n = TT.shape[0]
    M = lam * np.eye(n) + TT
    Qo = np.linalg.solve((rho + lam) * np.eye(n) + TT, M)
    Lo = np.linalg.solve(M, Tu.T)
    nu = model.Gu.nu
    a = np.zeros((nu, N))
    norms = []
    for _ in range(iters):
        e = r - actual.simulate(r, a_in=a)
        norms.append(_fro(e))
        a = (Qo @ (hv(a) + Lo @ hv(e))).reshape(nu, N)
    return norms, a


def gradient_ilc(model, actual, r, beta, iters=5):
    """``GradientILC(beta)``: a <- a + beta Tu' e with Tu = hankel_operator(model.Gu)."""
    N = r.shape[1]
    Tu = hankel_operator(model.Gu, N)
    nu = model.Gu.nu
    a = np.zeros((nu, N))
    norms = []
    for _ in range(iters):
        e = r - actual.simulate(r, a_in=a)
        norms.append(_fro(e))
        a = a + (beta * (Tu.T @ hv(e))).reshape(nu, N)
    return norms, a


def model_free_ilc(model, actual, r, alpha, beta, iters=5):
    """``ModelFreeILC(alpha, beta)`` (Huo et al.): three experiments per iteration on ``actual``.

    (1) y = sim(a), e = r - y; (2) a_hat = mean(a) (per signal), y_hat = sim(a_hat);
    (3) e_tilde = alpha reverse(e) + a_hat, y_e = sim(e_tilde);
    (4) a <- a + beta/alpha reverse(y_e - y_hat).  Only experiment (1) is recorded in E.
    """
    N = r.shape[1]
    a = np.zeros((actual.Gu.nu, N))
    norms = []
    for _ in range(iters):
        e = r - actual.simulate(r, a_in=a)
        a_hat = np.repeat(a.mean(axis=1, keepdims=True), N, axis=1)
        y_hat = actual.simulate(r, a_in=a_hat)
        e_tilde = alpha * e[:, ::-1] + a_hat
        y_e = actual.simulate(r, a_in=e_tilde)
        a = a + beta / alpha * (y_e - y_hat)[:, ::-1]
        norms.append(_fro(e))
    return norms, a


def constrained_ilc(model, actual, r, Q, R, bounds_a, bounds_y, alpha, iters=5):
    """``ConstrainedILC(; Q, R, U, Y, α)`` (Liao-McPherson et al.), its linear form: with
    M = hankel_operator(model.Gu), W = M' Q M + R and F = M' Q (-e) + R a (Q, R repeated
    along the trial), the next a is argmin (v - a)' W (v - a) + α v' F subject to
    bounds_a = (lo, hi) on v and bounds_y = (lo, hi) on the predicted output
    M v + lsim(model.Gr, r). Solved by quadprog (an exact active-set method; Julia's suite
    uses Ipopt, an interior-point one)."""
    import quadprog

    N = r.shape[1]
    M = hankel_operator(model.Gu, N)
    nu, ny = model.Gu.nu, model.Gu.ny
    QB, RB = np.kron(np.eye(N), Q), np.kron(np.eye(N), R)  # as Julia's init (the same as kron(Q, I) for SISO)
    W = M.T @ QB @ M + RB
    w = hv(lsim(model.Gr, r))
    a = np.zeros((nu, N))
    norms = []
    for _ in range(iters):
        e = r - actual.simulate(r, a_in=a)
        norms.append(_fro(e))
        F = M.T @ QB @ hv(-e) + RB @ hv(a)
        # (v - a)' W (v - a) + α v' F  =  v' W v - (2 W a - α F)' v + const
        G, c = 2 * W, 2 * W @ hv(a) - alpha * F
        (alo, ahi), (ylo, yhi) = bounds_a, bounds_y
        I = np.eye(nu * N)
        C = np.vstack([I, -I, M, -M])
        b = np.concatenate([np.full(nu * N, alo), np.full(nu * N, -ahi), np.full(ny * N, ylo) - w, -(np.full(ny * N, yhi) - w)])
        v = quadprog.solve_qp(G, c, C.T, b)[0]
        a = v.reshape(nu, N)
    return norms, a


# Values asserted by test/runtests.jl (value, atol), keyed by a short name.
JULIA_ASSERTED = {
    "heuristic_ref": (0.6358364794186305, 1e-2),
    "optimization": (0.5615131021547797, 1e-2),
    "heuristic_input": (1.416392979780404, 1e-2),
    "model_free": (0.9347317369952786, 1e-2),
    "gradient": (0.8851911872861579, 1e-2),
    "mimo_optimization": (4.906366002179874, 1e-2),
    "mimo_model_free": (7.7459826918966925, 1e-2),
    "mimo_gradient": (6.181388606199837, 1e-2),
    "constrained": (4.4544077312015835, 1e-1),
}


def run_suite():
    """Run every replicated assertion; returns ``{name: list of ||E_k||}``."""
    s = siso_benchmark()
    m = mimo_benchmark()
    mr = Plant(m.model.Gr, m.model.Gr)  # ILCProblem(; r, Gr, Gu=Gr)
    return {
        "heuristic_ref": heuristic_ilc(s.model, s.actual, s.r, s.Q1, s.L1, "ref")[0],
        "optimization": optimization_ilc(s.model, s.actual, s.r, rho=1e-5, lam=1e-4)[0],
        "heuristic_input": heuristic_ilc(s.model, s.actual, s.r, s.Q3, s.L3, "input")[0],
        "model_free": model_free_ilc(s.model, s.actual, s.r, 1.0, 500.0, iters=10)[0],
        "gradient": gradient_ilc(s.model, s.actual, s.r, 500.0, iters=10)[0],
        "mimo_optimization": optimization_ilc(m.model, m.actual, m.r, rho=1e-5, lam=1e-4)[0],
        "mimo_model_free": model_free_ilc(mr, mr, m.r, 1.0, 1.0, iters=10)[0],
        "mimo_gradient": gradient_ilc(mr, mr, m.r, 1e-2, iters=10)[0],
        "constrained": constrained_ilc(s.model, s.model, np.sign(s.r), 1000 * np.eye(1), 1e-3 * np.eye(1), (-25.0, 25.0), (-1.1, 1.1), 1.0)[0],
    }
