import json
import subprocess
import sys

import pytest

from nite.cli import main

LOOP = ["--plant", "2/(s*(s+3))", "--nominal", "1/(s*(s+4))", "--controller", "4",
        "--filter", "1/(0.1*s+1)**2", "--limits", "-1", "1"]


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
    (["--sigma", "nan"], "--sigma must be finite"),
    (["--d", "1.5"], "Assumption 2"),
    (["--filter", "2/(0.1*s+1)**2"], "unit dc gain"),
    (["--filter", "1/(0.1*s+1)"], "relative degree >= 2"),
    (["--plant", "2/(s*(s+3)"], "cannot parse"),
    (["--controller", "exp(s)"], "not allowed"),
])
def test_bad_input_is_exit_2_and_one_line(capsys, args, fragment):
    argv = list(LOOP)
    flag = args[0]
    if flag in argv:
        j = argv.index(flag)
        argv[j + 1:j + len(args)] = args[1:]
    else:
        argv += args
    code, out, err = run(capsys, "analyze", *argv)
    assert code == 2 and out == ""
    assert fragment in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_console_script_runs():
    proc = subprocess.run([sys.executable, "-m", "nite.cli", "analyze", *LOOP, "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["e_ss"] == pytest.approx(0.0, abs=1e-12)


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
