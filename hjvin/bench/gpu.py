"""`python -m hjvin.bench.gpu OUT`: issue 22's GPU checks in one go, for a GPU machine lent for
minutes, with the CPU figures of the same commit, on the same machine, beside them.

Each check runs in a process of its own under a time limit; what it prints goes to
``OUT/gpu_<part>.log`` as it runs, and ``OUT/gpu_<part>.md`` is rewritten after every check (a
check cut off by its limit or by the machine going back leaves the others' numbers).
``--part steps`` runs 1-3 (about 3 minutes), ``--part 28`` and ``--part 64`` 1 and the seeds of
that size (about 3 and 6 minutes), so that each fits in one call of a lent machine (10 minutes
at most); ``--part all`` runs everything:

1. the machine: torch, CUDA and the GPU;
2. the VIN training step (``hjvin.bench.step_vi``): conv2d against our plain loop on the GPU, and
   conv2d, plain and compiled loop on one CPU thread;
3. the GPPN step against VIN's (``hjvin.bench.step_gppn``) at 15x15, l_h 32 (kernel 7) and 150
   (kernel 11, the paper's), on the GPU and on one CPU thread;
4. one case1 seed at 28x28 (K 36) and one at 64x64 (K 80), each on the GPU (``trainer=gpu``) and
   on one CPU thread, ``EPOCHS`` epochs a stage and 200 test maps (the full protocol is 30 + 30
   epochs: a seed takes about 60 such epochs and the evaluation); the table gives each
   planner's last epoch's seconds (the first compiles the CPU kernels).

The training runs write under ``--runs`` (default a temporary folder), not under OUT: a device
call brings back few files. ``--device cpu --quick`` runs every check small, on the CPU: how
this script is tried before a GPU's minutes are spent on it. docs/benchmarks.md ("On a GPU")
says how to call it on a lent machine.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

EPOCHS = 2
SEEDS = {"28": (28, 36), "64": (64, 80)}  # --part: (grid size, K)
QUICK_SEEDS = {"28": (8, 4), "64": (10, 4)}  # ... with --quick
PARTS = ("steps", *SEEDS, "all")
EPOCH_LINE = re.compile(r"\] - (?P<planner>\S+) epoch (?P<epoch>\d+)/\d+: .*\((?P<s>[\d.]+) s\)$")


@dataclass
class Check:
    name: str
    argv: list[str]
    limit_s: float
    output: str = ""
    status: str = "not run"
    wall_s: float = 0.0
    epochs: dict[str, list[float]] = field(default_factory=dict)


def epoch_seconds(log: str) -> dict[str, list[float]]:
    """Each planner's epoch times, in order, from the lines hjvin.train logs after an epoch
    (``... - VIN epoch 3/30: train/loss=... (26.6 s)``)."""
    times: dict[str, list[float]] = {}
    for line in log.splitlines():
        found = EPOCH_LINE.search(line.strip())
        if found:
            times.setdefault(found["planner"], []).append(float(found["s"]))
    return times


def checks(device: str, quick: bool, runs: Path, part: str = "all") -> list[Check]:
    """The checks of ``part`` in the order they run (``quick``: small sizes, for a try on the
    CPU)."""
    py = [sys.executable, "-m"]
    sizes = "8:4" if quick else "16:20,28:36,64:80"
    gppn = (["--l-h", "8", "--kernel", "3", "--k", "3", "--size", "8", "--rounds", "2"] if quick
            else ["--l-h", "32", "150", "--kernel", "7", "11", "--k", "20", "--size", "15",
                  "--rounds", "8"])
    out = [Check("machine", [sys.executable, "-c", MACHINE], 60)]
    if part in ("steps", "all"):
        out += steps(device, py, sizes, gppn)
    for name in SEEDS:
        if part in (name, "all"):
            out += seeds(device, py, runs, *(QUICK_SEEDS if quick else SEEDS)[name], quick)
    return out


def steps(device: str, py: list[str], sizes: str, gppn: list[str]) -> list[Check]:
    """The step benchmarks on ``device``, then on one CPU thread."""
    out = [Check(f"VI step, {device}", [*py, "hjvin.bench.step_vi", "--device", device,
                                        "--sizes", sizes], 120)]
    if device != "cpu":
        out.append(Check("VI step, cpu", [*py, "hjvin.bench.step_vi", "--sizes", sizes], 150))
    out.append(Check(f"GPPN step, {device}", [*py, "hjvin.bench.step_gppn", "--device", device,
                                              *gppn], 90))
    if device != "cpu":
        out.append(Check("GPPN step, cpu", [*py, "hjvin.bench.step_gppn", *gppn, "--rounds", "4",
                                            "--warmup", "1"], 120))
    return out


def seeds(device: str, py: list[str], runs: Path, size: int, k: int, quick: bool) -> list[Check]:
    """A case1 seed at ``size`` on ``device``, then on one CPU thread, EPOCHS epochs a stage."""
    small = ["data.n_train=200", "data.n_val=50", "data.n_test=50"] if quick else ["data.n_test=200"]
    return [Check(f"case1 {size}x{size}, {where}", [
        *py, "hjvin.train", "+experiment=case1", f"data.grid_size={size}", f"model.k={k}",
        *(["trainer=gpu"] if where != "cpu" else ["trainer.num_threads=1"]),
        f"trainer.max_epochs={EPOCHS}", "trainer.enable_progress_bar=false",
        f"paths.output_dir={runs}", f"name=gpu_check_{where}", *small], 150 if size < 64 else 330)
        for where in dict.fromkeys([device, "cpu"])]


MACHINE = """
import platform, torch
print("python", platform.python_version(), "torch", torch.__version__, "cuda", torch.version.cuda)
if torch.cuda.is_available():
    p = torch.cuda.get_device_properties(0)
    print(torch.cuda.get_device_name(0), f"{p.total_memory / 2**30:.0f} GiB,",
          p.multi_processor_count, "multiprocessors")
print("cpu cores", __import__("os").cpu_count())
"""


def run(check: Check, log) -> None:
    """Runs one check under its limit, its output into ``log`` and ``check``."""
    log.write(f"\n===== {check.name}: {' '.join(check.argv[1:])}\n")
    log.flush()
    start = time.perf_counter()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    try:
        done = subprocess.run(check.argv, capture_output=True, text=True, timeout=check.limit_s,
                              env=env)
        check.output, check.status = done.stdout + done.stderr, (
            "ok" if done.returncode == 0 else f"exit {done.returncode}")
    except subprocess.TimeoutExpired as err:
        check.output = "".join(s.decode() if isinstance(s, bytes) else s or ""
                               for s in (err.stdout, err.stderr))
        check.status = f"cut at {check.limit_s:g} s"
    check.wall_s = time.perf_counter() - start
    check.epochs = epoch_seconds(check.output)
    log.write(check.output + f"===== {check.name}: {check.status}, {check.wall_s:.1f} s\n")
    log.flush()


def summary(done: list[Check], commit: str) -> str:
    """The Markdown page of what ran: each check's status and time, each planner's last epoch
    in the training runs, and each benchmark's own table."""
    lines = [f"# GPU checks at {commit}", "", "| check | status | wall s | last epoch s |",
             "|---|---|---|---|"]
    for c in done:
        epochs = ", ".join(f"{p} {t[-1]:.1f}" for p, t in c.epochs.items())
        lines.append(f"| {c.name} | {c.status} | {c.wall_s:.1f} | {epochs} |")
    for c in done:
        if not c.epochs:
            lines += ["", f"## {c.name}", "", "```", c.output.strip()[-4000:], "```"]
    return "\n".join(lines) + "\n"


def commit_of() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "an unknown commit"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hjvin.bench.gpu", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="folder for gpu_<part>.md and gpu_<part>.log")
    parser.add_argument("--part", choices=PARTS, default="all",
                        help="steps: the step benchmarks; 28, 64: the seeds of that size")
    parser.add_argument("--device", default="cuda", help="cuda, or cpu (with --quick: a try)")
    parser.add_argument("--quick", action="store_true", help="every check small")
    parser.add_argument("--commit", default=None, help="the commit to name on the page "
                        "(default: git's HEAD; a copied tree without .git has none)")
    parser.add_argument("--runs", type=Path, default=None,
                        help="the training runs' output folder (default: a temporary folder)")
    args = parser.parse_args(argv)
    from hjvin.bench import bench_device  # imports torch: after --help

    bench_device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    runs = args.runs or Path(tempfile.mkdtemp(prefix="hjvin_gpu_"))
    commit, done = args.commit or commit_of(), []
    page = args.out / f"gpu_{args.part}.md"
    with open(page.with_suffix(".log"), "w") as log:
        for check in checks(args.device, args.quick, runs, args.part):
            print(f"{check.name} ...", flush=True)
            run(check, log)
            done.append(check)
            page.with_suffix(".tmp").write_text(summary(done, commit))
            page.with_suffix(".tmp").replace(page)  # never half-written
            print(f"  {check.status}, {check.wall_s:.1f} s", flush=True)
    print(f"wrote {page} and {page.with_suffix('.log')}")


if __name__ == "__main__":
    main()
