"""exp and erfc from IEEE-exact operations only (numba): the same bits on every CPU.

glibc's libm picks an FMA or a non-FMA variant of ``exp`` and ``erfc`` when it is loaded,
by CPU (``GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA`` shows it), so the averaged loop's h gave
other last bits on a CPU without FMA/AVX2. The functions here use only +, -, *, / (each
correctly rounded; no fused multiply-add: numba never contracts without ``fastmath``, which
the kernel does not use), comparisons, float-to-int truncation and bit casts
(:func:`nite._philox._f2i`, :func:`~nite._philox._i2f`), like :mod:`nite._philox`'s
``log``/``sin``/``cos``.

**exp(x)** (Cody-Waite and a rational form): ``x = k ln2 + r`` with ``k`` the nearest
integer to ``x/ln2`` (the 1.5 * 2**52 shifter rounds it), ``ln2 = LN2_HI + LN2_LO`` with
``LN2_HI`` of 40 significant bits so ``k LN2_HI`` and ``x - k LN2_HI`` are exact,
``|r| <= 0.347``. With ``f(r) = r coth(r/2) = 2 + r^2 Q(r^2)`` (even),
``e^r = 1 + 2r / (f - r) = 1 + r + r c / (2 - c)``, ``c = r - r^2 Q(r^2)``; ``Q`` is a
degree-4 polynomial in ``r^2`` (Chebyshev fit on ``|r| <= 0.36``), and ``r`` is kept as
``hi - lo`` in the last step. ``e^r 2^k`` is scaled by two exact powers of two
``2^(k//2) 2^(k - k//2)`` (built from their bits), so a subnormal result is rounded once.

**erfc(x)**: ``|x| < 1/4``: ``1 - x P(x^2)``, ``P`` a degree-7 fit of ``erf(x)/x``.
``1/4 <= |x| < 27.5``: ``erfc(|x|) = exp(-x^2) erfcx(|x|)`` with ``erfcx`` a degree-11
polynomial in ``|x| - mid`` on 15 pieces of width 1/4 up to 4, and above 4
``erfcx(x) = F(1/x^2) / x`` with ``F`` of degree 8 in ``1/x^2 - mid`` on 4 pieces (the
constant term of each piece a sum of two doubles). ``exp(-x^2)`` is
``exp(-xh^2 - (x - xh)(x + xh))`` with ``xh`` of 26 significant bits (so ``xh^2`` is exact)
through the reduction above, kept as ``(1 + p) 2^k`` so that ``erfcx (1 + p)`` is one
rounding, and the scaling by ``2^k`` comes last (one rounding into the subnormals).
``x < 0``: ``2 - erfc(-x)`` (2 exactly from -6 down); ``erfc`` is 0 from 27.5 (it
underflows at 27.23), ``erfc(nan)`` is nan.

Every constant is the exact double written in hex below; ``tests/test_libm.py`` recomputes
them with mpmath (``libm_constants``) and checks them, and measures the error in ulp
against mpmath and the standard library on dense grids: exp within 1 ulp, erfc within
the bound stated there.
"""

import hashlib
from pathlib import Path

import numba
import numpy as np

from nite._philox import _f2i, _i2f

__all__ = ["exp", "erfc", "stamp_caches"]

jit = numba.njit(cache=True, nogil=True, error_model="numpy")


def _h(s):
    return float.fromhex(s)


def _hs(*s):
    return tuple(float.fromhex(x) for x in s)


def _table(*rows):
    return np.array([[float.fromhex(x) for x in r] for r in rows])


_LN2_HI = _h("0x1.62e42fefa2000p-1")
_LN2_LO = _h("0x1.9ef35793c7673p-41")
_INV_LN2 = _h("0x1.71547652b82fep+0")
_EXP_Q = _hs(
    "0x1.63bbf7892cda2p-25", "-0x1.bbd4d2e0ce3b2p-20", "0x1.1566ab4293ab7p-14",
    "-0x1.6c16c16c067f6p-9", "0x1.5555555555553p-3",
)
_ERF_P = _hs(
    "-0x1.e736c732456a2p-17", "0x1.f97724147f5c4p-14", "-0x1.c02d69b1f611ap-11",
    "0x1.565bccc8d8b41p-8", "-0x1.b82ce31241ee4p-6", "0x1.ce2f21a0429acp-4",
    "-0x1.812746b0379e6p-2", "0x1.20dd750429b6dp+0",
)
_ERFCX_X = _table(
    (
        "-0x1.44205c41d4e39p-11", "0x1.a5382cf96caa8p-10", "-0x1.04adc4efc7b6cp-8",
        "0x1.36612d8c0d19cp-7", "-0x1.5f7748105d013p-6", "0x1.7849207932628p-5",
        "-0x1.7a16147a3272fp-4", "0x1.611afb942bf47p-3", "-0x1.2e82dbf84701dp-2",
        "0x1.d28c0e1177d5cp-2", "-0x1.3a5c679d7bb59p-1", "0x1.5f28ade3ca4acp-1",
        "-0x1.65d8d73d7179bp-57",
    ),
    (
        "-0x1.b65bb90a9eb1fp-13", "0x1.2c38d2fdb0d99p-11", "-0x1.88ee36fbfc76dp-10",
        "0x1.efce33b83d658p-9", "-0x1.2a7f50139eb82p-7", "0x1.552fe78706b90p-6",
        "-0x1.6fce5df0a483cp-5", "0x1.72d46a9b1f698p-4", "-0x1.59c35c06f801cp-3",
        "0x1.2577420fcd0a8p-2", "-0x1.babd0e4f1a24dp-2", "0x1.1d16b5809eaf6p-1",
        "0x1.fed72508f0156p-56",
    ),
    (
        "-0x1.38a17c837ee0dp-14", "0x1.c3269aa326d19p-13", "-0x1.37fd8b8ee4f35p-11",
        "0x1.a0ee1dcd7a23cp-10", "-0x1.0ab383670b3d3p-8", "0x1.45264931c139ep-7",
        "-0x1.779dd2a3cc349p-6", "0x1.9831c2c83a8b8p-5", "-0x1.9d5868de0b595p-4",
        "0x1.80ef8f454cfa6p-3", "-0x1.4369f60195edcp-2", "0x1.db747ee409ac5p-2",
        "-0x1.58e62d6e09b53p-56",
    ),
    (
        "-0x1.d4dcfd47fa66dp-16", "0x1.6433d82ef6818p-14", "-0x1.041d9ce4bb005p-12",
        "0x1.6fd8a97a04b8cp-11", "-0x1.f38c6d55f40a9p-10", "0x1.446c51a829651p-8",
        "-0x1.910a5d7c00f6cp-7", "0x1.d4e711a2d0455p-6", "-0x1.01343a2c9226bp-4",
        "0x1.05e72521ca1c2p-3", "-0x1.e78b356770fbbp-3", "0x1.9531e09b149b5p-2",
        "-0x1.aefcc71ad401bp-58",
    ),
    (
        "-0x1.7091cf82bb3c6p-17", "0x1.269df07fc7eafp-15", "-0x1.c5f98c4f65df7p-14",
        "0x1.535e9b55f3db8p-12", "-0x1.e8ae68ede2684p-11", "0x1.51aba02dd5310p-9",
        "-0x1.bdf24bcca59c2p-8", "0x1.17eba60d2c408p-6", "-0x1.4bcdb9d9083c7p-5",
        "0x1.701342cbcea83p-4", "-0x1.797a639d8129dp-3", "0x1.5f88f52f3c76bp-2",
        "-0x1.b8cb56b742073p-57",
    ),
    (
        "-0x1.2edb7d4c6e7adp-18", "0x1.fd09750591e0ep-17", "-0x1.9d6181af728c5p-15",
        "0x1.465e39594f179p-13", "-0x1.f1b43d65e5c08p-12", "0x1.6d609f9101e1bp-10",
        "-0x1.014eae282dc31p-8", "0x1.5a142948a5355p-7", "-0x1.ba018e6428106p-6",
        "0x1.0a15ac2adab38p-4", "-0x1.2b11e6959934cp-3", "0x1.3583f6644327bp-2",
        "-0x1.89175bd0bc251p-56",
    ),
    (
        "-0x1.036d098c5690ep-19", "0x1.ca06226a3bae1p-18", "-0x1.87a59c56f6b69p-16",
        "0x1.46314bfe8f854p-14", "-0x1.070e0cc6bb470p-12", "0x1.99b60e622a7f2p-11",
        "-0x1.33237c3ee8d56p-9", "0x1.b99589d40b789p-8", "-0x1.2ef92f6f10798p-6",
        "0x1.8a6efeed233afp-5", "-0x1.e36580c7f734ap-4", "0x1.13e5743b60480p-2",
        "0x1.ca0c188590823p-56",
    ),
    (
        "-0x1.ce1bee6733904p-21", "0x1.ac19b422ea71ep-19", "-0x1.81042aec9a644p-17",
        "0x1.51e01fc89e33fp-15", "-0x1.1fc891381acc4p-13", "0x1.dab55d89ff704p-12",
        "-0x1.7a181925b96e2p-10", "0x1.21decee0ec699p-8", "-0x1.aa2443aac74b3p-7",
        "0x1.2adaf7aaf55e3p-5", "-0x1.8d6f73d5aa121p-4", "0x1.f0fd28fdc20abp-3",
        "0x1.46cc36a880986p-57",
    ),
    (
        "-0x1.aae033461f244p-22", "0x1.9e99a6f5e9176p-20", "-0x1.87bbfa23b69d0p-18",
        "0x1.69c2eb0ecb2c8p-16", "-0x1.44f8e8ce145dfp-14", "0x1.1b649ba6990e4p-12",
        "-0x1.deb45e9cfd0d3p-11", "0x1.8680d28747d7ap-9", "-0x1.32a8abc8db398p-7",
        "0x1.cdc880a056a25p-6", "-0x1.4baeac94dc8b2p-4", "0x1.c3987d04d0b98p-3",
        "-0x1.f0a86e1ce7eccp-57",
    ),
    (
        "-0x1.980af40bd06d2p-23", "0x1.9f105a17b83ccp-21", "-0x1.9b85d280c421fp-19",
        "0x1.8f68e1927fb86p-17", "-0x1.79dac38b23acep-15", "0x1.5bd1dd6db8d86p-13",
        "-0x1.36e9940d2ed08p-11", "0x1.0d40a2ab35f66p-9", "-0x1.c28dd3c4d6775p-8",
        "0x1.6afd3ba3fa643p-6", "-0x1.18737afe106cep-4", "0x1.9d7738e1f4db7p-3",
        "0x1.e585dcf3a4c5ap-59",
    ),
    (
        "-0x1.92b9e3c95601cp-24", "0x1.ac9770e0272d4p-22", "-0x1.bd5e6adca6009p-20",
        "0x1.c5b43bce77ccbp-18", "-0x1.c35c6526dcd65p-16", "0x1.b5d78b37df20fp-14",
        "-0x1.9d6f22275d93cp-12", "0x1.7b404aa4de344p-10", "-0x1.512f92fca6d78p-8",
        "0x1.21c23afa33c47p-6", "-0x1.dfc0205709b2cp-5", "0x1.7d0a5e9dd5710p-3",
        "0x1.1e88c0fb2c58ap-57",
    ),
    (
        "-0x1.9991a04c0138fp-25", "0x1.c7891a281e108p-23", "-0x1.ef88adf7809e8p-21",
        "0x1.089473a47ef07p-18", "-0x1.146359e04ba57p-16", "0x1.1a12c4a83cc35p-14",
        "-0x1.18d46547b41fep-12", "0x1.104973fea2eaep-10", "-0x1.009a927223b07p-8",
        "0x1.d503e1d20090fp-7", "-0x1.9e8803e177224p-5", "0x1.612a8125451bdp-3",
        "0x1.67d98d3808479p-57",
    ),
    (
        "-0x1.ac612d65a3693p-26", "0x1.f16aaa3580d7bp-24", "-0x1.1ae021693bbefp-21",
        "0x1.3c3b49700ede6p-19", "-0x1.5a61389026ce7p-17", "0x1.7350e3a4f23bfp-15",
        "-0x1.8511846d9f886p-13", "0x1.8de5f26a7e1acp-11", "-0x1.8c84c13afb9c4p-9",
        "0x1.804cc15714188p-7", "-0x1.696d353f008b5p-5", "0x1.48f8f10299b71p-3",
        "0x1.635d10bc11fbep-59",
    ),
    (
        "-0x1.cbfc21100376fp-27", "0x1.1681f1b629af1p-24", "-0x1.4acf9b3d1c1fep-22",
        "0x1.82a8f440d9b29p-20", "-0x1.bb73ad96f9469p-18", "0x1.f28b1c3ba1571p-16",
        "-0x1.1267afc4c573cp-13", "0x1.276b01ef6f723p-11", "-0x1.36992d37bc011p-9",
        "0x1.3e68313870541p-7", "-0x1.3dacc8d85f6c4p-5", "0x1.33cb19179d7f6p-3",
        "-0x1.43e5ea7353fcfp-63",
    ),
    (
        "-0x1.fa3c799895fffp-28", "0x1.3f50767360138p-25", "-0x1.8ba1a0b906dd5p-23",
        "0x1.e2df68127d9a0p-21", "-0x1.218709b43e0ecp-18", "0x1.54d6c39ebf474p-16",
        "-0x1.8985979e24b21p-14", "0x1.bd21af8e75bdep-12", "-0x1.ecb581c2b7f7ep-10",
        "0x1.0a7a05d3387a8p-7", "-0x1.193eb7b9bf564p-5", "0x1.211c625924e34p-3",
        "-0x1.ce6e37e03e568p-57",
    ),
)
_ERFCX_S = _table(
    (
        "0x1.34183c9063f4bp+11", "-0x1.80fa7b0c29ee5p+8", "0x1.05b20ef23537bp+6",
        "-0x1.a0cfd909c5a5cp+3", "0x1.90366d16498b3p+1", "-0x1.e72d7aac5455dp-1",
        "0x1.9938969c6c7c6p-2", "-0x1.1a4945184273bp-2", "0x1.1fbfe9ad06e07p-1",
        "0x1.4d0e9ed1ad8a0p-55",
    ),
    (
        "0x1.f3810ac672630p+9", "-0x1.691602cfcaf70p+7", "0x1.22f8e726c1297p+5",
        "-0x1.0d97e434377edp+3", "0x1.27341bf6a2e3dp+1", "-0x1.9133b87f5437dp-1",
        "0x1.6fc8504460fabp-2", "-0x1.0e2a9e0ff5b2cp-2", "0x1.1d97acfc51e07p-1",
        "0x1.a14073fa1ee76p-55",
    ),
    (
        "0x1.c53bb143c14dep+8", "-0x1.7c11a3eefed7dp+6", "0x1.5f8dcf8052c9ep+4",
        "-0x1.70bf85c3eb938p+2", "0x1.c2c5db1a4b110p+0", "-0x1.50ae1cf49c22fp-1",
        "0x1.4d548665ea200p-2", "-0x1.033a314bfd5e2p-2", "0x1.1b867613697edp-1",
        "0x1.ce615d72e0048p-56",
    ),
    (
        "0x1.c96c5bf10673ap+7", "-0x1.b2019b7180b12p+5", "0x1.c2bf3c9065cdap+3",
        "-0x1.06c60ae557fb6p+2", "0x1.615262ae62fb7p+0", "-0x1.1ec48ba4ba711p-1",
        "0x1.303373bbb302bp-2", "-0x1.f28e5dc73a50ap-3", "0x1.198a1b83843b6p-1",
        "-0x1.2f1ff4d2aa7fep-55",
    ),
)

_SHIFT = 6755399441055744.0           # 1.5 * 2**52: x + _SHIFT - _SHIFT rounds x to an integer
_X_MASK = np.int64(-(1 << 27))        # keeps 26 significant bits of a double
_NX, _NCX = _ERFCX_X.shape            # columns: c_n .. c_1, c_0 (high), c_0 (low)
_NS, _NCS = _ERFCX_S.shape


@jit
def _pow2(j):
    """2**j for -1022 <= j <= 1023, from its bits (exact)."""
    return _i2f(np.int64(j + 1023) << 52)


@jit
def _expm1_parts(hi, lo):
    """(p, k) with exp(hi + lo) = (1 + p) 2**k, |p| < 0.42; |hi| <= 1100, |lo| < 1e-4."""
    kf = (hi * _INV_LN2 + _SHIFT) - _SHIFT
    k = np.int64(kf)
    rh = hi - kf * _LN2_HI             # exact (Cody-Waite)
    rl = kf * _LN2_LO - lo
    r = rh - rl
    s = r * r
    q = _EXP_Q[0]
    for c in _EXP_Q[1:]:
        q = q * s + c
    c = r - s * q
    return rh - (rl - (r * c) / (2.0 - c)), k


@jit
def _scale(y, k):
    """y 2**k for y in [0.5, 4) and |k| <= 1100, rounded once."""
    k1 = k >> 1
    return (y * _pow2(k1)) * _pow2(k - k1)


@jit
def exp(x):
    """e**x, within 1 ulp (subnormal results rounded once, 0 below -745.14, inf above
    709.78)."""
    if x != x:
        return x + x
    if x < -746.0:
        return 0.0
    if x > 710.0:
        return np.inf
    p, k = _expm1_parts(x, 0.0)
    return _scale(1.0 + p, k)


@jit
def _poly_tail(C, i, n, v):
    """(c_0 high, c_0 low + v (c_1 + v (c_2 + ...))) of row i of table C (n columns)."""
    t = C[i, 0]
    for j in range(1, n - 2):
        t = t * v + C[i, j]
    return C[i, n - 2], C[i, n - 1] + t * v


@jit
def erfc(x):
    """The complementary error function 1 - erf(x) (bound: tests/test_libm.py)."""
    if x != x:
        return x + x
    a = abs(x)
    if a < 0.25:
        s = x * x
        p = _ERF_P[0]
        for c in _ERF_P[1:]:
            p = p * s + c
        return 1.0 - x * p
    if x >= 27.5:
        return 0.0
    if x <= -6.0:
        return 2.0
    # erfc(a) = exp(-a^2) erfcx(a) = (1 + p) 2**k (gh + gl) [/ a]
    ah = _i2f(_f2i(a) & _X_MASK)
    p, k = _expm1_parts(-(ah * ah), -((a - ah) * (a + ah)))
    if a < 4.0:
        i = np.int64((a - 0.25) * 4.0)            # exact: the piece [0.25 + i/4, 0.5 + i/4)
        v = a - (0.375 + 0.25 * np.float64(i))    # exact (Sterbenz)
        gh, gl = _poly_tail(_ERFCX_X, i, _NCX, v)
        r = _scale(gh + (gl + (gh + gl) * p), k)
    else:
        s = 1.0 / (a * a)
        i = min(np.int64(s * 64.0), _NS - 1)
        v = s - (2.0 * np.float64(i) + 1.0) * 0.0078125
        gh, gl = _poly_tail(_ERFCX_S, i, _NCS, v)
        r = _scale((gh + (gl + (gh + gl) * p)) / a, k)
    return r if x > 0.0 else 2.0 - r


def stamp_caches(dispatchers, sources) -> None:
    """Key the on-disk numba caches of ``dispatchers`` on the contents of ``sources`` (file
    names in this package): numba keys a function's cache on its own file's time stamp and
    size only, while these functions inline code of other files (as nite._kernel's
    ``_stamp_cache`` does for the kernels)."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256(numba.__version__.encode())
    for name in sources:
        h.update(name.encode() + b"\0" + (here / name).read_bytes())
    for d in dispatchers:
        cache_file = getattr(getattr(d, "_cache", None), "_cache_file", None)
        if cache_file is not None and hasattr(cache_file, "_source_stamp"):
            cache_file._source_stamp = ("nite-sources-sha256", h.hexdigest())
        else:  # pragma: no cover - a numba with another cache layout: no cache
            from numba.core.caching import NullCache
            d._cache = NullCache()


# the bit casts come from nite._philox
stamp_caches((_expm1_parts, _pow2, _scale, exp, _poly_tail, erfc), ("_libm.py", "_philox.py"))
