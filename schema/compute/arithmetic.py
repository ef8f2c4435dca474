"""The arithmetic of every built-in node kind, one function per operation, over a plan's
buffer V of rows x ticks (ticks last, so each inner loop runs over a contiguous vector of
ticks). Plain Python on numpy arrays: `zendyn.schema.compute.kernels` compiles them (numba), and
`zendyn.schema.compute.counting` runs them on counting numbers to count each node's operations.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

__all__ = [
    "constant", "derivative", "dot", "gravity", "inertia", "linear", "loads", "quadratic",
    "second_derivative", "symmetric", "times_inertia", "traces", "transform",
]  # fmt: skip


# Every kernel: (V, t0, t1, out, args, a, pars, p, S) -> None. Node rows start at `out`; its
# input rows are args[a:], its constants pars[p:]; S is scratch (SCRATCH_ROWS, tile).


def constant(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """A given 4x4 constant (the base frame A_00): pars[p:p+16], row-major."""
    for r in range(16):
        for t in range(t0, t1):
            V[out + r, t] = pars[p + r]


def inertia(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """H = [[Sigma, m c], [m c^T, m]], Sigma = tr(I_o)/2 E - I_o, I_o = I_c + m(|c|^2 E - c c^T):
    pars mass, com (3), inertia about the COM (9, row-major)."""
    m = pars[p]
    c = (pars[p + 1], pars[p + 2], pars[p + 3])
    cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
    io = np.empty((3, 3))  # once per run: a constant
    for i in range(3):
        for j in range(3):
            io[i, j] = pars[p + 4 + 3 * i + j] + m * ((cc if i == j else 0.0) - c[i] * c[j])
    half = 0.5 * (io[0, 0] + io[1, 1] + io[2, 2])
    for t in range(t0, t1):
        for i in range(3):
            for j in range(3):
                V[out + 4 * i + j, t] = (half if i == j else 0.0) - io[i, j]
            V[out + 4 * i + 3, t] = m * c[i]
            V[out + 12 + i, t] = m * c[i]
        V[out + 15, t] = m


def gravity(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """F_G = g~ (m c~)^T, g~ = (g, 0), from H's last column (args: H), pars g (3), eq. (5)."""
    h = args[a]
    for t in range(t0, t1):
        for i in range(4):
            g = pars[p + i] if i < 3 else 0.0
            for j in range(4):
                V[out + 4 * i + j, t] = g * V[h + 4 * j + 3, t]


def transform(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """A_0k = A_0,parent · P_k exp(Delta q_k): the joint's local transform from premultiplied
    constants (Rodrigues: R_P + sin q R_P K + (1 - cos q) R_P K^2, translation t_P; or, for
    a prismatic joint, R_P and t_P + q R_P a), then the parent's frame times it.
    args: parent (16 rows), q_k; pars: R_P, R_P K, R_P K^2 (9 each), t_P, R_P a (3 each),
    prismatic, multiplier, offset (a mimic joint's value is multiplier * q + offset)."""
    pa, qk = args[a], args[a + 1]
    prismatic = pars[p + 33] != 0.0
    g, o = pars[p + 34], pars[p + 35]
    mimic = g != 1.0 or o != 0.0
    for t in range(t0, t1):
        q = V[qk, t] * g + o if mimic else V[qk, t]
        r00 = r01 = r02 = r10 = r11 = r12 = r20 = r21 = r22 = 0.0
        l0, l1, l2 = pars[p + 27], pars[p + 28], pars[p + 29]
        if prismatic:
            r00, r01, r02 = pars[p], pars[p + 1], pars[p + 2]
            r10, r11, r12 = pars[p + 3], pars[p + 4], pars[p + 5]
            r20, r21, r22 = pars[p + 6], pars[p + 7], pars[p + 8]
            l0 = l0 + q * pars[p + 30]
            l1 = l1 + q * pars[p + 31]
            l2 = l2 + q * pars[p + 32]
        else:
            s = np.sin(q)
            c1 = 1.0 - np.cos(q)
            r00 = pars[p] + s * pars[p + 9] + c1 * pars[p + 18]
            r01 = pars[p + 1] + s * pars[p + 10] + c1 * pars[p + 19]
            r02 = pars[p + 2] + s * pars[p + 11] + c1 * pars[p + 20]
            r10 = pars[p + 3] + s * pars[p + 12] + c1 * pars[p + 21]
            r11 = pars[p + 4] + s * pars[p + 13] + c1 * pars[p + 22]
            r12 = pars[p + 5] + s * pars[p + 14] + c1 * pars[p + 23]
            r20 = pars[p + 6] + s * pars[p + 15] + c1 * pars[p + 24]
            r21 = pars[p + 7] + s * pars[p + 16] + c1 * pars[p + 25]
            r22 = pars[p + 8] + s * pars[p + 17] + c1 * pars[p + 26]
        for i in range(3):
            b0, b1, b2 = V[pa + 4 * i, t], V[pa + 4 * i + 1, t], V[pa + 4 * i + 2, t]
            V[out + 4 * i, t] = b0 * r00 + b1 * r10 + b2 * r20
            V[out + 4 * i + 1, t] = b0 * r01 + b1 * r11 + b2 * r21
            V[out + 4 * i + 2, t] = b0 * r02 + b1 * r12 + b2 * r22
            V[out + 4 * i + 3, t] = b0 * l0 + b1 * l1 + b2 * l2 + V[pa + 4 * i + 3, t]
        V[out + 12, t] = 0.0
        V[out + 13, t] = 0.0
        V[out + 14, t] = 0.0
        V[out + 15, t] = 1.0


@register_jitable
def _axis(V, t0, t1, A, ax, ay, az, S):  # type: ignore[no-untyped-def]
    """w = R_0i a_i, the joint axis in the base frame, into scratch rows S[0:3]."""
    for t in range(t0, t1):
        S[0, t - t0] = V[A, t] * ax + V[A + 1, t] * ay + V[A + 2, t] * az
        S[1, t - t0] = V[A + 4, t] * ax + V[A + 5, t] * ay + V[A + 6, t] * az
        S[2, t - t0] = V[A + 8, t] * ax + V[A + 9, t] * ay + V[A + 10, t] * az


@register_jitable
def _cross(V, t0, t1, out, x, S):  # type: ignore[no-untyped-def]
    """Column out (rows out, out + 4, out + 8) = w x column x, w in S[0:3] (x may be out):
    one column a pass, so that each loop reads and writes few rows and vectorises."""
    for t in range(t0, t1):
        w0, w1, w2 = S[0, t - t0], S[1, t - t0], S[2, t - t0]
        x0, x1, x2 = V[x, t], V[x + 4, t], V[x + 8, t]
        V[out, t] = w1 * x2 - w2 * x1
        V[out + 4, t] = w2 * x0 - w0 * x2
        V[out + 8, t] = w0 * x1 - w1 * x0


def derivative(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """dA_0k/dq_s = W_s A_0k (3x4 top rows), with w = R_0s a_s: [w x R_k | w x (p_k - p_s)]
    for a revolute joint s, [0 | w] for a prismatic one. args: A_s, A_k; pars: a_s (3),
    prismatic."""
    As, Ak = args[a], args[a + 1]
    _axis(V, t0, t1, As, pars[p], pars[p + 1], pars[p + 2], S)
    if pars[p + 3] != 0.0:  # prismatic
        for t in range(t0, t1):
            for r in range(3):
                V[out + 4 * r, t] = 0.0
                V[out + 4 * r + 1, t] = 0.0
                V[out + 4 * r + 2, t] = 0.0
                V[out + 4 * r + 3, t] = S[r, t - t0]
        return
    for col in range(3):
        _cross(V, t0, t1, out + col, Ak + col, S)
    for t in range(t0, t1):  # p_k - p_s, crossed in place
        for r in range(3):
            V[out + 4 * r + 3, t] = V[Ak + 4 * r + 3, t] - V[As + 4 * r + 3, t]
    _cross(V, t0, t1, out + 3, out + 3, S)


def second_derivative(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """d2A_0k/dq_i dq_j = W_i dA_0k/dq_j: w_i x every column of dA_0k/dq_j, w_i = R_0i a_i.
    args: A_i, dA_kj; pars: a_i (3)."""
    Ai, d = args[a], args[a + 1]
    _axis(V, t0, t1, Ai, pars[p], pars[p + 1], pars[p + 2], S)
    for col in range(4):
        _cross(V, t0, t1, out + col, d + col, S)


def times_inertia(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """dA_0k/dq_s · H_k: (3x4) @ (4x4). args: dA, H."""
    d, h = args[a], args[a + 1]
    for j in range(4):  # H is constant over the ticks: its column, read once
        h0, h1, h2, h3 = V[h + j, t0], V[h + 4 + j, t0], V[h + 8 + j, t0], V[h + 12 + j, t0]
        for i in range(3):
            for t in range(t0, t1):
                V[out + 4 * i + j, t] = (V[d + 4 * i, t] * h0 + V[d + 4 * i + 1, t] * h1) + (
                    V[d + 4 * i + 2, t] * h2 + V[d + 4 * i + 3, t] * h3
                )


def dot(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """sum over pairs of V[x] V[y]: sums of traces (Q_G), row products ([M_s]{ddq}) and single
    products. args: pairs count, then the pairs' rows."""
    pairs = args[a]
    k = 0
    while k < pairs:  # four pairs per pass over the ticks: fewer loads and stores of out
        if pairs - k >= 4:
            x0, y0, x1, y1 = (
                args[a + 1 + 2 * k],
                args[a + 2 + 2 * k],
                args[a + 3 + 2 * k],
                args[a + 4 + 2 * k],
            )
            x2, y2, x3, y3 = (
                args[a + 5 + 2 * k],
                args[a + 6 + 2 * k],
                args[a + 7 + 2 * k],
                args[a + 8 + 2 * k],
            )
            _four_pairs(V, t0, t1, out, x0, y0, x1, y1, x2, y2, x3, y3, k == 0)
            k += 4
        else:
            x, y = args[a + 1 + 2 * k], args[a + 2 + 2 * k]
            if k == 0:
                for t in range(t0, t1):
                    V[out, t] = V[x, t] * V[y, t]
            else:
                for t in range(t0, t1):
                    V[out, t] += V[x, t] * V[y, t]
            k += 1


@register_jitable
def _four_pairs(V, t0, t1, out, x0, y0, x1, y1, x2, y2, x3, y3, first):  # type: ignore[no-untyped-def]
    """V[out] = (or, unless `first`, +=) the sum of four products V[x] V[y]: one pass."""
    if first:
        for t in range(t0, t1):
            V[out, t] = (
                V[x0, t] * V[y0, t]
                + V[x1, t] * V[y1, t]
                + (V[x2, t] * V[y2, t] + V[x3, t] * V[y3, t])
            )
    else:
        for t in range(t0, t1):
            V[out, t] += (
                V[x0, t] * V[y0, t]
                + V[x1, t] * V[y1, t]
                + (V[x2, t] * V[y2, t] + V[x3, t] * V[y3, t])
            )


@register_jitable
def _trace(V, t0, t1, out, x, y):  # type: ignore[no-untyped-def]
    """tr(X Y^T) of two 3x4 objects (rows x.., y..), four of the 12 row pairs a pass."""
    for e in range(0, 12, 4):
        _four_pairs(V, t0, t1, out, x + e, y + e, x + e + 1, y + e + 1, x + e + 2, y + e + 2,
                    x + e + 3, y + e + 3, e == 0)  # fmt: skip


@register_jitable
def _traces_2x2(V, t0, t1, o0, o1, xa, xb, ya, yb):  # type: ignore[no-untyped-def]
    """tr(X_a Y_a^T), tr(X_a Y_b^T) into rows o0, o0 + 1 and X_b's into o1, o1 + 1, four row
    pairs a pass: each row read once for two traces."""
    for e in range(0, 12, 4):
        a0, a1, a2, a3 = xa + e, xa + e + 1, xa + e + 2, xa + e + 3
        b0, b1, b2, b3 = xb + e, xb + e + 1, xb + e + 2, xb + e + 3
        c0, c1, c2, c3 = ya + e, ya + e + 1, ya + e + 2, ya + e + 3
        d0, d1, d2, d3 = yb + e, yb + e + 1, yb + e + 2, yb + e + 3
        if e == 0:
            for t in range(t0, t1):
                p0, p1, p2, p3 = V[a0, t], V[a1, t], V[a2, t], V[a3, t]
                r0, r1, r2, r3 = V[b0, t], V[b1, t], V[b2, t], V[b3, t]
                u0, u1, u2, u3 = V[c0, t], V[c1, t], V[c2, t], V[c3, t]
                w0, w1, w2, w3 = V[d0, t], V[d1, t], V[d2, t], V[d3, t]
                V[o0, t] = p0 * u0 + p1 * u1 + (p2 * u2 + p3 * u3)
                V[o0 + 1, t] = p0 * w0 + p1 * w1 + (p2 * w2 + p3 * w3)
                V[o1, t] = r0 * u0 + r1 * u1 + (r2 * u2 + r3 * u3)
                V[o1 + 1, t] = r0 * w0 + r1 * w1 + (r2 * w2 + r3 * w3)
        else:
            for t in range(t0, t1):
                p0, p1, p2, p3 = V[a0, t], V[a1, t], V[a2, t], V[a3, t]
                r0, r1, r2, r3 = V[b0, t], V[b1, t], V[b2, t], V[b3, t]
                u0, u1, u2, u3 = V[c0, t], V[c1, t], V[c2, t], V[c3, t]
                w0, w1, w2, w3 = V[d0, t], V[d1, t], V[d2, t], V[d3, t]
                V[o0, t] += p0 * u0 + p1 * u1 + (p2 * u2 + p3 * u3)
                V[o0 + 1, t] += p0 * w0 + p1 * w1 + (p2 * w2 + p3 * w3)
                V[o1, t] += r0 * u0 + r1 * u1 + (r2 * u2 + r3 * u3)
                V[o1 + 1, t] += r0 * w0 + r1 * w1 + (r2 * w2 + r3 * w3)


def traces(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """tr(X_i Y_j^T) of 3x4 objects, every X_i with every Y_j, into row out + i ny + j: the
    m (2) and c (3) elements a plan found side by side (one node: nx = ny = 1). Two X by two
    Y at a time, so a row is read once for two traces; Y outermost, so each Y comes from
    memory once while the Xs stay in cache. args: nx, ny, the Xs' rows, the Ys'."""
    nx, ny = args[a], args[a + 1]
    xs, ys = a + 2, a + 2 + nx
    for j in range(0, ny - 1, 2):
        for i in range(0, nx - 1, 2):
            o = out + i * ny + j
            _traces_2x2(V, t0, t1, o, o + ny, args[xs + i], args[xs + i + 1], args[ys + j],
                        args[ys + j + 1])  # fmt: skip
    if ny % 2:  # what the pairs left: the last Y with every X, the last X with every Y
        for i in range(nx):
            _trace(V, t0, t1, out + i * ny + ny - 1, args[xs + i], args[ys + ny - 1])
    if nx % 2:
        for j in range(ny - ny % 2):
            _trace(V, t0, t1, out + (nx - 1) * ny + j, args[xs + nx - 1], args[ys + j])


def linear(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """Per output entry e: const_e + sum of +-V[r] (scatter-sums into [M_s] and [C_s], Q_s,
    Q_Ds, cascade adders). args: entries, then per entry its term count and rows; pars: per
    entry its constant, then +1/-1 per term. A zero constant costs nothing."""
    entries = args[a]
    at, pt = a + 1, p
    for e in range(entries):
        terms = args[at]
        const = pars[pt]
        if terms == 0:
            for t in range(t0, t1):
                V[out + e, t] = const
        for k in range(terms):
            r, sign = args[at + 1 + k], pars[pt + 1 + k]
            if k == 0:
                if sign > 0.0:
                    for t in range(t0, t1):
                        V[out + e, t] = V[r, t]
                else:
                    for t in range(t0, t1):
                        V[out + e, t] = -V[r, t]
            elif sign > 0.0:
                for t in range(t0, t1):
                    V[out + e, t] += V[r, t]
            else:
                for t in range(t0, t1):
                    V[out + e, t] -= V[r, t]
        if terms > 0 and const != 0.0:
            for t in range(t0, t1):
                V[out + e, t] += const
        at += 1 + terms
        pt += 1 + terms


def quadratic(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """{dq}^T [C_s] {dq} as dq . (C dq) over the entries that can be non-zero (all n x n of
    a serial chain's, few of a tree's). args: C (n x n rows), dq, n, R rows, then per row
    its index i, its entry count K and their columns j."""
    C, dq, n, rows = args[a], args[a + 1], args[a + 2], args[a + 3]
    at = a + 4
    for t in range(t0, t1):
        S[0, t - t0] = 0.0
    for r in range(rows):
        i, K = args[at], args[at + 1]
        j = args[at + 2]
        for t in range(t0, t1):
            S[1, t - t0] = V[C + n * i + j, t] * V[dq + j, t]
        for k in range(1, K):
            j = args[at + 2 + k]
            for t in range(t0, t1):
                S[1, t - t0] += V[C + n * i + j, t] * V[dq + j, t]
        if r == 0:
            for t in range(t0, t1):
                S[0, t - t0] = V[dq + i, t] * S[1, t - t0]
        else:
            for t in range(t0, t1):
                S[0, t - t0] += V[dq + i, t] * S[1, t - t0]
        at += 2 + K
    for t in range(t0, t1):
        V[out, t] = S[0, t - t0]


def symmetric(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """[C_s]: each upper entry (i, j) the sum of its elements, copied to (j, i). An entry no
    element reaches is never written: it stays as the buffer was allocated, zero. args: n,
    E entries, then per entry i, j, its term count K (at least 1) and their rows."""
    n, entries = args[a], args[a + 1]
    at = a + 2
    for _ in range(entries):
        i, j, K = args[at], args[at + 1], args[at + 2]
        up, low = out + n * i + j, out + n * j + i
        r = args[at + 3]
        for t in range(t0, t1):
            V[up, t] = V[r, t]
        for k in range(1, K):
            r = args[at + 3 + k]
            for t in range(t0, t1):
                V[up, t] += V[r, t]
        if i != j:
            for t in range(t0, t1):
                V[low, t] = V[up, t]
        at += 3 + K


def loads(V, t0, t1, out, args, a, pars, p, S):  # type: ignore[no-untyped-def]
    """Q_Fs = sum over k >= s of f_k . dp_k/dq_s + (sum of mu_k) . R_0s a_s (the moment term
    for a revolute s only), eq. (6), summed over the joints the coordinate drives (its own
    and its mimics'). args: fext (links x 6 rows), J joints, then per joint A_s, K, and per
    link k its index and dA_0k/dq_s; pars: per joint a_s (3, times its multiplier), prismatic."""
    fx, joints = args[a], args[a + 1]
    for t in range(t0, t1):
        total = 0.0
        at, pt = a + 2, p
        for j in range(joints):
            As, K = args[at], args[at + 1]
            prismatic = pars[pt + 3] != 0.0
            force = 0.0
            m0 = m1 = m2 = 0.0
            for k in range(K):
                f, d = fx + 6 * args[at + 2 + 2 * k], args[at + 3 + 2 * k]
                term = (
                    V[f, t] * V[d + 3, t] + V[f + 1, t] * V[d + 7, t] + V[f + 2, t] * V[d + 11, t]
                )
                force = term if k == 0 else force + term
                if prismatic:
                    continue
                if k == 0:
                    m0, m1, m2 = V[f + 3, t], V[f + 4, t], V[f + 5, t]
                else:
                    m0, m1, m2 = m0 + V[f + 3, t], m1 + V[f + 4, t], m2 + V[f + 5, t]
            value = force
            if not prismatic:
                ax, ay, az = pars[pt], pars[pt + 1], pars[pt + 2]
                w0 = V[As, t] * ax + V[As + 1, t] * ay + V[As + 2, t] * az
                w1 = V[As + 4, t] * ax + V[As + 5, t] * ay + V[As + 6, t] * az
                w2 = V[As + 8, t] * ax + V[As + 9, t] * ay + V[As + 10, t] * az
                value = force + (m0 * w0 + m1 * w1 + m2 * w2)
            total = value if j == 0 else total + value
            at += 2 + 2 * K
            pt += 4
        V[out, t] = total
