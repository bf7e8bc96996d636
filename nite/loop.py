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
from functools import cached_property

import numpy as np

from .errors import LoopError, NiteError, NiteTypeError, NiteWarning
from .expr import Rational, as_rational
from .gains import dc_gain, hf_gain, origin_poles, relative_degree
from .validate import number, show

__all__ = ["DOBLoop"]

#: the largest |alpha| or |beta| accepted: h(u) of Eq. 4 sums terms of the size of the limits,
#: so its rounding error grows as |limit| x 2.2e-16, which at 1e9 is still 1e-7 of a unit of u
MAX_LIMIT = 1e9

# (paper's name, engineer's name, label in messages)
_BLOCKS = (("P", "plant", "plant P"), ("Pn", "nominal", "nominal plant Pn"),
           ("C", "controller", "controller C"), ("Q", "filter", "Q-filter Q"))


def _ss(sys, name, inputs, outputs, dt=None):
    """A named state-space block for python-control's interconnect."""
    import control

    sys = control.ss(sys) if dt is None else sys
    return control.ss(sys.A, sys.B, sys.C, sys.D, dt if dt is not None else 0,
                      inputs=inputs, outputs=outputs, name=name)


def _c2d(sys, dt, method):
    """``control.c2d`` for "zoh" and "tustin", computed by :mod:`nite._exact`: the same bits
    on every CPU (scipy's expm and solve run on OpenBLAS kernels chosen per CPU)."""
    import control

    from ._exact import tustin, zoh

    sys = control.ss(sys)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    if method == "zoh":
        (Ad, Bd), Cd, Dd = zoh(A, B, dt), C, D
    else:
        Ad, Bd, Cd, Dd = tustin(A, B, C, D, dt)
    return control.ss(Ad, Bd, Cd, Dd, dt)


def _sum(inputs, output, name):
    import control

    return control.summing_junction(inputs=inputs, output=output, name=name)


def _pick(paper_value, engineer_value, paper_name, engineer_name):
    if paper_value is not None and engineer_value is not None:
        raise LoopError(f"give {paper_name} or {engineer_name}, not both (they are the same "
                        "block)")
    value = engineer_value if engineer_value is not None else paper_value
    if value is None:
        raise LoopError(f"missing {engineer_name} (the paper's {paper_name}): "
                        f"pass {engineer_name}=... e.g. '2/(s*(s+3))'")
    return value


class DOBLoop:
    """A disturbance-observer loop with a saturating actuator (Fig. 1).

    Parameters
    ----------
    plant, nominal, controller, filter : str, number, Rational, or python-control system
        Plant P, nominal plant Pn, outer-loop controller C and Q-filter Q, each a SISO
        continuous transfer function: an expression in s (parsed safely, ``"2/(s*(s+3))"``),
        a real number (numpy scalars too), or a python-control ``TransferFunction`` /
        ``StateSpace``. Q must have unit dc gain and a relative degree at least that of Pn,
        so that W = Q/Pn is proper (Section 1).
    limits : (float, float)
        Saturation limits (alpha, beta), alpha < beta (Eq. 1).
    P, Pn, C, Q, alpha, beta : optional
        The paper's names for the same arguments (the positional order is
        ``DOBLoop(P, Pn, C, Q, alpha, beta)``); give each block under one name only.
    name : str
        A label for reports.

    Raises
    ------
    LoopError
        A block or the limits cannot make the paper's loop (improper, zero, Q(0) != 1, ...).
    ExpressionError
        An expression does not parse.
    NiteTypeError
        An argument is of the wrong type.

    Notes
    -----
    ``loop.P`` (etc.) are python-control ``TransferFunction`` objects, built on first use;
    ``loop.blocks`` holds the same functions as numpy :class:`~nite.expr.Rational`, which is
    all that Theorem 1, the continuous simulation and the LMI test need (no python-control
    import).

    Examples
    --------
    The running example, Eq. (3), in the engineer's words; W = Q/Pn is biproper, so the
    noise reaches the saturation with gain C_inf + W_inf (kappa, Eq. 4):

    >>> from nite import DOBLoop
    >>> loop = DOBLoop(plant="2/(s*(s+3))", nominal="1/(s*(s+4))", controller="4",
    ...                filter="1/(0.1*s+1)**2", limits=(-1, 1), name="Eq. 3")
    >>> loop.text()["W"]
    '(s^2 + 4 s) / (0.01 s^2 + 0.2 s + 1)'
    >>> loop.C_inf, loop.W_inf, round(float(loop.kappa(0.04)), 6)
    (4.0, 100.0, 4.16)
    """

    def __init__(self, P=None, Pn=None, C=None, Q=None, alpha=None, beta=None,
                 name: str = "loop", *, plant=None, nominal=None, controller=None,
                 filter=None, limits=None):  # noqa: A002 - the CLI's and engineer's word
        given = {"plant": plant, "nominal": nominal, "controller": controller, "filter": filter}
        paper_args = {"P": P, "Pn": Pn, "C": C, "Q": Q}
        blocks = {}
        for key, eng, label in _BLOCKS:
            value = _pick(paper_args[key], given[eng], key, eng)
            blocks[key] = as_rational(value, label)
        if limits is not None:
            if alpha is not None or beta is not None:
                raise LoopError("give limits=(alpha, beta) or alpha and beta, not both")
            if isinstance(limits, (str, bytes)) or not hasattr(limits, "__len__") \
                    or len(limits) != 2:
                raise NiteTypeError(f"limits must be a pair (alpha, beta), got {show(limits)}")
            alpha, beta = limits
        if alpha is None or beta is None:
            raise LoopError("missing saturation limits: pass limits=(alpha, beta), "
                            "e.g. limits=(-1, 1)")
        lims = []
        for key, value in (("alpha", alpha), ("beta", beta)):
            try:
                lims.append(number(f"limit {key}", value))
            except NiteTypeError:
                raise
            except NiteError as exc:
                raise LoopError(str(exc)) from None
            if abs(lims[-1]) > MAX_LIMIT:
                raise LoopError(
                    f"limit {key} = {lims[-1]:g} is beyond ±{MAX_LIMIT:g}: so far out, the "
                    "averaged saturation h (Eq. 4) loses the NITE to rounding; express the "
                    "actuator in larger units so that its limits are smaller numbers")
        if not isinstance(name, str):
            raise NiteTypeError(f"name must be a string, got {show(name)}")
        object.__setattr__(self, "blocks", blocks)
        object.__setattr__(self, "alpha", lims[0])
        object.__setattr__(self, "beta", lims[1])
        object.__setattr__(self, "name", name)
        self._check()

    def __setattr__(self, key, value):
        raise AttributeError(f"DOBLoop is immutable: build a new one instead of setting {key}")

    def __repr__(self):
        b = self.blocks
        return (f"DOBLoop(plant={b['P'].text()!r}, nominal={b['Pn'].text()!r}, "
                f"controller={b['C'].text()!r}, filter={b['Q'].text()!r}, "
                f"limits=({self.alpha:g}, {self.beta:g}), name={self.name!r})")

    def _check(self):
        b = self.blocks
        if not self.alpha < self.beta:
            raise LoopError(
                f"saturation limits need alpha < beta, got alpha={self.alpha:g}, "
                f"beta={self.beta:g}: swap them or widen the range"
            )
        if b["P"].is_zero:
            raise LoopError("the plant P is identically zero (after cancellation): the input "
                            "cannot move the output; check the expression")
        if b["Pn"].is_zero:
            raise LoopError("the nominal plant Pn is identically zero: W = Q/Pn is undefined; "
                            "give the model of the plant")
        rp, rpn, rq = relative_degree(b["P"]), relative_degree(b["Pn"]), relative_degree(b["Q"])
        if rp < 1:
            raise LoopError(f"the plant P must be strictly proper (relative degree {rp}); "
                            "otherwise the loop has an algebraic loop through the sensor")
        if rpn < 1:
            raise LoopError(f"the nominal plant Pn must be strictly proper (relative degree {rpn})")
        if relative_degree(b["C"]) < 0:
            raise LoopError(f"the controller C is improper (relative degree "
                            f"{relative_degree(b['C'])}): add poles or remove zeros")
        q0 = dc_gain(b["Q"])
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

    # ---- the blocks as python-control objects (built on first use) --------------------
    @cached_property
    def P(self):
        """The plant P(s), a python-control TransferFunction."""
        return self.blocks["P"].tf()

    @cached_property
    def Pn(self):
        """The nominal plant Pn(s), a python-control TransferFunction."""
        return self.blocks["Pn"].tf()

    @cached_property
    def C(self):
        """The outer controller C(s), a python-control TransferFunction."""
        return self.blocks["C"].tf()

    @cached_property
    def Q(self):
        """The Q-filter Q(s), a python-control TransferFunction."""
        return self.blocks["Q"].tf()

    # engineer's names for the same objects
    plant = property(lambda self: self.P, doc="Alias of :attr:`P`.")
    nominal = property(lambda self: self.Pn, doc="Alias of :attr:`Pn`.")
    controller = property(lambda self: self.C, doc="Alias of :attr:`C`.")
    filter = property(lambda self: self.Q, doc="Alias of :attr:`Q`.")
    limits = property(lambda self: (self.alpha, self.beta), doc="(alpha, beta).")

    def text(self) -> dict:
        """P, Pn, C, Q and W = Q/Pn as readable strings in s (for reports).

        Returns
        -------
        dict
            ``{"P": ..., "Pn": ..., "C": ..., "Q": ..., "W": ...}``.
        """
        out = {k: v.text() for k, v in self.blocks.items()}
        out["W"] = self.W_rational.text()
        return out

    # ---- transfer functions and gains ---------------------------------------------------
    @cached_property
    def W_rational(self) -> Rational:
        """W(s) = Q(s) / Pn(s) as numpy polynomials, common factors NOT cancelled."""
        return self.blocks["Q"] / self.blocks["Pn"]

    @cached_property
    def W(self):
        """W(s) = Q(s) / Pn(s) (Fig. 5), with common factors cancelled exactly (a python-control
        TransferFunction)."""
        return self.W_rational.cancel().tf()

    @cached_property
    def P0(self) -> float:
        """dc gain of P (±inf for an integrating plant)."""
        return dc_gain(self.blocks["P"])

    @cached_property
    def Pn0(self) -> float:
        return dc_gain(self.blocks["Pn"])

    @cached_property
    def C0(self) -> float:
        """dc gain of C (inf with integral action: design guideline 1)."""
        return dc_gain(self.blocks["C"])

    @cached_property
    def W0(self) -> float:
        return dc_gain(self.W_rational)

    @cached_property
    def C_inf(self) -> float:
        """High-frequency gain of C (its direct feedthrough)."""
        return hf_gain(self.blocks["C"], "C")

    @cached_property
    def W_inf(self) -> float:
        """High-frequency gain of W = Q/Pn (0 when W is strictly proper: guideline 2)."""
        return hf_gain(self.W_rational, "W = Q/Pn")

    @property
    def noise_gain(self) -> float:
        """C_inf + W_inf: the direct feedthrough from the noise n to u (Eq. 4)."""
        return self.C_inf + self.W_inf

    def kappa(self, sigma):
        """kappa = (C_inf + W_inf) * sigma_n (Eq. 4, after Eq. 5).

        Parameters
        ----------
        sigma : float or array_like
            The measurement noise's standard deviation sigma_n.

        Returns
        -------
        numpy.ndarray
            kappa, the std of the noise at the saturation's input.
        """
        return self.noise_gain * np.asarray(sigma, dtype=float)

    @property
    def integrating_plant(self) -> bool:
        """P has a pole at the origin (Corollary 1 applies)."""
        return origin_poles(self.blocks["P"]) > 0

    @cached_property
    def loop_gain_rational(self) -> Rational:
        """L(s) = C P + W P - Q as a :class:`Rational`, common factors cancelled exactly."""
        b = self.blocks
        return ((b["C"] + self.W_rational.cancel()) * b["P"] - b["Q"]).cancel()

    @cached_property
    def loop_gain(self):
        """L(s) = C P + W P - Q, so that H = L / (1 + L) (a python-control TransferFunction)."""
        return self.loop_gain_rational.tf()

    @cached_property
    def H(self):
        """Sector form of Fig. 8, Eq. (6): H = (CP + WP - Q) / (1 + CP + WP - Q), minimal.

        Common factors are cancelled exactly, on the exact coefficients the expression parser
        keeps (:meth:`nite.expr.Rational.cancel`), not by comparing numeric roots with a
        tolerance: the triple pole of (0.1s+1)^3 in Eq. 3's Q3 variant cancels whatever the
        CPU, where python-control's ``minreal`` kept or dropped it by the last bit.
        """
        import control

        return control.ss(*self.H_rational.ss())

    @cached_property
    def H_rational(self) -> Rational:
        """H(s) of Eq. (6) as a :class:`Rational`, common factors cancelled exactly:
        :attr:`H` is its realization ``H_rational.ss()``, what the LMI test solves on.

        Returns
        -------
        Rational
            L / (1 + L), L = C P + W P - Q.
        """
        L = self.loop_gain_rational
        return (L / (1 + L)).cancel()

    # ---- realizations ------------------------------------------------------------------
    def realization(self):
        """Continuous realization of Fig. 1, inputs [v, r, d, n], outputs [u, y].

        Composed from the blocks P, C, W, Q (exactly, without python-control); the plant
        output stays inside the linear part, the noise enters as an input (``Cs = 0``).
        Computed once: every call returns the same (frozen) :class:`LoopRealization`.

        Returns
        -------
        LoopRealization
            The continuous realization with additive noise.
        """
        cached = self.__dict__.get("_realization")
        if cached is None:
            cached = self._build_realization()
            self.__dict__["_realization"] = cached
        return cached

    def _build_realization(self):
        """Fig. 1 composed from the blocks' :meth:`Rational.ss`, states [P, C, W, Q]:

            vp = v + d,  y = Cp xp,  ym = y + n,  e = r - ym,
            u = (Cc xc + Dc e) - (Cw xw + Dw ym) + (Cq xq + Dq v).

        Each entry is one product or sum of the blocks' coefficients. The same diagram
        through ``control.interconnect`` (the tests' reference) is linearized by forward
        differences, ``(f(eps e_i) - f(0)) / eps``, which leaves some entries an ulp off
        (Eq. 3's Q3 variant and Eq. 17); building it here also spares every simulation the
        import of python-control and scipy.signal.
        """
        (Ap, Bp, Cp, _), (Ac, Bc, Cc, Dc), (Aw, Bw, Cw, Dw), (Aq, Bq, Cq, Dq) = (
            b.ss() for b in (self.blocks["P"], self.blocks["C"], self.W_rational.cancel(),
                             self.blocks["Q"]))
        o = np.cumsum([0, len(Ap), len(Ac), len(Aw), len(Aq)])
        p, c, w, q = (slice(o[i], o[i + 1]) for i in range(4))
        A, B, Cm, D = np.zeros((o[4], o[4])), np.zeros((o[4], 4)), np.zeros((2, o[4])), \
            np.zeros((2, 4))                            # inputs [v, r, d, n], outputs [u, y]
        A[p, p], A[c, p], A[c, c] = Ap, -Bc * Cp, Ac
        A[w, p], A[w, w], A[q, q] = Bw * Cp, Aw, Aq
        B[p, 0] = B[p, 2] = Bp[:, 0]
        B[c, 1], B[c, 3], B[w, 3], B[q, 0] = Bc[:, 0], -Bc[:, 0], Bw[:, 0], Bq[:, 0]
        Cm[0, p] = -Dc[0, 0] * Cp[0] - Dw[0, 0] * Cp[0]
        Cm[0, c], Cm[0, w], Cm[0, q], Cm[1, p] = Cc[0], -Cw[0], Cq[0], Cp[0]
        D[0] = Dq[0, 0], Dc[0, 0], 0.0, -Dc[0, 0] - Dw[0, 0]
        # + 0.0: a product's -0.0 is 0.0, as in the interconnect's differences
        return self._to_realization(A + 0.0, B + 0.0, Cm + 0.0, D + 0.0,
                                    sensor_reads_state=False, dt=None, sensor=None)

    def sampled(self, fs: float, sensor=None):
        """Sampled-data realization: plant by zero-order hold, controller by Tustin at ``fs``.

        This is how the BLDC testbed runs the controller (Tustin at 30 kHz, Section 5).
        The Tustin Q-filter has a direct feedthrough, so, as a DSP implementation must,
        the DOB is fed the previous step's saturated control v_{k-1} (one-sample delay).
        The sensor reads the plant output; with a :class:`HallSensor` it quantizes it.

        Parameters
        ----------
        fs : float
            The controller's sample rate (Hz).
        sensor : HallSensor, optional
            The speed measurement; None for an ideal one plus additive noise.

        Returns
        -------
        LoopRealization
            The discrete realization, ``dt = 1/fs``.

        Raises
        ------
        NiteError
            ``fs`` is not a positive number.
        """
        import control

        fs = number("sample rate fs", fs, positive=True)
        dt = 1.0 / fs
        Pd = _c2d(self.P, dt, "zoh")
        Cd = _c2d(self.C, dt, "tustin")
        Wd = _c2d(self.W, dt, "tustin")
        Qd = _c2d(self.Q, dt, "tustin")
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
        return self._to_realization(sys.A, sys.B, sys.C, sys.D, sensor_reads_state=True,
                                    dt=dt, sensor=sensor)

    def _to_realization(self, A, B, Cm, D, sensor_reads_state, dt, sensor):
        from .realization import LoopRealization

        A, B, Cm, D = (np.asarray(m, dtype=float) for m in (A, B, Cm, D))
        if abs(D[0, 0]) > 1e-12:
            raise LoopError("u depends directly on v (algebraic loop): Q must be strictly proper")
        if np.any(np.abs(D[1]) > 1e-12):
            raise LoopError("the plant output has a direct feedthrough: P must be strictly proper")
        Cy = Cm[1:2]
        R = LoopRealization(
            A=A, Bv=B[:, 0:1], Br=B[:, 1:2], Bd=B[:, 2:3], Bs=B[:, 3:4],
            Cu=Cm[0:1], Dur=D[0:1, 1:2], Dus=D[0:1, 3:4], Cy=Cy,
            Cs=Cy if sensor_reads_state else np.zeros_like(Cy),
            alpha=[self.alpha], beta=[self.beta], dt=dt, sensor=sensor,
            names={"loop": self.name},
        )
        for key in ("A", "Bv", "Br", "Bd", "Bs", "Cu", "Dur", "Dus", "Cy", "Cs", "alpha", "beta"):
            getattr(R, key).flags.writeable = False     # shared (cached): nobody may edit it
        return R

    def describe(self) -> dict:
        """The loop's derived quantities, as plain numbers (for reports and the CLI).

        Returns
        -------
        dict
            The name, the limits, P0, Pn0, C0, W0, C_inf, W_inf and C_inf + W_inf.
        """
        return {
            "name": self.name,
            "alpha": self.alpha, "beta": self.beta,
            "P0": self.P0, "Pn0": self.Pn0, "C0": self.C0, "W0": self.W0,
            "C_inf": self.C_inf, "W_inf": self.W_inf, "noise_gain": self.noise_gain,
        }
