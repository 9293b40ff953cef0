"""EditWM-Env: NAVSIM-style closed-loop driving evaluation on highway-env.

Importing this package registers the environments (and does nothing else)::

    import gymnasium as gym
    import editwm_env  # noqa: F401
    env = gym.make("EditWM/Highway-v0")

The scenarios and their ids live in :mod:`editwm_env.scenarios`; importing it registers every built-in one with
Gymnasium, and :func:`editwm_env.scenarios.register_scenario` registers more.
"""

from editwm_env.scenarios import env_ids as _env_ids

__version__ = "0.1.0"

ENV_IDS = _env_ids()
"""The Gymnasium ids of the built-in scenarios; ``editwm_env.scenarios.env_ids()`` also lists ones added later."""

__all__ = ["ENV_IDS", "__version__"]
