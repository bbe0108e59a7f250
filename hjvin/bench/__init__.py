"""Benchmarks: they print numbers, they are not tests (docs/benchmarks.md)."""

from __future__ import annotations

import torch

CPU = torch.device("cpu")


def bench_device(name: str) -> torch.device:
    """The device a benchmark's ``--device`` names, or a one-line SystemExit where torch cannot
    use it (``cuda`` on a machine without a GPU)."""
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise SystemExit(f"--device={name!r}: not a torch device ({err})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device={name!r}: no GPU is visible (torch.cuda.is_available() is "
                         "false); use --device cpu")
    return device


def device_name(device: torch.device, threads: int | None = None) -> str:
    """What a benchmark ran on, for its header: the GPU's name, or the CPU's torch threads."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    if device.type == "cpu":
        return f"{threads or torch.get_num_threads()} CPU torch thread(s)"
    return str(device)


def sync(device: torch.device) -> None:
    """Wait for the device's queued work, so that a timer around a step times the step (a CUDA
    kernel launch returns before the kernel has run)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
