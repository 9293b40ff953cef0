"""The scenario registry: each scenario's name, Gymnasium id, data label, scene defaults, builder and rules.

This is the one place that knows which scenarios exist. The env (its defaults and checks), the config check of
``scene.scenario``, the data collector (the data label), the closed-loop and speed benchmarks and the planner
latency command all ask it. A scenario is one module holding a builder and one :func:`register_scenario` call
(see :mod:`editwm_env.scenarios.highway`); registering also registers its Gymnasium id, so ``gym.make(env_id)``
works right away::

    from editwm_env.scenarios import register_scenario

    def build_ring(world):  # world: a SceneWorld; set world.road, then world.place_ego(...), world.populate(...)
        ...

    register_scenario("ring", env_id="EditWM/Ring-v0", label=3, builder=build_ring, defaults={"lanes": 2})

Worker processes that the runners spawn (``--workers`` > 1) start from a fresh interpreter: a scenario registered
at run time is known there only if its module is imported there too, e.g. because a package it belongs to is.

This module imports neither highway-env nor the env, so ``import editwm_env`` (which registers the ids) stays light.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from gymnasium.envs.registration import parse_env_id, register
from gymnasium.envs.registration import registry as gym_registry

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

__all__ = [
    "Scenario",
    "UnknownScenarioError",
    "register_scenario",
    "unregister_scenario",
    "get_scenario",
    "scenarios",
    "scenario_names",
    "env_ids",
    "ENV_ID_BY_NAME",
    "SCENE_DEFAULTS_BY_NAME",
]

ENTRY_POINT = "editwm_env.env:EditWMEnv"  # every scenario's id makes this env with kwargs {"scenario": name}


class UnknownScenarioError(LookupError):
    """A scenario name, env id or data label that is not registered."""


@dataclass(frozen=True)
class Scenario:
    """One registered scenario. Values are checked on construction (:class:`ValueError` saying what was expected)."""

    name: str
    """Short name used by ``scene.scenario`` and ``--scenarios``, e.g. 'highway' (no commas or spaces)."""
    env_id: str
    """Gymnasium id, 'Namespace/Name-vN', e.g. 'EditWM/Highway-v0'."""
    label: int
    """Data label: the integer stored as ``scenario`` in collected scenes (agents.data.collect) and read back by
    training and the open-loop evaluation. Never renumber one: data and checkpoints keep their meaning by it."""
    builder: Callable[[SceneWorld], None]
    """Builds the road and vehicles into a :class:`~editwm_env.scenarios.world.SceneWorld` being reset: sets
    ``world.road`` (``world.make_road(net)``), places the ego (``world.place_ego``) and traffic. All randomness from
    ``world.np_random``, drawn in a fixed order, so the same seed gives the same scene."""
    defaults: Mapping[str, Any] = field(default_factory=dict)
    """:class:`~editwm_env.config.SceneConfig` overrides of this scenario, e.g. ``{"lanes": 2}``; a user's config
    overrides them in turn. Unknown keys raise ``ConfigError`` when an env is made."""
    expert_lane_change: bool = True
    """Whether the expert may change lanes (MOBIL) when ``scene.expert_lane_change`` is None (the default)."""
    description: str = ""
    """One line for help texts."""
    forecasts: tuple[str, ...] = ()
    """The forecast modes (``config.forecast``) this scenario supports; empty: every registered one. An env made
    with another mode raises ``ConfigError`` at ``gym.make`` (e.g. 'reactive' models neither routes nor junction
    priorities)."""

    fixed: tuple[str, ...] = ()
    """:class:`~editwm_env.config.SceneConfig` fields this scenario's road and traffic do not read (highway-env fixes
    them, e.g. a junction's traffic speeds): an env made with a value other than the scenario's default raises
    ``ConfigError`` at ``gym.make`` instead of silently ignoring it (as do unknown names: checked there, so that
    registering never imports the config and its highway-env dependencies)."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or any(c in self.name for c in ", \t\n/"):
            raise ValueError(f"a scenario name must be a non-empty string without commas, spaces or '/' (command "
                             f"lines list scenarios comma-separated); got {self.name!r}")
        try:
            parse_env_id(self.env_id)
        except Exception as e:  # gymnasium raises its own Error type
            raise ValueError(f"scenario {self.name!r}: env_id must be a Gymnasium id such as 'EditWM/Highway-v0'; "
                             f"got {self.env_id!r} ({e})") from e
        if isinstance(self.label, bool) or not isinstance(self.label, int) or self.label < 0:
            raise ValueError(f"scenario {self.name!r}: label must be an int >= 0 (the data label), got {self.label!r}")
        if not callable(self.builder):
            raise ValueError(f"scenario {self.name!r}: builder must be a function of a SceneWorld, got "
                             f"{type(self.builder).__name__}")
        if not isinstance(self.defaults, Mapping) or "scenario" in self.defaults:
            raise ValueError(f"scenario {self.name!r}: defaults must be a dict of SceneConfig fields other than "
                             f"'scenario' (the name sets it); got {self.defaults!r}")
        object.__setattr__(self, "defaults", MappingProxyType(dict(self.defaults)))  # read-only, like the rest
        if isinstance(self.forecasts, str) or not all(isinstance(f, str) for f in self.forecasts):
            raise ValueError(f"scenario {self.name!r}: forecasts must be a tuple of forecast mode names, got "
                             f"{self.forecasts!r}")
        object.__setattr__(self, "forecasts", tuple(self.forecasts))
        if isinstance(self.fixed, str) or not all(isinstance(f, str) and f != "scenario" for f in self.fixed):
            raise ValueError(f"scenario {self.name!r}: fixed must be a tuple of SceneConfig field names other than "
                             f"'scenario'; got {self.fixed!r}")
        object.__setattr__(self, "fixed", tuple(self.fixed))

    def supports_forecast(self, mode: str) -> bool:
        """Whether an env of this scenario may use forecast ``mode`` (:attr:`forecasts`)."""
        return not self.forecasts or mode in self.forecasts

    def scene_overrides(self) -> dict[str, Any]:
        """The ``scene`` section that selects this scenario: ``{"scenario": name, **defaults}`` (a fresh dict)."""
        return {"scenario": self.name, **self.defaults}


_REGISTRY: dict[str, Scenario] = {}  # name -> scenario, in registration order


def register_scenario(name: str, *, env_id: str, label: int, builder: Callable[[SceneWorld], None],
                      defaults: Mapping[str, Any] | None = None, expert_lane_change: bool = True,
                      description: str = "", forecasts: tuple[str, ...] = (), fixed: tuple[str, ...] = ()) -> Scenario:
    """Register a scenario and its Gymnasium id (entry point ``editwm_env.env:EditWMEnv``). Returns it.

    Raises:
        ValueError: a field is malformed (see :class:`Scenario`), or the name, env id or label is already taken
            (by a registered scenario, or the id by another Gymnasium environment).
    """
    scenario = Scenario(name, env_id, label, builder, defaults or {}, expert_lane_change, description, forecasts,
                        fixed)
    for other in _REGISTRY.values():
        for attr in ("name", "env_id", "label"):
            if getattr(other, attr) == getattr(scenario, attr):
                raise ValueError(f"scenario {name!r}: {attr} {getattr(scenario, attr)!r} is taken by the registered "
                                 f"scenario {other.name!r}; pick another (unregister_scenario removes one)")
    if env_id in gym_registry:
        spec = gym_registry[env_id]
        if spec.entry_point != ENTRY_POINT or spec.kwargs.get("scenario") != name:
            raise ValueError(f"scenario {name!r}: the Gymnasium id {env_id!r} is already registered for "
                             f"{spec.entry_point} {spec.kwargs}; pick another id")
    else:
        # the episode length is part of the scene config (truncation happens inside the env)
        register(id=env_id, entry_point=ENTRY_POINT, kwargs={"scenario": name}, disable_env_checker=False)
    _REGISTRY[name] = scenario
    return scenario


def unregister_scenario(name: str) -> Scenario:
    """Remove a registered scenario and its Gymnasium id (e.g. a test's scenario). Returns it."""
    scenario = get_scenario(name)
    del _REGISTRY[scenario.name]
    gym_registry.pop(scenario.env_id, None)
    return scenario


def get_scenario(key: str | int) -> Scenario:
    """The registered scenario with this name ('merge'), env id ('EditWM/Merge-v0') or data label (1).

    Raises:
        UnknownScenarioError: nothing registered under ``key``; the message lists what is.
    """
    if isinstance(key, str):
        if key in _REGISTRY:
            return _REGISTRY[key]
        found = [s for s in _REGISTRY.values() if s.env_id == key]
    elif isinstance(key, int) and not isinstance(key, bool):
        found = [s for s in _REGISTRY.values() if s.label == key]
    else:
        found = []
    if not found:
        known = ", ".join(f"{s.name} ({s.env_id}, label {s.label})" for s in scenarios())
        raise UnknownScenarioError(f"unknown scenario {key!r}: expected a registered name, env id or data label; "
                                   f"registered: {known} (add one with editwm_env.scenarios.register_scenario)")
    return found[0]


def scenarios() -> tuple[Scenario, ...]:
    """Every registered scenario, by data label."""
    return tuple(sorted(_REGISTRY.values(), key=lambda s: s.label))


def scenario_names() -> tuple[str, ...]:
    """Names of the registered scenarios, by data label: ('highway', 'merge', 'two_way', then any added)."""
    return tuple(s.name for s in scenarios())


def env_ids() -> tuple[str, ...]:
    """Gymnasium ids of the registered scenarios, by data label."""
    return tuple(s.env_id for s in scenarios())


class _ByName(Mapping):
    """A live, read-only ``name -> value(scenario)`` view of the registry (it follows later registrations)."""

    def __init__(self, value: Callable[[Scenario], Any]) -> None:
        self._value = value

    def __getitem__(self, name: str) -> Any:
        if name not in _REGISTRY:
            raise KeyError(name)
        return self._value(_REGISTRY[name])

    def __iter__(self) -> Iterator[str]:
        return iter(scenario_names())

    def __len__(self) -> int:
        return len(_REGISTRY)

    def __repr__(self) -> str:
        return repr(dict(self))


ENV_ID_BY_NAME: Mapping[str, str] = _ByName(lambda s: s.env_id)
"""Live view name -> Gymnasium id, e.g. ``ENV_ID_BY_NAME["merge"] == "EditWM/Merge-v0"``."""
SCENE_DEFAULTS_BY_NAME: Mapping[str, dict[str, Any]] = _ByName(Scenario.scene_overrides)
"""Live view name -> the scene section selecting it, e.g. ``{"scenario": "merge", "lanes": 2}``."""
