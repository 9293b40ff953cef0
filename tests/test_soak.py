"""benchmarks.soak: the real command with a tiny step count; an exception or RSS growth makes it fail."""

from __future__ import annotations

import gc
import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from highway_env.road.road import Road
from highway_env.vehicle.objects import RoadObject

from benchmarks import soak
from editwm_env.scenarios.registry import scenario_names


def test_smoke_every_scenario_and_agent_resets_and_passes(capsys):
    # 4-vehicle scenes with the shortest warm-up: what is soaked is every scenario and agent, not scene size
    out = soak.main(["--steps", "12", "--duration", "1.5", "--report-every", "4",
                     "--config", json.dumps({"scene": {"vehicles": 4, "warmup": 1.5}})])
    printed = capsys.readouterr().out
    n_pairs = 2 * len(scenario_names())
    assert out["errors"] == [] and 0 < out["rss_first"] <= out["rss_peak"] and out["rss_end"] > 0
    for s in scenario_names():  # every registered scenario gets an env per agent (built and reset up front)
        assert f"{s}/random" in printed and f"{s}/oracle" in printed
    # the baseline is taken after the warm-up round: one whole episode (<= 3 steps) of every pair, then 12 steps more
    assert out["warmup_episodes"] == n_pairs and n_pairs <= out["warmup_steps"] <= 3 * n_pairs
    assert out["steps"] == out["warmup_steps"] + 12 and out["episodes"] >= n_pairs + 4
    assert out["growth"] == pytest.approx(out["rss_end"] / out["rss_warm"] - 1.0)
    assert out["growth_vs_first"] == pytest.approx(out["rss_end"] / out["rss_first"] - 1.0)
    first, warm, end = (printed.index(k) for k in ("RSS after the first episode (highway/random",
                                                  f"RSS after the warm-up round (every pair's first episode: "
                                                  f"{n_pairs} episodes, {out['warmup_steps']} steps)",
                                                  f"RSS at the end (12 steps after the warm-up, {out['steps']} in all"))
    assert first < warm < end and printed.index("4 steps after the warm-up") > warm
    assert "vs after the warm-up round" in printed and "vs after the first episode" in printed
    assert "soak passed" in printed


def test_an_exception_is_counted_and_fails_the_run(monkeypatch):
    real = soak.make_agent
    calls = []

    def flaky(name):
        agent = real(name)
        if name == "random":
            act = agent.act

            def act_once_broken(obs, info=None):
                calls.append(1)
                if len(calls) == 3:
                    raise RuntimeError("simulated agent crash")
                return act(obs, info)

            agent.act = act_once_broken
        return agent

    monkeypatch.setattr(soak, "make_agent", flaky)
    monkeypatch.setattr(soak, "scenario_names", lambda: ("highway", "merge"))
    with pytest.raises(SystemExit, match="soak FAILED: 1 error"):
        soak.main(["--steps", "4", "--duration", "1", "--agents", "random", "--report-every", "0",
                   "--config", json.dumps({"scene": {"vehicles": 4, "warmup": 1.5}})])
    # warm-up: highway/random 2 steps, merge/random raises at its first (the 3rd act: that episode is left), then
    # 4 steps more (a 2-step episode of each pair)
    assert len(calls) == 2 + 1 + 4


def test_rss_growth_beyond_the_limit_fails_the_run(monkeypatch):
    sizes = iter(range(100, 100_000, 10))  # 10 MiB more at every reading: far above 5 %
    monkeypatch.setattr(soak, "rss_mib", lambda: float(next(sizes)))
    monkeypatch.setattr(soak, "scenario_names", lambda: ("highway",))
    with pytest.raises(SystemExit, match=r"RSS grew .* after the warm-up round \(limit 5 %\)"):
        soak.main(["--steps", "2", "--duration", "1", "--agents", "random", "--report-every", "1"])


@pytest.mark.parametrize("forecast", ["expert", "exact"])
def test_steps_and_resets_leave_no_cyclic_garbage(forecast):
    """The forecasts' road copies (fast_road.release) and the last episode's road (SceneWorld._reset) are freed by
    reference counting, not left to the cyclic collector: they used to pile up between full collections and grow
    the soak's RSS 5.6 % after the warm-up. With ``exact`` a "step" is the env's exact forecaster called on 3 plans
    (an env step rolls 97, ~5 s here, through the same code)."""
    env = gym.make("EditWM/Highway-v0", config={"forecast": forecast, "render_cameras": False,  # as the soak
                                                "scene": {"vehicles": 3, "warmup": 1.5}})
    u = env.unwrapped
    env.action_space.seed(3)

    def step():
        if forecast == "exact":
            plans = np.repeat(u._expert.plan_world()[None], 3, axis=0)
            u._forecaster.forecast(u.world, u._ego, plans, u._expert)
        else:
            env.step(env.action_space.sample())

    env.reset(seed=3)
    step()  # one-time allocations (a fast vehicle class each) before the check
    gc.collect()
    gc.set_debug(gc.DEBUG_SAVEALL)  # what the collector finds unreachable is kept in gc.garbage
    try:
        for _ in range(2):
            step()
        env.reset(seed=4)
        step()
        gc.collect()
        leaked = [o for o in gc.garbage if isinstance(o, (Road, RoadObject))]
    finally:
        gc.set_debug(0)
        gc.garbage.clear()
        env.close()
    assert leaked == []


def test_rss_readings_are_plausible():
    assert 10.0 < soak.rss_mib() <= soak.peak_rss_mib() * 1.01 + 1.0


def test_bad_arguments_exit_before_any_work():
    with pytest.raises(SystemExit, match="--steps"):
        soak.main(["--steps", "0"])
    with pytest.raises(SystemExit, match="--config must be a JSON object"):
        soak.main(["--config", "[4]"])
    out = subprocess.run([sys.executable, "-m", "benchmarks.soak", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--max-growth" in out.stdout and "--cameras" in out.stdout
