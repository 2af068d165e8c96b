import numpy as np
import pytest

from scenarios.channel import LatencyChannel
from scenarios.report import aggregate, mean_ci95


def test_channel_delays_and_keeps_order():
    ch = LatencyChannel(latency_ms=150, jitter_ms=40, seed=3)
    arrivals = [ch.send(k / 30, k) for k in range(30)]
    assert all(b >= a for a, b in zip(arrivals, arrivals[1:]))
    for k, a in enumerate(arrivals):
        assert 0.110 - 1e-9 <= a - k / 30 or a == arrivals[k - 1]
    assert ch.receive(0.1) == []
    got = ch.receive(0.19)
    assert [m for _, m in got] == [k for k in range(30) if arrivals[k] <= 0.19]
    assert ch.pending() == 30 - len(got)


def test_zero_latency_is_immediate():
    ch = LatencyChannel(latency_ms=0, jitter_ms=0)
    ch.send(1.0, "x")
    assert ch.receive(1.0) == [(1.0, "x")]


def test_negative_latency_rejected():
    with pytest.raises(ValueError):
        LatencyChannel(latency_ms=-1)


def test_mean_ci():
    r = mean_ci95([1.0, 2.0, 3.0])
    assert r["mean"] == pytest.approx(2.0)
    assert r["ci95"][0] < 2.0 < r["ci95"][1]


def _ep(mode, trial, t, success=True):
    return {"mode": mode, "trial": trial, "completion_s": t, "success": success, "wrong_cup_grasp": False,
            "wrong_commits": 0, "retargets": 0}


def test_aggregate_savings():
    eps = [_ep("reactive", i, 10.0) for i in range(3)] + [_ep("proactive", i, 8.0) for i in range(3)] \
        + [_ep("oracle", i, 6.0) for i in range(3)]
    s = aggregate(eps)
    assert s["proactive"]["time_saved_vs_reactive_s"] == pytest.approx(2.0)
    assert s["proactive"]["time_saved_vs_reactive_pct"] == pytest.approx(20.0)
    assert s["proactive"]["oracle_share"] == pytest.approx(0.5)
    assert "time_saved_vs_reactive_s" not in s["reactive"]


def test_aggregate_compares_common_successes_only():
    eps = [_ep("reactive", 0, 10.0), _ep("reactive", 1, 10.0), _ep("proactive", 0, 8.0),
           _ep("proactive", 1, np.nan, success=False)]
    s = aggregate(eps)
    assert s["proactive"]["success_rate"] == 0.5
    assert s["proactive"]["completion_s"]["n"] == 1
