"""Compiled numerical kernels shared by the offline simulator and the ROS nodes.

Everything here is plain Python on floats and NumPy arrays, compiled with numba.  The offline
simulator and the lockstep ROS graph call exactly these functions, so they agree to the last bit.
Set ``NUMBA_DISABLE_JIT=1`` to run the same code interpreted (slow, for debugging).

Packed model vector ``P`` (see :func:`uw_manipulator.params.ArmParams.packed`):

====  =========================================================  ======
idx   meaning                                                    unit
====  =========================================================  ======
0, 1  link lengths l1, l2                                        m
2, 3  rigid point masses m1, m2                                  kg
4, 5  added mass per unit length m_a1, m_a2 (0 when switched off) kg/m
6, 7  drag coefficients k_i = ½ ρ Cd D_i (0 when switched off)   kg/m²
8, 9  net weights g·mn_i (0 when gravity is off)                 N
10,11 uniform current (w_x, w_y)                                 m/s
====  =========================================================  ======
"""

import math

import numpy as np
from numba import njit

from uw_manipulator import _numba_cache

_numba_cache.configure()     # before the decorators below choose where to cache

# Every kernel: cached, and with numpy's error model.  Python's would test every division for
# zero to raise ZeroDivisionError; that check makes a small kernel a call that cannot be
# inlined (the fuzzy engine's interpolation cost ten times its arithmetic with it).  No valid
# input divides by zero: gains, periods and widths are validated > 0, the mass matrix is
# positive definite.
_JIT = dict(cache=True, error_model="numpy")

N_PACKED = 12


@njit(**_JIT)
def drag_integrals(a, b, length):
    """Exact ``I0 = ∫₀ᴸ u|u| dx`` and ``I1 = ∫₀ᴸ u|u| x dx`` for ``u = a + b x``.

    The integrand has a kink where ``u`` changes sign, so the interval is split at the root
    and each piece integrated in closed form (MODEL.md, Water resistance).
    """
    x0 = length
    if b != 0.0:
        r = -a / b
        if 0.0 < r < length:
            x0 = r
    i0 = 0.0
    i1 = 0.0
    lo = 0.0
    for piece in range(2):
        hi = x0 if piece == 0 else length
        if hi > lo:
            mid = a + b * (0.5 * (lo + hi))
            sgn = 1.0 if mid > 0.0 else (-1.0 if mid < 0.0 else 0.0)
            bb = b * b
            ab = a * b
            aa = a * a
            p0h = bb * hi * hi * hi / 3.0 + ab * hi * hi + aa * hi
            p0l = bb * lo * lo * lo / 3.0 + ab * lo * lo + aa * lo
            p1h = bb * hi ** 4 / 4.0 + 2.0 * ab * hi ** 3 / 3.0 + aa * hi * hi / 2.0
            p1l = bb * lo ** 4 / 4.0 + 2.0 * ab * lo ** 3 / 3.0 + aa * lo * lo / 2.0
            i0 += sgn * (p0h - p0l)
            i1 += sgn * (p1h - p1l)
        lo = hi
    return i0, i1


@njit(**_JIT)
def mass_terms(P, q2):
    """Rigid and added-mass inertia entries (M11, M12, M22) in kg·m²."""
    l1 = P[0]
    l2 = P[1]
    m2 = P[3]
    ma1 = P[4]
    ma2 = P[5]
    c2 = math.cos(q2)
    r11 = (P[2] + m2) * l1 * l1 + m2 * l2 * l2 + 2.0 * m2 * l1 * l2 * c2
    r12 = m2 * l2 * (l2 + l1 * c2)
    r22 = m2 * l2 * l2
    a11 = (ma1 * l1 ** 3 / 3.0
           + ma2 * (l1 * l1 * l2 * c2 * c2 + l1 * l2 * l2 * c2 + l2 ** 3 / 3.0))
    a12 = ma2 * l2 * l2 * (3.0 * l1 * c2 + 2.0 * l2) / 6.0
    a22 = ma2 * l2 ** 3 / 3.0
    return r11 + a11, r12 + a12, r22 + a22


@njit(**_JIT)
def velocity_terms(P, q2, d1, d2):
    """Coriolis/centripetal vector c = c_rigid + c_added (N·m)."""
    l1 = P[0]
    l2 = P[1]
    s2 = math.sin(q2)
    c2 = math.cos(q2)
    hr = P[3] * l1 * l2 * s2
    ha = 0.5 * P[5] * l1 * l2 * s2
    c1 = (-hr * d2 * (2.0 * d1 + d2)
          - ha * d2 * (4.0 * l1 * c2 * d1 + 2.0 * l2 * d1 + l2 * d2))
    cc2 = hr * d1 * d1 + ha * d1 * d1 * (2.0 * l1 * c2 + l2)
    return c1, cc2


@njit(**_JIT)
def gravity_terms(P, q1, q2):
    """Net-weight (gravity minus buoyancy) torques G (N·m)."""
    c1 = math.cos(q1)
    c12 = math.cos(q1 + q2)
    g2 = P[9] * P[1] * c12
    return (P[8] + P[9]) * P[0] * c1 + g2, g2


@njit(**_JIT)
def drag_terms(P, q1, q2, d1, d2):
    """Morison drag torques τ_w (N·m), exact along both links, with uniform current."""
    k1 = P[6]
    k2 = P[7]
    if k1 == 0.0 and k2 == 0.0:
        return 0.0, 0.0
    l1 = P[0]
    l2 = P[1]
    wx = P[10]
    wy = P[11]
    # Normal of each link (unit, +90° from the link axis); the current's normal component
    # is subtracted from the element's normal speed.
    s1 = math.sin(q1)
    c1 = math.cos(q1)
    s12 = math.sin(q1 + q2)
    c12 = math.cos(q1 + q2)
    w1 = -wx * s1 + wy * c1
    w2 = -wx * s12 + wy * c12
    _, j1 = drag_integrals(-w1, d1, l1)
    c2 = math.cos(q2)
    i0, i1 = drag_integrals(l1 * d1 * c2 - w2, d1 + d2, l2)
    return k1 * j1 + k2 * (l1 * c2 * i0 + i1), k2 * i1


@njit(**_JIT)
def disturbance(D, t):
    """External torque τ_d(t) = Σ a·sin(ω t + φ) per joint; rows of D are (joint, a, ω, φ)."""
    t1 = 0.0
    t2 = 0.0
    for r in range(D.shape[0]):
        v = D[r, 1] * math.sin(D[r, 2] * t + D[r, 3])
        if D[r, 0] == 0.0:
            t1 += v
        else:
            t2 += v
    return t1, t2


@njit(**_JIT)
def accel(P, D, t, q1, q2, d1, d2, tau1, tau2):
    """Forward dynamics: θ̈ (rad/s²) from M θ̈ + c + G + τ_w + τ_d = τ."""
    m11, m12, m22 = mass_terms(P, q2)
    c1, c2 = velocity_terms(P, q2, d1, d2)
    g1, g2 = gravity_terms(P, q1, q2)
    w1, w2 = drag_terms(P, q1, q2, d1, d2)
    td1, td2 = disturbance(D, t)
    r1 = tau1 - td1 - c1 - g1 - w1
    r2 = tau2 - td2 - c2 - g2 - w2
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@njit(**_JIT)
def inverse(P, q1, q2, d1, d2, a1, a2):
    """Inverse dynamics without disturbance: τ = M θ̈ + c + G + τ_w (N·m)."""
    m11, m12, m22 = mass_terms(P, q2)
    c1, c2 = velocity_terms(P, q2, d1, d2)
    g1, g2 = gravity_terms(P, q1, q2)
    w1, w2 = drag_terms(P, q1, q2, d1, d2)
    return m11 * a1 + m12 * a2 + c1 + g1 + w1, m12 * a1 + m22 * a2 + c2 + g2 + w2


@njit(**_JIT)
def integrate(P, D, x, tau1, tau2, t0, h, n):
    """Advance the state ``x = [θ1, θ2, θ̇1, θ̇2]`` in place by ``n`` RK4 steps of ``h`` seconds
    under a constant (zero-order-hold) torque."""
    q1 = x[0]
    q2 = x[1]
    d1 = x[2]
    d2 = x[3]
    for i in range(n):
        t = t0 + i * h
        hh = 0.5 * h
        a1, b1 = accel(P, D, t, q1, q2, d1, d2, tau1, tau2)
        a2, b2 = accel(P, D, t + hh, q1 + hh * d1, q2 + hh * d2,
                       d1 + hh * a1, d2 + hh * b1, tau1, tau2)
        e1 = d1 + hh * a1
        e2 = d2 + hh * b1
        a3, b3 = accel(P, D, t + hh, q1 + hh * e1, q2 + hh * e2,
                       d1 + hh * a2, d2 + hh * b2, tau1, tau2)
        f1 = d1 + hh * a2
        f2 = d2 + hh * b2
        a4, b4 = accel(P, D, t + h, q1 + h * f1, q2 + h * f2,
                       d1 + h * a3, d2 + h * b3, tau1, tau2)
        g1 = d1 + h * a3
        g2 = d2 + h * b3
        q1 = q1 + h / 6.0 * (d1 + 2.0 * e1 + 2.0 * f1 + g1)
        q2 = q2 + h / 6.0 * (d2 + 2.0 * e2 + 2.0 * f2 + g2)
        d1 = d1 + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        d2 = d2 + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    x[0] = q1
    x[1] = q2
    x[2] = d1
    x[3] = d2


# ---------------------------------------------------------------------------------------------
# Fuzzy inference: a faithful, allocation-light copy of scikit-fuzzy's Mamdani pipeline
# (interpolated fuzzification, min AND, max accumulation, clip implication with the cut points
# inserted into the output universe, exact centroid of the piecewise-linear result).
# ---------------------------------------------------------------------------------------------

@njit(**_JIT)
def _segment(xp, x):
    """The ``j`` with ``xp[j] <= x < xp[j+1]`` (``len(xp) - 1`` at the last point) for ``x``
    inside the strictly increasing ``xp``: the index numpy's ``interp`` interpolates from.

    Guessed as if ``xp`` were evenly spaced (the universe is) and corrected by walking, so the
    answer is the defining one for any increasing ``xp``.
    """
    hi = xp.shape[0] - 1
    if x >= xp[hi]:
        return hi
    j = int((x - xp[0]) / (xp[hi] - xp[0]) * hi)
    j = min(max(j, 0), hi - 1)
    while j > 0 and x < xp[j]:
        j -= 1
    while j < hi - 1 and x >= xp[j + 1]:
        j += 1
    return j


@njit(**_JIT)
def _fuzzify(xp, F, x, j, out):
    """``out[k] = np.interp(x, xp, F[k])`` for every row of ``F``, for one ``x`` inside ``xp``
    whose segment ``j`` is known: the operations of numba's (and numpy's) implementation,
    without its array set-up per call.  The tests that depend on ``x`` alone are made once for
    all rows (as branches inside a per-row call they cost ten times the arithmetic)."""
    if x != x:
        for k in range(F.shape[0]):
            out[k] = x
        return
    if j == xp.shape[0] - 1 or xp[j] == x:
        for k in range(F.shape[0]):
            out[k] = F[k, j]
        return
    x0 = xp[j]
    x1 = xp[j + 1]
    dx = x1 - x0
    for k in range(F.shape[0]):
        f0 = F[k, j]
        f1 = F[k, j + 1]
        slope = (f1 - f0) / dx
        r = slope * (x - x0) + f0
        if r != r:
            r = slope * (x - x1) + f1
            if r != r and f0 == f1:
                r = f0
        out[k] = r


@njit(**_JIT)
def _aggregate_at(MO, SL, cut, i, x0, x):
    """Aggregated output membership at ``x`` inside grid segment ``i`` starting at ``x0``
    (np.interp's formula; ``SL[k, i]`` is its slope ``(MO[k, i+1] - MO[k, i]) / (U[i+1] - U[i])``,
    computed once by the engine with the same operations)."""
    v = 0.0
    for k in range(MO.shape[0]):
        c = cut[k]
        if c > 0.0:     # min(0, up) never raises v above 0
            up = SL[k, i] * (x - x0) + MO[k, i]
            m = min(c, up)
            if m > v:
                v = m
    return v


@njit(**_JIT)
def _piece(x1, x2, y1, y2):
    """6 × first moment and 2 × area of the linear piece from (x1, y1) to (x2, y2): the exact
    integrals of x·y and y, without a division."""
    dx = x2 - x1
    return dx * (x1 * (2.0 * y1 + y2) + x2 * (y1 + 2.0 * y2)), dx * (y1 + y2)


@njit(**_JIT)
def _above(f, c):
    # skfuzzy's side test of a sample against the cut c (a zero cut tests f > 0)
    return f > 0.0 if c == 0.0 else f >= c


@njit(**_JIT)
def _crossing(U, MO, k, i, c):
    """Where set ``k``, sampled on segment ``i``, crosses the cut ``c`` (skfuzzy's formula)."""
    f0 = MO[k, i]
    p = U[i] + (c - f0) * (U[i + 1] - U[i]) / (MO[k, i + 1] - f0)
    return min(max(p, U[i]), U[i + 1])


@njit(**_JIT)
def _insert_crossing(seg, pts, m, i, p):
    """Insert crossing ``p`` of segment ``i`` into the first ``m`` entries, kept sorted by
    (segment, position); equal keys keep their arrival order, as the scan has."""
    j = m
    while j > 0 and (seg[j - 1] > i or (seg[j - 1] == i and pts[j - 1] > p)):
        seg[j] = seg[j - 1]
        pts[j] = pts[j - 1]
        j -= 1
    seg[j] = i
    pts[j] = p


@njit(**_JIT)
def _scan_crossings(U, MO, cut, seg, pts):
    """Every cut crossing of the universe found by testing every segment of every set (the
    reference for :func:`_run_crossings`), sorted likewise; returns their number."""
    m = 0
    for i in range(U.shape[0] - 1):
        for k in range(MO.shape[0]):
            c = cut[k]
            if _above(MO[k, i], c) != _above(MO[k, i + 1], c):
                _insert_crossing(seg, pts, m, i, _crossing(U, MO, k, i, c))
                m += 1
    return m


@njit(**_JIT)
def _run_crossings(U, MO, RUNS, k, c, seg, pts, m):
    """Add set ``k``'s crossings of the cut ``c`` to the ``m`` sorted ones in ``seg``/``pts``;
    returns their new number.  ``RUNS[k, r] = (first, last, _)`` are index ranges on which the
    set is monotone, so the side test changes at most once per run: found by bisection instead
    of testing every segment."""
    for r in range(RUNS.shape[1]):
        lo = RUNS[k, r, 0]
        hi = RUNS[k, r, 1]
        side = _above(MO[k, lo], c)
        if hi <= lo or _above(MO[k, hi], c) == side:
            continue
        while hi - lo > 1:
            # written as selects, not branches: the CPU cannot predict which half it is
            mid = (lo + hi) // 2
            same = _above(MO[k, mid], c) == side
            lo = mid if same else lo
            hi = hi if same else mid
        _insert_crossing(seg, pts, m, lo, _crossing(U, MO, k, lo, c))
        m += 1
    return m


@njit(**_JIT)
def fuzzy_eval(U, MS, MD, MO, SL, RUNS, W, table, x, y):
    """Crisp Mamdani output for normalised inputs ``x`` (s) and ``y`` (ṡ), both clipped to U.

    ``MS``, ``MD``, ``MO`` are (n_sets, len(U)) sampled membership functions of the two inputs
    and the output; ``table[i, j]`` is the output set for s-set ``i`` and ṡ-set ``j``.  ``SL``
    holds the output sets' segment slopes, ``RUNS`` their monotone index ranges and ``W`` the
    centroid weights of the grid points (:class:`uw_manipulator.fuzzy.FuzzyEngine` makes them);
    with no runs (``RUNS.shape[1] == 0``) every segment is tested for crossings instead: the
    same result.

    Same result as scikit-fuzzy's ``ControlSystemSimulation`` (to rounding): interpolated
    fuzzification, min AND, max accumulation, clip implication with the points where each
    clipped set crosses its cut inserted into the output universe, and the exact centroid of
    the resulting piecewise-linear membership.  The centroid is first taken over the grid
    alone, as a weighted sum of the aggregated grid values (``W[0]``: moments, ``W[1]``: areas;
    :meth:`~uw_manipulator.fuzzy.FuzzyEngine.centroid_weights`), then each segment holding cut
    crossings swaps its one piece for the pieces the crossings split it into.
    """
    nset = MS.shape[0]
    nout = MO.shape[0]
    n = U.shape[0]
    x = min(max(x, U[0]), U[n - 1])
    y = min(max(y, U[0]), U[n - 1])
    scan = RUNS.shape[1] == 0
    # Room for every crossing: one per monotone run, or one per segment and set in a scan.
    nseg = nout * ((n - 1) if scan else RUNS.shape[1])
    # One allocation for the scratch arrays (an allocation costs as much as a few segments);
    # crossing segments are kept as floats there (small integers, exact).
    work = np.empty(2 * nset + nout + 2 * nseg + n)
    mu_s = work[0:nset]
    mu_d = work[nset:2 * nset]
    cut = work[2 * nset:2 * nset + nout]
    seg = work[2 * nset + nout:2 * nset + nout + nseg]
    pts = work[2 * nset + nout + nseg:2 * nset + nout + 2 * nseg]
    agg = work[2 * nset + nout + 2 * nseg:]
    js = _segment(U, x)
    jd = _segment(U, y)
    _fuzzify(U, MS, x, js, mu_s)
    _fuzzify(U, MD, y, jd, mu_d)
    cut[:] = 0.0
    for i in range(nset):
        for j in range(nset):
            w = min(mu_s[i], mu_d[j])
            k = table[i, j]
            if w > cut[k]:
                cut[k] = w
    # The aggregated membership at the grid points: the sampled values (as np.interp returns
    # them there) clipped by their cuts, the largest; one set at a time, in selects the
    # compiler vectorises.  A set without a cut adds nothing.
    agg[:] = 0.0
    for k in range(nout):
        c = cut[k]
        if c > 0.0:
            for i in range(n):
                f = MO[k, i]
                m = c if c < f else f
                v = agg[i]
                agg[i] = m if m > v else v
    # The cut crossings, sorted by (segment, position).
    if scan:
        total = _scan_crossings(U, MO, cut, seg, pts)
    else:
        total = 0
        for k in range(nout):
            total = _run_crossings(U, MO, RUNS, k, cut[k], seg, pts, total)
    # The grid alone: Σ y_i W[:, i], in two partial sums per integral (they run in parallel).
    na = 0.0
    nb = 0.0
    da = 0.0
    db = 0.0
    for i in range(0, n - 1, 2):
        na += agg[i] * W[0, i]
        da += agg[i] * W[1, i]
        nb += agg[i + 1] * W[0, i + 1]
        db += agg[i + 1] * W[1, i + 1]
    if n % 2 == 1:
        na += agg[n - 1] * W[0, n - 1]
        da += agg[n - 1] * W[1, n - 1]
    num = na + nb
    den = da + db
    # Segments with crossings: their grid piece out, their split pieces in.
    r = 0
    while r < total:
        i = int(seg[r])
        x1 = U[i]
        x2 = U[i + 1]
        y1 = agg[i]
        y2 = agg[i + 1]
        a, b = _piece(x1, x2, y1, y2)
        num -= a
        den -= b
        px = x1
        py = y1
        while r < total and seg[r] == i:
            qx = pts[r]
            r += 1
            if qx == px:
                continue
            qy = _aggregate_at(MO, SL, cut, i, x1, qx)
            a, b = _piece(px, qx, py, qy)
            num += a
            den += b
            px = qx
            py = qy
        a, b = _piece(px, x2, py, y2)
        num += a
        den += b
    return (num / 6.0) / max(0.5 * den, np.finfo(np.float64).eps)


@njit(**_JIT)
def surface_eval(grid, S, x, y):
    """Bilinear interpolation of a precomputed fuzzy control surface ``S`` on ``grid``²."""
    n = grid.shape[0]
    lo = grid[0]
    step = (grid[n - 1] - lo) / (n - 1)
    x = min(max(x, lo), grid[n - 1])
    y = min(max(y, lo), grid[n - 1])
    fi = (x - lo) / step
    fj = (y - lo) / step
    i = min(int(fi), n - 2)
    j = min(int(fj), n - 2)
    u = fi - i
    v = fj - j
    return ((1.0 - u) * (1.0 - v) * S[i, j] + u * (1.0 - v) * S[i + 1, j]
            + (1.0 - u) * v * S[i, j + 1] + u * v * S[i + 1, j + 1])


# ---------------------------------------------------------------------------------------------
# Controllers (MODEL.md, Control law).  One kernel serves SMC (sign), boundary-layer SMC (sat),
# FSMC (fuzzy) and computed-torque PD so that every controller shares the sampled-data details.
# ---------------------------------------------------------------------------------------------

MODE_SIGN = 0
MODE_SAT = 1
MODE_FUZZY = 2
MODE_CTPD = 3

# Layout of the gain vector G used by control_step.
G_KP, G_KI, G_KD, G_EPS, G_PHI, G_SS, G_SD, G_TMAX = 0, 2, 4, 6, 8, 10, 12, 14
N_GAINS = 16
# Layout of the output vector: s, ṡ, τ_eq, τ_sw, τ_f, τ (2 each).
N_OUT = 12
# Controller memory: ∫e (2), previous s (2), started flag.
N_MEM = 5


@njit(**_JIT)
def control_step(mode, Pn, use_model, G, dt, mem, q, dq, qd, dqd, ddqd,
                 U, MS, MD, MO, SL, RUNS, W, table, grid, S, use_surface, out):
    """One sampled control update; writes τ and the internals into ``out``.

    ``mem`` holds the controller's memory and is updated in place.  Returns nothing; ``out[10:12]``
    is the commanded torque in N·m.
    """
    for j in range(2):
        e = qd[j] - q[j]
        ed = dqd[j] - dq[j]
        mem[j] += dt * e
        if mode == MODE_CTPD:
            # Kp in G_KP, Kv in G_KD: a = θ̈d + Kv ė + Kp e
            out[j] = 0.0
            out[2 + j] = 0.0
            out[4 + j] = ddqd[j] + G[G_KD + j] * ed + G[G_KP + j] * e
            continue
        s = G[G_KP + j] * e + G[G_KI + j] * mem[j] + G[G_KD + j] * ed
        sd = 0.0
        if mem[4] != 0.0:
            sd = (s - mem[2 + j]) / dt
        mem[2 + j] = s
        out[j] = s
        out[2 + j] = sd
        # reference acceleration of the equivalent control: θ̈d + kd⁻¹ (kp ė + ki e)
        out[4 + j] = ddqd[j] + (G[G_KP + j] * ed + G[G_KI + j] * e) / G[G_KD + j]
    mem[4] = 1.0
    if use_model:
        t1, t2 = inverse(Pn, q[0], q[1], dq[0], dq[1], out[4], out[5])
    else:
        t1, t2 = 0.0, 0.0
    out[4] = t1
    out[5] = t2
    for j in range(2):
        sw = 0.0
        tf = 0.0
        s = out[j]
        if mode == MODE_SIGN:
            sw = G[G_EPS + j] * (1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0))
        elif mode == MODE_SAT:
            r = s / G[G_PHI + j]
            sw = G[G_EPS + j] * min(max(r, -1.0), 1.0)
        elif mode == MODE_FUZZY:
            xs = s / G[G_SS + j]
            xd = out[2 + j] / G[G_SD + j]
            if use_surface:
                tf = surface_eval(grid, S, xs, xd)
            else:
                tf = fuzzy_eval(U, MS, MD, MO, SL, RUNS, W, table, xs, xd)
            sw = G[G_EPS + j] * tf
        out[6 + j] = sw
        out[8 + j] = tf
        lim = G[G_TMAX + j]
        out[10 + j] = min(max(out[4 + j] + sw, -lim), lim)


# ---------------------------------------------------------------------------------------------
# Trajectories (θd, θ̇d, θ̈d).  The Python trajectory classes evaluate through this kernel, so the
# trajectory node, the offline simulator and the compiled loop share one piece of arithmetic.
# ---------------------------------------------------------------------------------------------

TRAJ_SINUSOID = 0
TRAJ_CONSTANT = 1
TRAJ_QUINTIC = 2


@njit(**_JIT)
def trajectory_eval(kind, TP, t, out):
    """Write θd, θ̇d, θ̈d at ``t`` (s) into the rows of ``out`` (3×2; rad, rad/s, rad/s²).

    ``TP`` packs the trajectory: sinusoid ``[offset1, offset2, n1, n2, (a, ω, φ)×n1,
    (a, ω, φ)×n2]``; constant ``[θ1, θ2]``; quintic ``[start1, start2, goal1, goal2, t_start,
    duration, 3, 2]``.
    The operations are those the classes of :mod:`uw_manipulator.trajectories` used to perform
    in Python, in the same order.  The quintic's exponents come in ``TP`` because Python's
    ``x ** 2`` is libm's ``pow(x, 2.0)``, which LLVM would fold into ``x * x`` for a constant 2
    (a different last bit for about 0.1 % of inputs).
    """
    if kind == TRAJ_SINUSOID:
        i = 4
        for j in range(2):
            out[0, j] = TP[j]
            out[1, j] = 0.0
            out[2, j] = 0.0
            for _ in range(int(TP[2 + j])):
                a = TP[i]
                w = TP[i + 1]
                arg = w * t + TP[i + 2]
                sn = math.sin(arg)
                out[0, j] += a * sn
                out[1, j] += a * w * math.cos(arg)
                out[2, j] -= a * w * w * sn
                i += 3
    elif kind == TRAJ_CONSTANT:
        for j in range(2):
            out[0, j] = TP[j]
            out[1, j] = 0.0
            out[2, j] = 0.0
    else:
        T = TP[5]
        u = (t - TP[4]) / T
        # Python's max(u, 0.0) and min(u, 1.0): the first argument unless the second is beyond.
        if 0.0 > u:
            u = 0.0
        if 1.0 < u:
            u = 1.0
        s = math.pow(u, TP[6]) * (10.0 - 15.0 * u + 6.0 * u * u)
        inside = 0.0 < u < 1.0
        ds = 30.0 * u * u * math.pow(1.0 - u, TP[7]) / T if inside else 0.0
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T) if inside else 0.0
        for j in range(2):
            q0 = TP[j]
            dq = TP[2 + j] - q0
            out[0, j] = q0 + s * dq
            out[1, j] = ds * dq
            out[2, j] = dds * dq


# ---------------------------------------------------------------------------------------------
# The closed loop in one compiled function: what simulator.simulate does step by step in Python
# (trajectory, control_step, integrate, in that order, at the same times), for studies.
# ---------------------------------------------------------------------------------------------

@njit(**_JIT)
def closed_loop(P, D, x, dt_ns, substeps, traj_kind, TP, mode, Pn, use_model, G, dt, mem,
                U, MS, MD, MO, SL, RUNS, W, table, grid, S, use_surface, max_rate, k0, T, X, R,
                OUT):
    """Run ``T.shape[0]`` control periods from step ``k0`` on; fill the rows of ``T`` (t_k, s),
    ``X`` (state at t_k), ``R`` (θd, θ̇d, θ̈d) and ``OUT`` (the controller's output vector).

    ``x`` (the plant state) and ``mem`` (the controller memory) are updated in place, so a run
    called in pieces (``k0`` = the rows done so far) is the run called at once.  When
    ``max_rate`` >= 0 the loop stops after the first step whose new state is not finite or has
    |θ̇| > ``max_rate`` (rad/s).  Returns the number of rows filled, negated when the loop
    stopped so (even on its last row).
    """
    n = T.shape[0]
    h = (dt_ns / 1e9) / substeps
    ref = np.empty((3, 2))
    out = np.empty(N_OUT)
    for k in range(n):
        tk = ((k0 + k) * dt_ns) / 1e9
        trajectory_eval(traj_kind, TP, tk, ref)
        T[k] = tk
        X[k, :] = x
        R[k, 0:2] = ref[0]
        R[k, 2:4] = ref[1]
        R[k, 4:6] = ref[2]
        control_step(mode, Pn, use_model, G, dt, mem, x[0:2], x[2:4], ref[0], ref[1], ref[2],
                     U, MS, MD, MO, SL, RUNS, W, table, grid, S, use_surface, out)
        OUT[k, :] = out
        integrate(P, D, x, out[10], out[11], tk, h, substeps)
        if max_rate >= 0.0:
            if not (math.isfinite(x[0]) and math.isfinite(x[1]) and abs(x[2]) <= max_rate
                    and abs(x[3]) <= max_rate):
                return -(k + 1)
    return n


@njit(**_JIT)
def torque_breakdown(P, P_added, D, t, q1, q2, d1, d2, tau1, tau2, out):
    """The plant's torque breakdown at a state under the held torque, into ``out`` (6): Morison
    drag τ_w, added-mass torque M2 θ̈ + c_a (``P_added``: lengths and added mass only), net
    weight G (N·m), each per joint; the same kernels as :class:`~uw_manipulator.model.ArmModel`'s
    ``forward_dynamics``, ``drag``, ``added_mass_torque`` and ``gravity``, in one call."""
    a1, a2 = accel(P, D, t, q1, q2, d1, d2, tau1, tau2)
    w1, w2 = drag_terms(P, q1, q2, d1, d2)
    m1, m2 = inverse(P_added, q1, q2, d1, d2, a1, a2)
    g1, g2 = gravity_terms(P, q1, q2)
    out[0] = w1
    out[1] = w2
    out[2] = m1
    out[3] = m2
    out[4] = g1
    out[5] = g2
