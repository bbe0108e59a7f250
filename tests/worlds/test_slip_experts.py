"""``data.expert=robust|max_reach`` (hjvin/worlds/slip_paths.py, hjvin/data/splits.py): labels
of the experts that know the slip, against a plain-Python expectimax over (cell, moves left)
written here from the rules (reference.py's moves, the slip's 45-degree neighbours from a
compass ring), hand-made corridors, the Dijkstra split they must keep, the robust safe set, and
the cache keys and records they must leave as they were."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from reference import optimal_sets, ref_successor

import hjvin.config  # noqa: F401  registers the resolvers the conf tree uses
from hjvin.config import ConfigError, data_params
from hjvin.data import splits as splits_module
from hjvin.data.splits import DataParams, generate_split
from hjvin.reporting import collect
from hjvin.reporting.provenance import data_hash
from hjvin.worlds.experts import expert_policy, goal_distances, optimal_actions
from hjvin.worlds.gridworld import World
from hjvin.worlds.slip_experts import robust_safe_set
from hjvin.worlds.slip_paths import action_bits, max_reach_paths, robust_paths

CONF = Path(__file__).resolve().parents[2] / "conf"
# the action order N S E W NE NW SE SW, and the compass ring the slip turns on, written out
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]
RING = [(-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1)]
E, SE = 2, 6
SMALL8 = dict(grid_size=8, max_obstacles=12, n_train=30, n_val=5, n_test=5, n_detour=5)
# cache keys of the default splits from before data.expert (as tests/worlds/test_tie_break.py has them)
KEYS_BEFORE = {"train": "ced6423f6ed7ba0e", "val": "507620afcdec3338",
               "test": "5e1084264a4c9302", "detour": "3f14bfe4c9fed1cd"}


# ---------------------------------------------------------------- the independent reference


def outcomes(a, p):
    """[(move, probability)] of choosing move a under slip p: a, and its two ring neighbours."""
    i = RING.index(MOVES[a])
    turned = [MOVES.index(RING[(i + 1) % 8]), MOVES.index(RING[(i - 1) % 8])]
    return [(a, 1 - p)] + [(b, p / 2) for b in turned] if p > 0 else [(a, 1.0)]


def expectimax(obstacles, goal, p, k_max):
    """{(cell, k): (per-action success, per-action violation)} of the best policy with k moves
    left: P = 1 at the goal, 0 with no moves left, else the best action's expected P; U the
    least violation probability among the actions of best P (the max-reach tie rule)."""
    h, w = obstacles.shape
    cells = [(r, c) for r in range(h) for c in range(w) if not obstacles[r, c]]
    best_p = {(cell, 0): float(cell == goal) for cell in cells}
    best_u = {(cell, 0): 0.0 for cell in cells}
    q = {}
    for k in range(1, k_max + 1):
        for cell in cells:
            if cell == goal:
                best_p[cell, k], best_u[cell, k] = 1.0, 0.0
                continue
            qs, qu = [], []
            for a in range(8):
                s = u = 0.0
                for d, wt in outcomes(a, p):
                    nxt = ref_successor(obstacles, cell, d, True)
                    if nxt is None:
                        u += wt
                    else:
                        s += wt * best_p[nxt, k - 1]
                        u += wt * best_u[nxt, k - 1]
                qs.append(s)
                qu.append(u)
            q[cell, k] = (qs, qu)
            top = max(qs)
            best_p[cell, k] = top
            best_u[cell, k] = min(v for s, v in zip(qs, qu, strict=True) if s >= top - 1e-12)
    return q


def walk(data, t):
    """The labelled pairs of trajectory t in path order, checked to step from its start to its
    goal: [(pair index, cell, moves made before it)]."""
    rows = np.flatnonzero(data.pair_traj == t)
    cell = tuple(int(x) for x in data.traj_start[t])
    out = []
    for n, j in enumerate(rows):
        assert tuple(int(x) for x in data.pair_pos[j]) == cell
        out.append((j, cell, n))
        dr, dc = MOVES[int(data.pair_action[j])]
        cell = (cell[0] + dr, cell[1] + dc)
    assert cell == tuple(int(x) for x in data.goals[data.traj_map[t]])
    return out


def bits_set(bits):
    return {a for a in range(8) if int(bits) >> a & 1}


# ---------------------------------------------------------------- hand-made maps


def label_map(obstacles, goal, start, p, expert="max_reach"):
    """Label one hand-made map from one start with the horizon rule (2x the Dijkstra moves)."""
    obs, goals, world = obstacles[None], np.array([goal]), World()
    dist, allowed = goal_distances(obs, goals, world)
    opt = optimal_actions(dist, allowed)
    policy = expert_policy(opt)
    steps = 0
    cell = start
    while cell != goal:
        dr, dc = MOVES[int(policy[0, cell[0], cell[1]])]
        cell, steps = (cell[0] + dr, cell[1] + dc), steps + 1
    args = (obs, goals, world, p, np.array([0]), np.array([start]), np.array([2 * steps]))
    if expert == "robust":
        return robust_paths(*args, policy, action_bits(opt)), steps
    return max_reach_paths(*args, dist, policy, action_bits(opt)), steps


def corridor(rows, length):
    obstacles = np.ones((rows + 2, length + 2), dtype=bool)
    obstacles[1:-1, 1:-1] = False
    return obstacles


def test_one_cell_corridor_every_label_is_east_and_alone():
    """Down a one-cell corridor only E can reach the goal (every other action's intended move or
    both slips hit the wall; W's success is (1 - p) times a farther cell's): the label is E and
    its set {E}, with nothing to fall back on."""
    got, steps = label_map(corridor(1, 6), (1, 6), (1, 1), 0.1)
    assert steps == 5
    assert got.paths.pair_action.tolist() == [E] * 5
    assert [bits_set(b) for b in got.pair_opt] == [{E}] * 5 and not got.pair_fallback.any()


def test_wall_side_start_of_a_wide_corridor_steps_off_the_wall():
    """Three rows wide, start and goal on the top row beside the wall: the Dijkstra expert goes E
    along the wall (its NE slip violates), the max-reach expert's first move is SE, the only
    one whose every outcome (SE, E, S) is free; without slip it is the Dijkstra move."""
    obstacles = corridor(3, 6)
    got, steps = label_map(obstacles, (1, 6), (1, 1), 0.1)
    assert steps == 5 and got.paths.pair_action[0] == SE
    q = expectimax(obstacles, (1, 6), 0.1, 10)
    qs, qu = q[(1, 1), 10]
    # by hand: E loses its NE slip (p / 2) to the wall at once, SE nothing
    assert qs[SE] == max(qs) and qs[E] < qs[SE] - 0.04 and qu[E] > 0.05
    still, _ = label_map(obstacles, (1, 6), (1, 1), 0.0)
    assert still.paths.pair_action.tolist() == [E] * 5


def test_one_cell_gap_beside_a_wall_against_the_expectimax():
    """A wall with a one-cell gap, the goal behind it: every label of every start is one of the
    best actions of the plain expectimax with its moves left, the least violating among them, its
    set those of best success."""
    obstacles = corridor(5, 7)
    obstacles[1:6, 4] = True
    obstacles[3, 4] = False  # the gap
    goal, p = (3, 6), 0.2
    q = expectimax(obstacles, goal, p, 40)
    for start in [(1, 1), (5, 1), (3, 2), (2, 3), (5, 3)]:
        got, steps = label_map(obstacles, goal, start, p)
        horizon = 2 * steps
        for n, (a, bits, back) in enumerate(zip(got.paths.pair_action, got.pair_opt,
                                                got.pair_fallback, strict=True)):
            cell = tuple(int(x) for x in got.paths.pair_pos[n])
            qs, qu = q[cell, horizon - n]
            top = max(qs)
            assert not back and qs[a] >= top - 1e-9
            assert qu[a] <= min(v for s, v in zip(qs, qu, strict=True) if s >= top - 1e-9) + 1e-9
            assert {b for b in range(8) if qs[b] >= top - 1e-13} <= bits_set(bits)
            assert bits_set(bits) <= {b for b in range(8) if qs[b] >= top - 1e-9}


# ---------------------------------------------------------------- labelled splits


@pytest.fixture(scope="module")
def dijkstra_train():
    return generate_split(DataParams(**SMALL8), "train")


@pytest.fixture(scope="module")
def max_reach_train():
    return generate_split(DataParams(**SMALL8, expert="max_reach", expert_slip=0.1), "train")


def test_max_reach_split_labels_against_the_expectimax(max_reach_train, dijkstra_train):
    """Every pair of a max-reach split (8x8, p = 0.1): its path walks from the start to the
    goal; with H0 - t moves left (H0 = 2x the Dijkstra moves) its label has the best success
    probability and the least violation among those, its set is the best-success set; pairs the
    Dijkstra expert labels (the fallback) are counted: none on these maps."""
    data, p = max_reach_train, 0.1
    tables = {}
    fallbacks = 0
    for t in range(len(data.traj_map)):
        m = int(data.traj_map[t])
        goal = tuple(int(x) for x in data.goals[m])
        if m not in tables:
            tables[m] = expectimax(data.obstacles[m], goal, p, int(2 * data.traj_steps.max()))
        horizon = 2 * int(dijkstra_train.traj_steps[t])
        for j, cell, n in walk(data, t):
            a, bits = int(data.pair_action[j]), bits_set(data.pair_opt[j])
            if n >= horizon:
                fallbacks += 1
                continue
            qs, qu = tables[m][cell, horizon - n]
            top = max(qs)
            if top <= 1e-12:
                fallbacks += 1
                continue
            assert qs[a] >= top - 1e-9 and a in bits
            assert qu[a] <= min(v for s, v in zip(qs, qu, strict=True) if s >= top - 1e-9) + 1e-9
            assert {b for b in range(8) if qs[b] >= top - 1e-13} <= bits
            assert bits <= {b for b in range(8) if qs[b] >= top - 1e-9}
    assert fallbacks == 0


def test_max_reach_without_slip_labels_the_dijkstra_paths(dijkstra_train):
    """At expert_slip 0 every max-reach label is a Dijkstra-optimal move (the independent
    Dijkstra's sets), and the paths are the Dijkstra split's, with either tie rule."""
    for tie in ("first", "random"):
        base = generate_split(DataParams(**SMALL8, tie_break=tie), "train")
        data = generate_split(DataParams(**SMALL8, tie_break=tie, expert="max_reach"), "train")
        sets = [optimal_sets(data.obstacles[m], tuple(int(x) for x in data.goals[m]))
                for m in range(data.n_maps)]
        for m, (r, c), a in zip(data.pair_map, data.pair_pos, data.pair_action, strict=True):
            assert int(a) in sets[m][(int(r), int(c))]
        for name in ("pair_map", "pair_pos", "pair_action", "pair_traj"):
            np.testing.assert_array_equal(getattr(data, name), getattr(base, name))
        # its sets are wider: every move that still reaches the goal within H0 - t moves
        assert (base.pair_opt & ~data.pair_opt).sum() == 0


@pytest.mark.parametrize("expert", ["max_reach", "robust"])
def test_slip_expert_splits_keep_the_dijkstra_maps_starts_and_lengths(expert, monkeypatch):
    """Same seed, same maps, starts, traj_steps and traj_cost as the Dijkstra split, in a split
    labelled a few maps at a time (so an expert that read the split's rng would move the later
    chunks' starts), for a general and the detour split."""
    monkeypatch.setattr(splits_module, "CHUNK_CELLS", 3 * 64)
    for split in ("train", "detour"):
        base = generate_split(DataParams(**SMALL8), split)
        data = generate_split(DataParams(**SMALL8, expert=expert, expert_slip=0.1), split)
        for name in ("obstacles", "goals", "traj_map", "traj_start", "traj_steps", "traj_cost"):
            np.testing.assert_array_equal(getattr(data, name), getattr(base, name), name)
        assert data.draws == base.draws
        assert not np.array_equal(data.pair_action, base.pair_action)  # the labels differ
        for t in range(len(data.traj_map)):
            walk(data, t)
        assert (data.labelled_steps >= data.traj_steps).all()


def test_robust_labels_stay_in_the_robust_safe_set():
    """From a start inside S_p the robust labels (before the horizon) keep the path inside S_p,
    every outcome of each label free (the reference's moves and the ring's slips); the pairs
    past the horizon are the Dijkstra expert's (counted); at p = 0 the paths are the Dijkstra
    split's."""
    p = 0.1
    data = generate_split(DataParams(**SMALL8, expert="robust", expert_slip=p), "train")
    base = generate_split(DataParams(**SMALL8), "train")
    safe = robust_safe_set(data.obstacles, data.goals.astype(np.int64), data.world, p)
    inside_starts = past = 0
    for t in range(len(data.traj_map)):
        m = int(data.traj_map[t])
        pairs = walk(data, t)
        if not safe[m, pairs[0][1][0], pairs[0][1][1]]:
            continue
        inside_starts += 1
        for j, cell, n in pairs:
            if n >= 2 * data.traj_steps[t]:
                past += 1
                continue
            assert safe[m, cell[0], cell[1]]
            a = int(data.pair_action[j])
            assert a in bits_set(data.pair_opt[j])
            for d, _ in outcomes(a, p):
                nxt = ref_successor(data.obstacles[m], cell, d, True)
                assert nxt is not None and safe[m, nxt[0], nxt[1]]
    assert inside_starts > 10
    assert past < len(data.pair_map) // 4  # robust routes longer than 2x Dijkstra's
    still = generate_split(DataParams(**SMALL8, expert="robust"), "train")
    np.testing.assert_array_equal(still.pair_action, base.pair_action)


# ---------------------------------------------------------------- keys, config, records


def test_default_cache_keys_unchanged_and_slip_experts_keyed():
    for split, key in KEYS_BEFORE.items():
        assert DataParams().cache_key(split) == key
        assert DataParams(expert="dijkstra", expert_slip=0.3).cache_key(split) == key
    keys = {DataParams(expert=e, expert_slip=s).cache_key("train")
            for e, s in (("max_reach", 0.1), ("max_reach", 0.2), ("robust", 0.1), ("robust", 0))}
    assert len(keys) == 4 and KEYS_BEFORE["train"] not in keys
    assert DataParams(expert="robust", expert_slip=0).cache_key("train") == \
        DataParams(expert="robust", expert_slip=0.0).cache_key("train")


def make_cfg(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def test_config_keys_and_their_errors():
    params = data_params(make_cfg())
    assert (params.expert, params.expert_slip) == ("dijkstra", 0.0)
    params = data_params(make_cfg("data.expert=max_reach", "data.expert_slip=0.1"))
    assert (params.expert, params.expert_slip) == ("max_reach", 0.1)
    cfg = make_cfg()
    del cfg.data.expert, cfg.data.expert_slip  # a config from before the keys
    assert data_params(cfg) == data_params(make_cfg())
    for override, key in (("data.expert=astar", "data.expert"), ("data.expert_slip=1.0", "data.expert_slip"),
                          ("data.expert_slip=-0.1", "data.expert_slip"),
                          ("data.expert_slip=true", "data.expert_slip")):
        with pytest.raises(ConfigError) as err:
            data_params(make_cfg(override))
        assert key in str(err.value) and "\n" not in str(err.value)
    for bad in (dict(expert="astar"), dict(expert_slip=1), dict(expert_slip="0.1")):
        with pytest.raises(ConfigError, match="data.expert"):
            DataParams(**bad)


def test_records_from_before_the_keys_read_as_dijkstra():
    """A run's data hash is the same with the keys at dijkstra as without them; an old
    record's config gains them; a folder locked before them resumes."""
    from hjvin.core.compat import locked_before
    from hjvin.reporting.run_record import training_config

    old = {"data": {"seed": 0, "grid_size": 16}}
    same = {"data": {"seed": 0, "grid_size": 16, "expert": "dijkstra", "expert_slip": 0.0}}
    other = {"data": {"seed": 0, "grid_size": 16, "expert": "max_reach", "expert_slip": 0.1}}
    assert data_hash(old) == data_hash(same) != data_hash(other)
    config = collect.migrate({"schema": 2}, old)["config"]
    assert config["data"]["expert"] == "dijkstra" and config["data"]["expert_slip"] == 0.0
    locked_now = training_config(make_cfg())  # what a default run locks: what old folders ran at
    assert {k: locked_now[k] for k in ("data.expert", "data.expert_slip")} == {
        k: locked_before(locked_now)[k] for k in ("data.expert", "data.expert_slip")}
