"""Independent numpy/scipy references for the H-integral L(n, alpha, beta1, beta2) (tests only).

None of this shares code with the kernels. Notation as in docs/design.md §1: sigma = sin(alpha),
k = cos(alpha), and the arc-length variable lambda with tan(lambda) = sigma * tan(beta), in which

    L = sigma * int_{lambda1}^{lambda2} S(lambda) dlambda,   S = sum_{i=0}^{n} u^i / (1 + u) with
    u = k cos(lambda)  (i.e. (1 - u^(n+1)) / (1 - u^2)).

* :func:`L_horizon` -- (beta1, beta2) = (0, pi/2), any n:
  L = (pi/2) * I_{sin^2 alpha}(1/2, (n+1)/2), the regularized incomplete beta function.
* :func:`L_sum` -- any interval, positive-term finite sums (no binomial cancellation):
  odd n (m = (n+1)/2 an integer):  L = sigma * sum_{j<m} k^(2j) int cos^(2j)(lambda) dlambda;
  even n:  L = 2 atan(tan(alpha/2) tan(lambda/2)) | + sigma * sum_{j<n/2} k^(2j+1) int cos^(2j+1).
  The integrals of cos^p use the forward recurrence I_p = [cos^(p-1) sin]/p + (p-1)/p I_{p-2}.
"""
import numpy as np
from scipy.special import betainc

HALF_PI = np.pi / 2


def L_horizon(n, alpha):
    """L(n, alpha, 0, pi/2) from scipy's regularized incomplete beta (good to ~4e-13)."""
    n = np.asarray(n, dtype=np.float64)
    s2 = np.sin(np.asarray(alpha, dtype=np.float64)) ** 2
    return HALF_PI * betainc(0.5, (n + 1) / 2, s2)


def _lam(sigma, beta, horizon):
    return np.where(horizon, HALF_PI, np.arctan2(sigma * np.sin(beta), np.cos(beta)))


def L_sum(n, alpha, beta1, beta2, horizon=None):
    """L(n, alpha, beta1, beta2) by the positive-term sums (numpy float64, broadcasting).

    ``n`` must be a single integer. ``horizon`` (bool array, default ``beta2 >= pi/2``) marks an
    upper limit of exactly pi/2.
    """
    n = int(n)
    alpha, beta1, beta2 = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64)
                                                for x in (alpha, beta1, beta2)))
    if horizon is None:
        horizon = beta2 >= HALF_PI
    sigma, k = np.sin(alpha), np.cos(alpha)
    l1 = _lam(sigma, beta1, np.zeros_like(horizon))
    l2 = _lam(sigma, beta2, horizon)
    s1, c1 = np.sin(l1), np.cos(l1)
    s2, c2 = np.where(horizon, 1.0, np.sin(l2)), np.where(horizon, 0.0, np.cos(l2))
    if n % 2 == 1:
        p, Ip, total = 0, l2 - l1, np.zeros_like(alpha)   # I_0
        kp = np.ones_like(alpha)
        for j in range((n + 1) // 2):
            if j > 0:
                p = 2 * j
                Ip = (c2 ** (p - 1) * s2 - c1 ** (p - 1) * s1) / p + (p - 1) / p * Ip
                kp = kp * k * k
            total = total + kp * Ip
        return sigma * total
    t = np.tan(alpha / 2)
    head = 2 * (np.arctan(t * np.where(horizon, 1.0, np.tan(l2 / 2))) - np.arctan(t * np.tan(l1 / 2)))
    Ip = s2 - s1          # I_1
    kp = k.copy()
    total = kp * Ip
    for j in range(1, n // 2):
        p = 2 * j + 1
        Ip = (c2 ** (p - 1) * s2 - c1 ** (p - 1) * s1) / p + (p - 1) / p * Ip
        kp = kp * k * k
        total = total + kp * Ip
    return head + sigma * total


def rel_err(L, ref):
    """|L / ref - 1| with 0/0 counted as exact."""
    L, ref = np.asarray(L, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    return np.where(ref == 0, np.abs(L), np.abs(L - ref) / np.where(ref == 0, 1, ref))
