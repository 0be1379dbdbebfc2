"""Exponential chi-squared kernels on histograms (Hermans et al., equation 5) and their weighted sum.

``K(a, b) = exp(-gamma * sum_k (a_k - b_k)^2 / (a_k + b_k))`` with the term taken as 0 where
``a_k + b_k = 0``. For non-negative histograms it is positive semi-definite (the chi-squared
distance is conditionally negative definite; Hofmann, Schoelkopf and Smola [21]). The paper uses
one kernel on the local descriptor and one on the global shape context, summed with weights
0.3 and 0.7 (section IV-C); a positively weighted sum of PSD kernels is PSD.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidArgument
from .features import FEATURE_DIM, LOCAL_DIM

__all__ = ["chi2_distance", "exp_chi2_kernel", "hermans_kernel"]

_BLOCK = 1 << 22  # elements of the (rows, M, d) temporary per block: bounded memory for large sets


def _histograms(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2:
        raise InvalidArgument(f"{name} must be histograms (N, d), got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InvalidArgument(f"{name} must hold finite, non-negative histogram values")
    return a


def chi2_distance(a, b) -> np.ndarray:
    """The symmetric chi-squared distances (N, M) between histograms ``a`` (N, d) and ``b`` (M, d)."""
    a, b = _histograms(a, "a"), _histograms(b, "b")
    if a.shape[1] != b.shape[1]:
        raise InvalidArgument(f"a and b must have the same number of bins, got {a.shape[1]} and {b.shape[1]}")
    out = np.empty((len(a), len(b)))
    rows = max(1, _BLOCK // max(1, len(b) * a.shape[1]))
    for i in range(0, len(a), rows):
        x = a[i:i + rows, None, :]
        den = x + b[None]
        num = (x - b[None]) ** 2
        out[i:i + rows] = np.sum(np.divide(num, den, out=np.zeros_like(num), where=den > 0), axis=2)
    return out


def exp_chi2_kernel(a, b, gamma: float) -> np.ndarray:
    """``exp(-gamma * chi2_distance(a, b))`` (N, M), equation 5; ``gamma`` > 0."""
    if not (np.isfinite(gamma) and gamma > 0):
        raise InvalidArgument(f"gamma must be a positive number, got {gamma!r:.20}")
    return np.exp(-float(gamma) * chi2_distance(a, b))


def hermans_kernel(a, b, gamma_local: float, gamma_global: float, weight_local: float = 0.3,
                   weight_global: float = 0.7) -> np.ndarray:
    """The paper's kernel (N, M) between 96-dim features ``a`` (N, 96) and ``b`` (M, 96):
    ``weight_local * K_local + weight_global * K_global``, each an exponential chi-squared kernel
    on its part (the first 36 values are local, the last 60 global)."""
    a, b = _histograms(a, "a"), _histograms(b, "b")
    if a.shape[1] != FEATURE_DIM or b.shape[1] != FEATURE_DIM:
        raise InvalidArgument(f"features must have {FEATURE_DIM} values, got {a.shape[1]} and {b.shape[1]}")
    if not (weight_local >= 0 and weight_global >= 0 and weight_local + weight_global > 0):
        raise InvalidArgument("kernel weights must be non-negative and not both zero")
    return (weight_local * exp_chi2_kernel(a[:, :LOCAL_DIM], b[:, :LOCAL_DIM], gamma_local)
            + weight_global * exp_chi2_kernel(a[:, LOCAL_DIM:], b[:, LOCAL_DIM:], gamma_global))
