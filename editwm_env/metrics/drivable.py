"""DAC -- drivable area compliance: every corner of the ego box inside the union of lane strips at every state.

Lane strips have strict longitudinal bounds (no slack), unlike highway-env's ``on_road``; see
:meth:`editwm_env.core.roadmap.RoadMap.drivable`.
"""

from __future__ import annotations

import numpy as np

from editwm_env.metrics.geometry import EgoAreas

__all__ = ["drivable_area_compliance"]


def drivable_area_compliance(areas: EgoAreas) -> np.ndarray:
    """``areas.off_road (K, T)`` -> ``(K,)`` in {0, 1}: 0 if any corner is off the drivable area at any state."""
    return np.where(areas.off_road.any(axis=1), 0.0, 1.0)
