"""What a sweep prints at its end (docs/configuration.md, "Sweeps"): one line per job and planner
with the override that sets the job apart and its headline numbers at the run's own setting
(test and detour success and violations, in %), a job that did not finish ok as its status, and
the command that tabulates the sweep."""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hjvin.metrics.schema import EVAL_SPLITS, EXPERT

SHOWN = (("success_rate", "success"), ("violation_rate", "violations"))


@dataclass(frozen=True)
class SweepJob:
    """One job of a sweep (``name``: its number): its folder, its overrides and its record ({}
    where it left none); ``status`` is the record's, or why there is none ("refused", "no
    metrics.json")."""

    name: str
    folder: Path
    overrides: list[str]
    status: str
    record: dict = field(default_factory=dict)


def override_key(word: str) -> str:
    return word.partition("=")[0].lstrip("+~")


def job_labels(jobs: Sequence[SweepJob]) -> list[str]:
    """Each job's overrides of the keys whose values differ between the jobs (a one-job sweep:
    all of its overrides)."""
    values = [{override_key(w): w for w in job.overrides} for job in jobs]
    keys = list(dict.fromkeys(k for v in values for k in v))
    varying = [k for k in keys if len({v.get(k) for v in values}) > 1] if len(jobs) > 1 else keys
    return [" ".join(v[k].lstrip("+~") for k in varying if k in v) or "-" for v in values]


def own_rows(record: dict) -> list[dict]:
    """The record's planner rows at the run's own grid size and slip, the first of each planner
    and split (an eval.plan_sizes row at the same size but another K comes after it)."""
    config = record.get("config") if isinstance(record.get("config"), dict) else {}
    size = (config.get("data") or {}).get("grid_size")
    slip = (config.get("eval") or {}).get("slip") or 0.0
    planners = record.get("planners") if isinstance(record.get("planners"), dict) else {}
    rows, seen = [], set()
    for row in record.get("results") if isinstance(record.get("results"), list) else ():
        if not isinstance(row, dict) or row.get("model") in (EXPERT, None):
            continue
        if row.get("model") not in planners or (row.get("slip") or 0.0) != slip:
            continue
        if row.get("grid_size") not in (size, None) or (row["model"], row.get("split")) in seen:
            continue
        seen.add((row["model"], row.get("split")))
        rows.append(row)
    return rows


def percent(value) -> str:
    return f"{100 * value:.2f}" if isinstance(value, int | float) else ""


def summary(sweep: Path, jobs: Sequence[SweepJob]) -> str:
    """The sweep's table and the command to run next (:mod:`hjvin.tables` on its records)."""
    splits = [s for s in EVAL_SPLITS
              if any(r.get("split") == s for job in jobs for r in own_rows(job.record))]
    header = ["job", "override", "planner",
              *(f"{s} {short}" for s in splits for _, short in SHOWN)]
    lines = []
    for job, label in zip(jobs, job_labels(jobs), strict=True):
        rows = own_rows(job.record) if job.status == "ok" else []
        if not rows:
            error = job.record.get("error") if isinstance(job.record.get("error"), str) else ""
            said = f"{job.status}: {error}" if error else job.status
            lines.append([job.name, label, " ".join(said.split())[:100]])
            continue
        names = job.record.get("planners") or {}
        for model in dict.fromkeys(r["model"] for r in rows):
            cell = {r.get("split"): r for r in rows if r["model"] == model}
            lines.append([job.name, label, str(names.get(model) or model),
                          *(percent((cell.get(s) or {}).get(m)) for s in splits for m, _ in SHOWN)])
    widths = [max(len(line[i]) for line in [header, *lines]  # a status line's text runs on
                  if len(line) == len(header) or i < len(line) - 1) for i in range(len(header))]
    numbers = range(3, len(header))

    def show(line: list[str]) -> str:
        cells = [f"{c:>{widths[i]}}" if i in numbers else f"{c:<{widths[i]}}"
                 if i < len(line) - 1 else c for i, c in enumerate(line)]
        return "  ".join(cells).rstrip()

    ok = sum(job.status == "ok" for job in jobs)
    inside = all(job.folder.resolve().parent == Path(sweep).resolve() for job in jobs)
    # make expands $ in a command-line variable, so a folder's $ is written $$ for it
    then = (shlex.join(["make", "tables", "OUT=" + str(sweep).replace("$", "$$")]) if inside else
            shlex.join(["python", "-m", "hjvin.tables", *(str(j.folder) for j in jobs)]))
    return "\n".join([f"sweep {sweep}: {len(jobs)} jobs, {ok} ok", show(header),
                      *(show(line) for line in lines), f"next: {then}"])
