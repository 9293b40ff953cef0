"""Proxy EPDMS: NAVSIM v2's extended PDM score, adapted to highway-env (docs/DESIGN.md section 4).

Data flow: :func:`score_plans` converts plans to the world frame, simulates every row with the tracker
(:mod:`editwm_env.core.tracker`), computes the nine components -- one module per concept: :mod:`.collision` (NC),
:mod:`.drivable` (DAC), :mod:`.direction` (DDC), :mod:`.traffic_lights` (TL), :mod:`.progress` (EP), :mod:`.ttc`
(TTC), :mod:`.lane_keeping` (LK), :mod:`.comfort` (HC, EC) on the geometry of :mod:`.geometry` -- applies the
human filter and combines them in :mod:`.epdms`. Thresholds live in :class:`MetricConfig`. The forecast is one
future shared by every plan or one future per plan (plan r scored against future r; :mod:`editwm_env.forecast.base`,
the only forecast module imported here: scoring given arrays needs no highway-env).

Where this proxy departs from NAVSIM v2, and why:

* **Ego reference point.** NAVSIM's states are at the rear axle; highway-env's box is centred on its position, so
  the ego centre is the reference of every bearing test (ahead / behind) and of progress, DDC and LK.
* **Map.** Lane strips of highway-env's road network stand in for nuPlan's map polygons (lanes, connectors,
  roadblocks): drivable area = union of strips; "multiple lanes" = no single strip holds all four corners; the
  oncoming region = strips of opposite heading (NAVSIM: off every on-route polygon), as two-way roads need.
* **Route.** Progress is measured along the ego's current lane at t (its longitudinal coordinate, extended beyond
  the lane's ends) instead of NAVSIM's route centreline; LK uses the nearest lane centreline, with no intersection
  exemption (highway-env's LK-relevant scenes have none).
* **EP pool.** The normaliser is the best progress among the candidates and the expert with a non-zero multiplier
  product; progress is not scaled by the product (NAVSIM v1 scales it, so DDC = 0.5 halves it), and when the best
  is <= 5 m every row's EP is 1. Extra plans are scored with the same normaliser and never set it.
* **TTC ignore list.** Objects touched without fault by NC are ignored by TTC from the contact on; NAVSIM's TTC
  only shares the log's pre-existing collisions. TTC counts vehicles only (static obstacles are for NC).
* **Comfort inputs.** The "state" acceleration and yaw rate are central differences of speed and heading
  (our states have no acceleration), lateral acceleration is speed x yaw rate, and the acceleration smoothing
  window is 7 instead of nuPlan's 8 (odd windows keep the filter centred). No rounding to 8 decimals.
* **TL** is always 1: highway-env has no traffic lights.
* **Contact rule.** :attr:`MetricConfig.contact_rule` 'highway_env' counts, besides box overlap at the 10 Hz states
  (NAVSIM), highway-env's own crash criterion: boxes that will intersect within the next 0.1 s at constant
  velocity, tested on the four box axes (:mod:`.collision`), so that NC = 1 means no simulator crash against the
  forecast.
* **Human filter rule.** :func:`score_plans` filters only when told the ego's state is the expert's own
  (``apply_human_filter``; NAVSIM filters original log frames only); the env decides per decision from
  ``EnvConfig.human_filter``.
"""

from editwm_env.metrics.config import METRIC_VERSION, MetricConfig
from editwm_env.metrics import epdms as _epdms_module  # before the function epdms takes the name
from editwm_env.metrics.epdms import (
    COMPONENTS,
    FILTERED,
    INDEX,
    MULTIPLIERS,
    WEIGHTED,
    epdms,
    human_filter,
    multiplier_product,
    weighted_mean,
)
from editwm_env.metrics.score import PlanScores, RowDetails, ScoringInputs, score_plans

__all__ = [
    "METRIC_VERSION",
    "MetricConfig",
    *_epdms_module.__all__,
    "score_plans",
    "PlanScores",
    "RowDetails",
    "ScoringInputs",
]
