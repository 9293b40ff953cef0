"""Collect the training data: expert-driven episodes, their camera frames, and one labelled scene per decision.

    python -m agents.data.collect --preset debug --out data/debug
    python -m agents.data.collect --preset default --out data/default --workers 2
    python -m agents.data.collect --preset default --out data/default --backend ray --workers 8   # a local Ray
    python -m agents.data.collect --preset default --out data/default --backend ray --address auto  # a cluster

The expert (IDM/MOBIL, :class:`agents.ExpertAgent`) drives every episode in trajectory mode with
``privileged_info=True``. Episodes are split by seed into world-model **fit** (seeds 0 ..), **val** (5000 ..) and a
held-out **test** set (9000 ..); the closed-loop benchmark uses seeds >= 10 000, which are never collected. Splits
share no episode, hence no frame.

Layout of ``--out`` (one shard = one episode)::

    manifest.json                          counts, sizes, exact env config, args, metric version, checksums
    collect_stats.json                     wall time and throughput of the last run (not part of the data)
    checksums.jsonl                        while unfinished: the SHA-256 of each shard, from the run that wrote it
    <split>/<scenario>-<seed:05d>.safetensors

A shard stores the episode's frames once and the scenes as arrays indexing into them (S scenes, T frames,
V = 4 views, K = 96 candidates)::

    frames         uint8   (T, V, H, W, 3)  2 Hz, from the oldest warm-up history frame (index 0) on
    hist_index     int64   (S,)  index of the newest history frame of the scene (history = hist_index-3 .. hist_index)
    future_index   int64   (S,)  index of the frame 4 s later (= hist_index + 8): the world model's target
    ego            float32 (S, 8)        obs["ego"] (EGO_FIELDS)
    expert_future  float32 (S, 8, 3)     the *realised* next 4 s, ego frame at the scene's decision (the expert's
                                         in expert-driven data; with a --driver, whoever drove)
    expert_plan    float32 (S, 8, 3)     the expert's forecast plan (info["expert_plan"]), ego frame
    candidates     float32 (S, K, 8, 3)  obs["candidates"]
    labels         float32 (S, K, 9)     sub-scores after the human filter, order NC, DAC, DDC, TL, EP, TTC, LK, HC, EC
    labels_raw     float32 (S, K, 9)     sub-scores before the filter
    epdms          float32 (S, K)
    expert_scores  float32 (S, 9)        the expert plan's raw sub-scores
    expert_epdms   float32 (S,)
    ego_state_world float64 (S, 4)       world (x, y, heading, speed) at the decision
    expert_state   int64   (S,)          1 where the state is the expert's own (every plan so far the expert's):
                                         the labels are filtered there (info["human_filter_applied"])
    expert_acted   int64   (S,)          1 where the expert's plan executed at this decision
    scenario, seed, step  int64 (S,)     scenario's data label (Scenario.label), episode seed, decision index
    depth          uint8   (T, V, H, W)  with --depth only: every frame's road-user depth, :func:`depth_code`
    facts          float32 (T, F)        with --facts only: every frame's traffic facts (agents.data.facts,
                                         FACT_NAMES order; NaN where absent and for the 3 oldest warm-up frames)
    cf_index       int64   (S, C)        with --counterfactuals C only: the candidates with a counterfactual future
    cf_frames      uint8   (S, C, V, H, W, 3)  their views 4 s ahead (EditWMEnv.future_views, reactive forecast)
    cf_per_plan    int64   (S,)          1 where those views' other vehicles are each plan's own (reactive) future,
                                         0 where the forecast does not model the road (the expert's shared future)
    has_future     int64   (S,)          with --keep-unfinished only: 0 for a decision without a complete 4 s future
                                         (an episode's last ones, those before a collision; expert_future NaN,
                                         future_index -1): scorer labels only, never a world-model target

On-policy (DAgger) data: ``--driver AGENT --round R [--expert-mix BETA]`` lets an agent drive (the expert takes
a decision with probability BETA), fit episodes only, seeds R x 1000 ..; a separate ``--out`` per round.

A scene is a decision t whose 8 following steps completed (so its realised 4 s and its frame 4 s later exist): an
episode of D decisions gives D - 7 scenes (53 for 30 s), fewer when a collision ends it early.

Resumable: a shard is written to a temporary name, hashed, its checksum appended to ``checksums.jsonl``, then renamed,
so it is either complete or absent and always has the record of the run that wrote it. A rerun deletes the
temporaries an interrupted run left, checks every existing shard against its record (the manifest's or the
journal's, agents.data.integrity): one that does not match or has none is reported and collected again; the others
are skipped (after checking they were collected with the same config). The manifest takes its checksums from those
records, never from hashing a file this run did not write, and the journal is removed once the manifest is written.
An interrupted-then-resumed collection is byte-identical to an uninterrupted one.

Where episodes run (agents.backends): ``--workers N`` spawned processes, each writing its shards (Ctrl-C stops them
within about a second; the shards finished so far stay), or ``--backend ray``: one Ray task per episode (one CPU),
retried twice where its worker dies, its arrays returned to this command, which writes the shard; an episode that
fails for good is reported and left for the next run. The data are the same on every backend.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

from safetensors.numpy import save_file
from tqdm import tqdm

from agents import backends
from agents.base import EnvConfigConflict, merge_env_config
from agents.baselines import ExpertAgent
from agents.cli import dataclass_cli, parse_config, parse_scenarios, run_cli
from agents.data.episode import CF_FORECAST, FUTURE_STEPS, collect_episode, depth_code, make_driver
from agents.data.integrity import (JOURNAL, append_journal, clean_temporaries, file_sha256, recorded_checksums,
                                   repair_journal, unverified)
from agents.data.manifest import (FORMAT, META_KEY, build_manifest, env_source_hash, full_configs, shard_meta,
                                  shard_name, weights_hash)
from agents.editwm.presets import get_preset
from editwm_env.io import write_json
from editwm_env.scenarios import get_scenario, scenario_names

__all__ = ["Args", "SPLIT_SEED_START", "BENCHMARK_SEED_START", "FORMAT", "FUTURE_STEPS", "collect_episode",
           "depth_code", "make_driver", "dataclass_cli", "episode_jobs", "env_config", "shard_name", "file_sha256",
           "main"]  # FUTURE_STEPS, collect_episode, depth_code, make_driver: from agents.data.episode

SPLIT_SEED_START = {"fit": 0, "val": 5000, "test": 9000}
BENCHMARK_SEED_START = 10_000  # benchmarks.closed_loop's seeds; never collected
MAX_COUNTERFACTUALS = 16  # views per scene: 393 KB each at the default camera size


@dataclass
class Args:
    """Collect expert-driven episodes into sharded, resumable training data (see agents/data/collect.py)."""

    preset: str = "debug"
    """Preset (agents.editwm.presets): camera size, episode duration and episodes per scenario."""
    out: str = ""
    """Output directory (default: data/<preset>). Rerunning with the same directory resumes."""
    scenarios: str = ",".join(scenario_names())
    """Comma-separated registered scenarios (editwm_env.scenarios), or 'all'."""
    fit_episodes: int = 0
    """Fit episodes per scenario (seeds 0 ..); 0: the preset's episodes_per_scenario."""
    val_episodes: int = -1
    """Validation episodes per scenario (seeds 5000 ..); -1: max(1, fit_episodes // 10)."""
    test_episodes: int = -1
    """Held-out test episodes per scenario (seeds 9000 ..); -1: max(1, fit_episodes // 10)."""
    config: str = "{}"
    """JSON overrides of the environment config, e.g. '{"scene": {"vehicles": 10}}' (camera size and
    scene.duration default to the preset's)."""
    workers: int = 1
    """Parallel worker processes (one episode each at a time). Does not change the data."""
    max_shards: int = 0
    """Stop after writing this many new shards (0: no limit), e.g. for time-boxed runs; rerun to continue."""
    driver: str = "expert"
    """Who drives. 'expert' (default): expert-driven data. Any other agent text of agents.registry (e.g.
    'editwm', 'normal_only', 'constant_velocity', 'pkg.module:MyAgent'): on-policy (DAgger) data, with --round.
    Every visited scene is labelled with all 96 candidates' privileged scores; once a plan other than the
    expert's has executed, the env's default human-filter rule (expert_states) stops filtering: the labels follow
    the closed-loop rule."""
    checkpoints: str = "checkpoints/default"
    """Checkpoint root of a learned --driver (encoder/, world_model/, scorer/)."""
    expert_mix: float = 0.0
    """With a --driver other than the expert: the probability, per decision, that the expert's plan executes
    instead of the driver's (DAgger's beta; seeded by episode and decision, so reruns are identical)."""
    round: int = 0
    """On-policy round (>= 1 with a --driver other than the expert): fit seeds start at round x 1000 (at most 4;
    expert fit episodes use seeds below 1000), so rounds share no episode with each other, with the expert's
    fit, val and test episodes or with the benchmark; val and test are not collected in a round."""
    backend: str = "local"
    """Where episodes run: local (this process, or --workers spawned processes) or ray (one Ray task per episode,
    retried twice if its worker dies; the shards are written by this command). pip install -e ".[ray]"."""
    address: str = ""
    """Ray only: empty starts a local Ray with --workers CPUs; 'auto' or host:port joins a running cluster (every
    node needs this repository installed)."""
    depth: bool = False
    """Also store every frame's road-user depth image (shard array 'depth', uint8 (T, V, H, W): 255 x 4 m /
    distance, 0 where no road user): the target of agents.train.encoder --depth-weight. Part of the collection's
    identity (config hash)."""
    facts: bool = False
    """Also store every frame's traffic facts read from the simulator (shard array 'facts', float32 (T, F):
    agents/data/facts.py, e.g. the gap to the vehicle ahead, lane occupancy): the targets of agents.train.encoder
    --fact-weight. Part of the collection's identity."""
    keep_unfinished: bool = False
    """Also keep the decisions without a complete 4 s future as scenes (flag has_future 0): the last 7 of every
    episode and, in on-policy data, the ones before a collision -- the states where a driver's mistakes show. Their
    labels train the scorers (agents.train.scorer); the world model and its evaluations never see them
    (SceneDataset's default). Without it they are dropped, as in the shipped recipe. Part of the collection's
    identity."""
    counterfactuals: int = 0
    """Also store, per scene, the camera views 4 s ahead of this many candidates that did not execute (the
    driver's choice, the best, the near miss, diverse modes: agents/data/counterfactuals.py), rendered with the
    ego tracking each plan and the other vehicles from the reactive forecast (shard arrays cf_index (S, C),
    cf_frames (S, C, V, H, W, 3), cf_per_plan (S,)): the world model's counterfactual targets. 0: none. Part of the
    collection's identity."""


def env_config(preset_name: str, overrides: dict) -> dict:
    """The env config dict of a collection: trajectory mode, privileged info, the preset's camera and duration,
    then ``overrides`` (one level of nested sections deep)."""
    preset = get_preset(preset_name)
    cfg = {"camera": {"height": preset.image_height, "width": preset.image_width},
           "scene": {"duration": preset.episode_duration}}
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    needs = {**ExpertAgent().env_config(), "render_cameras": True}  # the expert's config; scenes need the frames
    try:
        return merge_env_config(needs, cfg, "the collection (the expert drives in trajectory mode; labels need "
                                "privileged info; scenes need camera frames)")
    except EnvConfigConflict as e:
        raise SystemExit(f"--config may not change action_mode, privileged_info or render_cameras: {e}") from e


ROUND_SEEDS = 1000  # fit seeds of on-policy round r: r x ROUND_SEEDS .. (r + 1) x ROUND_SEEDS - 1
MAX_ROUND = SPLIT_SEED_START["val"] // ROUND_SEEDS - 1  # round seeds stay below the val split's


def episode_jobs(args: Args) -> list[tuple[str, str, int]]:
    """All (split, scenario, seed) episodes of a collection, in a fixed order."""
    preset = get_preset(args.preset)
    fit = args.fit_episodes or preset.episodes_per_scenario
    if args.round:  # an on-policy round: fit episodes only, in the round's own seed block
        if fit > ROUND_SEEDS:
            raise SystemExit(f"round {args.round}: at most {ROUND_SEEDS} fit episodes per scenario, got {fit}")
        start = args.round * ROUND_SEEDS
        return [("fit", s, start + i) for s in parse_scenarios(args.scenarios) for i in range(fit)]
    counts = {"fit": fit,
              "val": args.val_episodes if args.val_episodes >= 0 else max(1, fit // 10),
              "test": args.test_episodes if args.test_episodes >= 0 else max(1, fit // 10)}
    starts = sorted(SPLIT_SEED_START.values()) + [BENCHMARK_SEED_START]
    jobs = []
    for split, n in counts.items():
        start = SPLIT_SEED_START[split]
        room = starts[starts.index(start) + 1] - start
        if n > room:
            raise SystemExit(f"{split}: {n} episodes per scenario would overlap the next seed range "
                             f"(at most {room} from seed {start})")
        jobs += [(split, s, start + i) for s in parse_scenarios(args.scenarios) for i in range(n)]
    return jobs


# -- workers ------------------------------------------------------------------------------------------------------
_ENVS: dict = {}
_DRIVERS: dict = {}


def _episode(job: tuple[str, str, int], cfg: dict, config_hash: str, source: str,
             driver: tuple[str, str, float] = ("expert", "", 0.0),
             extras: dict | None = None) -> tuple[dict, dict, float]:
    """Collect one episode: (its shard arrays, the shard's metadata, CPU seconds). ``extras``: collect_episode's
    optional arrays (``depth``, ``counterfactuals``, ``facts``, ``keep_unfinished``). Envs and drivers are cached per process."""
    import gymnasium as gym

    import editwm_env  # noqa: F401  (registers the ids)

    split, scenario, seed = job
    t0 = time.process_time()
    key = (scenario, config_hash)  # a second collection in the same process may use another config
    if key not in _ENVS:
        _ENVS[key] = gym.make(get_scenario(scenario).env_id, config=cfg)
    if driver[:2] not in _DRIVERS:
        _DRIVERS[driver[:2]] = make_driver(*driver[:2])
    try:
        arrays = collect_episode(_ENVS[key], scenario, seed, _DRIVERS[driver[:2]], driver[2], **(extras or {}))
    except Exception as e:  # which episode, for the report (the shards written so far stay; a rerun resumes)
        _ENVS.pop(key).close()  # a fresh env for this worker's next episode
        raise RuntimeError(f"{split} episode {scenario} seed {seed} failed: {type(e).__name__}: {e}") from e
    meta = {"format": FORMAT, "config_hash": config_hash, "env_source_sha256": source, "split": split,
            "scenario": scenario, "seed": seed, "scenes": len(arrays["step"]), "frames": len(arrays["frames"]),
            "driver": driver[0]}
    return arrays, meta, time.process_time() - t0


def _write_shard(root: str, arrays: dict, meta: dict) -> str:
    """Write one episode's shard atomically (temporary name, its checksum journalled, then renamed); returns its
    path relative to ``root``."""
    rel = f"{meta['split']}/{shard_name(meta['scenario'], meta['seed'])}"
    path = Path(root) / rel
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    # one metadata key holding sorted JSON: safetensors writes several keys in a random order
    save_file(arrays, str(tmp), metadata={META_KEY: json.dumps(meta, sort_keys=True)})
    os.chmod(tmp, 0o644)
    append_journal(root, rel, file_sha256(tmp), tmp.stat().st_size)  # this run wrote it: its checksum, then rename
    os.replace(tmp, path)
    return rel


def _run_job(job: tuple[str, str, int], root: str, cfg: dict, config_hash: str,
             source: str, driver: tuple[str, str, float] = ("expert", "", 0.0),
             extras: dict | None = None) -> tuple[str, int, float]:
    """Collect one episode and write its shard (local backend: in the worker). Returns (relative path, scenes,
    CPU seconds)."""
    arrays, meta, cpu = _episode(job, cfg, config_hash, source, driver, extras)
    return _write_shard(root, arrays, meta), meta["scenes"], cpu


def _ray_episode(job: tuple[str, str, int], *rest) -> tuple[dict, dict, float]:
    """The body of one Ray task: :func:`_episode` on one core; the arrays go back to the command, which writes the
    shard (a cluster's nodes need not share a disk with it)."""
    import torch

    torch.set_num_threads(1)
    return _episode(job, *rest)


def _write_json(path: Path, obj) -> None:
    write_json(path, obj, indent=1, sort_keys=True, newline=True)


def main(argv=None) -> dict | None:
    args = dataclass_cli(Args, argv)
    if not args.out:
        args.out = f"data/{args.preset}"
    overrides = parse_config(args.config)
    if args.workers < 1:
        raise SystemExit("--workers must be >= 1")
    for flag, value, low in (("--fit-episodes", args.fit_episodes, 0), ("--val-episodes", args.val_episodes, -1),
                             ("--test-episodes", args.test_episodes, -1), ("--max-shards", args.max_shards, 0)):
        if value < low:
            raise SystemExit(f"{flag} must be >= {low} ({low}: the default), got {value}")
    backends.check_backend_args(args.backend, args.address)  # before any work (Ray missing included)
    if not 0 <= args.counterfactuals <= MAX_COUNTERFACTUALS:
        raise SystemExit(f"--counterfactuals must be in [0, {MAX_COUNTERFACTUALS}] (views per scene; 0: none), "
                         f"got {args.counterfactuals}")
    if not (math.isfinite(args.expert_mix) and 0.0 <= args.expert_mix <= 1.0):
        raise SystemExit(f"--expert-mix must be a probability in [0, 1], got {args.expert_mix}")
    if args.driver == "expert":
        if args.round or args.expert_mix:
            raise SystemExit("--round and --expert-mix are for on-policy data: give a --driver other than the expert")
    elif not 1 <= args.round <= MAX_ROUND:
        raise SystemExit(f"--driver {args.driver} collects on-policy data: give --round R with 1 <= R <= {MAX_ROUND} "
                         f"(its seeds R x {ROUND_SEEDS} .. avoid the expert's fit, val and test episodes)")
    if args.round and (args.val_episodes > 0 or args.test_episodes > 0):
        raise SystemExit("an on-policy round collects fit episodes only: drop --val-episodes / --test-episodes")
    cfg = env_config(args.preset, overrides)
    driver_id: dict = {}
    if args.driver != "expert":
        agent = make_driver(args.driver, args.checkpoints)  # AgentError / missing checkpoints: before any work
        # --workers 1 drives with it (not loaded twice)
        _DRIVERS[(args.driver, str(Path(args.checkpoints).resolve()))] = agent
        needs = {k: v for k, v in agent.env_config().items() if k not in ("action_mode", "privileged_info")}
        try:
            cfg = merge_env_config(needs, cfg, f"--driver {args.driver}", "the collection's config (--preset)")
        except EnvConfigConflict as e:
            raise SystemExit(str(e)) from e
        driver_id = {"driver": args.driver, "expert_mix": args.expert_mix, "round": args.round,
                     "weights_sha256": weights_hash(args.checkpoints) if getattr(agent, "checkpoints", None) else None}
    jobs = episode_jobs(args)
    configs = full_configs(cfg, parse_scenarios(args.scenarios))
    from editwm_env.metrics import METRIC_VERSION

    # the expert's data hashes as it always has; on-policy data also by who drove (and with which weights)
    identity = ([FORMAT, METRIC_VERSION, configs] + ([driver_id] if driver_id else [])
                + (["depth"] if args.depth else [])  # and a collection with depth images by that
                + (["facts"] if args.facts else [])
                + (["keep_unfinished"] if args.keep_unfinished else [])
                + ([{"counterfactuals": args.counterfactuals, "forecast": CF_FORECAST}] if args.counterfactuals
                   else []))
    config_hash = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()
    root, source = Path(args.out), env_source_hash()
    for split in SPLIT_SEED_START:
        (root / split).mkdir(parents=True, exist_ok=True)
    for stale in clean_temporaries(root, SPLIT_SEED_START):  # left by an interrupted run
        print(f"removed {stale}, a temporary file left by an interrupted run")
    repair_journal(root)  # a torn last line (killed mid-append) is dropped: its shard counts as unrecorded
    records, todo = recorded_checksums(root), []
    for job in jobs:
        rel = f"{job[0]}/{shard_name(job[1], job[2])}"
        path = root / rel
        if path.exists() and (problem := unverified(path, records.get(rel))):
            print(f"shard {path} {problem}: collecting it again")
            path.unlink()
        if not path.exists():
            todo.append(job)
            continue
        try:
            meta = shard_meta(path)
        except Exception as e:
            raise SystemExit(f"existing shard {path} is unreadable ({e}); delete it and rerun") from e
        if meta.get("config_hash") != config_hash:
            raise SystemExit(f"existing shard {path} was collected with a different env config or metric version"
                             f"{' (or another driver, mix, round or driver weights)' if driver_id else ''}; "
                             f"use another --out or delete {root}")
        if meta.get("env_source_sha256") != source:
            raise SystemExit(f"existing shard {path} was collected by different editwm_env code (its source hash "
                             f"differs); the data would mix simulator versions: use another --out or delete {root}")
    if args.max_shards > 0:
        todo = todo[:args.max_shards]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="episodes", unit="ep")
    t0, scenes, busy = time.perf_counter(), 0, 0.0

    def done(result):
        nonlocal scenes, busy
        _, n, sec = result
        scenes += n
        busy += sec
        bar.set_postfix(scenes=scenes, scenes_per_s=f"{scenes / (time.perf_counter() - t0):.2f}", refresh=False)
        bar.update(1)

    driver = (args.driver, str(Path(args.checkpoints).resolve()), args.expert_mix)  # workers may run elsewhere
    extras = {"depth": args.depth, "counterfactuals": args.counterfactuals, "facts": args.facts,
              "keep_unfinished": args.keep_unfinished}
    failed = []
    if args.backend == "ray":
        for job, result in backends.run_ray(_ray_episode, todo, args.workers, args.address or None,
                                            (cfg, config_hash, source, driver, extras)):
            if isinstance(result, BaseException):  # its worker died on every try, or the episode raised
                failed.append(f"{job[0]} {job[1]} seed {job[2]}: {(str(result).splitlines() or [''])[0][:300]}")
                continue
            arrays, meta, cpu = result
            done((_write_shard(str(root), arrays, meta), meta["scenes"], cpu))
    else:
        for result in backends.run_local(_run_job, todo, args.workers,
                                         (str(root), cfg, config_hash, source, driver, extras)):
            done(result)
    bar.close()
    for line in failed:
        print(f"failed: {line}")
    wall = time.perf_counter() - t0
    stats = {"new_shards": len(todo), "new_scenes": scenes, "wall_s": wall, "workers": args.workers,
             "scenes_per_s": scenes / wall if wall > 0 else None,
             "cpu_s": busy, "scenes_per_cpu_s": scenes / busy if busy > 0 else None,
             "episode_cpu_s_mean": busy / len(todo) if todo else None}
    if todo:  # a rerun that had nothing to do keeps the last run's figures
        _write_json(root / "collect_stats.json", stats)
    missing = [j for j in jobs if not (root / j[0] / shard_name(j[1], j[2])).exists()]
    if missing:
        print(f"stopped with {len(missing)} of {len(jobs)} episodes left; rerun the same command to continue")
        return None
    manifest = build_manifest(root, jobs, args, configs, config_hash, source, recorded_checksums(root))
    _write_json(root / "manifest.json", manifest)
    (root / JOURNAL).unlink(missing_ok=True)  # the manifest now holds every record
    print(f"{manifest['scenes']} scenes in {len(jobs)} shards, {manifest['bytes'] / 1e6:.1f} MB "
          f"({manifest['mb_per_1000_scenes']:.1f} MB per 1000 scenes); this run: {scenes} scenes in {wall:.1f} s "
          f"= {stats['scenes_per_s'] or 0:.2f} scenes/s ({stats['scenes_per_cpu_s'] or 0:.2f} per CPU s) -> "
          f"{root / 'manifest.json'}")
    return manifest


if __name__ == "__main__":
    run_cli(main)
