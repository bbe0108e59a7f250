"""The highway loss (Wang et al., "Scaling Value Iteration Networks to 5000 Layers", 2025): the
imitation loss applied to the policy head on every intermediate Q_n of the VI loop, at the
states the goal can have reached by iteration n.

A state d moves from the goal through free cells can know the goal only from Q_d on (a 3x3
kernel carries the goal's reward one cell per iteration), so Q_n is supervised at the states
with d <= n. Every depth then gets a gradient of its own instead of one that must travel
back through all K iterations, and the loop is pushed towards values that stay put once
they are right, which is what planning at a larger K needs. It reads no weight of the network
and sets none: it is a loss, not an initialisation.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


@torch.no_grad()
def hop_distances(images: torch.Tensor) -> torch.Tensor:
    """``B x 2 x H x W`` network input -> ``B x H x W`` int64: the fewest 8-connected moves
    from each cell to the goal through free cells (-1: an obstacle or unreachable). The same
    numbers as :func:`hjvin.worlds.experts.hop_distances`, by max-pooling on the batch."""
    free = images[:, 0] < 0.5
    front = images[:, 1] > 0
    dist = torch.where(front, 0, -1)
    step = 0
    while bool(front.any()):
        step += 1
        grown = F.max_pool2d(front[:, None].float(), 3, stride=1, padding=1)[:, 0] > 0
        front = grown & free & (dist < 0)
        dist = torch.where(front, step, dist)
    return dist


def highway_loss(fc, q_iterates: torch.Tensor, map_index: torch.Tensor, rows: torch.Tensor,
                 cols: torch.Tensor, actions: torch.Tensor, hops: torch.Tensor) -> torch.Tensor:
    """The mean cross-entropy of ``fc`` on Q_n (``q_iterates``: ``K x B x l_q x H x W``, Q_1 ..
    Q_K) at each labelled state (``S``) for every n >= its hop distance ``hops`` (``S``)."""
    k = q_iterates.shape[0]
    q = q_iterates.permute(1, 3, 4, 0, 2)[map_index, rows, cols].transpose(0, 1)  # K x S x l_q
    logits = fc(q)  # K x S x A
    ce = F.cross_entropy(logits.flatten(0, 1), actions.repeat(k), reduction="none").view(k, -1)
    depth = torch.arange(1, k + 1, device=ce.device)[:, None]
    reached = (depth >= hops[None]).to(ce.dtype)  # K x S
    return (ce * reached).sum() / reached.sum().clamp(min=1.0)
