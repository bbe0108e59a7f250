"""The per-seed table: every seed's success / violations, the mean and the worst seed, the
seeds where HJ-VIN falls below its VIN, and the stage-2 transfer read from TensorBoard."""

import pandas as pd
import pytest

from hjvin.reporting.per_seed import per_seed, transfer_gap, val_accuracy


def _rows(results: dict[int, dict[tuple[str, str], tuple[float, float]]], root) -> pd.DataFrame:
    display = {"vin": "VIN", "hjvin": "HJ-VIN", "expert": "Expert"}
    rows = []
    for seed, by in results.items():
        for (model, split), (s, v) in by.items():
            rows.append({"run_dir": str(root / f"s{seed}"), "seed": seed, "model": model,
                         "display": display[model], "split": split, "success_rate": s,
                         "violation_rate": v})
    return pd.DataFrame(rows)


def test_mean_worst_and_the_seeds_below_vin(tmp_path):
    results = {
        0: {("vin", "test"): (0.99, 0.01), ("hjvin", "test"): (0.98, 0.0), ("expert", "test"): (1, 0)},
        1: {("vin", "test"): (0.97, 0.03), ("hjvin", "test"): (0.99, 0.002), ("expert", "test"): (1, 0)},
    }
    shown, numbers, notes = per_seed(_rows(results, tmp_path))
    assert list(shown["Seed"]) == ["0", "1", "mean", "worst"]
    assert "Expert test" not in shown  # the references have tables of their own
    by = shown.set_index("Seed")
    assert by.loc["0", "VIN test"] == "99.00 / 1.00"
    assert by.loc["mean", "VIN test"] == "98.00 / 2.00"
    # the worst seed takes each end on its own: lowest success, highest violations
    assert by.loc["worst", "HJ-VIN test"] == "98.00 / 0.20"
    assert notes == ["HJ-VIN's success below its VIN's on test: seed 0 (1.00 points)."]
    assert "VIN val acc" not in shown  # no events: no transfer columns


def _events(folder, values):
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(folder)) as writer:
        for step, value in enumerate(values):
            writer.add_scalar("val/acc", value, step)


def test_transfer_gap_from_the_runs_events(tmp_path):
    run = tmp_path / "s0"
    _events(run / "tb" / "vin", [0.5, 0.9, 0.8])  # best 0.9, not the last
    _events(run / "tb" / "hjvin", [0.85, 0.7, 0.95])
    assert val_accuracy(run, "vin") == pytest.approx([0.5, 0.9, 0.8])
    gap = transfer_gap(run)
    assert gap["vin_val_acc"] == pytest.approx(0.9)
    assert gap["gap_epoch1"] == pytest.approx(-0.05)
    assert gap["gap_lowest"] == pytest.approx(-0.2)
    shown, _, _ = per_seed(_rows({0: {("vin", "test"): (1, 0), ("hjvin", "test"): (1, 0)}}, tmp_path))
    assert shown.set_index("Seed").loc["0", "HJ-VIN - VIN after epoch 1 / lowest"] == "-5.00 / -20.00"


def test_a_run_without_events_has_no_gap(tmp_path):
    assert transfer_gap(tmp_path) == {}
    assert val_accuracy(tmp_path, "vin") == []
