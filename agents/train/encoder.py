"""Stage 0: pretrain the visual encoder as a slot autoencoder, freeze it, and cache its features for every frame.

    python -m agents.train.encoder --data data/debug --preset debug --out checkpoints/debug/encoder
    python -m agents.train.encoder --data data/debug --preset debug --out checkpoints/debug/encoder --cache-only

Self-supervised on the fit split's frames: each view is reconstructed from its own 16 slots (MSE on normalised
pixels, AdamW, cosine schedule). The batch of step k depends only on (seed, k), and the model and optimizer state
are saved together, so an interrupted run resumes to the same weights. Auxiliary objectives, each off by default:
``--foreground-weight`` (the pixels that differ from the background weigh more), ``--depth-weight`` (the decoder
also paints the road users' inverse depth: a collection made with ``--depth``), ``--fact-weight`` (a head reads
the traffic facts from each view's slots: ``--facts``). Writes to ``--out``::

    encoder.safetensors      weights (encoder.*, decoder.*, facts.* with --fact-weight) + config {encoder, preset,
                             args, step, metrics}
    train_state.safetensors  weights + AdamW state + step, for resuming
    metrics.json             validation MSE / PSNR, and the feature-change scale the world model must predict
    loss.png, recon.png      loss curve; originals vs reconstructions of validation frames
    features/<split>/<shard name>  z float16 (T, N, d): tokens of every frame of every shard (metadata: encoder hash;
                             written by agents/train/features.py)

Feature scale (in metrics.json): ``delta_sq_per_token`` = mean over scenes and tokens of ||Z(t+4 s) - Z(t)||^2
(summed over the d channels), against ``var_per_token`` = the features' own variance per token (summed over
channels, mean over tokens). Two independent frames would give a ratio of 2.

Training also runs data-parallel under ``torchrun`` (DistributedDataParallel, agents/train/distributed.py):

    torchrun --nproc_per_node 2 -m agents.train.encoder --data data/debug --preset debug --batch-size 16 ...
    torchrun --nproc_per_node 8 -m agents.train.encoder --data data/default --preset default --device cuda --bf16 ...

* ``--batch-size`` is the GLOBAL batch: every process draws the same frames for step k (from (seed, k)) and takes
  its contiguous share; the loss of a share is scaled so DDP's averaged gradient is the global batch mean's (every
  frame weighs the same in the MSE). N processes train the model one process would with the same ``--batch-size``,
  up to float rounding (tests/test_distributed_scorer.py). The logged batch losses are global batch means; the
  validation MSE / PSNR are sums over every process's share of the validation frames, all-reduced.
* Only rank 0 writes the checkpoints, plots, metrics.json and prints (progress bars off elsewhere); every rank
  resumes from ``train_state.safetensors`` (``--out`` must be visible to all of them).
* Feature caching is sharded: process r encodes every N-th shard still to do (shards written concurrently, one
  file per process at a time); rank 0 then computes the feature statistics and writes metrics.json.
  ``main`` returns the metrics on rank 0 and ``{}`` on the other ranks.

``--device cuda`` puts the autoencoder and the images on the GPU (under torchrun each process on GPU LOCAL_RANK,
nccl). ``--bf16``: bfloat16 autocast for the autoencoder's forward passes (training steps, validation and the
final metrics and figure); weights, AdamW state and the loss stay float32. The cached features are always encoded
in float32 (then stored as float16).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from agents.editwm import checkpoint
from agents.train import distributed
from agents.train.common import TrainArgs, autocast, check_args, make_optimizer, run_command, seed_everything
from agents.cli import dataclass_cli
from agents.data.dataset import data_roots, frames_dataset, read_manifest, verify_collection
from agents.train.distributed import is_main
from agents.editwm.encoder import (DinoV2Encoder, FrozenEncoder, SlotAutoencoder, SlotEncoder, build_encoder,
                            encoder_config, from_pixels)
from agents.editwm.presets import get_preset
from agents.train.features import cache_features, encoder_hash, feature_stats
from editwm_env.io import write_json

__all__ = ["Args", "main", "cache_features", "feature_stats", "encoder_hash"]  # the last three from agents.train.features

DEFAULT_STEPS = {"debug": 800, "default": 4000, "paper": 20000}


@dataclass
class Args(TrainArgs):
    """Stage 0: slot-autoencoder pretraining of the frozen visual encoder, then feature caching (the shared
    fields: agents.train.common.TrainArgs)."""

    data: str = "data/debug"
    """Collection directory written by agents.data.collect; several comma-separated (the base first, then
    on-policy rounds): the encoder trains on the base's frames and caches the features of all of them."""
    verify: bool = True
    """Check every data shard's SHA-256 against the collection's manifest first (--no-verify skips it)."""
    preset: str = "debug"
    """Preset (agents.editwm.presets): d, encoder layers, heads, image size."""
    out: str = ""
    """Output directory (default: checkpoints/<preset>/encoder). Rerunning resumes training."""
    steps: int = 0
    """Optimisation steps (0: the preset's default, debug 800 / default 4000)."""
    batch_size: int = 16
    """Frames per step (each frame gives 4 view images): the GLOBAL batch, split among torchrun's processes."""
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up, cosine decay to 10 %)."""
    weight_decay: float = 0.05
    """AdamW weight decay."""
    warmup: int = 50
    """Warm-up steps."""
    eval_every: int = 100
    """Validation loss every this many steps."""
    save_every: int = 100
    """Resumable checkpoint every this many steps."""
    val_frames: int = 256
    """Validation frames used for the MSE / PSNR figures (spread evenly over the val split)."""
    cache_only: bool = False
    """Skip training: cache features (and recompute metrics) with the existing encoder.safetensors."""
    dinov2_dir: str = ""
    """Local Hugging Face DINOv2 directory: use it as a frozen backbone (only the pooling head trains)."""
    recon_png: str = ""
    """Where to save the reconstruction figure (default: <out>/recon.png)."""
    bf16: bool = False
    """bfloat16 autocast for the autoencoder's forward passes; float32 weights, optimizer state and loss."""
    fresh: bool = False
    """Ignore an existing train_state.safetensors and start from scratch."""
    stop_after: int = 0
    """Stop this run after this many steps (0: no limit), e.g. for time-boxed runs; rerun to continue."""
    foreground_weight: float = 0.0
    """Extra weight of the pixels that differ from the background (each view's per-pixel median over fit frames,
    by more than 24 of 255 levels in a channel: vehicles, mostly) in the reconstruction loss: weight 1 + this.
    0: the plain MSE, where sky and road dominate and small vehicles barely count."""
    depth_weight: float = 0.0
    """Weight of the auxiliary depth objective: the decoder also paints each view's road-user inverse depth (the
    collection's depth images: agents.data.collect --depth) and the loss adds this x its MSE (codes / 255). The
    tokens are asked where the vehicles are and how near, which the RGB loss barely asks. 0: off."""
    fact_weight: float = 0.0
    """Weight of the auxiliary fact objective: an MLP per view reads that view's single-frame traffic facts from
    its slots (the collection's facts: agents.data.collect --facts; the gap to the vehicle ahead, lane occupancy,
    the nearest vehicle's distance: agents/data/facts.py) and the loss adds this x its mean error (standardised
    squared error, cross-entropy for yes/no facts). Privileged supervision, as driving models train detection
    heads in simulation: the slots are asked for what a planner reads. 0: off."""


def _batch(frames, idx, key: str = "images") -> torch.Tensor:
    return torch.stack([frames[int(i)][key] for i in idx])  # (B, V, H, W, 3) images, (B, V, H, W) depth


WEIGHT_FLAGS = ("foreground_weight", "depth_weight", "fact_weight")  # the auxiliary weights a resume must keep
FOREGROUND_LEVELS = 24  # [of 255] a pixel this far from the background in some channel is foreground
BACKGROUND_FRAMES = 512  # fit frames (spread evenly) whose per-pixel median is the background


def background(frames) -> torch.Tensor:
    """Each view's per-pixel median over up to :data:`BACKGROUND_FRAMES` evenly spread frames: uint8 (V, H, W, 3).
    The cameras ride with the ego, so sky, grass and the road under it sit at fixed pixels; what moves is traffic."""
    idx = np.linspace(0, len(frames) - 1, min(len(frames), BACKGROUND_FRAMES)).astype(int)
    return _batch(frames, idx).median(dim=0).values


def pixel_weights(images: torch.Tensor, bg: torch.Tensor, foreground_weight: float) -> torch.Tensor:
    """(B, V, H, W) float weights: 1 + ``foreground_weight`` where a pixel of uint8 ``images`` (B, V, H, W, 3)
    differs from ``bg`` (V, H, W, 3) by more than :data:`FOREGROUND_LEVELS` in some channel, else 1."""
    diff = (images.to(torch.int16) - bg.to(torch.int16)).abs().amax(dim=-1)
    return 1.0 + float(foreground_weight) * (diff > FOREGROUND_LEVELS).float()


def _lr(args: Args, step: int, total: int) -> float:
    if step < args.warmup:
        return args.lr * (step + 1) / args.warmup
    p = (step - args.warmup) / max(1, total - args.warmup)
    return args.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(p, 1.0))))


def _device(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device


@torch.no_grad()
def evaluate(model: SlotAutoencoder, frames, idx, batch: int = 32, bf16: bool = False) -> dict:
    """Mean MSE (normalised pixels) and PSNR (dB, [0, 1] pixels, mean over view images) on frames ``idx``.

    Under torchrun every process evaluates its contiguous share of ``idx`` and the sums are all-reduced (every
    process must call this), so all of them return the figures of the whole of ``idx``."""
    model.eval()
    dev, world = _device(model), distributed.world()
    mine = idx if world == 1 else distributed.share(list(idx))
    mse, psnr = [], []
    for i in range(0, len(mine), batch):
        images = _batch(frames, mine[i:i + batch]).to(dev)
        with autocast(dev, bf16):
            loss, recon = model(images)
        rec = from_pixels(recon.float().flatten(0, 1))  # (B V, H, W, 3)
        org = images.flatten(0, 1).float() / 255.0
        err = ((rec - org) ** 2).mean(dim=(1, 2, 3)).clamp_min(1e-10)
        mse.append(float(loss) * len(images))
        psnr += (10 * torch.log10(1.0 / err)).tolist()
    model.train()
    if world > 1:
        sums = torch.tensor([sum(mse), sum(psnr), len(psnr)], dtype=torch.float64)
        mse_sum, psnr_sum, images = distributed.all_reduce_sum(sums).tolist()
        return {"mse": mse_sum / len(idx), "psnr": psnr_sum / images}
    return {"mse": sum(mse) / len(idx), "psnr": float(np.mean(psnr))}


def baseline_psnr(fit, val, idx) -> float:
    """PSNR of predicting every validation view by the mean fit image of that view (context for the PSNR)."""
    fit_idx = np.linspace(0, len(fit) - 1, min(len(fit), 256)).astype(int)
    mean = _batch(fit, fit_idx).float().mean(0) / 255.0  # (V, H, W, 3)
    org = _batch(val, idx).float() / 255.0
    err = ((org - mean) ** 2).mean(dim=(2, 3, 4)).clamp_min(1e-10)
    return float((10 * torch.log10(1.0 / err)).mean())


def save_recon_png(model: SlotAutoencoder, frames, idx, path: Path, title: str, bf16: bool = False) -> None:
    from matplotlib.figure import Figure

    with torch.no_grad():
        model.eval()
        images = _batch(frames, idx)
        with autocast(_device(model), bf16):
            _, recon = model(images.to(_device(model)))
        model.train()
    rec = from_pixels(recon.float().cpu().flatten(0, 1)).reshape(*images.shape).numpy()
    views = ("front", "left", "right", "rear")
    B, V = images.shape[:2]
    fig = Figure(figsize=(2.2 * V, 1.3 * 2 * B + 0.5))
    for b in range(B):
        for v in range(V):
            for r, (img, name) in enumerate(((images[b, v].numpy(), "original"), (rec[b, v], "reconstruction"))):
                ax = fig.add_subplot(2 * B, V, (2 * b + r) * V + v + 1)
                ax.imshow(img)
                ax.set_xticks([])
                ax.set_yticks([])
                if v == 0:
                    ax.set_ylabel(f"frame {int(idx[b])}\n{name}", fontsize=7)
                if b == 0 and r == 0:
                    ax.set_title(views[v], fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def save_loss_png(history: list, evals: list, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.5))
    ax = fig.add_subplot(1, 1, 1)
    if history:
        s, l = zip(*history)
        ax.plot(s, l, lw=0.8, label="fit (batch)")
    if evals:
        ax.plot([e["step"] for e in evals], [e["mse"] for e in evals], "o-", label="validation")
    ax.set_xlabel("step")
    ax.set_ylabel("reconstruction MSE (normalised pixels)")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def data_camera(manifest: dict) -> dict:
    """The camera fields a collection set away from CameraConfig's defaults, other than the image size (which the
    encoder config holds): what an agent must render to feed this encoder what it was trained on."""
    from editwm_env.render.cameras import CameraConfig

    cam = next(iter(manifest["env_config"].values()))["camera"]
    default = json.loads(json.dumps(asdict(CameraConfig())))  # tuples as JSON lists, as in the manifest
    return {k: v for k, v in cam.items() if k not in ("height", "width") and v != default.get(k)}


def train(args: Args, out: Path, camera: dict) -> bool:
    """Train (or resume) to ``steps``; returns False when stopped early by ``stop_after``. ``camera``: the data's
    camera fields off the defaults (:func:`data_camera`), recorded in the checkpoint.

    Under torchrun every process runs this: each step on its share of the step's global batch through DDP; only
    rank 0 saves (every rank has the same weights)."""
    preset = get_preset(args.preset)
    steps = args.steps or DEFAULT_STEPS.get(preset.name, 1000)
    seed_everything(args.seed)
    enc = DinoV2Encoder(args.dinov2_dir, preset) if args.dinov2_dir else SlotEncoder(encoder_config(preset))
    model = SlotAutoencoder(enc, args.depth_weight, args.fact_weight).to(args.device)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = make_optimizer(model, args, split_decay=False)  # every parameter decayed
    base = data_roots(args.data)[0]  # the encoder trains on the base collection's frames
    needs = ((args.depth_weight, "depth", "depth images"), (args.fact_weight, "facts", "traffic facts"))
    for weight, flag, what in needs:
        if weight > 0 and not read_manifest(base)["args"].get(flag):
            raise SystemExit(f"--{flag.removesuffix('s')}-weight needs the collection's {what}, and {base} has none: "
                             f"collect it with `python -m agents.data.collect ... --{flag}`")
    fit = frames_dataset(base, "fit", depth=args.depth_weight > 0, facts=args.fact_weight > 0)
    val = frames_dataset(base, "val")
    val_idx = np.linspace(0, len(val) - 1, min(len(val), args.val_frames)).astype(int)
    start, history, evals = 0, [], []
    state_path = out / "train_state.safetensors"
    if state_path.exists() and not args.fresh:
        tensors, cfg = checkpoint.load(state_path)
        if cfg["encoder"]["kind"] != enc.config["kind"] or cfg["encoder"]["d"] != enc.config["d"]:
            raise SystemExit(f"{state_path} is a different encoder ({cfg['encoder']}); use --fresh or another --out")
        if cfg.get("camera", {}) != camera:
            raise SystemExit(f"{state_path} was trained on frames of another camera rig ({cfg.get('camera', {})} vs "
                             f"{camera} off the defaults); use --fresh or another --out")
        for flag in WEIGHT_FLAGS:
            was, now = float(cfg.get("args", {}).get(flag, 0.0)), float(getattr(args, flag))
            if was != now:
                raise SystemExit(f"{state_path} was trained with --{flag.replace('_', '-')} {was}, not {now}; rerun "
                                 "with that value, or use --fresh or another --out")
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        opt.load_state_dict(checkpoint.unflatten_state(
            {k[6:]: v for k, v in tensors.items() if k.startswith("optim.")}, cfg["optim"]))
        start, history, evals = cfg["step"], [tuple(h) for h in cfg["history"]], cfg["evals"]
        if is_main():
            print(f"resuming from step {start} ({state_path})")
    elif model.facts is not None:  # a fresh start: the fit frames' statistics (a resume has them in its state)
        model.facts.set_statistics(fit.all_facts())
    # DDP under torchrun, after every rank has read the resume state (the model itself in one process)
    net = distributed.wrap(model, args.device)

    def snapshot(step):
        if not is_main():
            return
        ot, skeleton = checkpoint.flatten_state(opt.state_dict())
        tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
        tensors.update({f"optim.{k}": v for k, v in ot.items()})
        meta = {"encoder": enc.config, "preset": preset.name, "args": asdict(args), "step": step, "steps": steps,
                "history": history, "evals": evals, "optim": skeleton, **({"camera": camera} if camera else {})}
        checkpoint.save(state_path, tensors, meta)
        checkpoint.save(out / "encoder.safetensors", model.state_dict(), {k: meta[k] for k in meta if k != "optim"})

    bg = background(fit) if args.foreground_weight > 0 else None  # deterministic: a resumed run recomputes it
    bar = tqdm(range(start, steps), initial=start, total=steps, desc="encoder", unit="step", disable=not is_main())
    net.train()
    for step in bar:
        for g in opt.param_groups:
            g["lr"] = _lr(args, step, steps)
        gen = torch.Generator().manual_seed(args.seed * 1_000_003 + step)
        idx = torch.randint(len(fit), (args.batch_size,), generator=gen)  # the global batch of this step
        if distributed.world() == 1:
            mine, n = idx, len(idx)
        else:  # this process's share; an empty one computes the first frame with weight 0 (DDP needs a backward)
            part = distributed.share(idx.tolist())
            mine, n = part or idx[:1].tolist(), len(part)
        images = _batch(fit, mine)
        depth = _batch(fit, mine, "depth") if args.depth_weight > 0 else None
        facts = _batch(fit, mine, "facts") if args.fact_weight > 0 else None
        weight = pixel_weights(images, bg, args.foreground_weight).to(args.device) if bg is not None else None
        with autocast(args.device, args.bf16):
            loss, _ = net(images.to(args.device), weight, depth, facts)
        loss = loss.float()  # (already float32: mse_loss autocasts to it)
        scale = distributed.loss_scale(n, len(idx))  # world x n / B: 1.0 in one process
        opt.zero_grad(set_to_none=True)
        (loss if scale == 1.0 else loss * scale).backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        history.append((step, distributed.all_reduce_sum(loss.item() * (n / len(idx)))))  # the global batch mean
        if (step + 1) % args.eval_every == 0 or step + 1 == steps:
            evals.append({"step": step + 1, **evaluate(model, val, val_idx, bf16=args.bf16)})
            bar.set_postfix(loss=f"{history[-1][1]:.4f}", val_psnr=f"{evals[-1]['psnr']:.2f}")
        stop = args.stop_after > 0 and step + 1 - start >= args.stop_after
        if (step + 1) % args.save_every == 0 or step + 1 == steps or stop:
            snapshot(step + 1)
        if stop:
            break
    bar.close()
    if start >= steps and not (out / "encoder.safetensors").exists():
        snapshot(steps)
    distributed.barrier()  # rank 0's checkpoints exist before any rank reads them
    return step + 1 >= steps if start < steps else True


def main(argv=None) -> dict:
    """Train (unless --cache-only), evaluate, cache the features; under torchrun every process runs this (the
    process group is joined here, left at exit) and only rank 0 returns the metrics (the others ``{}``)."""
    args = check_args(dataclass_cli(Args, argv))
    distributed.init(args.device)
    threads = torch.get_num_threads()
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        return _run(args)
    finally:
        torch.set_num_threads(threads)  # callers (tests) keep their own setting


def _run(args: Args) -> dict:
    preset = get_preset(args.preset)
    out = Path(args.out or f"checkpoints/{preset.name}/encoder")
    out.mkdir(parents=True, exist_ok=True)
    roots = data_roots(args.data)  # the base, then on-policy rounds (same env config: checked there)
    base = roots[0]
    manifest = read_manifest(base)
    if args.verify:
        for root in roots:
            verify_collection(root)
    cam = next(iter(manifest["env_config"].values()))["camera"]
    if (cam["height"], cam["width"]) != (preset.image_height, preset.image_width):
        raise SystemExit(f"{base} has {cam['height']} x {cam['width']} images; preset {preset.name} expects "
                         f"{preset.image_height} x {preset.image_width} (collect with --preset {preset.name})")
    has_val = len(frames_dataset(base, "val")) > 0
    if not has_val and not args.cache_only:
        raise SystemExit(f"{base} has no val frames, which training validates on: collect with --val-episodes >= 1 "
                         f"(or --cache-only to cache the features of an existing encoder.safetensors)")
    t0 = time.perf_counter()
    if not args.cache_only and not train(args, out, data_camera(manifest)):
        if is_main():
            print(f"stopped after --stop-after {args.stop_after} steps; rerun the same command to continue")
        return {}
    ckpt = out / "encoder.safetensors"
    state, cfg = checkpoint.load(ckpt)
    frozen = FrozenEncoder.load(ckpt).to(args.device)
    weights = cfg.get("args", {})
    model = SlotAutoencoder(build_encoder(cfg["encoder"]), float(weights.get("depth_weight", 0.0)),
                            float(weights.get("fact_weight", 0.0)))
    model.load_state_dict(state)
    model.to(args.device)
    val = frames_dataset(base, "val")
    val_idx = np.linspace(0, len(val) - 1, min(len(val), args.val_frames)).astype(int)
    # every process: its share, all-reduced; a collection without a val split (--cache-only only) has no figures
    val_metrics = evaluate(model, val, val_idx, bf16=args.bf16) if has_val else None
    metrics = {"val": None, "val_frames": 0} if is_main() else {}  # rank 0's; the other ranks return it empty
    if is_main() and has_val:
        metrics = {"val": val_metrics, "val_frames": len(val_idx),
                   "psnr_mean_image_baseline": baseline_psnr(frames_dataset(base, "fit"), val, val_idx)}
        pick = np.linspace(0, len(val) - 1, 3).astype(int)
        recon_png = Path(args.recon_png) if args.recon_png else out / "recon.png"
        save_recon_png(model, val, pick, recon_png,
                       f"{preset.name} encoder, validation frames: PSNR {metrics['val']['psnr']:.2f} dB "
                       f"(mean-image baseline {metrics['psnr_mean_image_baseline']:.2f} dB)", bf16=args.bf16)
        save_loss_png(cfg.get("history", []), cfg.get("evals", []), out / "loss.png")
    written = sum(cache_features(frozen, root, out / "features") for root in roots)  # each process: its part
    if is_main():
        _finish(args, out, ckpt, state, cfg, frozen, metrics, written, t0)
    distributed.barrier()  # every process returns once rank 0 has written metrics.json
    return metrics


def _finish(args: Args, out: Path, ckpt: Path, state: dict, cfg: dict, frozen: FrozenEncoder, metrics: dict,
            written: int, t0: float) -> None:
    """Rank 0: the feature statistics, metrics.json and the checkpoint's metrics."""
    base = data_roots(args.data)[0]
    metrics["features"] = {s: feature_stats(base, out / "features", s) for s in ("fit", "val", "test")}
    metrics.update(step=cfg.get("step"), encoder_hash=encoder_hash(frozen.encoder), feature_files_written=written,
                   wall_s=time.perf_counter() - t0)
    checkpoint.save(ckpt, state, {**cfg, "metrics": metrics})
    write_json(out / "metrics.json", metrics, indent=1, newline=True)
    f = metrics["features"]["val"]
    if metrics["val"] is None:
        print(f"no val split: no PSNR figures; {written} feature files -> {out / 'features'}")
        return
    print(f"val PSNR {metrics['val']['psnr']:.2f} dB (mean-image baseline {metrics['psnr_mean_image_baseline']:.2f}); "
          f"val ||Z(t+4s)-Z(t)||^2 per token {f['delta_sq_per_token']:.4g} vs variance per token "
          f"{f['var_per_token']:.4g} (ratio {f['ratio']:.3f}); features -> {out / 'features'}")


if __name__ == "__main__":
    run_command(main)
