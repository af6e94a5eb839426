"""The checks every options class shares: what counts as a number, and which keyword names a dataclass lacks."""

from __future__ import annotations

import numbers
from dataclasses import fields
from typing import Iterable

import numpy as np

__all__ = ["field_names", "is_real", "unknown_fields"]


def is_real(v) -> bool:
    """A real number (numpy scalars included), not a bool: what the options' checks accept as a number."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def field_names(cls) -> list[str]:
    """The field names of dataclass ``cls``, sorted."""
    return sorted(f.name for f in fields(cls))


def unknown_fields(cls, keys: Iterable[str]) -> list[str]:
    """The names in ``keys`` that are not fields of dataclass ``cls``, sorted (empty: all known).

    Examples
    --------
    >>> from shoal.noise import SensorNoise
    >>> unknown_fields(SensorNoise, ["range_noise_m", "sigma_r_m"])
    ['sigma_r_m']
    """
    names = {f.name for f in fields(cls)}
    return sorted(set(keys) - names)
