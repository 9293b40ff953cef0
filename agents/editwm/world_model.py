"""The EditWM world model: a Normal predictor (WoTE-style state-action Transformer) and a gated, bounded correction.

docs/DESIGN.md section 5, in its notation. Shapes: B scenes, K candidate trajectories per scene, L = 4 history frames,
N = 64 tokens per frame (token n is slot n % 16 of camera n // 16: front, left, right, rear), d channels,
H = 8 waypoints (0.5 .. 4 s), M = 4 transitions of two waypoints each, e = the (8,) ego state.

    S_0 = HistoryEncoder(Z_{t-L+1..t})                        camera, slot and time embeddings
    a_0 = E_a([tau; e])
    [a_{m+1}; S_{m+1}] = D([a~_m; S~_m]),  m = 0 .. M-1       one shared Transformer D
        a~_m = a_m + mean(E_w(tau_{2m}), E_w(tau_{2m+1})) + T_m + A      A: action-type embedding
        S~_m = S_m + C_camera + C_slot + T_m
    Z^N = Z_t + P(S_M)                                        P zero-initialised: untrained, Z^N = Z_t
    Q   = LN(Z^N) + P_S(S_M) + B_Q                            (LN(Z^N) projected by P_Q when width < d)
    U   = TransformerDecoder(Q, [E_h(history) (L*N); E_tau(tau) (H); E_e(e) (1)])
    g   = sigmoid(P_g(U)) in (0, 1)^N,   dZ = B_Delta * tanh(P_J(U))    P_J zero-initialised: untrained, dZ = 0
    Z^E = Z^N + alpha * g * dZ

The history is encoded once per scene and shared by its K candidates; one call predicts all K futures.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from agents.editwm.blocks import Block, embedding, mlp
from agents.editwm.presets import HISTORY_FRAMES, NUM_VIEWS, SLOTS_PER_VIEW, get_preset

__all__ = ["WorldModelConfig", "HistoryEncoder", "NormalPredictor", "EditWMCorrection", "WorldModel",
           "feature_loss", "feature_errors", "editwm_loss", "gate_target", "calibrate", "Calibrator",
           "save_world_model", "load_world_model"]

EGO_DIM = 8  # speed, accel_lon, accel_lat, yaw_rate, 4-way command one-hot
HORIZON = 8  # waypoints at 0.5 .. 4 s
COS_WEIGHT = 0.1  # L_feat = MSE + 0.1 x cosine distance
BCE_WEIGHT, GATE_WEIGHT = 0.02, 0.001  # gate supervision and sparsity weights of the EditWM loss


@dataclass(frozen=True)
class WorldModelConfig:
    """Sizes of the world model (saved with every checkpoint)."""

    d: int = 128
    """Token width (the encoder's)."""
    width: int = 0
    """Model width inside both Transformers (0: d). Tokens enter through E_h / the query projection and leave
    through P / P_J, so a narrower model still predicts d-wide tokens."""
    heads: int = 4
    """Attention heads."""
    wm_layers: int = 2
    """Layers of the transition Transformer D (applied M times)."""
    correction_layers: int = 2
    """Layers of the correction decoder."""
    history_layers: int = 1
    """Layers of the history encoder (over all L x N history tokens)."""
    mlp_ratio: int = 4
    """Hidden width of every MLP / d."""
    history: int = HISTORY_FRAMES
    """L: history frames, oldest first."""
    views: int = NUM_VIEWS
    slots: int = SLOTS_PER_VIEW
    horizon: int = HORIZON
    """H: waypoints per trajectory."""
    transitions: int = 4
    """M: transitions, each consuming horizon / transitions waypoints."""
    preset: str = "custom"

    def __post_init__(self):
        if self.width < 0 or self.model_width % self.heads:
            raise ValueError(f"model width {self.model_width} (width={self.width}, d={self.d}) must be positive "
                             f"and divisible by heads = {self.heads}")
        if self.horizon % self.transitions:
            raise ValueError(f"horizon {self.horizon} must split evenly into {self.transitions} transitions")

    @property
    def tokens(self) -> int:
        """N: tokens per frame."""
        return self.views * self.slots

    @property
    def model_width(self) -> int:
        """Width of the Transformers (``width`` or, when 0, ``d``)."""
        return self.width or self.d

    @classmethod
    def from_preset(cls, name: str, **overrides) -> "WorldModelConfig":
        p = get_preset(name)
        return cls(**{"d": p.d, "width": p.wm_width, "heads": p.heads, "wm_layers": p.wm_layers,
                      "correction_layers": p.correction_layers, "preset": p.name, **overrides})

    @classmethod
    def from_dict(cls, d: dict) -> "WorldModelConfig":
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d})


# ---------------------------------------------------------------------------------------------------- inputs
class TokenEmbedding(nn.Module):
    """Camera + slot embedding of the N tokens of a frame: (N, d), token n = camera n // slots, slot n % slots."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.camera, self.slot = embedding(cfg.views, cfg.model_width), embedding(cfg.slots, cfg.model_width)

    def forward(self) -> torch.Tensor:
        return (self.camera[:, None] + self.slot[None]).flatten(0, 1)  # (N, d)


class InputNorm(nn.Module):
    """Standardises the ego state and the trajectory with statistics of the fitting split (set before training)."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        for name, shape in (("ego", (EGO_DIM,)), ("traj", (cfg.horizon, 3))):
            self.register_buffer(f"{name}_mean", torch.zeros(shape))
            self.register_buffer(f"{name}_std", torch.ones(shape))

    def forward(self, ego: torch.Tensor, traj: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return (ego - self.ego_mean) / self.ego_std, (traj - self.traj_mean) / self.traj_std  # (B, 8), (B, K, H, 3)


def check_inputs(cfg: WorldModelConfig, z_hist: torch.Tensor, ego: torch.Tensor, traj: torch.Tensor) -> None:
    L, N, d, H = cfg.history, cfg.tokens, cfg.d, cfg.horizon
    B = z_hist.shape[0]
    if z_hist.shape[1:] != (L, N, d):
        raise ValueError(f"z_hist must be (B, {L}, {N}, {d}) history tokens, got {tuple(z_hist.shape)}")
    if ego.shape != (B, EGO_DIM):
        raise ValueError(f"ego must be ({B}, {EGO_DIM}), got {tuple(ego.shape)}")
    if traj.dim() != 4 or traj.shape[0] != B or traj.shape[2:] != (H, 3):
        raise ValueError(f"traj must be ({B}, K, {H}, 3) candidate trajectories (add a K axis for one plan: "
                         f"traj[:, None]), got {tuple(traj.shape)}")


# ---------------------------------------------------------------------------------------------------- Normal
class HistoryEncoder(nn.Module):
    """S_0 (B, N, d) from the history tokens (B, L, N, d).

    A Transformer over all L x N history tokens with camera, slot and time embeddings, so every slot can look at
    every slot of every frame (motion between frames, objects moving between cameras); S_0 is its output at the
    last frame's N positions (Z_t's tokens, which the rollout then evolves)."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        w = cfg.model_width
        self.inp = nn.Linear(cfg.d, w)
        self.pos, self.time = TokenEmbedding(cfg), embedding(cfg.history, w)
        self.blocks = nn.ModuleList(Block(w, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.history_layers))
        self.ln = nn.LayerNorm(w)

    def forward(self, z_hist: torch.Tensor) -> torch.Tensor:
        B, L, N, d = z_hist.shape
        x = self.inp(z_hist) + self.time[:, None] + self.pos()  # (B, L, N, d)
        x = x.flatten(1, 2)  # (B, L*N, d)
        for block in self.blocks:
            x = block(x)
        return self.ln(x[:, -N:])  # (B, N, w)


class NormalPredictor(nn.Module):
    """Normal evolution Z^N of the scene under each candidate trajectory."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        d, self.cfg = cfg.model_width, cfg
        self.inputs = InputNorm(cfg)
        self.history = HistoryEncoder(cfg)
        self.action = mlp(cfg.horizon * 3 + EGO_DIM, d)  # E_a: a_0 from [tau; e]
        self.waypoint, self.waypoint_index = mlp(3, d), embedding(cfg.horizon, d)  # E_w
        self.time = embedding(cfg.transitions, d)  # T_m: transition time
        self.action_type = embedding(d)  # A: marks the action token
        self.pos = TokenEmbedding(cfg)  # camera + slot
        self.blocks = nn.ModuleList(Block(d, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.wm_layers))  # D
        self.ln_out, self.out = nn.LayerNorm(d), nn.Linear(d, cfg.d)  # P: model width -> token width

    def encode_history(self, z_hist: torch.Tensor) -> torch.Tensor:
        """S_0 (B, N, d) from z_hist (B, L, N, d)."""
        return self.history(z_hist)

    def embed_action(self, ego: torch.Tensor, traj: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """a_0 (B, K, d) and the pooled waypoint pairs (B, K, M, d) from normalised ego (B, 8), traj (B, K, H, 3)."""
        B, K, H, _ = traj.shape
        a0 = self.action(torch.cat([traj.flatten(-2), ego[:, None].expand(B, K, EGO_DIM)], -1))  # (B, K, d)
        w = self.waypoint(traj) + self.waypoint_index  # (B, K, H, d)
        pairs = w.unflatten(2, (self.cfg.transitions, -1)).mean(3)  # (B, K, M, d)
        return a0, pairs

    def rollout(self, z_hist: torch.Tensor, ego: torch.Tensor, traj: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Z^N (B, K, N, d) and S_M (B, K, N, w) for z_hist (B, L, N, d), ego (B, 8), traj (B, K, H, 3);
        w is the model width."""
        check_inputs(self.cfg, z_hist, ego, traj)
        B, K = traj.shape[:2]
        N, d = self.cfg.tokens, self.cfg.model_width
        ego, traj = self.inputs(ego, traj)
        s0 = self.encode_history(z_hist)  # (B, N, d), once per scene
        a, pairs = self.embed_action(ego, traj)  # (B, K, d), (B, K, M, d)
        a = a.reshape(B * K, 1, d)  # (BK, 1, d)
        s = s0[:, None].expand(B, K, N, d).reshape(B * K, N, d)  # (BK, N, d), shared by the K candidates
        pos = self.pos()  # (N, d)
        for m in range(self.cfg.transitions):
            a_m = a + pairs[:, :, m].reshape(B * K, 1, d) + self.time[m] + self.action_type  # a~_m (BK, 1, d)
            s_m = s + pos + self.time[m]  # S~_m (BK, N, d)
            x = torch.cat([a_m, s_m], dim=1)  # (BK, 1 + N, d)
            for block in self.blocks:
                x = block(x)
            a, s = x[:, :1], x[:, 1:]  # a_{m+1}, S_{m+1}
        s_M = s.reshape(B, K, N, d)
        z_N = z_hist[:, -1, None] + self.out(self.ln_out(s_M))  # Z^N = Z_t + P(S_M)  (B, K, N, d)
        return z_N, s_M


# ---------------------------------------------------------------------------------------------------- EditWM
class EditWMCorrection(nn.Module):
    """Gated, bounded correction of Z^N; its calibration buffers kappa (N,) and B_Delta (N, d) live here."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        d, N, self.cfg = cfg.model_width, cfg.tokens, cfg
        self.inputs = InputNorm(cfg)
        self.ln_q, self.P_S, self.B_Q = nn.LayerNorm(cfg.d), nn.Linear(d, d), embedding(N, d)
        # LN(Z^N) enters at the model width through P_Q (the identity when width = d, as in the equations)
        self.P_Q = nn.Identity() if d == cfg.d else nn.Linear(cfg.d, d, bias=False)
        self.E_h, self.hist_pos, self.hist_time = nn.Linear(cfg.d, d), TokenEmbedding(cfg), embedding(cfg.history, d)
        self.E_tau, self.tau_index = mlp(3, d), embedding(cfg.horizon, d)
        self.E_e = mlp(EGO_DIM, d)
        self.ln_mem = nn.LayerNorm(d)
        self.blocks = nn.ModuleList(Block(d, cfg.heads, cfg.mlp_ratio, cross=True)
                                    for _ in range(cfg.correction_layers))
        self.ln_out, self.P_g, self.P_J = nn.LayerNorm(d), nn.Linear(d, 1), nn.Linear(d, cfg.d)
        self.register_buffer("kappa", torch.ones(N))  # gate-target scale, per token
        self.register_buffer("B_Delta", torch.ones(N, cfg.d))  # jump bound, per token and channel
        self.register_buffer("calibrated", torch.tensor(False))

    def set_calibration(self, kappa: torch.Tensor, B_Delta: torch.Tensor) -> None:
        N, d = self.cfg.tokens, self.cfg.d
        if kappa.shape != (N,) or B_Delta.shape != (N, d):
            raise ValueError(f"calibration must be kappa ({N},), B_Delta ({N}, {d}); "
                             f"got {tuple(kappa.shape)}, {tuple(B_Delta.shape)}")
        self.kappa.copy_(kappa)
        self.B_Delta.copy_(B_Delta)
        self.calibrated.fill_(True)

    def memory(self, z_hist: torch.Tensor, ego: torch.Tensor, traj: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Memory tokens: per scene E_h(history) (B, L*N, d); per candidate [E_tau(tau); E_e(e)] (B, K, H+1, d)."""
        B, K = traj.shape[:2]
        h = self.E_h(z_hist) + self.hist_time[:, None] + self.hist_pos()  # (B, L, N, d)
        tau = self.E_tau(traj) + self.tau_index  # (B, K, H, d)
        e = self.E_e(ego)[:, None, None].expand(B, K, 1, self.cfg.model_width)  # (B, K, 1, w)
        return self.ln_mem(h.flatten(1, 2)), self.ln_mem(torch.cat([tau, e], dim=2))

    def correct(self, z_hist: torch.Tensor, ego: torch.Tensor, traj: torch.Tensor, z_N: torch.Tensor,
                s_M: torch.Tensor, alpha: float | torch.Tensor = 1.0
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Z^E (B, K, N, d), gate g (B, K, N) and jump dZ (B, K, N, d) for Z^N (B, K, N, d), S_M (B, K, N, w)."""
        check_inputs(self.cfg, z_hist, ego, traj)
        B, K, N, d = z_N.shape
        if s_M.shape != (B, K, N, self.cfg.model_width) or traj.shape[1] != K:
            raise ValueError(f"z_N {tuple(z_N.shape)}, s_M {tuple(s_M.shape)} and traj {tuple(traj.shape)} must "
                             f"agree on (B, K, N) with s_M {self.cfg.model_width} wide")
        ego, traj = self.inputs(ego, traj)
        memory = self.memory(z_hist, ego, traj)  # (B, L*N, d) per scene, (B, K, H+1, d) per candidate
        x = self.P_Q(self.ln_q(z_N)) + self.P_S(s_M) + self.B_Q  # Q (B, K, N, w)
        for block in self.blocks:
            x = block(x, memory)
        u = self.ln_out(x)  # U (B, K, N, d)
        g = torch.sigmoid(self.P_g(u)).squeeze(-1)  # (B, K, N), one gate per token
        dZ = self.B_Delta * torch.tanh(self.P_J(u))  # (B, K, N, d), |dZ| <= B_Delta
        z_E = z_N + alpha * g[..., None] * dZ  # (B, K, N, d)
        return z_E, g, dZ


class WorldModel(nn.Module):
    """Normal predictor + EditWM correction, with the validated correction strength alpha (a buffer)."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.cfg = cfg
        self.normal = NormalPredictor(cfg)
        self.correction = EditWMCorrection(cfg)
        self.register_buffer("alpha", torch.tensor(1.0))
        self.apply(_init_weights)
        # output heads start at zero on purpose: an untrained Normal copies Z_t, an untrained correction is 0
        for head in (self.normal.out, self.correction.P_J):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    @property
    def kappa(self) -> torch.Tensor:
        return self.correction.kappa

    @property
    def B_Delta(self) -> torch.Tensor:
        return self.correction.B_Delta

    def set_input_stats(self, ego_mean, ego_std, traj_mean, traj_std) -> None:
        """Input standardisation (ego (8,), trajectory (H, 3)) shared by both parts; a std below 1e-3 (an input that
        never varies on the fitting split) is replaced by 1, so an unseen value stays of order one."""
        def safe(std):
            return torch.where(std < 1e-3, torch.ones_like(std), std)
        for norm in (self.normal.inputs, self.correction.inputs):
            norm.ego_mean.copy_(ego_mean), norm.ego_std.copy_(safe(ego_std))
            norm.traj_mean.copy_(traj_mean), norm.traj_std.copy_(safe(traj_std))

    def predict(self, z_hist: torch.Tensor, ego: torch.Tensor, traj: torch.Tensor,
                alpha: float | None = None, corrected: bool = True) -> torch.Tensor:
        """Future tokens (B, K, N, d) of every candidate: Z^E (corrected) or Z^N. ``alpha`` defaults to the saved
        one."""
        z_N, s_M = self.normal.rollout(z_hist, ego, traj)
        if not corrected:
            return z_N
        return self.correction.correct(z_hist, ego, traj, z_N, s_M, self.alpha if alpha is None else alpha)[0]

    forward = predict


def _init_weights(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):  # nanoGPT's: N(0, 0.02), zero bias
        nn.init.normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


# ---------------------------------------------------------------------------------------------------- losses
def _check_pair(pred: torch.Tensor, target: torch.Tensor) -> None:
    assert pred.shape == target.shape and pred.dim() >= 2, \
        f"pred and target must both be (..., N, d), got {tuple(pred.shape)} and {tuple(target.shape)}"


def feature_errors(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-token squared error mean (..., N) and cosine similarity (..., N) of (..., N, d) tokens."""
    _check_pair(pred, target)
    return (pred - target).pow(2).mean(-1), F.cosine_similarity(pred, target, dim=-1)


def feature_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_feat = MSE + 0.1 x mean token-wise cosine distance, over (..., N, d) tokens; a scalar."""
    se, cos = feature_errors(pred, target)
    return se.mean() + COS_WEIGHT * (1.0 - cos).mean()


def gate_target(z_N: torch.Tensor, target: torch.Tensor, kappa: torch.Tensor) -> torch.Tensor:
    """y_n = rho_n / (rho_n + kappa_n), rho_n = ||R_n||^2 / d, R = Z^+ - Z^N: (..., N) for (..., N, d) inputs."""
    _check_pair(z_N, target)
    assert kappa.shape == z_N.shape[-2:-1], f"kappa must be ({z_N.shape[-2]},), got {tuple(kappa.shape)}"
    rho = (target - z_N).detach().pow(2).mean(-1)  # (..., N)
    return rho / (rho + kappa)


def editwm_loss(z_N: torch.Tensor, g: torch.Tensor, dZ: torch.Tensor, target: torch.Tensor, kappa: torch.Tensor,
                bce_weight: float = BCE_WEIGHT, gate_weight: float = GATE_WEIGHT
                ) -> tuple[torch.Tensor, dict[str, float]]:
    """L_feat(Z^N + sg(g) dZ, Z^+) + 0.02 BCE(g, y) + 0.001 mean(g), and its terms.

    z_N, dZ, target (..., N, d); g (..., N); kappa (N,). The feature term reaches the jump head only (the gate is
    detached there); the gate head learns from the BCE and sparsity terms."""
    _check_pair(z_N, target)
    assert dZ.shape == z_N.shape and g.shape == z_N.shape[:-1], \
        f"dZ must be {tuple(z_N.shape)} and g {tuple(z_N.shape[:-1])}; got {tuple(dZ.shape)}, {tuple(g.shape)}"
    feat = feature_loss(z_N + g.detach()[..., None] * dZ, target)
    bce = F.binary_cross_entropy(g, gate_target(z_N, target, kappa))
    sparsity = g.mean()
    loss = feat + bce_weight * bce + gate_weight * sparsity
    return loss, {"feat": feat.item(), "bce": bce.item(), "gate": sparsity.item()}


# ---------------------------------------------------------------------------------------------------- calibration
class Calibrator:
    """Streams residuals R = Z^+ - Z^N (S, N, d) and returns kappa (N,) and B_Delta (N, d) (see :func:`calibrate`)."""

    def __init__(self, percentile: float = 80.0, bound_scale: float = 4.0):
        self.q, self.scale = percentile / 100.0, bound_scale
        self.rho: list[torch.Tensor] = []  # (S_i, N) residual energy per scene and token
        self.sq_sum: torch.Tensor | None = None  # (N, d) sum of R^2 (float64)
        self.count = 0

    def update(self, residual: torch.Tensor) -> None:
        assert residual.dim() == 3, f"residuals must be (S, N, d), got {tuple(residual.shape)}"
        r = residual.detach().double()
        self.rho.append(r.pow(2).mean(-1).cpu())  # rho_n = ||R_n||^2 / d
        sq = r.pow(2).sum(0).cpu()  # (N, d)
        self.sq_sum = sq if self.sq_sum is None else self.sq_sum + sq
        self.count += r.shape[0]

    def result(self) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.count:
            raise ValueError("no residuals: calibration needs at least one scene")
        rho = torch.cat(self.rho)  # (S, N)
        kappa = torch.quantile(rho, self.q, dim=0)  # (N,), linear interpolation (numpy's default)
        B_Delta = self.scale * (self.sq_sum / self.count).sqrt()  # (N, d): 4 x RMS over scenes
        return kappa.float(), B_Delta.float()


def calibrate(residuals: torch.Tensor, percentile: float = 80.0, bound_scale: float = 4.0
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """kappa (N,) = 80th percentile over scenes of rho_n = ||R_n||^2 / d, and B_Delta (N, d) = 4 x the token- and
    channel-wise RMS of the residuals R (S, N, d) over scenes."""
    cal = Calibrator(percentile, bound_scale)
    cal.update(residuals)
    return cal.result()


# ---------------------------------------------------------------------------------------------------- checkpoints
def save_world_model(path, model: WorldModel, extra: dict | None = None, tensors: dict | None = None) -> None:
    """Weights (safetensors) + JSON config {"model": WorldModelConfig, **extra}; ``tensors`` adds e.g. optimizer
    state under their own keys."""
    from agents.editwm import checkpoint

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    state.update(tensors or {})
    checkpoint.save(path, state, {"model": dataclasses.asdict(model.cfg), **(extra or {})})


def load_world_model(path, map_location: str = "cpu") -> tuple[WorldModel, dict, dict]:
    """(model, config, extra tensors) from :func:`save_world_model`'s file."""
    from agents.editwm import checkpoint

    state, config = checkpoint.load(path)  # finite tensors (and their SHA-256 when recorded), or CheckpointError
    if not isinstance(config.get("model"), dict):
        raise checkpoint.CheckpointError(f"{path} is not a world-model checkpoint (its config has no 'model')")
    try:
        model = WorldModel(WorldModelConfig.from_dict(config["model"]))
    except (TypeError, ValueError, KeyError) as e:
        raise checkpoint.CheckpointError(f"{path}: its world-model config is invalid ({type(e).__name__}: {e})") from e
    extra = checkpoint.load_into(model, state, path, what="world-model weights", strict=False)
    return model.to(map_location), config, extra
