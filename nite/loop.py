"""The SISO DOB loop of Fig. 1: plant P, nominal model Pn, outer controller C, Q-filter Q.

    u = C (r - y~) - W y~ + Q v,   W = Q / Pn,   v = sat_alpha^beta(u),   y = P (v + d),
    y~ = y + n.

:class:`DOBLoop` checks the loop is one the paper's analysis covers, derives the exact dc
gains (subscript 0) and high-frequency gains (subscript inf) used by Theorem 1, the
sector-form H(s) of Eq. (6), and the state-space realizations the simulator runs.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import cached_property

import control
import numpy as np

from .errors import LoopError, NiteWarning
from .expr import as_tf
from .gains import dc_gain, hf_gain, origin_poles, relative_degree
from .realization import HallSensor, LoopRealization

__all__ = ["DOBLoop"]


def _ss(sys, name, inputs, outputs, dt=None):
    """A named state-space block for python-control's interconnect."""
    sys = control.ss(sys) if dt is None else sys
    return control.ss(sys.A, sys.B, sys.C, sys.D, dt if dt is not None else 0,
                      inputs=inputs, outputs=outputs, name=name)


def _sum(inputs, output, name):
    return control.summing_junction(inputs=inputs, output=output, name=name)


@dataclass(frozen=True, eq=False)
class DOBLoop:
    """A disturbance-observer loop with a saturating actuator (Fig. 1).

    Parameters
    ----------
    P, Pn, C, Q : str, float or control.TransferFunction
        Plant, nominal plant, outer-loop controller and Q-filter. Strings are parsed safely
        (``"2/(s*(s+3))"``). Q must have unit dc gain and a relative degree at least that of
        Pn, so that W = Q/Pn is proper (Section 1).
    alpha, beta : float
        Saturation limits, alpha < beta (Eq. 1).
    name : str
        A label for reports.
    """

    P: object
    Pn: object
    C: object
    Q: object
    alpha: float
    beta: float
    name: str = "loop"

    def __post_init__(self):
        for key, label in (("P", "plant P"), ("Pn", "nominal plant Pn"),
                           ("C", "controller C"), ("Q", "Q-filter Q")):
            object.__setattr__(self, key, as_tf(getattr(self, key), label))
        for key in ("alpha", "beta"):
            value = getattr(self, key)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise LoopError(f"limit {key} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise LoopError(f"limit {key} must be finite, got {value!r}")
            object.__setattr__(self, key, value)
        if not self.alpha < self.beta:
            raise LoopError(
                f"saturation limits need alpha < beta, got alpha={self.alpha:g}, "
                f"beta={self.beta:g}: swap them or widen the range"
            )
        rp, rpn, rq = relative_degree(self.P), relative_degree(self.Pn), relative_degree(self.Q)
        if rp < 1:
            raise LoopError(f"the plant P must be strictly proper (relative degree {rp}); "
                            "otherwise the loop has an algebraic loop through the sensor")
        if rpn < 1:
            raise LoopError(f"the nominal plant Pn must be strictly proper (relative degree {rpn})")
        if relative_degree(self.C) < 0:
            raise LoopError(f"the controller C is improper (relative degree "
                            f"{relative_degree(self.C)}): add poles or remove zeros")
        q0 = dc_gain(self.Q)
        if not (math.isfinite(q0) and abs(q0 - 1.0) <= 1e-9):
            raise LoopError(
                f"Q must have unit dc gain (a0 = c0 in Section 1), but Q(0) = {q0:g}: "
                "scale its numerator so that Q(0) = 1"
            )
        if rq < rpn:
            raise LoopError(
                f"W = Q/Pn is improper: Q needs relative degree >= {rpn} (that of Pn), "
                f"but has {rq}; add {rpn - rq} pole(s) to Q, e.g. 1/(tau*s+1)**{rpn}"
            )
        if rp != rpn:
            warnings.warn(
                f"Pn has relative degree {rpn} but P has {rp}: the paper chooses Pn with the "
                "relative degree of P (Section 2)", NiteWarning, stacklevel=3,
            )

    # ---- transfer functions and gains ---------------------------------------------------
    @cached_property
    def W(self) -> control.TransferFunction:
        """W(s) = Q(s) / Pn(s) (Fig. 5), with common factors cancelled."""
        W = self.Q / self.Pn
        return control.minreal(W, verbose=False)

    @cached_property
    def P0(self) -> float:
        """dc gain of P (±inf for an integrating plant)."""
        return dc_gain(self.P)

    @cached_property
    def Pn0(self) -> float:
        return dc_gain(self.Pn)

    @cached_property
    def C0(self) -> float:
        """dc gain of C (inf with integral action: design guideline 1)."""
        return dc_gain(self.C)

    @cached_property
    def W0(self) -> float:
        return dc_gain(self.W)

    @cached_property
    def C_inf(self) -> float:
        """High-frequency gain of C (its direct feedthrough)."""
        return hf_gain(self.C, "C")

    @cached_property
    def W_inf(self) -> float:
        """High-frequency gain of W = Q/Pn (0 when W is strictly proper: guideline 2)."""
        return hf_gain(self.W, "W = Q/Pn")

    @property
    def noise_gain(self) -> float:
        """C_inf + W_inf: the direct feedthrough from the noise n to u (Eq. 4)."""
        return self.C_inf + self.W_inf

    def kappa(self, sigma):
        """kappa = (C_inf + W_inf) * sigma_n (Eq. 4, after Eq. 5)."""
        return self.noise_gain * np.asarray(sigma, dtype=float)

    @property
    def integrating_plant(self) -> bool:
        """P has a pole at the origin (Corollary 1 applies)."""
        return origin_poles(self.P) > 0

    @cached_property
    def loop_gain(self) -> control.TransferFunction:
        """L(s) = C P + W P - Q, so that H = L / (1 + L)."""
        return control.minreal((self.C + self.W) * self.P - self.Q, verbose=False)

    @cached_property
    def H(self) -> control.StateSpace:
        """Sector form of Fig. 8, Eq. (6): H = (CP + WP - Q) / (1 + CP + WP - Q), minimal."""
        H = control.minreal(control.feedback(self.loop_gain, 1), verbose=False)
        return control.ss(H)

    # ---- realizations ------------------------------------------------------------------
    def realization(self) -> LoopRealization:
        """Continuous realization of Fig. 1, inputs [v, r, d, n], outputs [u, y].

        Built with python-control's interconnect from the blocks P, C, W, Q; the plant
        output stays inside the linear part, the noise enters as an input (``Cs = 0``).
        """
        blocks = [
            _ss(self.P, "P", "vp", "y"),
            _ss(self.C, "C", "e", "uc"),
            _ss(self.W, "W", "ym", "z1"),
            _ss(self.Q, "Q", "v", "z2"),
            _sum(["v", "d"], "vp", "plant_in"),
            _sum(["y", "n"], "ym", "sensor"),
            _sum(["r", "-ym"], "e", "error"),
            _sum(["uc", "-z1", "z2"], "u", "control"),
        ]
        sys = control.interconnect(blocks, inplist=["v", "r", "d", "n"], outlist=["u", "y"],
                                   check_unused=False)
        return self._to_realization(sys, sensor_reads_state=False, dt=None, sensor=None)

    def sampled(self, fs: float, sensor: HallSensor | None = None) -> LoopRealization:
        """Sampled-data realization: plant by zero-order hold, controller by Tustin at ``fs``.

        This is how the BLDC testbed runs the controller (Tustin at 30 kHz, Section 5).
        The Tustin Q-filter has a direct feedthrough, so, as a DSP implementation must,
        the DOB is fed the previous step's saturated control v_{k-1} (one-sample delay).
        The sensor reads the plant output; with a :class:`HallSensor` it quantizes it.
        """
        if not (np.isfinite(fs) and fs > 0):
            raise LoopError(f"sample rate fs must be positive and finite, got {fs!r}")
        dt = 1.0 / float(fs)
        Pd = control.c2d(control.ss(self.P), dt, method="zoh")
        Cd = control.c2d(control.ss(self.C), dt, method="tustin")
        Wd = control.c2d(control.ss(self.W), dt, method="tustin")
        Qd = control.c2d(control.ss(self.Q), dt, method="tustin")
        delay = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt)
        blocks = [
            _ss(Pd, "P", "vp", "y", dt),
            _ss(Cd, "C", "e", "uc", dt),
            _ss(Wd, "W", "s", "z1", dt),
            _ss(Qd, "Q", "vlast", "z2", dt),
            _ss(delay, "delay", "v", "vlast", dt),
            _sum(["v", "d"], "vp", "plant_in"),
            _sum(["r", "-s"], "e", "error"),
            _sum(["uc", "-z1", "z2"], "u", "control"),
        ]
        sys = control.interconnect(blocks, inplist=["v", "r", "d", "s"], outlist=["u", "y"],
                                   check_unused=False)
        return self._to_realization(sys, sensor_reads_state=True, dt=dt, sensor=sensor)

    def _to_realization(self, sys, sensor_reads_state, dt, sensor) -> LoopRealization:
        A, B, Cm, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
        if abs(D[0, 0]) > 1e-12:
            raise LoopError("u depends directly on v (algebraic loop): Q must be strictly proper")
        if np.any(np.abs(D[1]) > 1e-12):
            raise LoopError("the plant output has a direct feedthrough: P must be strictly proper")
        Cy = Cm[1:2]
        return LoopRealization(
            A=A, Bv=B[:, 0:1], Br=B[:, 1:2], Bd=B[:, 2:3], Bs=B[:, 3:4],
            Cu=Cm[0:1], Dur=D[0:1, 1:2], Dus=D[0:1, 3:4], Cy=Cy,
            Cs=Cy if sensor_reads_state else np.zeros_like(Cy),
            alpha=[self.alpha], beta=[self.beta], dt=dt, sensor=sensor,
            names={"loop": self.name},
        )

    def describe(self) -> dict:
        """The loop's derived quantities, as plain numbers (for reports and the CLI)."""
        return {
            "name": self.name,
            "alpha": self.alpha, "beta": self.beta,
            "P0": self.P0, "Pn0": self.Pn0, "C0": self.C0, "W0": self.W0,
            "C_inf": self.C_inf, "W_inf": self.W_inf, "noise_gain": self.noise_gain,
        }
