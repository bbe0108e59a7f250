"""hjvin.figures on a real smoke run (trained once per module) and on hand-made metrics.json."""

from __future__ import annotations

import copy
import json
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from hjvin import figures
from hjvin.metrics.rollout import VIOLATION, rollout
from hjvin.reporting.run_folder import planner_checkpoints
from hjvin.worlds.gridworld import DELTAS, World

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TRAJECTORY_PNGS = ("fig_3_1_reward.png", "fig_4_1_general.png", "fig_4_2_detour.png")


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    """<tmp>/runs/r0: the smoke experiment (VIN + HJ-VIN, 8x8), trained in a subprocess, with
    the rows make run's record has beside the trained ones (untrained, filtered)."""
    tmp = tmp_path_factory.mktemp("figures")
    cmd = [sys.executable, "-m", "hjvin.train", "+experiment=smoke", f"data.dir={tmp / 'data'}",
           f"hydra.run.dir={tmp / 'runs' / 'r0'}", "trainer.enable_progress_bar=false",
           "eval.untrained=true", "eval.shield=margin"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp / "runs" / "r0"


def assert_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC, path
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300, image.shape
    assert image[..., :3].std() > 0.05  # not a blank canvas


def with_k(metrics: dict, k: int, shift: float) -> dict:
    """A copy of `metrics` as if trained with model.k = k, every rate moved by `shift`."""
    new = copy.deepcopy(metrics)
    new["config"]["model"]["k"] = k
    for node in new["config"].get("planner", {}).values():  # their net.k is ${model.k}
        if "k" in node.get("net", {}):
            node["net"]["k"] = k
    for row in new["results"]:
        row["k"] = k  # each row records the K it ran at
        for name in ("accuracy", "success_rate", "violation_rate"):
            row[name] = min(1.0, max(0.0, row[name] + shift))
    return new


def test_trajectory_figures_from_the_newest_run(smoke_run, capsys):
    out = smoke_run.parent.parent / "fig"
    assert figures.main([str(smoke_run.parent), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    for name in TRAJECTORY_PNGS:
        assert_png(out / name)
        assert str(out / name) in printed
    assert not list(out.glob("sweep_*.png"))  # one run: nothing varies
    assert not list(out.glob(".*.tmp"))  # temporary files were renamed into place


def test_sweep_plot_only_when_k_varies(smoke_run, tmp_path):
    metrics = json.loads((smoke_run / "metrics.json").read_text())
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "metrics.json").write_text(json.dumps(metrics))
    assert figures.main([str(tmp_path), "--out", str(tmp_path / "fig")]) == 1  # no ckpts, no sweep
    assert not (tmp_path / "fig").exists() or not list((tmp_path / "fig").iterdir())

    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "metrics.json").write_text(json.dumps(with_k(metrics, 3, -0.1)))
    assert figures.main([str(tmp_path), "--out", str(tmp_path / "fig")]) == 0
    assert_png(tmp_path / "fig" / "sweep_k.png")
    assert not (tmp_path / "fig" / "sweep_lam.png").exists()
    assert not (tmp_path / "fig" / "sweep_grid_size.png").exists()
    assert not (tmp_path / "fig" / "fig_4_1_general.png").exists()  # those runs have no ckpts


def test_sweep_points_are_means_over_seeds(tmp_path, monkeypatch):
    base = {"status": "ok", "finished": "2024-01-01T00:00:00", "config": {
        "seed": 0, "name": "x", "data": {"grid_size": 8, "seed": 0},
        "model": {"k": 10, "lam": 0.9}}}
    accuracy = {}
    for k in (5, 10):
        for seed in (0, 1):
            acc = 0.5 + 0.03 * k + 0.1 * seed
            accuracy.setdefault(k, []).append(acc)
            metrics = copy.deepcopy(base)
            metrics["config"]["model"]["k"], metrics["seed"] = k, seed
            metrics["results"] = [{"model": m, "split": "test", "accuracy": acc,
                                   "success_rate": 0.5, "violation_rate": 0.1}
                                  for m in ("vin", "hjvin")]
            (tmp_path / f"k{k}s{seed}").mkdir()
            (tmp_path / f"k{k}s{seed}" / "metrics.json").write_text(json.dumps(metrics))
    shown = []
    monkeypatch.setattr(figures, "save", lambda fig, path: shown.append((fig, path)) or path)
    figures.sweep_figures([tmp_path], tmp_path / "fig")
    assert [path.name for _, path in shown] == ["sweep_k.png"]
    panel = shown[0][0].axes[0]  # accuracy
    lines = {c.get_label(): c for c in panel.containers}
    assert set(lines) == {"VIN, test", "HJ-VIN, test"}
    data_line, _, (bars,) = lines["VIN, test"]
    assert list(data_line.get_xdata()) == [5, 10]
    expected = [100 * statistics.mean(accuracy[k]) for k in (5, 10)]
    assert np.allclose(data_line.get_ydata(), expected)
    half_heights = [(seg[1, 1] - seg[0, 1]) / 2 for seg in bars.get_segments()]
    assert np.allclose(half_heights, [100 * statistics.stdev(accuracy[k]) for k in (5, 10)])


def test_a_run_whose_checkpoint_is_gone_is_named_with_what_it_lacks(smoke_run, tmp_path, capsys):
    """The probe's N3: a finished run missing hjvin's best checkpoint was only "no run with
    planner checkpoints"; the figures now name the run and the checkpoint."""
    copy = tmp_path / "runs" / "r0"
    shutil.copytree(smoke_run, copy, ignore=shutil.ignore_patterns("tb"))
    for ckpt in (copy / "hjvin" / "checkpoints").glob("best*.ckpt"):
        ckpt.unlink()
    assert figures.main([str(tmp_path / "runs"), "--out", str(tmp_path / "fig")]) == 1
    out = capsys.readouterr().out
    assert "No run with planner checkpoints" in out
    assert f"{copy}: no best checkpoint of hjvin" in out


def test_empty_root_writes_nothing_and_returns_1(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert figures.main([str(tmp_path / "empty"), "--out", str(tmp_path / "fig")]) == 1
    assert "python -m hjvin.train +experiment=case1" in capsys.readouterr().out
    assert not (tmp_path / "fig").exists()


def test_a_record_nested_too_deep_is_passed_over_not_a_traceback(tmp_path, capsys):
    """A metrics.json nested 100 000 deep (json's RecursionError) is not a run to draw: the
    figures say there is none, as the tables note it, instead of a traceback."""
    (tmp_path / "deep").mkdir()
    (tmp_path / "deep" / "metrics.json").write_text('{"results":' + "[" * 100000 + "]" * 100000 + "}")
    (tmp_path / "list").mkdir()
    (tmp_path / "list" / "metrics.json").write_text("[1, 2]")
    assert figures.run_problem(tmp_path / "deep") == "no readable metrics.json (RecursionError)"
    assert figures.run_problem(tmp_path / "list") == "metrics.json is not a JSON object"
    assert figures.main([str(tmp_path), "--out", str(tmp_path / "fig")]) == 1
    assert "python -m hjvin.train +experiment=case1" in capsys.readouterr().out


def test_an_unreadable_checkpoint_is_one_line(smoke_run, tmp_path, capsys):
    copy_dir = tmp_path / "run"
    shutil.copytree(smoke_run, copy_dir, ignore=shutil.ignore_patterns("tb"))
    (copy_dir / "vin" / "checkpoints" / "best.ckpt").write_bytes(b"not a checkpoint")
    assert figures.main([str(tmp_path), "--run", str(copy_dir), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "not a hjvin checkpoint" in err


def test_run_without_checkpoints_is_refused_in_one_line(smoke_run, tmp_path, capsys):
    copy_dir = tmp_path / "run"
    copy_dir.mkdir()
    shutil.copy(smoke_run / "metrics.json", copy_dir / "metrics.json")
    assert figures.main([str(tmp_path), "--run", str(copy_dir), "--out", str(tmp_path / "f")]) == 2
    printed = capsys.readouterr().err.strip().splitlines()
    assert len(printed) == 1 and printed[0].startswith(f"error: --run={str(copy_dir)!r}: ")
    assert "no best checkpoint of vin" in printed[0]


def test_violation_cell_is_the_obstacle_the_agent_ran_into():
    # 5x5, walls around, one obstacle at (2, 3); the policy goes east (E) everywhere
    obstacles = np.zeros((1, 5, 5), bool)
    obstacles[0, [0, -1], :] = obstacles[0, :, [0, -1]] = True
    obstacles[0, 2, 3] = True
    east = int(np.flatnonzero((DELTAS == (0, 1)).all(1))[0])
    policy = np.full((1, 5, 5), east)
    ro = rollout(obstacles, np.array([[3, 3]]), policy, np.zeros(1, np.int32),
                 np.array([[2, 1]]), np.array([10]), World(), keep_paths=True)
    assert ro.outcome[0] == VIOLATION and ro.paths[0][-1].tolist() == [2, 2]
    assert figures.violation_cell(policy[0], ro.paths[0]) == (2, 3)


def test_pick_run_prefers_16x16_then_newest(tmp_path):
    def make(name: str, grid: int, finished: str, ckpts: bool = True) -> Path:
        run = tmp_path / name
        for kind in ("vin", "hjvin"):
            (run / kind / "checkpoints").mkdir(parents=True)
            if ckpts:
                (run / kind / "checkpoints" / "best.ckpt").write_bytes(b"")
        rows = [{"model": m, "split": "test"} for m in ("vin", "hjvin")]
        (run / "metrics.json").write_text(json.dumps(
            {"status": "ok", "finished": finished, "results": rows,
             "config": {"data": {"grid_size": grid}}}))
        return run

    make("old16", 16, "2024-01-01T00:00:00")
    new16 = make("new16", 16, "2024-02-01T00:00:00")
    make("newest8", 8, "2024-03-01T00:00:00")
    make("broken16", 16, "2024-04-01T00:00:00", ckpts=False)
    assert figures.pick_run([tmp_path]) == new16
    assert figures.pick_run([tmp_path / "newest8"]) == tmp_path / "newest8"
    assert figures.pick_run([tmp_path / "broken16"]) is None


def test_grid_sweep_plot_marks_the_published_success_rates(tmp_path, monkeypatch):
    # +experiment=sweep_grid as its records look: K and the obstacle count follow the grid size
    follow = {8: (10, 12), 16: (20, 50), 28: (36, 153)}
    success = {}
    for size, (k, obstacles) in follow.items():
        for seed in (0, 1):
            metrics = {"status": "ok", "finished": "2024-01-01T00:00:00", "seed": seed, "config": {
                "seed": seed, "name": "sweep_grid", "model": {"k": k, "lam": 0.99},
                "data": {"grid_size": size, "max_obstacles": obstacles, "seed": seed},
                "planner": {p: {"net": {"k": k}} for p in ("vin", "hjvin", "gppn")}}}
            metrics["planners"] = {"vin": "VIN", "hjvin": "HJ-VIN", "gppn": "GPPN", "expert": "Expert"}
            metrics["results"] = []
            for m, model in enumerate(("vin", "hjvin", "gppn", "expert")):
                for split in ("test", "detour"):
                    rate = 0.9 - 0.005 * size - 0.01 * seed + 0.02 * m
                    success.setdefault((model, split, size), []).append(rate)
                    metrics["results"].append({"model": model, "split": split, "accuracy": rate,
                                               "success_rate": rate, "violation_rate": 1 - rate,
                                               "grid_size": size, "k": k})
            (tmp_path / f"g{size}s{seed}").mkdir()
            (tmp_path / f"g{size}s{seed}" / "metrics.json").write_text(json.dumps(metrics))
    shown = []
    monkeypatch.setattr(figures, "save", lambda fig, path: shown.append((fig, path)) or path)
    figures.sweep_figures([tmp_path], tmp_path / "fig")
    assert [path.name for _, path in shown] == ["sweep_grid_size.png"]  # no K plot: K follows
    fig = shown[0][0]
    panels = {ax.get_title(): ax for ax in fig.axes}
    success_panel, violations = panels["Success rate"], panels["Safety violation rate"]
    lines = {c.get_label(): c for c in success_panel.containers}
    assert set(lines) == {f"{p}, {s}" for p in ("VIN", "HJ-VIN", "GPPN") for s in ("test", "detour")}
    data_line = lines["HJ-VIN, detour"][0]
    assert list(data_line.get_xdata()) == [8, 16, 28]
    assert np.allclose(data_line.get_ydata(),
                       [100 * statistics.mean(success[("hjvin", "detour", g)]) for g in follow])
    assert {c.get_label() for c in violations.containers} == set(lines)
    # a colour per planner, a line style per split: no two series look alike
    colours = {label.split(", ")[0]: tuple(c[0].get_color()) for label, c in lines.items()}
    assert len(set(colours.values())) == 3
    assert len({(colours[label.split(", ")[0]], c[0].get_linestyle())
                for label, c in lines.items()}) == len(lines)
    anchors = {line.get_label(): line for line in success_panel.get_lines()
               if line.get_label().endswith(", success")}
    paper = anchors["VIN paper (Tamar et al. 2016), success"]
    pytorch = anchors["public PyTorch VIN, success"]
    assert list(paper.get_xdata()) == [8, 16, 28] and list(paper.get_ydata()) == [99.6, 99.3, 97.0]
    assert list(pytorch.get_ydata()) == [99.69, 96.99, 91.07]
    ticks = [t.get_text() for t in success_panel.get_xticklabels()]
    assert ticks == ["8\nobstacles=12\nK=10", "16\nobstacles=50\nK=20", "28\nobstacles=153\nK=36"]
    legend = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"GPPN, test", "VIN paper (Tamar et al. 2016), success"} <= legend


def test_plan_sizes_rows_make_no_sweep_plot(tmp_path, monkeypatch):
    # a plan_big run: its rows at 28x28 and 64x64 are not a grid sweep of configurations
    metrics = {"status": "ok", "finished": "2024-01-01T00:00:00", "seed": 0, "config": {
        "seed": 0, "name": "plan_big", "model": {"k": 20}, "data": {"grid_size": 16, "seed": 0}}}
    metrics["results"] = [{"model": m, "split": "test", "accuracy": 0.9, "success_rate": 0.9,
                           "violation_rate": 0.1, "grid_size": g, "k": k}
                          for m in ("vin", "hjvin") for g, k in ((16, 20), (28, 36), (64, 80))]
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.json").write_text(json.dumps(metrics))
    shown = []
    monkeypatch.setattr(figures, "save", lambda fig, path: shown.append((fig, path)) or path)
    assert figures.sweep_figures([tmp_path], tmp_path / "fig") == []


def slip_record(seed: int, labels: str | None, violation: dict, name: str = "slip") -> dict:
    """One seed of a slip sweep (rows under the run's own slip 0 and under eval.slips 0.05,
    0.1, 0.2), trained on ``labels`` (None: a record from before data.expert); ``violation``
    gathers each (model, labels, p)'s violation rates. VIN's violations spread far over the
    seeds (0, 0, 0.3 at p = 0.05): mean - std < 0 < min."""
    data = {"grid_size": 8, "seed": seed} | ({"expert": labels} if labels else {})
    config = {"seed": seed, "name": name, "model": {"k": 10}, "data": data,
              "eval": {"slip": 0.0, "slips": [0.05, 0.1, 0.2]}}
    rows = []
    for p in (0.0, 0.05, 0.1, 0.2):
        models = ("vin", "hjvin", "vin+shield", "expert") + (("oracle", "max_reach") if p else ())
        for m, model in enumerate(models):
            trained = model not in ("expert", "oracle", "max_reach")
            shift = 0.03 if trained and labels == "max_reach" else 0.0
            v = 0.1 * m + p + 0.01 * seed + shift
            if model == "vin" and p == 0.05:
                v = 0.3 * (seed == 2)
            if trained or labels != "max_reach":  # the true map's rows once a seed
                violation.setdefault((model, labels if trained else None, p), []).append(v)
            rows.append({"model": model, "split": "test", "accuracy": 0.9, "slip": p,
                         "success_rate": 1 - v, "violation_rate": v})
    return {"status": "ok", "finished": "2024-01-01T00:00:00", "seed": seed, "config": config,
            "planners": {"vin": "VIN", "hjvin": "HJ-VIN", "vin+shield": "VIN + filter"},
            "results": rows}


def test_slip_figure_plots_violations_against_p_with_the_references(tmp_path, monkeypatch):
    # a Dijkstra-trained sweep of three seeds (an old record: no data.expert) and a
    # max_reach-trained one under another name, plotted together (--merge)
    violation = {}
    for seed in (0, 1, 2):
        for labels, name in ((None, "slip"), ("max_reach", "slip_mr")):
            folder = tmp_path / (labels or "dijkstra") / f"s{seed}"
            folder.mkdir(parents=True)
            record = slip_record(seed, labels, violation, name)
            (folder / "metrics.json").write_text(json.dumps(record))
    shown = []
    monkeypatch.setattr(figures, "save", lambda fig, path: shown.append((fig, path)) or path)
    assert figures.sweep_figures([tmp_path], tmp_path / "fig") == []  # not a sweep of configs
    figures.slip_figures([tmp_path], tmp_path / "fig", merge=True)
    assert [path.name for _, path in shown] == ["slip.png"]
    panel = shown[0][0].axes[0]  # test: violation probability
    lines = {c.get_label(): c for c in panel.get_lines()}
    assert set(lines) == {"VIN", "HJ-VIN", "VIN + filter", "VIN (max-reach labels)",
                          "HJ-VIN (max-reach labels)", "VIN + filter (max-reach labels)",
                          "Expert", "Robust oracle", "Max-reach limit"}
    measured = [0.0, 0.05, 0.1, 0.2]
    for label, labels in (("VIN", None), ("VIN (max-reach labels)", "max_reach")):
        assert list(lines[label].get_xdata()) == measured
        assert np.allclose(lines[label].get_ydata(),
                           [100 * statistics.mean(violation[("vin", labels, p)]) for p in measured])
    oracle, limit = lines["Robust oracle"], lines["Max-reach limit"]
    assert list(oracle.get_xdata()) == [0.05, 0.1, 0.2]
    # the references both sweeps measured: once a seed
    assert np.allclose(oracle.get_ydata(), [100 * statistics.mean(violation[("oracle", None, p)])
                                            for p in (0.05, 0.1, 0.2)])
    assert limit.get_linestyle() == "--" and oracle.get_linestyle() == ":"
    assert lines["Expert"].get_linestyle() == ":"
    assert lines["VIN"].get_linestyle() != lines["VIN (max-reach labels)"].get_linestyle()
    # a colour per planner (its filtered twin the light one of its pair), a line style per labels
    # kind: no two of the 9 series share both
    from matplotlib.colors import to_rgba
    looks = {(to_rgba(line.get_color()), str(line.get_linestyle())) for line in lines.values()}
    assert len(looks) == len(lines)
    planners = {to_rgba(lines[label].get_color()) for label in ("VIN", "HJ-VIN", "VIN + filter",
                                                                 "Expert", "Robust oracle",
                                                                 "Max-reach limit")}
    assert len(planners) == 6
    assert list(panel.get_xticks()) == measured  # ticks at the measured p only
    assert [t.get_text() for t in panel.get_xticklabels()] == ["0", "0.05", "0.1", "0.2"]
    assert panel.get_ylim()[0] == 0  # no negative probabilities
    vin = [100 * np.array(violation[("vin", None, p)]) for p in measured]
    assert vin[1].mean() - vin[1].std(ddof=1) < 0  # a mean ± std band would dip below 0
    bands = [band.get_paths()[0].vertices[:, 1] for band in panel.collections]
    assert len(bands) == len(lines) and all((b >= 0).all() and (b <= 100).all() for b in bands)
    # VIN's band runs from the seeds' min to their max
    first = next(b for b, label in zip(bands, [c.get_label() for c in panel.get_lines()],
                                       strict=True) if label == "VIN")
    assert np.isclose(first.min(), 0.0) and np.isclose(first.max(), max(v.max() for v in vin))




def test_a_stage2_only_run_is_drawn_with_its_source_vin(tmp_path):
    # a run trained with stage2.vin_checkpoint=... has no vin/ of its own: the figures read its
    # source VIN as its evaluation does, and refuse in one line once that file is gone
    shipped = ROOT / "hjvin" / "weights" / "thesis-16x16-seed0"
    run = tmp_path / "stage2_only"
    shutil.copytree(shipped, run, ignore=shutil.ignore_patterns("vin"))
    source = tmp_path / "source.ckpt"
    shutil.copy(shipped / "vin" / "checkpoints" / "best.ckpt", source)
    record = json.loads((run / "metrics.json").read_text())
    record["config"].setdefault("stage2", {})["vin_checkpoint"] = str(source)
    (run / "metrics.json").write_text(json.dumps(record))
    assert figures.run_problem(run) is None
    found = planner_checkpoints(run, record)
    assert found == {"vin": source, "hjvin": run / "hjvin" / "checkpoints" / "best.ckpt"}
    source.unlink()
    assert "is gone" in figures.run_problem(run)  # one line, naming the key
