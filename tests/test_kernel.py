"""The generated step kernel (nite._kernel): structures, the noise rows it reads, where its
sources go, and generation that is safe when processes race."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nite import _kernel, paper
from nite.realization import LoopRealization
from nite.simulation import noise_samples, simulate


def _echo_loop(ny: int) -> LoopRealization:
    """A discrete loop whose output is last step's noise: y_k = x_k = s_{k-1} = n_{k-1}."""
    z = np.zeros
    return LoopRealization(A=z((ny, ny)), Bv=z((ny, 1)), Br=z((ny, ny)), Bd=z((ny, 1)),
                           Bs=np.eye(ny), Cu=z((1, ny)), Dur=z((1, ny)), Dus=z((1, ny)),
                           Cy=np.eye(ny), Cs=z((ny, ny)), alpha=[-1.0], beta=[1.0], dt=1e-3)


@pytest.mark.parametrize("ny, hold", [(3, 1), (5, 1), (3, 2), (7, 3)])
def test_every_output_reads_its_own_draw_across_buffer_refills(ny, hold):
    # ny draws a step do not divide the 256-draw buffer evenly for ny = 3, 5, 7: a step's
    # draws straddle the buffer's end every few hundred steps, where the kernel refills it
    # before reading any of them. 1500 steps cross it 17 times for ny = 3.
    n = 1500
    sigma = [0.1 * (j + 1) for j in range(ny)]
    res = simulate(_echo_loop(ny), n * 1e-3, r=[0.0] * ny, sigma=sigma, runs=3, keep=3,
                   record_every=1, seed=9, noise_hold=hold)
    for run in range(3):
        expect = noise_samples(9, run, n, ny=ny, sigma=sigma, noise_hold=hold)
        assert np.array_equal(res.y[run, :, 1:], expect[:, :-1])     # bit for bit


def test_structure_tells_the_features_apart():
    loop = paper.eq3()
    drawn = simulate(loop, 1.0, 1e-3, sigma=0.04, runs=1)
    none = simulate(loop, 1.0, 1e-3, runs=1)
    averaged = simulate(loop, 1.0, 1e-3, sigma=0.04, averaged=True)
    hall = simulate(paper.bldc_testbed("p"), 0.01, r=2000.0, runs=1)
    assert drawn.y.shape and none.y.shape and averaged.y.shape and hall.y.shape
    kinds = {(S.noise, S.sensor, S.nl_kind) for S in _kernel._KERNELS}
    assert {("drawn", "noise", 0), ("none", "noise", 0), ("none", "noise", 1),
            ("none", "hall", 0)} <= kinds


def test_the_source_is_python_and_names_its_structure():
    S = next(iter(_kernel._KERNELS)) if _kernel._KERNELS else None
    if S is None:
        simulate(paper.eq3(), 1.0, 1e-3, sigma=0.04)
        S = next(iter(_kernel._KERNELS))
    src = _kernel.kernel_source(S)
    tree = ast.parse(src)
    assert [f.name for f in tree.body if isinstance(f, ast.FunctionDef)] == ["run_chunk"]
    assert repr(S) in src
    # one fused multiply-add per nonzero term, in each of the two copies of the lane step
    assert src.count("_fma(") == 2 * S.terms


def test_kernel_dir_falls_back_to_the_user_cache(tmp_path, monkeypatch):
    here = Path(_kernel.__file__).resolve().parent / "__pycache__" / "kernels"
    real = _kernel._writable
    monkeypatch.setattr(_kernel, "_writable", lambda d: d != here and real(d))
    monkeypatch.setattr(_kernel.numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _kernel.kernel_dir() == tmp_path / "xdg" / "nite" / "kernels"


def test_kernel_dir_follows_numba_cache_dir_first(tmp_path, monkeypatch):
    monkeypatch.setattr(_kernel.numba.config, "CACHE_DIR", str(tmp_path / "numba"))
    assert _kernel.kernel_dir() == tmp_path / "numba" / "nite-kernels"


def test_kernel_dir_without_any_writable_place_is_private(monkeypatch):
    monkeypatch.setattr(_kernel, "_writable", lambda d: False)
    monkeypatch.setattr(_kernel, "_PRIVATE_DIR", None)
    d = _kernel.kernel_dir()
    assert d.is_dir() and d.name.startswith("nite-kernels-") and _kernel.kernel_dir() == d


RACE = (
    "import sys, numpy as np; from nite import paper, simulate; "
    "r = simulate(paper.eq3_q3(), 3.0, 1e-3, sigma=0.03, runs=70, seed=4, noise_hold=5); "
    "np.save(sys.argv[1], r.error)"
)


@pytest.mark.slow     # processes compiling a new structure cold, at once
def test_processes_racing_on_a_new_structure_agree_and_leave_no_debris(tmp_path):
    # an empty numba cache and an empty kernel folder: both processes generate, write and
    # compile the same kernel at the same time
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
           "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(tmp_path / f"e{i}.npy")],
                              env=env, stderr=subprocess.PIPE, text=True) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    a, b = np.load(tmp_path / "e0.npy"), np.load(tmp_path / "e1.npy")
    assert np.array_equal(a, b)
    kdir = tmp_path / "cache" / "nite-kernels"
    assert len(list(kdir.glob("nite_kernel_*.py"))) == 1
    assert not list(kdir.glob(".*.tmp"))           # no half-written source left behind


def _dense_loop(n: int) -> LoopRealization:
    rng = np.random.default_rng(0)
    r = rng.standard_normal
    return LoopRealization(A=-np.eye(n) + 0.1 * r((n, n)), Bv=r((n, 1)), Br=r((n, 1)),
                           Bd=r((n, 1)), Bs=r((n, 1)), Cu=0.1 * r((1, n)), Dur=[[0.0]],
                           Dus=[[0.1]], Cy=r((1, n)), Cs=np.zeros((1, n)), alpha=[-1.0],
                           beta=[1.0])


def test_a_loop_too_large_to_unroll_runs_row_by_row_and_agrees():
    # 20 dense states: 481 terms, where unrolling would take LLVM minutes to compile
    R = _dense_loop(20)
    big = simulate(R, 0.5, 1e-3, sigma=0.01, runs=3, keep=3, record_every=1, seed=1)
    (S,) = [S for S in _kernel._KERNELS if not S.fused and S.noise == "drawn"
            and S.sensor == "noise" and S.nl_kind == 0]
    assert S.y_cols == () and S.terms == 0        # one kernel for every large loop
    # the documented draws given back as noise: every bit the same (that the row-by-row
    # kernel equals the unrolled one is test_kernel_identity's, on the paper's loops)
    noise = np.stack([noise_samples(1, i, 500, sigma=0.01) for i in range(3)])
    given = simulate(R, 0.5, 1e-3, noise=noise, runs=3, keep=3, record_every=1)
    assert np.array_equal(big.y, given.y) and np.array_equal(big.error, given.error)
    assert np.isfinite(big.y).all() and np.ptp(big.y) > 0


def test_many_signals_run_row_by_row_even_with_few_terms():
    # 70 outputs of the echo loop: 140 terms, but 141 signals: its source would be long
    res = simulate(_echo_loop(70), 0.01, r=[0.0] * 70, sigma=[0.1] * 70, runs=1, keep=1,
                   record_every=1, seed=3)
    expect = noise_samples(3, 0, 10, ny=70, sigma=[0.1] * 70)
    assert np.array_equal(res.y[0, :, 1:], expect[:, :-1])
    assert any(not S.fused and S.sensor == "noise" for S in _kernel._KERNELS)


@pytest.mark.slow     # a cold compile into a cache of its own
def test_a_corrupt_numba_cache_is_compiled_again_not_fatal(tmp_path):
    code = ("import sys, json, warnings; warnings.simplefilter('always'); "
            "from nite import paper, simulate; "
            "r = simulate(paper.eq3_q3(), 1.0, 1e-3, sigma=0.03, runs=2, seed=8, "
            "noise_hold=3); print(json.dumps(r.error.ravel().tolist()))")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}

    def run():
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        return out.stdout.strip().splitlines()[-1], out.stderr

    first, _ = run()
    data = [p for p in tmp_path.rglob("*.nbc") if "nite_kernel_" in p.name]
    assert data
    for p in data:
        p.write_bytes(p.read_bytes()[:40])          # truncated
    again, err = run()
    assert again == first and "compiling it again" in err


def test_noise_hold_beyond_the_steps_holds_one_sample():
    kw = dict(sigma=0.04, runs=2, keep=2, record_every=1, seed=2)
    a = simulate(paper.eq3(), 0.2, 1e-3, noise_hold=2 ** 63, **kw)
    b = simulate(paper.eq3(), 0.2, 1e-3, noise_hold=200, **kw)
    assert np.array_equal(a.y, b.y)


@pytest.mark.parametrize("noise, says", [([[0.1, 0.2], [0.3]], "different lengths"),
                                         (np.ndarray, "the class ndarray")])
def test_noise_that_is_not_samples_is_refused_in_one_line(noise, says):
    from nite.errors import NiteError
    with pytest.raises(NiteError, match=says) as exc:
        simulate(paper.eq3(), 0.002, 1e-3, noise=noise)
    assert "\n" not in str(exc.value)
