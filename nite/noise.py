"""The measurement-noise kinds, defined once.

The paper analyses zero-mean Gaussian noise (Eq. 4) and simulates zero-mean uniform noise of
the same standard deviation (Fig. 4). :class:`Noise` is the one definition: its integer
values are the codes the compiled kernel reads, its names are what the library, the command
line (``--noise``) and the notebooks accept, and :data:`KINDS` lists the random ones.
"""

from __future__ import annotations

import enum

from .validate import choice

__all__ = ["Noise", "KINDS", "noise_kind"]


class Noise(enum.IntEnum):
    """Noise kinds; the value is the kernel's code."""

    NONE = 0        #: no noise (or an averaged run)
    GAUSSIAN = 1    #: zero-mean Gaussian, std sigma_n (Eq. 4)
    UNIFORM = 2     #: zero-mean uniform on [-sqrt(3) sigma_n, sqrt(3) sigma_n]

    @property
    def label(self) -> str:
        """The lower-case name users type: ``"gaussian"``, ``"uniform"``, ``"none"``."""
        return self.name.lower()


#: the random kinds, as users type them (Theorem 1 and h exist for these)
KINDS = tuple(k.label for k in Noise if k is not Noise.NONE)


def noise_kind(value, name: str = "noise", allow_none: bool = True) -> Noise:
    """``"gaussian"``/``"uniform"``/``"none"`` (or a :class:`Noise`) as a :class:`Noise`.

    Parameters
    ----------
    value : str or Noise
        A kind's name, as users type it, or a Noise.
    name : str
        The argument's name, for the message.
    allow_none : bool
        Accept ``"none"`` (no noise).

    Returns
    -------
    Noise
        The kind.

    Raises
    ------
    NiteError
        ``value`` names no noise kind; the message lists the valid ones.
    """
    if isinstance(value, Noise):
        kind = value
    else:
        options = [k.label for k in Noise if allow_none or k is not Noise.NONE]
        kind = Noise[choice(name, value, options).upper()]
    if kind is Noise.NONE and not allow_none:
        raise choice(name, "none", KINDS)  # pragma: no cover - choice raises
    return kind
