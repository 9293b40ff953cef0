"""TL -- traffic light compliance. highway-env has no traffic lights, so TL is 1; it is kept so that the formula
and the nine-column tables match NAVSIM."""

from __future__ import annotations

import numpy as np

__all__ = ["traffic_light_compliance"]


def traffic_light_compliance(states: np.ndarray) -> np.ndarray:
    """``states (K, T, 4)`` -> ``(K,)`` ones."""
    return np.ones(states.shape[0])
