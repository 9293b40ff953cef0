"""Adapters that run agents written to other interfaces in EditWM-Env.

* :mod:`agents.adapters.navsim` -- an agent written to NAVSIM's ``compute_trajectory(agent_input)`` shape
  (no dependency on navsim itself);
* :mod:`agents.adapters.sb3` -- a saved stable-baselines3 model (``benchmarks.rl``) as an :class:`agents.Agent`.

Nothing is imported here, so ``import agents.adapters.navsim`` does not pull in stable-baselines3.
"""

__all__: list[str] = []
