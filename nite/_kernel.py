"""The per-step loop of the simulator, compiled with numba (cached on disk).

One call advances a block of B realizations by a chunk of steps; the realization index is
the innermost loop everywhere, so LLVM vectorises across realizations. The call releases
the GIL, so blocks run in parallel on threads. See :mod:`nite.realization` for the form.
"""

import math

import numba

from ._hfun import nonlin_scalar

__all__ = ["run_chunk", "NOISE_CODES"]

NOISE_CODES = {"none": 0, "gaussian": 1, "uniform": 2}
_SQRT3 = math.sqrt(3.0)
_DIVERGED = 1e12


@numba.njit(nogil=True, cache=True, inline="always", fastmath={"contract", "arcp", "nsz"})
def _accumulate(out, i, coeffs, block):
    """out[i, :] += sum_l coeffs[l] * block[l, :], skipping zero coefficients.

    The realization index is the inner loop, so it vectorises across the block.
    """
    B = out.shape[1]
    for l in range(coeffs.shape[0]):
        a = coeffs[l]
        if a != 0.0:
            for b in range(B):
                out[i, b] += a * block[l, b]


@numba.njit(nogil=True, cache=True, fastmath={"contract", "arcp", "nsz"}, error_model="numpy")
def run_chunk(x, A, Bv, Bs, Cu, Dus, Cy, alpha, beta, nl_kind, kappa,
              seg_step, wx_seg, wu_seg, r_seg,
              noise, noise_code, sigma, hold,
              sensor_reads, hall_edges, hall, dt,
              k0, nsteps, win_start, win_end, acc, nvalid,
              rec_every, rec_y, rec_u, rec_v, ysum, ysq, work):
    """Advance ``x`` (nx, B) by ``nsteps`` steps starting at global step ``k0``.

    Returns the global step at which the state first left +-1e12 or became NaN, else -1.
    ``noise`` holds raw draws (standard normal or U(0,1)) for the chunk, shaped
    (nsteps // hold + 1, ny, B); ``hall`` is (3, ny, B): edge phase, tick count, last reading.
    Records every ``rec_every`` steps into rec_* (skipped when they have no rows).
    """
    nx, B = x.shape
    nv = Cu.shape[0]
    ny = Cy.shape[0]
    yb = work[0:ny]
    sb = work[ny:2 * ny]
    ub = work[2 * ny:2 * ny + nv]
    vb = work[2 * ny + nv:2 * ny + 2 * nv]
    xn = work[2 * ny + 2 * nv:2 * ny + 2 * nv + nx]
    nseg = seg_step.shape[0]
    seg = 0
    while seg + 1 < nseg and k0 >= seg_step[seg + 1]:
        seg += 1
    do_rec = rec_y.shape[0] > 0
    nrec_b = rec_y.shape[2]
    do_stats = ysum.shape[0] > 0
    for kk in range(nsteps):
        k = k0 + kk
        while seg + 1 < nseg and k >= seg_step[seg + 1]:
            seg += 1
        # plant output y = Cy x
        for j in range(ny):
            for b in range(B):
                yb[j, b] = 0.0
            _accumulate(yb, j, Cy[j], x)
        # what the controller receives: s = sensor(y) + n, or n alone
        row = kk // hold
        for j in range(ny):
            sj = sigma[j]
            if noise_code == 1:
                for b in range(B):
                    sb[j, b] = sj * noise[row, j, b]
            elif noise_code == 2:
                for b in range(B):
                    sb[j, b] = sj * _SQRT3 * (2.0 * noise[row, j, b] - 1.0)
            else:
                for b in range(B):
                    sb[j, b] = 0.0
            if hall_edges > 0:
                scale = hall_edges / 60.0 * dt
                for b in range(B):
                    ph = hall[0, j, b] + yb[j, b] * scale
                    cnt = hall[1, j, b] + 1.0
                    if ph >= 1.0:
                        ph -= 1.0
                        hall[2, j, b] = 60.0 / (hall_edges * cnt * dt)
                        cnt = 0.0
                    elif ph <= -1.0:
                        ph += 1.0
                        hall[2, j, b] = -60.0 / (hall_edges * cnt * dt)
                        cnt = 0.0
                    hall[0, j, b] = ph
                    hall[1, j, b] = cnt
                    sb[j, b] += hall[2, j, b]
            elif sensor_reads:
                for b in range(B):
                    sb[j, b] += yb[j, b]
        # control u and actuator v
        for c in range(nv):
            w0 = wu_seg[seg, c]
            for b in range(B):
                ub[c, b] = w0
            _accumulate(ub, c, Cu[c], x)
            _accumulate(ub, c, Dus[c], sb)
            lo, hi, kap = alpha[c], beta[c], kappa[c]
            if nl_kind == 0:
                for b in range(B):
                    vb[c, b] = min(max(ub[c, b], lo), hi)
            else:
                for b in range(B):
                    vb[c, b] = nonlin_scalar(nl_kind, ub[c, b], lo, hi, kap)
        # bookkeeping at time t_k, before the update
        if win_start <= k < win_end:
            for j in range(ny):
                rj = r_seg[seg, j]
                for b in range(B):
                    acc[j, b] += rj - yb[j, b]
        if k % rec_every == 0:
            ir = k // rec_every
            if do_rec:
                for b in range(nrec_b):
                    for j in range(ny):
                        rec_y[ir, j, b] = yb[j, b]
                    for c in range(nv):
                        rec_u[ir, c, b] = ub[c, b]
                        rec_v[ir, c, b] = vb[c, b]
            if do_stats:
                for j in range(ny):
                    s1 = 0.0
                    s2 = 0.0
                    for b in range(nvalid):
                        s1 += yb[j, b]
                        s2 += yb[j, b] * yb[j, b]
                    ysum[ir, j] += s1
                    ysq[ir, j] += s2
        # state update x <- A x + Bv v + Bs s + w
        for i in range(nx):
            w0 = wx_seg[seg, i]
            for b in range(B):
                xn[i, b] = w0
            _accumulate(xn, i, A[i], x)
            _accumulate(xn, i, Bv[i], vb)
            _accumulate(xn, i, Bs[i], sb)
        bad = False
        for i in range(nx):
            for b in range(B):
                x[i, b] = xn[i, b]
        if (kk & 127) == 127 or kk == nsteps - 1:
            for i in range(nx):
                for b in range(B):
                    val = x[i, b]
                    if not (abs(val) < _DIVERGED):
                        bad = True
            if bad:
                return k
    return -1
