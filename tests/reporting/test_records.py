"""hjvin.reporting.collect on hand-made records: bad fields become notes, rows outside the metric schema
are dropped, and a Hydra multirun's missing jobs are listed by their overrides."""

from __future__ import annotations

import json

import pandas as pd
import pytest
import yaml
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser

# The fake-run helpers of test_tables (tests/ is on sys.path under pytest's default import mode).
from test_tables import built, config, results, write_run

from hjvin import tables
from hjvin.core import compat
from hjvin.metrics.schema import MARKS, PROVENANCE, RECORD_SCHEMA
from hjvin.reporting import collect


def notes_of(root, kind: str) -> list[str]:
    """The notes of one kind that table 4.1 lists."""
    return [n for n in built(root)["table_4_1"].notes if n.startswith(kind + ":")]


def test_string_seed_is_a_note_not_a_crash(tmp_path, capsys):
    write_run(tmp_path, "good", 0, config())
    write_run(tmp_path, "bad", "abc", config(), rows=[], status="failed", error="boom")
    assert tables.main([str(tmp_path), "--out", str(tmp_path / "t")]) == 0
    rejected = notes_of(tmp_path, "rejected")
    assert len(rejected) == 1
    assert "bad/metrics.json" in rejected[0] and "seed 'abc' is not an integer" in rejected[0]
    assert list(built(tmp_path)["table_4_1"].shown["n"]) == [1, 1, 1]
    assert "rejected:" in (tmp_path / "t" / "table_4_1.md").read_text()
    assert "rejected:" in capsys.readouterr().out


def _bad_row(**changes) -> list[dict]:
    """results(1) with its first row (vin/test) changed."""
    rows = results(1)
    rows[0] = {**rows[0], **changes}
    return rows


@pytest.mark.parametrize("field, value, reason", [
    ("seed", 1.5, "seed 1.5 is not an integer"),
    ("seed", True, "seed True is not an integer"),
    ("status", "done", "status 'done' is not ok or failed"),
    ("finished", 5, "'finished' 5 is not a string"),
    ("results", [1, 2], "'results' is not a list of objects"),
    ("results", _bad_row(accuracy="0.9"), "results[0].accuracy '0.9' is not a number"),
    ("results", _bad_row(success_rate=True), "results[0].success_rate True is not a number"),
    ("results", _bad_row(model=["vin"]), "results[0].model ['vin'] is not a string"),
])
def test_wrong_types_reject_the_record(tmp_path, field, value, reason):
    write_run(tmp_path, "good", 0, config())
    bad = write_run(tmp_path, "bad", 1, config())
    record = json.loads((bad / "metrics.json").read_text())
    (bad / "metrics.json").write_text(json.dumps({**record, field: value}))
    df, problems = tables.load_runs([tmp_path])
    assert [p.note() for p in problems] == [f"rejected: {bad / 'metrics.json'}: {reason}"]
    assert set(df["run_dir"]) == {str(tmp_path / "good")}
    assert list(tables.build_tables(df, problems)["table_4_1"].shown["n"]) == [1, 1, 1]


@pytest.mark.parametrize("metric, value, want", [
    ("accuracy", 57.0, "a rate in [0, 1]"),
    ("violation_rate", -0.1, "a rate in [0, 1]"),
    ("success_rate", float("nan"), "a rate in [0, 1]"),
    ("path_ratio", float("inf"), "a finite number"),
    ("n_trajectories", -1, "a non-negative integer"),
    ("n_trajectories", 2.5, "a non-negative integer"),
])
def test_row_outside_the_schema_is_dropped(tmp_path, metric, value, want):
    write_run(tmp_path, "good", 0, config())
    bad = write_run(tmp_path, "bad", 1, config(), rows=_bad_row(**{metric: value}))
    df, problems = tables.load_runs([tmp_path])
    assert [p.note() for p in problems] == [
        f"dropped: {bad / 'metrics.json'}: vin/test: {metric}={value!r} is not {want}"]
    vin = df[(df["run_dir"] == str(bad)) & (df["model"] == "vin")]
    assert list(vin["split"]) == ["detour"]  # only the bad row went; the run's others stay


def test_nulls_and_a_second_row(tmp_path):
    rows = results(0)
    rows[0] = {**rows[0], "path_ratio": None, "n_trajectories": None}  # not measured: fine
    bad = write_run(tmp_path, "run", 0, config(), rows=[*rows, {**rows[0], "accuracy": 0.1}])
    df, problems = tables.load_runs([tmp_path])
    assert [p.note() for p in problems] == [
        f"dropped: {bad / 'metrics.json'}: vin/test: a second row for this model and split"]
    assert df.query("model == 'vin' and split == 'test'")["accuracy"].tolist() == [
        rows[0]["accuracy"]]


# ------------------------------------------------------------------------------ multiruns

def write_sweep(root, params: dict, task: list[str], sweeper: str | None = None):
    """A multirun folder with just its multirun.yaml."""
    root.mkdir(parents=True)
    hydra = {"sweeper": {"params": params}, "overrides": {"task": task, "hydra": []}}
    if sweeper:
        hydra["sweeper"]["_target_"] = sweeper
    (root / "multirun.yaml").write_text(yaml.safe_dump({"hydra": hydra, "seed": 0}, sort_keys=False))
    return root


def add_job(sweep, num: int, overrides: list[str], seed: int | None = None, **run) -> None:
    """Job folder `num` with its .hydra/overrides.yaml and, given a seed, a metrics.json."""
    if seed is None:
        (sweep / str(num)).mkdir()
    else:
        write_run(sweep, str(num), seed, config(**{"model.k": 10}), **run)
    (sweep / str(num) / ".hydra").mkdir()
    (sweep / str(num) / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))


TASK = ["+experiment=paper", "planner=[vin,hjvin]", "model.k=10"]


def test_missing_jobs_are_listed_by_their_overrides(tmp_path):
    sweep = write_sweep(tmp_path / "multirun", {"seed": "0,1,2,3"}, TASK)
    jobs = [[f"seed={s}", *TASK] for s in range(4)]
    add_job(sweep, 0, jobs[0], seed=0)
    add_job(sweep, 1, jobs[1])  # killed before it wrote metrics.json
    add_job(sweep, 2, jobs[2], seed=2, status="failed", error="RuntimeError: boom", rows=[])
    # job 3 was never launched
    missing = notes_of(tmp_path, "missing")
    assert missing == [f"missing: {sweep / '1'} ({' '.join(jobs[1])}): no metrics.json",
                       f"missing: {sweep / '2'} ({' '.join(jobs[2])}): run failed",
                       f"missing: {sweep} ({' '.join(jobs[3])}): no job folder (not launched)"]
    assert any(n.startswith("failed:") for n in notes_of(tmp_path, "failed"))
    assert list(built(tmp_path)["table_4_1"].shown["n"]) == [1, 1, 1]


def test_a_job_refused_in_a_folder_of_another_config_is_said_to_be_refused(tmp_path):
    """The probe's N4: a second sweep into the same folder with another config; its job 0 was
    refused (folder 0 holds the first sweep's run), and the tables called it "not launched"."""
    sweep = write_sweep(tmp_path / "multirun", {"seed": "0"}, [*TASK[:2], "model.k=5"])
    add_job(sweep, 0, ["seed=0", *TASK], seed=0)  # the first sweep's job, at model.k=10
    missing = notes_of(tmp_path, "missing")
    assert missing == [f"missing: {sweep} (seed=0 {' '.join(TASK[:2])} model.k=5): its job folder "
                       f"{sweep / '0'} holds another config's run (the job was refused there)"]


def test_unreadable_multirun_yaml_is_a_note(tmp_path):
    sweep = tmp_path / "multirun"
    sweep.mkdir()
    (sweep / "multirun.yaml").write_text("hydra: [unclosed")
    add_job(sweep, 0, ["seed=0"], seed=0)
    add_job(sweep, 1, ["seed=1"])
    notes = built(tmp_path)["table_4_1"].notes
    assert [n for n in notes if n.startswith("missing:")] == [
        f"missing: {sweep / '1'} (seed=1): no metrics.json"]
    assert any(n.startswith(f"unreadable: {sweep / 'multirun.yaml'}: cannot list") for n in notes)


@pytest.mark.parametrize("params, task", [
    ({"seed": "0,1,2"}, TASK),
    ({"seed": "0,1,2"}, ["seed=0", "model.k=10,20", "planner=[vin,gppn]"]),  # seed=0 wins
    ({"seed": "range(0,3)", "model.lam": "0.5,0.9"}, ["+experiment=sweep_lam", "x='a,b'"]),
    ({}, ["model.k=10,20", "data.grid_size=8,16"]),
    (None, []),
])
def test_sweep_jobs_match_hydras_basic_sweeper(tmp_path, params, task):
    sweep = write_sweep(tmp_path / "multirun", params, task)
    lines = [f"{k}={v}" for k, v in (params or {}).items()] + task
    hydra = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(lines), None)
    assert collect.sweep_jobs(sweep / "multirun.yaml") == hydra[0]


def test_other_sweepers_are_not_expanded(tmp_path):
    sweep = write_sweep(tmp_path / "multirun", {"seed": "0,1"}, [],
                        sweeper="hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper")
    assert collect.sweep_jobs(sweep / "multirun.yaml") is None


def test_records_without_later_keys_read_as_their_defaults():
    old = {"model": {"k": 20}, "planner": {"hjvin": {"net": {"margin": "calibrated"}}}}
    record = collect.migrate({"results": []}, old)
    assert record["schema"] == RECORD_SCHEMA and old == {  # the caller's config is not changed
        "model": {"k": 20}, "planner": {"hjvin": {"net": {"margin": "calibrated"}}}}
    flat = collect.flatten(record["config"])
    assert {k: flat[k] for k in compat.V1_CONFIG_KEYS} == compat.V1_CONFIG_KEYS
    assert {k: v for k, v in flat.items() if k.startswith("planner.")} == {
        "planner.hjvin.net.margin": "calibrated", "planner.hjvin.net.margin_reward": "full",
        "planner.hjvin.net.backup_slip": 0.1, "planner.hjvin.net.shield": "none",
        "planner.hjvin.net.corner_cutting": True}  # corner_cutting: the run's data.*
    random = collect.migrate({}, {"data": {"tie_break": "random"}})["config"]
    assert random["data"]["tie_break"] == "random"  # a recorded value stays
    assert "planner" not in collect.migrate({}, {"model": {"k": 20}})["config"]
    maze = collect.migrate({}, {**old, "data": {"corner_cutting": False}})["config"]
    assert maze["planner"]["hjvin"]["net"]["corner_cutting"] is False
    current = {"schema": RECORD_SCHEMA, "results": [{"model": "vin", "split": "test"}]}
    # nothing to do but the keys added since the schema (model.h_kernel: the public VIN's 3x3)
    assert collect.migrate(current, old) == {
        **current, "config": {**old, "model": {"k": 20, "h_kernel": 3}}}


def test_every_old_default_names_a_key_of_todays_config():
    """compat's tables name keys that exist now (a misspelt one would fill nothing), and a lock
    from before each training key reads as the value the default run would lock now, where that
    default did not change (model.fc_init: the identity head is a later default)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import hjvin.config  # noqa: F401  (resolvers)
    from hjvin.reporting.run_record import training_config
    from tests.test_train import CONF

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config")
    flat = collect.flatten(OmegaConf.to_container(cfg, resolve=True))
    assert set(compat.ADDED) <= set(flat), set(compat.ADDED) - set(flat)
    nets = {k.split(".")[1] for k in flat if k.startswith("planner.")}
    assert set(compat.V1_NET_KEYS) <= nets | {"rhjvin", "ehjvin"}  # those two: their presets
    locked_now = training_config(cfg)
    old = compat.locked_before(locked_now)
    assert set(old) <= set(locked_now) and "data.moves" in old and "trainer._target_" in old
    same = {k for k in old if k not in ("model.fc_init", "planner.vin.net.fc_init")}
    assert {k: old[k] for k in same} == {k: locked_now[k] for k in same}

def test_old_rows_gain_their_setting_and_what_produced_them():
    cfg = {"name": "case1", "data": {"grid_size": 8, "seed": 0}, "model": {"k": 10},
           "planner": {"gppn": {"net": {"k": 30}}}}
    rows = [{"model": m, "split": "test"} for m in ("vin", "gppn", "vin+shield", "expert")]
    record = collect.migrate({"planners": {"vin": "vin", "gppn": "GPPN"}, "results": rows}, cfg)
    assert record["planners"] == {"vin": "VIN", "gppn": "GPPN"}  # a source under its key
    got = [{k: r[k] for k in ("display", "grid_size", "k", "slip", "world", "experiment")}
           for r in record["results"]]
    assert got == [{"display": d, "grid_size": 8, "k": k, "slip": 0.0, "world": "obstacles",
                    "experiment": "case1"} for d, k in (("VIN", 10), ("GPPN", 30),
                                                        ("vin+shield", 10), ("Expert", 10))]
    assert len({r["data_hash"] for r in record["results"]}) == 1
    bare = collect.migrate({"results": rows[:1]}, cfg)  # no planners recorded: the thesis' two
    assert bare["planners"] == {"vin": "VIN", "hjvin": "HJ-VIN", "expert": "Expert"}
    assert bare["results"][0]["display"] == "VIN"


@pytest.mark.parametrize("field, value, reason", [
    ("schema", RECORD_SCHEMA + 1, f"schema {RECORD_SCHEMA + 1} is not a version up to "
                                  f"{RECORD_SCHEMA} (a newer hjvin wrote it?)"),
    ("results", _bad_row(display=3), "results[0].display 3 is not a string"),
    ("planners", ["vin"], "'planners' is not an object"),
])
def test_a_bad_schema_or_provenance_field_rejects_the_record(tmp_path, field, value, reason):
    bad = write_run(tmp_path, "bad", 1, config())
    record = json.loads((bad / "metrics.json").read_text())
    (bad / "metrics.json").write_text(json.dumps({**record, field: value}))
    _, problems = tables.load_runs([tmp_path])
    assert [p.note() for p in problems] == [f"rejected: {bad / 'metrics.json'}: {reason}"]


# ------------------------------------------------------------------------------ schema versions

def _run_config(seed: int) -> dict:
    """A run's config as today's presets resolve it, with every key V1_CONFIG_KEYS names."""
    cfg = config(**{"seed": seed, "data.seed": seed, "data.corner_cutting": True,
                    **compat.V1_CONFIG_KEYS})
    hjvin = {"k": 10, **compat.V1_NET_KEYS["hjvin"], "corner_cutting": True}
    cfg["planner"] = {"vin": {"display": "VIN", "net": {"k": 10, **compat.V1_NET_KEYS["vin"]}},
                      "hjvin": {"display": "HJ-VIN", "net": hjvin}}
    return cfg


def write_new_record(folder, seed: int) -> dict:
    """A run's metrics.json as RunRecord writes it now, its rows as evaluate_planners gives them."""
    from omegaconf import OmegaConf

    from hjvin.reporting.run_record import RunRecord

    folder.mkdir(parents=True)
    record = RunRecord(OmegaConf.create(_run_config(seed)), folder / "metrics.json")
    record.planners = {"vin": "VIN", "hjvin": "HJ-VIN"}
    for row in results(seed):
        record.add({**row, "grid_size": 8, "k": 10, "slip": 0.0, "slip_samples": 1})
    record.finish()
    return json.loads((folder / "metrics.json").read_text())


def as_older(record: dict, ancient: bool = False) -> dict:
    """The same run's record as hjvin wrote it before "schema": rows without PROVENANCE;
    `ancient`: also before rows carried their setting, records their planners and configs the
    keys V1_CONFIG_KEYS names."""
    old = {k: v for k, v in record.items() if k != "schema"}
    old["results"] = [{k: v for k, v in r.items() if k not in (*PROVENANCE, *MARKS)}
                      for r in record["results"]]
    if ancient:
        old["planners"] = {}
        old["results"] = [{k: v for k, v in r.items() if k not in ("grid_size", "k", "slip")}
                          for r in old["results"]]
        cfg = json.loads(json.dumps(record["config"]))
        for key in compat.V1_CONFIG_KEYS:
            section, leaf = key.split(".")
            del cfg[section][leaf]
        for arg in ("margin_reward", "backup_slip", "shield", "corner_cutting"):
            del cfg["planner"]["hjvin"]["net"][arg]
        old["config"] = cfg
    return old


def as_schema_2(record: dict) -> dict:
    """The same run's record as hjvin wrote it in schema 2: rows without their MARKS."""
    return {**record, "schema": 2,
            "results": [{k: v for k, v in r.items() if k not in MARKS} for r in record["results"]]}


def assert_same_tables(root, want: dict) -> None:
    got = built(root)
    assert set(got) == set(want)
    for name, table in got.items():
        pd.testing.assert_frame_equal(table.shown, want[name].shown)
        pd.testing.assert_frame_equal(table.numbers, want[name].numbers)
        assert table.notes == want[name].notes


def test_a_new_record_says_what_produced_each_row(tmp_path):
    record = write_new_record(tmp_path / "new", 0)
    assert record["schema"] == RECORD_SCHEMA and record["experiment"] == "case1"
    rows = {(r["model"], r["split"]): r for r in record["results"]}
    assert {r["display"] for r in rows.values()} == {"VIN", "HJ-VIN", "Expert"}
    vin = rows["vin", "test"]
    assert list(vin)[:12] == ["model", "split", "grid_size", "k", "display", "world", "data_hash",
                              "experiment", "native", "own_slip", "filter", "accuracy"]
    assert (vin["grid_size"], vin["k"], vin["world"], vin["slip"]) == (8, 10, "obstacles", 0.0)
    assert (vin["native"], vin["own_slip"], vin["filter"]) == (True, True, None)
    assert len({r["data_hash"] for r in rows.values()}) == 1
    other_seed = write_new_record(tmp_path / "other", 1)
    assert other_seed["results"][0]["data_hash"] != vin["data_hash"]  # data.seed differs


def test_an_old_record_and_a_new_one_of_the_same_run_give_the_same_tables(tmp_path):
    for seed in (0, 1):
        new = write_new_record(tmp_path / "new" / str(seed), seed)
        for kind, older in (("old", as_older(new)), ("ancient", as_older(new, True)),
                            ("v2", as_schema_2(new))):
            (tmp_path / kind / str(seed)).mkdir(parents=True)
            (tmp_path / kind / str(seed) / "metrics.json").write_text(json.dumps(older))
    want = built(tmp_path / "new")
    assert set(want) == {"table_4_1", "table_4_2", "per_seed"}
    assert set(want["table_4_1"].numbers["n"]) == {2}
    assert_same_tables(tmp_path / "old", want)
    assert_same_tables(tmp_path / "ancient", want)
    assert_same_tables(tmp_path / "v2", want)
    # and side by side they are one configuration: seed 0 new, seed 1 ancient, averaged together
    (tmp_path / "both").mkdir()
    for kind, seed in (("new", 0), ("ancient", 1)):
        (tmp_path / kind / str(seed)).rename(tmp_path / "both" / f"{kind}{seed}")
    assert_same_tables(tmp_path / "both", want)


def test_the_marks_of_a_row_by_hand():
    """What a row ran under (MARKS), stated by hand for a run at 8x8, K = 10, slip 0, with
    eval.shield=margin and an HJ-VIN whose own filter is risk."""
    from hjvin.reporting.provenance import marks

    config = {"data": {"grid_size": 8}, "model": {"k": 10},
              "eval": {"slip": 0.0, "shield": "margin"},
              "planner": {"vin": {"net": {"k": 10}}, "hjvin": {"net": {"k": 10, "shield": "risk"}},
                          "gppn": {"net": {"k": 30}}}}
    want = {  # model, grid size, K, slip -> native, own_slip, filter
        ("vin", 8, 10, 0.0): (True, True, None),
        ("vin+shield", 8, 10, 0.0): (True, True, "margin"),
        ("hjvin", 8, 10, 0.0): (True, True, "risk"),
        ("hjvin@init", 8, 10, 0.0): (True, True, "risk"),
        ("vin@init+shield", 8, 10, 0.0): (True, True, "margin"),
        ("vin", 16, 20, 0.0): (False, True, None),  # eval.plan_sizes
        ("vin", 8, 10, 0.1): (True, False, None),  # eval.slips
        ("gppn", 8, 30, 0.0): (True, True, None),  # its own K, not model.k
        ("gppn", 8, 10, 0.0): (False, True, None),
        ("expert", 8, None, 0.0): (True, True, None),  # the reference rows beside planners of
    }                                                   # different K: at any
    for (model, size, k, slip), (native, own, kind) in want.items():
        got = marks({"model": model, "grid_size": size, "k": k, "slip": slip}, config)
        assert (got["native"], got["own_slip"], got["filter"]) == (native, own, kind), model
    no_filter = {**config, "eval": {"slip": 0.0, "shield": None},
                 "planner": {"hjvin": {"net": {"k": 10, "shield": "none"}}}}
    assert marks({"model": "hjvin", "grid_size": 8, "k": 10}, no_filter)["filter"] is None


def test_a_current_record_is_read_by_its_marks_not_its_config(tmp_path):
    """A schema-3 row says it is not at its run's own setting: the tables believe the row (they
    no longer re-derive it from the config), and leave it out of the seed means."""
    new = write_new_record(tmp_path / "new" / "0", 0)
    want = built(tmp_path / "new")
    marked = {**new, "results": [{**r, "native": False} if r["model"] == "vin" else r
                                 for r in new["results"]]}
    (tmp_path / "new" / "0" / "metrics.json").write_text(json.dumps(marked))
    got = built(tmp_path / "new")
    assert "vin" in set(want["table_4_1"].numbers["model"])
    assert "vin" not in set(got["table_4_1"].numbers["model"])
    bad = {**new, "results": [{**r, "native": "yes"} for r in new["results"]]}
    (tmp_path / "new" / "0" / "metrics.json").write_text(json.dumps(bad))
    _, problems = tables.load_runs([tmp_path / "new"])
    assert any(p.kind == "rejected" and "native" in p.reason and "true or false" in p.reason
               for p in problems)
