"""The environment a number was computed in: what can move a floating-point result.

A seeded run of nite is bit-identical on a rerun, but only in the same environment: another
numpy or scipy release, another SIMD target numpy's loops dispatch on, another OpenBLAS
kernel ("core type") or another CPU that numba compiles for can each move the last bits of a
result. :func:`fingerprint` records those facts of the running process, so that each results
record (:mod:`nite.pipeline.results`), each reference lock and the report's provenance can
name the environment that produced them; :func:`describe_difference` says in one sentence
how two fingerprints differ in what can move a number (``""`` when they do not), so that a
failed drift check tells a platform difference from a code change.

A fingerprint is a plain JSON-able dict:

``python``, ``implementation``, ``libc``, ``machine``
    the interpreter and the C library (whose libm Python's ``math`` calls);
``packages``
    the installed version of each of :data:`PACKAGES` (``None``: not installed);
``cpu``
    ``{"model": ...}`` from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere);
``numpy_simd``
    ``{"baseline": [...], "dispatched": [...]}``: the SIMD extensions numpy was built to
    require, and those of its dispatch targets this CPU enabled (after
    ``NPY_DISABLE_CPU_FEATURES``);
``numba``
    ``{"cpu_name": ..., "from": "host" | "NUMBA_CPU_NAME"}``: the CPU numba compiles for;
``blas``
    one entry per BLAS library loaded by numpy and scipy (threadpoolctl):
    ``{"package", "internal_api", "version", "architecture", "threading_layer",
    "num_threads"}``; ``architecture`` is OpenBLAS's core type (``OPENBLAS_CORETYPE``
    overrides the detected one);
``env``
    the variables of :data:`ENV_VARS` that are set.

The CPU model is recorded but never compared: two CPUs that dispatch the same SIMD targets,
the same BLAS kernel and the same numba target compute the same bits.

It imports numpy, ``scipy.linalg`` (to see scipy's own OpenBLAS), llvmlite's binding and
threadpoolctl, but not numba; once per process (cached).
"""

from __future__ import annotations

import copy
import os
import platform
import sys
from functools import lru_cache
from importlib import metadata

__all__ = ["PACKAGES", "ENV_VARS", "fingerprint", "package_versions", "describe_difference",
           "differences", "summary", "table"]

#: the packages whose release can move a number nite computes
PACKAGES = ("numpy", "scipy", "numba", "llvmlite", "control", "cvxpy", "clarabel",
            "matplotlib", "mpmath")
#: environment variables that change which kernels the numerical libraries run
ENV_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
            "NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES", "NUMBA_CPU_NAME",
            "NUMBA_CPU_FEATURES", "MKL_ENABLE_INSTRUCTIONS", "MKL_CBWR")

_BLAS_NAMES = {"openblas": "OpenBLAS", "mkl": "MKL", "blis": "BLIS", "flexiblas": "FlexiBLAS",
               "accelerate": "Accelerate"}


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def package_versions(names=PACKAGES) -> dict[str, str | None]:
    """The installed version of each of ``names`` (default :data:`PACKAGES`; ``None``: not
    installed), from the installed metadata: cheap, nothing is imported.

    Parameters
    ----------
    names : iterable of str, optional
        Distribution names.

    Returns
    -------
    dict
        ``{distribution name: version or None}``.
    """
    return {name: _version(name) for name in names}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _numpy_simd() -> dict:
    """numpy's baseline and the dispatch targets enabled on this CPU (numpy 2.x keeps them
    in ``numpy._core``, 1.x in ``numpy.core``)."""
    try:
        from numpy._core import _multiarray_umath as mu
    except ImportError:                      # numpy < 2
        try:
            from numpy.core import _multiarray_umath as mu
        except ImportError:
            return {"baseline": None, "dispatched": None}
    features = getattr(mu, "__cpu_features__", {})
    baseline = list(getattr(mu, "__cpu_baseline__", []))
    dispatch = list(getattr(mu, "__cpu_dispatch__", []))
    return {"baseline": baseline, "dispatched": [f for f in dispatch if features.get(f)]}


def _numba_cpu() -> dict:
    """The CPU numba compiles for: ``NUMBA_CPU_NAME`` when set (numba's config reads it),
    else LLVM's name for the host (numba's default; no numba import needed)."""
    name = os.environ.get("NUMBA_CPU_NAME")
    if name:
        return {"cpu_name": name, "from": "NUMBA_CPU_NAME"}
    try:
        import llvmlite.binding as llvm

        return {"cpu_name": str(llvm.get_host_cpu_name()), "from": "host"}
    except Exception:                        # llvmlite missing or unusable
        return {"cpu_name": None, "from": "host"}


def _package_of(path: str) -> str:
    """``numpy`` for ``.../site-packages/numpy.libs/libscipy_openblas64_...so``."""
    parts = path.replace("\\", "/").split("/")
    for part in reversed(parts[:-1]):
        if part.endswith(".libs"):
            return part.removesuffix(".libs")
        if part in ("numpy", "scipy"):
            return part
    return "system"


def _blas() -> list[dict]:
    import numpy  # noqa: F401  (loads numpy's BLAS)

    try:
        import scipy.linalg  # noqa: F401  (loads scipy's own BLAS)
    except ImportError:
        pass
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    out = []
    for lib in threadpool_info():
        if lib.get("user_api") != "blas":
            continue
        out.append({"package": _package_of(str(lib.get("filepath", ""))),
                    "internal_api": lib.get("internal_api"),
                    "version": lib.get("version"),
                    "architecture": lib.get("architecture"),
                    "threading_layer": lib.get("threading_layer"),
                    "num_threads": lib.get("num_threads")})
    return sorted(out, key=lambda b: (b["package"], str(b["internal_api"])))


@lru_cache(maxsize=1)
def _fingerprint() -> dict:
    libc = platform.libc_ver()
    return {
        "python": platform.python_version(),
        "implementation": sys.implementation.name,
        "libc": " ".join(x for x in libc if x) or None,
        "machine": platform.machine(),
        "packages": package_versions(),
        "cpu": {"model": _cpu_model()},
        "numpy_simd": _numpy_simd(),
        "numba": _numba_cpu(),
        "blas": _blas(),
        "env": {k: os.environ[k] for k in ENV_VARS if os.environ.get(k)},
    }


def fingerprint() -> dict:
    """The environment of this process, in what can move a number (module docstring).

    Computed once per process (a copy is returned, so a caller may change it).

    Returns
    -------
    dict
        JSON-able: ``python``, ``implementation``, ``libc``, ``machine``, ``packages``,
        ``cpu``, ``numpy_simd``, ``numba``, ``blas``, ``env``.

    Examples
    --------
    >>> fp = fingerprint()
    >>> sorted(fp)[:3]
    ['blas', 'cpu', 'env']
    """
    return copy.deepcopy(_fingerprint())


def _simd_top(simd) -> str | None:
    if not isinstance(simd, dict):
        return None
    for key in ("dispatched", "baseline"):
        if simd.get(key):
            return str(simd[key][-1])
    return None


def _blas_text(b: dict, labelled: bool) -> str:
    api = _BLAS_NAMES.get(str(b.get("internal_api")), str(b.get("internal_api")))
    words = [f"{b.get('package')}'s {api}" if labelled else api]
    words += [str(b[k]) for k in ("version", "architecture") if b.get(k)]
    if b.get("num_threads") is not None:
        words.append(f"{b['num_threads']} thread{'s' if b['num_threads'] != 1 else ''}")
    return " ".join(words)


def _items(fp: dict) -> dict:
    """What a fingerprint says about each thing that can move a number: key -> (compared
    value, text). Keys a fingerprint does not record are absent."""
    out = {}
    if fp.get("python"):
        out["python"] = (fp["python"], f"Python {fp['python']}")
    if fp.get("libc"):
        out["libc"] = (fp["libc"], str(fp["libc"]))
    pkgs = fp.get("packages") or {}
    simd = fp.get("numpy_simd")
    for name, v in pkgs.items():
        if name == "numpy":
            continue
        out[f"pkg:{name}"] = (v, f"{name} {v}" if v else f"no {name}")
    if "numpy" in pkgs or isinstance(simd, dict):
        top = _simd_top(simd)
        simd_key = (tuple(simd.get("baseline") or ()), tuple(simd.get("dispatched") or ())) \
            if isinstance(simd, dict) else None
        text = f"numpy {pkgs.get('numpy')}" + (f" with {top}" if top else "")
        out["numpy"] = ((pkgs.get("numpy"), simd_key), text)
    blas = fp.get("blas")
    if isinstance(blas, list):
        labelled = len(blas) > 1
        for b in blas:
            if isinstance(b, dict):
                key = ("internal_api", "version", "architecture", "num_threads")
                out[f"blas:{b.get('package')}"] = (tuple(b.get(k) for k in key),
                                                   _blas_text(b, labelled))
    numba = fp.get("numba")
    if isinstance(numba, dict) and "cpu_name" in numba:
        out["numba_cpu"] = (numba["cpu_name"], f"numba CPU {numba['cpu_name']}")
    env = fp.get("env")
    if isinstance(env, dict):
        for k in ENV_VARS:
            out[f"env:{k}"] = (env.get(k), f"{k}={env[k]}" if env.get(k) else f"{k} unset")
    return out


def differences(locked: dict, now: dict) -> list[tuple[str, str]]:
    """The things that can move a number on which two fingerprints differ, as pairs of
    (locked text, this run's text). Only what both record is compared (a fingerprint of an
    older format is not a difference); the CPU model never is.

    Parameters
    ----------
    locked, now : dict
        Fingerprints (:func:`fingerprint`), e.g. the one a reference was locked with and
        the one of the results checked.

    Returns
    -------
    list of (str, str)
    """
    a, b = _items(locked or {}), _items(now or {})
    out = []
    for key in a:
        if key not in b:
            continue
        if key != "numpy":
            if a[key][0] != b[key][0]:
                out.append((a[key][1], b[key][1]))
            continue
        # numpy: its version, and its SIMD targets where both fingerprints have them
        (va, sa), (vb, sb) = a[key][0], b[key][0]
        simd_moved = sa is not None and sb is not None and sa != sb
        if va == vb and not simd_moved:
            continue
        ta, tb = a[key][1], b[key][1]
        if ta == tb:                  # the same top target: name the ones only one side has
            da, db = set(sa[1]), set(sb[1])
            ta += f", also {' '.join(sorted(da - db))}" if da - db else ""
            tb += f", also {' '.join(sorted(db - da))}" if db - da else ""
            if da == db:              # only the baseline moved (another build of numpy)
                ta += f", baseline {' '.join(sa[0]) or 'none'}"
                tb += f", baseline {' '.join(sb[0]) or 'none'}"
        out.append((ta, tb))
    return out


def describe_difference(locked: dict, now: dict) -> str:
    """One sentence on how the environment ``now`` differs from ``locked`` in what can
    move a number, or ``""`` when it does not.

    Parameters
    ----------
    locked : dict
        The fingerprint recorded when the reference was locked.
    now : dict
        The fingerprint of the run compared with it.

    Returns
    -------
    str
        e.g. ``"locked on numpy 2.4.5 with AVX512_SKX, OpenBLAS 0.3.30 SkylakeX 2 threads;
        this run: numpy 2.4.6 with AVX2, OpenBLAS 0.3.30 Haswell 2 threads (CPU: Intel Xeon
        ...; this run: AMD EPYC)"``; the CPU models are named only beside a difference.

    Examples
    --------
    >>> a = {"packages": {"numpy": "2.4.5"}, "numpy_simd": {"baseline": ["SSE3"],
    ...      "dispatched": ["AVX2", "AVX512_SKX"]}}
    >>> b = {"packages": {"numpy": "2.4.6"}, "numpy_simd": {"baseline": ["SSE3"],
    ...      "dispatched": ["AVX2"]}}
    >>> describe_difference(a, b)
    'locked on numpy 2.4.5 with AVX512_SKX; this run: numpy 2.4.6 with AVX2'
    >>> describe_difference(a, a)
    ''
    """
    diff = differences(locked, now)
    if not diff:
        return ""
    text = (f"locked on {', '.join(d[0] for d in diff)}; "
            f"this run: {', '.join(d[1] for d in diff)}")
    cpus = [((fp or {}).get("cpu") or {}).get("model") for fp in (locked, now)]
    if all(cpus) and cpus[0] != cpus[1]:
        text += f" (CPU: {cpus[0]}; this run: {cpus[1]})"
    return text


def summary(fp: dict) -> str:
    """A one-line account of a fingerprint, e.g. ``"Python 3.11.7, numpy 2.3.5 with
    AVX512_SKX, ..., numba CPU znver3 on AMD EPYC"`` (for logs and the report).

    Parameters
    ----------
    fp : dict
        A fingerprint (:func:`fingerprint`), possibly of another machine (a reference's).

    Returns
    -------
    str
        One line.
    """
    items = _items(fp or {})
    parts = [items[k][1] for k in items if not k.startswith("env:")]
    parts += [f"{k}={v}" for k, v in sorted((fp.get("env") or {}).items())]
    cpu = (fp.get("cpu") or {}).get("model")
    return ", ".join(parts) + (f" on {cpu}" if cpu else "")


def table(fp: dict) -> list[tuple[str, str]]:
    """A fingerprint as (label, text) rows for a reader (the report's provenance): Python,
    packages, CPU, numpy SIMD, BLAS, numba's target CPU, variables. A part the fingerprint
    does not record is left out.

    Parameters
    ----------
    fp : dict
        A fingerprint (:func:`fingerprint`), possibly of another machine (a reference's).

    Returns
    -------
    list of tuple of str
        ``(label, text)`` rows.
    """
    fp = fp or {}
    rows = []
    if fp.get("python"):
        extra = ", ".join(str(fp[k]) for k in ("implementation", "libc", "machine") if fp.get(k))
        rows.append(("Python", fp["python"] + (f" ({extra})" if extra else "")))
    if isinstance(fp.get("packages"), dict):
        rows.append(("packages", ", ".join(f"{k} {v or 'not installed'}"
                                           for k, v in fp["packages"].items())))
    if (fp.get("cpu") or {}).get("model"):
        rows.append(("CPU", str(fp["cpu"]["model"])))
    simd = fp.get("numpy_simd")
    if isinstance(simd, dict):
        rows.append(("numpy SIMD", f"baseline {' '.join(simd.get('baseline') or []) or 'none'}"
                     f"; dispatched {' '.join(simd.get('dispatched') or []) or 'none'}"))
    if isinstance(fp.get("blas"), list):
        libs = []
        for b in fp["blas"]:
            api = _BLAS_NAMES.get(str(b.get("internal_api")), str(b.get("internal_api")))
            words = [api] + [str(b[k]) for k in ("version", "architecture") if b.get(k)]
            more = [str(b["threading_layer"])] if b.get("threading_layer") else []
            if b.get("num_threads") is not None:
                more.append(f"{b['num_threads']} threads")
            libs.append(f"{b.get('package')}: {' '.join(words)}"
                        + (f" ({', '.join(more)})" if more else ""))
        rows.append(("BLAS (core type)", "; ".join(libs) or "none found"))
    numba = fp.get("numba")
    if isinstance(numba, dict) and "cpu_name" in numba:
        how = "NUMBA_CPU_NAME" if numba.get("from") == "NUMBA_CPU_NAME" else "the host's"
        rows.append(("numba target CPU", f"{numba['cpu_name']} ({how})"))
    if isinstance(fp.get("env"), dict):
        rows.append(("variables", ", ".join(f"{k}={v}" for k, v in sorted(fp["env"].items()))
                     or "none of " + ", ".join(ENV_VARS) + " set"))
    return rows
