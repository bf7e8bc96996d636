"""The same loop, simulated by python-control (reference for tests and benchmarks).

Two references, independent of nite's kernel:

* :func:`python_control_discrete_response` - the *same algorithm* as nite: the ZOH-discretized
  loop written as a discrete-time ``control.nlsys`` with the saturation inside its update,
  simulated by ``input_output_response`` on the step grid. Given the same noise samples
  (``simulate(..., noise=array)``) it must give the same trajectory to rounding (1e-12).
  This is the fair baseline of ``make bench``.
* :func:`python_control_response` - Fig. 1 as ``interconnect([linear part, sat])`` in
  continuous time, integrated by scipy's RK45 with the noise interpolated linearly: a
  different algorithm, what a python-control user would first write.

It lives in the package, as a private module, because the tests and ``make bench``
(``benchmarks/run.py``) both import it, and only the installed package is importable from both.
"""

from __future__ import annotations

import control
import numpy as np

from .realization import LoopRealization

__all__ = ["python_control_loop", "python_control_response", "python_control_discrete_loop",
           "python_control_discrete_response"]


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


def python_control_discrete_loop(D: LoopRealization) -> control.NonlinearIOSystem:
    """The discretized loop (:meth:`LoopRealization.discretize`) as a discrete-time
    ``control.nlsys``: inputs [r, d, n], state x, output y = Cy x, update

        s = Cs x + n,  u = Cu x + Dur r + Dus s,  v = sat(u),
        x+ = A x + Bv v + Br r + Bd d + Bs s

    (nite's kernel, Eq. (1) saturation inside). A Hall sensor is not modelled here.
    """
    if D.dt is None:
        raise ValueError("python_control_discrete_loop takes a discretized realization "
                         "(LoopRealization.discretize(dt))")
    if D.sensor is not None:
        raise ValueError("python_control_discrete_loop models an additive sensor only")
    ny, nv = D.ny, D.nv
    reads = bool(np.any(D.Cs != 0))

    def update(t, x, w, params):
        r, d, n = w[:ny], w[ny:ny + nv], w[ny + nv:]
        s = D.Cs @ x + n if reads else n
        v = np.clip(D.Cu @ x + D.Dur @ r + D.Dus @ s, D.alpha, D.beta)
        return D.A @ x + D.Bv @ v + D.Br @ r + D.Bd @ d + D.Bs @ s

    def output(t, x, w, params):
        return D.Cy @ x

    names = ([f"r{i}" for i in range(ny)] + [f"d{i}" for i in range(nv)]
             + [f"n{i}" for i in range(ny)])
    return control.nlsys(update, output, states=D.nx, inputs=names,
                         outputs=[f"y{i}" for i in range(ny)], dt=D.dt, name="nite_loop")


def python_control_discrete_response(D: LoopRealization, nsteps: int, r, d, n, x0=None):
    """y[ny, nsteps] of :func:`python_control_discrete_loop` for input arrays
    r[ny, nsteps], d[nv, nsteps], n[ny, nsteps] (one value per step, held)."""
    sys_ = python_control_discrete_loop(D)
    T = np.arange(nsteps) * D.dt
    U = np.vstack([np.atleast_2d(r), np.atleast_2d(d), np.atleast_2d(n)])
    X0 = np.zeros(D.nx) if x0 is None else np.asarray(x0, float)
    resp = control.input_output_response(sys_, T, U, X0)
    return np.atleast_2d(resp.outputs)
