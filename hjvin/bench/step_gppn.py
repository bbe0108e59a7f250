"""`python -m hjvin.bench.step_gppn`: the time of a GPPN training step against VIN's, on one CPU thread
(or a GPU: ``--device cuda``).

Random 16x16 maps, batches of 8 maps with 40 labelled states each, K = 20: the median time of
forward + cross-entropy + backward + Adam step, and what it makes an epoch and a whole run.
The models take their steps in turns, so that a change of load on a shared machine slows all
of them alike and the ratios to VIN stay meaningful. Not a test: nothing here fails a build.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from hjvin.bench import CPU, bench_device, device_name, sync
from hjvin.planners.gppn import GPPN, fold_taps, lstm_step, lstm_weight, map_conv
from hjvin.planners.networks import VIN


class RowsGPPN(GPPN):
    """The same network the straightforward way, as the authors' code: ``F.conv2d`` for the
    input of each step and ``nn.LSTMCell`` on one row per cell, transposing in between."""

    def hidden(self, images: torch.Tensor) -> torch.Tensor:
        b, _, height, width = images.shape
        hid = self.hid(images)
        to_rows = lambda t: t.permute(0, 2, 3, 1).reshape(-1, t.shape[1])  # noqa: E731
        h, c = to_rows(self.h0(hid)), to_rows(self.c0(hid))
        for _ in range(self.k - 1):
            maps = h.view(b, height, width, self.l_h).permute(0, 3, 1, 2)
            h, c = self.lstm(to_rows(self.conv(maps)), (h, c))
        return h.view(b, height, width, self.l_h).permute(0, 3, 1, 2)


def random_batch(maps: int, size: int, states: int, gen: torch.Generator) -> tuple:
    """Images ``B x 2 x H x W`` as the data module's (obstacles 1 on about 30 % of the cells, a
    goal of 10 on a free one), ``states`` random free cells per map with random actions."""
    images = torch.zeros(maps, 2, size, size)
    images[:, 0] = (torch.rand(maps, size, size, generator=gen) < 0.3).float()
    map_index, rows, cols = [], [], []
    for b in range(maps):
        free = (images[b, 0] == 0).flatten().nonzero().flatten()
        cells = free[torch.randperm(len(free), generator=gen)[: states + 1]]
        images[b, 1].view(-1)[cells[0]] = 10.0
        map_index.append(torch.full((len(cells) - 1,), b))
        rows.append(cells[1:] // size)
        cols.append(cells[1:] % size)
    map_index, rows, cols = torch.cat(map_index), torch.cat(rows), torch.cat(cols)
    actions = torch.randint(0, 8, (len(rows),), generator=gen)
    return images, map_index, rows, cols, actions


def train_step(model: nn.Module, batch: tuple) -> Callable[[], None]:
    """One Adam training step of ``model`` on ``batch``, as a closure."""
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    images, map_index, rows, cols, actions = batch

    def step() -> None:
        opt.zero_grad()
        F.cross_entropy(model(images, map_index, rows, cols), actions).backward()
        opt.step()

    return step


def time_in_turns(steps: dict[str, Callable[[], None]], rounds: int, warmup: int,
                  device: torch.device = CPU) -> dict[str, list[float]]:
    """Seconds of each call, ``rounds`` times each, the callables taking turns (each timed to
    the end of its work on ``device``)."""
    for step in steps.values():
        for _ in range(warmup):
            step()
    sync(device)
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(rounds):
        for name, step in steps.items():
            start = time.perf_counter()
            step()
            sync(device)
            times[name].append(time.perf_counter() - start)
    return times


def parts(args: argparse.Namespace) -> None:
    """The two fused pieces against torch's layers, forward + backward, per recurrence step."""
    b, n = args.maps, args.size * args.size
    rows: dict[str, Callable[[], None]] = {}
    for l_h in args.l_h:
        h = torch.randn(b, l_h, n, requires_grad=True)
        c = torch.randn(b, l_h, n, requires_grad=True)
        x = torch.randn(b, 1, n, requires_grad=True)
        cell = nn.LSTMCell(1, l_h)

        def fused(x=x, h=h, c=c, cell=cell):
            hn, cn = lstm_step(x, h, c, lstm_weight(cell))
            (hn.sum() + cn.sum()).backward()

        hr, cr = (t.detach().transpose(1, 2).reshape(-1, l_h).requires_grad_() for t in (h, c))
        xr = x.detach().reshape(-1, 1).requires_grad_()

        def per_row(xr=xr, hr=hr, cr=cr, cell=cell):
            hn, cn = cell(xr, (hr, cr))  # LSTMCell's layout: one row per cell
            (hn.sum() + cn.sum()).backward()

        rows[f"LSTM step l_h={l_h}: lstm_step"] = fused
        rows[f"LSTM step l_h={l_h}: nn.LSTMCell on rows"] = per_row
        for f in args.kernel:
            conv = nn.Conv2d(l_h, 1, f, padding=f // 2)
            shape = (args.size, args.size)

            def folded(h=h, conv=conv, shape=shape):
                map_conv(h, fold_taps(conv.weight), conv.bias, shape).sum().backward()

            def conv2d(h=h, conv=conv, shape=shape):
                conv(h.view(b, -1, *shape)).sum().backward()

            rows[f"conv l_h={l_h} f={f}: map_conv"] = folded
            rows[f"conv l_h={l_h} f={f}: F.conv2d"] = conv2d
    times = time_in_turns(rows, rounds=args.part_rounds, warmup=2)
    print(f"\npieces, forward + backward, {b} maps of {args.size}x{args.size}, median of "
          f"{args.part_rounds}:")
    for name, t in times.items():
        print(f"  {name:<44}{statistics.median(t) * 1e3:>8.2f} ms")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hjvin.bench.step_gppn", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--l-h", type=int, nargs="+", default=[32, 64, 150])
    parser.add_argument("--kernel", type=int, nargs="+", default=[5, 9])
    parser.add_argument("--k", type=int, default=20)
    parser.add_argument("--size", type=int, default=16)
    parser.add_argument("--maps", type=int, default=8, help="maps per batch")
    parser.add_argument("--states", type=int, default=40, help="labelled states per map")
    parser.add_argument("--rounds", type=int, default=10, help="timed steps per model")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--epoch-maps", type=int, default=5000)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--budget-min", type=float, default=20.0,
                        help="mark the settings whose run of --epochs fits in this")
    parser.add_argument("--rows", type=int, nargs="*", default=[],
                        help="also time RowsGPPN at these l_h (with the first --kernel)")
    parser.add_argument("--parts", action="store_true",
                        help="also time lstm_step and map_conv against torch's layers")
    parser.add_argument("--part-rounds", type=int, default=30)
    parser.add_argument("--device", default="cpu", help="cpu, or cuda (the models and the batch "
                        "on the GPU; --parts stays on the CPU)")
    args = parser.parse_args(argv)
    device = bench_device(args.device)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    batch = tuple(t.to(device) for t in random_batch(args.maps, args.size, args.states,
                                                     torch.Generator().manual_seed(0)))
    models: dict[str, nn.Module] = {"VIN l_h=150 l_q=10": VIN(k=args.k, l_h=150, l_q=10)}
    for l_h in args.l_h:
        for f in args.kernel:
            models[f"GPPN l_h={l_h} f={f}"] = GPPN(k=args.k, l_h=l_h, kernel=f)
    for l_h in args.rows:
        models[f"rows l_h={l_h} f={args.kernel[0]}"] = RowsGPPN(args.k, l_h, args.kernel[0])
    steps = {name: train_step(model.to(device), batch) for name, model in models.items()}
    load = os.getloadavg()[0]
    times = time_in_turns(steps, args.rounds, args.warmup, device)

    per_epoch = -(-args.epoch_maps // args.maps)
    print(f"training step: {args.maps} maps of {args.size}x{args.size}, {len(batch[1])} labelled "
          f"states, K={args.k}, Adam, on {device_name(device, args.threads)}; median of "
          f"{args.rounds} "
          f"steps per model, in turns (load average at start {load:.1f})")
    print(f"epoch = {args.epoch_maps} maps = {per_epoch} steps; run = {args.epochs} epochs, "
          f"training steps only; * = run fits in {args.budget_min:g} min")
    vin = statistics.median(times[next(iter(times))])
    print(f"{'model':<22}{'ms/step':>9}{'min':>8}{'x VIN':>8}{'epoch s':>9}{'run min':>9}")
    for name, t in times.items():
        med = statistics.median(t)
        run_min = med * per_epoch * args.epochs / 60
        mark = " *" if run_min <= args.budget_min else ""
        print(f"{name:<22}{med * 1e3:>9.1f}{min(t) * 1e3:>8.1f}{med / vin:>8.1f}"
              f"{med * per_epoch:>9.1f}{run_min:>9.1f}{mark}")
    if args.parts:
        parts(args)


if __name__ == "__main__":
    main()
