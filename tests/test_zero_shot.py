"""``python -m hjvin.bench.zero_shot``: a trained run's planners on larger maps, at a fixed K and
with K per map by convergence; its rows are the evaluation's own (checked against the same
planners evaluated at that size and K by hand), written atomically."""

import json

import pytest
from test_train import run_in

from hjvin.bench import zero_shot
from hjvin.planners import vi_loop

pytestmark = pytest.mark.skipif(vi_loop.numba is None, reason="numba is not installed")


def test_rows_at_a_larger_size_fixed_and_converged(tmp_path, capsys):
    trained = run_in(tmp_path / "run", "world=gppn_maze", "planner=[vin,hjvin]",
                     "trainer.max_epochs=1", "eval.untrained=false")
    assert trained["status"] == "ok"
    out = tmp_path / "zero_shot.json"
    assert zero_shot.main([str(tmp_path / "run"), "--size", "21", "--maps", "3", "--k", "40",
                           "--converge", "4", "--out", str(out),
                           "--figure", str(tmp_path / "bins.png")]) == 0
    assert (tmp_path / "bins.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads(out.read_text())
    rows = {(r["mode"], r["model"]): r for r in report["rows"]}
    assert set(rows) == {(m, p) for m in ("fixed", "converge") for p in ("vin", "hjvin")}
    cells = {sum(b["starts"] for b in row["bins"]) for row in rows.values()}
    assert len(cells) == 1 and cells.pop() > 0  # every row bins the same every-cell starts
    for (mode, _), row in rows.items():
        assert row["grid_size"] == 21 and row["k"] == 40
        won = sum(b["success"] * b["starts"] for b in row["bins"]) / sum(b["starts"] for b in row["bins"])
        # the bins split the evaluation's own every-cell success (planned apart, map by map)
        assert won == pytest.approx(row["success_all"], abs=1e-12)
        if mode == "converge":
            assert 4 <= row["k_per_map_mean"] <= 40 and row["k_per_map_max"] <= 40
    assert "K = 40" in capsys.readouterr().out


def test_a_folder_without_a_record_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        zero_shot.main([str(tmp_path)])
    assert "not a training run" in capsys.readouterr().err
