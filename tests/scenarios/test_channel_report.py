import numpy as np
import pytest

from scenarios.channel import LatencyChannel
from scenarios.report import aggregate, mean_ci95


def test_channel_delays_and_keeps_order():
    """Each message arrives latency +- jitter after it was sent, or, when an earlier message is
    still on its way, together with that one (order is kept): arrival_k = max(sent_k + d_k,
    arrival_{k-1}) with d_k the channel's k-th delay draw."""
    ch = LatencyChannel(latency_ms=150, jitter_ms=40, seed=3)
    sent = np.arange(30) / 30
    arrivals = np.array([ch.send(t, k) for k, t in enumerate(sent)])
    assert np.all(np.diff(arrivals) >= 0)
    delay = arrivals - sent
    assert np.all(delay >= 0.110 - 1e-9) and np.all(delay <= 0.190 + 1e-9), (delay.min(), delay.max())
    same = LatencyChannel(latency_ms=150, jitter_ms=40, seed=3)
    draws = np.array([same.delay_s() for _ in sent])
    np.testing.assert_allclose(arrivals, np.maximum.accumulate(sent + draws), rtol=0, atol=1e-12)
    assert np.any(arrivals > sent + draws + 1e-6)  # (this run holds some message back)
    assert ch.receive(0.1) == []
    got = ch.receive(0.19)
    assert [m for _, m in got] == [k for k in range(30) if arrivals[k] <= 0.19] and got
    np.testing.assert_array_equal([a for a, _ in got], arrivals[: len(got)])
    assert ch.pending() == 30 - len(got)


def test_delays_spread_over_latency_plus_minus_jitter():
    ch = LatencyChannel(latency_ms=150, jitter_ms=40, seed=0)
    d = np.array([ch.delay_s() for _ in range(4000)])
    assert d.min() >= 0.110 and d.max() <= 0.190
    assert d.min() < 0.112 and d.max() > 0.188  # both ends are reached: +-jitter, not a one-sided draw
    assert d.mean() == pytest.approx(0.150, abs=0.002) and d.std() == pytest.approx(0.080 / np.sqrt(12), rel=0.05)
    low = LatencyChannel(latency_ms=10, jitter_ms=40, seed=0)  # jitter never makes a delay negative
    d = np.array([low.delay_s() for _ in range(2000)])
    assert d.min() == 0.0 and d.max() <= 0.050 and np.mean(d == 0.0) == pytest.approx(0.375, abs=0.04)
    assert LatencyChannel(latency_ms=150, jitter_ms=0).delay_s() == 0.150


def test_zero_latency_is_immediate():
    ch = LatencyChannel(latency_ms=0, jitter_ms=0)
    ch.send(1.0, "x")
    assert ch.receive(1.0) == [(1.0, "x")]


def test_negative_latency_rejected():
    with pytest.raises(ValueError):
        LatencyChannel(latency_ms=-1)


def test_mean_ci():
    r = mean_ci95([1.0, 2.0, 3.0])
    assert r["mean"] == pytest.approx(2.0) and r["n"] == 3
    half = 4.302653 * 1.0 / np.sqrt(3)  # t(0.975, 2 dof) x sd / sqrt(n)
    assert r["ci95"] == pytest.approx([2.0 - half, 2.0 + half], abs=1e-5)
    assert mean_ci95([1.0, 2.0, np.nan, None, 3.0]) == r  # missing values are left out
    assert mean_ci95([4.0]) == {"mean": 4.0, "ci95": [4.0, 4.0], "n": 1}
    assert mean_ci95([]) == {"mean": None, "ci95": [None, None], "n": 0}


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
    eps = [_ep("reactive", 0, 10.0), _ep("reactive", 1, 20.0), _ep("proactive", 0, 8.0),
           _ep("proactive", 1, 5.0, success=False)]
    s = aggregate(eps)
    assert s["proactive"]["success_rate"] == 0.5 and s["reactive"]["success_rate"] == 1.0
    # trial 1 is left out of every mode's times (proactive failed it), reactive's 20 s included
    assert s["proactive"]["completion_s"]["n"] == 1 and s["proactive"]["completion_s"]["mean"] == 8.0
    assert s["reactive"]["completion_s"]["n"] == 1 and s["reactive"]["completion_s"]["mean"] == 10.0
    assert s["proactive"]["time_saved_vs_reactive_s"] == pytest.approx(2.0)
    assert s["proactive"]["time_saved_vs_reactive_pct"] == pytest.approx(20.0)
