"""The experts that know the dynamics: exact dynamic programmes on the true map under slip p,
pure numpy and vectorised across maps (docs/method.md#experts-that-know-the-dynamics). The
metrics floor reads them for the robust oracle and the max-reach limit
(:mod:`hjvin.metrics.oracle`, :mod:`hjvin.metrics.limit`), the data floor to label splits
(``data.expert``).

**Slip.** The world's slip model (:meth:`World.outcome_table`, read here and nowhere re-coded):
with probability p the executed move is one of the two moves 45 degrees either side of the chosen
move a (p / 2 each, :attr:`World.slip_neighbours` a+ and a-), else a itself. The moves that
happen with positive probability, the disturbance's support, are

    O_p(a) = {a}            if p = 0
             {a, a+, a-}    if 0 < p < 1
             {a+, a-}       if p = 1

A move d from cell s is legal when :meth:`World.move_allowed` says so (it lands on a free cell
of the grid; without corner cutting a diagonal also needs both cells beside it free): exactly
the moves a rollout makes without a violation. Write s_d = s + delta_d.

**Why not the worst case.** The adversarial reach-avoid value of HJ with a disturbance (Fisac
et al. 2019, ``V = min(l, max_u min_d V(f(x, u, d)))`` with the goal as target),

    V(goal) = 1,  V(s) = max_a min_{d in O_p(a)} V(s_d)  (V = 0 after an illegal move),

is trivial here for p > 0: the outcomes of an action land on two or three distinct cells, so no
action forces landing on the one goal cell and its least fixed point is {goal}. The slip is a
random disturbance, not an adversary, so the robust safe set asks for what can be guaranteed
against every slip (never a violation) and for reaching the goal with probability 1.

**The robust safe set** S_p: the cells from which some policy never makes an illegal move,
whatever the slips, and reaches the goal with probability 1 (almost-sure reach-avoid). With
A_U(s) = {a : legal(s, d) and s_d in U for every d in O_p(a)} (the actions safe inside U), it
is the nested fixed point

    S_p = nu U . mu R . {goal} | { s in U : exists a in A_U(s), exists d in O_p(a): s_d in R }

the greatest U (safety: every outcome of the actions used stays legal and in U) equal to the
least R grown from the goal outward (reach: some outcome, not all, of a safe action gets
closer; the slips may push away). Computed by alternating the two: U starts as every free cell;
R = the cells of U that reach the goal in the graph of A_U's outcomes (breadth first from the
goal); U = R; until U repeats. At p = 0 it is every cell that can reach the goal.

**The robust policy** uses, in S_p off the goal, only actions of A_{S_p} (so no outcome ever
violates or leaves S_p) and among them minimises the expected path cost under slip p: the
stochastic shortest path value on S_p,

    J(goal) = 0,   J(s) = min_{a in A_{S_p}(s)} Q(s, a),   Q(s, a) = sum_{d in O_p(a)} w_d (c(d) + J(s_d))

(w: the outcomes' probabilities, 1 - p for a, p / 2 for each of a+ and a-; c: 1 straight,
sqrt 2 diagonal), by policy
iteration, each policy's J solved exactly (a linear system per map), from the breadth-first
policy of S_p (a safe action with an outcome one round nearer the goal: proper); the final
actions are those of least Q(s, a), ties within ``TIE_TOL`` to the first in the order
N S E W NE NW SE SW. Every move costs at least 1, so a policy that never reaches the goal has
infinite expected cost, and the minimiser (indeed any policy whose Q is less than 1 above the
least in every cell) reaches the goal with probability 1. At p = 0, J is the Dijkstra distance and
the policy the expert's. Outside S_p the oracle is the Dijkstra expert (its first optimal
action; 0 where it has none). A finite rollout horizon can still time out from S_p, but a
rollout from S_p never violates.

**The max-reach recursion** (docs/method.md#the-max-reach-limit): finite-horizon dynamic
programming per map, with k the moves left (g: the goal's indicator; for action a, the moves d
it executes with probability w_d under slip p, O_p(a), from the world's
:meth:`World.outcome_table`; v_d, s_d: :meth:`World.step`'s violation flag and the cell it
lands on):

    P_0 = g,  P_{k+1}(s) = g(s) + (1 - g(s)) max_a sum_d w_d (1 - v_d) P_k(s_d)

a*_{k+1}(s) is the maximising action, ties going to the one least likely to violate, and that
(time-varying) policy's violation probability is

    U_0 = 0,  U_{k+1}(s) = (1 - g(s)) sum_{d in O_p(a*)} w_d (v_d + (1 - v_d) U_k(s_d)).
"""

from __future__ import annotations

import numpy as np

from hjvin.worlds.experts import TIE_TOL, expert_policy, goal_distances, optimal_actions
from hjvin.worlds.gridworld import World, shift

TIE = 1e-12  # success probabilities this close count as a tie (the max-reach recursion)
MAP_CELLS = 1 << 18  # map cells handled together (up to ~400 bytes a cell)
SOLVE_FLOATS = 1 << 23  # float64 entries of the linear systems solved at once (64 MB)
PI_MAX_ROUNDS = 1000  # policy iteration settles in a handful of rounds; a guard


def slip_outcomes(world: World, p: float) -> np.ndarray:
    """``A x K`` actions: the moves executed with positive probability when each action is
    chosen, O_p(a) (K = 1 at p = 0, 3 for 0 < p < 1, 2 at p = 1): the support of
    :meth:`World.outcome_table`."""
    return world.outcome_table(p).support()


def map_chunks(obstacles: np.ndarray):
    n, h, w = obstacles.shape
    per = max(1, MAP_CELLS // (h * w))
    for lo in range(0, n, per):
        yield slice(lo, lo + per)


def _safe_actions(allowed: np.ndarray, inside: np.ndarray, outs: np.ndarray,
                  world: World) -> np.ndarray:
    """``N x A x H x W``: actions whose every outcome is legal and lands in ``inside``."""
    lands = {int(d): shift(inside, *map(int, world.deltas[d]), False) for d in np.unique(outs)}
    safe = np.empty(allowed.shape, dtype=bool)
    for a, row in enumerate(outs):
        ok = np.ones(inside.shape, dtype=bool)
        for d in row:
            ok = ok & allowed[:, int(d)] & lands[int(d)]
        safe[:, a] = ok
    return safe


def _safe_part(obstacles: np.ndarray, goals: np.ndarray, world: World, p: float):
    """:func:`robust_safe_set` of a few maps, with its safe-action table, the goal mask and a
    proper policy on it (a safe action with an outcome one breadth-first round nearer)."""
    n = len(obstacles)
    outs = slip_outcomes(world, p)
    allowed = world.move_allowed(obstacles)
    at_goal = np.zeros(obstacles.shape, dtype=bool)
    at_goal[np.arange(n), goals[:, 0], goals[:, 1]] = True
    inside = ~obstacles | at_goal
    moves = np.unique(outs)
    while True:
        safe = _safe_actions(allowed, inside, outs, world)
        reach, first = at_goal.copy(), np.zeros(obstacles.shape, dtype=np.int64)
        while True:  # breadth first from the goal over the outcomes of safe actions
            near = {int(d): shift(reach, *map(int, world.deltas[d]), False) for d in moves}
            grown = reach.copy()
            for a, row in enumerate(outs):
                hits = np.zeros(obstacles.shape, dtype=bool)
                for d in row:
                    hits |= near[int(d)]
                new = inside & safe[:, a] & hits & ~grown
                first[new] = a  # an action with an outcome in the last round's set
                grown |= new
            if np.array_equal(grown, reach):
                break
            reach = grown
        if np.array_equal(reach, inside):
            return inside, safe, at_goal, first
        inside = reach


def robust_safe_set(obstacles: np.ndarray, goals: np.ndarray, world: World,
                    p: float) -> np.ndarray:
    """S_p, ``N x H x W`` bool: the cells from which some policy never violates whatever the
    slips and reaches the goal with probability 1 (see the module docstring)."""
    goals = np.asarray(goals, dtype=np.int64)
    out = np.empty(obstacles.shape, dtype=bool)
    for part in map_chunks(obstacles):
        out[part] = _safe_part(obstacles[part], goals[part], world, p)[0]
    return out


def _expected_q(cost: np.ndarray, safe: np.ndarray, outs: np.ndarray, weights: np.ndarray,
                world: World) -> np.ndarray:
    """``N x A x H x W``: Q(s, a) = sum_d w_d (c(d) + J(s_d)), inf for unsafe actions."""
    moved = {int(d): shift(cost, *map(int, world.deltas[d]), np.inf) + world.costs[d]
             for d in np.unique(outs)}
    q = np.empty(safe.shape)
    for a, row in enumerate(outs):
        total = weights[0] * moved[int(row[0])]
        for wt, d in zip(weights[1:], row[1:], strict=True):
            total = total + wt * moved[int(d)]
        q[:, a] = np.where(safe[:, a], total, np.inf)
    return q


def _policy_costs(policy, inside, at_goal, outs, weights, world) -> np.ndarray:
    """The exact expected path cost of a proper ``policy`` that stays in ``inside``, ``N x H x
    W`` (inf outside): per map, the linear system J = c + P J on the cells of S_p off the
    goal, solved densely, maps batched (``SOLVE_FLOATS``)."""
    n, h, w = inside.shape
    unknown = (inside & ~at_goal).reshape(n, -1)
    local = np.cumsum(unknown, axis=1) - 1  # each unknown cell's row in its map's system
    count = unknown.sum(1)
    flat_policy = policy.reshape(n, -1)
    cost = np.where(inside, 0.0, np.inf).reshape(n, -1)
    lo = 0
    while lo < n:
        size = max(1, int(count[lo]))
        hi = lo + 1
        while hi < n and max(size, count[hi]) ** 2 * (hi + 1 - lo) <= SOLVE_FLOATS:
            size, hi = max(size, int(count[hi])), hi + 1
        m = hi - lo
        system = np.zeros((m, size, size))
        system[:, np.arange(size), np.arange(size)] = 1.0
        rhs = np.zeros((m, size))
        mi, cells = np.nonzero(unknown[lo:hi])
        rows, act = local[lo + mi, cells], flat_policy[lo + mi, cells]
        r, c = cells // w, cells % w
        for k, wt in enumerate(weights):
            d = outs[act, k]
            rhs[mi, rows] += wt * world.costs[d]
            dest = (r + world.deltas[d, 0]) * w + c + world.deltas[d, 1]  # on the grid: safe
            into = unknown[lo + mi, dest]
            np.add.at(system, (mi[into], rows[into], local[lo + mi[into], dest[into]]), -wt)
        solved = np.linalg.solve(system, rhs[..., None])[..., 0]
        cost[lo + mi, cells] = solved[mi, rows]
        lo = hi
    return cost.reshape(n, h, w)


def _cost_part(obstacles: np.ndarray, goals: np.ndarray, world: World, p: float):
    """:func:`robust_costs` of a few maps by policy iteration from the breadth-first policy
    (proper, so every evaluation is finite; each improvement stays proper), with the Q table
    of the final J and S_p."""
    inside, safe, at_goal, policy = _safe_part(obstacles, goals, world, p)
    table = world.outcome_table(p)
    outs, weights = table.moves, table.probs
    unknown = inside & ~at_goal
    for _ in range(PI_MAX_ROUNDS):
        cost = _policy_costs(policy, inside, at_goal, outs, weights, world)
        q = _expected_q(cost, safe, outs, weights, world)
        best = np.where(unknown, q.min(1), 0.0)
        now = np.where(unknown, np.take_along_axis(q, policy[:, None], 1)[:, 0], 0.0)
        better = unknown & (best < now - TIE_TOL * np.maximum(1.0, best))
        if not better.any():
            return cost, q, inside
        policy = np.where(better, q.argmin(1), policy)
    raise RuntimeError(f"robust_costs: policy iteration did not settle in {PI_MAX_ROUNDS} rounds")


def robust_costs(obstacles: np.ndarray, goals: np.ndarray, world: World, p: float) -> np.ndarray:
    """J: the least expected path cost to the goal under slip p using only actions safe in
    S_p, ``N x H x W`` float64 (inf outside S_p; see the module docstring)."""
    goals = np.asarray(goals, dtype=np.int64)
    out = np.empty(obstacles.shape)
    for part in map_chunks(obstacles):
        out[part] = _cost_part(obstacles[part], goals[part], world, p)[0]
    return out


def robust_choices(obstacles: np.ndarray, goals: np.ndarray, world: World, p: float):
    """The oracle's action at every cell (``N x H x W`` int64) and the actions tied with it
    (``N x A x H x W`` bool): inside S_p off the goal, the safe actions of least Q(s, a) (within
    ``TIE_TOL``; the action is the first of them), elsewhere the Dijkstra expert's first optimal
    action (0 where it has none) and its optimal set."""
    goals = np.asarray(goals, dtype=np.int64)
    out = np.empty(obstacles.shape, dtype=np.int64)
    ties = np.empty((len(obstacles), world.n_actions) + obstacles.shape[1:], dtype=bool)
    for part in map_chunks(obstacles):
        obs, gl = obstacles[part], goals[part]
        cost, q, inside = _cost_part(obs, gl, world, p)
        least = q <= q.min(1, keepdims=True) + TIE_TOL
        robust_action = least.argmax(1)  # first of the least
        expert_dist, allowed = goal_distances(obs, gl, world)
        opt = optimal_actions(expert_dist, allowed)
        expert = np.maximum(expert_policy(opt), 0)
        robust = inside & (cost > 0)
        out[part] = np.where(robust, robust_action, expert)
        ties[part] = np.where(robust[:, None], least, opt)
    return out, ties


def robust_policy(obstacles: np.ndarray, goals: np.ndarray, world: World, p: float) -> np.ndarray:
    """The oracle's action at every cell, ``N x H x W`` int64: the least expected cost safe
    action inside S_p, the Dijkstra expert outside it (see the module docstring)."""
    return robust_choices(obstacles, goals, world, p)[0]


def step_table(obstacles: np.ndarray, world: World):
    """Every (map, action, cell) through :meth:`World.step`: the flat cell it ends on and its
    violation flag, each ``N x A x (H W)``."""
    n, h, w = obstacles.shape
    a_count = len(world.deltas)
    m, a, r, c = (x.ravel() for x in np.meshgrid(np.arange(n), np.arange(a_count), np.arange(h),
                                                 np.arange(w), indexing="ij"))
    new, violation = world.step(obstacles, m, np.stack([r, c], 1), a)
    shape = (n, a_count, h * w)
    return (new[:, 0] * w + new[:, 1]).reshape(shape), violation.reshape(shape)


def max_reach_values(obstacles: np.ndarray, goals: np.ndarray, world: World, p: float,
                     k_max: int):
    """Yield ``(k, P_k, U_k, Q^P_k, Q^U_k, a*_k)`` for k = 1 .. ``k_max`` on a few maps: the
    module's recursion with each action's success and violation probabilities with k moves left
    (Q^P_k, Q^U_k, ``N x A x (H W)``: sum_d w_d (1 - v_d) P_{k-1}(s_d), and likewise for U),
    whose best (a*_k: :func:`max_reach_steps`' tie rule) give P_k and U_k (``N x (H W)``)."""
    table = world.outcome_table(p)
    n, h, w = obstacles.shape
    dest, viol = step_table(obstacles, world)  # N x A x HW
    outs, weights = table.moves, table.probs  # A x D, D
    goal = np.zeros((n, h * w))
    goal[np.arange(n), goals[:, 0].astype(np.int64) * w + goals[:, 1]] = 1.0
    legal = ~viol
    wt = weights[None, None, :, None]
    success, violation = goal.copy(), np.zeros((n, h * w))
    for k in range(1, k_max + 1):
        # each move's landing value once (N x A x HW), then each action's mix of its outcomes
        land_s = np.where(legal, np.take_along_axis(success[:, None, :], dest, 2), 0.0)
        land_u = np.where(legal, np.take_along_axis(violation[:, None, :], dest, 2), 1.0)
        q_success = (land_s[:, outs] * wt).sum(2)
        q_violation = (land_u[:, outs] * wt).sum(2)
        best = q_success.max(1, keepdims=True)
        tied = q_success >= best - TIE
        action = np.where(tied, q_violation, np.inf).argmin(1)  # N x HW
        chosen = np.take_along_axis(q_violation, action[:, None], 1)[:, 0]
        success = goal + (1 - goal) * best[:, 0]
        violation = (1 - goal) * chosen
        yield k, success, violation, q_success, q_violation, action


def max_reach_steps(obstacles: np.ndarray, goals: np.ndarray, world: World, p: float,
                    k_max: int, keep_policy: bool = False):
    """Yield ``(k, P_k, U_k, a*_k)`` for k = 0 .. ``k_max`` on a few maps (each ``N x (H W)``;
    a*_0 is None, and every a*_k is None unless ``keep_policy``): the module's recursion, a*_k
    the maximising action, ties within ``TIE`` to the least likely to violate, then the first."""
    n, h, w = obstacles.shape
    goal = np.zeros((n, h * w))
    goal[np.arange(n), goals[:, 0].astype(np.int64) * w + goals[:, 1]] = 1.0
    yield 0, goal, np.zeros((n, h * w)), None
    for k, success, violation, _, _, action in max_reach_values(obstacles, goals, world, p, k_max):
        yield k, success, violation, action if keep_policy else None
