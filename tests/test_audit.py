"""benchmarks.audit: the agent's episode is the closed-loop one, it never sees the privileged scores, and the
verdicts follow their definitions (hand-made decisions, constants independent of the code)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from agents import Agent, make_agent
from benchmarks import audit, closed_loop
from editwm_env.env import PRIVILEGED_INFO

TINY = {"scene": {"vehicles": 6, "duration": 3.0, "warmup": 1.5}, "render_cameras": False}


def test_privileged_info_holds_exactly_the_named_keys():
    plain = gym.make("EditWM/Highway-v0", config=TINY)
    full = gym.make("EditWM/Highway-v0", config={**TINY, "privileged_info": True})
    _, a = plain.reset(seed=3)
    _, b = full.reset(seed=3)
    assert set(b) - set(a) == set(PRIVILEGED_INFO)


class _Spy(Agent):
    """Keep-lane-ish: always candidate 9, and remembers every info key it was shown."""

    name = "spy"

    def __init__(self):
        self.seen: set[str] = set()

    def act(self, obs, info=None):
        self.seen |= set(info or {})
        return 9


def test_the_agent_drives_the_closed_loop_episode_and_never_sees_privileged_keys():
    spy = _Spy()
    row = audit.audit_episode(audit.make_env("highway", spy, TINY), spy, seed=5)
    assert not spy.seen & set(PRIVILEGED_INFO) and "time" in spy.seen
    ref = closed_loop.episode(closed_loop.make_env("highway", _Spy(), TINY, cameras=False), _Spy(), 5)
    for k in ("EPDMS", "NC", "EP", "progress", "collision_at_fault", "decisions"):
        assert row[k] == ref[k], k  # scoring every candidate changes no state: the same episode, bit for bit
    assert len(row["trace"]) == ref["decisions"] and all(d["action"] == 9 for d in row["trace"])


def test_the_oracle_has_no_regret():
    oracle = make_agent("oracle")
    row = audit.audit_episode(audit.make_env("highway", oracle, TINY), oracle, seed=2)
    assert row["regret"] == 0.0 and row["unsafe_picks"] == 0.0
    assert all(d["action"] == d["best"] for d in row["trace"])


def _d(nc: float, safe: bool, chosen: float = 0.9, best: float = 0.9) -> dict:
    return {"chosen_nc": nc, "safe_on_offer": safe, "chosen_epdms": chosen, "best_epdms": best}


def test_verdicts_follow_their_definitions():
    # four decisions: safe, then three whose chosen plan collides; a safe plan was on offer at the first of those
    decs = [_d(1.0, True), _d(0.0, True, 0.0, 0.8), _d(0.0, False, 0.0, 0.0), _d(0.0, False, 0.0, 0.0)]
    v = audit.episode_verdict(decs, at_fault=True)
    assert v == {"unsafe_picks": 0.25, "regret": pytest.approx(0.2), "foreseen": 3, "avoidable": True}
    v = audit.episode_verdict(decs[:1] + decs[2:], at_fault=True)  # the crash already unavoidable when foreseen
    assert v["foreseen"] == 2 and not v["avoidable"] and v["unsafe_picks"] == 0.0
    v = audit.episode_verdict(decs, at_fault=False)  # no at-fault collision: nothing foreseen
    assert v["foreseen"] == 0 and not v["avoidable"]
    rows = [{"scenario": "highway", "collision_at_fault": True, "EPDMS": 0.5, "trace": decs,
             **audit.episode_verdict(decs, True)},
            {"scenario": "merge", "collision_at_fault": False, "EPDMS": 1.0, "trace": decs[:1],
             **audit.episode_verdict(decs[:1], False)}]
    s = {r["scenario"]: r for r in audit.summarise(rows)}
    assert s["all"]["decisions"] == 5 and s["all"]["unsafe_picks"] == pytest.approx(1 / 5)
    assert s["all"]["at_fault"] == 0.5 and s["merge"]["avoidable"] != s["merge"]["avoidable"]  # NaN: no crash
    assert s["highway"]["foreseen_median"] == 3.0


def test_main_writes_its_files_and_refuses_plan_agents(tmp_path, capsys):
    out = tmp_path / "a"
    res = audit.main(["--agent", "keep_lane", "--num-seeds", "1", "--config", json.dumps(TINY), "--out", str(out)])
    assert (out / "audit.json").is_file() and (out / "audit.png").is_file()
    assert json.loads((out / "audit.json").read_text())["summary"][-1]["episodes"] == 1 == len(res["episodes"])
    assert np.isfinite(res["summary"][-1]["regret"])
    with pytest.raises(SystemExit, match="drives its own plans"):
        audit.main(["--agent", "constant_velocity", "--num-seeds", "1", "--config", json.dumps(TINY),
                    "--out", str(tmp_path / "b")])
    with pytest.raises(SystemExit, match="--num-seeds"):
        audit.main(["--agent", "keep_lane", "--num-seeds", "0", "--out", str(tmp_path / "c")])


def test_an_unknown_agent_is_refused_before_any_work(tmp_path):
    with pytest.raises(SystemExit, match="agent no_such_agent"):
        audit.main(["--agent", "no_such_agent", "--out", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()  # refused before any work
