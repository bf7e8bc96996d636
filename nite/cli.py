"""Command line: ``nite analyze`` and ``nite simulate`` (a thin layer over the library).

Exit status 0 on success, 2 on bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings

from .errors import NiteError
from .loop import DOBLoop
from .simulation import simulate
from .theory import theorem1

__all__ = ["main", "build_parser"]


def _loop_args(p: argparse.ArgumentParser):
    g = p.add_argument_group("loop (expressions in s, e.g. '2/(s*(s+3))')")
    g.add_argument("--plant", required=True, metavar="EXPR", help="plant P(s)")
    g.add_argument("--nominal", required=True, metavar="EXPR", help="nominal plant Pn(s)")
    g.add_argument("--controller", required=True, metavar="EXPR", help="outer controller C(s)")
    g.add_argument("--filter", required=True, metavar="EXPR", help="Q-filter Q(s), Q(0) = 1")
    g.add_argument("--limits", required=True, nargs=2, type=float, metavar=("ALPHA", "BETA"),
                   help="saturation limits alpha < beta")
    s = p.add_argument_group("operating point")
    s.add_argument("--r", type=float, default=1.0, help="constant reference (default 1)")
    s.add_argument("--d", type=float, default=0.0, help="constant input disturbance (default 0)")
    s.add_argument("--sigma", type=float, default=0.0, help="noise standard deviation sigma_n")
    s.add_argument("--noise", choices=("gaussian", "uniform"), default="gaussian",
                   help="noise distribution (default gaussian)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nite",
        description="Noise-induced tracking error in DOB loops with saturating actuators "
                    "(Na, Jo & Eun, J. Franklin Inst. 2019).")
    sub = parser.add_subparsers(dest="command", required=True)
    a = sub.add_parser("analyze", help="Theorem 1: predicted steady-state error and NITE")
    _loop_args(a)
    a.add_argument("--lmi", action="store_true",
                   help="also test Assumption 1 (the LMI of Eq. 7) for global stability")
    sm = sub.add_parser("simulate", help="Monte Carlo of Fig. 1 and the averaged Fig. 5")
    _loop_args(sm)
    sm.add_argument("--t-final", type=float, default=150.0, help="horizon in s (default 150)")
    sm.add_argument("--d-time", type=float, default=50.0, help="disturbance step time (default 50)")
    sm.add_argument("--dt", type=float, default=1e-3, help="step in s (default 1e-3)")
    sm.add_argument("--runs", type=int, default=16, help="independent realizations (default 16)")
    sm.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    sm.add_argument("--window", type=float, default=None, metavar="T0",
                    help="average r - y over t >= T0 (default: last third of the horizon)")
    return parser


def _loop(ns) -> DOBLoop:
    return DOBLoop(P=ns.plant, Pn=ns.nominal, C=ns.controller, Q=ns.filter,
                   alpha=ns.limits[0], beta=ns.limits[1])


def _check_sigma(sigma):
    if not math.isfinite(sigma) or sigma < 0:
        raise NiteError(f"--sigma must be finite and >= 0, got {sigma}")


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else (None if math.isnan(x) else ("inf" if x > 0 else "-inf"))


def cmd_analyze(ns) -> dict:
    from .guidelines import assess

    _check_sigma(ns.sigma)
    loop = _loop(ns)
    a = assess(loop, ns.r, ns.d, ns.sigma, ns.noise, lmi=ns.lmi)
    ss = a.steady
    out = {
        "kappa": _num(ss.kappa), "noise_gain": _num(loop.noise_gain),
        "u_ss": _num(ss.u_bar), "v_ss": _num(ss.v_bar),
        "u_ss_noise_free": _num(ss.u_ss_noise_free),
        "e_ss": _num(ss.e_ss), "nite": _num(ss.nite), "linear_error": _num(ss.linear_error),
        "assumption2": bool(ss.assumption2), "corollary1": ss.corollary, "noise": ns.noise,
        "gains": {k: _num(getattr(loop, k)) for k in ("P0", "Pn0", "C0", "W0", "C_inf", "W_inf")},
        "suffers_nite": a.suffers_nite, "verdict": a.verdict,
        "guidelines": {
            "integral_action": {"applies": a.integral_applies, "e_ss": _num(a.integral_e_ss),
                                "effect": "C0 = inf: the NITE term of Eq. (10) vanishes",
                                "note": a.integral_note},
            "strictly_proper_w": {"applies": a.proper_w_applies, "kappa": _num(a.proper_w_kappa),
                                  "e_ss": _num(a.proper_w_e_ss),
                                  "effect": "W_inf = 0: kappa falls to C_inf sigma",
                                  "note": a.proper_w_note},
        },
    }
    if a.lmi is not None:
        out["assumption1"] = {k: (_num(v) if isinstance(v, float) else v)
                              for k, v in a.lmi.items()}
    return out


def cmd_simulate(ns) -> dict:
    _check_sigma(ns.sigma)
    loop = _loop(ns)
    if ns.runs < 1:
        raise NiteError(f"--runs must be >= 1, got {ns.runs}")
    common = dict(r=ns.r, d=ns.d, d_time=ns.d_time, sigma=ns.sigma, noise=ns.noise,
                  window=ns.window, keep=0)
    res = simulate(loop, ns.t_final, ns.dt, runs=ns.runs, seed=ns.seed, **common)
    avg = simulate(loop, ns.t_final, ns.dt, averaged=True, **common)
    ss = theorem1(loop, ns.r, ns.d, ns.sigma, ns.noise, strict=False)
    predicted = float(ss.e_ss) if bool(ss.assumption2) else None
    return {
        "mean_error": _num(res.mean_error[0]), "stderr": _num(res.stderr[0]),
        "averaged_error": _num(avg.mean_error[0]), "predicted_error": predicted,
        "runs": res.runs, "dt": res.dt, "seed": res.seed, "window": list(res.window),
        "noise": ns.noise, "sigma": ns.sigma, "kappa": _num(res.kappa[0]),
        "seconds": round(res.seconds + avg.seconds, 4),
    }


def _human(cmd, out) -> str:
    if cmd == "analyze":
        g = out["guidelines"]
        lines = [
            f"kappa = (C_inf + W_inf) sigma = {out['kappa']:.6g}   ({out['noise']} noise)",
            f"noise-free steady control u_ss = {out['u_ss_noise_free']:.6g}  (Assumption 2 holds)",
            f"averaged steady control u_ss = {out['u_ss']:.6g},  h(u_ss) = {out['v_ss']:.6g}",
            f"steady-state error e_ss = {out['e_ss']:.6g}"
            f"  = linear {out['linear_error']:.6g} + NITE {out['nite']:.6g}   (Eq. 10)",
            f"does this loop suffer NITE? {out['verdict']}",
            "guideline 1, integral action in C: "
            + ((g["integral_action"]["note"] or
                f"predicted e_ss = {g['integral_action']['e_ss']:.4g} (the NITE term vanishes)")
               if g["integral_action"]["applies"] else "already applied (C has an integrator)"),
            "guideline 2, strictly proper W = Q/Pn: "
            + ((g["strictly_proper_w"]["note"] or
                f"kappa falls to C_inf sigma = {g['strictly_proper_w']['kappa']:.4g}, predicted "
                f"e_ss = {g['strictly_proper_w']['e_ss']:.4g}")
               if g["strictly_proper_w"]["applies"] else "already applied (W_inf = 0)"),
        ]
        if "assumption1" in out:
            lines.append(f"Assumption 1 (LMI, Eq. 7): {out['assumption1']['reason']}")
        return "\n".join(lines)
    se = out["stderr"]
    pred = out["predicted_error"]
    return "\n".join([
        f"mean of r - y over t in [{out['window'][0]:g}, {out['window'][1]:g}] s, "
        f"{out['runs']} runs at dt = {out['dt']:g}:",
        f"  stochastic loop (Fig. 1): {out['mean_error']:.6g}"
        + (f" +- {1.96 * se:.2g} (95%)" if se is not None else ""),
        f"  averaged loop (Fig. 5):   {out['averaged_error']:.6g}",
        "  Theorem 1 prediction:     " + (f"{pred:.6g}" if pred is not None
                                           else "n/a (Assumption 2 fails)"),
    ])


def main(argv=None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    handler = {"analyze": cmd_analyze, "simulate": cmd_simulate}[ns.command]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = handler(ns)
        except NiteError as exc:
            first = str(exc).splitlines()[0].rstrip(":")
            print(f"nite {ns.command}: error: {first}", file=sys.stderr)
            return 2
    for w in caught:
        if issubclass(w.category, UserWarning):
            print(f"nite {ns.command}: warning: {str(w.message).splitlines()[0]}",
                  file=sys.stderr)
    print(json.dumps(out, indent=None if ns.json else 2) if ns.json else _human(ns.command, out))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
