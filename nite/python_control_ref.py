"""The same loop, simulated by python-control (reference for tests and benchmarks).

Builds Fig. 1 as a python-control interconnection of the continuous linear part
(:meth:`DOBLoop.realization`) and a static saturation, and integrates it with
``input_output_response`` (scipy's solve_ivp). Slow, but independent of nite's kernel.
"""

from __future__ import annotations

import control
import numpy as np

from .realization import LoopRealization

__all__ = ["python_control_loop", "python_control_response"]


def python_control_loop(R: LoopRealization) -> control.InterconnectedSystem:
    """Fig. 1 as ``interconnect([linear part, sat])``, inputs [r, d, n], output y."""
    if R.dt is not None or np.any(R.Cs != 0):
        raise ValueError("python_control_loop takes a continuous realization with additive noise")
    nv, ny = R.nv, R.ny
    B = np.hstack([R.Bv, R.Br, R.Bd, R.Bs])
    C = np.vstack([R.Cu, R.Cy])
    D = np.zeros((nv + ny, B.shape[1]))
    D[:nv, nv:nv + ny] = R.Dur
    D[:nv, 2 * nv + ny:] = R.Dus
    v, r, d, n = ([f"{k}{i}" for i in range(m)] for k, m in
                  (("v", nv), ("r", ny), ("d", nv), ("n", ny)))
    u, y = [f"u{i}" for i in range(nv)], [f"y{i}" for i in range(ny)]
    lin = control.ss(R.A, B, C, D, inputs=v + r + d + n, outputs=u + y, name="linear")
    lo, hi = R.alpha, R.beta
    sat = control.nlsys(None, lambda t, x, uu, params: np.clip(uu, lo, hi), inputs=u,
                        outputs=v, name="sat")
    return control.interconnect([lin, sat], inplist=r + d + n, outlist=y)


def python_control_response(R: LoopRealization, T, r, d, n, max_step=None):
    """y(T) for input arrays r[ny, len(T)], d[nv, len(T)], n[ny, len(T)] (linearly interpolated
    between the points of T by python-control)."""
    sys = python_control_loop(R)
    U = np.vstack([np.atleast_2d(r), np.atleast_2d(d), np.atleast_2d(n)])
    kw = dict(rtol=1e-9, atol=1e-12)
    if max_step is not None:
        kw["max_step"] = max_step
    resp = control.input_output_response(sys, T, U, solve_ivp_kwargs=kw)
    return np.atleast_2d(resp.outputs)
