"""Golden self-test: score a fixed set of scenes shipped in the repository and compare with stored values.

    python -m editwm_env.metrics.golden            # exit 1 on any difference
    python -m editwm_env.metrics.golden --regenerate   # only after an intended metric change (bump METRIC_VERSION)

The scenes (``golden_scenes.npz`` beside this file) are decision points recorded from the environments through
their public ``EditWMEnv.scoring_inputs()`` -- candidates, ego state and history, the (shared) forecast, the
previous plan and the road network (highway-env's lane configs, as JSON) -- together with the scores that
``score_plans`` gave when they were recorded. Scoring is a pure
function of those inputs, so any difference means a metric rule, the tracker or a dependency (numpy, highway-env's
lane geometry) changed the numbers: the day a dependency upgrade moves a score, this fails loudly.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from editwm_env.forecast.base import Forecast
from editwm_env.metrics.config import METRIC_VERSION
from editwm_env.metrics.score import score_plans
from editwm_env.core.roadmap import RoadMap

__all__ = ["GOLDEN_PATH", "load_scenes", "check", "regenerate"]

GOLDEN_PATH = Path(__file__).with_name("golden_scenes.npz")
_FORECAST_FIELDS = ("xy", "heading", "speed", "length", "width", "kind", "expert_states")
_OUTPUTS = ("raw", "filtered", "epdms", "epdms_raw", "expert_raw", "expert_epdms", "states")
# (env id, seed, decisions to drive with the expert before recording)
_SOURCES = (("EditWM/Highway-v0", 1, 3), ("EditWM/Highway-v0", 2, 10), ("EditWM/Merge-v0", 1, 14),
            ("EditWM/Merge-v0", 3, 6), ("EditWM/TwoWay-v0", 1, 4), ("EditWM/TwoWay-v0", 2, 12))


def _network(config_json: str):
    from highway_env.road.road import RoadNetwork

    return RoadNetwork.from_config(json.loads(config_json))


def load_scenes(path: Path = GOLDEN_PATH) -> tuple[list[dict], dict]:
    """The stored scenes (inputs of score_plans) and their expected outputs, and the file's metadata."""
    if not path.exists():
        raise FileNotFoundError(f"golden scenes not found at {path}; run `python -m editwm_env.metrics.golden "
                                "--regenerate` to record them")
    data = np.load(path, allow_pickle=False)
    meta = json.loads(str(data["meta"]))
    scenes = []
    for i in range(meta["count"]):
        g = {k[len(f"{i}/"):]: data[k] for k in data.files if k.startswith(f"{i}/")}
        forecast = Forecast(**{f: g[f"forecast.{f}"] for f in _FORECAST_FIELDS})
        prev = g["prev_states"] if g["has_prev"] else None
        inputs = dict(plans_ego=g["plans_ego"], ego_state=g["ego_state"], history=g["history"], forecast=forecast,
                      roadmap=RoadMap.from_network(_network(str(g["network"]))), prev_states=prev)
        scenes.append({"name": str(g["name"]), "inputs": inputs,
                       "expected": {k: g[f"expected.{k}"] for k in _OUTPUTS}})
    return scenes, meta


def check(path: Path = GOLDEN_PATH, verbose: bool = True) -> list[str]:
    """Score every stored scene; return the differences found (empty: all equal)."""
    scenes, meta = load_scenes(path)
    problems = []
    if meta["metric_version"] != METRIC_VERSION:
        problems.append(f"golden scenes were recorded with metric version {meta['metric_version']!r}, the code is "
                        f"{METRIC_VERSION!r}: regenerate them together with the version bump")
    for scene in scenes:
        out = score_plans(**scene["inputs"])
        for key, want in scene["expected"].items():
            got = np.asarray(getattr(out, key))
            # discrete components must match exactly; continuous values to the last bits of float64
            if not np.allclose(got, want, rtol=0.0, atol=1e-9):
                diff = np.abs(got - want)
                problems.append(f"{scene['name']}: {key} differs (max |diff| {diff.max():.3g} at "
                                f"{np.unravel_index(diff.argmax(), diff.shape)})")
        if verbose:
            print(f"{scene['name']:28s} oracle {out.epdms.max():.4f}  expert {float(out.expert_epdms):.4f}  "
                  f"mean {out.epdms.mean():.4f}")
    return problems


def regenerate(path: Path = GOLDEN_PATH) -> None:
    """Record the scenes from the environments and store them with their current scores (atomically)."""
    import gymnasium as gym

    import editwm_env  # noqa: F401

    arrays: dict[str, np.ndarray] = {}
    for i, (env_id, seed, drive) in enumerate(_SOURCES):
        env = gym.make(env_id, config={"action_mode": "trajectory", "render_cameras": False}).unwrapped
        obs, info = env.reset(seed=seed)
        for _ in range(drive):
            obs, *_, info = env.step(info["expert_plan"])
        scene = env.scoring_inputs()
        inputs = dict(plans_ego=scene.plans_ego, ego_state=scene.ego_state, history=scene.history,
                      forecast=scene.forecast, prev_states=scene.prev_states)
        out = score_plans(roadmap=scene.roadmap, **inputs)
        p = f"{i}/"
        arrays[p + "name"] = np.array(f"{env_id.split('/')[1]} seed {seed} step {drive}")
        for k in ("plans_ego", "ego_state", "history"):
            arrays[p + k] = np.asarray(inputs[k])
        arrays[p + "has_prev"] = np.array(inputs["prev_states"] is not None)
        arrays[p + "prev_states"] = np.zeros((41, 4)) if inputs["prev_states"] is None else inputs["prev_states"]
        arrays[p + "network"] = np.array(json.dumps(env.world.road.network.to_config()))
        for f in _FORECAST_FIELDS:
            arrays[p + f"forecast.{f}"] = np.asarray(getattr(inputs["forecast"], f))
        for k in _OUTPUTS:
            arrays[p + f"expected.{k}"] = np.asarray(getattr(out, k))
        env.close()
    arrays["meta"] = np.array(json.dumps({"metric_version": METRIC_VERSION, "count": len(_SOURCES)}))
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    print(f"recorded {len(_SOURCES)} scenes to {path}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog="Exit status 1 on any difference.")
    p.add_argument("--regenerate", action="store_true", help="record the scenes again and store today's scores")
    p.add_argument("--path", type=Path, default=GOLDEN_PATH, help="the golden file")
    args = p.parse_args(argv)
    if args.regenerate:
        regenerate(args.path)
        return 0
    problems = check(args.path)
    for line in problems:
        print("DIFFERENCE:", line, file=sys.stderr)
    print("golden self-test:", "FAILED" if problems else "all scores identical")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
