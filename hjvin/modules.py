"""VIN (thesis 3.1) and HJ-VIN (thesis 3.3) as plain ``nn.Module``s, testable without a Trainer.

Both run value iteration once per map and gather Q at every labelled state of that map.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from hjvin.gridworld import DELTAS, N_ACTIONS


def neighbourhoods(v: torch.Tensor, off_grid: torch.Tensor | None = None) -> torch.Tensor:
    """The 3x3 neighbourhood of every cell of ``v`` (``B x 1 x H x W``) as ``B x 9 x (H * W)``,
    with ``off_grid`` (one value per map, ``B x 1 x 1``; None: 0) where a tap leaves the grid.

    With these taps conv2d(V, w) is one batched matmul ``w (l_q x 9) @ taps``: the same numbers
    as ``F.conv2d`` (cross-correlation), and with the add of conv(R, q) fused into it
    (``torch.baddbmm``) about 1.5x faster per iteration on the CPU (``make bench``)."""
    if off_grid is None:
        return F.unfold(v, 3, padding=1)
    return F.unfold(v - off_grid.view(-1, 1, 1, 1), 3, padding=1) + off_grid


class ValueIteration(nn.Module):
    """The VI module: Q = conv(R, q) + conv(V, w), V = max_a Q, K times, then one last Q.

    ``conv(R, q)`` does not change across iterations, so it is computed once. The first update
    sees V = 0 (conv(V, w) = 0), as in the public VIN, so K updates of V precede the last Q.
    """

    def __init__(self, l_q: int = 10, w_init: str = "zeros"):
        super().__init__()
        self.q = nn.Conv2d(1, l_q, 3, padding=1, bias=False)
        self.w = nn.Parameter(torch.zeros(l_q, 1, 3, 3))
        if w_init == "default":
            nn.init.kaiming_uniform_(self.w, a=5**0.5)
        elif w_init == "shift":
            # start as exact value iteration on the learned reward: channel a of Q is
            # R(s) + V(s + delta_a) for the 8 moves (extra channels keep q's random init)
            with torch.no_grad():
                for a, (dr, dc) in enumerate(DELTAS[:l_q]):
                    self.w[a, 0, 1 + dr, 1 + dc] = 1.0
                    self.q.weight[a].zero_()
                    self.q.weight[a, 0, 1, 1] = 1.0
        elif w_init != "zeros":
            raise ValueError(f"model.w_init={w_init!r}: must be zeros, default or shift")

    def backup(self, best: torch.Tensor, margins: dict) -> torch.Tensor:
        """V from max_a Q; VIN: V = max_a Q (eq. 2.3 with the max over channels)."""
        return best

    def taps(self, v: torch.Tensor, margins: dict) -> torch.Tensor:
        """The neighbourhoods conv(V, w) reads; zero padding: off the grid V = 0."""
        return neighbourhoods(v)

    def forward(
        self, reward: torch.Tensor, k: int, margins: dict | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """reward ``B x 1 x H x W`` -> (Q ``B x l_q x H x W``, V ``B x 1 x H x W``).

        Maps are kept flat (``B x C x (H * W)``) inside the loop; margins arrive flat too."""
        b, _, h, w = reward.shape
        flat = {key: m.flatten(2) for key, m in (margins or {}).items()}
        rq = self.q(reward).flatten(2)  # conv(R, q), B x l_q x HW
        kernel = self.w.view(1, -1, 9).expand(b, -1, -1)  # conv(V, w) = kernel @ taps
        v = self.backup(rq.max(1, keepdim=True).values, flat)
        for _ in range(k - 1):
            q = torch.baddbmm(rq, kernel, self.taps(v.view(b, 1, h, w), flat))
            v = self.backup(q.max(1, keepdim=True).values, flat)
        q = torch.baddbmm(rq, kernel, self.taps(v.view(b, 1, h, w), flat))
        return q.view(b, -1, h, w), v.view(b, 1, h, w)


class HJValueIteration(ValueIteration):
    """The HJ-VI module (thesis fig. 3.2): VIN's Q, with V from the discounted HJ backup."""

    def __init__(self, l_q: int = 10, w_init: str = "zeros", backup: str = "safety",
                 failure_padding: bool = True, lam: float = 0.99):
        super().__init__(l_q, w_init)
        if backup not in ("safety", "reach_avoid"):
            raise ValueError(f"model.backup={backup!r}: must be safety or reach_avoid")
        self.kind = backup
        self.failure_padding = failure_padding
        self.register_buffer("lam", torch.tensor(float(lam)))

    def backup(self, best: torch.Tensor, margins: dict) -> torch.Tensor:
        l, lam = margins["l"], self.lam
        if self.kind == "safety":
            return (1 - lam) * l + lam * torch.minimum(l, best)  # eq. 3.7
        g = margins["g"]
        return (1 - lam) * torch.minimum(l, g) + lam * torch.minimum(torch.maximum(g, best), l)  # eq. 3.8

    def taps(self, v: torch.Tensor, margins: dict) -> torch.Tensor:
        if not self.failure_padding:
            return super().taps(v, margins)
        # off the grid V sits below every margin of the map: leaving the grid is a failure
        return neighbourhoods(v, margins["pad"])  # pad: B x 1 x 1, one constant per map


class Planner(nn.Module):
    """Shared body of VIN and HJ-VIN: h, r -> reward image R; VI module; fc on Q at a state."""

    def __init__(self, vi: ValueIteration, k: int, l_h: int = 150, l_q: int = 10,
                 reward_init: str = "default"):
        super().__init__()
        if k < 1:
            raise ValueError(f"model.k={k}: must be >= 1")
        self.k = k
        self.h = nn.Conv2d(2, l_h, 3, padding=1, bias=True)
        self.r = nn.Conv2d(l_h, 1, 1, bias=False)
        self.vi = vi
        self.fc = nn.Linear(l_q, N_ACTIONS, bias=False)
        if reward_init == "obstacle":
            self.init_cell_reward()
        elif reward_init != "default":
            raise ValueError(f"model.reward_init={reward_init!r}: must be default or obstacle")

    @torch.no_grad()
    def init_cell_reward(self, obstacle: float = -10.0, goal: float = 1.0, step: float = -0.5):
        """Start R = r(h(X)) as a reward of each cell alone: ``obstacle`` on obstacles, ``goal``
        times the goal channel (10 at the goal), ``step`` elsewhere (the scale of a trained
        public VIN's reward, METHOD.md 4). Channel 0 of h carries it, r reads only channel 0;
        the other channels of h keep their random init and start to matter as r learns."""
        self.h.weight[0].zero_()
        self.h.weight[0, 0, 1, 1] = obstacle - step
        self.h.weight[0, 1, 1, 1] = goal
        self.h.bias[0] = step
        self.r.weight.zero_()
        self.r.weight[0, 0] = 1.0

    def reward(self, images: torch.Tensor) -> torch.Tensor:
        """images ``B x 2 x H x W`` -> reward image R = r(h(X)) ``B x 1 x H x W``.

        VIN has no nonlinearity between h and r, so r(h(X)) is one 3x3 conv with kernel
        r . h and bias r . b_h: the same function and, through autograd, the same gradients
        for h and r, without materialising the 150-channel feature map.
        """
        r = self.r.weight[:, :, 0, 0]  # 1 x l_h
        kernel = torch.einsum("oc,cikl->oikl", r, self.h.weight)
        return F.conv2d(images, kernel, r @ self.h.bias, padding=1)

    def margins(self, images: torch.Tensor, reward: torch.Tensor) -> dict:
        return {}

    def plan(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run the VI module once per map: Q ``B x l_q x H x W``, V and R ``B x 1 x H x W``
        (and, for HJ-VIN, the margin l)."""
        reward = self.reward(images)
        margins = self.margins(images, reward)
        q, v = self.vi(reward, self.k, margins)
        return {"q": q, "value": v, "reward": reward, **margins}

    def forward(
        self, images: torch.Tensor, map_index: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor
    ) -> torch.Tensor:
        """Action logits ``S x 8`` at S states; state s lies on map ``map_index[s]``."""
        q = self.plan(images)["q"]
        return self.fc(q[map_index, :, rows, cols])

    def policy_logits(self, images: torch.Tensor) -> torch.Tensor:
        """Action logits at every cell, ``B x 8 x H x W``: the greedy policy of a whole map."""
        q = self.plan(images)["q"]
        return torch.einsum("bchw,ac->bahw", q, self.fc.weight)


class VIN(Planner):
    def __init__(self, k: int, l_h: int = 150, l_q: int = 10, w_init: str = "zeros",
                 reward_init: str = "default"):
        super().__init__(ValueIteration(l_q, w_init), k, l_h, l_q, reward_init)


class HJVIN(Planner):
    """HJ-VIN: the safety margin l is built from VIN's reward R (thesis 3.3).

    ``margin="thesis"``: l = theta * R (theta learnable). ``margin="calibrated"``: the margin
    is set from stage-1 statistics before stage 2 (:func:`hjvin.transfer.calibrate_margin`),
    floored at ``l_floor``, in one of two forms (``zero_level``):

    - ``"fixed"``: l = theta * (R - c). The reward level c that splits obstacles from free
      cells is fixed by the calibration; theta (the scale) is learned. Which cells are failures
      then never changes in training (METHOD.md 3: a scale alone leaves the safe set alone).
    - ``"learned"``: l = theta * R + b, both learned. Imitation is free to move the zero level
      set, and does: it drifts until obstacles count as safe (README, "HJ-VIN and its margin").

    With ``backup="reach_avoid"`` the goal margin is g = kappa * (2 * goal - 1) from the goal
    channel (g >= 0 only at the goal).
    """

    def __init__(self, k: int, l_h: int = 150, l_q: int = 10, w_init: str = "zeros",
                 reward_init: str = "default", margin: str = "calibrated",
                 zero_level: str = "fixed", theta_init: float = 1.0, backup: str = "safety",
                 failure_padding: bool = True, lam: float = 0.99):
        if margin not in ("calibrated", "thesis"):
            raise ValueError(f"model.margin={margin!r}: must be calibrated or thesis")
        if zero_level not in ("fixed", "learned"):
            raise ValueError(f"model.zero_level={zero_level!r}: must be fixed or learned")
        super().__init__(HJValueIteration(l_q, w_init, backup, failure_padding, lam), k, l_h, l_q,
                         reward_init)
        self.margin = margin
        self.zero_level = zero_level
        self.theta = nn.Parameter(torch.tensor(float(theta_init)))
        learn_b = margin == "calibrated" and zero_level == "learned"
        self.b = nn.Parameter(torch.tensor(0.0), requires_grad=learn_b)
        self.kappa = nn.Parameter(torch.tensor(1.0), requires_grad=backup == "reach_avoid")
        # calibrated margin only: c of the fixed form (set by the calibration, with b = -theta c)
        self.register_buffer("r_zero", torch.tensor(0.0))
        # calibrated margin only: l >= l_floor (< 0), set by the calibration; -inf: no floor
        self.register_buffer("l_floor", torch.tensor(float("-inf")))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints from before the fixed zero level have no c: theirs is -b / theta
        key = prefix + "r_zero"
        if key not in state_dict and prefix + "b" in state_dict:
            theta = float(state_dict[prefix + "theta"])
            c = -float(state_dict[prefix + "b"]) / theta if theta else 0.0
            state_dict[key] = torch.tensor(c)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def margin_bias(self) -> torch.Tensor:
        """The margin's bias as l = theta * R + bias (before the floor), in every form."""
        if self.margin == "thesis":
            return torch.zeros_like(self.theta)
        return -self.theta * self.r_zero if self.zero_level == "fixed" else self.b

    def margins(self, images: torch.Tensor, reward: torch.Tensor) -> dict:
        if self.margin == "calibrated" and self.zero_level == "fixed":
            l_margin = torch.clamp(self.theta * (reward - self.r_zero), min=self.l_floor)
        elif self.margin == "calibrated":
            l_margin = torch.clamp(self.theta * reward + self.b, min=self.l_floor)
        else:
            l_margin = self.theta * reward  # the thesis' l = theta * R
        goal = (images[:, 1:2] > 0).to(reward.dtype)
        goal_margin = self.kappa * (2 * goal - 1)
        # below every margin of the map and below 0, so that leaving the grid is a failure
        pad = l_margin.detach().amin(dim=(2, 3), keepdim=True).clamp(max=0.0) - 1.0
        return {"l": l_margin, "g": goal_margin, "pad": pad}
