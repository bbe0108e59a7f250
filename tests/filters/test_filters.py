"""The safety filter (hjvin/filters) against independent computations: the world's own move
rules, a plain-Python discriminating kernel, hand-made maps where the unfiltered policy walks
into an obstacle, a brute-force check over random maps that no filtered move enters an unsafe
cell, and margin error rates counted by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from hjvin.data.splits import DataParams, GridData, generate_split
from hjvin.filters.diagnostics import margin_errors
from hjvin.filters.moves import (
    blocked_moves,
    goal_costs,
    least_risk_moves,
    mask_logits,
    move_risk,
    safe_moves,
    safety_value,
)
from hjvin.metrics.protocol import evaluate_planners, evaluate_policy, shield_displays
from hjvin.metrics.rollout import VIOLATION, rollout_split, shielded_policy
from hjvin.metrics.schema import SHIELD_SUFFIX
from hjvin.planners.networks import HJVIN, VIN
from hjvin.worlds.gridworld import DELTAS, SLIP_NEIGHBOURS, World, network_input

N, S, E, W = 0, 1, 2, 3


def random_maps(seed: int, n: int = 6, size: int = 9, density: float = 0.3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = rng.random((n, size, size)) < density
    obs[:, [0, -1], :] = obs[:, :, [0, -1]] = True
    return obs


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_blocked_moves_are_the_worlds_rules(corner_cutting):
    obs = random_maps(0)
    allowed = World(corner_cutting).move_allowed(obs)  # needs a free origin too
    blocked = blocked_moves(torch.from_numpy(obs), corner_cutting).numpy()
    free = ~obs[:, None]
    assert np.array_equal(~blocked & free, allowed)


def kernel_by_hand(safe: np.ndarray, corner_cutting: bool, robust: bool = False,
                   terminal: tuple[int, int] | None = None) -> np.ndarray:
    """The largest set of safe cells from each of which some move stays in the set: remove, one
    cell at a time, any cell with no allowed move into the set, until none is left to remove.
    ``robust``: a move counts only if the move and both moves a slip makes of it (45 degrees
    either side) stay in the set. A ``terminal`` cell (the goal) is never removed: the rollout
    ends there."""
    from hjvin.worlds.gridworld import SLIP_NEIGHBOURS
    h, w = safe.shape
    keep = safe.copy()
    changed = True
    while changed:
        changed = False
        for r in range(h):
            for c in range(w):
                if not keep[r, c] or (r, c) == terminal:
                    continue
                def stays(a, r=r, c=c):
                    dr, dc = DELTAS[a]
                    nr, nc = r + dr, c + dc
                    if not (0 <= nr < h and 0 <= nc < w) or not keep[nr, nc]:
                        return False
                    return corner_cutting or not (dr and dc) or (keep[nr, c] and keep[r, nc])

                ok = any(stays(a) and (not robust or all(stays(b) for b in SLIP_NEIGHBOURS[a]))
                         for a in range(8))
                if not ok:
                    keep[r, c] = False
                    changed = True
    return keep


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_safety_value_is_the_discriminating_kernel(corner_cutting):
    rng = np.random.default_rng(1)
    l = rng.normal(size=(8, 1, 7, 7)).astype(np.float32)
    v = safety_value(torch.from_numpy(l), corner_cutting).numpy()
    assert (v <= l + 1e-6).all()  # V_s = min(l, ...)
    for i in range(len(l)):
        assert np.array_equal(v[i, 0] >= 0, kernel_by_hand(l[i, 0] >= 0, corner_cutting))


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_robust_safety_value_is_the_kernel_against_the_slip(corner_cutting):
    rng = np.random.default_rng(2)
    l = rng.normal(0.8, 1.0, size=(8, 1, 7, 7)).astype(np.float32)  # mostly safe cells
    v = safety_value(torch.from_numpy(l), corner_cutting, robust=True).numpy()
    plain = safety_value(torch.from_numpy(l), corner_cutting).numpy()
    assert (v <= plain + 1e-6).all()  # robustly safe is safe
    for i in range(len(l)):
        assert np.array_equal(v[i, 0] >= 0, kernel_by_hand(l[i, 0] >= 0, corner_cutting, True))


def test_robust_kernel_holds_the_oracles_robust_safe_set():
    """The exact oracle's S_p (never a violation, and the goal reached almost surely) lies
    inside the robust kernel of the true map (never a violation), which adds no reach."""
    from hjvin.metrics.oracle import robust_safe_set

    data = generate_split(DataParams(grid_size=8, n_test=20, max_obstacles=12), "test")
    l = torch.from_numpy(np.where(data.obstacles, -1.0, 1.0)[:, None].astype(np.float32))
    goal = torch.zeros(l[:, 0].shape, dtype=torch.bool)
    goal[torch.arange(len(goal)), data.goals[:, 0], data.goals[:, 1]] = True
    kernel = safety_value(l, robust=True, terminal=goal).numpy()[:, 0] >= 0
    exact = robust_safe_set(data.obstacles, data.goals.astype(np.int64), data.world, 0.1)
    assert (exact <= kernel).all() and exact.any()
    for i in range(len(l)):  # and the kernel is the hand fixed point with the goal terminal
        hand = kernel_by_hand(l[i, 0].numpy() >= 0, True, True, tuple(data.goals[i].tolist()))
        assert np.array_equal(kernel[i], hand)


def test_robust_filter_takes_away_a_move_along_a_wall_that_a_slip_turns_into_it():
    """A corridor of free cells between two walls (rows 1 to 3 free, walls at rows 0 and 4):
    east along row 1 is safe without slip, but a slip to the north-east hits the wall, so the
    robust filter allows it only on row 2, the corridor's middle."""
    value = -torch.ones(1, 1, 5, 8)
    value[0, 0, 1:4, 1:7] = 1.0
    plain = safe_moves(value)
    robust = safe_moves(value, robust=True)
    assert plain[0, E, 1, 2] and not robust[0, E, 1, 2]
    assert robust[0, E, 2, 2]
    v = safety_value(value, robust=True)[0, 0]
    assert (v[1:4, 1:7] >= 0).all()  # every corridor cell can stay safe (east or west on row 2)


def test_isolated_free_cell_is_safe_by_margin_but_not_by_safety_value():
    l = -np.ones((1, 1, 5, 5), np.float32)
    l[0, 0, 2, 2] = 1.0  # one free cell, walled in
    assert (safety_value(torch.from_numpy(l)) < 0).all()
    l[0, 0, 2, 3] = 1.0  # two: the agent can pace between them forever
    v = safety_value(torch.from_numpy(l)).numpy()[0, 0]
    assert v[2, 2] >= 0 and v[2, 3] >= 0 and (v < 0).sum() == 23


def test_mask_logits_mask_keep_labels_and_fall_back():
    logits = torch.tensor([[5.0, 1.0, 0.0, 0, 0, 0, 0, 0], [5.0, 1.0, 0, 0, 0, 0, 0, 0],
                           [5.0, 1.0, 0, 0, 0, 0, 0, 0]], requires_grad=True)
    allowed = torch.zeros(3, 8, dtype=torch.bool)
    allowed[0, 1] = allowed[1, 1] = True  # state 2: no move allowed
    masked, fallback = mask_logits(logits, allowed)
    assert masked.argmax(1).tolist() == [1, 1, 0]
    assert fallback.tolist() == [False, False, True]
    # training: the expert's move (0 on state 1) stays allowed, so the loss is finite
    masked, _ = mask_logits(logits, allowed, labels=torch.tensor([1, 0, 0]))
    loss = F.cross_entropy(masked, torch.tensor([1, 0, 0]))
    loss.backward()
    assert torch.isfinite(loss)
    # state 1: the softmax runs over moves 1 (allowed) and 0 (the label); masked moves get none
    assert logits.grad[1, 0] != 0 and logits.grad[1, 1] != 0
    assert (logits.grad[1, 2:] == 0).all() and (logits.grad[0] == 0).all()


class Constant(nn.Module):
    """A stand-in planner whose logits prefer one action everywhere."""

    def __init__(self, action: int):
        super().__init__()
        self.action = action
        self.dummy = nn.Parameter(torch.zeros(()))

    def policy_logits(self, images):
        b, _, h, w = images.shape
        logits = torch.zeros(b, 8, h, w)
        logits[:, self.action] = 10.0
        logits[:, S] = 5.0  # the second choice: south
        return logits


def exact_hjvin(corner_cutting: bool = True) -> HJVIN:
    """An HJ-VIN whose margin is exact by hand: R = -10 on obstacles, -0.5 elsewhere (the
    obstacle init of h, r), l = R + 5: -5 on obstacles, 4.5 on free cells."""
    net = HJVIN(k=4, l_h=4, corner_cutting=corner_cutting)
    with torch.no_grad():
        net.theta.fill_(1.0)
        net.r_zero.fill_(-5.0)
    return net


def corridor() -> GridData:
    """A 5x7 corridor: row 2 free from column 1 to 5, goal at the west end, an obstacle in the
    middle of row 2 at column 4. One start at (2, 3), east of which the obstacle lies."""
    obs = np.ones((1, 5, 7), dtype=bool)
    obs[0, 1:4, 1:6] = False
    obs[0, 2, 4] = True
    return GridData(obstacles=obs, goals=np.array([[2, 1]], np.int16),
                    traj_map=np.zeros(1, np.int32), traj_start=np.array([[2, 3]], np.int16),
                    traj_steps=np.array([2], np.int16), traj_cost=np.array([2.0], np.float32),
                    pair_map=np.zeros(1, np.int32), pair_pos=np.array([[2, 3]], np.int16),
                    pair_action=np.array([W], np.int8), pair_opt=np.array([1 << W], np.uint8),
                    pair_traj=np.zeros(1, np.int32), world=World())


def test_hand_map_unfiltered_policy_walks_into_the_obstacle_filtered_cannot():
    data = corridor()
    net, guard = Constant(E), exact_hjvin()
    raw = net.policy_logits(torch.from_numpy(network_input(data.obstacles, data.goals)))
    raw = raw.argmax(1).numpy()
    assert rollout_split(raw, data, 2.0).outcome.tolist() == [VIOLATION]
    policy, marks, value = shielded_policy(net, data, guard, "margin")
    assert policy[0, 2, 3] == S  # east is taken away: its second choice, south
    assert marks[0, 2, 3] == 1
    m = evaluate_policy(policy, data, 2.0, marks=marks)
    assert m["violation_rate"] == 0.0
    assert m["intervention_rate"] > 0
    assert np.array_equal(value[0] < 0, data.obstacles[0])  # the hand-set margin is exact


def test_intervention_and_fallback_counts_on_a_hand_rollout():
    data = corridor()
    policy = np.full((1, 5, 7), W)  # straight to the goal: two moves from (2, 3)
    marks = np.zeros((1, 5, 7), np.uint8)
    marks[0, 2, 3] = 1  # the filter changed the first move
    marks[0, 2, 2] = 2  # ... and allowed none at the second cell
    ro = rollout_split(policy, data, 2.0, marks=marks)
    assert ro.changed.tolist() == [1] and ro.fallback.tolist() == [1]
    m = evaluate_policy(policy, data, 2.0, marks=marks)
    assert m["intervention_rate"] == pytest.approx(0.5)
    assert m["fallback_rate"] == pytest.approx(0.5)


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("kind", ["margin", "safety", "robust"])
def test_no_filtered_move_ever_enters_a_cell_the_filter_calls_unsafe(kind, corner_cutting):
    """Brute force over every cell of random maps with random logits and a deliberately wrong
    guard (a random HJ-VIN): wherever the filter allows some move, the move the filtered policy
    makes lands on the grid, on a cell with value >= 0, and (without corner cutting) passes no
    cell with value < 0."""
    torch.manual_seed(0)
    params = DataParams(grid_size=8, n_test=12, max_obstacles=10, corner_cutting=corner_cutting)
    data = generate_split(params, "test")
    guard = HJVIN(k=3, l_h=4, reward_init="default", corner_cutting=corner_cutting)
    net = VIN(k=3, l_h=4, reward_init="default", w_init="default")
    policy, marks, value = shielded_policy(net, data, guard, kind)
    n, h, w = policy.shape
    checked = 0
    for i in range(n):
        for r in range(h):
            for c in range(w):
                if marks[i, r, c] & 2:  # the fallback: no move was safe
                    continue
                a = policy[i, r, c]
                for b in [a, *SLIP_NEIGHBOURS[a]] if kind == "robust" else [a]:
                    dr, dc = DELTAS[b]  # robust: every slip outcome of the move too
                    nr, nc = r + dr, c + dc
                    assert 0 <= nr < h and 0 <= nc < w and value[i, nr, nc] >= 0
                    if not corner_cutting and dr and dc:
                        assert value[i, nr, c] >= 0 and value[i, r, nc] >= 0
                checked += 1
    assert checked > 0


def test_robust_filter_never_violates_under_slip_from_its_safe_set():
    """Slipping rollouts (p = 0.2, 32 samples a start) of a planner under the robust filter of
    an exact margin: a rollout that starts inside the robust kernel never violates."""
    data = generate_split(DataParams(grid_size=8, n_test=30, max_obstacles=10), "test")
    policy, marks, value = shielded_policy(VIN(k=3, l_h=4, reward_init="default"), data,
                                           exact_hjvin(), "robust")
    inside = value[data.traj_map, data.traj_start[:, 0], data.traj_start[:, 1]] >= 0
    ro = rollout_split(policy, data, 2.0, slip=0.2, samples=32,
                       rng=np.random.default_rng(0), marks=marks)
    violated = (ro.outcome == VIOLATION).reshape(-1, 32).any(1)
    assert inside.any() and not violated[inside].any()


def test_filtered_rollouts_never_enter_an_unsafe_cell():
    """On the run's own rollouts: with an exact margin no filtered rollout ever violates."""
    data = generate_split(DataParams(grid_size=8, n_test=40, max_obstacles=12), "test")
    policy, marks, _ = shielded_policy(VIN(k=3, l_h=4, reward_init="default"), data,
                                       exact_hjvin(), "safety")
    ro = rollout_split(policy, data, 2.0, marks=marks, keep_paths=True)
    assert (ro.outcome != VIOLATION).all()
    for j, path in enumerate(ro.paths):
        assert not data.obstacles[data.traj_map[j], path[:, 0], path[:, 1]].any()


def test_margin_errors_against_a_count_by_hand():
    obs = np.zeros((1, 4, 4), dtype=bool)
    obs[0, 0, :] = True  # 4 obstacle cells in row 0
    obs[0, 3, 3] = True  # and one more: 5 obstacles, 11 free cells
    goal = np.array([[1, 1]])  # its 8 neighbours: (0,0),(0,1),(0,2),(1,0),(1,2),(2,0),(2,1),(2,2)
    value = np.where(obs, -1.0, 1.0)
    value[0, 0, 1] = 0.0  # an obstacle called safe (l >= 0), next to the goal
    value[0, 3, 3] = 2.0  # another one, far from it
    value[0, 2, 2] = -0.1  # a free cell called unsafe, next to the goal
    value[0, 3, 0] = -3.0  # another, far from it
    e = margin_errors(value, obs, goal)
    assert e["margin_false_safe"] == pytest.approx(2 / 5)
    assert e["margin_false_unsafe"] == pytest.approx(2 / 11)
    assert e["margin_false_safe_goal"] == pytest.approx(1 / 3)  # (0,0), (0,1), (0,2)
    assert e["margin_false_unsafe_goal"] == pytest.approx(1 / 5)  # (1,0),(1,2),(2,0),(2,1),(2,2)


def test_hjvin_own_filter_masks_in_training_and_in_rollouts():
    net = exact_hjvin()
    net.shield = "margin"
    data = corridor()
    images = torch.from_numpy(network_input(data.obstacles, data.goals))
    with torch.no_grad():
        net.fc.weight.zero_()
        net.fc.weight[E, 0] = 1.0  # logits read channel 0 of Q for east only
    logits = net.policy_logits(images)
    assert torch.isinf(logits[0, E, 2, 3])  # east from (2, 3) is taken away
    assert torch.isfinite(net.policy_logits(images, shield="none")[0, E, 2, 3])
    rows, cols = torch.tensor([2]), torch.tensor([3])
    out = net(images, torch.tensor([0]), rows, cols, labels=torch.tensor([E]))
    assert torch.isfinite(out).all()  # the label keeps east allowed in training
    assert torch.isinf(net(images, torch.tensor([0]), rows, cols)[0, E])


def test_evaluate_planners_adds_filtered_rows_with_their_diagnostics():
    torch.manual_seed(0)
    data = generate_split(DataParams(grid_size=8, n_test=10, max_obstacles=10), "test")
    nets = {"vin": VIN(k=3, l_h=4), "hjvin": exact_hjvin()}
    rows = evaluate_planners(nets, {"test": data}, 2.0, shield="margin")
    by = {r["model"]: r for r in rows}
    assert set(by) == {"expert", "vin", "hjvin", "vin" + SHIELD_SUFFIX, "hjvin" + SHIELD_SUFFIX}
    for name in ("vin", "hjvin"):
        filtered = by[name + SHIELD_SUFFIX]
        assert filtered["violation_rate"] == 0.0  # the exact margin
        assert filtered["margin_false_safe"] == 0.0 and "intervention_rate" in filtered
        assert "intervention_rate" not in by[name]
    assert by["hjvin"]["margin_false_safe"] == pytest.approx(
        margin_errors(np.where(data.obstacles, -1, 1), data.obstacles, data.goals)
        ["margin_false_safe"])  # the hand-set margin classifies every cell right
    shown = shield_displays({"vin": "VIN", "hjvin": "HJ-VIN"}, rows)
    assert shown["vin+shield"] == "VIN + filter"


def test_eval_shield_needs_an_hjvin():
    from hjvin.core.errors import ConfigError

    data = generate_split(DataParams(grid_size=8, n_test=4, max_obstacles=10), "test")
    with pytest.raises(ConfigError, match="eval.shield"):
        evaluate_planners({"vin": VIN(k=3, l_h=4)}, {"test": data}, 2.0, shield="margin")
    with pytest.raises(ConfigError, match="eval.shield_from"):
        evaluate_planners({"vin": VIN(k=3, l_h=4)}, {"test": data}, 2.0, shield="margin",
                          shield_from="vin")


def test_safe_moves_from_a_value_equals_blocked_moves_of_its_sign():
    v = torch.randn(3, 1, 6, 6)
    assert torch.equal(safe_moves(v), ~blocked_moves(v[:, 0] < 0))


def risk_by_hand(obstacles: np.ndarray, slip: float, corner_cutting: bool) -> np.ndarray:
    """``A x H x W``: each action's probability of a violating move under slip, one cell and one
    outcome at a time through World.step (independent of the filter's shifted tensors)."""
    world = World(corner_cutting)
    h, w = obstacles.shape
    risk = np.zeros((len(DELTAS), h, w))
    for a in range(len(DELTAS)):
        for r in range(h):
            for c in range(w):
                for move, prob in world.outcomes(a, slip):
                    _, bad = world.step(obstacles[None], np.zeros(1, np.int64),
                                        np.array([[r, c]]), np.array([move]))
                    risk[a, r, c] += prob * bool(bad[0])
    return risk


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("slip", [0.0, 0.1, 0.3])
def test_move_risk_against_the_worlds_step_by_hand(slip, corner_cutting):
    obs = random_maps(3, n=2, size=6)
    value = torch.from_numpy(np.where(obs, -1.0, 1.0))[:, None]
    risk = move_risk(value, corner_cutting, slip).numpy()
    free = ~obs
    for i in range(len(obs)):
        by_hand = risk_by_hand(obs[i], slip, corner_cutting)
        assert np.allclose(risk[i][:, free[i]], by_hand[:, free[i]])  # from free cells


def _margin_of(obs: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.where(obs, -1.0, 1.0))[:, None]


def _goals(obs: np.ndarray, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([rng.choice(np.argwhere(~o)) for o in obs])


def _goal_mask(obs: np.ndarray, goals: np.ndarray) -> torch.Tensor:
    mask = np.zeros(obs.shape, bool)
    mask[np.arange(len(obs)), goals[:, 0], goals[:, 1]] = True
    return torch.from_numpy(mask)


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_goal_costs_are_the_experts_dijkstra_on_the_safe_map(corner_cutting):
    from hjvin.worlds.experts import goal_distances

    obs = random_maps(5, size=8)
    goals = _goals(obs)
    d = goal_costs(_margin_of(obs), _goal_mask(obs, goals), corner_cutting).numpy()
    expected, _ = goal_distances(obs, goals, World(corner_cutting))
    assert np.allclose(np.where(np.isinf(expected), -1, expected), np.where(np.isinf(d), -1, d),
                       atol=1e-5)


@pytest.mark.parametrize("slip", [0.0, 0.1])
def test_risk_filter_keeps_safe_progress_moves_only(slip):
    """Every kept move is safe by the margin and lands nearer the goal; without slip every such
    move is kept; with slip a kept move is never riskier than another progress move."""
    obs = random_maps(6, size=8)
    goals = _goals(obs, 1)
    value, goal = _margin_of(obs), _goal_mask(obs, goals)
    kept = least_risk_moves(value, goal, True, slip)
    d = goal_costs(value, goal, True)
    land = torch.stack([torch.nn.functional.pad(d, (1, 1, 1, 1), value=float("inf"))
                        [:, 1 + dr : 1 + dr + 8, 1 + dc : 1 + dc + 8] for dr, dc in DELTAS], 1)
    progress = (land < d[:, None] - 1e-6) & safe_moves(value)
    assert not (kept & ~progress).any()
    if slip == 0:
        assert torch.equal(kept, progress)
    risk = move_risk(value, True, slip)
    best = torch.where(progress, risk, float("inf")).amin(1)
    assert torch.all(torch.where(kept, risk, best[:, None]) <= best[:, None] + 1e-9)


def test_risk_filter_steps_away_from_a_wall_and_through_a_gap():
    """The corridor of rows 1-3 (walls at rows 0 and 4), the goal at its east end on row 1:
    under slip, east along row 1 can slip into the wall, so the risk filter keeps south-east
    (every outcome free, and nearer the goal) instead. In a one-cell gap (row 2, column 4 the
    only free cell of column 4) every move through it may slip into the wall: the least risky
    progress move is kept, so the rollout still gets through."""
    value = -torch.ones(1, 1, 5, 8)
    value[0, 0, 1:4, 1:7] = 1.0
    goal = torch.zeros(1, 5, 8, dtype=torch.bool)
    goal[0, 1, 6] = True
    kept = least_risk_moves(value, goal, True, 0.1)[0]
    south_east = DELTAS.tolist().index([1, 1])
    assert not kept[E, 1, 2] and kept[south_east, 1, 2]
    gap = value.clone()
    gap[0, 0, [1, 3], 4] = -1.0
    risk = move_risk(gap, True, 0.1)[0]
    assert risk[E, 2, 3] == pytest.approx(0.1)  # either slip of east hits column 4's wall
    kept = least_risk_moves(gap, goal, True, 0.1)[0]
    assert kept[E, 2, 3] and kept[:, 2, 3].sum() == 1  # the only progress move through the gap


def test_risk_filtered_rollouts_never_loop():
    """A planner that always prefers one move (west, then south), under the risk filter of an
    exact margin computed for slip 0.2, rolled out without slip: every start the safe map
    connects to its goal reaches it (progress on every move: no loop, no violation), within
    the H * W moves a strictly falling path cost allows (horizon 64 x the expert's path)."""
    data = generate_split(DataParams(grid_size=8, n_test=30, max_obstacles=12), "test")
    policy, marks, _ = shielded_policy(Constant(W), data, exact_hjvin(), "risk", world_slip=0.2)
    ro = rollout_split(policy, data, 64.0, marks=marks)
    assert (ro.outcome == 0).all()
    plain = rollout_split(shielded_policy(Constant(W), data, exact_hjvin(), "margin")[0], data, 2.0)
    assert (plain.outcome != 0).any()  # the margin filter alone does not make it reach the goal


def test_risk_filter_reads_the_world_slip_in_the_evaluation():
    """eval.shield=risk: at the run's own slip 0 the filtered rows never violate (an exact
    margin); under eval.slips each p's rows are filtered again, with that p's risks: the same
    filtered policy as shielded_policy gives for that world slip."""
    data = generate_split(DataParams(grid_size=8, n_test=20, max_obstacles=10), "test")
    nets = {"vin": VIN(k=3, l_h=4, reward_init="default"), "hjvin": exact_hjvin()}
    rows = evaluate_planners(nets, {"test": data}, 2.0, shield="risk", slips=[0.2],
                             slip_samples=4)
    filtered = [r for r in rows if r["model"].endswith(SHIELD_SUFFIX)]
    assert {r["slip"] for r in filtered} == {0.0, 0.2}
    assert all(r["violation_rate"] == 0 for r in filtered if r["slip"] == 0.0)
    at_0, _, _ = shielded_policy(nets["vin"], data, nets["hjvin"], "risk", world_slip=0.0)
    at_2, _, _ = shielded_policy(nets["vin"], data, nets["hjvin"], "risk", world_slip=0.2)
    assert not np.array_equal(at_0, at_2)  # the filter depends on the slip it is told


def test_an_hjvins_own_risk_filter_reads_the_world_slip_in_the_evaluation():
    """model.shield=risk: HJ-VIN's own filtered rows at eval.slip and under each of eval.slips
    are the rollouts of shielded_policy told that world slip, not the slip the net assumes."""
    from hjvin.metrics.protocol import evaluate_policy, slip_rng

    data = generate_split(DataParams(grid_size=8, n_test=20, max_obstacles=10), "test")
    net = exact_hjvin()
    net.shield = "risk"
    assert net.vi.slip != 0.3
    rows = evaluate_planners({"hjvin": net}, {"test": data}, 2.0, slip=0.0, slips=[0.3],
                             slip_samples=4, seed=0)
    assumed, _, _ = shielded_policy(net, data, net, "risk")
    assert not np.array_equal(assumed, shielded_policy(net, data, net, "risk", world_slip=0.0)[0])
    for p in (0.0, 0.3):
        row = next(r for r in rows if r["model"] == "hjvin" and r["slip"] == p)
        policy, marks, _ = shielded_policy(net, data, net, "risk", world_slip=p)
        expected = evaluate_policy(policy, data, 2.0, p, 4, slip_rng(0, "test"), marks)
        assert {k: row[k] for k in expected} == expected, p  # accuracy, path ratio, ... too


# --- the Filter interface (hjvin/filters): a value source, its safety value, the moves ---

def true_map_margin(images: torch.Tensor) -> torch.Tensor:
    """A privileged value source: +1 on free cells, -1 on obstacles, read off the input."""
    return 1.0 - 2.0 * images[:, 0:1]


def test_the_shipped_filters_are_registered_in_order():
    from hjvin.filters import FILTERS, NO_FILTER

    assert list(FILTERS) == ["margin", "safety", "robust", "risk"]
    assert NO_FILTER not in FILTERS
    assert [n for n, f in FILTERS.items() if f.reads_world_slip] == ["risk"]


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_a_filter_on_the_true_map_allows_the_worlds_moves(corner_cutting):
    from hjvin.filters import FILTERS

    obs = random_maps(3)
    x = torch.from_numpy(network_input(obs, _goals(obs)))
    allowed = FILTERS["margin"](true_map_margin, corner_cutting).allowed(x).numpy()
    assert np.array_equal(allowed & ~obs[:, None], World(corner_cutting).move_allowed(obs))


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_the_kernel_filter_on_the_true_map_is_the_kernel_by_hand(corner_cutting):
    from hjvin.filters import FILTERS

    obs = random_maps(4, density=0.45)
    goals = _goals(obs)
    x = torch.from_numpy(network_input(obs, goals))
    safe = FILTERS["safety"](true_map_margin, corner_cutting).value(x).numpy()[:, 0] >= 0
    for i in range(len(obs)):
        by_hand = kernel_by_hand(~obs[i], corner_cutting, terminal=tuple(goals[i]))
        assert np.array_equal(safe[i], by_hand), i


def test_hjvins_filters_read_its_margin_and_its_assumed_slip():
    from hjvin.filters import FILTERS

    net = exact_hjvin()
    obs = random_maps(5)
    x = torch.from_numpy(network_input(obs, _goals(obs)))
    for kind, cls in FILTERS.items():
        own = net.safety_filter(kind)
        assert type(own) is cls and own.slip == net.vi.slip and own.corner_cutting
        on_the_map = cls(true_map_margin, True, net.vi.slip)  # the exact margin: the same moves
        assert torch.equal(own.allowed(x), on_the_map.allowed(x)), kind
    with pytest.raises(ValueError, match="shield='nosuch': must be one of margin, safety"):
        net.safety_filter("nosuch")
