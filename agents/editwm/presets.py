"""Model and data sizes of the EditWM planner, by preset.

``debug`` runs every command on CPU in seconds (tests use it); ``default`` trains on a laptop-class CPU;
``paper`` is the source paper's scale (d = 256, N = 64 tokens per frame, K = 96 candidates).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Preset", "PRESETS", "PresetError", "get_preset", "HISTORY_FRAMES", "NUM_VIEWS", "SLOTS_PER_VIEW", "NUM_CANDIDATES"]

HISTORY_FRAMES = 4  # L: camera frames t - 1.5 s .. t
NUM_VIEWS = 4  # front, left, right, rear
SLOTS_PER_VIEW = 16  # slot tokens per camera -> N = 64 tokens per frame
NUM_CANDIDATES = 96  # K


@dataclass(frozen=True)
class Preset:
    """Sizes shared by the encoder, world model, scorer and data collection."""

    name: str
    d: int
    """Token width."""
    encoder_layers: int
    """Patch-encoder depth (per camera)."""
    wm_layers: int
    """Layers of the Normal transition Transformer."""
    wm_width: int
    """Width inside the world model's Transformers (its tokens stay d wide)."""
    correction_layers: int
    """Layers of the EditWM correction decoder."""
    scorer_layers: int
    """Layers of the scorer's candidate-interaction Transformer."""
    heads: int
    """Attention heads everywhere."""
    image_height: int
    """Camera image height the encoder expects [px]."""
    image_width: int
    """Camera image width [px]."""
    episodes_per_scenario: int
    """Expert episodes collected per scenario and split unit (see agents.data.collect)."""
    episode_duration: float
    """Episode length used for data collection [s]."""

    @property
    def tokens(self) -> int:
        """N: tokens per frame (16 slots x 4 cameras)."""
        return SLOTS_PER_VIEW * NUM_VIEWS


PRESETS = {
    "debug": Preset("debug", d=32, encoder_layers=1, wm_layers=1, wm_width=32, correction_layers=1, scorer_layers=1,
                    heads=2, image_height=32, image_width=64, episodes_per_scenario=2, episode_duration=6.0),
    # default: a 64-wide, one-layer world model over the 128-wide tokens meets the 40 ms / 96-candidate CPU goal
    # (benchmarks.world_model_speed); 128 wide and two layers took 357 ms
    "default": Preset("default", d=128, encoder_layers=2, wm_layers=1, wm_width=64, correction_layers=1,
                      scorer_layers=2, heads=4, image_height=64, image_width=128, episodes_per_scenario=100,
                      episode_duration=30.0),
    "paper": Preset("paper", d=256, encoder_layers=4, wm_layers=4, wm_width=256, correction_layers=3, scorer_layers=3,
                    heads=8, image_height=64, image_width=128, episodes_per_scenario=800, episode_duration=30.0),
}


class PresetError(ValueError):
    """An unknown preset name."""


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise PresetError(f"unknown preset {name!r}; available: {', '.join(PRESETS)}")
    return PRESETS[name]
