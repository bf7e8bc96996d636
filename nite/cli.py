"""Command line: ``nite analyze`` and ``nite simulate`` (a thin layer over the library).

Exit status 0 on success, 2 on bad input (one line on stderr, no traceback).

Imports are lazy: ``nite --help`` and argument errors load no numerical library, and
``nite analyze`` loads only numpy and scipy (the parser, the exact gains, Theorem 1 and the
averaged saturation); python-control is loaded for the local-stability realization, numba
only by ``nite simulate``.

The operating point (``--d``, ``--sigma``) has no default: without noise there is no NITE,
at d = 0 a loop with symmetric limits (as the paper's) shows none either, and no one d suits
every loop (Assumption 2 bounds it by the loop's own limits), so the user says which point
they ask about.
``nite simulate`` says on stderr when it compiles the simulator for a loop structure it has
not run before (seconds; the kernels are cached for later runs).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import warnings

from .errors import entry_point

__all__ = ["main", "build_parser"]

_MAX_ARG = 2000     # characters of one expression argument (nite.expr.MAX_LENGTH)

_EXAMPLE = """\
example (the paper's Eq. 3 loop, which suffers NITE at d = 0.9):
  nite analyze --plant '2/(s*(s+3))' --nominal '1/(s*(s+4))' --controller 4 \\
               --filter '1/(0.1*s+1)**2' --limits -1 1 --d 0.9 --sigma 0.04
  nite simulate (the same flags) --runs 64      # the real loop, by Monte Carlo
"""

#: what a first simulation of a loop structure costs: numba compiles the stochastic and the
#: averaged loop's kernels (the range of the project's 2-core machine, from its CPU time to
#: its wall time when other builds share it)
_COMPILING = ("compiling the simulator for this loop (the first run of its structure; about "
              "{} s, longer on a busy machine; cached for later runs) ...")
_COMPILE_SECONDS = "10-40"


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (exit 2), and a value such as
    ``-1e-3`` or ``-inf`` is a negative number, not an option (argparse's own matcher knows
    only ``-1`` and ``-0.5``, so ``--d -1e-1`` and ``--limits -1e0 1`` were refused)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)

    def error(self, message):
        first = message.splitlines()[0] if message else "bad arguments"
        self.exit(2, f"{self.prog}: error: {first[:300]} (see {self.prog} --help)\n")


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text[:40]!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text[:40]!r}")
    return value


def _expr(text: str) -> str:
    if len(text) > _MAX_ARG:
        raise argparse.ArgumentTypeError(
            f"an expression of {len(text)} characters (limit {_MAX_ARG}): simplify it")
    return text


def _loop_args(p: argparse.ArgumentParser):
    g = p.add_argument_group("loop (expressions in s, e.g. '2/(s*(s+3))')")
    g.add_argument("--plant", required=True, metavar="EXPR", type=_expr, help="plant P(s)")
    g.add_argument("--nominal", required=True, metavar="EXPR", type=_expr,
                   help="nominal plant Pn(s)")
    g.add_argument("--controller", required=True, metavar="EXPR", type=_expr,
                   help="outer controller C(s)")
    g.add_argument("--filter", required=True, metavar="EXPR", type=_expr,
                   help="Q-filter Q(s), Q(0) = 1")
    g.add_argument("--limits", required=True, nargs=2, type=_finite, metavar=("ALPHA", "BETA"),
                   help="saturation limits alpha < beta")
    s = p.add_argument_group("operating point (required: the point you ask about)")
    s.add_argument("--r", type=_finite, default=1.0, help="constant reference (default 1)")
    s.add_argument("--d", type=_finite, required=True,
                   help="constant input disturbance, e.g. 0.9 (at d = 0 symmetric limits show "
                        "no NITE; the d a loop can hold depends on its limits)")
    s.add_argument("--sigma", type=_finite, required=True,
                   help="noise standard deviation sigma_n, e.g. 0.04 (0: no noise, no NITE)")
    s.add_argument("--noise", choices=("gaussian", "uniform"), default="gaussian",
                   help="noise distribution (default gaussian)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="nite",
        description="Noise-induced tracking error (NITE) in disturbance-observer loops with\n"
                    "saturating actuators (Na, Jo & Eun, J. Franklin Inst. 2019).",
        epilog=_EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    a = sub.add_parser("analyze", help="Theorem 1: predicted steady-state error and NITE",
                       epilog=_EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    _loop_args(a)
    a.add_argument("--lmi", action="store_true",
                   help="also test Assumption 1 (the LMI of Eq. 7) for global stability")
    sm = sub.add_parser("simulate", help="Monte Carlo of Fig. 1 and the averaged Fig. 5",
                        epilog=_EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    _loop_args(sm)
    sm.add_argument("--t-final", type=_finite, default=150.0, help="horizon in s (default 150)")
    sm.add_argument("--d-time", type=_finite, default=50.0,
                    help="disturbance step time (default 50)")
    sm.add_argument("--dt", type=_finite, default=1e-3, help="step in s (default 1e-3)")
    sm.add_argument("--runs", type=int, default=16, help="independent realizations (default 16)")
    sm.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    sm.add_argument("--window", type=_finite, default=None, metavar="T0",
                    help="average r - y over t >= T0 (default: last third of the horizon)")
    sm.add_argument("--progress", action="store_true",
                    help="show the progress of the Monte Carlo runs on stderr")
    return parser


def _loop(ns):
    from .loop import DOBLoop

    return DOBLoop(plant=ns.plant, nominal=ns.nominal, controller=ns.controller,
                   filter=ns.filter, limits=tuple(ns.limits))


def _check_sigma(sigma):
    from .errors import NiteError

    if not math.isfinite(sigma) or sigma < 0:
        raise NiteError(f"--sigma must be finite and >= 0, got {sigma}")
    if sigma > 1e100:
        raise NiteError(f"--sigma {sigma:g} is too large to analyse: lower --sigma "
                        "(kappa = (C_inf + W_inf) sigma must stay finite)")


def _check_times(ns):
    """What only the flags decide, checked before any numerical library is imported: the
    disturbance must act, and the averaging window must lie after it, inside the horizon."""
    from .errors import NiteError

    if not ns.t_final > 0:
        raise NiteError(f"--t-final must be > 0, got {ns.t_final:g}")
    if not ns.dt > 0:
        raise NiteError(f"--dt must be > 0, got {ns.dt:g}")
    if ns.t_final / ns.dt > 2e9:
        raise NiteError(f"--t-final {ns.t_final:g} at --dt {ns.dt:g} is {ns.t_final / ns.dt:.3g} "
                        "steps (at most 2e9): raise --dt or lower --t-final")
    if ns.d_time < 0:
        raise NiteError(f"--d-time must be >= 0, got {ns.d_time:g}")
    if ns.d != 0 and ns.d_time >= ns.t_final:
        raise NiteError(f"--d-time {ns.d_time:g} is not before --t-final {ns.t_final:g}: the "
                        "disturbance would never act while the prediction assumes it; lower "
                        "--d-time or raise --t-final")
    t0 = ns.window if ns.window is not None else 2.0 * ns.t_final / 3.0
    if not 0 <= t0 < ns.t_final:
        raise NiteError(f"--window {t0:g} must lie in [0, --t-final {ns.t_final:g})")
    if ns.d != 0 and t0 < ns.d_time:
        raise NiteError(f"the averaging window starts at {t0:g} s, before the disturbance at "
                        f"--d-time {ns.d_time:g}: it would mix both steady states; give "
                        "--window after --d-time (plus the transient)")


def _check_point(loop, ns):
    """Assumption 2 with a fix a command-line user can type (never a library argument)."""
    from .errors import AssumptionError, NiteError
    from .theory import assumption2, d_range

    if not math.isfinite(ns.d):
        raise NiteError(f"--d must be a finite number, got {ns.d}")
    ok, u = assumption2(loop, ns.r, ns.d)
    if not bool(ok):
        lo, hi = d_range(loop, ns.r)
        raise AssumptionError(
            f"Assumption 2 (Eq. 9) fails at --r {ns.r:g} --d {ns.d:g}: the noise-free steady "
            f"control u_ss = {float(u):.6g} is outside the limits ({loop.alpha:g}, "
            f"{loop.beta:g}); choose --d between {lo:.6g} and {hi:.6g} (exclusive), or widen "
            "--limits")


def _num(x):
    x = float(x) + 0.0     # + 0.0 turns -0.0 into 0.0
    return x if math.isfinite(x) else (None if math.isnan(x) else ("inf" if x > 0 else "-inf"))


def _pole(z):
    return {"re": _num(z.real), "im": _num(z.imag)}


def cmd_analyze(ns) -> dict:
    from .guidelines import assess

    _check_sigma(ns.sigma)
    loop = _loop(ns)
    _check_point(loop, ns)
    a = assess(loop, ns.r, ns.d, ns.sigma, ns.noise, lmi=ns.lmi)
    ss, local = a.steady, a.local
    stable = bool(local.locally_stable)
    out = {
        "loop": loop.text(),
        "kappa": _num(ss.kappa), "noise_gain": _num(loop.noise_gain),
        "u_ss": _num(ss.u_bar), "v_ss": _num(ss.v_bar),
        "u_ss_noise_free": _num(ss.u_ss_noise_free),
        "e_ss": _num(ss.e_ss) if stable else None,
        "predicted_e_ss": _num(ss.e_ss),
        "nite": _num(ss.nite), "linear_error": _num(ss.linear_error),
        "e_ss_noise_free": _num(a.e_ss_noise_free), "noise_effect": a.noise_effect,
        "assumption2": bool(ss.assumption2), "corollary1": ss.corollary, "noise": ns.noise,
        "locally_stable": stable, "slowest_pole": _pole(local.slowest_pole),
        "slope": _num(local.slope), "internally_stable": local.internally_stable,
        "findings": [f.message for f in local.findings], "local": local.reason,
        "gains": {k: _num(getattr(loop, k)) for k in ("P0", "Pn0", "C0", "W0", "C_inf", "W_inf")},
        "suffers_nite": a.suffers_nite, "verdict": a.verdict,
        "guidelines": {},
    }
    effects = {"integral_action": "C0 = inf: the NITE term of Eq. (10) vanishes",
               "strictly_proper_w": "W_inf = 0: kappa falls to C_inf sigma"}
    for name, g in a.guidelines.items():
        out["guidelines"][name] = {
            "applies": g.applies, "changed": g.changed, "modified": g.modified,
            "e_ss": _num(g.e_ss), "kappa": _num(g.kappa if g.applies else math.nan),
            "locally_stable": g.locally_stable, "assumption1": g.assumption1,
            "recommended": g.recommended, "advice": g.advice, "effect": effects[name],
            "note": g.note,
        }
    out["guidelines"]["strictly_proper_w"]["kappa"] = _num(a.proper_w_kappa)
    if a.lmi is not None:
        out["assumption1"] = {k: (_num(v) if isinstance(v, float) else v)
                              for k, v in a.lmi.items()}
    return out


def _say_if_compiling(loop, ns, common) -> None:
    """One line on stderr before the simulator is compiled for this loop's structure (numba
    caches the kernels on disk: later runs load them); with ``--progress`` the library's
    own notice says it. :func:`nite.simulation.warm_up` loads a cached kernel (by one short
    run) and never compiles one."""
    from .simulation import warm_up

    ready = warm_up(loop, ns.t_final, ns.dt, runs=1, seed=ns.seed, **common) and \
        warm_up(loop, ns.t_final, ns.dt, averaged=True, **common)
    if not ready and not ns.progress:
        print(f"nite simulate: {_COMPILING.format(_COMPILE_SECONDS)}", file=sys.stderr,
              flush=True)


def cmd_simulate(ns) -> dict:
    import inspect

    from .errors import NiteError
    from .simulation import simulate
    from .theory import theorem1

    _check_sigma(ns.sigma)
    if ns.runs < 1:
        raise NiteError(f"--runs must be >= 1, got {ns.runs}")
    loop = _loop(ns)
    common = dict(r=ns.r, d=ns.d, d_time=ns.d_time, sigma=ns.sigma, noise=ns.noise,
                  window=ns.window, keep=0)
    extra = {}
    if ns.progress:
        if "progress" not in inspect.signature(simulate).parameters:
            raise NiteError("--progress is not available in this version of the simulator; "
                            "run without it")
        extra["progress"] = True
    else:
        extra["progress"] = False   # the library's own notice is for a bar; this one says it
    _say_if_compiling(loop, ns, common)
    res = simulate(loop, ns.t_final, ns.dt, runs=ns.runs, seed=ns.seed, **common, **extra)
    avg = simulate(loop, ns.t_final, ns.dt, averaged=True, **common, progress=False)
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
        L = out["loop"]
        pole = out["slowest_pole"]
        lines = [
            f"loop: P = {L['P']},  Pn = {L['Pn']},  C = {L['C']},  Q = {L['Q']}  "
            f"(W = Q/Pn = {L['W']})",
            f"kappa = (C_inf + W_inf) sigma = {out['kappa']:.6g}   ({out['noise']} noise)",
            f"noise-free steady control u_ss = {out['u_ss_noise_free']:.6g}  (Assumption 2 holds)",
            f"averaged steady control u_ss = {out['u_ss']:.6g},  h(u_ss) = {out['v_ss']:.6g}",
        ]
        if out["locally_stable"]:
            lines += [
                f"the equilibrium is locally stable: slowest pole of the linearised averaged "
                f"loop {pole['re']:.4g}{pole['im']:+.4g}j (saturation slope {out['slope']:.4g})",
                f"steady-state error e_ss = {out['e_ss']:.6g}"
                f"  = linear {out['linear_error']:.6g} + NITE {out['nite']:.6g}   (Eq. 10)",
                f"without noise e_ss = {out['e_ss_noise_free']:.6g}: the noise "
                f"{out['noise_effect']} |e_ss|",
            ]
        else:
            lines.append(f"the equilibrium is NOT locally stable: {out['local']}; the "
                         f"predicted e_ss = {out['predicted_e_ss']:.6g} does not describe "
                         "this loop (there is no equilibrium for it to settle at)")
        lines.append(f"does this loop suffer NITE? {out['verdict']}")
        for label, key in (("guideline 1, integral action in C", "integral_action"),
                           ("guideline 2, strictly proper W = Q/Pn", "strictly_proper_w")):
            g = out["guidelines"][key]
            if not g["applies"]:
                lines.append(f"{label}: already applied")
                continue
            stab = {True: "locally stable", False: "NOT locally stable",
                    None: "no equilibrium"}[g["locally_stable"]]
            lmi = f", Assumption 1: {g['assumption1']}" if g["assumption1"] else ""
            lines.append(f"{label}: {g['changed']} = {g['modified']} ({stab}{lmi}); "
                         f"{g['advice']}")
        if "assumption1" in out:
            lines.append(f"Assumption 1 (LMI, Eq. 7): {out['assumption1']['reason']}")
        return "\n".join(lines)
    from .stats import ci95_halfwidth

    se = out["stderr"]
    pred = out["predicted_error"]
    return "\n".join([
        f"mean of r - y over t in [{out['window'][0]:g}, {out['window'][1]:g}] s, "
        f"{out['runs']} runs at dt = {out['dt']:g}:",
        f"  stochastic loop (Fig. 1): {out['mean_error']:.6g}"
        + (f" +- {float(ci95_halfwidth(se)):.2g} (95%)" if se is not None else ""),
        f"  averaged loop (Fig. 5):   {out['averaged_error']:.6g}",
        "  Theorem 1 prediction:     " + (f"{pred:.6g}" if pred is not None
                                           else "n/a (Assumption 2 fails)"),
        "(noise held for one step of dt has an O(dt) averaging bias: the stochastic mean "
        "approaches the averaged loop as --dt shrinks; halve --dt to see the gap shrink)",
    ])


def _one_line(text: str) -> str:
    first = (text.splitlines() or [""])[0].rstrip(":").strip()
    return first if len(first) <= 400 else first[:380] + "... (cut)"


@entry_point("nite")        # a venv missing a package: one line, "run make install", exit 2
def main(argv=None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    from .errors import NiteError

    handler = {"analyze": cmd_analyze, "simulate": cmd_simulate}[ns.command]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if ns.command == "simulate":
                _check_sigma(ns.sigma)
                _check_times(ns)
            out = handler(ns)
        except NiteError as exc:
            print(f"nite {ns.command}: error: {_one_line(str(exc))}", file=sys.stderr)
            return 2
        except (MemoryError, RecursionError, OverflowError) as exc:
            print(f"nite {ns.command}: error: the input is too large to analyse "
                  f"({type(exc).__name__}): simplify the expressions", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"nite {ns.command}: interrupted", file=sys.stderr)
            return 130
    seen = set()
    for w in caught:
        if issubclass(w.category, UserWarning):
            line = _one_line(str(w.message))
            if line not in seen:
                seen.add(line)
                print(f"nite {ns.command}: warning: {line}", file=sys.stderr)
    try:
        print(json.dumps(out) if ns.json else _human(ns.command, out))
        sys.stdout.flush()
    except BrokenPipeError:   # `nite analyze --json | head`: the reader left, nothing to say
        sys.stdout = None
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
