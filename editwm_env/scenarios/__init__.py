"""Scenarios: the registry (:mod:`.registry`), one module per road (:mod:`.highway`, :mod:`.merge`,
:mod:`.two_way`, each a builder plus one registry entry), the event scenarios on the highway (:mod:`.cut_in`,
:mod:`.sudden_brake`, sharing :mod:`.events`), highway-env's junction with a routed ego (:mod:`.intersection`) and
the world they are built into (:mod:`.world`).

Importing this package registers the built-in scenarios and their Gymnasium ids. The world classes
(``SceneWorld``, ``EgoVehicle``, ``TrafficVehicle``, ``make_world``, ``LANE_WIDTH``) are loaded on first use, so
that registering does not import highway-env.
"""

from __future__ import annotations

import importlib
from typing import Any

from editwm_env.scenarios import highway, merge, two_way  # noqa: F401  (each registers its scenario)
from editwm_env.scenarios import cut_in, sudden_brake  # noqa: F401, I001  (labels 3, 4: after the roads)
from editwm_env.scenarios import intersection  # noqa: F401, I001  (label 5: highway-env's junction, a routed ego)
from editwm_env.scenarios import roundabout  # noqa: F401, I001  (label 6: highway-env's roundabout, a routed ego)
from editwm_env.scenarios import registry as _registry
from editwm_env.scenarios.registry import (
    ENV_ID_BY_NAME,
    SCENE_DEFAULTS_BY_NAME,
    Scenario,
    UnknownScenarioError,
    env_ids,
    get_scenario,
    register_scenario,
    scenario_names,
    scenarios,
    unregister_scenario,
)

_WORLD_NAMES = ("EgoVehicle", "RoutedEgoVehicle", "TrafficVehicle", "ScriptedVehicle", "SceneWorld", "make_world",
                "LANE_WIDTH")

__all__ = [*_registry.__all__, *_WORLD_NAMES]


def __getattr__(name: str) -> Any:
    """``from editwm_env.scenarios import SceneWorld`` etc.: the world module, imported on first use."""
    if name in _WORLD_NAMES:
        return getattr(importlib.import_module("editwm_env.scenarios.world"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
