"""The paper's parameter sets, one constructor each, citing the equation.

Units: seconds; the BLDC testbed (Eq. 16) uses rpm for the speed and volts for the input.
"""

from __future__ import annotations

import numpy as np

from .errors import LoopError
from .loop import DOBLoop
from .realization import HallSensor, LoopRealization

__all__ = [
    "eq3", "eq3_pi", "eq3_q3", "eq16", "bldc_testbed", "eq17", "mimo_eq18_23",
    "BLDC_REFERENCE_RPM", "BLDC_DISTURBANCES_V", "BLDC_SAMPLE_RATE", "BLDC_D_TIME",
]

# Section 5: reference 2000 rpm, disturbances of 7 V and 8.5 V injected at t = 5 s acting
# as a load (v_ss = +7 V, +8.5 V), i.e. d = -7, -8.5 in Fig. 1's sign convention (digest).
BLDC_REFERENCE_RPM = 2000.0
BLDC_DISTURBANCES_V = (7.0, 8.5)
BLDC_SAMPLE_RATE = 30_000.0
BLDC_D_TIME = 5.0


_HALL_24 = HallSensor(24)


def eq3(C="4", Q="1/(0.1*s+1)**2", name="Eq. 3") -> DOBLoop:
    """Eq. (3): P = 2/(s(s+3)), Pn = 1/(s(s+4)), C = 4, Q = 1/(0.1s+1)^2, limits -1, 1.

    The running example of Sections 2-4 (Figs. 2-10): r = 1 (step at 0), d = 0.4 from 50 s.

    Parameters
    ----------
    C : str
        The outer controller C(s), an expression in ``s``.
    Q : str
        The DOB filter Q(s).
    name : str
        The loop's name in tables and figures.

    Returns
    -------
    DOBLoop
        The loop.
    """
    return DOBLoop(P="2/(s*(s+3))", Pn="1/(s*(s+4))", C=C, Q=Q, alpha=-1.0, beta=1.0, name=name)


def eq3_pi() -> DOBLoop:
    """Design guideline 1 (Fig. 11): Eq. (3) with integral action, C = (4s+1)/s.

    Returns
    -------
    DOBLoop
        The loop.
    """
    return eq3(C="(4*s+1)/s", name="Eq. 3, C = (4s+1)/s")


def eq3_q3() -> DOBLoop:
    """Design guideline 2 (Fig. 12): Eq. (3) with Q = 1/(0.1s+1)^3, so W is strictly proper.

    Returns
    -------
    DOBLoop
        The loop.
    """
    return eq3(Q="1/(0.1*s+1)**3", name="Eq. 3, Q = 1/(0.1s+1)^3")


_BLDC_VARIANTS = {
    # Fig. 13: C = 0.015; Fig. 14: guideline 1, C = 0.012(s+4)/s; Fig. 15: guideline 2,
    # Q = 1/(0.003s+1)^3 (the text also prints 0.0031; we use 0.003 as in Eq. 16).
    "p": ("0.015", "1/(0.003*s+1)**2"),
    "pi": ("0.012*(s+4)/s", "1/(0.003*s+1)**2"),
    "q3": ("0.015", "1/(0.003*s+1)**3"),
}


def eq16(variant: str = "p", plant: str | None = None) -> DOBLoop:
    """Eq. (16), the BLDC testbed: Pn = 22800/(s(0.03s+1)) rpm/V, Q = 1/(0.003s+1)^2,
    C = 0.015, limits 0 V and 12 V.

    ``variant`` is ``"p"`` (Fig. 13), ``"pi"`` (Fig. 14, C = 0.012(s+4)/s) or ``"q3"``
    (Fig. 15, Q = 1/(0.003s+1)^3). The real motor's P is not given in the paper; by default
    P = Pn (the digest's plain reading), or pass another ``plant`` expression.

    Parameters
    ----------
    variant : {"p", "pi", "q3"}
        Which of Figs. 13-15.
    plant : str, optional
        The real motor's P(s); by default P = Pn.

    Returns
    -------
    DOBLoop
        The loop.

    Raises
    ------
    LoopError
        An unknown ``variant``.
    """
    if variant not in _BLDC_VARIANTS:
        raise LoopError(f"unknown BLDC variant {variant!r}: choose one of "
                        f"{', '.join(_BLDC_VARIANTS)}")
    C, Q = _BLDC_VARIANTS[variant]
    Pn = "22800/(s*(0.03*s+1))"
    return DOBLoop(P=plant or Pn, Pn=Pn, C=C, Q=Q, alpha=0.0, beta=12.0,
                   name=f"Eq. 16 ({variant})")


def bldc_testbed(variant: str = "p", plant: str | None = None, fs: float = BLDC_SAMPLE_RATE,
                 sensor: HallSensor | None = _HALL_24) -> LoopRealization:
    """The testbed as run: Eq. (16) with the controller discretized by Tustin at ``fs``
    (30 kHz, TMS320F28335) and speed measured by counting ticks between Hall edges.

    With 4 pole pairs and 3 Hall sensors there are 24 edges per revolution (digest).
    Pass ``sensor=None`` for an ideal speed measurement plus additive noise.

    Parameters
    ----------
    variant : {"p", "pi", "q3"}
        Which of Figs. 13-15.
    plant : str, optional
        The real motor's P(s); by default P = Pn.
    fs : float
        The sampling rate of the controller (Hz).
    sensor : HallSensor or None
        The speed measurement; None for an ideal one plus additive noise.

    Returns
    -------
    LoopRealization
        The sampled loop (a discrete controller around the continuous plant).
    """
    return eq16(variant, plant).sampled(fs, sensor=sensor)


def eq17() -> DOBLoop:
    """Eq. (17), the unstable plant of Section 6: P = (3s+2)/(s(s-1)),
    Pn = (4s+2)/(s(s-1)), C = 8.4, Q = 1/(0.01s+1), limits -2, 2. r = 1, d = 1.5 after 50 s.

    Returns
    -------
    DOBLoop
        The loop.
    """
    return DOBLoop(P="(3*s+2)/(s*(s-1))", Pn="(4*s+2)/(s*(s-1))", C="8.4",
                   Q="1/(0.01*s+1)", alpha=-2.0, beta=2.0, name="Eq. 17")


def mimo_eq18_23(pi: bool = False, a0: float = 1.0, a1: float = 2.0,
                 tau: float = 0.1) -> LoopRealization:
    """The MIMO loop of Section 7, built from its equations.

    Plant (Eqs. 18-19):  y1'' + y1' = sat_{-2}^{2}(u1) + d1,
                         y2'' + 3 y2' - y1' = sat_{-1.5}^{1.5}(u2) + d2.
    Outer loops (Eq. 20): uc1 = 2 (r1 - y~1), uc2 = 4 (r2 - y~2); with ``pi`` (Fig. 23)
    C1 = 2 + 0.5/s and C2 = 4 + 1/s.
    DOBs (Eqs. 21-22) with F = [[0, 1], [-a0/tau^2, -a1/tau]], g = [0, a0/tau^2]:
        d^1 = -(a0/tau^2)(q1,1 - y~1) - (a1/tau) q1,2 + q1,2 - p1,1,
        d^2 = -(a0/tau^2)(q2,1 - y~2) - (a1/tau) q2,2 - q1,2 + 3 q2,2 - p2,1,
        u_i = uc_i - d^_i.      Eq. (23): a0 = 1, a1 = 2, tau = 0.1.
    State x = [y1, y1', y2, y2', p1, q1, p2, q2 (two each), (xi1, xi2 with ``pi``)].

    Parameters
    ----------
    pi : bool
        With the PI outer controllers of Fig. 23.
    a0, a1 : float
        The coefficients of the DOB filters (Eq. 23).
    tau : float
        The DOB filters' time constant (Eq. 23).

    Returns
    -------
    LoopRealization
        The continuous loop with additive noise, two inputs and two outputs.
    """
    k0, k1 = a0 / tau**2, a1 / tau
    Y1, DY1, Y2, DY2, P1, Q1, P2, Q2 = 0, 1, 2, 3, 4, 6, 8, 10
    nx = 14 if pi else 12
    XI1, XI2 = 12, 13
    A = np.zeros((nx, nx))
    Bv = np.zeros((nx, 2))
    Bd = np.zeros((nx, 2))
    Br = np.zeros((nx, 2))
    Bs = np.zeros((nx, 2))
    Cy = np.zeros((2, nx))
    Cy[0, Y1] = Cy[1, Y2] = 1.0
    # plant, Eqs. (18)-(19)
    A[Y1, DY1] = 1.0
    A[DY1, DY1] = -1.0
    Bv[DY1, 0] = Bd[DY1, 0] = 1.0
    A[Y2, DY2] = 1.0
    A[DY2, DY2] = -3.0
    A[DY2, DY1] = 1.0
    Bv[DY2, 1] = Bd[DY2, 1] = 1.0
    # DOB filters: p_i' = F p_i + g v_i,  q_i' = F q_i + g y~_i,  y~ = y + n
    for p, q, ch, y in ((P1, Q1, 0, Y1), (P2, Q2, 1, Y2)):
        for z in (p, q):
            A[z, z + 1] = 1.0
            A[z + 1, z] = -k0
            A[z + 1, z + 1] = -k1
        Bv[p + 1, ch] = k0
        A[q + 1, y] += k0
        Bs[q + 1, ch] = k0
    # u = uc - d^ as rows over x, r and n
    Cu = np.zeros((2, nx))
    Dur = np.zeros((2, 2))
    Dus = np.zeros((2, 2))
    gains = (2.0, 4.0)
    for ch, (y, g) in enumerate(zip((Y1, Y2), gains, strict=True)):
        Cu[ch, y] -= g          # uc = g (r - y - n)
        Dur[ch, ch] = g
        Dus[ch, ch] -= g
    # - d^1 = k0 q11 - k0 y~1 - (1 - k1) q12 + p11
    Cu[0, Q1] += k0
    Cu[0, Y1] -= k0
    Dus[0, 0] -= k0
    Cu[0, Q1 + 1] -= 1.0 - k1
    Cu[0, P1] += 1.0
    # - d^2 = k0 q21 - k0 y~2 + k1 q22 + q12 - 3 q22 + p21
    Cu[1, Q2] += k0
    Cu[1, Y2] -= k0
    Dus[1, 1] -= k0
    Cu[1, Q2 + 1] += k1 - 3.0
    Cu[1, Q1 + 1] += 1.0
    Cu[1, P2] += 1.0
    if pi:
        for ch, (xi, y, ki) in enumerate(((XI1, Y1, 0.5), (XI2, Y2, 1.0))):
            A[xi, y] = -1.0       # xi' = r - y - n
            Br[xi, ch] = 1.0
            Bs[xi, ch] = -1.0
            Cu[ch, xi] = ki
    return LoopRealization(A=A, Bv=Bv, Br=Br, Bd=Bd, Bs=Bs, Cu=Cu, Dur=Dur, Dus=Dus, Cy=Cy,
                           Cs=np.zeros_like(Cy), alpha=[-2.0, -1.5], beta=[2.0, 1.5],
                           names={"loop": "Eqs. 18-23" + (" (PI)" if pi else "")})
