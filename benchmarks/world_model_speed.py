"""Latency of one world-model call for K = 96 candidates on this machine, and its share of the matmul rate.

    python -m benchmarks.world_model_speed                       # default and paper presets
    python -m benchmarks.world_model_speed --presets default --threads 1 --out runs/world_model_speed.json

One call = one scene's history (L x N tokens), its ego state and its K candidate trajectories -> the K futures
(K, N, d): "normal" is the Normal rollout alone (Z^N), "editwm" adds the correction (Z^E), which is the call the
planner makes. Each is timed in fp32 and under bfloat16 autocast (median of ``--repeats`` calls after warm-up, in
``torch.inference_mode``). FLOPs are counted by ``torch.utils.flop_counter.FlopCounterMode`` (matmuls and
attention); the achieved rate is compared with the fp32 / bf16 matmul rate measured in the same run (a square
2048 x 2048 product, and the model's own MLP shape (K (N + 1), d) x (d, 4d)). Goals: default <= 40 ms per call,
paper <= 100 ms, judged on the median. The weights are random (latency does not depend on them). "ms" is the
median wall time per call, "min ms" the fastest call, "cpu ms" the median process CPU time (all threads summed).
The load average is printed because other processes on the machine slow every wall time down; on a shared machine
use ``--threads 1`` or set ``OMP_WAIT_POLICY=PASSIVE`` (spinning OpenMP threads that lose their core to another
process make 2-thread calls many times slower).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time
from dataclasses import dataclass

import torch
from torch.utils.flop_counter import FlopCounterMode

from agents.cli import dataclass_cli, parse_list, run_cli
from editwm_env.io import write_json
from agents.editwm import blocks
from agents.editwm.world_model import WorldModel, WorldModelConfig

GOALS_MS = {"debug": 40.0, "default": 40.0, "paper": 100.0}


@dataclass
class Args:
    """World-model latency for one scene and K candidates."""

    presets: str = "default,paper"
    """Comma-separated presets (agents.editwm.presets)."""
    candidates: int = 96
    """K: candidate trajectories per call."""
    repeats: int = 20
    """Timed calls per row (the median is reported)."""
    warmup: int = 3
    """Untimed calls before timing."""
    threads: int = 0
    """torch intra-op threads (0: torch's default on this machine)."""
    out: str = ""
    """Optional JSON file with every number."""
    matmul_size: int = 2048
    """Side of the square matmul the achieved rate is compared with (smoke tests use a tiny one: on a CPU without
    native bf16 one 2048 x 2048 bf16 product takes seconds)."""
    seed: int = 0


def median_seconds(fn, repeats: int, warmup: int, cpu: bool = False) -> float | tuple[float, float, float]:
    """Median wall time of ``fn()`` [s] (with ``cpu``: also the minimum wall time and the median process CPU time,
    all threads summed)."""
    for _ in range(warmup):
        fn()
    wall, proc = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        proc.append(time.process_time() - c)
    return (statistics.median(wall), min(wall), statistics.median(proc)) if cpu else statistics.median(wall)


def matmul_rates(d: int, rows: int, repeats: int, size: int = 2048) -> dict[str, float]:
    """GFLOP/s of fp32 and bf16 matmuls: square ``size``, and (rows, d) x (d, 4d)."""
    rates = {}
    for dtype, name in ((torch.float32, "fp32"), (torch.bfloat16, "bf16")):
        for shape, (m, k, n) in (("square", (size, size, size)), ("mlp", (rows, d, 4 * d))):
            a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
            rates[f"{name}_{shape}"] = 2 * m * k * n / median_seconds(lambda: a @ b, repeats, 2) / 1e9
    return rates


def count_flops(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def bench_preset(preset: str, args: Args) -> list[dict]:
    torch.manual_seed(args.seed)
    cfg = WorldModelConfig.from_preset(preset)
    model = WorldModel(cfg).eval()
    model.correction.set_calibration(torch.ones(cfg.tokens), torch.ones(cfg.tokens, cfg.d))
    z_hist = torch.randn(1, cfg.history, cfg.tokens, cfg.d)  # (B = 1, L, N, d)
    ego, traj = torch.randn(1, 8), torch.randn(1, args.candidates, cfg.horizon, 3)  # (1, 8), (1, K, H, 3)
    rates = matmul_rates(cfg.d, args.candidates * (cfg.tokens + 1), max(3, args.repeats // 4), args.matmul_size)
    rows = []
    for call, corrected in (("normal", False), ("editwm", True)):
        def fn():
            return model.predict(z_hist, ego, traj, corrected=corrected)

        with torch.inference_mode():
            flops = count_flops(fn)
            for dtype in ("fp32", "bf16"):
                with torch.autocast("cpu", torch.bfloat16, enabled=dtype == "bf16"):
                    sec, best, cpu = median_seconds(fn, args.repeats, args.warmup, cpu=True)
                achieved = flops / sec / 1e9
                rows.append({"preset": preset, "call": call, "dtype": dtype, "ms": 1e3 * sec, "min_ms": 1e3 * best,
                             "cpu_ms": 1e3 * cpu, "gflop": flops / 1e9, "gflops": achieved,
                             "pct_square": 100 * achieved / rates[f"{dtype}_square"],
                             "pct_mlp": 100 * achieved / rates[f"{dtype}_mlp"], "goal_ms": GOALS_MS[preset],
                             "matmul_gflops": {k: v for k, v in rates.items() if k.startswith(dtype)}})
            if corrected:
                with torch.autocast("cpu", torch.bfloat16):
                    rows[-1]["bf16_attention"] = attention_side_by_side(fn, args.repeats, args.warmup)
    return rows


def attention_side_by_side(fn, repeats: int, warmup: int) -> dict[str, float]:
    """Median ms of ``fn`` with the bf16 self-attention explicit (the default) and by SDPA (the reference), the two
    alternated call by call so that a machine's drift falls on both alike."""
    times: dict[bool, list[float]] = {True: [], False: []}
    try:
        for k in range(warmup + repeats):
            for explicit in ((True, False) if k % 2 else (False, True)):
                blocks.EXPLICIT_BF16_ATTENTION = explicit
                t = time.perf_counter()
                fn()
                if k >= warmup:
                    times[explicit].append(time.perf_counter() - t)
    finally:
        blocks.EXPLICIT_BF16_ATTENTION = True
    explicit_ms, sdpa_ms = (1e3 * statistics.median(times[x]) for x in (True, False))
    return {"explicit_ms": explicit_ms, "sdpa_ms": sdpa_ms, "ratio": explicit_ms / sdpa_ms}


def print_table(rows: list[dict]) -> None:
    print(f"{'preset':8} {'call':7} {'dtype':5} {'ms':>8} {'min ms':>7} {'cpu ms':>7} {'GFLOP':>7} {'GFLOP/s':>8} "
          f"{'matmul GFLOP/s':>15} {'%sq':>5} {'%mlp':>5} {'goal':>6}  status  ratio")
    for r in rows:
        mm = r["matmul_gflops"]
        dt = r["dtype"]
        ok = r["ms"] <= r["goal_ms"]
        print(f"{r['preset']:8} {r['call']:7} {dt:5} {r['ms']:8.1f} {r['min_ms']:7.1f} {r['cpu_ms']:7.1f} "
              f"{r['gflop']:7.2f} {r['gflops']:8.1f} "
              f"{mm[dt + '_square']:7.0f}/{mm[dt + '_mlp']:<7.0f} {r['pct_square']:5.1f} {r['pct_mlp']:5.1f} "
              f"{r['goal_ms']:6.0f}  {'PASS' if ok else 'MISS':6}  {r['ms'] / r['goal_ms']:.2f}x")
    for r in rows:
        if "bf16_attention" in r:
            a = r["bf16_attention"]
            print(f"{r['preset']:8} {r['call']} bf16, self-attention explicit vs SDPA (alternated call by call): "
                  f"{a['explicit_ms']:.1f} vs {a['sdpa_ms']:.1f} ms, {a['ratio']:.2f}x")


def parse_args(argv=None) -> Args:
    return dataclass_cli(Args, argv, __doc__)


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.matmul_size < 1:
        raise SystemExit(f"--matmul-size must be a positive integer, got {args.matmul_size}")
    for flag, value, low in (("--repeats", args.repeats, 1), ("--warmup", args.warmup, 0),
                             ("--candidates", args.candidates, 1), ("--threads", args.threads, 0)):
        if value < low:
            raise SystemExit(f"{flag} must be an integer >= {low}, got {value}")
    from editwm_env.provenance import cpu_info

    cpu = cpu_info()
    load0 = os.getloadavg()
    print(f"CPU {cpu['model']} (native bf16: {cpu['bf16_native']})")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, K = "
          f"{args.candidates}, load average {load0[0]:.2f}")
    rows = [r for preset in parse_list(args.presets, "--presets") for r in bench_preset(preset, args)]
    print_table(rows)
    load1 = os.getloadavg()
    print(f"load average after: {load1[0]:.2f} (above {os.cpu_count()} means other processes shared the cores)")
    if args.out:
        from editwm_env.provenance import provenance

        write_json(args.out, {"args": dataclasses.asdict(args), "threads": torch.get_num_threads(),
                              "torch": torch.__version__, "load_average": [load0[0], load1[0]], "rows": rows,
                              "provenance": provenance(dataclasses.asdict(args))}, indent=2, default=str)
    return rows


if __name__ == "__main__":
    run_cli(main)
