"""The privileged look-ahead: what the other road users will do while the plans are scored, and the expert plan.

One module per concept (the data flow of one decision, top to bottom):

* :mod:`.base` -- :class:`Forecast` (shared, or one future per plan), :class:`ExpertPlan`, the :class:`Forecaster`
  interface. Pure numpy: the only part :mod:`editwm_env.metrics` imports.
* :mod:`.expert` -- the expert driver (highway-env's IDM + MOBIL in the ego's place) and its intent.
* :mod:`.rollout` -- :func:`run_forecast`: a copy of the world rolled 4 s with the expert driving the ego; pruning.
* :mod:`.fast_road` -- the accelerated, bit-exact copy of highway-env's traffic loop the rollout runs on.
* :mod:`.forecasters` -- :class:`ExpertPlanner`, :class:`ExpertForecaster` and the name -> class registry
  :data:`FORECASTERS` behind the env's ``forecast`` config field.

The names below are re-exported here; everything but :mod:`.base` loads (with highway-env) on first use.
"""

from __future__ import annotations

import importlib

from editwm_env.forecast.base import ExpertPlan, Forecast, Forecaster, plan_from_states

__all__ = ["Forecast", "ExpertPlan", "Forecaster", "plan_from_states", "ExpertIntent", "ExpertVehicle",
           "make_expert", "run_forecast", "prune_radius", "max_position_error", "PRUNE_MARGIN", "HORIZON",
           "ExpertPlanner", "ExpertForecaster", "FORECASTERS", "make_forecaster"]

_LAZY = {
    "ExpertIntent": "expert", "ExpertVehicle": "expert", "make_expert": "expert",
    "run_forecast": "rollout", "prune_radius": "rollout", "max_position_error": "rollout",
    "PRUNE_MARGIN": "rollout", "HORIZON": "rollout",
    "ExpertPlanner": "forecasters", "ExpertForecaster": "forecasters", "FORECASTERS": "forecasters",
    "make_forecaster": "forecasters",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
