"""The test pass of the ablation (benchmarks.ablation): every (variant, seed) at its chosen lr selects from the
same candidates of the same test scenes, the world model running once per batch
(:func:`benchmarks.open_loop.evaluate_batch`), results cached per run and keyed by scenes and fingerprints."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate
from tqdm import tqdm

from agents.editwm import checkpoint
from agents.editwm.planner import Planner
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import load_world_model
from benchmarks import open_loop
from benchmarks.ablation.plan import AGENT, TEST_SUBSET_SEED, fingerprint
from benchmarks.ablation.runs import Run, failure
from editwm_env.io import JSONFileError, read_json, write_json
from editwm_env.metrics import COMPONENTS

__all__ = ["SeedStack", "load_planner", "evaluate_runs"]


class SeedStack:
    """The planners of one variant across training seeds: ``score`` returns every seed's scores stacked, (S, B, K),
    so :func:`benchmarks.open_loop.evaluate_batch` (one world-model pass per batch) scores all seeds at once and
    returns ``select.<agent>`` of shape (S, B)."""

    def __init__(self, planners: list[Planner]):
        self.planners = planners

    def score(self, z_hist, ego, candidates, futures=None) -> dict:
        return {"scores": torch.stack([p.score(z_hist, ego, candidates, futures=futures)["scores"]
                                       for p in self.planners])}


def load_planner(path: Path, variant: str, wm, bf16: bool) -> Planner:
    state, cfg = checkpoint.load(path)
    if "scorer" not in cfg:
        raise ValueError(f"{path} is not a scorer checkpoint (its config has no 'scorer')")
    if cfg.get("variant") != variant:
        raise ValueError(f"{path} holds a {cfg.get('variant')!r} scorer, expected {variant!r}")
    return Planner(Scorer.from_state(state, ScorerConfig(**cfg["scorer"])), variant,
                   None if variant == "nofuture" else wm, bf16=bf16)


def _cached(path: Path) -> dict | None:
    """A cache file's content; None when it is missing or unreadable (it is then recomputed)."""
    try:
        return read_json(path)
    except JSONFileError:
        return None


def _collate(ds, idx: np.ndarray) -> dict:
    """The scenes ``idx`` as one batch of open_loop's ITEM_KEYS (as benchmarks.open_loop.main collates them)."""
    items = [ds[int(j)] for j in idx]
    return default_collate([{k: item[k] for k in open_loop.ITEM_KEYS} for item in items])


def evaluate_runs(runs: list[Run], args, failures: list[dict], load=load_planner
                  ) -> tuple[dict[tuple[str, int], dict], dict]:
    """Test results of every run (variant, seed) -> {"scenes", "EPDMS", "selected", "predicted", "components"}
    (per-scene lists) and the per-scene references (oracle, pool mean, expert, world-model MSEs), from the cache
    where its key matches, else from one pass over the test scenes that runs the world model once per batch.
    Evaluations that raise are appended to ``failures``; a batch that fails before any scorer (data, world
    model) is left out of every run and recorded. ``load(path, variant, wm, bf16) -> Planner`` loads a run's
    planner (:func:`load_planner`)."""
    from editwm_env.metrics import METRIC_VERSION

    ds = open_loop.open_dataset(open_loop.Args(data=args.data, features=args.features, split=args.split))
    indices = open_loop.scene_subset(len(ds), args.max_test_scenes, TEST_SUBSET_SEED)
    if not len(indices):
        raise SystemExit(f"no scenes in split {args.split!r} of {args.data}")
    wm_path = Path(args.world_model)
    wm_sha = fingerprint(wm_path)
    base_key = {"split": args.split, "data": args.data, "features": args.features, "scenes": int(len(indices)),
                "scenes_sha256": hashlib.sha256(np.asarray(indices, np.int64).tobytes()).hexdigest()[:16],
                "metric_version": METRIC_VERSION}
    results: dict[tuple[str, int], dict] = {}
    todo: list[tuple[Run, dict]] = []
    for run in runs:
        try:
            key = {**base_key, "scorer_sha256": fingerprint(Path(run.checkpoint))}
            if run.variant != "nofuture":
                adapted_on = checkpoint.load_config(run.checkpoint).get("world_model_sha256")
                if adapted_on != wm_sha:
                    raise ValueError(f"{run.checkpoint} was adapted on world model {adapted_on}, the test pass uses "
                                     f"{args.world_model} ({wm_sha}): retrain it or pass its --world-model")
                key.update(world_model_sha256=wm_sha, bf16=args.bf16)
            cache = _cached(Path(run.dir) / f"test_{args.split}.json")
            if cache is not None and cache.get("key") == key:
                results[(run.variant, run.seed)] = {**cache["result"], "cached": True}
            else:
                todo.append((run, key))
        except Exception as e:
            failures.append(failure("evaluate", run, e))
    ref_path = Path(args.out) / f"test_{args.split}_references.json"
    ref_key = {**base_key, "world_model_sha256": wm_sha, "bf16": args.bf16}
    refs = _cached(ref_path)
    if refs is not None and refs.get("key") == ref_key and not todo:
        return results, refs["result"]
    if wm_sha is None:
        raise SystemExit(f"world model {wm_path} not found (--world-model)")
    wm = load_world_model(wm_path)[0].eval()
    members: dict[str, list[tuple[Run, dict, Planner]]] = {}
    for run, key in todo:
        try:
            members.setdefault(run.variant, []).append((run, key, load(Path(run.checkpoint), run.variant, wm,
                                                                         args.bf16)))
        except Exception as e:
            failures.append(failure("evaluate", run, e))
    new = {(r.variant, r.seed): {"scenes": [], "EPDMS": [], "selected": [], "predicted": [],
                                 "components": {c: [] for c in COMPONENTS}}
           for ms in members.values() for r, _, _ in ms}
    ref = {"scenes": [], "oracle_EPDMS": [], "pool_mean_EPDMS": [], "expert_EPDMS": [], "mse_normal": [],
           "mse_editwm": []}
    batch_failures: list[dict] = []
    n_batches = math.ceil(len(indices) / args.test_batch_size)
    bar = tqdm(range(n_batches), desc=f"ablation test ({args.split})", unit="batch", disable=not args.progress)
    for i in bar:
        idx = indices[i * args.test_batch_size:(i + 1) * args.test_batch_size]
        try:
            batch = _collate(ds, idx)
            out = _evaluate_batch(members, wm, batch, args.bf16, failures, i)
        except Exception as e:  # the data or the world model: these scenes are left out of every run
            batch_failures.append({"batch": i, "scenes": len(idx), "first_scene": int(idx[0]),
                                   "last_scene": int(idx[-1]), "error": f"{type(e).__name__}: {e}"})
            continue
        epdms, labels = batch["epdms"].double().numpy(), batch["labels"].double().numpy()  # (B, K), (B, K, 9)
        rows = np.arange(len(idx))
        ref["scenes"] += idx.tolist()
        ref["oracle_EPDMS"] += epdms.max(1).tolist()
        ref["pool_mean_EPDMS"] += epdms.mean(1).tolist()
        ref["expert_EPDMS"] += batch["expert_epdms"].double().numpy().tolist()
        ref["mse_normal"] += out["mse_normal"].astype(np.float64).tolist()
        ref["mse_editwm"] += out["mse_editwm"].astype(np.float64).tolist()
        for variant, ms in members.items():
            sel, scores = out[f"select.{AGENT[variant]}"], out[f"scores.{AGENT[variant]}"]  # (S, B), (S, B, K)
            for s, (run, _, _) in enumerate(ms):
                k = sel[s]
                r = new[(run.variant, run.seed)]
                r["scenes"] += idx.tolist()
                r["selected"] += k.tolist()
                r["EPDMS"] += epdms[rows, k].tolist()
                r["predicted"] += scores[s][rows, k].astype(np.float64).tolist()
                for c, col in zip(COMPONENTS, labels[rows, k].T):
                    r["components"][c] += col.tolist()
        bar.set_postfix(failed_batches=len(batch_failures))
    bar.close()
    complete = not batch_failures
    for variant, ms in members.items():
        for run, key, _ in ms:
            results[(run.variant, run.seed)] = {**new[(run.variant, run.seed)], "cached": False}
            if complete:
                write_json(Path(run.dir) / f"test_{args.split}.json",
                           {"key": key, "result": new[(run.variant, run.seed)]}, indent=1, default=float)
    for f in batch_failures:
        failures.append({"phase": "evaluate", "variant": None, "lr": None, "seed": None,
                         "error": f"test batch {f['batch']} (scenes {f['first_scene']}..{f['last_scene']}) failed "
                                  f"for every run: {f['error']}", "batch": f["batch"]})
    if complete:
        write_json(ref_path, {"key": ref_key, "result": ref}, indent=1, default=float)
    return results, ref


def _evaluate_batch(members: dict, wm, batch: dict, bf16: bool, failures: list[dict], batch_index: int) -> dict:
    """open_loop.evaluate_batch on every member; when it raises, the world model and data are checked alone (a
    failure there propagates), then each run alone: runs that fail are recorded and dropped from ``members``, and
    the batch is scored again with the rest."""
    stacks = lambda: {AGENT[v]: SeedStack([p for _, _, p in ms]) for v, ms in members.items() if ms}  # noqa: E731
    try:
        return open_loop.evaluate_batch(stacks(), wm, batch, bf16)
    except Exception:
        open_loop.evaluate_batch({}, wm, batch, bf16)  # raises if the batch itself is bad
    for variant in list(members):
        for member in list(members[variant]):
            try:
                open_loop.evaluate_batch({AGENT[variant]: SeedStack([member[2]])}, wm, batch, bf16)
            except Exception as e:
                failures.append({**failure("evaluate", member[0], e), "batch": batch_index})
                members[variant].remove(member)
        if not members[variant]:
            del members[variant]
    return open_loop.evaluate_batch(stacks(), wm, batch, bf16)
