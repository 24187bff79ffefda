"""MATH.md section 3, transcribed formula by formula for ONE state (independent of the package's
generic construction). Used only to cross-check ``geocbf_spec.rows``."""

from __future__ import annotations

import numpy as np

e3 = np.array([0.0, 0.0, 1.0])


def hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def vee(S):
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def r3(m, gvec, alpha, eps, q, v, qd, vd, ad, qi, b, s, gamma):
    a0 = np.asarray(gvec, float)
    u_ff = m * (ad - a0)
    eq, ev = q - qd, v - vd
    V = alpha / 2 * eq @ eq + m / 2 * ev @ ev + eps * eq @ ev
    psi0 = ev + eps / m * eq
    psi1 = alpha * eq @ ev + eps * ev @ ev + (m * ev + eps * eq) @ (a0 - ad)
    d = q - qi
    g = s * (b - 0.5 * d @ d)
    h = gamma * g - s * d @ v
    phi0 = -s * d / m
    phi1 = -s * gamma * d @ v - s * v @ v - s * d @ a0
    return dict(V=V, psi0=psi0, psi1=psi1, u_ff=u_ff, g=g, h=h, phi0=phi0, phi1=phi1)


def s2(m, l, grav, alpha, eps, q, v, qd, vd, ad, qi, b, s, gamma):
    P = np.eye(3) - np.outer(q, q)
    a0 = -(v @ v) * q - grav / l * P @ e3
    wd, wdd = np.cross(qd, vd), np.cross(qd, ad)
    u_ff = m * l * P @ (np.cross(wdd, q) + np.cross(wd, v)) + m * grav * P @ e3
    eq = (q @ qd) * q - qd
    ev = v - np.cross(wd, q)
    V = alpha * (1 - q @ qd) + 0.5 * ev @ ev + eps * eq @ ev
    psi0 = P @ (ev + eps * eq) / (m * l)
    edq = (v @ qd + q @ vd) * q + (q @ qd) * v - vd
    psi1 = (
        -alpha * (v @ qd + q @ vd)
        + (ev + eps * eq) @ (a0 - np.cross(wdd, q) - np.cross(wd, v))
        + eps * edq @ ev
    )
    g = s * (b - 1 + q @ qi)
    h = gamma * g + s * qi @ v
    phi0 = s * P @ qi / (m * l)
    phi1 = s * (gamma * qi @ v + qi @ a0)
    return dict(V=V, psi0=psi0, psi1=psi1, u_ff=u_ff, g=g, h=h, phi0=phi0, phi1=phi1)


def so3(J, mgrho, alpha, eps, R, W, Rd, Wd, Wdd, Ri, b, s, gamma):
    Ji = np.linalg.inv(J)
    tau = np.cross(R.T @ e3, mgrho)
    a0 = Ji @ (np.cross(J @ W, W) + tau)
    E = Rd.T @ R
    eR = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    WT = E.T @ Wd
    eW = W - WT
    C = 0.5 * (np.trace(E) * np.eye(3) - E.T)
    u_ff = np.cross(W, J @ W) - tau + J @ (E.T @ Wdd - np.cross(W, WT))
    V = alpha * 0.5 * np.trace(np.eye(3) - E) + 0.5 * eW @ J @ eW + eps * eR @ eW
    psi0 = eW + eps * Ji @ eR
    psi1 = (
        alpha * eR @ eW
        + eps * eW @ C @ eW
        + (J @ eW + eps * eR) @ (a0 + np.cross(W, WT) - E.T @ Wdd)
    )
    Ei = Ri.T @ R
    eRi = 0.5 * np.array([Ei[2, 1] - Ei[1, 2], Ei[0, 2] - Ei[2, 0], Ei[1, 0] - Ei[0, 1]])
    Ci = 0.5 * (np.trace(Ei) * np.eye(3) - Ei.T)
    g = s * (b - 0.5 * np.trace(np.eye(3) - Ei))
    h = gamma * g - s * eRi @ W
    phi0 = -s * Ji @ eRi
    phi1 = -s * (gamma * eRi @ W + W @ Ci @ W + eRi @ a0)
    return dict(V=V, psi0=psi0, psi1=psi1, u_ff=u_ff, g=g, h=h, phi0=phi0, phi1=phi1)
