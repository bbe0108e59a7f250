"""The per-seed table (docs/results/safety.md): one row per run of an experiment, success /
violations of every planner on every split, with the mean and the worst seed under them, and
the stage-2 transfer read from each run's TensorBoard events: its VIN's best validation
accuracy (the checkpoint stage 2 starts from) and HJ-VIN's validation accuracy after stage 2's
first epoch, and at its lowest epoch, minus that.

A claim over seeds is only as good as its worst seed: this is the table that shows it, and the
seeds on which HJ-VIN's success falls below its own VIN's are listed under it.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from hjvin.metrics.schema import REFERENCES

SOURCE, TARGET = "vin", "hjvin"  # the transfer columns: stage 1's planner and stage 2's


def val_accuracy(run_dir: str | Path, planner: str) -> list[float]:
    """A planner's validation accuracy per epoch, in order, from its TensorBoard events under
    ``run_dir/tb/<planner>`` ([] when there are none, or tensorboard is not installed)."""
    files = sorted((Path(run_dir) / "tb" / planner).glob("events.out.tfevents.*"))
    if not files:
        return []
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    except ImportError:  # the tables need pandas only; without tensorboard the columns stay empty
        return []
    values: list[tuple[int, float]] = []
    for f in files:  # a resumed run writes a second events file
        events = EventAccumulator(str(f), size_guidance={"scalars": 0})
        events.Reload()
        if "val/acc" in events.Tags().get("scalars", []):
            values += [(e.step, e.value) for e in events.Scalars("val/acc")]
    by_step = dict(sorted(values))  # a resume repeats no step; if it did, the later one counts
    return list(by_step.values())


def transfer_gap(run_dir: str | Path) -> dict[str, float]:
    """``vin_val_acc``: the VIN's best validation accuracy; ``gap_epoch1`` and ``gap_lowest``:
    HJ-VIN's after stage 2's first epoch and at its lowest, minus that (fractions)."""
    vin, hjvin = val_accuracy(run_dir, SOURCE), val_accuracy(run_dir, TARGET)
    if not vin or not hjvin:
        return {}
    best = max(vin)
    return {"vin_val_acc": best, "gap_epoch1": hjvin[0] - best, "gap_lowest": min(hjvin) - best}


def _pair(success: float, violations: float) -> str:
    return f"{100 * success:.2f} / {100 * violations:.2f}"


def per_seed(rows: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame, list[str]]:
    """(shown, numbers, notes) from one experiment's ok result rows at their own size, K and
    slip (the references, expert and oracles, left out). ``numbers`` has a row per run with
    plain columns ``<model>/<split>/<metric>``; ``shown`` formats them as "success /
    violations" in %, adds the mean and the worst seed (lowest success, highest violations,
    each on its own), and the transfer columns where the run has both planners' events."""
    rows = rows[~rows["model"].isin(list(REFERENCES))]
    rows = rows.sort_values(["_split", "_model"], kind="stable") if "_model" in rows else rows
    columns = list(dict.fromkeys(zip(rows["display"], rows["model"], rows["split"], strict=True)))
    records = []
    for run_dir, run in rows.groupby("run_dir", sort=False):
        record = {"seed": int(run["seed"].iloc[0]), "run_dir": run_dir}
        for _, row in run.iterrows():
            for metric in ("success_rate", "violation_rate"):
                record[f"{row['model']}/{row['split']}/{metric}"] = row[metric]
        record |= transfer_gap(run_dir)
        records.append(record)
    numbers = pd.DataFrame(records).sort_values("seed", kind="stable").reset_index(drop=True)
    if numbers.empty:
        return pd.DataFrame(), numbers, []
    gaps = [c for c in ("vin_val_acc", "gap_epoch1", "gap_lowest") if c in numbers]

    def line(name: str, pick) -> dict[str, str]:
        cells = {"Seed": name}
        for display, model, split in columns:
            s, v = f"{model}/{split}/success_rate", f"{model}/{split}/violation_rate"
            cells[f"{display} {split}"] = ("" if s not in numbers else
                                           _pair(pick(numbers[s], "min"), pick(numbers[v], "max")))
        if gaps:
            cells["VIN val acc"] = f"{100 * pick(numbers['vin_val_acc'], 'min'):.2f}"
            cells["HJ-VIN - VIN after epoch 1 / lowest"] = (
                f"{100 * pick(numbers['gap_epoch1'], 'min'):+.2f} / "
                f"{100 * pick(numbers['gap_lowest'], 'min'):+.2f}")
        return cells

    shown = []
    for i in range(len(numbers)):
        shown.append(line(str(numbers["seed"][i]), lambda col, _end, i=i: col[i]))
    shown.append(line("mean", lambda col, _end: col.mean()))
    shown.append(line("worst", lambda col, end: col.min() if end == "min" else col.max()))
    # the CSV names runs by seed: the same runs in another folder give the same table
    return pd.DataFrame(shown), numbers.drop(columns="run_dir"), below_vin(numbers)


def below_vin(numbers: pd.DataFrame) -> list[str]:
    """One note per split: the seeds where HJ-VIN's success is below its own VIN's, by how much."""
    notes = []
    for split in ("test", "detour"):
        hj, vin = f"{TARGET}/{split}/success_rate", f"{SOURCE}/{split}/success_rate"
        if hj not in numbers or vin not in numbers:
            continue
        below = numbers[numbers[hj] < numbers[vin]]
        where = ", ".join(f"seed {int(r['seed'])} ({100 * (r[vin] - r[hj]):.2f} points)"
                          for _, r in below.iterrows())
        notes.append(f"HJ-VIN's success below its VIN's on {split}: {where or 'none'}.")
    return notes
