"""The two commands of issue 5: train (resumable) and evaluate (JSON layout, bad checkpoints)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file

import intent.train_affordance as train_mod
from intent import evaluate_affordance
from intent.affordance_net import AffordanceNet

REPO = Path(__file__).resolve().parents[2]
TINY = ["--scenes", "6", "--seed", "3", "--steps", "4", "--batch-size", "2", "--threads", "1",
        "--val-scenes", "2", "--eval-every", "2", "--checkpoint-every", "2", "--warmup-steps", "2"]


def _train(out: Path, cache: Path, extra=()) -> int:
    return train_mod.main([*TINY, "--out", str(out), "--cache-dir", str(cache), *extra])


def test_interrupted_training_resumes_to_the_same_weights(tmp_path, monkeypatch, capsys):
    cache = tmp_path / "cache"
    assert _train(tmp_path / "straight", cache) == 0
    straight = load_file(str(tmp_path / "straight" / "model.safetensors"))
    summary = json.loads((tmp_path / "straight" / "training.json").read_text())
    assert summary["resumed_from_step"] == 0 and summary["log"][-1]["step"] == 4
    assert not (tmp_path / "straight" / train_mod.STATE_NAME).exists()  # optimiser state not shipped

    # crash in step 3 (after the step-2 checkpoint), then run the same command again
    real_loss = train_mod.affordance_loss
    calls = {"n": 0}

    def crashing_loss(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real_loss(*args, **kwargs)

    monkeypatch.setattr(train_mod, "affordance_loss", crashing_loss)
    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path / "resumed", cache)
    assert (tmp_path / "resumed" / train_mod.STATE_NAME).is_file()
    monkeypatch.setattr(train_mod, "affordance_loss", real_loss)
    capsys.readouterr()
    assert _train(tmp_path / "resumed", cache) == 0
    assert "resuming from step 2" in capsys.readouterr().out
    resumed = load_file(str(tmp_path / "resumed" / "model.safetensors"))
    assert straight.keys() == resumed.keys()
    for k in straight:
        assert np.allclose(straight[k].numpy(), resumed[k].numpy(), atol=1e-5), k

    # a finished run is not redone; a different config in the same folder is refused
    assert _train(tmp_path / "resumed", cache) == 0
    assert "nothing to do" in capsys.readouterr().out
    monkeypatch.setattr(train_mod, "affordance_loss", crashing_loss)
    calls["n"] = 0
    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path / "other", cache)
    monkeypatch.setattr(train_mod, "affordance_loss", real_loss)
    with pytest.raises(ValueError, match="different config"):
        _train(tmp_path / "other", cache, ["--lr", "0.001"])

    # evaluation on unseen seeds: the issue's JSON layout (+ hard split and meta)
    out_json = tmp_path / "metrics.json"
    rc = evaluate_affordance.main(["--checkpoint", str(tmp_path / "straight"), "--scenes", "2", "--seed", "9",
                                   "--json", str(out_json), "--cache-dir", str(cache)])
    assert rc == 0
    m = json.loads(out_json.read_text())
    for split in (m, m["hard"]):
        assert set(split["iou"]) == {"contain", "wrap-grasp", "handle-grasp"}
        assert set(split["fw"]) == {"contain", "wrap-grasp", "handle-grasp"}
        assert set(split["box"]) == {"precision", "recall"}
        assert isinstance(split["miou"], float) and split["ms_per_frame"] > 0
    assert m["meta"]["seed"] == 9 and m["meta"]["scenes_per_split"] == 2


def test_evaluate_refuses_a_checkpoint_that_is_not_an_affordance_net(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "teleop-intent/ien"}))
    (tmp_path / "model.safetensors").write_bytes(b"")
    r = subprocess.run([sys.executable, "-m", "intent.evaluate_affordance", "--checkpoint", str(tmp_path),
                        "--scenes", "1", "--seed", "0"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2
    assert "not an affordance-net checkpoint" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_flags_are_the_issues(tmp_path):
    cfg = train_mod.parse_args(["--scenes", "10", "--seed", "1", "--out", str(tmp_path)])
    assert (cfg.scenes, cfg.seed, cfg.out) == (10, 1, tmp_path)
    with pytest.raises(SystemExit) as exc:
        train_mod.parse_args(["--scenes", "10", "--seed", "1"])  # --out is required
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        train_mod.parse_args(["--scenes", "0", "--seed", "1", "--out", str(tmp_path)])
    assert exc.value.code == 2
    e = evaluate_affordance.parse_args(["--checkpoint", "x", "--scenes", "3", "--seed", "2"])
    assert (e.scenes, e.seed, e.json) == (3, 2, None)


SHIPPED = REPO / "checkpoints" / "affordance"


@pytest.mark.skipif(not (SHIPPED / "model.safetensors").is_file(), reason="no shipped checkpoint in this tree")
def test_shipped_checkpoint_is_small_and_finds_the_cups():
    size = sum(p.stat().st_size for p in SHIPPED.iterdir() if p.is_file())
    assert size <= 5 * 2**20
    metrics = json.loads((SHIPPED / "metrics.json").read_text())
    assert {"iou", "miou", "fw", "box", "ms_per_frame", "hard"} <= set(metrics)
    model = AffordanceNet.from_pretrained(SHIPPED)
    from intent.affordance_data import AffordanceDataConfig, render_dataset

    data = render_dataset(AffordanceDataConfig(scenes=6, seed=424242, split="val", p_empty_table=0.0),
                          progress=False)
    summary = evaluate_affordance.evaluate_model(model, data, progress=False)
    assert summary["miou"] > 0.6
    assert summary["box"]["recall"] >= 0.9 and summary["box"]["precision"] >= 0.9
