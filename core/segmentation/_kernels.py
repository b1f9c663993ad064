"""Compiled inner loops of the segmentation sampler (numba, nogil, cached on disk).

Movement rows and observations are bit-packed: bit t of word t // 64 is step t. A part update
is then a handful of popcounts and look-ups in a table of log-gamma values.

Random numbers come from a xoshiro256** stream whose state is seeded from the caller's
numpy Generator, so the sampler is deterministic given that Generator.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

U1 = np.uint64(1)
_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)
_M1 = np.uint64(0x5555555555555555)
_M2 = np.uint64(0x3333333333333333)
_M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
_H01 = np.uint64(0x0101010101010101)
_S1 = np.uint64(1)
_S2 = np.uint64(2)
_S4 = np.uint64(4)
_S56 = np.uint64(56)

# counts layout (see movement.py): 0 P1, 1 P0, 2 NP1, 3 NP0, 4 M1, 5 M0, 6 NM1, 7 NM0
P1, P0, NP1, NP0, M1, M0, NM1, NM0 = 0, 1, 2, 3, 4, 5, 6, 7


@njit(cache=True, nogil=True, inline="always")
def popcount(x):
    x = x - ((x >> _S1) & _M1)
    x = (x & _M2) + ((x >> _S2) & _M2)
    x = (x + (x >> _S4)) & _M4
    return np.int64((x * _H01) >> _S56)


@njit(cache=True, nogil=True, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True, nogil=True)
def next_u64(s):
    """xoshiro256** step on the (4,) uint64 state `s`."""
    result = _rotl(s[1] * np.uint64(5), 7) * np.uint64(9)
    t = s[1] << np.uint64(17)
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return result


@njit(cache=True, nogil=True)
def uniform(s):
    """A float in [0, 1) with 53 random bits."""
    return np.float64(next_u64(s) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True, inline="always")
def _f(n1, n0, k, fixed, logr, log1mr, lg):
    """log of the marginal (collapsed) or plain (fixed) Bernoulli likelihood of one rate."""
    if fixed:
        return n1 * logr[k] + n0 * log1mr[k]
    # log B(1 + n1, 1 + n0) = lgamma(1 + n1) + lgamma(1 + n0) - lgamma(2 + n1 + n0)
    return lg[1 + n1] + lg[1 + n0] - lg[2 + n1 + n0]


@njit(cache=True, nogil=True, inline="always")
def _vis(n, sx, sy, sxx, sdd, sxy, mode, vp):
    """log marginal of n planar positions: sums sx, sy, sxx = sum(x^2 + y^2),
    sdd = sum(x^2 - y^2), sxy = sum(x y).

    mode 1 (Sec. III-D): x ~ N(phi, s I), phi ~ N(0, v I), phi integrated out; vp = (s, v, -, w).
    mode 2 (shape): x ~ N(phi, Sigma) with (phi, Sigma) normal-inverse-Wishart, phi | Sigma ~
    N(0, Sigma / k0), Sigma ~ IW(psi I, nu0), both integrated out; vp = (k0, nu0, psi, w).
    Either is multiplied by the weight w = vp[3] (1: the likelihood as it stands)."""
    if n == 0:
        return 0.0
    if mode == 2:
        k0 = vp[0]
        nu0 = vp[1]
        psi = vp[2]
        kn = k0 + n
        nun = nu0 + n
        qxx = 0.5 * (sxx + sdd)
        qyy = 0.5 * (sxx - sdd)
        a = psi + qxx - sx * sx / kn
        b = sxy - sx * sy / kn
        c = psi + qyy - sy * sy / kn
        return vp[3] * (
            -n * math.log(math.pi)
            + math.lgamma(0.5 * nun) + math.lgamma(0.5 * nun - 0.5)
            - math.lgamma(0.5 * nu0) - math.lgamma(0.5 * nu0 - 0.5)
            + nu0 * math.log(psi) - 0.5 * nun * math.log(a * c - b * b)
            + math.log(k0) - math.log(kn)
        )
    vis_s = vp[0]
    vis_v = vp[1]
    a = vis_s + n * vis_v
    return vp[3] * (
        -n * math.log(2.0 * math.pi * vis_s)
        - math.log(a / vis_s)
        - (sxx - vis_v * (sx * sx + sy * sy) / a) / (2.0 * vis_s)
    )


@njit(cache=True, nogil=True)
def log_joint(labels, size, counts, sx, sy, sxx, sq, sn, n_active, alpha, fixed, logr, log1mr,
              lg, vis_mode, vp):
    """log p(s, m, o | a) (+ log p(D_vis | s)) of the current state, up to no constant."""
    total = 0.0
    for k in range(4):
        total += _f(counts[2 * k], counts[2 * k + 1], k, fixed, logr, log1mr, lg)
    n_obj = 0
    for k in range(size.shape[0]):
        if size[k] > 0:
            n_obj += 1
            total += math.lgamma(size[k])
            if vis_mode:
                total += _vis(sn[k], sx[k], sy[k], sxx[k], sq[k, 0], sq[k, 1], vis_mode, vp)
    total += n_obj * math.log(alpha) + math.lgamma(alpha) - math.lgamma(alpha + n_active)
    return total


@njit(cache=True, nogil=True)
def init_state(labels, O1, O0, A, obs, valid, xy, M, P, size, cnt1, cnt0, counts, sx, sy, sxx,
               sq, sn, free):
    """Build the sufficient statistics for `labels` (slot indices) and movement rows M.

    Returns the number of free slots (their indices are at the start of `free`).
    """
    n, w_words = O1.shape
    t_steps = obs.shape[1]
    size[:] = 0
    P[:, :] = 0
    cnt1[:, :] = 0
    cnt0[:, :] = 0
    counts[:] = 0
    sx[:] = 0.0
    sy[:] = 0.0
    sxx[:] = 0.0
    sq[:, :] = 0.0
    sn[:] = 0.0
    for i in range(n):
        k = labels[i]
        size[k] += 1
        for w in range(w_words):
            P[k, w] |= A[i, w]
        for t in range(t_steps):
            if obs[i, t] == 1:
                cnt1[k, t] += 1
            elif obs[i, t] == 0:
                cnt0[k, t] += 1
        # xy[i, 2] is 1 for a part in the visual term, 0 for one left out of it (x, y are 0)
        sx[k] += xy[i, 0]
        sy[k] += xy[i, 1]
        sxx[k] += xy[i, 0] * xy[i, 0] + xy[i, 1] * xy[i, 1]
        sq[k, 0] += xy[i, 0] * xy[i, 0] - xy[i, 1] * xy[i, 1]
        sq[k, 1] += xy[i, 0] * xy[i, 1]
        sn[k] += xy[i, 2]
        for w in range(w_words):
            m = M[k, w]
            nm = ~m & valid[w]
            counts[M1] += popcount(O1[i, w] & m)
            counts[M0] += popcount(O0[i, w] & m)
            counts[NM1] += popcount(O1[i, w] & nm)
            counts[NM0] += popcount(O0[i, w] & nm)
    n_free = 0
    for k in range(size.shape[0]):
        if size[k] == 0:
            free[n_free] = k
            n_free += 1
            for w in range(w_words):
                M[k, w] = 0
            continue
        for w in range(w_words):
            m = M[k, w] & valid[w]
            M[k, w] = m
            p = P[k, w]
            counts[P1] += popcount(p & m)
            counts[P0] += popcount(p & ~m & valid[w])
            counts[NP1] += popcount(~p & m & valid[w])
            counts[NP0] += popcount(~p & ~m & valid[w])
    return n_free


@njit(cache=True, nogil=True)
def _draw_row(out, a_i, valid, t_steps, counts, fixed, rates, rng):
    """Draw a movement row from its predictive given the other objects' rows (Polya urn for
    collapsed rates, Bernoulli for fixed ones), for an object pushed at the steps in a_i."""
    w_words = out.shape[0]
    d1p = 0
    d0p = 0
    d1n = 0
    d0n = 0
    for w in range(w_words):
        out[w] = 0
    for t in range(t_steps):
        w = t >> 6
        bit = U1 << np.uint64(t & 63)
        pushed = (a_i[w] & bit) != 0
        if fixed:
            p1 = rates[0] if pushed else rates[1]
        elif pushed:
            p1 = (1.0 + counts[P1] + d1p) / (2.0 + counts[P1] + counts[P0] + d1p + d0p)
        else:
            p1 = (1.0 + counts[NP1] + d1n) / (2.0 + counts[NP1] + counts[NP0] + d1n + d0n)
        if uniform(rng) < p1:
            out[w] |= bit
            if pushed:
                d1p += 1
            else:
                d1n += 1
        elif pushed:
            d0p += 1
        else:
            d0n += 1


@njit(cache=True, nogil=True)
def sweep(labels, O1, O0, A, obs, valid, xy, M, P, size, cnt1, cnt0, counts, sx, sy, sxx, sq, sn,
          free, n_free, aux, logw, cand, alpha, n_aux, fixed, rates, logr, log1mr, lg, vis_mode,
          vp, rng):
    """One Gibbs sweep: every part's object (Neal's algorithm 8 with `n_aux` auxiliary
    movement rows for a new object), then every movement bit m[k, t]. Returns n_free.

    Part i's conditional for object k is
        n_k * p(m | a, s_k) * p(o | m, s_k)     (i in k: k's push mask gains i's pushes and
                                                 i's observations are explained by row m_k),
    and for a new object with auxiliary row r drawn from the predictive of a new row,
        alpha / n_aux * p(m_rest | a, s_-i) * p(o | m_rest, r)
    (the new row's own movement-model factor is the density it was drawn from, so it cancels).
    Eq. (1) of the paper omits p(o_i | m_k); it is needed because m is kept per object.
    If i was alone, its current row is the first auxiliary row, as algorithm 8 prescribes.
    """
    n, w_words = O1.shape
    t_steps = obs.shape[1]
    n_slots = size.shape[0]
    log_alpha_aux = math.log(alpha / n_aux)
    for i in range(n):
        k0 = labels[i]
        # --- remove part i from its object k0
        for w in range(w_words):
            m = M[k0, w]
            nm = ~m & valid[w]
            counts[M1] -= popcount(O1[i, w] & m)
            counts[M0] -= popcount(O0[i, w] & m)
            counts[NM1] -= popcount(O1[i, w] & nm)
            counts[NM0] -= popcount(O0[i, w] & nm)
            a1 = popcount(A[i, w] & m)
            a0 = popcount(A[i, w] & nm)
            counts[P1] -= a1
            counts[P0] -= a0
            counts[NP1] += a1
            counts[NP0] += a0
            P[k0, w] &= ~A[i, w]
        for t in range(t_steps):
            if obs[i, t] == 1:
                cnt1[k0, t] -= 1
            elif obs[i, t] == 0:
                cnt0[k0, t] -= 1
        size[k0] -= 1
        xi = xy[i, 0]
        yi = xy[i, 1]
        qi = xi * xi + yi * yi
        di = xi * xi - yi * yi
        ci = xi * yi
        wi = xy[i, 2]
        sx[k0] -= xi
        sy[k0] -= yi
        sxx[k0] -= qi
        sq[k0, 0] -= di
        sq[k0, 1] -= ci
        sn[k0] -= wi
        was_alone = size[k0] == 0
        if was_alone:
            # its row stops existing: drop its (now all not-pushed) movement entries
            for w in range(w_words):
                m = M[k0, w]
                counts[NP1] -= popcount(m)
                counts[NP0] -= popcount(~m & valid[w])
                aux[0, w] = m
            sx[k0] = 0.0
            sy[k0] = 0.0
            sxx[k0] = 0.0
            sq[k0, 0] = 0.0
            sq[k0, 1] = 0.0
            sn[k0] = 0.0
            free[n_free] = k0
            n_free += 1
        # --- weights of the existing objects
        f_mov_base = _f(counts[P1], counts[P0], 0, fixed, logr, log1mr, lg) + _f(
            counts[NP1], counts[NP0], 1, fixed, logr, log1mr, lg
        )
        n_cand = 0
        vis_i = _vis(wi, xi, yi, qi, di, ci, vis_mode, vp) if vis_mode else 0.0
        for k in range(n_slots):
            if size[k] == 0:
                continue
            a1 = 0
            a0 = 0
            b1 = 0
            b0 = 0
            c1 = 0
            c0 = 0
            for w in range(w_words):
                m = M[k, w]
                nm = ~m & valid[w]
                a1 += popcount(A[i, w] & m)
                a0 += popcount(A[i, w] & nm)
                b1 += popcount(O1[i, w] & m)
                b0 += popcount(O0[i, w] & m)
                c1 += popcount(O1[i, w] & nm)
                c0 += popcount(O0[i, w] & nm)
            lw = math.log(size[k])
            lw += _f(counts[P1] + a1, counts[P0] + a0, 0, fixed, logr, log1mr, lg)
            lw += _f(counts[NP1] - a1, counts[NP0] - a0, 1, fixed, logr, log1mr, lg)
            lw += _f(counts[M1] + b1, counts[M0] + b0, 2, fixed, logr, log1mr, lg)
            lw += _f(counts[NM1] + c1, counts[NM0] + c0, 3, fixed, logr, log1mr, lg)
            if vis_mode:
                lw += _vis(sn[k] + wi, sx[k] + xi, sy[k] + yi, sxx[k] + qi, sq[k, 0] + di,
                           sq[k, 1] + ci, vis_mode, vp)
                lw -= _vis(sn[k], sx[k], sy[k], sxx[k], sq[k, 0], sq[k, 1], vis_mode, vp)
            logw[n_cand] = lw
            cand[n_cand] = k
            n_cand += 1
        # --- weights of new objects with auxiliary rows
        for j in range(n_aux):
            if j > 0 or not was_alone:
                _draw_row(aux[j], A[i], valid, t_steps, counts, fixed, rates, rng)
            b1 = 0
            b0 = 0
            c1 = 0
            c0 = 0
            for w in range(w_words):
                m = aux[j, w]
                nm = ~m & valid[w]
                b1 += popcount(O1[i, w] & m)
                b0 += popcount(O0[i, w] & m)
                c1 += popcount(O1[i, w] & nm)
                c0 += popcount(O0[i, w] & nm)
            lw = log_alpha_aux + f_mov_base + vis_i
            lw += _f(counts[M1] + b1, counts[M0] + b0, 2, fixed, logr, log1mr, lg)
            lw += _f(counts[NM1] + c1, counts[NM0] + c0, 3, fixed, logr, log1mr, lg)
            logw[n_cand] = lw
            cand[n_cand] = -1 - j
            n_cand += 1
        # --- draw
        mx = logw[0]
        for c in range(1, n_cand):
            if logw[c] > mx:
                mx = logw[c]
        tot = 0.0
        for c in range(n_cand):
            logw[c] = math.exp(logw[c] - mx)
            tot += logw[c]
        u = uniform(rng) * tot
        choice = n_cand - 1
        acc = 0.0
        for c in range(n_cand):
            acc += logw[c]
            if u < acc:
                choice = c
                break
        k = cand[choice]
        if k < 0:
            j = -1 - k
            n_free -= 1
            k = free[n_free]
            for w in range(w_words):
                m = aux[j, w]
                M[k, w] = m
                P[k, w] = 0
                counts[NP1] += popcount(m)
                counts[NP0] += popcount(~m & valid[w])
            for t in range(t_steps):
                cnt1[k, t] = 0
                cnt0[k, t] = 0
        # --- insert part i into object k
        for w in range(w_words):
            m = M[k, w]
            nm = ~m & valid[w]
            counts[M1] += popcount(O1[i, w] & m)
            counts[M0] += popcount(O0[i, w] & m)
            counts[NM1] += popcount(O1[i, w] & nm)
            counts[NM0] += popcount(O0[i, w] & nm)
            a1 = popcount(A[i, w] & m)
            a0 = popcount(A[i, w] & nm)
            counts[P1] += a1
            counts[P0] += a0
            counts[NP1] -= a1
            counts[NP0] -= a0
            P[k, w] |= A[i, w]
        for t in range(t_steps):
            if obs[i, t] == 1:
                cnt1[k, t] += 1
            elif obs[i, t] == 0:
                cnt0[k, t] += 1
        size[k] += 1
        sx[k] += xi
        sy[k] += yi
        sxx[k] += qi
        sq[k, 0] += di
        sq[k, 1] += ci
        sn[k] += wi
        labels[i] = k
    # --- movement bits
    for k in range(n_slots):
        if size[k] == 0:
            continue
        for t in range(t_steps):
            w = t >> 6
            bit = U1 << np.uint64(t & 63)
            pushed = (P[k, w] & bit) != 0
            c1 = cnt1[k, t]
            c0 = cnt0[k, t]
            if (M[k, w] & bit) != 0:
                if pushed:
                    counts[P1] -= 1
                else:
                    counts[NP1] -= 1
                counts[M1] -= c1
                counts[M0] -= c0
            else:
                if pushed:
                    counts[P0] -= 1
                else:
                    counts[NP0] -= 1
                counts[NM1] -= c1
                counts[NM0] -= c0
            if pushed:
                l1 = _f(counts[P1] + 1, counts[P0], 0, fixed, logr, log1mr, lg)
                l0 = _f(counts[P1], counts[P0] + 1, 0, fixed, logr, log1mr, lg)
            else:
                l1 = _f(counts[NP1] + 1, counts[NP0], 1, fixed, logr, log1mr, lg)
                l0 = _f(counts[NP1], counts[NP0] + 1, 1, fixed, logr, log1mr, lg)
            l1 += _f(counts[M1] + c1, counts[M0] + c0, 2, fixed, logr, log1mr, lg)
            l1 += _f(counts[NM1], counts[NM0], 3, fixed, logr, log1mr, lg)
            l0 += _f(counts[M1], counts[M0], 2, fixed, logr, log1mr, lg)
            l0 += _f(counts[NM1] + c1, counts[NM0] + c0, 3, fixed, logr, log1mr, lg)
            p1 = 1.0 / (1.0 + math.exp(l0 - l1))
            if uniform(rng) < p1:
                M[k, w] |= bit
                if pushed:
                    counts[P1] += 1
                else:
                    counts[NP1] += 1
                counts[M1] += c1
                counts[M0] += c0
            else:
                M[k, w] &= ~bit
                if pushed:
                    counts[P0] += 1
                else:
                    counts[NP0] += 1
                counts[NM1] += c1
                counts[NM0] += c0
    return n_free


@njit(cache=True, nogil=True)
def run_chain(labels, O1, O0, A, obs, valid, xy, M, alpha, n_aux, fixed, rates, vis_mode, vp,
              rng, n_sweeps, record_from, record_every, out_labels, out_counts, trace):
    """Run `n_sweeps` sweeps from the state (labels, M); record the state after sweep s when
    s >= record_from and (s - record_from) % record_every == record_every - 1 (as many as fit in
    out_labels), and the log joint after every sweep into `trace`. Returns the records made."""
    n, w_words = O1.shape
    t_steps = obs.shape[1]
    n_slots = n
    size = np.zeros(n_slots, np.int64)
    P = np.zeros((n_slots, w_words), np.uint64)
    cnt1 = np.zeros((n_slots, max(t_steps, 1)), np.int64)
    cnt0 = np.zeros((n_slots, max(t_steps, 1)), np.int64)
    counts = np.zeros(8, np.int64)
    sx = np.zeros(n_slots)
    sy = np.zeros(n_slots)
    sxx = np.zeros(n_slots)
    sq = np.zeros((n_slots, 2))
    sn = np.zeros(n_slots)
    free = np.zeros(n_slots + 1, np.int64)
    aux = np.zeros((max(n_aux, 1), w_words), np.uint64)
    logw = np.zeros(n_slots + n_aux + 1)
    cand = np.zeros(n_slots + n_aux + 1, np.int64)
    max_count = 4 + 2 * n * max(t_steps, 1) + 2 * n_slots * max(t_steps, 1)
    lg = np.empty(max_count)
    for v in range(max_count):
        lg[v] = math.lgamma(v) if v > 0 else 0.0
    logr = np.log(rates)
    log1mr = np.log1p(-rates)
    n_free = init_state(labels, O1, O0, A, obs, valid, xy, M, P, size, cnt1, cnt0, counts, sx,
                        sy, sxx, sq, sn, free)
    n_rec = 0
    for s in range(n_sweeps):
        n_free = sweep(labels, O1, O0, A, obs, valid, xy, M, P, size, cnt1, cnt0, counts, sx, sy,
                       sxx, sq, sn, free, n_free, aux, logw, cand, alpha, n_aux, fixed, rates,
                       logr, log1mr, lg, vis_mode, vp, rng)
        trace[s] = log_joint(labels, size, counts, sx, sy, sxx, sq, sn, n, alpha, fixed, logr,
                             log1mr, lg, vis_mode, vp)
        if (s >= record_from and (s - record_from) % record_every == record_every - 1
                and n_rec < out_labels.shape[0]):
            out_labels[n_rec, :] = labels
            out_counts[n_rec, :] = counts
            n_rec += 1
    return n_rec
