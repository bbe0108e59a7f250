"""VIN (thesis 3.1) and HJ-VIN (thesis 3.3) as plain ``nn.Module``s, testable without a Trainer.

Both run value iteration once per map and gather Q at every labelled state of that map.
"""

from __future__ import annotations

import torch
from torch import nn

from hjvin.filters import NO_FILTER, Filter, filter_named
from hjvin.filters.moves import ASSUMED_SLIP, mask_logits
from hjvin.planners.registry import register_net
from hjvin.planners.vi_loop import BACKUPS, available, fused_loop, reward_conv, taps
from hjvin.worlds.gridworld import World

# The moves, their order and their outcomes, which every planner of the VIN family shares with
# the worlds (corner cutting changes none of them): the action count A of the policy head and
# the channel layout of Q (channel a < min(l_q, A) is move a, docs/method.md#initialisation)
WORLD = World()
N_ACTIONS = WORLD.n_actions


class ValueIteration(nn.Module):
    """The VI module: Q = conv(R, q) + conv(V, w), V = max_a Q, K times, then one last Q.

    ``conv(R, q)`` does not change across iterations, so it is computed once. The first update
    sees V = 0 (conv(V, w) = 0), as in the public VIN, so K updates of V precede the last Q.

    Channel a of Q is the world's move a, in action order (N S E W NE NW SE SW), for the first
    min(l_q, A) channels; ``model.l_q`` follows the moves a world can make
    (:func:`hjvin.config.q_channels`: 10 where all 8 are usable, 4 in a maze).
    """

    def __init__(self, l_q: int = 10, w_init: str = "zeros", w_form: str = "free"):
        super().__init__()
        self.q = nn.Conv2d(1, l_q, 3, padding=1, bias=False)
        if w_form not in W_FORMS:
            raise ValueError(f"model.w_form={w_form!r}: must be {' or '.join(W_FORMS)}")
        self.w_form = w_form
        if w_form == "simplex":
            # each channel's kernel a distribution over the 9 taps (a transition kernel P(s'|s, a)
            # of the VIN paper's reading, gain exactly 1): softmax of free logits. Zero logits
            # (w_init=zeros) are the uniform kernel, which prefers no move
            if w_init != "zeros":
                raise ValueError(f"model.w_init={w_init!r}: model.w_form=simplex starts from "
                                 "zeros (the uniform kernel)")
            self.w_logits = nn.Parameter(torch.zeros(l_q, 1, 3, 3))
            return
        self.w = nn.Parameter(torch.zeros(l_q, 1, 3, 3))
        if w_init == "default":
            nn.init.kaiming_uniform_(self.w, a=5**0.5)
        elif w_init == "shift":
            # start as exact value iteration on the learned reward: channel a of Q is
            # R(s) + V(s + delta_a) for the world's moves (extra channels keep q's random init)
            with torch.no_grad():
                for a, (dr, dc) in enumerate(WORLD.deltas[:l_q]):
                    self.w[a, 0, 1 + dr, 1 + dc] = 1.0
                    self.q.weight[a].zero_()
                    self.q.weight[a, 0, 1, 1] = 1.0
        elif w_init != "zeros":
            raise ValueError(f"model.w_init={w_init!r}: must be zeros, default or shift")

    fused = True  # run the loop compiled as one autograd node (hjvin/planners/vi_loop.py); False: plain

    def kernel(self) -> torch.Tensor:
        """The value kernel w, ``l_q x 1 x 3 x 3``: the parameter itself (``w_form=free``) or
        the softmax of its logits over the 9 taps (``simplex``)."""
        if self.w_form == "free":
            return self.w
        return torch.softmax(self.w_logits.flatten(1), 1).view_as(self.w_logits)

    def backup(self, best: torch.Tensor, margins: dict) -> torch.Tensor:
        """V from max_a Q; VIN: V = max_a Q (eq. 2.3 with the max over channels)."""
        return best

    def backup_code(self) -> int | None:
        """The compiled loop's code for :meth:`backup` (None: only the plain loop has it)."""
        return BACKUPS["vin"] if type(self).backup is ValueIteration.backup else None

    def combine(self, q: torch.Tensor) -> torch.Tensor:
        """The Q that V's max reads, from ``conv(R, q) + conv(V, w)``: that sum itself, except
        for the robust HJ backup. The policy head reads the sum of the last iteration."""
        return q

    def off_grid(self, margins: dict) -> torch.Tensor | None:
        """The value a tap reads off the grid, ``B x 1 x 1`` (None: zero padding, V = 0)."""
        return None

    def taps(self, v: torch.Tensor, margins: dict) -> torch.Tensor:
        """The 3x3 neighbourhoods conv(V, w) reads, ``B x 9 x HW`` (:func:`hjvin.planners.vi_loop.taps`):
        conv(V, w) is then one batched matmul ``w (l_q x 9) @ taps``, the same numbers as
        ``F.conv2d``, with the add of conv(R, q) fused into it (``torch.baddbmm``)."""
        return taps(v, self.off_grid(margins))

    def forward(
        self, reward: torch.Tensor, k: int, margins: dict | None = None,
        iterates: list | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """reward ``B x 1 x H x W`` -> (Q ``B x l_q x H x W``, V ``B x 1 x H x W``).

        Maps are kept flat (``B x C x (H * W)``) inside the loop; margins arrive flat too.
        ``iterates``: a list that receives Q_1 .. Q_K (each ``B x l_q x (H * W)``; Q_K is the
        head's Q), for the highway loss; the plain loop then runs, since the compiled one
        keeps no intermediate Q."""
        b, _, h, w = reward.shape
        flat = {key: m.flatten(2) for key, m in (margins or {}).items()}
        code = self.backup_code()
        if iterates is not None:
            q, v = self.loop(self.q(reward).flatten(2), k, (h, w), flat, iterates)
        elif self.fused and code is not None and available(reward):
            q, v = fused_loop(*self.fused_inputs(reward, flat), k)
        else:
            q, v = self.loop(self.q(reward).flatten(2), k, (h, w), flat)  # conv(R, q) first
        return q.view(b, -1, h, w), v.view(b, 1, h, w)

    def fused_inputs(self, reward: torch.Tensor, flat: dict) -> tuple:
        """The compiled loop's arguments but K (:func:`hjvin.planners.vi_loop.fused_loop`)."""
        b, _, h, w = reward.shape
        zeros = reward.new_zeros(b, h * w)
        l, g = (flat[key].reshape(b, -1) if key in flat else zeros for key in ("l", "g"))
        pad = self.off_grid(flat)
        pad = reward.new_zeros(b) if pad is None else pad.reshape(b)
        lam = float(getattr(self, "lam", 0.0))
        return (reward.reshape(b, -1), self.q.weight.view(-1, 9), self.kernel().view(-1, 9),
                l, g, pad, lam, self.backup_code(), (h, w))

    @torch.no_grad()
    def until_stable(self, reward: torch.Tensor, cap: int, margins: dict, every: int,
                     head: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """K per map by the planner's own convergence (``eval.plan_sizes``' ``converge``): the
        loop runs ``every`` iterations at a time, continuing from its last V, and a map stops at
        the first check where the greedy move of the head ``head`` (``A x l_q``) is the same at
        every cell as ``every`` iterations before; at most ``cap`` iterations. Returns Q
        ``B x l_q x H x W``, V ``B x 1 x H x W`` of each map where it stopped, and its K (``B``).
        The values themselves need not settle (VIN's grow without bound at a goal it can loop
        on); the policy read from them does. ``every`` is even: the undiscounted values carry a
        term of period 2 (a move alternates the parity of a cell's distance to the goal), and at
        a few cells the greedy move alternates with K's parity for ever (seen on a serpentine
        12x12 map: 6 cells, tests/planners/test_converge.py). Compiled loop only."""
        if every < 2 or every % 2:
            raise ValueError(f"converge={every!r}: must be an even number of iterations >= 2")
        b, _, h, w = reward.shape
        flat = {key: m.flatten(2) for key, m in (margins or {}).items()}
        inputs = self.fused_inputs(reward, flat)
        q_out = reward.new_empty(b, head.shape[1], h * w)
        v_out = reward.new_empty(b, 1, h * w)
        ks = torch.full((b,), cap, dtype=torch.long)
        stopped = torch.zeros(b, dtype=torch.bool)
        v, done, before = None, 0, None
        while done < cap and not stopped.all():
            steps = min(every, cap - done)
            q, v_next = fused_loop(*inputs, steps, v0=v)
            done += steps
            logits = torch.einsum("bcs,ac->bas", q, head)
            best = logits.max(1).values
            if before is None:
                now = torch.zeros_like(stopped)
            else:  # the move chosen before is still a best one (ties within rounding)
                kept = logits.gather(1, before.unsqueeze(1)).squeeze(1)
                now = ~stopped & (kept >= best - STABLE_TOL * (1 + best.abs())).all(1)
            greedy = logits.argmax(1)
            q_out[now], v_out[now], ks[now] = q[now], v_next[now], done
            stopped |= now
            before, v = greedy, v_next.view(b, -1)
        rest = ~stopped
        q_out[rest], v_out[rest] = q[rest], v_next[rest]
        return q_out.view(b, -1, h, w), v_out.view(b, 1, h, w), ks

    def loop(self, rq: torch.Tensor, k: int, shape: tuple[int, int], flat: dict,
             iterates: list | None = None):
        """The K updates of V and the last Q on flat maps, recorded by autograd op by op.

        ``conv(R, q)`` (``rq``) does not change across iterations, so it is computed once. The
        first update sees V = 0 (conv(V, w) = 0), as in the public VIN, so K updates of V
        precede the last Q. Q_n (n = 1 .. K, the last one the head's) goes into ``iterates``
        when given: Q_n has seen the goal from cells up to n moves away."""
        keep = iterates.append if iterates is not None else (lambda q: None)
        (b, _, _), (h, w) = rq.shape, shape
        kernel = self.kernel().view(1, -1, 9).expand(b, -1, -1)  # conv(V, w) = kernel @ taps
        if torch.is_grad_enabled():
            def best(q):  # the max's gradient goes to the first maximal channel
                return q.max(1, keepdim=True).values
        else:
            def best(q):  # the same values, about 20x faster on the CPU
                return q.amax(1, keepdim=True)
        v = self.backup(best(self.combine(rq)), flat)
        for _ in range(k - 1):
            q = torch.baddbmm(rq, kernel, self.taps(v.view(b, 1, h, w), flat))
            keep(q)
            v = self.backup(best(self.combine(q)), flat)
        q = torch.baddbmm(rq, kernel, self.taps(v.view(b, 1, h, w), flat))  # the head's Q
        keep(q)
        return q, v


STABLE_TOL = 1e-5  # until_stable: a move within this (relative) of the best logit counts as best
W_FORMS = ("free", "simplex")
FIT = 5  # the side of the kernel a fitted margin reads R through (model.calibration.source=fitted)
HJ_BACKUPS = ("safety", "reach_avoid", "robust", "expected")
SLIP_BACKUPS = ("robust", "expected")  # the backups that model the slip: plain loop only


class HJValueIteration(ValueIteration):
    """The HJ-VI module (thesis fig. 3.2): VIN's Q, with V from the discounted HJ backup.

    ``slip``: the slip a planner assumes (``model.backup_slip``), whose outcomes the slip
    backups read from the world's model (:meth:`hjvin.worlds.gridworld.World.outcome_table`).

    ``backup="robust"``: the safety backup (eq. 3.7) as a game against the slip (Fisac et al.
    2019, V = min(l, max_u min_d V(next))): with the shift-structured Q (channel a reads the cell
    move a leads to), move a's Q is the worst of the Qs of its slip outcomes O(a), a itself and
    the two moves 45 degrees either side for 0 < slip < 1. Channels past the 8 moves are kept as
    they are. The policy head reads the plain Q of the last iteration, R + V(s + delta_a) with V
    the robust value: the worst-case Q of N, NE and NW is often one and the same cell, so a head
    reading it could not tell those moves apart (docs/method.md#the-robust-backup).

    ``backup="expected"``: the same, with the expectation under slip ``slip`` in place of the
    worst case, Q_a <- (1 - slip) Q_a + slip / 2 (Q_a+ + Q_a-): risk-neutral, where the robust
    backup is almost-sure."""

    def __init__(self, l_q: int = 10, w_init: str = "zeros", backup: str = "safety",
                 failure_padding: bool = True, lam: float = 0.99, slip: float = ASSUMED_SLIP,
                 w_form: str = "free"):
        super().__init__(l_q, w_init, w_form)
        if backup not in HJ_BACKUPS:
            raise ValueError(f"model.backup={backup!r}: must be {', '.join(HJ_BACKUPS)}")
        if backup in SLIP_BACKUPS and l_q < N_ACTIONS:
            raise ValueError(f"model.l_q={l_q}: the {backup} backup needs l_q >= {N_ACTIONS}")
        if not 0 <= slip <= 1:
            raise ValueError(f"model.backup_slip={slip!r}: must be a number in [0, 1]")
        self.kind = backup
        self.slip = float(slip)
        table = WORLD.outcome_table(self.slip)
        # O(a), A x K: the moves each action may execute under the assumed slip
        self.register_buffer("outcomes", torch.as_tensor(table.support()), persistent=False)
        self.expectation = table.groups()  # [(probability, outcome columns)]
        self.failure_padding = failure_padding
        self.register_buffer("lam", torch.tensor(float(lam)))

    def backup(self, best: torch.Tensor, margins: dict) -> torch.Tensor:
        l, lam = margins["l"], self.lam
        if self.kind != "reach_avoid":
            return (1 - lam) * l + lam * torch.minimum(l, best)  # eq. 3.7
        g = margins["g"]
        return (1 - lam) * torch.minimum(l, g) + lam * torch.minimum(torch.maximum(g, best), l)  # eq. 3.8

    def backup_code(self) -> int | None:
        if self.kind not in BACKUPS or type(self).backup is not HJValueIteration.backup:
            return None  # the slip backups run in the plain loop only
        return BACKUPS[self.kind]

    def combine(self, q: torch.Tensor) -> torch.Tensor:
        if self.kind not in SLIP_BACKUPS:
            return q
        outcomes = q[:, :N_ACTIONS][:, self.outcomes]  # B x A x K x HW: a, a+, a-
        if self.kind == "robust":
            moves = outcomes.amin(2)  # the worst slip outcome
        else:
            moves = self.expected(outcomes)
        return torch.cat([moves, q[:, N_ACTIONS:]], 1)

    def expected(self, outcomes: torch.Tensor) -> torch.Tensor:
        """The expectation over each move's outcomes (``B x A x K x HW`` -> ``B x A x HW``), the
        outcomes of equal probability added first: (1 - p) Q_a + p / 2 (Q_a+ + Q_a-)."""
        total = None
        for w, columns in self.expectation:
            term = w * outcomes[:, :, columns].sum(2)
            total = term if total is None else total + term
        return total

    def off_grid(self, margins: dict) -> torch.Tensor | None:
        if not self.failure_padding:
            return None
        # off the grid V sits below every margin of the map: leaving the grid is a failure
        return margins["pad"]  # pad: B x 1 x 1, one constant per map


def without_goal(images: torch.Tensor) -> torch.Tensor:
    """The network input with its goal channel zeroed: the map as if it had no goal."""
    return torch.cat([images[:, :1], torch.zeros_like(images[:, 1:])], 1)


class Planner(nn.Module):
    """Shared body of VIN and HJ-VIN: h, r -> reward image R; VI module; fc on Q at a state."""

    # > 0: at evaluation, K per map by convergence, checked every this many iterations, with
    # self.k the cap (ValueIteration.until_stable; set on a copy by contracts.at_k)
    converge = 0

    def __init__(self, vi: ValueIteration, k: int, l_h: int = 150, l_q: int = 10,
                 reward_init: str = "obstacle",
                 cell_reward: tuple[float, float, float] = (-10.0, 1.0, -0.5),
                 fc_init: str = "identity", h_kernel: int = 3):
        super().__init__()
        if k < 1:
            raise ValueError(f"model.k={k}: must be >= 1")
        if h_kernel not in (1, 3):
            raise ValueError(f"model.h_kernel={h_kernel!r}: must be 3 (the public VIN's) or 1")
        self.k = k
        # h: the public VIN's 3x3 conv, or 1x1 (h_kernel=1): R of a cell read from that cell alone,
        # so the reward cannot mark an obstacle one cell off (docs/results/learning.md)
        self.h = nn.Conv2d(2, l_h, h_kernel, padding=h_kernel // 2, bias=True)
        self.r = nn.Conv2d(l_h, 1, 1, bias=False)
        self.vi = vi
        self.fc = nn.Linear(l_q, N_ACTIONS, bias=False)
        if fc_init == "identity":
            self.init_greedy_head()
        elif fc_init != "random":
            raise ValueError(f"model.fc_init={fc_init!r}: must be random or identity")
        if reward_init == "obstacle":
            self.init_cell_reward(*cell_reward)
        elif reward_init != "default":
            raise ValueError(f"model.reward_init={reward_init!r}: must be default or obstacle")

    @torch.no_grad()
    def init_greedy_head(self):
        """Start the policy head as the greedy policy of the VI module: the logit of move a is
        Q channel a (the shift init's channel a reads V one move a away), extra channels
        unread. With ``w_init=shift`` and ``reward_init=obstacle`` the untrained VIN is then
        exact value iteration on the initial reward, policy included
        (docs/method.md#initialisation); with a random head (``fc_init=random``, the public
        VIN's) it starts at chance, 10-17 % on 28x28 validation maps."""
        self.fc.weight.zero_()
        n = min(self.fc.in_features, N_ACTIONS)
        self.fc.weight[:n, :n] = torch.eye(n)

    @torch.no_grad()
    def init_cell_reward(self, obstacle: float = -10.0, goal: float = 1.0, step: float = -0.5):
        """Start R = r(h(X)) as a reward of each cell alone (``model.cell_reward``): ``obstacle``
        on obstacles, ``goal`` times the goal channel, ``step`` elsewhere; the scale of a trained
        public VIN's reward (docs/method.md#initialisation). Channel 0 of h carries it, r reads
        only channel 0; h's other channels keep their random init and matter as r learns."""
        centre = self.h.kernel_size[0] // 2
        self.h.weight[0].zero_()
        self.h.weight[0, 0, centre, centre] = obstacle - step
        self.h.weight[0, 1, centre, centre] = goal
        self.h.bias[0] = step
        self.r.weight.zero_()
        self.r.weight[0, 0] = 1.0

    def reward(self, images: torch.Tensor) -> torch.Tensor:
        """images ``B x 2 x H x W`` -> reward image R = r(h(X)) ``B x 1 x H x W``.

        VIN has no nonlinearity between h and r, so r(h(X)) is one 3x3 conv with kernel
        r . h and bias r . b_h: the same function and, through autograd, the same gradients
        for h and r, without materialising the 150-channel feature map. A 1x1 h
        (``h_kernel=1``) is the centre tap of that 3x3 kernel, the others held at 0.
        """
        r = self.r.weight[:, :, 0, 0]  # 1 x l_h
        kernel = torch.einsum("oc,cikl->oikl", r, self.h.weight)
        ring = (3 - self.h.kernel_size[0]) // 2
        kernel = torch.nn.functional.pad(kernel, (ring,) * 4)
        return reward_conv(images, kernel, r @ self.h.bias)

    def margins(self, images: torch.Tensor, reward: torch.Tensor) -> dict:
        return {}

    def diagnostics(self) -> dict[str, torch.Tensor]:
        """Scalars the LightningModule logs after each validation: how many distinct moves the
        planner has learned (:meth:`distinct_moves`)."""
        channels, neighbours = self.distinct_moves()
        return {"moves/channels": torch.tensor(float(channels)),
                "moves/neighbours": torch.tensor(float(neighbours))}

    @torch.no_grad()
    def distinct_moves(self) -> tuple[int, int]:
        """(the distinct Q channels the 8 moves' logits read most, by the head's largest weight;
        the distinct neighbours those channels' value kernels weigh most). 8 and 8 where every
        move has a channel and a neighbour of its own. Fewer: two moves are planned through one,
        and the reward learned with them may mark each obstacle a cell off
        (docs/results/learning.md). Read from the weights alone, no label."""
        chosen = self.fc.weight.argmax(1)  # A: each move's channel
        taps = self.vi.kernel()[chosen, 0].flatten(1).argmax(1)  # its kernel's strongest tap
        return len(set(chosen.tolist())), len(set(taps.tolist()))

    def plan(self, images: torch.Tensor, iterates: bool = False) -> dict[str, torch.Tensor]:
        """Run the VI module once per map: Q ``B x l_q x H x W``, V and R ``B x 1 x H x W``
        (and, for HJ-VIN, the margin l). ``iterates``: also ``q_iterates``, Q_1 .. Q_K stacked
        ``K x B x l_q x H x W`` (the plain loop; for the highway loss)."""
        reward = self.reward(images)
        margins = self.margins(images, reward)
        kept = [] if iterates else None
        if self.converge and not iterates and not torch.is_grad_enabled():
            q, v, ks = self.vi.until_stable(reward, self.k, margins, self.converge, self.fc.weight)
            self.planned_k = ks  # the K each map of the last plan stopped at
        else:
            q, v = self.vi(reward, self.k, margins, kept)
        out = {"q": q, "value": v, "reward": reward, **margins}
        if iterates:
            out["q_iterates"] = torch.stack(kept).view(len(kept), *q.shape)
        return out

    def logits_at(self, plan: dict, map_index: torch.Tensor, rows: torch.Tensor,
                  cols: torch.Tensor) -> torch.Tensor:
        """The head on a :meth:`plan`'s Q at S states only: ``S x 8``."""
        return self.fc(plan["q"][map_index, :, rows, cols])

    def logits_everywhere(self, plan: dict) -> torch.Tensor:
        """The head on a :meth:`plan`'s Q at every cell: ``B x 8 x H x W``."""
        return torch.einsum("bchw,ac->bahw", plan["q"], self.fc.weight)

    def forward(
        self, images: torch.Tensor, map_index: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor
    ) -> torch.Tensor:
        """Action logits ``S x 8`` at S states; state s lies on map ``map_index[s]``."""
        return self.logits_at(self.plan(images), map_index, rows, cols)

    def policy_logits(self, images: torch.Tensor) -> torch.Tensor:
        """Action logits at every cell, ``B x 8 x H x W``: the greedy policy of a whole map."""
        return self.logits_everywhere(self.plan(images))


@register_net
class VIN(Planner):
    """VIN (thesis 3.1, Tamar et al. 2016): h, r -> R; value iteration (eq. 2.3); fc on Q."""

    def __init__(self, k: int, l_h: int = 150, l_q: int = 10, w_init: str = "shift",
                 reward_init: str = "obstacle",
                 cell_reward: tuple[float, float, float] = (-10.0, 1.0, -0.5),
                 fc_init: str = "identity", w_form: str = "free", h_kernel: int = 3):
        super().__init__(ValueIteration(l_q, w_init, w_form), k, l_h, l_q, reward_init,
                         cell_reward, fc_init, h_kernel)


@register_net
class HJVIN(Planner):
    """HJ-VIN (thesis 3.3): the safety margin l is built from VIN's reward R.

    ``margin="thesis"``: l = theta * R, theta learnable. ``margin="calibrated"``: set from the
    stage-1 VIN's statistics before stage 2 (:func:`hjvin.imitation.transfer.calibrate_margin`), floored at
    ``l_floor``, with its zero level ``fixed`` (l = theta * (R - c), c set once) or ``learned``
    (l = theta * R + b). Why the literal form fails and the zero level must stay fixed:
    docs/method.md#the-margin. ``backup="reach_avoid"`` adds the goal margin
    g = kappa * (2 * goal - 1) from the goal channel (eq. 3.8); ``backup="robust"`` is the
    safety backup against the slip, ``"expected"`` under it with probability ``backup_slip``
    (:class:`HJValueIteration`). ``backup_slip`` is the slip the planner assumes, apart from
    the world's (``eval.slip``): the slip backups and the robust filter play against it.

    ``lam_schedule="anneal"``: lam_t = 1 - (1 - lam_start) * 0.5 ** (t / lam_halving_steps),
    capped at ``lam`` (the gap to 1 halves every ``lam_halving_steps`` training steps).
    ``margin_reward``: the margin from R (``full``) or from R without the goal (``no_goal``).
    """

    def __init__(self, k: int, l_h: int = 150, l_q: int = 10, w_init: str = "shift",
                 reward_init: str = "obstacle",
                 cell_reward: tuple[float, float, float] = (-10.0, 1.0, -0.5),
                 margin: str = "calibrated", zero_level: str = "fixed", theta_init: float = 1.0,
                 backup: str = "safety", failure_padding: bool = True, failure_gap: float = 1.0,
                 lam: float = 0.99, lam_schedule: str = "fixed", lam_start: float = 0.9,
                 lam_halving_steps: int = 2000, margin_reward: str = "full",
                 backup_slip: float = ASSUMED_SLIP, shield: str = NO_FILTER,
                 corner_cutting: bool = True, w_form: str = "free", fc_init: str = "identity",
                 h_kernel: int = 3):
        if shield != NO_FILTER:
            filter_named(shield, "model.shield")  # ValueError naming the choices
        if margin not in ("calibrated", "thesis"):
            raise ValueError(f"model.margin={margin!r}: must be calibrated or thesis")
        if zero_level not in ("fixed", "learned"):
            raise ValueError(f"model.zero_level={zero_level!r}: must be fixed or learned")
        if lam_schedule not in ("fixed", "anneal"):
            raise ValueError(f"model.lam_schedule={lam_schedule!r}: must be fixed or anneal")
        if margin_reward not in ("full", "no_goal"):
            raise ValueError(f"model.margin_reward={margin_reward!r}: must be full or no_goal")
        first_lam = lam if lam_schedule == "fixed" else min(lam_start, lam)
        super().__init__(HJValueIteration(l_q, w_init, backup, failure_padding, first_lam,
                                          backup_slip, w_form), k, l_h,
                         l_q, reward_init, cell_reward, fc_init, h_kernel)
        self.failure_gap = float(failure_gap)
        self.shield = shield
        self.corner_cutting = bool(corner_cutting)  # the world's rule the filter judges moves by
        self.margin = margin
        self.zero_level = zero_level
        self.margin_reward = margin_reward
        self.lam_schedule = (lam_schedule, float(lam), float(lam_start), int(lam_halving_steps))
        self.theta = nn.Parameter(torch.tensor(float(theta_init)))
        learn_b = margin == "calibrated" and zero_level == "learned"
        self.b = nn.Parameter(torch.tensor(0.0), requires_grad=learn_b)
        self.kappa = nn.Parameter(torch.tensor(1.0), requires_grad=backup == "reach_avoid")
        # calibrated margin only: c of the fixed form (set by the calibration, with b = -theta c)
        self.register_buffer("r_zero", torch.tensor(0.0))
        # calibrated margin only: l >= l_floor (< 0), set by the calibration; -inf: no floor
        self.register_buffer("l_floor", torch.tensor(float("-inf")))
        # calibration.source=fitted only: the margin reads conv(R, l_kernel), a FIT x FIT kernel
        # fitted to the obstacle channel, since a VIN's R need not sit on the cells it marks (R is
        # a 3x3 convolution of the input and its 3x3 q can read it a cell away); l_fitted False:
        # R itself
        self.register_buffer("l_kernel", torch.zeros(1, 1, FIT, FIT))
        self.register_buffer("l_fitted", torch.tensor(False))

    def lam_at(self, step: int) -> float:
        """lam after ``step`` training steps under the schedule."""
        schedule, lam, start, halving = self.lam_schedule
        if schedule == "fixed":
            return lam
        return float(min(1 - (1 - start) * 0.5 ** (step / halving), lam))

    def schedule(self, step: int) -> None:
        """Called before every training step (by the LightningModule)."""
        self.vi.lam.fill_(self.lam_at(step))

    def diagnostics(self) -> dict[str, torch.Tensor]:
        """Scalars worth watching in training: lam and the margin l = theta * R + bias."""
        return {**super().diagnostics(), "train/lam": self.vi.lam.detach(),
                "margin/theta": self.theta.detach(), "margin/bias": self.margin_bias().detach()}

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        for name, value in (("l_kernel", torch.zeros(1, 1, FIT, FIT)),
                            ("l_fitted", torch.tensor(False))):
            state_dict.setdefault(prefix + name, value)  # checkpoints from before the fitted margin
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

    def margin_source(self, images: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
        """The reward the margin l is built from: R itself (``margin_reward="full"``), or R of
        the map without its goal (``"no_goal"``). R is a 3x3 convolution of the obstacle and goal
        channels, so with ``full`` an obstacle next to the goal inherits some of the goal's
        reward and its l can turn positive: the obstacle counts as safe, right where detour
        starts lie (docs/method.md#the-goal-in-the-margin)."""
        if self.margin_reward == "full":
            return reward
        return self.reward(without_goal(images))

    def aligned(self, reward: torch.Tensor) -> torch.Tensor:
        """The reward the margin reads: R, or conv(R, l_kernel) where the calibration fitted one
        (replicate padding: the grid's edge reads its own border ring). R is a 3x3 convolution of
        the input, so undoing it takes a kernel a little wider than 3x3."""
        half = FIT // 2
        padded = torch.nn.functional.pad(reward, (half,) * 4, mode="replicate")
        # a select, not an `if`: reading the flag would sync a device (and fails on meta tensors)
        return torch.where(self.l_fitted, torch.nn.functional.conv2d(padded, self.l_kernel), reward)

    def margin_of(self, reward: torch.Tensor) -> torch.Tensor:
        """The margin l (thesis eq. 3.6) of a reward image, in the configured form."""
        reward = self.aligned(reward)
        if self.margin == "calibrated" and self.zero_level == "fixed":
            return torch.clamp(self.theta * (reward - self.r_zero), min=self.l_floor)
        if self.margin == "calibrated":
            return torch.clamp(self.theta * reward + self.b, min=self.l_floor)
        return self.theta * reward  # the thesis' l = theta * R

    def margins(self, images: torch.Tensor, reward: torch.Tensor) -> dict:
        l_margin = self.margin_of(self.margin_source(images, reward))
        goal = (images[:, 1:2] > 0).to(reward.dtype)
        goal_margin = self.kappa * (2 * goal - 1)
        # failure_gap below every margin of the map and below 0: leaving the grid is a failure
        pad = l_margin.detach().amin(dim=(2, 3), keepdim=True).clamp(max=0.0) - self.failure_gap
        return {"l": l_margin, "g": goal_margin, "pad": pad}

    # --- the safety filter (hjvin/filters, docs/method.md#the-safety-filter) ---

    def filter_margin(self, images: torch.Tensor) -> torch.Tensor:
        """The margin a filter reads (``B x 1 x H x W``, >= 0 safe): l of the map without its
        goal (an obstacle next to the goal cannot inherit the goal's reward there)."""
        return self.margin_of(self.reward(without_goal(images)))

    def safety_filter(self, kind: str, corner_cutting: bool | None = None) -> Filter:
        """The filter ``kind`` (:data:`hjvin.filters.FILTERS`) on this planner's margin, judged
        by the corner rule ``corner_cutting`` (default: the planner's own), assuming the slip its
        backup assumes."""
        cut = self.corner_cutting if corner_cutting is None else corner_cutting
        return filter_named(kind, "shield")(self.filter_margin, cut, self.vi.slip)

    def allowed_moves(self, images: torch.Tensor, kind: str | None = None,
                      corner_cutting: bool | None = None) -> torch.Tensor:
        """``B x A x H x W`` bool: the moves the filter of ``kind`` (default: the planner's own)
        allows at every cell, judged by the corner rule ``corner_cutting`` (default: its own)."""
        return self.safety_filter(kind or self.shield, corner_cutting).allowed(images)

    def forward(self, images: torch.Tensor, map_index: torch.Tensor, rows: torch.Tensor,
                cols: torch.Tensor, labels: torch.Tensor | None = None) -> torch.Tensor:
        """Action logits ``S x 8``; with the planner's own filter (``shield``), masked: the
        cross-entropy then runs over the allowed moves (the ``labels`` kept, see
        :func:`hjvin.filters.moves.mask_logits`)."""
        logits = super().forward(images, map_index, rows, cols)
        if self.shield == NO_FILTER:
            return logits
        allowed = self.allowed_moves(images)[map_index, :, rows, cols]
        return mask_logits(logits, allowed, labels)[0]

    def policy_logits(self, images: torch.Tensor, shield: str | None = None) -> torch.Tensor:
        """Logits at every cell, masked by the filter ``shield`` (default: the planner's own;
        ``"none"``: unfiltered)."""
        logits = super().policy_logits(images)
        kind = self.shield if shield is None else shield
        if kind == NO_FILTER:
            return logits
        return mask_logits(logits, self.allowed_moves(images, kind))[0]
