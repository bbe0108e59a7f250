"""hjvin.tables on hand-made run folders: grouping, aggregation, problem notes and the CLI."""

from __future__ import annotations

import copy
import json
import re
import statistics
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from hjvin import tables

METRIC_NAMES = ("accuracy", "optimal_accuracy", "success_rate", "violation_rate", "timeout_rate",
                "path_ratio")
BASE_CONFIG = {
    "seed": 0, "name": "case1",
    "data": {"grid_size": 8, "n_train": 100, "seed": 0, "dir": "/data/a"},
    "model": {"k": 10, "lam": 0.9, "margin": "calibrated", "backup": "safety",
              "failure_padding": True, "lam_schedule": "fixed"},
    "trainer": {"max_epochs": 2, "devices": 1, "accelerator": "cpu"},
    "eval": {"splits": ["test", "detour"]},
    "hydra": {"run": {"dir": "/somewhere"}}, "paths": {"output_dir": "/out"},
}


def config(**changes) -> dict:
    """BASE_CONFIG with dot-key changes, e.g. config(**{"model.k": 20})."""
    cfg = copy.deepcopy(BASE_CONFIG)
    for key, value in changes.items():
        *parents, leaf = key.split(".")
        node = cfg
        for part in parents:
            node = node[part]
        node[leaf] = value
    return cfg


def results(seed: int, shift: float = 0.0) -> list[dict]:
    """Distinct, known numbers for every (model, split) of one seed."""
    rows = []
    for m, model in enumerate(("vin", "hjvin", "expert")):
        for s, split in enumerate(("test", "detour")):
            base = 0.5 + 0.1 * m + 0.05 * s + 0.013 * seed + shift
            rows.append({"model": model, "split": split, "n_trajectories": 50,
                         **{name: round(base + 0.001 * i, 6) for i, name in
                            enumerate(METRIC_NAMES)}})
    return rows


def write_run(root: Path, folder: str, seed: int, cfg: dict | None, rows: list[dict] | None = None,
              status: str = "ok", error: str | None = None, finished: str = "2024-01-01T00:00:00"
              ) -> Path:
    run_dir = root / folder
    run_dir.mkdir(parents=True)
    name = (cfg or {}).get("name", "case1")
    metrics = {"status": status, "error": error, "experiment": name, "seed": seed,
               "overrides": [], "git_commit": "abc", "started": "2024-01-01T00:00:00",
               "finished": finished, "results": results(seed) if rows is None else rows}
    if cfg is not None:
        metrics["config"] = {**cfg, "seed": seed, "data": {**cfg["data"], "seed": seed}}
    (run_dir / "metrics.json").write_text(json.dumps(metrics))
    return run_dir


def expected(inputs: list[list[dict]], model: str, split: str, metric: str) -> list[float]:
    """The inputs' values of one metric for one (model, split), one per seed."""
    return [r[metric] for rows in inputs for r in rows
            if (r["model"], r["split"]) == (model, split)]


def built(root: Path) -> dict[str, tables.Table]:
    df, problems = tables.load_runs([root])
    return tables.build_tables(df, problems)


def test_table_4_1_averages_two_seeds(tmp_path):
    inputs = [results(0), results(1)]
    for seed, rows in enumerate(inputs):  # at 16x16, the thesis recipe: its numbers beside
        write_run(tmp_path, f"run{seed}", seed, {**config(**{"data.grid_size": 16}),
                                                  "recipe": "thesis"}, rows)
    table = built(tmp_path)["table_4_1"]
    assert list(table.shown["Model"]) == ["VIN", "HJ-VIN", "Expert"]
    assert "Group" not in table.shown  # one configuration: no group column
    assert list(table.shown["n"]) == [2, 2, 2]
    numbers = table.numbers.set_index("model")
    for model in ("vin", "hjvin", "expert"):
        for metric in METRIC_NAMES:
            values = expected(inputs, model, "test", metric)
            assert numbers.loc[model, f"{metric}_mean"] == pytest.approx(statistics.mean(values))
            assert numbers.loc[model, f"{metric}_std"] == pytest.approx(statistics.stdev(values))
    acc = expected(inputs, "hjvin", "test", "accuracy")
    shown = table.shown.set_index("Model")
    assert shown.loc["HJ-VIN", "Testing accuracy"] == (
        f"{100 * statistics.mean(acc):.2f} ± {100 * statistics.stdev(acc):.2f}")
    assert shown.loc["VIN", "Thesis accuracy"] == "97.65"
    assert shown.loc["HJ-VIN", "Thesis violation"] == "0.00"
    assert shown.loc["Expert", "Thesis success"] == ""
    detour = built(tmp_path)["table_4_2"].shown.set_index("Model")
    assert detour.loc["VIN", "Thesis success"] == "69.31"


@pytest.mark.parametrize("change", [{"data.grid_size": 28}, {"data.train_labels": "all_cells"},
                                    {"data.world": "maze"}, {"eval.slip": 0.1},
                                    {"recipe": "prior"}, {}])
def test_the_thesis_numbers_sit_only_beside_rows_at_its_setting(tmp_path, change):
    # the thesis measured 16x16 obstacle worlds, trained on the paths' cells, without slip, from
    # the papers' random init: not beside recipe=prior, nor a record from before recipes ({})
    cfg = {**config(**{"data.grid_size": 16}), "recipe": change.get("recipe", "thesis")}
    if not change:
        del cfg["recipe"]
    cfg["data"] = {**cfg["data"], **{k.split(".")[1]: v for k, v in change.items() if k[0] == "d"}}
    cfg["eval"] = {**cfg["eval"], **{k.split(".")[1]: v for k, v in change.items() if k[0] == "e"}}
    rows = [{**r, "slip": change.get("eval.slip", 0.0)} for r in results(0)]
    write_run(tmp_path, "run0", 0, cfg, rows)
    shown = built(tmp_path)["table_4_1"].shown.set_index("Model")
    assert "Thesis accuracy" not in shown.columns  # a column that would be empty is left out


def test_single_seed_has_blank_std(tmp_path):
    write_run(tmp_path, "run0", 0, config())
    table = built(tmp_path)["table_4_1"]
    assert table.numbers["accuracy_std"].isna().all()
    assert "±" not in table.shown.loc[0, "Testing accuracy"]


def test_main_writes_markdown_csv_latex(tmp_path, capsys):
    for seed in (0, 1):
        write_run(tmp_path / "outputs", f"run{seed}", seed, config())
    assert tables.main([str(tmp_path / "outputs")]) == 0
    out = tmp_path / "outputs" / "tables"
    for name in ("table_4_1", "table_4_2"):
        for suffix in (".md", ".csv", ".tex"):
            assert (out / f"{name}{suffix}").is_file()
        csv = pd.read_csv(out / f"{name}.csv")
        assert {"accuracy_mean", "accuracy_std", "n"} <= set(csv.columns)
        assert csv["accuracy_mean"].between(0, 1).all()  # fractions, not percent
    assert r"$\pm$" in (out / "table_4_1.tex").read_text()
    assert not list(out.glob(".*tmp"))  # temporary files were renamed away
    printed = capsys.readouterr().out
    assert "Table 4.1" in printed and "| HJ-VIN" in printed
    assert not (tmp_path / "outputs" / "sweep_k.md").exists()


def test_failed_run_listed_and_missing_seed_reported(tmp_path):
    inputs = [results(0), results(1)]
    for seed, rows in enumerate(inputs):
        write_run(tmp_path, f"ok{seed}", seed, config(), rows)
    # A failed job's partial results must not leak into the averages.
    write_run(tmp_path, "bad", 2, config(), rows=results(2)[:2], status="failed",
              error="RuntimeError: out of memory\n  more traceback")
    table = built(tmp_path)["table_4_1"]
    assert list(table.shown["n"]) == [2, 2, 2]
    assert table.numbers.set_index("model").loc["vin", "accuracy_mean"] == pytest.approx(
        statistics.mean(expected(inputs, "vin", "test", "accuracy")))
    failed = [n for n in table.notes if n.startswith("failed:")]
    assert len(failed) == 1
    assert "bad" in failed[0] and "seed 2" in failed[0] and failed[0].endswith("out of memory")
    assert any(n.startswith("missing seeds 2 in case1") for n in table.notes)
    assert "failed:" in table.markdown()


def test_two_k_values_stay_apart_and_give_sweep(tmp_path):
    inputs = {10: [results(0), results(1)], 20: [results(0, 0.2), results(1, 0.2)]}
    for k, per_seed in inputs.items():
        for seed, rows in enumerate(per_seed):
            write_run(tmp_path, f"k{k}/run{seed}", seed, config(**{"model.k": k}), rows)
    built_tables = built(tmp_path)
    table = built_tables["table_4_1"]
    assert len(table.shown) == 6
    assert set(table.shown["Group"]) == {"model.k=10", "model.k=20"}
    assert {"sweep_k", "table_4_2"} <= set(built_tables)
    assert "sweep_lam" not in built_tables and "ablation" not in built_tables
    sweep = built_tables["sweep_k"].numbers
    assert len(sweep) == 2 * 3 * 2  # values x models x splits
    row = sweep[(sweep["model.k"] == 20) & (sweep["model"] == "vin") & (sweep["split"] == "detour")]
    assert row["success_rate_mean"].item() == pytest.approx(
        statistics.mean(expected(inputs[20], "vin", "detour", "success_rate")))
    assert row["n"].item() == 2


def test_other_key_is_not_merged_and_gives_ablation(tmp_path):
    for margin in ("calibrated", "thesis"):
        for seed in (0, 1):
            write_run(tmp_path, f"{margin}/{seed}", seed, config(**{"model.margin": margin}))
    built_tables = built(tmp_path)
    assert len(built_tables["table_4_1"].shown) == 6
    ablation = built_tables["ablation"]
    assert set(ablation.numbers["model"]) == {"vin", "hjvin"}
    assert set(ablation.numbers["split"]) == {"test", "detour"}
    assert set(ablation.shown["model.margin"]) == {"calibrated", "thesis"}
    assert not any(name.startswith("sweep_") for name in built_tables)


def test_ignored_keys_do_not_split_groups(tmp_path):
    write_run(tmp_path, "a", 0, config())
    write_run(tmp_path, "b", 1, config(**{"trainer.devices": 4, "data.dir": "/data/b",
                                          "hydra.run.dir": "/elsewhere"}))
    table = built(tmp_path)["table_4_1"]
    assert list(table.shown["n"]) == [2, 2, 2]


def test_group_missing_a_seed_is_listed(tmp_path):
    for seed in (0, 1):
        write_run(tmp_path, f"k10/{seed}", seed, config(**{"model.k": 10}))
    write_run(tmp_path, "k20/0", 0, config(**{"model.k": 20}))
    notes = built(tmp_path)["sweep_k"].notes
    assert any(n.startswith("missing seeds 1 in model.k=20") for n in notes)
    assert not any("model.k=10" in n for n in notes)


def test_duplicate_seed_counts_once(tmp_path):
    write_run(tmp_path, "old", 0, config(), results(0), finished="2024-01-01T00:00:00")
    write_run(tmp_path, "new", 0, config(), results(0, 0.1), finished="2024-02-01T00:00:00")
    table = built(tmp_path)["table_4_1"]
    assert list(table.shown["n"]) == [1, 1, 1]
    vin = table.numbers.set_index("model").loc["vin", "accuracy_mean"]
    assert vin == pytest.approx(expected([results(0, 0.1)], "vin", "test", "accuracy")[0])
    assert any(n.startswith("duplicate:") and "old" in n for n in table.notes)


def test_unreadable_metrics_is_reported(tmp_path, capsys):
    write_run(tmp_path, "good", 0, config())
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metrics.json").write_text('{"status": "ok", "resu')
    df, problems = tables.load_runs([tmp_path])
    assert [Path(p.path).parent.name for p in problems] == ["broken"]
    assert tables.main([str(tmp_path), "--out", str(tmp_path / "t")]) == 0
    assert "unreadable:" in capsys.readouterr().out
    assert "unreadable:" in (tmp_path / "t" / "table_4_1.md").read_text()


def test_a_record_nested_too_deep_is_reported_and_the_others_tabulated(tmp_path, capsys):
    write_run(tmp_path, "good", 0, config())
    (tmp_path / "deep").mkdir()
    (tmp_path / "deep" / "metrics.json").write_text("[" * 100_000 + "]" * 100_000)
    assert tables.main([str(tmp_path), "--out", str(tmp_path / "t")]) == 0
    assert "nested too deep" in capsys.readouterr().out
    assert (tmp_path / "t" / "table_4_1.md").is_file()


def test_no_results_exits_1_with_hint(tmp_path, capsys):
    assert tables.main([str(tmp_path)]) == 1
    printed = capsys.readouterr().out.strip()
    assert len(printed.splitlines()) == 1
    assert "python -m hjvin.train +experiment=case1" in printed and "make reproduce" in printed
    assert not (tmp_path / "tables").exists()


def test_hydra_config_yaml_fallback(tmp_path):
    for k in (10, 20):
        run_dir = write_run(tmp_path, f"k{k}", 0, cfg=None)
        (run_dir / ".hydra").mkdir()
        (run_dir / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config(**{"model.k": k})))
    df, problems = tables.load_runs([tmp_path])
    assert problems == []
    assert set(df["model.k"]) == {10, 20}
    assert set(df["label"]) == {"model.k=10", "model.k=20"}
    assert "sweep_k" in tables.build_tables(df)


def test_each_experiment_has_its_own_tables_labelled_by_what_varies_within_it(tmp_path):
    # two experiments that differ in many keys: each has its own tables, its groups labelled by
    # what varies inside it; --merge puts them in one, labelled by name and what varies
    for seed in (0, 1):
        write_run(tmp_path, f"paper{seed}", seed, config(**{"name": "paper", "model.k": 20}))
    for k in (10, 30):
        write_run(tmp_path, f"sweep{k}", 0, config(**{"name": "sweep_k", "model.k": k,
                                                      "model.lam": 0.9, "data.n_train": 64}))
    df, _ = tables.load_runs([tmp_path])
    assert set(zip(df["experiment"], df["label"], strict=True)) == {
        ("paper", "paper"), ("sweep_k", "model.k=10"), ("sweep_k", "model.k=30")}
    built_tables = tables.build_tables(df)
    assert set(built_tables) == {"paper/table_4_1", "paper/table_4_2", "sweep_k/table_4_1",
                                 "sweep_k/table_4_2", "sweep_k/sweep_k",
                                 "paper/per_seed"}  # paper has two seeds, each sweep_k group one
    sweep = built_tables["sweep_k/sweep_k"]
    assert sweep.title.endswith("experiment sweep_k") and set(sweep.numbers["model.k"]) == {10, 30}
    assert "model.lam" not in sweep.markdown()  # constant within each experiment: not a label
    assert set(built_tables["paper/table_4_1"].numbers["n"]) == {2}  # never merged
    assert "Group" not in built_tables["paper/table_4_1"].shown
    merged, _ = tables.load_runs([tmp_path], merge=True)
    assert set(merged["label"]) == {"name=paper, data.n_train=100, model.k=20",
                                    "name=sweep_k, data.n_train=64, model.k=10",
                                    "name=sweep_k, data.n_train=64, model.k=30"}
    assert set(tables.build_tables(merged)["table_4_1"].numbers["n"]) == {1, 2}


def test_tables_module_does_not_import_training_code():
    code = "import sys, hjvin.tables; print(sorted(m for m in ('torch', 'lightning') " \
           "if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_rate_outside_0_1_is_dropped_before_averaging(tmp_path):
    inputs = [results(0), results(1), results(2)]
    inputs[2][0] = {**inputs[2][0], "accuracy": 57.0}  # vin/test, hand-edited in percent
    for seed, rows in enumerate(inputs):
        write_run(tmp_path, f"run{seed}", seed, config(), rows)
    table = built(tmp_path)["table_4_1"]
    numbers = table.numbers.set_index("model")
    good = expected(inputs[:2], "vin", "test", "accuracy")
    assert numbers.loc["vin", "accuracy_mean"] == pytest.approx(statistics.mean(good))
    assert list(table.shown["n"]) == [2, 3, 3]
    assert any(n.startswith("dropped:") and "run2" in n and "vin/test" in n and "57.0" in n
               for n in table.notes)
    assert any(n.startswith("missing seeds 2 in case1 (VIN test)") for n in table.notes)


def test_n_counts_the_values_averaged(tmp_path):
    inputs = [results(seed) for seed in range(5)]
    for rows in inputs[3:]:  # two runs that measured none of the headline metrics for VIN
        rows[0] = {**rows[0], "accuracy": None, "success_rate": None, "violation_rate": None}
    inputs[0][0]["optimal_accuracy"] = None  # and one more without this one
    for seed, rows in enumerate(inputs):
        write_run(tmp_path, f"run{seed}", seed, config(), rows)
    table = built(tmp_path)["table_4_1"]
    vin = table.numbers.set_index("model").loc["vin"]
    assert vin["n"] == 3 and vin["accuracy_n"] == 3 and vin["optimal_accuracy_n"] == 4
    assert vin["accuracy_mean"] == pytest.approx(
        statistics.mean(expected(inputs[:3], "vin", "test", "accuracy")))
    assert vin["timeout_rate_n"] == 5  # the other metrics still average all five
    shown = table.shown.set_index("Model")
    assert shown.loc["VIN", "n"] == 3
    assert shown.loc["VIN", "Optimal-action accuracy"].endswith("(n=4)")
    assert shown.loc["VIN", "Timeout rate"].endswith("(n=5)")
    assert "(n=" not in shown.loc["VIN", "Testing accuracy"]
    assert list(table.shown["n"]) == [3, 5, 5]


# ---------------------------------------------------------------- planning at other sizes, grid sweeps

PLAN = ((16, 20), (28, 36), (28, 48), (64, 80), (64, 100))  # (grid size, K), +experiment=plan_big


def plan_results(seed: int) -> list[dict]:
    """results(seed) at every (grid size, K) of PLAN, each moved by a known amount."""
    rows = []
    for i, (size, k) in enumerate(PLAN):
        for row in results(seed, shift=-0.04 * i):
            rows.append({**row, "grid_size": size, "k": k})
    return rows


def plan_config() -> dict:
    return config(**{"name": "plan_big", "data.grid_size": 16, "model.k": 20,
                     "eval.plan_sizes": [{"grid_size": g, "k": k} for g, k in PLAN]})


def write_plan_runs(root: Path, seeds=(0, 1, 2)) -> list[list[dict]]:
    inputs = [plan_results(seed) for seed in seeds]
    for seed, rows in zip(seeds, inputs, strict=True):
        write_run(root, f"plan/{seed}", seed, plan_config(), rows)
    return inputs


def at(inputs: list[list[dict]], size: int, k: int) -> list[list[dict]]:
    return [[r for r in rows if (r["grid_size"], r["k"]) == (size, k)] for rows in inputs]


def test_plan_sizes_table_has_a_row_per_size_and_k(tmp_path):
    inputs = write_plan_runs(tmp_path)
    built_tables = built(tmp_path)
    table = built_tables["plan_sizes"]
    shown = table.shown
    assert list(shown.columns) == ["Trained at", "Split", "Grid", "K", "VIN success",
                                   "VIN violations", "HJ-VIN success", "HJ-VIN violations", "n"]
    assert list(zip(shown["Split"], shown["Grid"], shown["K"], strict=True)) == [
        (split, f"{g}x{g}", str(k)) for split in ("test", "detour") for g, k in PLAN]
    assert set(shown["Trained at"]) == {"16x16, K=20"} and set(shown["n"]) == {3}
    row = shown[(shown["Split"] == "detour") & (shown["Grid"] == "64x64") & (shown["K"] == "100")]
    values = expected(at(inputs, 64, 100), "hjvin", "detour", "violation_rate")
    assert row["HJ-VIN violations"].item() == (
        f"{100 * statistics.mean(values):.2f} ± {100 * statistics.stdev(values):.2f}")
    numbers = table.numbers
    assert len(numbers) == 2 * 2 * len(PLAN)  # planners x splits x settings; no expert
    one = numbers[(numbers["model"] == "vin") & (numbers["split"] == "test")
                  & (numbers["grid_size"] == 28) & (numbers["k"] == 48)]
    assert one["success_rate_mean"].item() == pytest.approx(
        statistics.mean(expected(at(inputs, 28, 48), "vin", "test", "success_rate")))
    assert set(numbers["trained_grid_size"]) == {16} and set(numbers["trained_k"]) == {20}
    # Tables 4.1 and 4.2 hold the runs' own setting only (16x16, K = 20), never a mean over sizes
    t41 = built_tables["table_4_1"].numbers.set_index("model")
    assert t41.loc["vin", "accuracy_mean"] == pytest.approx(
        statistics.mean(expected(at(inputs, 16, 20), "vin", "test", "accuracy")))
    assert list(built_tables["table_4_1"].shown["n"]) == [3, 3, 3]
    assert not any(name.startswith("sweep_") for name in built_tables)


def test_plan_sizes_missing_seed_and_duplicate_rows_are_noted(tmp_path):
    inputs = write_plan_runs(tmp_path, seeds=(0, 1))
    rows = plan_results(2)
    rows = [r for r in rows if (r["grid_size"], r["k"]) != (64, 100)]  # this seed lacks one
    rows.append(dict(rows[-1]))  # and has another twice
    write_run(tmp_path, "plan/2", 2, plan_config(), rows)
    assert len(inputs) == 2
    df, problems = tables.load_runs([tmp_path])
    table = tables.build_tables(df, problems)["plan_sizes"]
    shown = table.shown.set_index(["Split", "Grid", "K"])
    assert shown.loc[("test", "64x64", "100"), "n"] == 2
    assert shown.loc[("test", "64x64", "80"), "n"] == 3
    assert any(n.startswith("dropped:") and "at 64x64, K=80: a second row" in n for n in table.notes)
    assert any(n.startswith("missing seeds 2 in") for n in table.notes)


def test_rows_without_grid_size_and_k_are_read_at_the_runs_own(tmp_path):
    # records written before rows carried their setting: one row per model and split, as before
    write_run(tmp_path, "old", 0, config(**{"model.k": 12}))
    df, problems = tables.load_runs([tmp_path])
    assert problems == [] and df["native"].all()
    assert set(df["grid_size"]) == {8} and set(df["k"]) == {12}
    assert "plan_sizes" not in tables.build_tables(df)


def test_a_grid_size_that_is_not_an_integer_rejects_the_record(tmp_path):
    write_run(tmp_path, "bad", 0, config(), [{**results(0)[0], "grid_size": "28"}])
    _, problems = tables.load_runs([tmp_path])
    assert [p.reason for p in problems] == ["results[0].grid_size '28' is not an integer"]


GRID = {8: (10, 12), 16: (20, 50), 28: (36, 153)}  # size: (K, max_obstacles), as the resolvers give


def write_grid_sweep(root: Path, seeds=(0, 1, 2)) -> dict[int, list[list[dict]]]:
    """+experiment=sweep_grid as its records look: K, obstacles and the planners' k follow the size."""
    inputs = {}
    for size, (k, obstacles) in GRID.items():
        inputs[size] = [results(seed, shift=-0.01 * size) for seed in seeds]
        cfg = config(**{"name": "sweep_grid", "data.grid_size": size, "model.k": k,
                        "data.max_obstacles": obstacles})
        cfg["planner"] = {p: {"net": {"k": k, "l_h": 150}} for p in ("vin", "hjvin")}
        for seed, rows in zip(seeds, inputs[size], strict=True):
            write_run(root, f"grid/{size}/{seed}", seed, cfg, rows)
    return inputs


def test_grid_sweep_table_has_one_row_group_per_grid_size(tmp_path):
    inputs = write_grid_sweep(tmp_path)
    built_tables = built(tmp_path)
    assert "sweep_grid_size" in built_tables
    assert "sweep_k" not in built_tables  # K follows the size: not a sweep of its own
    table = built_tables["sweep_grid_size"]
    assert "data.max_obstacles, model.k following it" in table.title
    shown = table.shown
    assert "Group" not in shown  # the keys that follow the size are columns, not groups
    assert list(shown.columns[:5]) == ["data.grid_size", "data.max_obstacles", "model.k", "Model",
                                       "Split"]
    assert list(shown["data.grid_size"]) == [str(g) for g in GRID for _ in range(6)]
    assert list(shown["model.k"]) == [str(GRID[g][0]) for g in GRID for _ in range(6)]
    assert list(shown["Model"][:6]) == ["VIN", "VIN", "HJ-VIN", "HJ-VIN", "Expert", "Expert"]
    assert list(shown["Split"][:2]) == ["test", "detour"] and set(shown["n"]) == {3}
    numbers = table.numbers
    row = numbers[(numbers["data.grid_size"] == 28) & (numbers["model"] == "hjvin")
                  & (numbers["split"] == "detour")]
    values = expected(inputs[28], "hjvin", "detour", "success_rate")
    assert row["success_rate_mean"].item() == pytest.approx(statistics.mean(values))
    assert row["success_rate_std"].item() == pytest.approx(statistics.stdev(values))
    # the labels name the size, K and obstacles, not the planner arguments that mirror model.k
    assert "planner." not in "".join(built_tables["table_4_1"].shown["Group"])


def test_grid_sweep_with_k_swept_too_keeps_both(tmp_path):
    for size, k in ((8, 10), (8, 20), (16, 10), (16, 20)):
        write_run(tmp_path, f"{size}/{k}", 0, config(**{"data.grid_size": size, "model.k": k}))
    built_tables = built(tmp_path)
    assert {"sweep_grid_size", "sweep_k"} <= set(built_tables)
    assert set(built_tables["sweep_grid_size"].shown["Group"]) == {"model.k=10", "model.k=20"}


def slip_results(seed: int) -> list[dict]:
    """One seed's rows of a slip sweep: the run's own slip 0 (expert, vin, hjvin), then under
    slip 0.1 and 0.2 with the oracle; known numbers per (slip, model, split)."""
    rows = []
    for p in (0.0, 0.1, 0.2):
        models = ("expert", "oracle", "vin", "hjvin") if p else ("expert", "vin", "hjvin")
        for row in results(seed, shift=-p):
            if row["model"] in models:
                rows.append({**row, "slip": p})
        if p:
            oracle = dict(rows[-1], model="oracle", robust_start_fraction=0.4 + 0.01 * seed)
            oracle["violation_rate"] = 0.01 * seed + p / 10
            rows += [oracle, dict(oracle, split="test")]
    return rows


def test_slip_table_has_a_row_per_split_and_planner_and_table_4_1_only_the_own_slip(tmp_path):
    inputs = [slip_results(seed) for seed in range(3)]
    for seed, rows in enumerate(inputs):
        write_run(tmp_path, f"slip/{seed}", seed, config(**{"eval.slip": 0.0,
                                                            "eval.slips": [0.1, 0.2]}), rows)
    built_tables = built(tmp_path)
    shown = built_tables["slip"].shown
    # the references first (the oracle, the expert), then the planners; a column per p
    assert list(zip(shown["Split"], shown["Planner"], strict=True)) == [
        (split, planner) for split in ("test", "detour")
        for planner in ("Robust oracle", "Expert", "VIN", "HJ-VIN")]
    assert list(shown.columns) == ["Split", "Planner", "p = 0", "p = 0.1", "p = 0.2", "n"]
    row = shown[(shown["Split"] == "detour") & (shown["Planner"] == "Robust oracle")]
    values = {m: [r[m] for rows in inputs for r in rows
                  if (r["model"], r["split"], r["slip"]) == ("oracle", "detour", 0.2)]
              for m in ("success_rate", "violation_rate")}
    mean_std = {m: f"{100 * statistics.mean(v):.2f} ± {100 * statistics.stdev(v):.2f}"
                for m, v in values.items()}
    # success / violations (robust starts: 40, 41, 42 % over the seeds)
    assert row["p = 0.2"].item() == (f"{mean_std['success_rate']} / {mean_std['violation_rate']}"
                                     " (41.00 ± 1.00)")
    assert row["p = 0"].item() == "" and set(shown["n"]) == {3}  # the oracle runs under slip only
    # Table 4.1 holds the runs' own slip only: no mean over slips, no oracle row
    t41 = built_tables["table_4_1"].numbers.set_index("model")
    assert list(t41.index) == ["vin", "hjvin", "expert"]
    assert t41.loc["vin", "accuracy_mean"] == pytest.approx(
        statistics.mean(expected(inputs, "vin", "test", "accuracy")[::3]))


def slip_run(root: Path, folder: str, seed: int, name: str = "slip", shift: float = 0.0,
             shield: bool = False, **changes) -> list[dict]:
    """A slip sweep's run (``config(**changes)``, eval.slips 0.1 and 0.2) whose planner rows are
    slip_results' moved by ``shift`` (the reference rows are not: the true map's); with
    ``shield``, a ``vin+shield`` row beside each VIN row, with an intervention rate. Returns
    the rows."""
    rows = []
    for row in slip_results(seed):
        if row["model"] in ("vin", "hjvin"):
            row = {**row, "success_rate": row["success_rate"] + shift}
        rows.append(row)
        if shield and row["model"] == "vin":
            rows.append({**row, "model": "vin+shield", "display": "VIN + filter",
                         "intervention_rate": 0.3 + 0.01 * seed})
    cfg = config(**{"name": name, "eval.slip": 0.0, "eval.slips": [0.1, 0.2], **changes})
    write_run(root, folder, seed, cfg, rows)
    return rows


def test_slip_table_shows_planners_trained_on_other_labels_as_rows_of_their_own(tmp_path):
    # a Dijkstra-trained sweep (recorded before data.expert existed) and a max_reach-trained one
    # of the same setting, under other names, put in one table by --merge
    dijkstra = [slip_run(tmp_path, f"dijkstra/{s}", s, shield=True) for s in range(3)]
    max_reach = [slip_run(tmp_path, f"max_reach/{s}", s, name="slip_mr", shift=0.02, shield=True,
                          **{"data.expert": "max_reach", "data.expert_slip": 0.1})
                 for s in range(3)]
    df, problems = tables.load_runs([tmp_path], merge=True)
    slip = tables.build_tables(df, problems)["slip"]
    test = slip.shown[slip.shown["Split"] == "test"]
    assert list(test["Planner"]) == [
        "Robust oracle", "Expert", "VIN", "VIN + filter", "HJ-VIN",
        "VIN (max-reach labels)", "VIN + filter (max-reach labels)", "HJ-VIN (max-reach labels)"]
    assert "Group" not in slip.shown  # one family: the sweeps differ in name and labels only
    assert slip.numbers["label"].nunique() == 1 and slip.numbers["label"].iloc[0]  # named
    numbers = slip.numbers.set_index(["model", "labels", "split", "slip"])

    def mean(inputs, model, metric="success_rate", p=0.1):
        return statistics.mean(r[metric] for rows in inputs for r in rows
                               if (r["model"], r["split"], r["slip"]) == (model, "test", p))

    for inputs, labels in ((dijkstra, "dijkstra"), (max_reach, "max_reach")):
        for model in ("vin", "hjvin", "vin+shield"):
            assert numbers.loc[(model, labels, "test", 0.1), "success_rate_mean"] == pytest.approx(
                mean(inputs, model))
    assert mean(max_reach, "vin") == pytest.approx(mean(dijkstra, "vin") + 0.02)  # two rows
    # the reference rows both sweeps measured count once a seed: n = 3, not 6
    expert = numbers.loc[("expert", "", "test", 0.1)]
    assert expert["n"] == 3 and expert["success_rate_mean"] == pytest.approx(mean(dijkstra, "expert"))
    assert not any(note.startswith("slip:") for note in slip.notes)  # the copies agree
    # a filtered row: success / violations (interventions 30, 31, 32 %)
    cell = test.loc[test["Planner"] == "VIN + filter", "p = 0.1"].item()
    assert cell.endswith(" (31.00 ± 1.00)") and cell.count(" / ") == 1
    # the other tables keep the two sweeps apart: their groups differ in data.expert
    assert set(df.loc[df["model"] == "vin", "data.expert"]) == {"dijkstra", "max_reach"}
    assert df.loc[df["model"] == "vin", "group"].nunique() == 2


def test_a_record_without_data_expert_is_dijkstra_trained(tmp_path):
    # seed 0 recorded before the key existed, seed 1 with data.expert=dijkstra (and the slip a
    # slip-aware expert would plan for, which the Dijkstra expert's labels do not depend on)
    old = slip_run(tmp_path, "old", 0)
    new = slip_run(tmp_path, "new", 1, **{"data.expert": "dijkstra", "data.expert_slip": 0.2})
    df, _ = tables.load_runs([tmp_path])
    assert df["group"].nunique() == 1 and set(df["data.expert"]) == {"dijkstra"}
    assert set(df.loc[df["model"] == "vin", "labels"]) == {"dijkstra"}
    assert df.loc[df["model"] == "oracle", "labels"].isna().all()  # the true map's: no labels
    slip = tables.build_tables(df)["slip"]
    assert set(slip.shown["Planner"]) == {"Robust oracle", "Expert", "VIN", "HJ-VIN"}
    vin = slip.numbers.set_index(["model", "split", "slip"]).loc[("vin", "test", 0.2)]
    assert vin["n"] == 2 and vin["success_rate_mean"] == pytest.approx(statistics.mean(
        r["success_rate"] for r in old + new if (r["model"], r["split"], r["slip"])
        == ("vin", "test", 0.2)))


def test_slip_table_notes_reference_rows_that_two_sweeps_measured_differently(tmp_path):
    slip_run(tmp_path, "dijkstra", 0)
    rows = slip_results(0)
    for row in rows:
        if row["model"] == "expert" and row["slip"] == 0.1:
            row["success_rate"] -= 0.1  # other maps, say
    write_run(tmp_path, "max_reach", 0, config(**{
        "name": "slip_mr", "eval.slip": 0.0, "eval.slips": [0.1, 0.2],
        "data.expert": "max_reach"}), rows)
    df, problems = tables.load_runs([tmp_path], merge=True)
    slip = tables.build_tables(df, problems)["slip"]
    notes = [n for n in slip.notes if n.startswith("slip:")]
    assert len(notes) == 2 and all("Expert" in n and "p=0.1" in n for n in notes)  # both splits
    assert all(n.endswith(f"keeps {tmp_path / 'dijkstra'}") for n in notes)


def test_a_source_recorded_under_its_key_shows_its_display_name(tmp_path):
    # stage-2-only runs before ac8dee7 recorded their source VIN as {"vin": "vin"}
    run = write_run(tmp_path, "run0", 0, config())
    metrics = json.loads((run / "metrics.json").read_text())
    metrics["planners"] = {"vin": "vin", "hjvin": "HJ-VIN", "expert": "Expert"}
    (run / "metrics.json").write_text(json.dumps(metrics))
    shown = built(tmp_path)["table_4_1"].shown
    assert list(shown["Model"]) == ["VIN", "HJ-VIN", "Expert"]


def test_a_planner_with_its_own_k_is_native_at_that_k(tmp_path):
    # 'planner=[gppn]' planner.gppn.net.k=30 beside model.k=90: GPPN's rows (k 30) are the run's
    # own, in Tables 4.1/4.2, not a plan-size row; so are the expert's, which the evaluation
    # gives the planners' common K (30), not model.k
    cfg = config(**{"model.k": 90})
    cfg["planner"] = {"gppn": {"net": {"_target_": "hjvin.planners.gppn.GPPN", "k": 30}}}
    rows = [{**r, "model": "gppn" if r["model"] == "vin" else r["model"], "k": 30}
            for r in results(0) if r["model"] != "hjvin"]
    write_run(tmp_path, "run0", 0, cfg, rows)
    tables_ = built(tmp_path)
    assert "gppn" in set(tables_["table_4_1"].numbers["model"])
    assert "plan_sizes" not in tables_ or tables_["plan_sizes"].numbers.empty


def test_runs_that_train_other_planners_are_labelled_by_the_planners(tmp_path):
    # a VIN-only and a GPPN-only run of one setting, merged: the labels say planner=[vin] and
    # planner=[gppn], not that the VIN run's GPPN display name is null; a planner's own keys
    # still label runs that both train it and differ in them
    vin = {"vin": {"display": "VIN", "net": {"k": 10}}}
    gppn = {"gppn": {"display": "GPPN", "net": {"k": 20}}}
    for seed in (0, 1):
        write_run(tmp_path, f"vin{seed}", seed, {**config(name="a"), "planner": vin})
        write_run(tmp_path, f"gppn{seed}", seed, {**config(name="b"), "planner": gppn})
        wide = {"gppn": {"display": "GPPN", "net": {"k": 30}}}
        write_run(tmp_path, f"wide{seed}", seed, {**config(name="c"), "planner": wide})
    df, _ = tables.load_runs([tmp_path], merge=True)
    labels = set(df["label"])
    assert not any("display=null" in lab for lab in labels)
    assert "name=a, planner=[vin]" in labels
    assert {lab for lab in labels if "planner=[gppn]" in lab} == {
        "name=b, planner=[gppn], planner.gppn.net.k=20", "name=c, planner=[gppn], planner.gppn.net.k=30"}
    assert df["group"].nunique() == 3


def test_safety_table_has_the_worst_seed_beside_the_mean(tmp_path):
    """Filtered rows (eval.shield) and margin errors: the safety table shows each mean with
    the worst seed (lowest success, highest violation and false-safe rates), counted by hand."""
    success = {0: 0.99, 1: 0.80, 2: 0.95}
    violation = {0: 0.0, 1: 0.07, 2: 0.01}
    false_safe = {0: 0.0, 1: 0.002, 2: 0.0005}
    for seed in (0, 1, 2):
        rows = []
        for model in ("vin", "hjvin", "vin+shield", "expert"):
            row = {"model": model, "split": "detour", "accuracy": 0.9, "n_trajectories": 10,
                   "success_rate": success[seed], "violation_rate": violation[seed],
                   "timeout_rate": round(1 - success[seed] - violation[seed], 6)}
            if model == "hjvin":
                row["margin_false_safe"] = false_safe[seed]
            if model == "vin+shield":
                row |= {"violation_rate": 0.0, "intervention_rate": 0.1 * (seed + 1),
                        "fallback_rate": 0.0, "margin_false_safe": 0.0}
            rows.append(row)
        write_run(tmp_path, f"run{seed}", seed, config(), rows)
    table = built(tmp_path)["safety"]
    shown = table.shown.set_index("Model")
    assert list(table.shown["Model"]) == ["VIN", "HJ-VIN", "vin+shield"]  # no reference rows
    assert shown.loc["VIN", "Worst success"] == "80.00"
    assert shown.loc["VIN", "Worst violation"] == "7.00"
    assert shown.loc["HJ-VIN", "Worst false-safe"] == "0.200"
    assert shown.loc["HJ-VIN", "Margin false-safe"].startswith(
        f"{100 * statistics.mean(false_safe.values()):.3f} ± ")
    assert shown.loc["vin+shield", "Interventions"].startswith("20.00 ± ")
    assert shown.loc["vin+shield", "Worst violation"] == "0.00"
    assert shown.loc["VIN", "Interventions"] == ""  # not filtered
    four_two = built(tmp_path)["table_4_2"].shown.set_index("Model")
    assert four_two.loc["VIN", "Worst success"] == "80.00"  # Table 4.2 shows the worst seed too


# ---------------------------------------------------------------- a folder of several experiments

def mixed_folder(root: Path) -> None:
    """Records as `make tables` meets them in outputs/: a smoke run, a quick-start run (one
    seed each, each with its own data sizes) and a 3-seed paper sweep at 8x8 and 16x16 (K, the
    obstacle count and the planners' K following the size), a failed smoke job and an
    unreadable file."""
    smoke = config(**{"name": "smoke", "data.n_train": 200, "model.k": 10})
    quick = config(**{"name": "quickstart", "data.grid_size": 16, "data.n_train": 5000,
                      "model.k": 20, "trainer.max_epochs": 8})
    write_run(root, "smoke/a", 0, smoke, results(0, -0.2))
    write_run(root, "smoke/b", 1, smoke, rows=[], status="failed", error="ValueError: boom")
    write_run(root, "quickstart/a", 0, quick, results(0, -0.1))
    for size, (k, obstacles) in ((8, (10, 12)), (16, (20, 50))):
        cfg = config(**{"name": "paper", "data.grid_size": size, "data.max_obstacles": obstacles,
                        "data.n_train": 5000, "model.k": k, "trainer.max_epochs": 30})
        cfg["planner"] = {p: {"net": {"k": k, "l_h": 150}} for p in ("vin", "hjvin")}
        for seed in (0, 1, 2):
            write_run(root, f"paper/{size}/{seed}", seed, cfg, results(seed, -0.01 * size))
    (root / "junk").mkdir()
    (root / "junk" / "metrics.json").write_text("{")


def test_a_mixed_folder_gives_tables_grouped_by_experiment(tmp_path, capsys):
    mixed_folder(tmp_path / "outputs")
    df, problems = tables.load_runs([tmp_path / "outputs"])
    built_tables = tables.build_tables(df, problems)
    assert {name.partition("/")[0] for name in built_tables} == {
        "paper", "quickstart", "smoke", tables.NOTES}
    # short labels: what varies within the paper sweep, nothing from the other experiments
    assert set(df.loc[df["experiment"] == "paper", "label"]) == {
        "data.grid_size=8, data.max_obstacles=12, model.k=10",
        "data.grid_size=16, data.max_obstacles=50, model.k=20"}
    cells = [*df["label"], *(c for t in built_tables.values() if "Group" in t.shown
                             for c in t.shown["Group"])]
    assert max(len(c) for c in cells) <= 120
    # a sweep only within one experiment: the paper runs' grid sizes, never smoke's or quickstart's
    sweeps_ = [name for name in built_tables if "/sweep_" in name]
    assert sweeps_ == ["paper/sweep_grid_size"]
    sweep = built_tables["paper/sweep_grid_size"].numbers
    assert set(sweep["data.grid_size"]) == {8, 16} and set(sweep["n"]) == {3}
    for experiment in ("smoke", "quickstart"):
        table = built_tables[f"{experiment}/table_4_1"]
        assert "Group" not in table.shown and set(table.numbers["n"]) == {1}
    # notes go with their experiment; a file of no experiment's on a page of its own
    smoke_notes = built_tables["smoke/table_4_1"].notes
    assert any(n.startswith("failed:") for n in smoke_notes)
    assert not any(n.startswith("failed:") for n in built_tables["paper/table_4_1"].notes)
    assert {n for t in built_tables.values() for n in t.notes if "missing seeds" in n} == {
        "missing seeds 1 in smoke"}  # its failed job's; no experiment expects another's seeds
    assert [n.split(":")[0] for n in built_tables[tables.NOTES].notes] == ["unreadable"]
    # the command: a folder per experiment, a heading per experiment
    assert tables.main([str(tmp_path / "outputs"), "--out", str(tmp_path / "t")]) == 0
    printed = capsys.readouterr().out
    assert printed.count("## Experiment ") == 3 and "## Experiment paper" in printed
    for experiment in ("paper", "quickstart", "smoke"):
        assert (tmp_path / "t" / experiment / "table_4_1.csv").is_file()
    assert (tmp_path / "t" / "paper" / "sweep_grid_size.md").is_file()
    assert (tmp_path / "t" / "notes.md").is_file() and not (tmp_path / "t" / "notes.csv").exists()
    assert not (tmp_path / "t" / "table_4_1.md").exists()


def test_a_declared_sweep_is_tabulated_beside_other_keys_and_an_undeclared_one_is_not(tmp_path):
    # +experiment=sweep_k under another name, with a second key varying: still a K sweep; the
    # same runs under a name no spec declares are not clearly a sweep: Tables 4.1/4.2 alone
    for name, preset in (("mine", "sweep_k"), ("adhoc", "case1")):
        for k, maps in ((10, 100), (20, 100), (20, 64)):
            run = write_run(tmp_path / name, f"{k}_{maps}", 0,
                            config(**{"name": name, "model.k": k, "data.n_train": maps}))
            record = json.loads((run / "metrics.json").read_text())
            record["overrides"] = [f"+experiment={preset}", f"model.k={k}"]
            (run / "metrics.json").write_text(json.dumps(record))
    built_tables = built(tmp_path)
    assert "mine/sweep_k" in built_tables
    assert not any(n.startswith("adhoc/sweep") for n in built_tables)
    assert set(built_tables["mine/sweep_k"].shown["Group"]) == {"data.n_train=100",
                                                                "data.n_train=64"}


def test_a_long_label_leaves_out_the_keys_the_others_fix_then_is_cut():
    from hjvin.reporting.collect import LABEL_WIDTH, label, label_keys

    # K, the obstacle count and a long reward follow the size: left out where all is too long
    configs = [{"data.grid_size": g, "model.k": k, "data.max_obstacles": o,
                "model.cell_reward": json.dumps([-10.0 * g, 1.0, -0.5] * 4), "model.lam": lam}
               for g, k, o in ((8, 10, 12), (16, 20, 50)) for lam in (0.9, 0.99)]
    assert label_keys(configs) == ["data.grid_size", "data.max_obstacles", "model.k", "model.lam"]
    assert label_keys(configs[:2]) == ["model.lam"]  # one size: only lam varies

    values = {f"model.some_long_option_{i}": f"value_{i}" * 3 for i in range(12)}
    cut = label(values, list(values), "0123456789ab")
    assert len(cut) <= LABEL_WIDTH and cut.endswith("11 more (group 0123456789ab)")
    assert label({"model.k": 10}, ["model.k"], "g") == "model.k=10"
    assert label({}, [], "g", "paper") == "paper"


def test_an_early_stopped_run_is_not_a_repeat_of_a_full_one(tmp_path):
    """Callbacks count as config (early stopping changes what is trained); where a checkpoint
    callback writes does not."""
    checkpoint = {"best_checkpoint": {"_target_": "lightning.pytorch.callbacks.ModelCheckpoint",
                                      "dirpath": "/a", "monitor": "val/acc"}}
    full = {**config(), "callbacks": checkpoint}
    write_run(tmp_path, "full", 0, full, finished="2024-01-01T00:00:00")
    moved = {**config(), "callbacks": {"best_checkpoint": {**checkpoint["best_checkpoint"],
                                                           "dirpath": "/b"}}}
    write_run(tmp_path, "moved", 1, moved)
    stopped = {**config(), "callbacks": {**checkpoint, "early_stopping": {
        "_target_": "lightning.pytorch.callbacks.EarlyStopping", "patience": 5}}}
    write_run(tmp_path, "stopped", 0, stopped, results(0, 0.1), finished="2024-02-01T00:00:00")
    df, _ = tables.load_runs([tmp_path])
    groups = df.groupby("group")["seed"].apply(lambda s: sorted(set(s))).tolist()
    assert sorted(groups) == [[0], [0, 1]]  # full and moved repeat; the early-stopped run stands apart


def test_paper_ready_tables_say_their_unit_leave_out_empty_columns_and_align_numbers(tmp_path):
    write_run(tmp_path, "one", 0, config())
    table = built(tmp_path)["table_4_1"]
    assert "%" in table.title
    assert not [c for c in table.shown.columns if c.startswith(("Thesis", "Worst"))]  # one seed
    tex = table.latex()
    assert r"\caption{" in tex and r"\label{tab:table_4_1}" in tex and r"\toprule" in tex
    spec = re.search(r"\\begin\{tabular\}\{(\w+)\}", tex).group(1)
    assert spec[list(table.shown.columns).index("Model")] == "l"
    assert spec[list(table.shown.columns).index("Success rate")] == "r"
    write_run(tmp_path, "two", 1, config())
    assert "Worst success" in built(tmp_path)["table_4_1"].shown.columns
