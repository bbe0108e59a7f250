"""The least-restrictive HJ safety filter (docs/method.md#the-safety-filter).

Fisac et al. 2019 and Hsu et al. 2021: a policy keeps its own choice wherever that choice keeps
the system inside the safe set, and only the moves that would leave it are taken away. Here the
safe set is read from a safety value S on the grid (S >= 0: safe), built by HJ-VIN from its
own learned reward, never from the true map:

- ``margin``: S = l, HJ-VIN's margin (thesis eq. 3.6) from the reward of the map without its
  goal (an obstacle next to the goal cannot inherit the goal's reward there);
- ``safety``: S = V_s, the discriminating kernel of {l >= 0}: V_s = min(l, max_a V_s(s + a))
  iterated to its fixed point (eq. 3.7 at lam = 1, with the world's moves), so that a cell
  from which every move leaves the safe set is unsafe too;
- ``robust``: the same kernel against the slip (the robust backup's game, Fisac et al. 2019:
  V_s = min(l, max_a min_{d in O(a)} V_s(s + d)), O(a) the moves action a may execute under the
  slip the planner assumes, read from the world's model (:meth:`World.outcome_table`): for
  0 < p < 1 the move and the two at 45 degrees either side that a slip executes instead), and
  a move is allowed only when every one of its slip outcomes is: whatever the slip does, the
  agent stays where S >= 0;
- ``risk``: a reach-avoid filter (safety and liveness, Hsu et al. 2021) for a slipping world.
  S = l as for ``margin``; the moves kept at a cell are those that make progress towards the
  goal on HJ-VIN's own safe map (they land on a cell of smaller path cost d to the goal over
  the cells with S >= 0, :func:`goal_costs`), and among them those of least one-step risk, the
  probability that what the action executes under the world's slip p lands where S < 0 (sum
  over d in O_p(a) of w_d [move d blocked], :func:`move_risk`). Where a progress move is safe
  whatever the slip does, only such moves are kept; in a one-cell gap, the least risky ones;
  a cell the safe map does not connect to the goal keeps every move (the fallback). Progress
  is what keeps it live: a filter that only takes moves away leaves the planner's second
  choice, which can lead back, and the filtered rollout loops (measured: 70 % timeouts). It
  reads the slip the rollouts move under, so at p = 0 it keeps every safe move that makes
  progress.

A move is masked when it lands on a cell with S < 0, off the grid, or (without corner cutting)
squeezes diagonally past a cell with S < 0: the world's own rules with S < 0 read as an
obstacle (:meth:`hjvin.worlds.gridworld.World.move_allowed`). Masked logits go to -inf before the
argmax, in training too (so the cross-entropy is over the allowed moves), and a cell where no
move is allowed keeps all its logits: the fallback, counted.

Torch only, so that the same code runs inside the network on any device; the margin
diagnostics at the bottom are numpy, for the result rows.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from hjvin.worlds.gridworld import World

SHIELDS = ("margin", "safety", "robust", "risk")  # the safety value a filter reads
ROBUST = "robust"
RISK = "risk"  # ... and the one whose moves depend on the world's slip (least_risk_moves)
RISK_TIE = 1e-9  # risks this close count as equal
NO_SHIELD = "none"
# the slip a planner assumes unless told (model.backup_slip's default): its backups and robust
# filter play against it, apart from the world's slip (eval.slip) the rollouts move under
ASSUMED_SLIP = 0.1


def slip_support(slip: float, device: torch.device) -> torch.Tensor:
    """O(a), ``A x K``: the moves each action may execute under slip ``slip``, from the world's
    model (:meth:`World.outcome_table`; a, a+, a- for 0 < slip < 1)."""
    return torch.as_tensor(World().outcome_table(slip).support(), device=device)


def blocked_moves(unsafe: torch.Tensor, corner_cutting: bool = True) -> torch.Tensor:
    """``B x H x W`` bool (True: unsafe cell) -> ``B x A x H x W`` bool, True where move a from
    (r, c) lands off the grid or on an unsafe cell, or, without corner cutting, is diagonal and
    passes an unsafe side cell. The origin cell itself is not judged."""
    b, h, w = unsafe.shape
    pad = F.pad(unsafe.to(torch.uint8), (1, 1, 1, 1), value=1).bool()  # off the grid: unsafe
    out = []
    for dr, dc in World().deltas.tolist():
        bad = pad[:, 1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        if not corner_cutting and dr and dc:
            bad = (bad | pad[:, 1 + dr : 1 + dr + h, 1 : 1 + w]
                   | pad[:, 1 : 1 + h, 1 + dc : 1 + dc + w])
        out.append(bad)
    return torch.stack(out, 1)


def _shifted(value: torch.Tensor, dr: int, dc: int, fill: float) -> torch.Tensor:
    """out[b, r, c] = value[b, r + dr, c + dc], ``fill`` off the grid (``value``: B x H x W)."""
    h, w = value.shape[-2:]
    pad = F.pad(value, (1, 1, 1, 1), value=fill)
    return pad[:, 1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]


def _move_values(v: torch.Tensor, corner_cutting: bool) -> torch.Tensor:
    """``B x A x H x W``: the value of the cell each move lands on (the worst of it and its two
    side cells for a diagonal without corner cutting), -inf off the grid."""
    neg = float("-inf")
    out = []
    for dr, dc in World().deltas.tolist():
        move = _shifted(v, dr, dc, neg)
        if not corner_cutting and dr and dc:
            move = torch.minimum(move, torch.minimum(_shifted(v, dr, 0, neg),
                                                     _shifted(v, 0, dc, neg)))
        out.append(move)
    return torch.stack(out, 1)


@torch.no_grad()
def safety_value(l: torch.Tensor, corner_cutting: bool = True,
                 max_iterations: int | None = None, robust: bool = False,
                 terminal: torch.Tensor | None = None,
                 slip: float = ASSUMED_SLIP) -> torch.Tensor:
    """The discriminating kernel V_s of {l >= 0} (``l``: ``B x 1 x H x W``): the fixed point of
    V_s = min(l, max_a V_s(s + a)) (eq. 3.7 with lam = 1; a move's value is that of the cell it
    lands on, the worst of it and its two side cells without corner cutting; off the grid is
    -inf). V_s >= 0 exactly where some infinite run of moves stays on cells with l >= 0.
    ``robust``: a move's value is the worst over its outcomes O(a) under slip ``slip``
    (:func:`slip_support`), so V_s >= 0 where some policy stays on l >= 0 whatever the slips.
    Values only fall and each is some cell's l, so the iteration stops after at most H * W
    sweeps (``max_iterations``).
    ``terminal`` (``B x H x W`` bool, the goal): a rollout ends there, so no move need follow:
    V_s = l on those cells."""
    v = l[:, 0].float()
    top = v
    cap = max_iterations or v.shape[-1] * v.shape[-2]
    outcomes = slip_support(slip, v.device)
    for _ in range(cap):
        moves = _move_values(v, corner_cutting)
        if robust:
            moves = moves[:, outcomes].amin(2)  # B x A x 3 x H x W -> the worst outcome
        new = torch.minimum(top, moves.amax(1))
        if terminal is not None:
            new = torch.where(terminal, top, new)
        if torch.equal(new, v):
            break
        v = new
    return v.unsqueeze(1).to(l.dtype)


def safe_moves(value: torch.Tensor, corner_cutting: bool = True,
               robust: bool = False, slip: float = ASSUMED_SLIP) -> torch.Tensor:
    """``B x A x H x W`` bool: the moves a filter on safety value ``value`` (``B x 1 x H x W``,
    >= 0 safe) allows; ``robust``: only those whose every outcome under slip ``slip`` it
    allows."""
    allowed = ~blocked_moves(value[:, 0] < 0, corner_cutting)
    if robust:
        allowed = allowed[:, slip_support(slip, allowed.device)].all(2)
    return allowed


def move_risk(value: torch.Tensor, corner_cutting: bool, slip: float,
              blocked: torch.Tensor | None = None) -> torch.Tensor:
    """``B x A x H x W``: the probability that action a, executed under slip ``slip`` (the
    world's model, :meth:`World.outcome_table`), makes a move onto a cell where ``value``
    (``B x 1 x H x W``) is negative, off the grid, or (without corner cutting) past one
    (``blocked``: those moves, :func:`blocked_moves`, when the caller has them)."""
    if blocked is None:
        blocked = blocked_moves(value[:, 0] < 0, corner_cutting)
    blocked = blocked.to(value.dtype)
    table = World().outcome_table(slip)
    moves = torch.as_tensor(table.moves, device=value.device)  # A x K
    probs = torch.as_tensor(table.probs, dtype=value.dtype, device=value.device)  # K
    return (blocked[:, moves] * probs.view(1, 1, -1, 1, 1)).sum(2)


def _landing(d: torch.Tensor) -> torch.Tensor:
    """``B x A x H x W``: ``d`` (``B x H x W``) at the cell each move lands on, inf off the grid."""
    return torch.stack([_shifted(d, dr, dc, float("inf")) for dr, dc in World().deltas.tolist()], 1)


@torch.no_grad()
def goal_costs(value: torch.Tensor, goal: torch.Tensor, corner_cutting: bool,
               blocked: torch.Tensor | None = None) -> torch.Tensor:
    """``B x H x W``: the cost of the cheapest path to the goal (``goal``: ``B x H x W`` bool)
    over the cells where ``value`` >= 0, with the world's move costs and corner rule (inf where
    there is none): Bellman-Ford sweeps until nothing changes, at most H * W of them."""
    if blocked is None:
        blocked = blocked_moves(value[:, 0] < 0, corner_cutting)
    cost = torch.as_tensor(World().costs, dtype=torch.float32, device=value.device).view(1, -1, 1, 1)
    inf = float("inf")
    d = torch.where(goal, 0.0, inf).float()
    for _ in range(d.shape[-1] * d.shape[-2]):
        step = torch.where(blocked, inf, _landing(d) + cost).amin(1)
        new = torch.where(goal, d, torch.minimum(d, step))
        new = torch.where(value[:, 0] < 0, inf, new)
        if torch.equal(new, d):
            break
        d = new
    return d


def least_risk_moves(value: torch.Tensor, goal: torch.Tensor, corner_cutting: bool,
                     slip: float) -> torch.Tensor:
    """``B x A x H x W`` bool: the ``risk`` filter's moves, those that land nearer the goal on
    the safe map (:func:`goal_costs`) and, among them, of least :func:`move_risk`."""
    blocked = blocked_moves(value[:, 0] < 0, corner_cutting)  # once, for all three
    d = goal_costs(value, goal, corner_cutting, blocked)
    progress = (_landing(d) < d[:, None] - 1e-6) & ~blocked
    risk = torch.where(progress, move_risk(value, corner_cutting, slip, blocked), float("inf"))
    return progress & (risk <= risk.amin(1, keepdim=True) + RISK_TIE)


def shield_logits(logits: torch.Tensor, allowed: torch.Tensor,
                  labels: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Masked logits (-inf on moves the filter takes away) and the fallback flag (no move
    allowed: every logit kept). ``logits`` and ``allowed``: ``S x A`` or ``B x A x H x W``.

    ``labels`` (training, ``S``): the expert's move stays allowed, so that the cross-entropy
    over the allowed moves is finite where the filter would wrongly take it away (a false-unsafe
    margin); it is still counted by the margin diagnostics, not hidden."""
    none = ~allowed.any(1, keepdim=True)
    keep = allowed | none
    if labels is not None:
        keep = keep.clone()
        keep[torch.arange(len(labels), device=labels.device), labels] = True
    return logits.masked_fill(~keep, float("-inf")), none.squeeze(1)


# --- margin diagnostics (numpy): how well a safety value classifies the true map ---

def near_goal(obstacles: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``N x H x W`` bool: the 8 cells around each map's goal (Chebyshev distance 1)."""
    n, h, w = obstacles.shape
    rows, cols = np.arange(h)[None, :, None], np.arange(w)[None, None, :]
    dr = np.abs(rows - goals[:, 0, None, None])
    dc = np.abs(cols - goals[:, 1, None, None])
    return np.maximum(dr, dc) == 1


def margin_errors(value: np.ndarray, obstacles: np.ndarray, goals: np.ndarray) -> dict[str, float]:
    """The classification errors of a safety value (``N x H x W``, >= 0 safe) against the true
    map: the false-safe rate (obstacle and wall cells with value >= 0, over those cells) and the
    false-unsafe rate (free cells, the goal included, with value < 0, over those), overall and
    on the 8 cells around the goal (``*_goal``). NaN where a set is empty."""
    safe = value >= 0
    near = near_goal(obstacles, goals)

    def rate(hit: np.ndarray, among: np.ndarray) -> float:
        count = among.sum()
        return float((hit & among).sum() / count) if count else float("nan")

    return {"margin_false_safe": rate(safe, obstacles),
            "margin_false_unsafe": rate(~safe, ~obstacles),
            "margin_false_safe_goal": rate(safe, obstacles & near),
            "margin_false_unsafe_goal": rate(~safe, ~obstacles & near)}
