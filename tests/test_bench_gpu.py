"""The GPU checks' script (hjvin/bench/gpu.py) without a GPU: what it reads from a training log,
which checks it plans, and the one-line refusal of a device torch cannot use."""

from __future__ import annotations

import pytest
import torch

from hjvin.bench import bench_device
from hjvin.bench.gpu import checks, epoch_seconds

LOG = """[2026-12-18 16:32:23,060][hjvin.imitation.lit][INFO] - VIN epoch 8/30: val/acc=0.9592 (26.6 s)
[2026-12-18 16:32:49,234][hjvin.imitation.lit][INFO] - HJ-VIN epoch 1/30: val/acc=0.86 (30.2 s)
[2026-12-18 16:33:15,786][hjvin.imitation.lit][INFO] - VIN epoch 9/30: val/acc=0.9986 (27.5 s)
error: VIN: train loss blew up to 8.55e+04 at step 37012 (epoch 12)
"""


def test_epoch_times_are_read_per_planner_from_the_training_log():
    assert epoch_seconds(LOG) == {"VIN": [26.6, 27.5], "HJ-VIN": [30.2]}
    assert epoch_seconds("no epochs here\n") == {}


def test_a_gpu_plan_puts_the_cpu_figures_of_each_check_beside_the_gpu_ones(tmp_path):
    names = [c.name for c in checks("cuda", quick=False, runs=tmp_path)]
    for what in ("VI step", "GPPN step", "case1 28x28", "case1 64x64"):
        assert f"{what}, cuda" in names and f"{what}, cpu" in names
    trains = [c for c in checks("cuda", quick=False, runs=tmp_path) if "hjvin.train" in c.argv]
    assert all(f"paths.output_dir={tmp_path}" in c.argv for c in trains)
    assert {"trainer=gpu" in c.argv for c in trains} == {True, False}
    assert len({c.name for c in checks("cpu", quick=True, runs=tmp_path)}) == 5  # no doubles
    assert [c.name for c in checks("cuda", quick=False, runs=tmp_path, part="64")] == [
        "machine", "case1 64x64, cuda", "case1 64x64, cpu"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is visible")
def test_cuda_without_a_gpu_is_one_line():
    with pytest.raises(SystemExit, match="--device='cuda': no GPU is visible"):
        bench_device("cuda")
    with pytest.raises(SystemExit, match="not a torch device"):
        bench_device("gpu0")
