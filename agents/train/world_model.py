"""Stages 1 and 2 of the staged learning (docs/DESIGN.md section 6): Normal predictor, calibration, EditWM correction
and alpha.

    python -m agents.train.world_model normal    --data data/default --features checkpoints/default/encoder/features \
        --preset default --out checkpoints/default/world_model
    python -m agents.train.world_model calibrate --data ... --features ... --out checkpoints/default/world_model
    python -m agents.train.world_model editwm    --data ... --features ... --out checkpoints/default/world_model

Files in ``--out`` (each .safetensors carries its JSON config, agents.editwm.checkpoint):

* ``normal.safetensors``      best-validation Normal (expert trajectories, MSE + 0.1 cosine distance, AdamW);
* ``calibrated.safetensors``  the same + kappa (N,) and B_Delta (N, d) from the fitting split's residuals;
* ``editwm.safetensors``      + the best-validation correction (Normal frozen, alpha = 1) and the alpha chosen on
  validation over 0, 0.1, ..., 1 (``--alpha-rule``: the lowest MSE, or the most improved scenes within the MSE
  target): the world model the planner uses;
* ``<stage>_last.safetensors`` weights + AdamW state + epoch + curves: rerunning a stage continues from it;
* ``<stage>_loss.png``, ``editwm_alpha.png``.

Every stage also runs data-parallel under ``torchrun`` (DistributedDataParallel, agents/train/distributed.py):

    torchrun --nproc_per_node 2 -m agents.train.world_model normal --batch-size 32 ...          # 2 CPU processes
    torchrun --nproc_per_node 8 -m agents.train.world_model editwm --device cuda --bf16 ...     # 8 GPUs, nccl

* ``--batch-size`` is the GLOBAL batch: every process walks the same seeded scene order and takes its contiguous
  share of each global batch, so N processes see what one process with the same ``--batch-size`` sees and train
  the same model up to float rounding (tests/test_distributed.py: 2 processes against 1). The number of processes
  does not change the run; to use more of them, raise the global batch (and the learning rate) yourself.
* Validation sums (loss, MSE, cosine, the alpha sweep) are all-reduced over processes. Calibration: each process
  computes the residuals of its share of the fitting split; the per-scene residual energies are gathered (the 80th
  percentile needs all of them: S x N floats, small) and the squared sums added, so kappa and B_Delta are those
  of the whole split, as in one process.
* Only rank 0 writes checkpoints and plots and prints (progress bars off elsewhere). Resuming works as in one
  process: every rank reads ``<stage>_last.safetensors`` (``--out`` must be visible to all of them), with any
  number of processes.

``--bf16``: bfloat16 autocast for every forward pass of the stage (training steps, validation, calibration, the
alpha sweep; CPU or CUDA). Weights, optimizer state, losses and statistics stay float32 (float64 sums).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Subset
from tqdm import tqdm

from agents.train import common, distributed
from agents.train.common import (StageArgs, init_command, make_optimizer, run_command, seed_everything, stage_cli,
                                 wrote)
from agents.train.distributed import is_main
from agents.editwm.world_model import (Calibrator, WorldModel, WorldModelConfig, editwm_loss, feature_errors, feature_loss,
                                load_world_model, save_world_model)

__all__ = ["Args", "train_normal", "run_calibration", "train_editwm", "main", "seed_everything", "STAGES"]


@dataclass
class Args(StageArgs):
    """Train one stage of the world model (the shared fields: agents.train.common.StageArgs)."""

    stage: str = "normal"
    """normal | calibrate | editwm."""
    out: str = "checkpoints/default/world_model"
    """Output directory of every stage's checkpoints and plots."""
    epochs: int = 30
    """Training epochs (normal, editwm); a rerun with more epochs continues."""
    batch_size: int = 32
    """Scenes per step: the GLOBAL batch, split among torchrun's processes (each takes batch_size / N)."""
    alpha_rule: str = "mse"
    """How the editwm stage picks alpha on validation: mse (the lowest MSE) or share (the most scenes improved over
    Normal among the alphas whose MSE ratio to Normal meets agents.train.wm_eval's 0.9465 target; the lowest MSE
    where none does). A small alpha improves scenes more consistently but by less: the two paper targets pull apart."""
    counterfactuals: int = 0
    """Also train (and validate) on up to this many counterfactual futures per scene (a collection made with
    agents.data.collect --counterfactuals): each is one more row (the scene's inputs, that plan, its rendered
    future), so a step sees the batch's realised futures and all of its counterfactual ones. 0: realised only."""


STAGE_FILES = {"normal": "normal.safetensors", "calibrate": "calibrated.safetensors", "editwm": "editwm.safetensors"}
ALPHA_GRID = [round(0.1 * i, 1) for i in range(11)]


open_datasets = common.open_feature_datasets  # tests replace this name to inject datasets
n_batches = common.n_batches


ROWS = ("expert", "all", "counterfactual")


def _tensors(b: dict, device: str, rows: str = "expert") -> tuple[torch.Tensor, ...]:
    """(z_hist (R, L, N, d), ego (R, 8), plan (R, 1, H, 3), z_future (R, N, d)) of a collated batch of B scenes on
    ``device``: one row per (scene, future). ``rows`` 'expert': the realised future of every scene (R = B);
    'counterfactual': every valid counterfactual future of the batch (``cf_*``, agents.data.collect
    --counterfactuals), the scene's inputs repeated; 'all': both, the realised ones first."""
    z_hist, ego, plan, target = b["z_hist"], b["ego"], b["expert_future"], b["z_future"]
    if rows not in ROWS:
        raise ValueError(f"rows must be one of {ROWS}, got {rows!r}")
    if rows != "expert" and "cf_valid" in b:
        s, c = b["cf_valid"].nonzero(as_tuple=True)
        cf = (z_hist[s], ego[s], b["cf_actions"][s, c], b["cf_z"][s, c])
        z_hist, ego, plan, target = cf if rows == "counterfactual" else (
            torch.cat([a, x]) for a, x in zip((z_hist, ego, plan, target), cf))
    elif rows == "counterfactual":
        z_hist, ego, plan, target = (t[:0] for t in (z_hist, ego, plan, target))
    return tuple(t.to(device) for t in (z_hist, ego, plan[:, None], target))


def _rows(args) -> str:
    """The rows a stage trains and validates on: every future where it reads counterfactual ones."""
    return "all" if getattr(args, "counterfactuals", 0) else "expert"


def batches(ds: Dataset, args: Args, shuffle: bool, epoch: int = 0, rows: str | None = None):
    """Batches of (z_hist, ego, plan, z_future) (see :func:`_tensors`) of one process (the whole batch)."""
    rows = rows or _rows(args)
    return common.batches(ds, args, lambda b: _tensors(b, args.device, rows), shuffle, epoch)


def train_batches(ds: Dataset, args: Args, epoch: int):
    """(n, total, batch) of :func:`agents.train.common.train_batches`, batches as :func:`_tensors`."""
    return common.train_batches(ds, args, epoch, lambda b: _tensors(b, args.device, _rows(args)))


def eval_batches(ds: Dataset, args: Args):
    """This process's (non-empty) shares of the unshuffled batches; their sums are then all-reduced."""
    return common.eval_batches(ds, args, lambda b: _tensors(b, args.device, _rows(args)))


def autocast(args: Args):
    """bfloat16 autocast on args.device with ``--bf16``, else a no-op context."""
    return common.autocast(args.device, args.bf16)


def input_stats(ds: Dataset, max_scenes: int = 4096, seed: int = 0) -> dict[str, torch.Tensor]:
    """Mean and std of the ego state (8,) and trajectories (H, 3) (candidates where present, else the expert's)."""
    idx = torch.randperm(len(ds), generator=torch.Generator().manual_seed(seed))[:max_scenes].tolist()
    ego, traj = [], []
    for b in DataLoader(Subset(ds, idx), batch_size=256):
        ego.append(b["ego"])
        traj.append(b["candidates"].flatten(0, 1) if "candidates" in b else b["expert_future"])
    ego, traj = torch.cat(ego), torch.cat(traj)  # (S, 8), (S', H, 3)
    return {"ego_mean": ego.mean(0), "ego_std": ego.std(0), "traj_mean": traj.mean(0), "traj_std": traj.std(0)}


def fingerprint(module: torch.nn.Module) -> str:
    """Short SHA-256 of a module's weights: ties a calibration and a correction to the Normal they were fit on."""
    return common.weights_sha256(module)[:16]


def save_resume(path: Path, model: WorldModel, opt, state: dict, args: Args) -> None:
    tensors, skeleton = common.optimizer_tensors(opt)
    save_world_model(path, model, {**state, "normal_fingerprint": fingerprint(model.normal), "optim": skeleton,
                                   "args": dataclasses.asdict(args)}, tensors)


def try_resume(path: Path, model: WorldModel, opt, args: Args) -> dict | None:
    """Restores model weights and optimizer from ``path``; returns its state (epoch, best, history) or None."""
    return common.try_resume(path, args.fresh, lambda p: _restore(p, model, opt, args.counterfactuals))


def _restore(path: Path, model: WorldModel, opt, counterfactuals: int = 0) -> dict:
    """Loads the weights and optimizer state of the ``<stage>_last`` checkpoint ``path`` after checking that it
    continues this model (same config; a correction: the same Normal) on the same rows (``--counterfactuals``);
    returns its config."""
    from agents.editwm.checkpoint import unflatten_state

    saved, config, extra = load_world_model(path)
    was = config.get("args", {}).get("counterfactuals", 0)
    if was != counterfactuals:
        raise ValueError(f"{path} was trained with --counterfactuals {was}, not {counterfactuals}; rerun with "
                         f"--counterfactuals {was}, or --fresh")
    if config["model"] != dataclasses.asdict(model.cfg):
        raise ValueError(f"{path} was trained with {config['model']}, not {dataclasses.asdict(model.cfg)}; "
                         "use another --out or --fresh")
    if path.name.startswith("editwm") and config.get("normal_fingerprint") != fingerprint(model.normal):
        raise ValueError(f"{path} continues a correction of another Normal than the calibrated one; rerun with "
                         "--fresh")
    model.load_state_dict(saved.state_dict())
    opt.load_state_dict(unflatten_state(extra, config["optim"]))
    return config


def train_loop(args: Args, model: WorldModel, module: torch.nn.Module, fit: Dataset, stage: str, step, validate,
               best_path: Path, extra: dict) -> dict:
    """Epochs of ``step(batch) -> (loss, terms)`` on ``module``'s parameters; after each epoch ``validate() ->
    dict`` (key 'score': lower is better) decides the best checkpoint; the last state is saved for resuming.

    Under torchrun ``step`` runs on this process's share of each global batch through a DDP-wrapped module and
    returns the mean over the share; scaled by :func:`agents.train.distributed.loss_scale`, DDP's averaged gradient is
    the global batch mean's. The logged losses are global batch means (all-reduced)."""
    out = Path(args.out)
    last = out / f"{stage}_last.safetensors"
    opt = make_optimizer(module, args)
    state = try_resume(last, model, opt, args) or {"epoch": 0, "best": math.inf, "history": {}}
    for epoch in range(state["epoch"], args.epochs):
        module.train()
        total, count = 0.0, 0
        bar = tqdm(train_batches(fit, args, epoch), total=n_batches(fit, args),
                   desc=f"{stage} {epoch + 1}/{args.epochs}", leave=False, disable=not is_main())
        for n, size, batch in bar:
            loss, terms = step(batch)
            opt.zero_grad(set_to_none=True)
            scale = distributed.loss_scale(n, size)  # world x n / size: 1.0 in one process
            (loss if scale == 1.0 else loss * scale).backward()
            torch.nn.utils.clip_grad_norm_(module.parameters(), args.grad_clip)
            opt.step()
            values = torch.tensor([loss.item(), *terms.values()], dtype=torch.float64)
            values = distributed.all_reduce_sum(values * (n / size)).tolist()  # global batch means
            total, count = total + values[0], count + 1
            bar.set_postfix(loss=f"{total / count:.4f}", **{k: f"{v:.4f}" for k, v in zip(terms, values[1:])})
        module.eval()
        metrics = {"train/loss": total / max(count, 1), **validate()}
        for k, v in metrics.items():
            state["history"].setdefault(k, []).append(v)
        state["epoch"] = epoch + 1
        if metrics["val/score"] < state["best"]:
            state["best"] = metrics["val/score"]
            if is_main():
                save_world_model(best_path, model, {**extra, "epoch": epoch + 1, "metrics": metrics,
                                                    "args": dataclasses.asdict(args)})
        if is_main():
            save_resume(last, model, opt, state, args)
            print(f"{stage} epoch {epoch + 1}: " + ", ".join(f"{k} {v:.5f}" for k, v in metrics.items()))
    if is_main():
        losses = {k: (v, "-o") for k, v in state["history"].items() if "loss" in k}
        common.plot_curves([common.Panel(losses, "loss", f"{stage}: {args.preset}", log=True)],
                           out / f"{stage}_loss.png")
    distributed.barrier()  # rank 0's checkpoints exist before any rank reads them
    return state


@torch.no_grad()
def evaluate_normal(model: WorldModel, ds: Dataset, args: Args) -> dict[str, float]:
    sums, n = np.zeros(3), 0
    for z_hist, ego, expert, z_plus in eval_batches(ds, args):
        with autocast(args):
            z_N = model.normal.rollout(z_hist, ego, expert)[0][:, 0].float()  # (B, N, d)
        se, cos = feature_errors(z_N, z_plus)  # (B, N) each
        b = z_hist.shape[0]
        sums += b * np.array([feature_loss(z_N, z_plus).item(), se.mean().item(), cos.mean().item()])
        n += b
    sums, n = distributed.all_reduce_sum(torch.from_numpy(sums)).numpy(), distributed.all_reduce_sum(n)
    loss, mse, cos = sums / n
    return {"val/loss": loss, "val/mse": mse, "val/cos": cos, "val/score": loss}


def train_normal(args: Args, fit: Dataset, val: Dataset) -> Path:
    """Stage 1: the Normal predictor under the expert trajectory."""
    seed_everything(args.seed)
    model = WorldModel(WorldModelConfig.from_preset(args.preset)).to(args.device)
    model.set_input_stats(**{k: v.to(args.device) for k, v in input_stats(fit, seed=args.seed).items()})
    net = distributed.wrap(model.normal, args.device, method="rollout")  # DDP under torchrun

    def step(batch):
        z_hist, ego, expert, z_plus = batch
        with autocast(args):
            z_N = net(z_hist, ego, expert)[0][:, 0]  # (B, N, d)
        return feature_loss(z_N.float(), z_plus), {}

    best = Path(args.out) / STAGE_FILES["normal"]
    train_loop(args, model, model.normal, fit, "normal", step, lambda: evaluate_normal(model, val, args), best,
               {"stage": "normal", "preset": args.preset})
    return best


@torch.no_grad()
def run_calibration(args: Args, fit: Dataset) -> Path:
    """kappa and B_Delta from the residuals R = Z^+ - Z^N of the frozen Normal on the fitting split."""
    model, config, _ = load_world_model(Path(args.out) / STAGE_FILES["normal"], args.device)
    model.eval()
    cal = Calibrator()
    for z_hist, ego, expert, z_plus in tqdm(eval_batches(fit, args), total=n_batches(fit, args),
                                            desc="calibrate", disable=not is_main()):
        with autocast(args):
            z_N = model.normal.rollout(z_hist, ego, expert)[0][:, 0]  # (B, N, d)
        cal.update(z_plus - z_N.float())
    kappa, B_Delta = merge_calibration(cal, model.cfg.tokens, model.cfg.d).result()
    model.correction.set_calibration(kappa.to(args.device), B_Delta.to(args.device))
    summary = {"normal_fingerprint": fingerprint(model.normal), "scenes": cal.count, "kappa_mean": kappa.mean().item(),
               "kappa_min": kappa.min().item(), "kappa_max": kappa.max().item(), "B_Delta_mean": B_Delta.mean().item()}
    path = Path(args.out) / STAGE_FILES["calibrate"]
    if is_main():
        print("calibration: " + ", ".join(f"{k} {v:.5g}" for k, v in summary.items() if k != "normal_fingerprint"))
        save_world_model(path, model, {"stage": "calibrate", "preset": config.get("preset"),
                                       "normal_metrics": config.get("metrics"), "calibration": summary})
    return path


def merge_calibration(cal: Calibrator, tokens: int, d: int) -> Calibrator:
    """Under torchrun: every process's residual energies (S_r, N) gathered and squared sums (N, d) added, so the
    percentile and RMS are over the whole split; ``cal`` itself in one process."""
    if distributed.world() == 1:
        return cal
    rho = torch.cat(cal.rho) if cal.rho else torch.zeros(0, tokens, dtype=torch.float64)
    sq = cal.sq_sum if cal.sq_sum is not None else torch.zeros(tokens, d, dtype=torch.float64)
    cal.rho, cal.sq_sum = [distributed.all_gather_cat(rho)], distributed.all_reduce_sum(sq)
    cal.count = round(distributed.all_reduce_sum(float(cal.count)))
    return cal


@torch.no_grad()
def correction_outputs(model: WorldModel, ds: Dataset, args: Args):
    """Per batch (this process's share): Z^N (B, N, d), g (B, N), dZ (B, N, d), Z^+ (B, N, d) under the expert
    trajectory, float32."""
    for z_hist, ego, expert, z_plus in eval_batches(ds, args):
        with autocast(args):
            z_N, s_M = model.normal.rollout(z_hist, ego, expert)
            _, g, dZ = model.correction.correct(z_hist, ego, expert, z_N, s_M, 1.0)
        yield z_N[:, 0].float(), g[:, 0].float(), dZ[:, 0].float(), z_plus


ALPHA_RULES = ("mse", "share")


def check_alpha_rule(rule: str, error: type[Exception] = SystemExit) -> None:
    """``error`` naming the rules where ``rule`` is not one of :data:`ALPHA_RULES` (the CLIs' check and
    :func:`pick_alpha`'s)."""
    if rule not in ALPHA_RULES:
        raise error(f"--alpha-rule must be one of {', '.join(ALPHA_RULES)}; got {rule!r}")


def alpha_sweep(model: WorldModel, ds: Dataset, args: Args, grid=ALPHA_GRID) -> dict[float, float]:
    """Validation MSE of Z^N + alpha g dZ for every alpha in the grid (one pass)."""
    return alpha_sweep_stats(model, ds, args, grid)["mse"]


def alpha_sweep_stats(model: WorldModel, ds: Dataset, args: Args, grid=ALPHA_GRID) -> dict:
    """One validation pass for every alpha in the grid: {"mse": {alpha: MSE}, "improved": {alpha: share of scenes
    whose MSE is below Normal's}, "mse_normal": Normal's MSE}."""
    se, better = torch.zeros(len(grid), dtype=torch.float64), torch.zeros(len(grid), dtype=torch.float64)
    se_N, n = torch.zeros(1, dtype=torch.float64), 0
    a = torch.tensor(grid, device=args.device)[:, None, None, None]  # (A, 1, 1, 1)
    for z_N, g, dZ, z_plus in correction_outputs(model, ds, args):
        z_E = z_N + a * (g[..., None] * dZ)  # (A, B, N, d)
        scene = (z_E - z_plus).pow(2).mean((2, 3))  # (A, B)
        scene_N = (z_N - z_plus).pow(2).mean((1, 2))  # (B,)
        se += scene.sum(1).double().cpu()
        better += (scene < scene_N).sum(1).double().cpu()
        se_N += scene_N.sum().double().cpu()
        n += z_N.shape[0]
    se, better, se_N, n = (distributed.all_reduce_sum(x) for x in (se, better, se_N, n))
    return {"mse": {alpha: (s / n).item() for alpha, s in zip(grid, se)},
            "improved": {alpha: (b / n).item() for alpha, b in zip(grid, better)}, "mse_normal": (se_N / n).item()}


def pick_alpha(stats: dict, rule: str) -> float:
    """The alpha of :func:`alpha_sweep_stats` that ``rule`` picks (``ALPHA_RULES``; module docstring)."""
    check_alpha_rule(rule, ValueError)
    mse = stats["mse"]
    lowest = min(mse, key=mse.get)
    if rule == "mse":
        return lowest
    from agents.train.wm_eval import choose_alpha  # the rule wm_eval reports with (a module-level import is a cycle)

    rows = [{"alpha": a, "mse_ratio": mse[a] / stats["mse_normal"], "improved_share": stats["improved"][a]}
            for a in mse]
    pick = choose_alpha(rows)
    return pick["alpha"] if pick is not None else lowest


def train_editwm(args: Args, fit: Dataset, val: Dataset) -> Path:
    """Stage 2: the correction on the frozen, calibrated Normal at alpha = 1, then alpha on validation."""
    seed_everything(args.seed)
    out = Path(args.out)
    model, config, _ = load_world_model(out / STAGE_FILES["calibrate"], args.device)
    if not bool(model.correction.calibrated):
        raise ValueError(f"{out / STAGE_FILES['calibrate']} holds no calibration; run the calibrate stage first")
    if fingerprint(model.normal) != fingerprint(load_world_model(out / STAGE_FILES["normal"])[0].normal):
        raise ValueError(f"{out / STAGE_FILES['calibrate']} was calibrated on an older {STAGE_FILES['normal']}; "
                         "rerun the calibrate stage")
    model.normal.requires_grad_(False).eval()
    kappa = model.kappa
    net = distributed.wrap(model.correction, args.device, method="correct")  # DDP under torchrun; Normal stays out

    def step(batch):
        z_hist, ego, expert, z_plus = batch
        with autocast(args):
            with torch.no_grad():
                z_N, s_M = model.normal.rollout(z_hist, ego, expert)  # frozen
            _, g, dZ = net(z_hist, ego, expert, z_N, s_M, 1.0)
        return editwm_loss(z_N[:, 0].float(), g[:, 0].float(), dZ[:, 0].float(), z_plus, kappa)

    def validate():
        loss = se = se_N = n = 0.0
        for z_N, g, dZ, z_plus in correction_outputs(model, val, args):
            b = z_N.shape[0]
            loss += editwm_loss(z_N, g, dZ, z_plus, kappa)[0].item() * b
            se += (z_N + g[..., None] * dZ - z_plus).pow(2).mean().item() * b
            se_N += (z_N - z_plus).pow(2).mean().item() * b
            n += b
        if distributed.world() > 1:
            sums = torch.tensor([loss, se, se_N, n], dtype=torch.float64)
            loss, se, se_N, n = distributed.all_reduce_sum(sums).tolist()
        return {"val/loss": loss / n, "val/mse": se / n, "val/mse_normal": se_N / n, "val/score": se / n}

    best = out / "editwm_best.safetensors"
    extra = {"stage": "editwm_alpha1", "preset": config.get("preset", args.preset), "calibration":
             config.get("calibration"), "normal_metrics": config.get("normal_metrics")}
    train_loop(args, model, model.correction, fit, "editwm", step, validate, best, extra)

    model, best_config, _ = load_world_model(best, args.device)
    model.eval()
    stats = alpha_sweep_stats(model, val, args)
    sweep = stats["mse"]
    alpha = pick_alpha(stats, args.alpha_rule)
    model.alpha.fill_(alpha)
    path = out / STAGE_FILES["editwm"]
    if is_main():
        print("alpha sweep (validation MSE / scenes improved): " + ", ".join(
            f"{a:.1f}: {v:.5f} / {100 * stats['improved'][a]:.1f} %" for a, v in sweep.items())
              + f" -> alpha = {alpha:.1f} ({args.alpha_rule} rule)")
        _plot_alpha(sweep, alpha, out / "editwm_alpha.png")
        save_world_model(path, model, {**best_config, "stage": "editwm", "alpha": alpha, "alpha_rule": args.alpha_rule,
                                       "alpha_sweep": {f"{a:.1f}": v for a, v in sweep.items()},
                                       "alpha_improved": {f"{a:.1f}": v for a, v in stats["improved"].items()},
                                       "alpha_mse_normal": stats["mse_normal"]})
    return path


def _plot_alpha(sweep: dict[float, float], alpha: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(list(sweep), list(sweep.values()), marker="o")
    ax.axvline(alpha, color="k", ls="--", lw=1)
    ax.set(xlabel="alpha", ylabel="validation MSE", title=f"EditWM correction strength (chosen {alpha:.1f})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


STAGES = {
    "normal": lambda a, ds: train_normal(a, ds[a.fit_split], ds[a.val_split]),
    "calibrate": lambda a, ds: run_calibration(a, ds[a.fit_split]),
    "editwm": lambda a, ds: train_editwm(a, ds[a.fit_split], ds[a.val_split]),
}


def parse_args(argv=None) -> Args:
    args = stage_cli(Args, STAGES, argv, __doc__)
    check_alpha_rule(args.alpha_rule)  # before any data is read
    return args


def main(argv=None) -> Path:
    """One stage; under torchrun every process runs this (the process group is joined here, left at exit)."""
    args = parse_args(argv)
    init_command(args)
    seed_everything(args.seed)
    splits = [args.fit_split] + ([args.val_split] if args.stage != "calibrate" else [])
    datasets = open_datasets(args, splits)
    if args.counterfactuals:
        from agents.data.dataset import stored_counterfactuals

        if not stored_counterfactuals(datasets[args.fit_split]):
            raise SystemExit(f"--counterfactuals {args.counterfactuals}: {args.data} holds no counterfactual futures "
                             "in its fit split (collect with agents.data.collect --counterfactuals C)")
    return wrote(STAGES[args.stage](args, datasets))  # once rank 0 has written the files


if __name__ == "__main__":
    run_command(main)
