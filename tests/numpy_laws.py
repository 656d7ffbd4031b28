"""Independent numpy/scipy implementations of the learning laws, written from their
formulas with lifted (trial-domain) matrices, not from the Rust code. The tests compare
ilc's laws against these.

Conventions of ilc (docs/laws.md): u is (r, n) for k = 0..n-1, y and e are (m, n+1) for
k = 0..n; T maps du(0..n-1) to dy(1..n), stacked time-major (row block k is dy(k+1),
column block j is du(j)); the lifted error is e(1..n) stacked the same way.
"""

import numpy as np
from scipy.signal import filtfilt, lfilter


def stack(s):
    """A signal (dim, N) stacked time-major: s[:, 0], s[:, 1], ..."""
    return np.asarray(s).T.reshape(-1)


def unstack(v, dim):
    return np.asarray(v).reshape(-1, dim).T


def lifted_lti(A, B, C, n):
    """T of x(k+1) = A x + B u, y = C x: block (k, j) = C A^(k-j) B for j <= k."""
    p, r = B.shape
    m = C.shape[0]
    T = np.zeros((n * m, n * r))
    power = np.eye(p)
    markov = []
    for _ in range(n):
        markov.append(C @ power @ B)
        power = A @ power
    for k in range(n):
        for j in range(k + 1):
            T[k * m:(k + 1) * m, j * r:(j + 1) * r] = markov[k - j]
    return T


def lifted_along(F, G, H):
    """T of a linearisation: F[k] (p, p), G[k] (p, r), H[k] = A(k+1) (m, p), k = 0..n-1:
    block (k, j) = H[k] F[k] .. F[j+1] G[j]."""
    n = len(F)
    m, r = H[0].shape[0], G[0].shape[1]
    T = np.zeros((n * m, n * r))
    for j in range(n):
        carried = G[j]
        for k in range(j, n):
            if k > j:
                carried = F[k] @ carried
            T[k * m:(k + 1) * m, j * r:(j + 1) * r] = H[k] @ carried
    return T


def simulate_lti(A, B, C, x0, u):
    """y (m, n+1) of x(k+1) = A x + B u, y = C x from x0."""
    n = u.shape[1]
    x = np.array(x0, float)
    ys = []
    for k in range(n + 1):
        ys.append(C @ x)
        if k < n:
            x = A @ x + B @ u[:, k]
    return np.array(ys).T


# --------------------------------------------------------------------------- the laws
# Each takes u (r, n), e (m, n+1) (and T where the law needs it) and returns u_{i+1}.


def p_type(u, e, L, d=1):
    r, n = u.shape
    out = u.copy()
    for k in range(n - d + 1):
        Lk = L if L.ndim == 2 else L[k]
        out[:, k] += Lk @ e[:, k + d]
    return out


def pd(u, e, Lp, Ld, d=1):
    out = u.copy()
    for k in range(u.shape[1] - d + 1):
        out[:, k] += Lp @ e[:, k + d] + Ld @ (e[:, k + d] - e[:, k + d - 1])
    return out


def lead(e, G, gamma, n):
    """(L e)(k) = G e(k + gamma), k = 0..n-1, zero past the trial."""
    out = np.zeros((G.shape[0], n))
    for k in range(n):
        if k + gamma <= e.shape[1] - 1:
            out[:, k] = G @ e[:, k + gamma]
    return out


def zero_phase(b, a, x, edge):
    """Q applied forwards and backwards along the last axis: "zero" from rest, backward
    pass first (as IterativeLearningControl2.jl); "pad" as scipy's filtfilt."""
    if edge == "pad":
        return filtfilt(b, a, x, axis=-1)
    once = lfilter(b, a, x[..., ::-1], axis=-1)[..., ::-1]
    return lfilter(b, a, once, axis=-1)


def filtered(u, v, q, edge, baseline=None):
    """Q[u - b + v] + b with v = L e, or u + v without Q."""
    b0 = 0.0 if baseline is None else baseline
    w = u - b0 + v
    if q is not None:
        w = zero_phase(q[0], q[1], w, edge)
    return w + b0


def inverse(u, e, T, gamma):
    r = u.shape[0]
    du = np.linalg.lstsq(T, stack(e[:, 1:]), rcond=None)[0]
    return u + gamma * unstack(du, r)


def gradient(u, e, T, beta, Q):
    r, n = u.shape
    Qb = np.kron(np.eye(n), Q)
    return u + beta * unstack(T.T @ Qb @ stack(e[:, 1:]), r)


def norm_optimal(u, e, T, Q, R):
    r, n = u.shape
    Qb, Rb = np.kron(np.eye(n), Q), np.kron(np.eye(n), R)
    du = np.linalg.solve(Rb + T.T @ Qb @ T, T.T @ Qb @ stack(e[:, 1:]))
    return u + unstack(du, r)


def optimization(u, e, T, rho, lam):
    """Norrlöf: Q_o (u + L_o e), Q_o = ((rho+lam) I + T'T)^-1 (lam I + T'T),
    L_o = (lam I + T'T)^-1 T'."""
    r, n = u.shape
    I = np.eye(n * r)
    TT = T.T @ T
    Qo = np.linalg.solve((rho + lam) * I + TT, lam * I + TT)
    Lo = np.linalg.solve(lam * I + TT, T.T)
    return unstack(Qo @ (stack(u) + Lo @ stack(e[:, 1:])), r)


def constrained(u, y, e, T, Q, R, S, step=1.0, u_min=None, u_max=None, du_max=None, y_min=None, y_max=None):
    """The constrained law's QP, dense, solved by quadprog (Goldfarb-Idnani's dual
    active-set method, exact up to rounding): du = argmin du' H du + 2 step g' du,
    H = T'QT + R + S, g = -T'Q e(1..n) + S u, under u_min <= u + du <= u_max,
    |diff(u + du)| <= du_max, y_min <= y(1..n) + T du <= y_max. Bounds are None or
    broadcastable to the signal: (r, n) for u, (r, n-1) for du, (m, n) for y(1..n)."""
    import quadprog

    r, n = u.shape
    m = e.shape[0]
    Qb, Rb, Sb = (np.kron(np.eye(n), W) for W in (Q, R, S))
    H = T.T @ Qb @ T + Rb + Sb
    g = -T.T @ Qb @ stack(e[:, 1:]) + Sb @ stack(u)
    rows, rhs = [], []  # rows @ du >= rhs

    def add(A, b):
        rows.append(A)
        rhs.append(b)

    I = np.eye(n * r)
    D = np.kron(np.diff(np.eye(n), axis=0), np.eye(r))  # stacked u(k+1) - u(k)
    if u_max is not None:
        add(-I, -(stack(np.broadcast_to(u_max, (r, n))) - stack(u)))
    if u_min is not None:
        add(I, stack(np.broadcast_to(u_min, (r, n))) - stack(u))
    if du_max is not None:
        lim, now = stack(np.broadcast_to(du_max, (r, n - 1))), D @ stack(u)
        add(-D, -(lim - now))
        add(D, -lim - now)
    if y_max is not None:
        add(-T, -(stack(np.broadcast_to(y_max, (m, n))) - stack(y[:, 1:])))
    if y_min is not None:
        add(T, stack(np.broadcast_to(y_min, (m, n))) - stack(y[:, 1:]))
    if rows:
        C, b = np.vstack(rows), np.concatenate(rhs)
        keep = np.isfinite(b)
        du = quadprog.solve_qp(H, -step * g, C[keep].T, b[keep])[0]
    else:
        du = np.linalg.solve(H, -step * g)
    return u + unstack(du, r)


def run(step, simulate, u0, reference, trials):
    """trials of u_{i+1} = step(i, u_i, e_i) with e_i = reference - simulate(u_i):
    the inputs (trials+1, r, n) and errors (trials, m, n+1)."""
    us, es = [u0], []
    for i in range(trials):
        e = reference - simulate(us[-1])
        es.append(e)
        us.append(step(i, us[-1], e))
    return np.array(us), np.array(es)
