"""The compiled kernel is never stale: editing an inlined helper recompiles it; a structure
already compiled is loaded from the cache, in another process too."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import nite

# each test compiles kernels cold, in subprocesses with caches of their own
pytestmark = pytest.mark.slow

PROBE = (
    "import nite, json; from nite import paper; from nite.simulation import simulate; "
    "from nite._kernel import _KERNELS; "
    "r = simulate(paper.eq3(), 20, 1e-3, d=0.4, d_time=5, sigma=0.04, averaged=True, "
    "window=(15, 20)); "
    "(run_chunk,) = _KERNELS.values(); "
    "hits = sum(run_chunk.stats.cache_hits.values()); "
    "misses = sum(run_chunk.stats.cache_misses.values()); "
    "print(json.dumps([nite.__file__, float(r.mean_error[0]), hits, misses]))"
)


def _probe(root, cache):
    env = {**os.environ, "PYTHONPATH": str(root), "NUMBA_CACHE_DIR": str(cache)}
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                         text=True, check=True, timeout=600, cwd=root)
    import json
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_editing_the_gaussian_h_recompiles_the_kernel(tmp_path):
    src = Path(nite.__file__).parent
    shutil.copytree(src, tmp_path / "nite", ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    first = _probe(tmp_path, cache)
    assert first[0].startswith(str(tmp_path))            # the copy, not the checkout
    again = _probe(tmp_path, cache)
    assert again[1] == first[1] and again[2] >= 1 and again[3] == 0   # loaded from the cache
    hfun = tmp_path / "nite" / "_hfun.py"
    text = hfun.read_text()
    edited = text.replace("return alpha + _ramp_gauss(u - alpha, kappa) - _ramp_gauss(u - beta, "
                          "kappa)", "return alpha + 2.0 * _ramp_gauss(u - alpha, kappa) - "
                          "_ramp_gauss(u - beta, kappa)")
    assert edited != text
    st = hfun.stat()
    hfun.write_text(edited)
    os.utime(hfun, ns=(st.st_atime_ns, st.st_mtime_ns))   # even with the old time stamp
    after = _probe(tmp_path, cache)
    assert after[3] >= 1                      # compiled again
    assert abs(after[1] - first[1]) > 1e-3                  # and uses the edited h


EDIT_WHILE_RUNNING = (
    "import sys, json; from pathlib import Path; import nite; from nite import paper; "
    "import nite._kernel, nite._hfun; "                       # the kernel's sources loaded
    "from nite.simulation import simulate; "
    "h = Path(nite.__file__).parent / '_hfun.py'; t = h.read_text(); "
    "h.write_text(t.replace(sys.argv[1], sys.argv[2])); "   # edited after the import
    "r = simulate(paper.eq3(), 20, 1e-3, d=0.4, d_time=5, sigma=0.04, averaged=True, "
    "window=(15, 20)); print(json.dumps(float(r.mean_error[0])))"
)


def test_a_process_whose_sources_are_edited_under_it_does_not_poison_the_cache(tmp_path):
    # the old process compiles the code it imported; it must file it under the hash of
    # what it imported, or the next process would load old code for the edited sources
    src = Path(nite.__file__).parent
    shutil.copytree(src, tmp_path / "nite", ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": str(cache)}
    old = ("return alpha + _ramp_gauss(u - alpha, kappa) - _ramp_gauss(u - beta, kappa)")
    new = ("return alpha + 2.0 * _ramp_gauss(u - alpha, kappa) - _ramp_gauss(u - beta, "
           "kappa)")
    import json
    out = subprocess.run([sys.executable, "-c", EDIT_WHILE_RUNNING, old, new], env=env,
                         capture_output=True, text=True, check=True, timeout=600, cwd=tmp_path)
    before_edit = json.loads(out.stdout.strip().splitlines()[-1])
    after = _probe(tmp_path, cache)           # a new process, the edited sources
    fresh = _probe(tmp_path, tmp_path / "fresh-cache")
    assert after[1] == fresh[1] and abs(after[1] - before_edit) > 1e-3
