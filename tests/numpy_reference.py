"""Independent pure-numpy implementations of the plants, law (3) and the learning run,
written from the paper's equations (and the plant docs), not from the Rust code. The
tests compare the library against these."""

import numpy as np


def single_link_step(prm, x, u):
    """Eqs. (23)-(24): Euler step of the DC motor + gear + link."""
    n, dt = prm["n"], prm["dt"]
    J = prm["Jm"] + prm["Jl"] / n**2
    Bt = prm["Bm"] + prm["Bl"] / n**2
    f = np.array([x[0] + dt * x[1], x[1] + dt / J * (-Bt * x[1] - prm["M"] * prm["g"] * prm["l"] / n * np.sin(x[0] / n))])
    B = np.array([[0.0], [dt / J]])
    return f + B @ u


def single_link_output(prm, x):
    """Eq. (26): y = x / n."""
    return x / prm["n"]


def two_link_step(prm, x, u):
    q1, q2, w1, w2 = x
    a1 = prm["inertia1"] + prm["inertia2"] + prm["m1"] * prm["lc1"] ** 2 + prm["m2"] * (prm["l1"] ** 2 + prm["lc2"] ** 2)
    a2 = prm["m2"] * prm["l1"] * prm["lc2"]
    a3 = prm["inertia2"] + prm["m2"] * prm["lc2"] ** 2
    M = np.array([[a1 + 2 * a2 * np.cos(q2), a3 + a2 * np.cos(q2)], [a3 + a2 * np.cos(q2), a3]])
    c = a2 * np.sin(q2) * np.array([-(2 * w1 * w2 + w2**2), w1**2])
    g = prm["g"]
    grav = np.array(
        [(prm["m1"] * prm["lc1"] + prm["m2"] * prm["l1"]) * g * np.cos(q1) + prm["m2"] * prm["lc2"] * g * np.cos(q1 + q2),
         prm["m2"] * prm["lc2"] * g * np.cos(q1 + q2)]
    )
    D = np.diag([prm["damping1"], prm["damping2"]])
    qdd = np.linalg.solve(M, u - c - D @ np.array([w1, w2]) - grav)
    dt = prm["dt"]
    return np.concatenate([[q1 + dt * w1, q2 + dt * w2], [w1, w2] + dt * qdd])


def rollout(step, output, x0, u, w=None, v=None):
    """One trial of eqs. (1)-(2); u (r, n), w (p, n), v (m, n+1); returns x, y."""
    n = u.shape[1]
    x = np.zeros((len(x0), n + 1))
    x[:, 0] = x0
    for k in range(n):
        x[:, k + 1] = step(k, x[:, k], u[:, k]) + (0 if w is None else w[:, k])
    y = np.stack([output(k, x[:, k]) for k in range(n + 1)], axis=1)
    if v is not None:
        y = y + v
    return x, y


def update(L, u, e):
    """Law (3): u_{i+1}(k) = u_i(k) + L(k) e_i(k+1); L is (r, m) or (n, r, m)."""
    n = u.shape[1]
    out = u.copy()
    for k in range(n):
        Lk = L[k] if L.ndim == 3 else L
        out[:, k] = u[:, k] + Lk @ e[:, k + 1]
    return out


def learn(step, output, reference, x0, L, trials, u0=None, w=None, v=None, x0_error=None):
    """T trials; w (T, p, n), v (T, m, n+1), x0_error (T, p) per trial, or None."""
    m, n1 = reference.shape
    r = L.shape[-2]
    u = np.zeros((r, n1 - 1)) if u0 is None else u0.copy()
    hist = {"u": [], "x": [], "y": [], "e": []}
    for i in range(trials):
        start = x0 + (0 if x0_error is None else x0_error[i])
        x, y = rollout(step, output, start, u, None if w is None else w[i], None if v is None else v[i])
        e = reference - y
        for key, val in zip(("u", "x", "y", "e"), (u, x, y, e)):
            hist[key].append(val)
        u = update(L, u, e)
    out = {k: np.array(val) for k, val in hist.items()}
    out["next_input"] = u
    out["max_abs_error"] = np.abs(out["e"]).max(axis=2)
    out["sup_norm_error"] = np.linalg.norm(out["e"], axis=1).max(axis=1)
    return out


def reachable_link_reference(dt, horizon, final_angle):
    """Eq. (28) generalised, with the rate as the angle's forward difference."""
    k = np.arange(horizon + 1)
    s = k / horizon
    theta = final_angle * (3 * s**2 - 2 * s**3)
    omega = np.zeros(horizon + 1)
    omega[:-1] = np.diff(theta) / dt
    return np.vstack([theta, omega])
