"""nite.environment (the fingerprint of what can move a number, and the sentence saying how
two differ) and nite.pipeline.environment (the lock file, and whether this environment is
the one it pins)."""

import json
import os
import platform
import re
import subprocess
import sys
import tomllib
from importlib import metadata

import numpy as np
import pytest
from packaging.requirements import Requirement

from nite import environment
from nite.environment import describe_difference, differences, fingerprint, summary
from nite.errors import NiteError
from nite.pipeline import environment as lockenv
from nite.pipeline import paths

try:
    from numpy._core import _multiarray_umath as _mu
except ImportError:                                  # numpy < 2
    from numpy.core import _multiarray_umath as _mu


def test_the_fingerprint_names_every_package_at_its_installed_version():
    fp = fingerprint()
    assert set(fp["packages"]) == set(environment.PACKAGES)
    for name in ("numpy", "scipy", "numba", "llvmlite", "control", "cvxpy", "clarabel",
                 "matplotlib", "mpmath"):
        assert fp["packages"][name] == metadata.version(name)
    assert fp["packages"]["numpy"] == np.__version__
    assert fp["python"] == platform.python_version()
    assert fp["machine"] == platform.machine()


def test_the_fingerprint_is_json_and_a_copy():
    fp = fingerprint()
    assert json.loads(json.dumps(fp)) == fp
    fp["packages"]["numpy"] = "0.0"
    assert fingerprint()["packages"]["numpy"] == np.__version__


def test_numpys_simd_targets_are_the_enabled_dispatch_targets():
    simd = fingerprint()["numpy_simd"]
    assert simd["baseline"] == list(_mu.__cpu_baseline__)
    assert simd["dispatched"] == [f for f in _mu.__cpu_dispatch__ if _mu.__cpu_features__[f]]
    # every baseline feature is present on any CPU numpy runs on
    assert simd["baseline"] and all(_mu.__cpu_features__.get(f) for f in simd["baseline"])


def test_the_cpu_model_is_cpuinfos_and_numbas_target_llvms_host():
    import llvmlite.binding as llvm

    fp = fingerprint()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            models = re.findall(r"^model name\s*:\s*(.+)$", f.read(), re.M)
        if models:
            assert fp["cpu"]["model"] == models[0].strip()
    if not os.environ.get("NUMBA_CPU_NAME"):
        assert fp["numba"] == {"cpu_name": llvm.get_host_cpu_name(), "from": "host"}


def test_the_blas_libraries_of_numpy_and_scipy_with_their_core_type():
    from threadpoolctl import threadpool_info

    blas = fingerprint()["blas"]
    info = [i for i in threadpool_info() if i["user_api"] == "blas"]
    assert len(blas) == len(info) >= 1
    assert {b["package"] for b in blas} >= {"numpy"}
    by_version = sorted((i["version"], i.get("architecture")) for i in info)
    assert sorted((b["version"], b["architecture"]) for b in blas) == by_version
    if os.environ.get("OPENBLAS_CORETYPE"):           # the variable overrides detection
        for b in blas:
            if b["internal_api"] == "openblas":
                assert b["architecture"].lower() == os.environ["OPENBLAS_CORETYPE"].lower()


@pytest.mark.slow      # a Python subprocess
def test_the_variables_that_select_kernels_are_recorded_when_set():
    code = ("import json; from nite.environment import fingerprint; "
            "print(json.dumps(fingerprint()))")
    env = {k: v for k, v in os.environ.items() if k not in environment.ENV_VARS}
    env.update(NUMBA_CPU_NAME="haswell", NPY_DISABLE_CPU_FEATURES="")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True, timeout=120)
    fp = json.loads(out.stdout)
    assert fp["env"] == {"NUMBA_CPU_NAME": "haswell"}       # empty values are not "set"
    assert fp["numba"] == {"cpu_name": "haswell", "from": "NUMBA_CPU_NAME"}


LOCKED = {
    "python": "3.11.7", "libc": "glibc 2.36", "machine": "x86_64",
    "packages": {"numpy": "2.4.5", "scipy": "1.17.1", "numba": "0.68.1"},
    "cpu": {"model": "Intel(R) Xeon(R) Platinum 8488C"},
    "numpy_simd": {"baseline": ["X86_V2"], "dispatched": ["X86_V3", "X86_V4", "AVX512_SKX"]},
    "numba": {"cpu_name": "sapphirerapids", "from": "host"},
    "blas": [{"package": "numpy", "internal_api": "openblas", "version": "0.3.30",
              "architecture": "SkylakeX", "threading_layer": "pthreads", "num_threads": 2}],
    "env": {},
}


def _moved(**changes):
    fp = json.loads(json.dumps(LOCKED))
    for path, value in changes.items():
        node = fp
        *head, last = path.split("__")
        for key in head:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[last] = value
    return fp


def test_the_same_environment_has_no_difference():
    assert describe_difference(LOCKED, json.loads(json.dumps(LOCKED))) == ""
    assert differences(LOCKED, LOCKED) == []


def test_another_cpu_model_alone_moves_no_number():
    assert describe_difference(LOCKED, _moved(cpu__model="AMD EPYC")) == ""


def test_the_sentence_names_what_moved_on_both_sides():
    now = _moved(packages__numpy="2.4.6", numpy_simd__dispatched=["X86_V3"],
                 blas__0__architecture="Haswell", numba__cpu_name="znver5",
                 cpu__model="AMD EPYC", env={"OPENBLAS_CORETYPE": "Haswell"})
    assert describe_difference(LOCKED, now) == (
        "locked on numpy 2.4.5 with AVX512_SKX, OpenBLAS 0.3.30 SkylakeX 2 threads, "
        "numba CPU sapphirerapids, OPENBLAS_CORETYPE unset; this run: numpy 2.4.6 with "
        "X86_V3, OpenBLAS 0.3.30 Haswell 2 threads, numba CPU znver5, "
        "OPENBLAS_CORETYPE=Haswell (CPU: Intel(R) Xeon(R) Platinum 8488C; this run: AMD EPYC)")


@pytest.mark.parametrize("change, locked_text, now_text", [
    ({"packages__scipy": "1.18.0"}, "scipy 1.17.1", "scipy 1.18.0"),
    ({"python": "3.12.1"}, "Python 3.11.7", "Python 3.12.1"),
    ({"libc": "glibc 2.41"}, "glibc 2.36", "glibc 2.41"),
    ({"blas__0__num_threads": 1}, "OpenBLAS 0.3.30 SkylakeX 2 threads",
     "OpenBLAS 0.3.30 SkylakeX 1 thread"),
    # the same top target, a middle one disabled (NPY_DISABLE_CPU_FEATURES)
    ({"numpy_simd__dispatched": ["X86_V3", "AVX512_SKX"]},
     "numpy 2.4.5 with AVX512_SKX, also X86_V4", "numpy 2.4.5 with AVX512_SKX"),
    ({"numpy_simd__baseline": ["SSE3"]}, "numpy 2.4.5 with AVX512_SKX, baseline X86_V2",
     "numpy 2.4.5 with AVX512_SKX, baseline SSE3"),
])
def test_each_thing_that_can_move_a_number_is_a_difference(change, locked_text, now_text):
    assert differences(LOCKED, _moved(**change)) == [(locked_text, now_text)]


def test_only_what_both_record_is_compared():
    older = {k: v for k, v in LOCKED.items() if k not in ("blas", "numba", "numpy_simd")}
    assert describe_difference(older, LOCKED) == ""
    assert describe_difference(older, _moved(packages__numba="0.69.0")) == (
        "locked on numba 0.68.1; this run: numba 0.69.0")


def test_two_blas_libraries_are_told_apart_by_package():
    two = _moved()
    two["blas"].append(dict(two["blas"][0], package="scipy"))
    now = json.loads(json.dumps(two))
    now["blas"][1]["architecture"] = "Haswell"
    assert differences(two, now) == [("scipy's OpenBLAS 0.3.30 SkylakeX 2 threads",
                                      "scipy's OpenBLAS 0.3.30 Haswell 2 threads")]


def test_the_summary_of_this_process():
    fp = fingerprint()
    text = summary(fp)
    assert f"numpy {np.__version__}" in text and f"Python {platform.python_version()}" in text
    assert text.endswith(f" on {fp['cpu']['model']}")


# ---- the lock --------------------------------------------------------------------------

def test_the_lock_pins_every_package_exactly_with_hashes():
    text = lockenv.LOCK_FILE.read_text()
    entries = re.split(r"\n(?=[A-Za-z0-9])", text.split("\n", 2)[2].strip())
    assert len(entries) > 50
    for entry in entries:
        head = entry.split()[0]
        assert re.fullmatch(r"[A-Za-z0-9._-]+(\[[^\]]*\])?==[^=\s]+", head), head
        assert re.search(r"--hash=sha256:[0-9a-f]{64}", entry), f"{head} has no hash"


def test_the_lock_satisfies_pyproject():
    """Every dependency of pyproject.toml (with the notebooks and dev extras) is pinned at
    a version its range allows: a dependency edited without `make lock` fails here."""
    with open(paths.ROOT / "pyproject.toml", "rb") as f:
        project = tomllib.load(f)["project"]
    wanted = project["dependencies"] + [d for extra in ("notebooks", "dev")
                                        for d in project["optional-dependencies"][extra]]
    pins = lockenv.lock_pins()
    for dep in wanted:
        req = Requirement(dep)
        name = re.sub(r"[-_.]+", "-", req.name).lower()
        assert name in pins, f"{req.name} is not in requirements.lock; run make lock"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"requirements.lock pins {req.name} {pins[name]}, outside {req.specifier}; run "
            "make lock")
    for name in environment.PACKAGES:
        assert name in pins


def test_lock_differences_name_the_packages_that_moved(tmp_path):
    lock = tmp_path / "lock.txt"
    lock.write_text("numpy==2.4.5 \\\n    --hash=sha256:" + "0" * 64 + "\n"
                    "Numba==0.68.1\nsetuptools==80.0\n")
    have = {"numpy": "2.4.6", "numba": "0.68.1", "scipy": "1.17.1"}
    assert lockenv.lock_pins(lock) == {"numpy": "2.4.5", "numba": "0.68.1",
                                       "setuptools": "80.0"}
    assert lockenv.lock_differences(lock, have) == ["numpy 2.4.6 (the lock: 2.4.5)"]
    assert not lockenv.same_as_lock(lock, have)
    assert lockenv.same_as_lock(lock, dict(have, numpy="2.4.5"))
    assert lockenv.lock_differences(lock, {"numba": "0.68.1"}) == [
        "numpy not installed (the lock: 2.4.5)"]


def test_a_missing_or_empty_lock_is_one_line_naming_the_fix(tmp_path):
    with pytest.raises(NiteError, match="cannot be read.*make lock"):
        lockenv.lock_pins(tmp_path / "none.txt")
    (tmp_path / "empty.txt").write_text("# nothing\n")
    with pytest.raises(NiteError, match="pins no package.*make lock"):
        lockenv.lock_pins(tmp_path / "empty.txt")


@pytest.mark.slow      # a pytest subprocess
def test_locked_env_tests_skip_outside_the_lock_naming_the_difference(tmp_path):
    """The marker of tests/conftest.py: with a lock that pins another numpy, the bit-identity
    test of the kernel's draws skips and says why; the unmarked test beside it runs."""
    lock = tmp_path / "other.lock"
    lock.write_text("numpy==1.0\n")
    code = ("import pathlib, sys, pytest\n"
            "import nite.pipeline.environment as e\n"
            f"e.LOCK_FILE = pathlib.Path({str(lock)!r})\n"
            "sys.exit(pytest.main(['-q', '-rs', '-p', 'no:cacheprovider', "
            "'tests/test_kernel_identity.py::test_noise_draws_are_bit_identical', "
            "'tests/test_kernel_identity.py::test_one_thread_equals_two']))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=paths.ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed, 1 skipped" in out.stdout
    assert ("SKIPPED [1] tests/test_kernel_identity.py" in out.stdout and
            f"this one differs: numpy {np.__version__} (the lock: 1.0)" in out.stdout)
