"""The latency comparison, on real episodes (issue 26): two fresh trials, reactive, proactive and
oracle at a one-way latency of 0 ms and of 300 ms (no jitter), through ``scenarios.pickup``'s
Python API (its trials and models) and ``scenarios.episode.run_episode``.

What the channel guarantees, checked per trial: reactive's and oracle's completions at 300 ms come
at least the added one-way delay later than at 0 ms (everything they act on crosses the channel);
the oracle is never slower than reactive; proactive saves time at both latencies on the trials
without a wrong commit; every episode succeeds with zero limit-violation and collision ticks.
"""

from __future__ import annotations

import pytest

from scenarios.config import PickupConfig
from scenarios.episode import run_episode
from scenarios.pickup import load_models, load_trials

LATENCIES_MS = (0.0, 300.0)
MODES = ("reactive", "proactive", "oracle")
SEED, TRIALS = 200, 2  # (seed 0: both trials begin with a wrong commit)
TICK_S = 1.0 / 240.0

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def episodes() -> dict[tuple[float, str, int], dict]:
    base = PickupConfig.of(compare=True, reactive=True, proactive=True, oracle=True, trials=TRIALS, seed=SEED,
                        jitter_ms=0.0)
    trials = load_trials(base)
    models = load_models(base)
    out = {}
    for latency in LATENCIES_MS:
        cfg = PickupConfig.of(**{**base.settings(), "latency_ms": latency})
        for i, trial in enumerate(trials):
            for mode in MODES:
                out[(latency, mode, i)] = run_episode(trial, i, mode, cfg, models)
    models.finish()
    return out


def test_every_episode_succeeds_inside_the_limits_and_touching_nothing(episodes):
    for key, ep in episodes.items():
        assert ep["success"], (key, ep["reason"])
        s = ep["safety"]
        assert (s["limit_violations"], s["collisions"]) == (0, 0), (key, s["events"])


def test_the_added_delay_reaches_reactive_and_oracle_in_full(episodes):
    added_s = (LATENCIES_MS[1] - LATENCIES_MS[0]) / 1000.0
    for mode in ("reactive", "oracle"):
        for i in range(TRIALS):
            fast, slow = episodes[(LATENCIES_MS[0], mode, i)], episodes[(LATENCIES_MS[1], mode, i)]
            arrived = slow["confirmation_arrived_s"] - fast["confirmation_arrived_s"]
            assert arrived >= added_s - TICK_S, (mode, i, arrived)
            assert slow["completion_s"] - fast["completion_s"] >= added_s - TICK_S - 1e-9, (
                mode, i, fast["completion_s"], slow["completion_s"])


def test_the_oracle_is_never_slower_than_reactive(episodes):
    for latency in LATENCIES_MS:
        for i in range(TRIALS):
            oracle, reactive = episodes[(latency, "oracle", i)], episodes[(latency, "reactive", i)]
            assert oracle["completion_s"] <= reactive["completion_s"] + 1e-9, (latency, i)


def test_proactive_saves_time_at_both_latencies_where_it_committed_right(episodes):
    checked = 0
    for latency in LATENCIES_MS:
        for i in range(TRIALS):
            pro, reactive = episodes[(latency, "proactive", i)], episodes[(latency, "reactive", i)]
            if pro["wrong_commits"] == 0:
                assert pro["completion_s"] < reactive["completion_s"], (latency, i)
                checked += 1
    assert checked >= 2  # a trial without a wrong commit at each latency (else this test checks nothing)
