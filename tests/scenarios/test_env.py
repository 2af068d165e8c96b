"""``TeleopPickup-v0``: registered on ``import scenarios`` (without loading torch or PyBullet),
passes Gymnasium's checker, pauses the episode at every hand frame for the agent's decision,
and the scenario's proactive rule written as a policy over it gives the scenario's episode."""

import subprocess
import sys
from collections import deque
from types import SimpleNamespace

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from scenarios.channel import LatencyChannel
from scenarios.env import ProactiveRule
from scenarios.episode import PickupEpisode, run_episode
from scenarios.pickup import PickupConfig, load_trials

WALL_KEYS = {"wall_s"}
# (every wall-clock field of the session's summary says so in its name)


@pytest.fixture(scope="module")
def trial():
    """The first fresh reach of ``python -m scenarios.pickup --seed 0``."""
    return load_trials(PickupConfig.of(trials=1, seed=0))[0]


def test_registered_on_import_without_the_heavy_modules():
    code = ("import sys, gymnasium, scenarios; assert 'TeleopPickup-v0' in gymnasium.registry; "
            "print(sorted(m for m in ('torch', 'pybullet', 'pinocchio', 'scenarios.env') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_check_env_passes(trial, recwarn):
    env = gymnasium.make("scenarios:TeleopPickup-v0", recordings=[trial], affordance="oracle", serial_planning=True)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        space = env.observation_space
        assert space["frame"].shape == trial["hand_depth_mm"].shape[1:] and space["frame"].dtype == np.uint16
        assert env.action_space == gymnasium.spaces.Discrete(4)
    finally:
        env.close()
    assert not [w for w in recwarn if "gymnasium" in str(w.filename)], [str(w.message) for w in recwarn]


def test_a_tick_pauses_after_each_hand_frame_for_the_agent():
    """Two frames and the confirmation due in the same tick: with decide=False the agent sees each
    frame on its own (its commit acts before the next message), with decide=True all go at once."""
    for decide, calls in ((False, [1, 1, 1]), (True, [3])):
        ep = PickupEpisode.__new__(PickupEpisode)
        ep.decide, ep.inbox, ep.scene = decide, deque(), SimpleNamespace(t_s=1.0)
        ep.channel = LatencyChannel(latency_ms=0, jitter_ms=0)
        for msg in (("frame", 0), ("frame", 1), ("confirm", 2, "wrap")):
            ep.channel.send(0.5, msg)
        seen = []
        ep.on_frame = lambda k, arrival, seen=seen: seen.append(("frame", k))
        ep.on_confirm = lambda cup, grasp, seen=seen: seen.append(("confirm", cup))
        counts = []
        while len(seen) < 3:
            n = len(seen)
            done = ep._deliver()
            counts.append(len(seen) - n)
        assert done and counts == calls and seen == [("frame", 0), ("frame", 1), ("confirm", 2)]


def _obs(frame_number, probs, mask=(1, 1, 1)):
    return {"frame_number": np.int64(frame_number), "probabilities": np.array(probs, float),
            "cup_mask": np.array(mask, np.int8)}


def test_the_rule_commits_on_consecutive_frames_only():
    rule = ProactiveRule(th_target=0.6, commit_frames=2)
    assert rule(_obs(1, [0.7, 0.2, 0])) == 0
    assert rule(_obs(1, [0.7, 0.2, 0])) == 0  # a step without a new frame does not count
    assert rule(_obs(2, [0.7, 0.2, 0])) == 1
    assert rule(_obs(3, [0.1, 0.8, 0])) == 0  # cup 1: its first frame above
    assert rule(_obs(4, [0.1, 0.8, 0], mask=(1, 0, 1))) == 0  # not perceived
    assert rule(_obs(1, [0.1, 0.1, 0.7])) == 0  # a new episode starts the count again
    assert rule(_obs(2, [0.1, 0.1, 0.7])) == 3


def _without_wall(ep: dict) -> dict:
    out = {k: v for k, v in ep.items() if k not in WALL_KEYS | {"mode"}}
    out["control"] = {k: v for k, v in ep["control"].items() if "wall" not in k}
    return out


@pytest.mark.slow  # full pickup episodes
def test_the_rule_as_a_policy_gives_the_scenarios_episode(trial):
    """reset(options={"trial": 0}) is trial 0 of ``python -m scenarios.pickup --seed 0``; the proactive rule
    over the environment gives that trial's proactive episode, completion time and all."""
    env = gymnasium.make("scenarios:TeleopPickup-v0", serial_planning=True)
    try:
        cfg, models = env.unwrapped.cfg, env.unwrapped.models
        confirmed = []
        models.estimator.confirmed = confirmed.append  # the optional hook: told the confirmed cup
        rule = ProactiveRule(cfg.robot.th_target, cfg.robot.commit_frames)
        obs, info = env.reset(options={"trial": 0})
        assert np.array_equal(env.unwrapped.episode.trial["hand_depth_mm"], trial["hand_depth_mm"])
        ret, steps, over = 0.0, 0, False
        while not over:
            obs, reward, terminated, truncated, info = env.step(rule(obs))
            ret, steps, over = ret + reward, steps + 1, terminated or truncated
        by_env = info["episode"]
        by_scenario = run_episode(trial, 0, "proactive", PickupConfig.of(proactive=True, serial_planning=True), models)
    finally:
        env.close()
    assert terminated and by_scenario["success"] and by_scenario["commit_s"] is not None
    assert by_env["completion_s"] == by_scenario["completion_s"]
    assert _without_wall(by_env) == _without_wall(by_scenario)
    assert ret == pytest.approx(-by_env["completion_s"])  # each step costs the simulated time it spans
    assert steps >= cfg.estimator.ien_frames
    assert confirmed == [by_env["target_perceived"]] * 2


def test_the_seed_seeds_the_generator_and_options_name_the_trial():
    """Gymnasium's semantics: ``seed`` seeds the draws of the trials, ``options["trial"]`` names one."""
    env = gymnasium.make("scenarios:TeleopPickup-v0", affordance="oracle", serial_planning=True)
    try:
        drawn = [env.reset(seed=7)[1]["trial"], env.reset()[1]["trial"]]
        again = [env.reset(seed=7)[1]["trial"], env.reset()[1]["trial"]]
        assert drawn == again and drawn[0] != drawn[1]  # the same seed, the same sequence of trials
        assert env.reset(seed=8)[1]["trial"] != drawn[0]
        obs, info = env.reset(seed=7, options={"trial": 2})
        assert info["trial"] == 2  # whatever the seed
        with pytest.raises(ValueError, match="trial"):
            env.reset(options={"trial": -1})
        with pytest.raises(ValueError, match="unknown option 'episode'"):
            env.reset(options={"episode": 1})
    finally:
        env.close()


def test_a_vector_of_two_environments_runs(trial):
    def make():
        return gymnasium.make("scenarios:TeleopPickup-v0", recordings=[trial], affordance="oracle",
                              serial_planning=True)

    envs = gymnasium.vector.SyncVectorEnv([make, make])
    try:
        obs, info = envs.reset(seed=0, options={"trial": 0})
        assert obs["frame"].shape == (2, *trial["hand_depth_mm"].shape[1:]) and list(info["trial"]) == [0, 0]
        for actions in ([0, 0], [1, 0], [0, 2]):
            obs, reward, terminated, truncated, info = envs.step(np.array(actions))
            assert reward.shape == (2,) and (reward < 0).all() and not terminated.any() and not truncated.any()
        assert envs.observation_space["probabilities"].shape == (2, 3)
        assert envs.single_observation_space.contains({k: v[0] for k, v in obs.items()})
    finally:
        envs.close()
