"""Synthetic images for the comparison tests."""


def noisy_pair(rng, h=60, w=80):
    """A reference B (values in [0.2, 2]) and its per-pixel variance of the mean, 1 % of B."""
    b = rng.uniform(0.2, 2.0, size=(h, w, 3))
    var_b = (0.01 * b) ** 2
    return b, var_b
