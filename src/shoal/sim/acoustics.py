"""Acoustic ranging physics: sound speed, time of flight with motion, loss.

Pure functions over numpy arrays.  Depth ``z`` is metres, positive down.
"""

from __future__ import annotations

import numpy as np

__all__ = ["detection_loss_probability", "mackenzie_sound_speed", "sound_speed", "teos10_sound_speed"]


def mackenzie_sound_speed(temperature_c, salinity_psu, depth_m):
    """Sound speed in sea water, Mackenzie (1981) nine-term equation (m/s).

    Valid for 2-30 deg C, 25-40 PSU, 0-8000 m; standard error 0.07 m/s.

    Parameters
    ----------
    temperature_c : array_like
        In-situ temperature, deg C.
    salinity_psu : array_like
        Practical salinity, PSU.
    depth_m : array_like
        Depth, m, positive down.

    References
    ----------
    K. V. Mackenzie, "Nine-term equation for sound speed in the oceans",
    J. Acoust. Soc. Am. 70(3), 807-812, 1981.

    Examples
    --------
    >>> round(float(mackenzie_sound_speed(25.0, 35.0, 1000.0)), 2)  # Mackenzie's check value 1550.744
    1550.74
    """
    T = np.asarray(temperature_c, dtype=float)
    S = np.asarray(salinity_psu, dtype=float)
    D = np.asarray(depth_m, dtype=float)
    return (1448.96 + 4.591 * T - 5.304e-2 * T**2 + 2.374e-4 * T**3 + 1.340 * (S - 35.0)
            + 1.630e-2 * D + 1.675e-7 * D**2 - 1.025e-2 * T * (S - 35.0) - 7.139e-13 * T * D**3)


def teos10_sound_speed(temperature_c, salinity_psu, depth_m, latitude_deg=42.0, longitude_deg=12.0):
    """Sound speed from TEOS-10 through the ``gsw`` package (m/s).

    Examples
    --------
    >>> round(float(teos10_sound_speed(13.5, 38.0, 30.0)), 1)  # needs gsw (the 'ocean' extra)
    1505.9
    """
    try:
        import gsw
    except ImportError:  # pragma: no cover - depends on the environment
        from shoal.errors import ConfigError

        raise ConfigError("sound_speed_model = 'teos10' needs the gsw package: pip install 'shoal[ocean]'") from None
    z = -np.asarray(depth_m, dtype=float)
    p = gsw.p_from_z(z, latitude_deg)
    sa = gsw.SA_from_SP(salinity_psu, p, longitude_deg, latitude_deg)
    ct = gsw.CT_from_t(sa, temperature_c, p)
    return gsw.sound_speed(sa, ct, p)


def sound_speed(model: str, depth_m, *, temperature_c: float, temperature_gradient_c_per_m: float,
                salinity_psu: float, constant_mps: float = 1500.0, latitude_deg: float = 42.0,
                longitude_deg: float = 12.0):
    """True sound speed at ``depth_m`` for the scenario's water model (m/s).

    The temperature falls linearly with depth (``temperature_gradient_c_per_m``),
    clipped at 2 deg C, the lower limit of Mackenzie's range.
    """
    depth_m = np.asarray(depth_m, dtype=float)
    if model == "constant":
        return np.full_like(depth_m, constant_mps)
    temp = np.maximum(temperature_c + temperature_gradient_c_per_m * depth_m, 2.0)
    if model == "mackenzie":
        return mackenzie_sound_speed(temp, salinity_psu, depth_m)
    if model == "teos10":
        return teos10_sound_speed(temp, salinity_psu, depth_m, latitude_deg, longitude_deg)
    raise ValueError(f"unknown sound speed model {model!r}; expected 'mackenzie', 'teos10' or 'constant'")


def detection_loss_probability(range_m, *, base: float, exponent: float, max_range_m: float):
    """Probability that a ping at ``range_m`` is not received.

    ``base + (1 - base) * (range / max_range) ** exponent`` below ``max_range_m``,
    1 beyond it.

    Examples
    --------
    >>> detection_loss_probability([0.0, 50.0, 200.0], base=0.02, exponent=2, max_range_m=100)
    array([0.02 , 0.265, 1.   ])
    """
    r = np.asarray(range_m, dtype=float)
    p = base + (1.0 - base) * np.clip(r / max_range_m, 0.0, 1.0) ** exponent
    return np.where(r >= max_range_m, 1.0, p)
