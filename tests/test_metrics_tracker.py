"""The metrics simulate every plan with ``tracker.rollout``; its vectorised fast path must equal the plain
per-plan control law (see ``metrics_reference.reference_rollout``)."""

from __future__ import annotations

import numpy as np
import pytest
from metrics_reference import lateral_plan, reference_rollout

from editwm_env.core.frames import pose_ego_to_world
from editwm_env.core.tracker import TrackerConfig, bicycle_step, control, densify_plan, rollout


@pytest.mark.parametrize("seed", range(4))
def test_rollout_matches_the_plain_control_law(seed):
    rng = np.random.default_rng(seed)
    K = 5
    v0 = float(rng.uniform(0.0, 30.0))
    ego = np.array([rng.uniform(-50, 50), rng.uniform(-10, 10), rng.uniform(-np.pi, np.pi), v0])
    plans = np.stack(
        [lateral_plan(v0, rng.uniform(-8, 8), rng.uniform(-9, 4), rng.uniform(1, 4)) for _ in range(K - 1)]
        + [np.zeros((8, 3))]  # stay put
    )
    plans[:, :, :2] += rng.normal(0, 0.3, (K, 8, 2))
    ref = densify_plan(pose_ego_to_world(plans, ego[:2], ego[2]), ego[:3], ego[3])
    cfg = TrackerConfig()
    accel0 = float(rng.uniform(-3.0, 2.0)) if seed % 2 else None
    states, accel, steer = rollout(cfg, np.tile(ego, (K, 1)), ref, accel0=accel0)
    assert states.shape == (K, 41, 4) and accel.shape == steer.shape == (K, 40)
    np.testing.assert_allclose(states, reference_rollout(cfg, np.tile(ego, (K, 1)), ref, accel0), rtol=0, atol=1e-9)
    # the public one-step functions give the same commands and states as the rollout
    a, d = control(cfg, states[:, 7], ref, 7, prev_accel=accel[:, 6])
    np.testing.assert_allclose(a, accel[:, 7], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d, steer[:, 7], rtol=0, atol=1e-12)
    np.testing.assert_allclose(bicycle_step(cfg, states[:, 7], a, d, 0.1), states[:, 8], rtol=0, atol=1e-12)
