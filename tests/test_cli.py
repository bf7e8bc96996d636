import json
import subprocess
import sys
from pathlib import Path

import pytest

from nite.cli import main

LOOP = ["--plant", "2/(s*(s+3))", "--nominal", "1/(s*(s+4))", "--controller", "4",
        "--filter", "1/(0.1*s+1)**2", "--limits", "-1", "1"]
POINT = ["--d", "0.4", "--sigma", "0.04"]     # the paper's point (p. 3931)


def run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_analyze_json_is_the_contract(capsys):
    code, out, err = run(capsys, "analyze", *LOOP, "--d", "0.4", "--sigma", "0.04", "--json")
    assert code == 0 and err == ""
    data = json.loads(out)
    for key in ("kappa", "u_ss", "e_ss", "nite", "linear_error", "assumption2"):
        assert key in data
    assert data["nite"] == pytest.approx(-0.4506, abs=5e-5)
    assert data["kappa"] == pytest.approx(4.16, rel=1e-12)
    assert data["assumption2"] is True


def test_analyze_human(capsys):
    code, out, _ = run(capsys, "analyze", *LOOP, "--d", "0.4", "--sigma", "0.04",
                       "--noise", "uniform")
    assert code == 0 and "NITE -0.6205" in out


def test_simulate_json_is_the_contract(capsys):
    code, out, _ = run(capsys, "simulate", *LOOP, "--d", "0.4", "--sigma", "0.04",
                       "--t-final", "60", "--d-time", "20", "--runs", "8", "--seed", "1",
                       "--window", "40", "--json")
    assert code == 0
    data = json.loads(out)
    for key in ("mean_error", "stderr", "averaged_error", "runs", "dt"):
        assert key in data
    assert data["runs"] == 8 and data["dt"] == 1e-3
    assert data["averaged_error"] == pytest.approx(-0.4506, abs=1e-3)
    assert abs(data["mean_error"] - data["averaged_error"]) < 5 * data["stderr"] + 4e-3


@pytest.mark.parametrize("args, fragment", [
    (["--limits", "1", "-1"], "alpha < beta"),
    (["--sigma", "-0.1"], "--sigma must be finite and >= 0"),
    (["--sigma", "nan"], "argument --sigma: expected a finite number"),
    (["--d", "1.5"], "Assumption 2 (Eq. 9) fails at --r 1 --d 1.5"),
    (["--filter", "2/(0.1*s+1)**2"], "unit dc gain"),
    (["--filter", "1/(0.1*s+1)"], "relative degree >= 2"),
    (["--plant", "2/(s*(s+3)"], "cannot parse"),
    (["--controller", "exp(s)"], "not allowed"),
])
def test_bad_input_is_exit_2_and_one_line(capsys, args, fragment):
    argv = LOOP + POINT
    flag = args[0]
    if flag in argv:
        j = argv.index(flag)
        argv[j + 1:j + len(args)] = args[1:]
    else:
        argv += args
    code, out, err = _main_exit(capsys, "analyze", *argv)
    assert code == 2 and out == ""
    assert fragment in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


NITE = Path(sys.executable).with_name("nite")      # the installed console script


def test_console_script_runs():
    """The real entry point (.venv/bin/nite), on the paper's point: NITE = -0.4506 at
    d = 0.4, sigma_n = 0.04 (p. 3931)."""
    proc = subprocess.run([str(NITE), "analyze", *LOOP, "--d", "0.4", "--sigma", "0.04",
                           "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["e_ss"] == pytest.approx(-0.4506, abs=5e-5)
    assert data["locally_stable"] is True and data["slowest_pole"]["re"] < -0.3


def _set(argv, flag, *values):
    argv = list(argv)
    if flag in argv:
        j = argv.index(flag)
        argv[j + 1:j + 1 + len(values)] = values
    else:
        argv += [flag, *values]
    return argv


# (what to change, a fragment of the one-line message): each run through the real script
HOSTILE = [
    (("--plant", "(s-s)/(s+1)"), "identically zero"),
    (("--plant", "1e-400/(s+1)"), "underflows to 0"),
    (("--controller", "1" * 500), "a number of 500 characters"),
    (("--controller", "+".join(["s"] * 30000)), "characters (limit 2000)"),
    (("--controller", "*".join(["s"] * 600)), "more than 1000 terms"),
    (("--filter", "1/((0.1*s+1)**32)**32"), "above the limit 64"),
    (("--filter", "(" * 300 + "s" + ")" * 300), "too many nested parentheses"),
    (("--controller", "__import__('os').system('true')"), "not allowed"),
    (("--limits", "nan", "1"), "expected a finite number"),
    (("--limits", "x", "1"), "expected a number"),
    (("--r", "inf"), "expected a finite number"),
    (("--d", "1.5"), "choose --d between -1 and 1"),
    (("--d", "nan"), "argument --d: expected a finite number"),
    (("--sigma", "-1"), "--sigma must be finite and >= 0"),
    (("--noise", "laplace"), "invalid choice"),
    (("--bogus", "1"), "unrecognized arguments"),
    (("--nominal", "0*s"), "identically zero"),
    (("--filter", "2/(0.1*s+1)**2"), "unit dc gain"),
]
#: refused by simulate, so only through ``nite simulate``
SIMULATE_HOSTILE = [
    (("--runs", "1000000"), "steps in all, too many for one call"),
    (("--runs", "0"), "runs must be >= 1"),
]


_IDS = [f"{c[0]}={c[1][:20]}" for c, _ in HOSTILE]


@pytest.mark.parametrize("change, fragment", HOSTILE, ids=_IDS)
def test_hostile_input_is_one_line(capsys, change, fragment):
    code, out, err = _main_exit(capsys, *_set(["analyze", *LOOP, *POINT], *change))
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, err[:500]
    assert fragment in lines[0] and len(lines[0]) < 500 and "strict=False" not in lines[0]


@pytest.mark.parametrize("change, fragment", SIMULATE_HOSTILE)
def test_hostile_simulate_input_is_one_line_and_refused_at_once(capsys, change, fragment):
    code, out, err = _main_exit(capsys, *_set(["simulate", *LOOP, *POINT], *change))
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, err[:500]
    assert fragment in lines[0] and len(lines[0]) < 500


@pytest.mark.slow       # 18 processes: the same refusals through the installed script
@pytest.mark.parametrize("change, fragment", HOSTILE, ids=_IDS)
def test_hostile_input_through_the_console_script(change, fragment):
    argv = _set(["analyze", *LOOP, *POINT], *change)
    proc = subprocess.run([str(NITE), *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[:500]
    assert fragment in lines[0]
    assert len(lines[0]) < 500 and "strict=False" not in lines[0]


def test_help_and_usage_errors_load_no_numerics():
    code = ("import sys; from nite.cli import main\n"
            "try:\n    main(['analyze'])\nexcept SystemExit as e:\n    assert e.code == 2\n"
            "bad = [m for m in ('numpy', 'scipy', 'control', 'numba') if m in sys.modules]\n"
            "print(','.join(bad))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.stdout.strip() == "" and len(proc.stderr.strip().splitlines()) == 1


def test_analyze_loads_neither_python_control_nor_numba():
    argv = ["analyze", *LOOP, "--d", "0.4", "--sigma", "0.04"]
    code = ("import sys, io, contextlib; from nite.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()): main({argv!r})\n"
            "print(','.join(m for m in ('control', 'numba', 'cvxpy') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == ""


def test_a_warning_is_printed_once(capsys):
    code, out, err = run(capsys, "analyze", *_set(LOOP, "--plant", "2/(s*(s+3)*(s+5))"),
                         "--filter", "1/(0.1*s+1)**3", *POINT)
    assert code == 0
    assert err.count("warning: Pn has relative degree") == 1


def test_a_locally_unstable_equilibrium_gets_no_prediction(capsys):
    argv = ["--plant", "2/(s*(s-1))", "--nominal", "1/(s*(s+4))", "--controller", "1",
            "--filter", "1/(0.3*s+1)**2", "--limits", "-1", "1", "--d", "0.3"]
    code, out, _ = run(capsys, "analyze", *argv, "--sigma", "0", "--json")
    data = json.loads(out)
    assert code == 0 and data["locally_stable"] is False and data["e_ss"] is None
    assert data["slowest_pole"]["re"] == pytest.approx(0.1012, abs=1e-3)
    assert data["verdict"].startswith("the predicted error does not describe this loop")
    code, out, _ = run(capsys, "analyze", *argv, "--sigma", "0.1", "--json")
    data = json.loads(out)
    assert data["locally_stable"] is True and data["e_ss"] == pytest.approx(-0.2200, abs=1e-4)
    code, out, _ = run(capsys, "analyze", *argv, "--sigma", "0")
    assert "NOT locally stable" in out and "does not describe" in out


def test_a_guideline_that_makes_the_error_worse_is_not_recommended(capsys):
    """A plant without an integrator: the NITE (+) partly cancels the linear error (-),
    so removing it (guideline 2) makes |e_ss| larger. Values from Theorem 1."""
    argv = ["--plant", "2/((s+1)*(s+3))", "--nominal", "1/((s+1)*(s+4))", "--controller",
            "4", "--filter", "1/(0.1*s+1)**2", "--limits", "-1", "1", "--r", "0.3",
            "--d", "1.1", "--sigma", "0.004"]
    code, out, _ = run(capsys, "analyze", *argv, "--json")
    data = json.loads(out)
    assert code == 0
    g2 = data["guidelines"]["strictly_proper_w"]
    assert data["linear_error"] * data["nite"] < 0
    assert abs(g2["e_ss"]) > abs(data["e_ss"]) and g2["recommended"] is False
    assert "makes |e_ss| worse" in g2["advice"]
    assert g2["modified"] == "1 / (0.001 s^3 + 0.03 s^2 + 0.3 s + 1)"
    assert data["noise_effect"] == "decreases"
    assert data["e_ss"] == pytest.approx(0.1282, abs=1e-4) and g2["e_ss"] == pytest.approx(0.15)
    assert data["guidelines"]["integral_action"]["recommended"] is True


def test_analyze_reports_guidelines_and_lmi(capsys):
    code, out, _ = run(capsys, "analyze", *LOOP, "--d", "0.4", "--sigma", "0.04", "--lmi",
                       "--json")
    data = json.loads(out)
    assert code == 0 and data["suffers_nite"] is True
    assert data["guidelines"]["integral_action"]["e_ss"] == 0.0
    assert data["guidelines"]["strictly_proper_w"]["kappa"] == pytest.approx(0.16)
    assert data["assumption1"]["verdict"] == "marginal"
    code, out, _ = run(capsys, "analyze", *LOOP, "--d", "0.4", "--sigma", "0.04")
    assert "does this loop suffer NITE? yes" in out and "guideline 2" in out


def _main_exit(capsys, *args):
    try:
        code = main(list(args))
    except SystemExit as exc:          # argparse usage errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_negative_numbers_in_e_notation_are_numbers(capsys):
    """argparse took -1e-1 for an option; d = -0.1 and limits (-1, 1) in e-notation."""
    loop = LOOP[:-2] + ["-1e0", "1e0"]
    code, out, err = _main_exit(capsys, "analyze", *loop, "--d", "-1e-1", "--sigma", "0.04",
                                "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["u_ss_noise_free"] == pytest.approx(0.1, abs=1e-12)   # u_ss = -d (Eq. 13)
    assert data["kappa"] == pytest.approx(4.16, rel=1e-12)


@pytest.mark.parametrize("flags, says", [
    (["--limits", "-inf", "inf"], "finite number"),
    (["--sigma", "1e308"], "lower --sigma"),
    (["--t-final", "20", "--d-time", "1e9", "--d", "0.4"], "lower --d-time or raise --t-final"),
    (["--t-final", "20", "--d", "0.4"], "lower --d-time or raise --t-final"),
    (["--t-final", "20", "--d-time", "5", "--window", "25", "--d", "0.4"],
     "must lie in [0, --t-final"),
    (["--t-final", "20", "--d-time", "15", "--window", "10", "--d", "0.4"],
     "before the disturbance"),
    (["--dt", "1e-300"], "1.5e+302 steps"),
    (["--dt", "0"], "--dt must be > 0"),
    (["--d-time", "-1", "--d", "0.4"], "--d-time must be >= 0"),
])
def test_flag_only_errors_of_simulate_are_one_line_before_any_numerics(capsys, flags, says):
    """The disturbance must act and the window must follow it; each refusal is one line that
    names the flag to change (found by the hostile test: --d-time past --t-final dropped the
    disturbance while the printed prediction assumed it)."""
    args = LOOP[:-3] if "--limits" in flags else LOOP     # the flags give their own limits
    point = [] if "--sigma" in flags else ["--sigma", "0.04"]
    point += [] if "--d" in flags else ["--d", "0"]
    code, out, err = _main_exit(capsys, "simulate", *args, *point, *flags)
    assert code == 2 and out == ""
    assert says in err and len(err.strip().splitlines()) == 1, err


def test_kappa_of_zero_noise_is_plus_zero(capsys):
    code, out, _ = _main_exit(capsys, "analyze", *LOOP, "--d", "0.4", "--sigma", "-0", "--json")
    assert code == 0 and str(json.loads(out)["kappa"]) == "0.0"


def test_a_closed_pipe_is_not_an_error():
    """`nite analyze --json | head -c 10` ends quietly: exit 0, no traceback."""
    nite = Path(sys.executable).with_name("nite")
    cmd = f"'{nite}' analyze {' '.join(repr(a) for a in LOOP + POINT)} --json | head -c 10"
    proc = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout.startswith('{"loop"')


def test_help_shows_an_example_that_shows_nite(capsys):
    from nite.cli import _EXAMPLE

    code, out, _ = _main_exit(capsys, "--help")
    assert code == 0 and _EXAMPLE in out
    # the example, run: Eq. 3 at d = 0.9 suffers a NITE of -1.502 (Theorem 1, Eq. 10)
    line = " ".join(_EXAMPLE.splitlines()[1:3]).replace("\\", " ")
    argv = [a.strip("'") for a in line.split()[1:]]
    code, out, _ = _main_exit(capsys, *argv, "--json")
    data = json.loads(out)
    assert code == 0 and data["nite"] == pytest.approx(-1.50205, abs=1e-5)
    assert data["suffers_nite"] is True and data["locally_stable"] is True


@pytest.mark.parametrize("command", ["analyze", "simulate"])
def test_the_operating_point_is_required(capsys, command):
    """No default point: without noise no loop shows NITE, and at d = 0 no loop with
    symmetric limits does (the old defaults, d = 0 and sigma = 0, showed none)."""
    code, out, err = _main_exit(capsys, command, *LOOP)
    assert code == 2 and out == ""
    assert err.strip() == (f"nite {command}: error: the following arguments are required: "
                           f"--d, --sigma (see nite {command} --help)")
    code, _, err = _main_exit(capsys, command, *LOOP, "--sigma", "0.04")
    assert code == 2 and "required: --d " in err


@pytest.mark.parametrize("cached, progress, says", [
    (False, False, True), (True, False, False), (False, True, False)])
def test_simulate_says_when_it_compiles(capsys, monkeypatch, cached, progress, says):
    """One line on stderr before numba compiles this loop's kernels (warm_up: False); none
    when they are cached, and none of the CLI's own with --progress (the library's bar and
    notice speak then)."""
    import nite.simulation
    from nite.cli import _COMPILE_SECONDS

    asked = []

    def warm_up(system, t_final, dt, **kw):
        asked.append(kw.get("averaged", False))
        return cached

    monkeypatch.setattr(nite.simulation, "warm_up", warm_up)
    argv = ["simulate", *LOOP, *POINT, "--t-final", "30", "--d-time", "10", "--runs", "2",
            "--json", *(["--progress"] if progress else [])]
    code, out, err = _main_exit(capsys, *argv)
    assert code == 0 and json.loads(out)["runs"] == 2
    lines = [x for x in err.splitlines() if "compiling" in x]
    assert lines == ([f"nite simulate: compiling the simulator for this loop (the first run "
                      f"of its structure; about {_COMPILE_SECONDS} s, longer on a busy "
                      "machine; cached for later runs) ..."] if says else [])
    assert asked == ([False, True] if cached else [False])   # both kernels, or the first


@pytest.mark.slow       # compiles the kernels in a fresh cache (tens of seconds)
def test_simulate_says_it_compiles_only_the_first_time(tmp_path):
    """Through numba's real cache: a fresh NUMBA_CACHE_DIR compiles (one line), the rerun
    loads what the first run cached (none)."""
    import os

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    argv = [str(NITE), "simulate", *LOOP, *POINT, "--t-final", "30", "--d-time", "10",
            "--runs", "2", "--json"]
    said = []
    for _ in range(2):
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=900, env=env)
        assert proc.returncode == 0, proc.stderr
        said.append(proc.stderr.count("compiling the simulator for this loop"))
    assert said == [1, 0]
