"""One layer of argument checking, shared by the library, the command line and the notebooks.

Every public entry point (``simulate``, ``theorem1``, ``DOBLoop``, the CLI, a notebook's
parameters cell as set by ``make section``) checks what it is given through these functions,
so a rule is written once and its message is the same everywhere. Each message names the
argument, says what was wrong, and says how to fix it, in one line; a value is never echoed
back at length (:func:`show`).

Errors are :class:`~nite.errors.NiteError` (a ``ValueError``) for a bad value and
:class:`~nite.errors.NiteTypeError` (also a ``TypeError``) for a value of the wrong type.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import NiteError, NiteTypeError

__all__ = ["show", "integer", "number", "choice", "flag", "finite_array", "broadcast",
           "like_default", "declared", "describe_kind", "MAX_ARRAY"]

_SHOW_MAX = 60
#: the most entries an array argument may have (10 million doubles, 80 MB)
MAX_ARRAY = 10_000_000


def show(value, limit: int = _SHOW_MAX) -> str:
    """``repr(value)``, cut to ``limit`` characters: messages never echo kilobytes back.

    Parameters
    ----------
    value : object
        Anything.
    limit : int
        The most characters to return.

    Returns
    -------
    str
        One line of at most ``limit`` characters.
    """
    try:
        text = repr(value)
    except Exception:  # pragma: no cover - a repr that raises
        text = f"<{type(value).__name__}>"
    text = " ".join(text.split())      # one line: an array's repr has newlines
    if len(text) > limit:
        tail = f"... ({len(text)} chars)"
        text = text[:max(limit - len(tail), 1)] + tail
    return text


def _is_bool(value) -> bool:
    return isinstance(value, (bool, np.bool_))


def integer(name: str, value, *, minimum: int | None = None, maximum: int | None = None,
            fix: str = "") -> int:
    """A whole number (``int`` or numpy integer; never a bool, never a fraction silently
    truncated). Returns a Python ``int``.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : object
        The value to check.
    minimum, maximum : int, optional
        Inclusive bounds.
    fix : str
        A hint appended to the message, saying how to fix the value.

    Returns
    -------
    int
        ``value`` as a Python int.
    Raises
    ------
    NiteTypeError
        ``value`` is not an integer (``3.5``, ``"3"``, ``True``).
    NiteError
        ``value`` is below ``minimum`` or above ``maximum``.
    """
    hint = f"; {fix}" if fix else ""
    if _is_bool(value) or not isinstance(value, numbers.Integral):
        if isinstance(value, numbers.Real) and not _is_bool(value) and math.isfinite(value) \
                and float(value).is_integer():
            value = int(value)       # 64.0 is 64; 64.5 is refused below
        else:
            raise NiteTypeError(f"{name} must be a whole number, got {show(value)}{hint}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise NiteError(f"{name} must be >= {minimum}, got {value}{hint}")
    if maximum is not None and value > maximum:
        raise NiteError(f"{name} must be <= {maximum}, got {value}{hint}")
    return value


def number(name: str, value, *, minimum: float | None = None, maximum: float | None = None,
           positive: bool = False, finite: bool = True, fix: str = "") -> float:
    """A real number (int, float or numpy scalar; never a bool or a string). Returns ``float``.

    ``positive`` requires ``value > 0``; ``minimum``/``maximum`` are inclusive bounds.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : object
        The value to check.
    minimum, maximum : float, optional
        Inclusive bounds.
    positive : bool
        Require ``value > 0``.
    finite : bool
        Refuse infinities (NaN is always refused).
    fix : str
        A hint appended to the message, saying how to fix the value.

    Returns
    -------
    float
        ``value`` as a Python float.
    Raises
    ------
    NiteTypeError
        ``value`` is not a real number.
    NiteError
        ``value`` is NaN or infinite (with ``finite``), or out of its bounds.
    """
    hint = f"; {fix}" if fix else ""
    if _is_bool(value) or not isinstance(value, numbers.Real):
        if isinstance(value, np.ndarray) and value.ndim == 0 and not _is_bool(value.item()):
            value = value.item()
        else:
            raise NiteTypeError(f"{name} must be a number, got {show(value)}{hint}")
    try:
        value = float(value)
    except OverflowError:       # an int of hundreds of digits
        raise NiteError(f"{name} is too large for a double (|x| > 1.8e308), got "
                        f"{show(value)}{hint}") from None
    if math.isnan(value) or (finite and math.isinf(value)):
        raise NiteError(f"{name} must be a finite number, got {value!r}{hint}")
    if positive and not value > 0:
        raise NiteError(f"{name} must be > 0, got {value:g}{hint}")
    if minimum is not None and value < minimum:
        raise NiteError(f"{name} must be >= {minimum:g}, got {value:g}{hint}")
    if maximum is not None and value > maximum:
        raise NiteError(f"{name} must be <= {maximum:g}, got {value:g}{hint}")
    return value


def flag(name: str, value) -> bool:
    """A True/False switch (``bool`` or numpy bool; ``1`` or ``"yes"`` are refused).

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : object
        The value to check.

    Returns
    -------
    bool
        ``value`` as a Python bool.

    Raises
    ------
    NiteTypeError
        ``value`` is not a bool.
    """
    if not _is_bool(value):
        raise NiteTypeError(f"{name} must be True or False, got {show(value)}")
    return bool(value)


def choice(name: str, value, options) -> str:
    """One of ``options`` (strings); the message lists them.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : object
        The value to check.
    options : iterable of str
        The values allowed.

    Returns
    -------
    str
        ``value``.

    Raises
    ------
    NiteError
        ``value`` is not one of ``options``.
    """
    options = tuple(options)
    if not isinstance(value, str) or value not in options:
        raise NiteError(f"{name} must be one of {', '.join(options)}; got {show(value)}")
    return value


def finite_array(name: str, value, shape: tuple | None = None, fix: str = "",
                 max_size: int = MAX_ARRAY) -> np.ndarray:
    """A float array of real numbers, all finite, optionally of a given ``shape``.

    Strings, bools and arrays of them (or of objects) are refused: ``"0.4"`` is not a
    number and ``True`` is not 1. At most ``max_size`` entries.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : array_like
        The value to check.
    shape : tuple, optional
        The shape required.
    fix : str
        A hint appended to the message, saying how to fix the value.
    max_size : int
        The most entries allowed.

    Returns
    -------
    numpy.ndarray
        ``value`` as a float array.
    Raises
    ------
    NiteTypeError
        ``value`` is not (an array of) real numbers.
    NiteError
        A wrong shape, a non-finite entry, or more than ``max_size`` entries.
    """
    hint = f"; {fix}" if fix else ""
    if isinstance(value, (str, bytes)) or _is_bool(value):
        raise NiteTypeError(f"{name} must be numbers, got {show(value)}{hint}")
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):   # ragged nesting
        raise NiteTypeError(f"{name} must be numbers, got {show(value)}{hint}") from None
    if raw.dtype.kind not in "iuf":
        raise NiteTypeError(f"{name} must be real numbers, got an array of "
                            f"{raw.dtype} ({show(value)}){hint}")
    if raw.size > max_size:
        raise NiteError(f"{name} has {raw.size} entries (at most {max_size}){hint}")
    arr = raw.astype(float, copy=False)
    if shape is not None and arr.shape != tuple(shape):
        raise NiteError(f"{name} must have shape {tuple(shape)}, got {arr.shape}{hint}")
    if not np.all(np.isfinite(arr)):
        raise NiteError(f"{name} must be finite (no NaN or inf){hint}")
    return arr


def broadcast(names, arrays, max_size: int = MAX_ARRAY) -> list[np.ndarray]:
    """``np.broadcast_arrays`` of ``arrays``, refused in one line (never numpy's own error or
    a huge allocation) when their shapes do not broadcast or the result would hold more than
    ``max_size`` points.

    Parameters
    ----------
    names : sequence of str
        The arguments' names, for the message.
    arrays : sequence of array_like
        The arguments, in the order of ``names``.
    max_size : int
        The most points the broadcast may hold.

    Returns
    -------
    list of numpy.ndarray
        The broadcast arrays (views).
    Raises
    ------
    NiteError
        The shapes do not broadcast, or the broadcast is too large.
    """
    shapes = ", ".join(f"{n} {np.shape(a)}" for n, a in zip(names, arrays, strict=True))
    try:
        shape = np.broadcast_shapes(*(np.shape(a) for a in arrays))
    except ValueError:
        raise NiteError(f"{shapes} do not broadcast against each other: give arrays of "
                        "matching shapes (or scalars)") from None
    size = int(np.prod(shape, dtype=float))
    if size > max_size:
        raise NiteError(f"{shapes} broadcast to {size:.3g} points (at most {max_size}): "
                        "evaluate fewer points at a time")
    return list(np.broadcast_arrays(*arrays))


def like_default(name: str, value, default):
    """Check ``value`` against the type of ``default`` (a notebook parameter's default).

    * a bool default takes only True/False; an int default only whole numbers; a float
      default any real number (not a bool), finite;
    * a str default takes a str; a list default a list whose items are each like the
      default's first item (or anything, when the default list is empty);
    * a ``None`` default takes None or a str (an optional address or expression).

    Returns the value, with an int promoted to float where the default is a float.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : object
        The value to check.
    default : object
        The default whose type ``value`` must have.

    Returns
    -------
    object
        ``value``, an int promoted to float where the default is a float.

    Raises
    ------
    NiteTypeError
        ``value`` is not of the default's type, or the default's type cannot be set from outside.
    NiteError
        A number that is not finite, as :func:`number`.
    """
    if _is_bool(default):
        return flag(name, value)
    if isinstance(default, numbers.Integral):
        return integer(name, value)
    if isinstance(default, numbers.Real):
        return number(name, value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise NiteTypeError(f"{name} must be a string (quote it: {name}='...'), "
                                f"got {show(value)}")
        return value
    if isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)):
            raise NiteTypeError(f"{name} must be a list like {show(list(default))}, "
                                f"got {show(value)}")
        if default:
            return [like_default(f"{name}[{i}]", v, default[0]) for i, v in enumerate(value)]
        return list(value)
    if default is None:
        if value is not None and not isinstance(value, str):
            raise NiteTypeError(f"{name} must be a string or None, got {show(value)}")
        return value
    raise NiteTypeError(f"{name} has a default of type {type(default).__name__}, which cannot "
                        "be set from outside")


def describe_kind(kind) -> str:
    """A declared kind (see :func:`declared`) as a reader would write it: ``int``,
    ``list[float]``, ``str | None``, ``one of gaussian, uniform``.

    Parameters
    ----------
    kind : tuple
        A declared kind, as :func:`declared` takes.

    Returns
    -------
    str
        Its readable form.
    """
    tag = kind[0]
    if tag == "list":
        return f"list[{describe_kind(kind[1])}]"
    if tag == "optional":
        return f"{describe_kind(kind[1])} | None"
    if tag == "choice":
        return f"one of {', '.join(kind[2])}"
    return tag


def declared(name: str, value, kind):
    """Check ``value`` against a declared kind (a notebook parameter's annotation, read by
    :func:`nite.pipeline.parameters.declared_kinds`; never evaluated):

    * ``("bool",)``, ``("int",)``, ``("float",)``, ``("str",)``: as :func:`like_default`
      with a default of that type;
    * ``("list", kind)``: a list whose every item is of ``kind``;
    * ``("optional", kind)``: None, or of ``kind``;
    * ``("choice", what, options)``: one of ``options`` (strings), e.g. the noise kinds of
      :class:`nite.noise.Noise`.

    Returns the value, with an int promoted to float where a float is declared.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : object
        The value to check.
    kind : tuple
        The declared kind (see above).

    Returns
    -------
    object
        ``value``, an int promoted to float where a float is declared.
    Raises
    ------
    NiteTypeError
        ``value`` is not of the declared type (the message names ``name`` and the type).
    NiteError
        ``value`` is not one of a choice's options, or not finite.
    """
    tag = kind[0]
    if tag == "bool":
        return flag(name, value)
    if tag == "int":
        return integer(name, value)
    if tag == "float":
        return number(name, value)
    if tag == "str":
        if not isinstance(value, str):
            raise NiteTypeError(f"{name} must be a string (str), got {show(value)}")
        return value
    if tag == "list":
        if not isinstance(value, (list, tuple)):
            raise NiteTypeError(f"{name} must be a list ({describe_kind(kind)}), "
                                f"got {show(value)}")
        return [declared(f"{name}[{i}]", v, kind[1]) for i, v in enumerate(value)]
    if tag == "optional":
        return None if value is None else declared(name, value, kind[1])
    if tag == "choice":
        return choice(name, value, kind[2])
    raise NiteTypeError(f"{name} is declared as {tag!r}, which nite cannot check")
