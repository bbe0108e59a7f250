"""Train small, plan big: a checkpoint trained on 8x8 maps evaluated on 12x12 maps with another
K (``python -m hjvin.evaluate data.grid_size=12 model.k=15``) and, after training, at every entry
of ``eval.plan_sizes``; every row records the grid size and K it ran at."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_train import main_in, run_in

import hjvin.metrics.protocol
from hjvin import evaluate

SPLITS = "eval.splits=[test,detour]"
RATES = ("accuracy", "optimal_accuracy", "success_rate", "violation_rate", "timeout_rate")


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, dict]:
    """A tiny VIN + HJ-VIN run on 8x8 maps with K = 4 (TINY), evaluated on test and detour."""
    out = tmp_path_factory.mktemp("plan_big") / "run"
    record = run_in(out, "trainer.max_epochs=1", SPLITS)
    assert record["status"] == "ok", record["error"]
    return out, record


def evaluate_in(out: Path, data_dir: Path, *overrides: str) -> dict:
    """``python -m hjvin.evaluate`` in this process."""
    return main_in(evaluate.main, out, f"data.dir={data_dir}", *overrides)


@pytest.fixture
def planned(monkeypatch) -> list[tuple[int | None, tuple]]:
    """(K, maps' shape) of every network policy the evaluation computes."""
    calls = []
    greedy = hjvin.metrics.protocol.greedy_policy

    def spy(net, data):
        calls.append((net.k, data.obstacles.shape))
        return greedy(net, data)

    monkeypatch.setattr(hjvin.metrics.protocol, "greedy_policy", spy)
    return calls


def assert_sane(rows: list[dict]) -> None:
    for row in rows:
        assert all(0.0 <= row[m] <= 1.0 for m in RATES), row
        total = row["success_rate"] + row["violation_rate"] + row["timeout_rate"]
        assert total == pytest.approx(1.0), row
        assert row["n_trajectories"] > 0
        if row["model"] == "expert":
            assert row["success_rate"] == 1.0 and row["violation_rate"] == 0.0


def test_evaluate_on_bigger_maps_with_the_command_lines_k(trained, tmp_path, planned, caplog):
    out, _ = trained
    ckpt = out / "vin" / "checkpoints" / "best.ckpt"
    ev = evaluate_in(tmp_path / "ev", out.parent / "data", f"eval.checkpoint={ckpt}",
                     "data.grid_size=12", "model.k=15", SPLITS)
    assert ev["status"] == "ok", ev["error"]
    rows = ev["results"]
    assert {(r["model"], r["split"]) for r in rows} == {
        (m, s) for m in ("vin", "expert") for s in ("test", "detour")}
    assert {(r["grid_size"], r["k"]) for r in rows} == {(12, 15)}  # the expert's row too
    assert_sane(rows)
    # the network really planned 12x12 maps with 15 steps
    assert planned and all(k == 15 and shape[1:] == (12, 12) for k, shape in planned)
    assert ev["config"]["data"]["grid_size"] == 12
    assert ev["config"]["data"]["max_obstacles"] == 28  # follows the size: 50 x (12/16)^2
    assert ev["config"]["model"]["k"] == 15
    node = ev["config"]["planner"]["vin"]
    assert node["net"]["k"] == 15 and node["trained_k"] == 4
    assert not any("ignored" in r.getMessage() for r in caplog.records)  # K is not ignored
    assert list((out.parent / "data").glob("test-12x12-*.npz"))


def test_evaluate_on_bigger_maps_keeps_the_checkpoints_k_by_default(trained, tmp_path, planned):
    out, _ = trained
    ckpt = out / "hjvin" / "checkpoints" / "best.ckpt"
    ev = evaluate_in(tmp_path / "ev", out.parent / "data", f"eval.checkpoint={ckpt}",
                     "data.grid_size=12")
    assert ev["status"] == "ok", ev["error"]
    rows = ev["results"]
    assert {(r["model"], r["split"]) for r in rows} == {("hjvin", "test"), ("expert", "test")}
    assert {(r["grid_size"], r["k"]) for r in rows} == {(12, 4)}  # TINY trains with K = 4
    assert_sane(rows)
    assert planned and all(k == 4 and shape[1:] == (12, 12) for k, shape in planned)
    assert ev["config"]["model"]["k"] == 4  # not the 16 that K's resolver gives 12x12


def test_training_evaluates_at_every_plan_size(trained, tmp_path, capsys):
    out, before = trained
    sizes = "[{grid_size:12,k:15,max_maps:3},{grid_size:8,k:6},{grid_size:8,k:4}]"
    record = run_in(tmp_path / "run", "trainer.max_epochs=1", SPLITS, f"eval.plan_sizes={sizes}")
    assert record["status"] == "ok", record["error"]
    rows = record["results"]
    settings = {(8, 4), (12, 15), (8, 6)}  # {8, 4} is the run's own: its evaluation, once
    assert sorted((r["model"], r["split"], r["grid_size"], r["k"]) for r in rows) == sorted(
        (m, s, g, k) for m in ("vin", "hjvin", "expert") for s in ("test", "detour")
        for g, k in settings)
    assert_sane(rows)
    own = [r for r in rows if (r["grid_size"], r["k"]) == (8, 4)]
    assert own == before["results"]  # the plan sizes leave the run's own evaluation alone
    big = {r["split"]: r for r in rows if r["grid_size"] == 12 and r["model"] == "expert"}
    assert big["test"]["n_trajectories"] == 3 * 7  # max_maps: 3 of the 4 test maps (TINY)
    assert big["detour"]["n_trajectories"] <= 3 * 7
    printed = capsys.readouterr().out
    assert "12x12, K=15:" in printed and "8x8, K=6:" in printed


@pytest.mark.parametrize("sizes, said", [
    ("[{grid_size:100,k:3}]", "eval.plan_sizes[0]={'grid_size': 100, 'k': 3}: grid_size=100"),
    ("[{grid_size:12,K:3}]", "eval.plan_sizes[0]={'grid_size': 12, 'K': 3}: must be a mapping"),
    ("[{grid_size:12},{grid_size:12}]", "eval.plan_sizes[1]={'grid_size': 12}: 12x12 with K=16"),
    ("[{grid_size:12,max_maps:0}]", "max_maps=0 must be an integer >= 1"),
    ("12", "eval.plan_sizes=12: must be a list"),
])
def test_a_bad_plan_size_fails_in_one_line_before_training(tmp_path, capsys, sizes, said):
    with pytest.raises(SystemExit) as stopped:
        run_in(tmp_path / "run", f"eval.plan_sizes={sizes}")
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: eval.plan_sizes") and said in err
    assert not (tmp_path / "run" / "vin").exists()  # nothing trained


def test_evaluate_a_whole_run_on_another_world_under_its_seed(trained, tmp_path):
    # eval.run: every planner of the run in one record, in the run's order, under the run's seed;
    # +shift=maze: on mazes of the same size; the tables group such records by world
    from hjvin import tables

    out, before = trained
    run = ["eval.run=" + str(out), "+shift=maze", "data.n_test=3"]  # TINY names +experiment
    ev = evaluate_in(tmp_path / "maze", out.parent / "data", *run)
    assert ev["status"] == "ok", ev["error"]
    assert list(ev["planners"]) == ["vin", "hjvin", "expert"] and ev["seed"] == before["seed"]
    assert ev["config"]["data"]["world"] == "maze"
    assert {r["model"] for r in ev["results"]} == {"vin", "hjvin", "expert"}
    assert_sane(ev["results"])
    assert all(0 <= r["optimal_all"] <= 1 and 0 <= r["success_all"] <= 1 for r in ev["results"])
    expert = next(r for r in ev["results"] if r["model"] == "expert")
    assert expert["optimal_all"] == expert["success_all"] == 1.0
    node = ev["config"]["planner"]["hjvin"]
    assert node["checkpoint"].endswith("hjvin/checkpoints/best.ckpt") and node["role"] == "checkpoint"
    dense = evaluate_in(tmp_path / "dense", out.parent / "data", run[0], "+shift=dense120",
                        "data.n_test=3", "data.seed=7")
    assert dense["seed"] == before["seed"] and dense["config"]["data"]["seed"] == 7  # other maps
    assert dense["config"]["data"]["max_obstacles"] == 30  # 120 x (8/16)^2
    df, problems = tables.load_runs([tmp_path])
    labels = set(tables.build_tables(df, problems)["table_4_1"].shown["Group"])
    assert len(labels) == 2 and any("data.world=maze" in label for label in labels)
    with pytest.raises(SystemExit):
        evaluate_in(tmp_path / "none", out.parent / "data", "eval.run=" + str(tmp_path / "x"))


def test_evaluate_a_stage2_only_run_brings_its_source_vin(trained, tmp_path):
    # a run that trained HJ-VIN from another run's VIN (stage2.vin_checkpoint) evaluated that VIN
    # too: eval.run on it evaluates both, the VIN read from where the run read it
    out, _ = trained
    vin = out / "vin" / "checkpoints" / "best.ckpt"
    stage2 = out.parent / "stage2_only"
    record = run_in(stage2, "planner=[hjvin]", f"stage2.vin_checkpoint={vin}",
                    "trainer.max_epochs=1")
    assert record["status"] == "ok" and not (stage2 / "vin").exists()
    ev = evaluate_in(tmp_path / "ev", out.parent / "data", f"eval.run={stage2}", "data.n_test=3")
    assert list(ev["planners"]) == ["vin", "hjvin", "expert"]
    assert ev["planners"]["vin"] == "VIN"
    assert ev["config"]["planner"]["vin"]["checkpoint"] == str(vin)
    assert {r["model"] for r in ev["results"]} == {"vin", "hjvin", "expert"}
    moved = tmp_path / "moved.ckpt"
    vin.rename(moved)  # the source is gone: a one-line error, no record for a half evaluation
    try:
        with pytest.raises(SystemExit):
            evaluate_in(tmp_path / "gone", out.parent / "data", f"eval.run={stage2}")
    finally:
        moved.rename(vin)
    assert not (tmp_path / "gone" / "metrics.json").exists()


def test_an_evaluation_takes_plan_sizes_as_training_does(trained, tmp_path):
    """``hjvin.evaluate eval.run=RUN eval.plan_sizes=[...]``: rows at each other size, on the
    maps training with that eval.plan_sizes planned on, and the expert's rows equal."""
    out, _ = trained
    sizes = "[{grid_size:12,k:15,max_maps:3},{grid_size:8,k:6}]"
    trained_with = run_in(tmp_path / "run", "trainer.max_epochs=1", SPLITS,
                          f"eval.plan_sizes={sizes}")
    record = evaluate_in(tmp_path / "ev", out.parent / "data", f"eval.run={tmp_path / 'run'}",
                         SPLITS, f"eval.plan_sizes={sizes}")
    assert record["status"] == "ok", record["error"]
    at = {(r["model"], r["split"], r["grid_size"], r["k"]): r for r in record["results"]}
    assert {k[2:] for k in at} == {(r["grid_size"], r["k"]) for r in trained_with["results"]}
    for row in trained_with["results"]:  # the test maps and starts are training's
        got = at[row["model"], row["split"], row["grid_size"], row["k"]]
        if row["split"] == "test":
            assert (got["data_hash"], got["n_trajectories"]) == (row["data_hash"],
                                                                 row["n_trajectories"])
        if row["split"] == "test" and (row["model"] == "expert" or row["grid_size"] == 8):
            assert got["success_rate"] == row["success_rate"], row
