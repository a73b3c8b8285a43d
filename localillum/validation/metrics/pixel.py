"""Pixel errors: RMSE, relMSE and SMAPE (docs/design.md §8).

References
----------
- Rousselle, F., Knaus, C., Zwicker, M. (2011). Adaptive Sampling and
  Reconstruction using Greedy Error Minimization. *ACM TOG* 30(6) (relMSE).
"""

from __future__ import annotations

import math

import numpy as np

from .inputs import _mask, _mean, _pair, _positive

__all__ = ["RELMSE_EPS", "rmse", "relmse", "smape"]

#: ε of relMSE, (x − y)² / (y² + ε) (docs/design.md §8, Rousselle et al. 2011).
RELMSE_EPS = 1e-2


def rmse(img, ref, *, mask=None) -> float:
    r"""Root-mean-square error over pixels and channels.

    .. math:: \mathrm{RMSE} = \sqrt{\tfrac{1}{3N} \textstyle\sum_{p, c} (x_{pc} - y_{pc})^2}

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)]: test image and reference.
    mask
        Optional boolean ``(H, W)``: the N pixels averaged (default: all).

    Returns
    -------
    float
        RMSE in the unit of the images; 0 for identical images.

    Examples
    --------
    >>> rmse(np.ones((1, 1, 3)), np.zeros((1, 1, 3)))
    1.0
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return math.sqrt(_mean((a - r) ** 2, m))


def relmse(img, ref, *, eps: float = RELMSE_EPS, mask=None) -> float:
    r"""Relative mean square error (Rousselle et al. 2011), as Mitsuba reports it.

    .. math:: \mathrm{relMSE} = \tfrac{1}{3N} \textstyle\sum_{p, c}
              \frac{(x_{pc} - y_{pc})^2}{y_{pc}^2 + \varepsilon}

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    eps
        ε [(W/(m²·sr))²], keeps black reference pixels finite (default 1e-2).
    mask
        Optional boolean ``(H, W)`` of the pixels averaged.

    Returns
    -------
    float
        Dimensionless relMSE ≥ 0.

    References
    ----------
    Rousselle, Knaus, Zwicker (2011), *Adaptive Sampling and Reconstruction
    using Greedy Error Minimization*, ACM TOG 30(6).
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    e = _positive(eps, "eps")
    return _mean((a - r) ** 2 / (r * r + e), m)


def smape(img, ref, *, mask=None) -> float:
    r"""Symmetric mean absolute percentage error, the factor-2 form bounded in [0, 2].

    .. math:: \mathrm{SMAPE} = \tfrac{1}{3N} \textstyle\sum_{p, c}
              \frac{2\,|x_{pc} - y_{pc}|}{|x_{pc}| + |y_{pc}|}, \qquad 0/0 := 0

    No ε is added: a term is 0 where both values are 0 and 2 where exactly one
    is. (Vogels et al. 2018 use half of this, plus ε = 1e-2 in the
    denominator; divide by 2 to compare with numbers quoted in that form.)

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    mask
        Optional boolean ``(H, W)`` of the pixels averaged.

    Returns
    -------
    float
        Dimensionless SMAPE in [0, 2].
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    num = 2.0 * np.abs(a - r)
    den = np.abs(a) + np.abs(r)
    terms = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return _mean(terms, m)
