"""The Gated Path Planning Network (Lee et al., ICML 2018, "Gated Path Planning Networks") as a
plain ``nn.Module``: VIN's value-iteration recurrence replaced by a convolutional LSTM."""

from __future__ import annotations

import math
from numbers import Integral

import torch
import torch.nn.functional as F
from torch import nn

from hjvin.planners.registry import register_net
from hjvin.worlds.gridworld import World


def lstm_weight(cell: nn.LSTMCell) -> torch.Tensor:
    """The parameters of ``cell`` (input size 1) as one ``4 l_h x (l_h + 2)`` matrix
    ``[weight_hh | weight_ih | bias_ih + bias_hh]``, for :func:`lstm_step`."""
    bias = (cell.bias_ih + cell.bias_hh).unsqueeze(1)
    return torch.cat((cell.weight_hh, cell.weight_ih, bias), 1)


def lstm_step(
    x: torch.Tensor, h: torch.Tensor, c: torch.Tensor, weight: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """One ``torch.nn.LSTMCell(1, l_h)`` step at each of the N cells of B flat maps at once.

    x ``B x 1 x N`` (one scalar input per cell), h and c ``B x l_h x N``, ``weight`` from
    :func:`lstm_weight` (gates in LSTMCell's order i, f, g, o). Returns the new (h, c), both
    ``B x l_h x N``.

    Channel-first, all gates of all cells are one batched matmul of ``weight`` against h with
    x and a row of ones below it: no transposes between the map's convolution and the cell,
    and neither the input term nor the bias costs a pass of its own over the
    ``B x 4 l_h x N`` gates (adding them after the matmul, or broadcasting the bias into
    ``torch.baddbmm``, does)."""
    b = h.shape[0]
    gates = torch.bmm(weight.expand(b, -1, -1), torch.cat((h, x, torch.ones_like(x)), 1))
    i, f, g, o = gates.chunk(4, 1)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


def fold_taps(weight: torch.Tensor) -> torch.Tensor:
    """A ``1 x l_h x f x f`` conv weight as the ``1 x f^2 x l_h`` taps :func:`map_conv` reads:
    mirrored, since ``F.fold`` adds tap t at cell l + t where the conv reads l + t at l."""
    return weight.flip(2, 3).flatten(2).transpose(1, 2)


def map_conv(
    h: torch.Tensor, taps: torch.Tensor, bias: torch.Tensor, size: tuple[int, int]
) -> torch.Tensor:
    """``F.conv2d`` with one output channel (zero padding, same size, f odd) of the flat maps
    h ``B x l_h x N``: ``taps`` from :func:`fold_taps`, ``bias`` ``1``. Returns ``B x 1 x N``.

    Each tap's sum over channels is one batched matmul, the shifted sum of the taps one
    ``F.fold``: on the CPU conv2d with a single output channel is slow in both directions
    (this is 2.5-5x faster forward plus backward, ``python -m hjvin.bench.step_gppn --parts``),
    and nothing builds the ``l_h f^2 x N`` patches an unfold would."""
    f = math.isqrt(taps.shape[1])
    cols = torch.bmm(taps.expand(h.shape[0], -1, -1), h)
    return F.fold(cols, size, f, padding=(f - 1) // 2).flatten(2) + bias


def _check_int(name: str, value, low: int, odd: bool = False) -> int:
    ok = isinstance(value, Integral) and not isinstance(value, bool) and value >= low
    if not ok or (odd and value % 2 == 0):
        what = f"an odd integer >= {low}" if odd else f"an integer >= {low}"
        # "model." as the repo's other planners: the name the config gives the argument
        raise ValueError(f"model.{name}={value!r}: must be {what}")
    return int(value)


@register_net
class GPPN(nn.Module):
    """GPPN: h, c from convs of the input; K - 1 LSTM steps whose per-cell input is a
    ``kernel x kernel`` conv of h (the only path between cells); 1x1 conv of h to 8 logits.

    ``k`` counts the states h_0 .. h_{k-1}, so the recurrence runs k - 1 times, as in the
    authors' code, and a cell's logits depend on the cells up to
    ``(k - 1) * (kernel - 1) / 2 + 2`` rows or columns away (the 2: hid and h0 / c0 are 3x3).
    The LSTM's weights live in a ``torch.nn.LSTMCell`` (its init and parameter names), but
    its step runs fused over whole maps (:func:`lstm_step`).

    Defaults: sized for one CPU thread, where 30 epochs of 5000 16x16 maps (K = 20, 8 maps a
    batch) take about 18 min (``python -m hjvin.bench.step_gppn``). ``l_h=32``: the paper's 150
    costs about 7x the time a step, 64 about 2x. ``kernel=7``: the authors' best F for their
    8-move (Moore) 15x15 mazes at 10k and 100k maps (9 at 25k); 9 costs about 15 % more.
    """

    def __init__(self, k: int, l_h: int = 32, kernel: int = 7):
        super().__init__()
        self.k = _check_int("k", k, 1)
        self.l_h = _check_int("l_h", l_h, 1)
        self.kernel = _check_int("kernel", kernel, 1, odd=True)
        self.hid = nn.Conv2d(2, l_h, 3, padding=1)
        self.h0 = nn.Conv2d(l_h, l_h, 3, padding=1)
        self.c0 = nn.Conv2d(l_h, l_h, 3, padding=1)
        self.conv = nn.Conv2d(l_h, 1, kernel, padding=(kernel - 1) // 2)
        self.lstm = nn.LSTMCell(1, l_h)
        # no bias, as in the authors' code: which move is best is a matter of the map
        self.policy = nn.Conv2d(l_h, World().n_actions, 1, bias=False)  # the world's A logits

    def hidden(self, images: torch.Tensor) -> torch.Tensor:
        """images ``B x 2 x H x W`` -> the last LSTM state h ``B x l_h x H x W``."""
        b, _, height, width = images.shape
        hid = self.hid(images)
        h = self.h0(hid).flatten(2)
        c = self.c0(hid).flatten(2)
        # once per map batch, not once per step
        weight, taps = lstm_weight(self.lstm), fold_taps(self.conv.weight)
        for _ in range(self.k - 1):
            x = map_conv(h, taps, self.conv.bias, (height, width))
            h, c = lstm_step(x, h, c, weight)
        return h.view(b, self.l_h, height, width)

    def plan(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run the recurrence once per map: ``logits`` ``B x 8 x H x W`` (actions N S E W NE
        NW SE SW at every cell) and ``hidden``, the last h, ``B x l_h x H x W``."""
        hidden = self.hidden(images)
        return {"logits": self.policy(hidden), "hidden": hidden}

    def logits_at(self, plan: dict, map_index: torch.Tensor, rows: torch.Tensor,
                  cols: torch.Tensor) -> torch.Tensor:
        """The 1x1 policy conv at S states of a :meth:`plan`: ``S x 8``."""
        return F.linear(plan["hidden"][map_index, :, rows, cols], self.policy.weight.flatten(1))

    def logits_everywhere(self, plan: dict) -> torch.Tensor:
        """A :meth:`plan`'s logits at every cell, ``B x 8 x H x W``."""
        return plan["logits"]

    def forward(
        self, images: torch.Tensor, map_index: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor
    ) -> torch.Tensor:
        """Action logits ``S x 8`` at S states; state s lies on map ``map_index[s]`` at
        (``rows[s]``, ``cols[s]``), all int64 of length S."""
        # the 1x1 policy conv at the S labelled cells only, not at all B * H * W
        hidden = self.hidden(images)
        return self.logits_at({"hidden": hidden}, map_index, rows, cols)

    def policy_logits(self, images: torch.Tensor) -> torch.Tensor:
        """Action logits at every cell, ``B x 8 x H x W``: the greedy policy of a whole map."""
        return self.plan(images)["logits"]
