"""The grid computations of the safety filters (docs/method.md#the-safety-filter), torch only, so
that the same code runs inside a network on any device: which moves a safety value S blocks, its
discriminating kernel (plain and robust), the one-step risk of an action under a slip, path costs
over the safe map, and the masking of logits. The filters themselves, one class each, are in
:mod:`hjvin.filters`.

A move is blocked when it lands on a cell with S < 0, off the grid, or (without corner cutting)
squeezes diagonally past a cell with S < 0: the world's own rules with S < 0 read as an
obstacle (:meth:`hjvin.worlds.gridworld.World.move_allowed`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from hjvin.worlds.gridworld import World

RISK_TIE = 1e-9  # risks this close count as equal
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


def mask_logits(logits: torch.Tensor, allowed: torch.Tensor,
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
