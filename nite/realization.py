"""The generic loop realization the simulator runs: any DOB loop, SISO or MIMO.

Every loop of the paper, once its linear part is discretized, has the form

    y_k     = Cy x_k                                   plant output (no feedthrough)
    s_k     = sensor(Cs x_k) + n_k                      what the controller receives
    u_k     = Cu x_k + Dur r_k + Dus s_k                control before the actuator
    v_k     = sat_alpha^beta(u_k)  (or h(u_k; kappa) for the averaged Fig. 5)
    x_{k+1} = A x_k + Bv v_k + Br r_k + Bd d_k + Bs s_k

For a continuous controller the plant output stays inside the linear part (``Cs = 0`` and
``s_k = n_k``, the noise alone, held over the step), so the only approximation is the hold of
v over one step.  For a sampled controller (the BLDC testbed) ``Cs = Cy`` and the sensor may
quantize.  ``u`` has no feedthrough from ``v``: the DOB's Q is strictly proper (Section 1),
so there is no algebraic loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import LoopError, SimulationError

__all__ = ["LoopRealization", "HallSensor"]


@dataclass(frozen=True)
class HallSensor:
    """Speed from counting timer ticks between Hall edges (digest, Eq. 16 reading).

    The sensor keeps the rotor angle in units of Hall edges; at each edge it reports
    ``60 / (edges_per_rev * N * tick)`` rpm, N being the ticks counted since the previous
    edge, and holds that value until the next edge. With 4 pole pairs and 3 sensors there
    are 24 edges per revolution; with one tick per simulation step at 30 kHz this gives
    about ±27 rpm steps around 2000 rpm.
    """

    edges_per_rev: int = 24

    def __post_init__(self):
        if self.edges_per_rev < 1:
            raise LoopError("HallSensor.edges_per_rev must be a positive integer")


@dataclass(frozen=True)
class LoopRealization:
    """Matrices of the loop in the form above; continuous (``dt is None``) or discrete."""

    A: np.ndarray
    Bv: np.ndarray
    Br: np.ndarray
    Bd: np.ndarray
    Bs: np.ndarray
    Cu: np.ndarray
    Dur: np.ndarray
    Dus: np.ndarray
    Cy: np.ndarray
    Cs: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    dt: float | None = None
    sensor: HallSensor | None = None
    names: dict = field(default_factory=dict)

    def __post_init__(self):
        for key in ("A", "Bv", "Br", "Bd", "Bs", "Cu", "Dur", "Dus", "Cy", "Cs", "alpha", "beta"):
            arr = np.array(getattr(self, key), dtype=float, ndmin=1)
            if key in ("alpha", "beta"):
                arr = arr.ravel()
            else:
                arr = np.atleast_2d(arr)
            if not np.all(np.isfinite(arr)):
                raise LoopError(f"realization matrix {key} has a non-finite entry")
            object.__setattr__(self, key, arr)
        nx = self.A.shape[0]
        nv, ny = self.nv, self.ny
        shapes = {
            "A": (nx, nx), "Bv": (nx, nv), "Br": (nx, ny), "Bd": (nx, nv), "Bs": (nx, ny),
            "Cu": (nv, nx), "Dur": (nv, ny), "Dus": (nv, ny), "Cy": (ny, nx), "Cs": (ny, nx),
        }
        for key, shape in shapes.items():
            if getattr(self, key).shape != shape:
                raise LoopError(f"realization matrix {key} has shape {getattr(self, key).shape}, "
                                f"expected {shape}")
        if self.alpha.shape != (nv,) or self.beta.shape != (nv,):
            raise LoopError(f"limits must have one entry per actuator ({nv})")
        if np.any(self.alpha >= self.beta):
            raise LoopError(f"each lower limit must be below its upper limit: alpha={self.alpha}, "
                            f"beta={self.beta}")

    @property
    def nx(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def nv(self) -> int:
        """Number of actuators (saturations)."""
        return self.Cu.shape[0]

    @property
    def ny(self) -> int:
        """Number of measured outputs."""
        return self.Cy.shape[0]

    @property
    def noise_gain(self) -> np.ndarray:
        """|d u / d n|: the direct feedthrough of each noise into each control, -Dus.

        For a SISO loop this is C_inf + W_inf, so kappa = noise_gain * sigma (Eq. 4).
        """
        return -self.Dus

    def kappa(self, sigma) -> np.ndarray:
        """kappa per actuator for independent noises of std ``sigma`` (one per output).

        u_c receives -sum_j Dus[c, j] n_j, whose std is sqrt(sum_j Dus[c, j]^2 sigma_j^2).

        Parameters
        ----------
        sigma : float or array_like
            The noise's standard deviation, per measured output (broadcast).

        Returns
        -------
        numpy.ndarray
            kappa, per actuator.
        """
        sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (self.ny,))
        return np.sqrt((self.Dus**2) @ (sigma**2))

    def discretize(self, dt: float) -> LoopRealization:
        """Zero-order-hold discretization of the continuous linear part (matrix exponential).

        v, r, d and n are held over each step, so the update is exact for them.

        Parameters
        ----------
        dt : float
            The step (s).

        Returns
        -------
        LoopRealization
            The discrete realization (cached per step); this one when it is already sampled at
            ``dt``.

        Raises
        ------
        SimulationError
            ``dt`` is not a positive finite step, or differs from a sampled loop's own.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise SimulationError(f"dt must be a positive finite step in seconds, got {dt!r}")
        if self.dt is not None:
            if not np.isclose(dt, self.dt, rtol=1e-9, atol=0):
                raise SimulationError(
                    f"this loop is sampled at dt={self.dt:g} s (its controller is discrete); "
                    f"simulate it with dt={self.dt:g} or leave dt unset"
                )
            return self
        cache = self.__dict__.setdefault("_zoh", {})
        if float(dt) not in cache:
            # exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]], in 60 digits and rounded once:
            # the same bits on every CPU (scipy's expm goes through OpenBLAS, whose kernels
            # move entries by an ulp from one CPU to the next). Once per step size.
            from ._exact import zoh

            B = np.hstack([self.Bv, self.Br, self.Bd, self.Bs])
            cache[float(dt)] = zoh(self.A, B, dt)
        Ad, Bd = cache[float(dt)]
        nv, ny = self.nv, self.ny
        cuts = np.cumsum([nv, ny, nv])
        Bv, Br, Bdd, Bs = np.split(Bd, cuts, axis=1)
        return replace(self, A=Ad, Bv=Bv, Br=Br, Bd=Bdd, Bs=Bs, dt=float(dt))

    def linear_steady_state(self, r, d, track: bool = False):
        """The noise-free steady state with every actuator in its linear region (v = u).

        Solves for (x, v) in  x = A x + Bv v + Br r + Bd d + Bs Cs x  (discrete; 0 = ... for a
        continuous realization) and  v = Cu x + Dur r + Dus Cs x  by least squares, exactly
        (:func:`nite._exact.solve`; minimum norm where integrators leave directions free);
        with ``track`` also  Cy x = r.

        Parameters
        ----------
        r : float or array_like
            Constant reference, per measured output.
        d : float or array_like
            Constant disturbance, per actuator.
        track : bool
            Also require y = r.

        Returns
        -------
        x : numpy.ndarray
            The state.
        v : numpy.ndarray
            The control, per actuator.

        Raises
        ------
        LoopError
            The loop has no such equilibrium.
        """
        nx, nv, ny = self.nx, self.nv, self.ny
        r = np.broadcast_to(np.asarray(r, float), (ny,))
        d = np.broadcast_to(np.asarray(d, float), (nv,))
        Ax = self.A + self.Bs @ self.Cs - (np.eye(nx) if self.dt is not None else 0.0)
        rows = [[Ax, self.Bv], [self.Cu + self.Dus @ self.Cs, -np.eye(nv)]]
        rhs = [-(self.Br @ r + self.Bd @ d), -self.Dur @ r]
        if track:
            rows.append([self.Cy, np.zeros((ny, nv))])
            rhs.append(r)
        M, rhs = np.block(rows), np.concatenate(rhs)
        # exactly (the BLDC loop's M has a condition number of 1e12 at 30 kHz: lstsq moved
        # its small components by up to 86 % from one BLAS kernel to another)
        from ._exact import solve

        sol = solve(M, rhs)
        if np.max(np.abs(M @ sol - rhs)) > (1e-6 if track else 1e-8) * max(1.0, np.max(
                np.abs(rhs))):
            raise LoopError("no operating point with y = r for this r and d (the loop cannot "
                            "hold the output at the reference)" if track else
                            "the loop has no noise-free equilibrium for this r and d")
        return sol[:nx], sol[nx:]

    def equilibrium(self, r, d, dt: float | None = None) -> np.ndarray:
        """The noise-free operating point with y = r and the actuator in its linear region
        (:meth:`linear_steady_state` with ``track``).

        Parameters
        ----------
        r : float or array_like
            Constant reference, per measured output.
        d : float or array_like
            Constant disturbance, per actuator.
        dt : float, optional
            The step of the discretization the state is for (a continuous realization).

        Returns
        -------
        numpy.ndarray
            The state of the realization discretized at ``dt`` (or of this one, if already
            discrete), ready as ``simulate(..., x0=...)``.

        Raises
        ------
        LoopError
            No such operating point, or it needs a control outside the limits.
        """
        R = self if self.dt is not None or dt is None else self.discretize(dt)
        x, v = R.linear_steady_state(r, d, track=True)
        slack = 1e-6 * np.maximum(1.0, self.beta - self.alpha)
        if np.any(v < self.alpha - slack) or np.any(v > self.beta + slack):
            raise LoopError(f"the operating point needs v = {np.round(v, 6).tolist()} outside "
                            f"the limits {self.alpha.tolist()} .. {self.beta.tolist()}")
        return x

    def fastest_pole(self) -> float:
        """|lambda|_max of the continuous A (rad/s), for the dt check; discrete: log-mapped.

        Returns
        -------
        float
            The largest |lambda| in rad/s (0 without states).
        """
        eig = np.linalg.eigvals(self.A)
        if self.dt is None:
            return float(np.max(np.abs(eig))) if eig.size else 0.0
        with np.errstate(divide="ignore"):
            return float(np.max(np.abs(np.log(eig[eig != 0])))) / self.dt if eig.size else 0.0
