"""EditWM-Env: NAVSIM-style closed-loop driving evaluation on highway-env.

Importing this package registers the environments (and does nothing else)::

    import gymnasium as gym
    import editwm_env  # noqa: F401
    env = gym.make("EditWM/Highway-v0")
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_IDS = ("EditWM/Highway-v0", "EditWM/Merge-v0", "EditWM/TwoWay-v0")

_SCENARIO_OF = {"EditWM/Highway-v0": "highway", "EditWM/Merge-v0": "merge", "EditWM/TwoWay-v0": "two_way"}

for _env_id, _scenario in _SCENARIO_OF.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="editwm_env.env:EditWMEnv",
            kwargs={"scenario": _scenario},
            # the episode length is part of the scene config (truncation happens inside the env)
            disable_env_checker=False,
        )

__all__ = ["ENV_IDS", "__version__"]
