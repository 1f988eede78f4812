"""The few statistics a sweep's summary and report need, in numpy and scipy alone (no statsmodels).

- `wilson`: the Wilson score interval of a pass rate (k of n), 95 % by default; it stays inside [0, 1] and is not
  degenerate at 0 or n passes (0 of 5 gives [0, 0.43], not [0, 0]).
- `spearman`: the rank correlation of two samples (average ranks for ties, so a 0/1 verdict is a valid sample) with a
  95 % interval from Fisher's z: atanh(rho) +- z * sqrt(1.06 / (n - 3)) (Fieller, Hartley and Pearson's variance for
  Spearman's rho). With many ties (a verdict) the interval is approximate.
- `logistic`: a logistic regression of the verdict on standardized keys (each key minus its mean, over its standard
  deviation: a coefficient is the change in log-odds of passing per standard deviation of that key, the others held),
  fitted by Newton's method (IRLS), with Wald 95 % intervals from the inverse Fisher information. When the verdict is
  separable by the keys (a grid whose edge is clean, the common case) the maximum-likelihood coefficients are infinite:
  the fit then adds a ridge penalty of RIDGE on the coefficients (not the intercept), says `separated`, and its
  coefficients only give directions and an order, not sizes.
- `sample_member`: whether a member is in the summary's bounded sample (a hash of its number, so the sample is the same
  whatever order the chunks finish in, and does not alias with a grid's period).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import stats as sps

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
RIDGE = 1.0  # penalty on the standardized coefficients, used only when the verdict is separable
SEPARATED_COEF = 8.0  # an unpenalized coefficient beyond this (log-odds per standard deviation) means separation


def wilson(k: Any, n: Any, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """The Wilson score interval (lo, hi) of k passes in n trials, elementwise; NaN where n is 0."""
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        denom = 1.0 + z * z / n
        centre = (p + z * z / (2 * n)) / denom
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
        lo, hi = np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)
    # exact at the ends: 0 passes has lower bound 0, n passes upper bound 1 (rounding could leave 1e-17)
    lo, hi = np.where(k <= 0, 0.0, lo), np.where(k >= n, 1.0, hi)
    return np.where(n > 0, lo, np.nan), np.where(n > 0, hi, np.nan)


def spearman(x: np.ndarray, y: np.ndarray, z: float = Z95) -> dict[str, Any] | None:
    """Spearman's rho of x and y with its Fisher-z interval and n; None if fewer than 4 pairs or either is constant."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    n = len(x)
    if n < 4 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    rx, ry = sps.rankdata(x), sps.rankdata(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    rho = float(np.dot(rx, ry) / math.sqrt(np.dot(rx, rx) * np.dot(ry, ry)))
    rho = max(-1.0, min(1.0, rho))
    if abs(rho) >= 1.0:
        lo = hi = rho
    else:
        half = z * math.sqrt(1.06 / (n - 3))
        zr = math.atanh(rho)
        lo, hi = math.tanh(zr - half), math.tanh(zr + half)
    return {"rho": rho, "ci": [lo, hi], "n": n}


def _newton(x: np.ndarray, y: np.ndarray, ridge: float, iterations: int = 100) -> tuple[np.ndarray, np.ndarray, bool]:
    """Penalized maximum likelihood of the logistic model by Newton's method: (beta, covariance, converged)."""
    p = x.shape[1]
    penalty = np.full(p, ridge)
    penalty[0] = 0.0  # the intercept is not penalized
    beta = np.zeros(p)
    converged = False
    for _ in range(iterations):
        eta = x @ beta
        mu = 1.0 / (1.0 + np.exp(-np.clip(eta, -35.0, 35.0)))
        w = np.maximum(mu * (1.0 - mu), 1e-12)
        grad = x.T @ (y - mu) - penalty * beta
        hess = (x * w[:, None]).T @ x + np.diag(penalty)
        step = np.linalg.solve(hess, grad)
        beta = beta + step
        if np.max(np.abs(step)) < 1e-9 or np.max(np.abs(beta)) > 50.0:
            converged = bool(np.max(np.abs(step)) < 1e-9)
            break
    eta = x @ beta
    mu = 1.0 / (1.0 + np.exp(-np.clip(eta, -35.0, 35.0)))
    w = np.maximum(mu * (1.0 - mu), 1e-12)
    cov = np.linalg.pinv((x * w[:, None]).T @ x + np.diag(penalty))
    return beta, cov, converged


def logistic(keys: dict[str, np.ndarray], passed: np.ndarray, z: float = Z95) -> dict[str, Any] | None:
    """The verdict's logistic regression on the standardized keys (those that vary): per key its coefficient (log-odds
    of passing per standard deviation) and Wald interval; `separated` if the verdict is separable (see the module).
    None if every member has the same verdict or no key varies."""
    y = np.asarray(passed, dtype=float)
    varying = {k: np.asarray(v, dtype=float) for k, v in keys.items() if len(v) and np.ptp(np.asarray(v, dtype=float)) > 0}
    if not varying or len(y) < 3 or y.min() == y.max():
        return None
    cols = [np.ones(len(y))]
    for v in varying.values():
        cols.append((v - v.mean()) / v.std())
    x = np.column_stack(cols)
    beta, cov, converged = _newton(x, y, 0.0)
    separated = not converged or bool(np.max(np.abs(beta[1:])) > SEPARATED_COEF)
    if separated:
        beta, cov, converged = _newton(x, y, RIDGE)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return {
        "separated": separated,
        "ridge": RIDGE if separated else 0.0,
        "converged": converged,
        "intercept": float(beta[0]),
        "coef": {k: {"coef": float(beta[i + 1]), "ci": [float(beta[i + 1] - z * se[i + 1]), float(beta[i + 1] + z * se[i + 1])]}
                 for i, k in enumerate(varying)},
    }


def sample_members(members: np.ndarray, stride: int) -> np.ndarray:
    """sample_member for an array of member numbers at once (uint64 arithmetic wraps as the 64-bit masks do)."""
    m = np.asarray(members).astype(np.uint64)
    if stride <= 1:
        return np.ones(m.shape, dtype=bool)
    with np.errstate(over="ignore"):
        h = m + np.uint64(0x9E3779B97F4A7C15)
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return (h ^ (h >> np.uint64(31))) % np.uint64(stride) == 0


def sample_member(member: int, stride: int) -> bool:
    """Whether member `member` is in a sample of about 1 in `stride` members: splitmix64 of its number, mod stride."""
    if stride <= 1:
        return True
    h = (member + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
    h = ((h ^ (h >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    h = ((h ^ (h >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return (h ^ (h >> 31)) % stride == 0
