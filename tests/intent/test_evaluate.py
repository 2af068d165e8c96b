import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from intent import evaluate
from intent.data import load_trials
from intent.evaluate import (
    PAPER_TABLE1,
    SceneOnlyBaseline,
    declare,
    evaluate_model,
    match_boxes,
    prf,
)
from intent.ien import IEN, IENConfig, InputConfig
from tests.helpers import MPL_BLUE, color_mask, line_rows, read_rgb, value_row, write_trials


def test_prf_definitions():
    targets = np.array([0, 1, 0, 1])
    f, p, r = prf(np.array([0, -1, 1, 1]), targets)  # 2 correct of 3 declared, 4 trials
    assert (p, r) == (2 / 3, 0.5) and f == pytest.approx(2 * p * r / (p + r))
    assert prf(np.array([-1, -1, -1, -1]), targets) == (0.0, 0.0, 0.0)
    assert prf(np.array([1, 0, 1, 0]), targets) == (0.0, 0.0, 0.0)


def test_declare_needs_more_than_the_threshold():
    probs = np.array([[0.6, 0.4], [0.61, 0.39], [0.2, 0.8]])
    np.testing.assert_array_equal(declare(probs, 0.6), [-1, 0, 1])
    np.testing.assert_array_equal(declare(probs, 0.8), [-1, -1, -1])


def test_match_boxes():
    gt = np.array([[0, 0, 9, 9], [20, 0, 29, 9], [-1, -1, -1, -1]])
    pred = np.array([[21, 0, 30, 9], [50, 50, 55, 55], [0, 0, 8, 9]])
    np.testing.assert_array_equal(match_boxes(pred, gt), [1, -1, 0])


def test_evaluation_json_layout_table_and_plot(trial_dir, tmp_path, capsys):
    torch.manual_seed(0)
    m = IEN(IENConfig())
    m.save_pretrained(tmp_path / "ck")
    SceneOnlyBaseline(scene="ao").save(tmp_path / "ck")
    out, png = tmp_path / "m.json", tmp_path / "f.png"
    evaluate.main(["--checkpoint", str(tmp_path / "ck"), "--data", str(trial_dir), "--json", str(out),
                   "--table", "--plot", str(png)])
    r = json.loads(out.read_text())
    assert set(r["th_target"]) == {"0.6", "0.8"}
    for th in ("0.6", "0.8"):
        for key in ("f", "precision", "recall"):
            vals = r["th_target"][th][key]
            assert len(vals) == 15 and all(0 <= v <= 1 for v in vals)
    assert len(r["per_trial"]) == 6
    row = r["per_trial"][0]
    assert len(row["probabilities"]) == 15 and len(row["declared"]["0.6"]) == 15
    np.testing.assert_allclose(np.sum(row["probabilities"], 1), 1, atol=1e-3)
    assert r["baselines"]["chance"]["f"] == pytest.approx(0.5)  # 2 cups everywhere
    assert "scene_only" in r["baselines"]
    assert r["data"]["n_trials"] == 6 and r["model_config"]["modality"] == "depth"
    assert "training" not in r  # no training.json beside this model
    text = capsys.readouterr().out
    assert "paper Depth-AO" in text and "0.405" in text and "chance" in text
    # the plot, read back as pixels: per threshold a panel with the chance line (black, dashed, at f
    # 0.5) and the model's curves in matplotlib's first colour, the paper's among them (its highest
    # point the top of that colour in the panel)
    img = read_rgb(png)
    chance = line_rows(img, (0, 0, 0), tol=150)  # (1 px wide: antialiased, grey-black)
    assert chance and abs(np.mean(chance) - value_row(img, 0.5, 0.0, 1.0)) <= 3, chance
    blue, half = color_mask(img, MPL_BLUE), img.shape[1] // 2
    for th, panel in (("0.6", blue[:, :half]), ("0.8", blue[:, half:])):
        top = np.flatnonzero(panel.any(1))[0]
        assert abs(top - value_row(img, max(evaluate.PAPER_TABLE1[th]["depth-ao"]), 0.0, 1.0)) <= 8, (th, top)


def test_metrics_match_a_hand_count(trial_dir):
    """Recompute precision/recall from per-trial declarations independently."""
    torch.manual_seed(2)
    m = IEN(IENConfig()).eval()
    trials = load_trials(trial_dir, m.config)
    r = evaluate_model(m, trials)
    for th in ("0.6", "0.8"):
        for k in range(15):
            d = [row["declared"][th][k] for row in r["per_trial"]]
            t = [row["target_index"] for row in r["per_trial"]]
            n_decl = sum(x >= 0 for x in d)
            correct = sum(x == y for x, y in zip(d, t))
            assert r["th_target"][th]["recall"][k] == pytest.approx(correct / len(d))
            assert r["th_target"][th]["precision"][k] == pytest.approx(correct / n_decl if n_decl else 0)


def test_learned_affordance_path_uses_the_network_output(trial_dir):
    trials = load_trials(trial_dir, IENConfig(), keep_robot_images=True)
    torch.manual_seed(3)
    m = IEN(IENConfig()).eval()
    by_rgb = {id(t.robot_rgb): t for t in trials}

    class PerfectNet:  # stands in for AffordanceNet.predict: returns ground truth, boxes reordered
        class config:
            use_depth = True

        def predict(self, rgb, depth_m):
            assert depth_m.dtype == np.float32
            t = by_rgb[id(rgb)]
            return {"affordance": t.affordance, "cup_bboxes_px": t.cup_bboxes_px[::-1].copy()}

    oracle = evaluate_model(m, trials, "oracle")
    learned = evaluate_model(m, trials, "learned", PerfectNet())
    for th in ("0.6", "0.8"):
        np.testing.assert_allclose(learned["th_target"][th]["f"], oracle["th_target"][th]["f"])

    class BlindNet:
        config = None

        def predict(self, rgb, depth_m=None):
            return {"affordance": np.zeros((120, 160), np.uint8), "cup_bboxes_px": np.zeros((0, 4), int)}

    blind = evaluate_model(m, trials, "learned", BlindNet())
    assert max(blind["th_target"]["0.6"]["recall"]) == 0.0


def test_scene_only_baseline_detects_a_leak(tmp_path):
    """Trials where the target is always the leftmost cup: the scene-only model must find it."""
    d = write_trials(tmp_path / "leaky", 12)
    trials = load_trials(d, IENConfig())
    for t in trials:
        t.target_index = int(np.argmin(t.cup_bboxes_px[:, 0]))
    b = SceneOnlyBaseline.fit(trials, "ao", 160, 120)
    acc = np.mean([b.probabilities(t.affordance, t.cup_bboxes_px, 160, 120).argmax() == t.target_index
                   for t in trials])
    assert acc == 1.0
    b.save(tmp_path)
    assert SceneOnlyBaseline.load(tmp_path).weights == b.weights


def refused(capsys, argv) -> str:
    """What ``python -m intent.evaluate`` says when it refuses ``argv``: the one stderr line of
    sim.cli's style (exit status 2), or the SystemExit message of the former style."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        evaluate.main(argv)
    err = capsys.readouterr().err
    return err if exc.value.code == 2 else str(exc.value)


def test_bad_checkpoints_and_data(tmp_path, trial_dir, capsys):
    assert "not an IEN checkpoint" in refused(capsys, ["--checkpoint", str(tmp_path), "--data", str(trial_dir)])
    IEN(IENConfig(input=InputConfig(modality="rgb", hand_height=48, hand_width=64))).save_pretrained(tmp_path / "ck")
    assert "hand_rgb" in refused(capsys, ["--checkpoint", str(tmp_path / "ck"), "--data", str(trial_dir)])
    (tmp_path / "empty").mkdir()
    IEN(IENConfig()).save_pretrained(tmp_path / "ok")
    assert "no trial files" in refused(capsys, ["--checkpoint", str(tmp_path / "ok"), "--data",
                                                 str(tmp_path / "empty")])


PAPER_TEX = "kojima-miura-early-intention-estimation.tex"


def _paper_source() -> str:
    """The paper's LaTeX source, next to the repository (``../shared/paper``)."""
    source = Path(__file__).resolve().parents[2].parent / "shared" / "paper" / PAPER_TEX
    if source.is_file():
        return source.read_text()
    raise FileNotFoundError(f"the paper's source {PAPER_TEX} is not in ../shared/paper")


def _paper_table1(tex: str) -> tuple[dict[str, list[int]], dict[str, dict[str, list[float]]]]:
    """Table 1 (tab:Comparison) of the LaTeX source: frames and f-values per th_target and row."""
    table = tex[tex.index(r"\label{tab:Comparison}"):]
    table = table[:table.index(r"\end{table}")]
    frames, values = {}, {}
    parts = re.split(r"\$th_\{target\}=([0-9.]+)\$", table)
    for th, body in zip(parts[1::2], parts[2::2]):
        body = body[body.index(r"\begin{tabular}"):body.index(r"\end{tabular}")]
        body = body.split("}", 2)[2]  # (past the column spec)
        rows = [re.sub(r"\\bf|\\hline|[{}\s]", "", r) for r in body.split("\\\\")]
        cells = [r.split("&") for r in rows if r]
        head, *data = cells
        assert head[0] == "case/frame"
        frames[th] = [int(v) for v in head[1:]]
        values[th] = {r[0]: [float(v) for v in r[1:]] for r in data}
    return frames, values


def test_paper_table_matches_the_papers_source():
    """PAPER_TABLE1 (what --table and --plot print beside our numbers) is the paper's Table 1,
    read from its LaTeX source: every case, threshold and frame."""
    frames, paper = _paper_table1(_paper_source())
    assert set(paper) == {str(th) for th in evaluate.TH_TARGETS} == set(PAPER_TABLE1)
    for th in paper:
        assert frames[th] == list(evaluate.TABLE_FRAMES)
        assert len(paper[th]) == 4 and all(len(v) == len(evaluate.TABLE_FRAMES) for v in paper[th].values())
        assert set(PAPER_TABLE1[th]) == set(evaluate.PAPER_NAMES)
        assert {evaluate.PAPER_NAMES[case] for case in PAPER_TABLE1[th]} == set(paper[th])
        for case, ours in PAPER_TABLE1[th].items():
            assert ours == paper[th][evaluate.PAPER_NAMES[case]], (th, case)
