"""The GPPN authors' mazes (hjvin/worlds/decimated_mazes.py) against the properties their generator
has, the NEWS world's moves, and their %Opt / %Suc (hjvin/metrics/opt_suc.py) against paths
counted by hand."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from hjvin.metrics.opt_suc import NEVER, gppn_rates, policy_moves
from hjvin.worlds.decimated_mazes import carve, decimate, generate_gppn_mazes
from hjvin.worlds.experts import move_counts
from hjvin.worlds.gridworld import DELTAS, STRAIGHT_MOVES, World
from hjvin.worlds.kinds import map_kind

NEWS = World(corner_cutting=False, moves="news")
N, S, E, W = 0, 1, 2, 3  # the action order's straight moves (hjvin.worlds.gridworld.DELTAS)


def components(free: np.ndarray) -> int:
    """Connected components of the free cells under straight moves (a BFS of its own)."""
    seen, count = np.zeros_like(free), 0
    for start in zip(*np.nonzero(free), strict=True):
        if seen[start]:
            continue
        count += 1
        seen[start] = True
        queue = deque([start])
        while queue:
            r, c = queue.popleft()
            for dr, dc in ((-1, 0), (1, 0), (0, 1), (0, -1)):
                nr, nc = r + dr, c + dc
                if 0 <= nr < free.shape[0] and 0 <= nc < free.shape[1] and free[nr, nc] \
                        and not seen[nr, nc]:
                    seen[nr, nc] = True
                    queue.append((nr, nc))
    return count


@pytest.mark.parametrize("size", [15, 28, 9])
def test_before_decimation_a_maze_is_a_spanning_tree_of_the_rooms(size):
    rng = np.random.default_rng(size)
    for _ in range(20):
        free = carve(size, rng)
        rooms = np.zeros_like(free)
        rooms[1::2, 1::2] = True
        assert (free[rooms]).all()  # every room carved
        assert not free[0::2, 0::2].any()  # no pillar
        assert not free[0].any() and not free[:, 0].any()  # the first row and column: wall
        if size % 2:  # an odd size keeps its outer ring
            assert not free[-1].any() and not free[:, -1].any()
        n_rooms = int(rooms.sum())
        # a tree of R rooms: R - 1 wall cells knocked down, and one connected piece
        assert free.sum() == 2 * n_rooms - 1
        assert components(free) == 1


def test_decimation_frees_interior_cells_at_its_rate_and_keeps_the_border():
    rng = np.random.default_rng(0)
    for d in (0.0, 0.3, 1.0):
        free = np.stack([decimate(carve(15, rng), d, rng) for _ in range(200)])
        walls_before = 13 * 13 - (2 * 49 - 1)  # interior walls of a perfect 15x15 maze
        freed = free[:, 1:-1, 1:-1].sum(axis=(1, 2)) - (2 * 49 - 1)
        assert abs(freed.mean() / walls_before - d) < 0.02
        assert not free[:, 0].any() and not free[:, -1].any()  # the ring is never decimated
        assert not free[:, :, 0].any() and not free[:, :, -1].any()
    assert (free[:, 1:-1, 1:-1]).all()  # d = 1: the interior is one open room


def test_the_mazes_have_a_free_interior_goal_and_every_room_reaches_it():
    obstacles, goals = generate_gppn_mazes(300, 15, np.random.default_rng(1))
    assert obstacles.shape == (300, 15, 15) and goals.shape == (300, 2)
    assert ((goals >= 1) & (goals <= 13)).all()
    assert not obstacles[np.arange(300), goals[:, 0], goals[:, 1]].any()
    dist = move_counts(obstacles, goals, NEWS)
    assert (dist[:, 1::2, 1::2] >= 0).all()  # the rooms stay one tree, whatever is freed
    # the same draws from the same seed; a map kind of the registry
    again = generate_gppn_mazes(300, 15, np.random.default_rng(1))
    assert np.array_equal(again[0], obstacles) and np.array_equal(again[1], goals)
    assert map_kind("gppn_maze").moves(NEWS) == STRAIGHT_MOVES
    with pytest.raises(ValueError, match="at least 5x5"):
        generate_gppn_mazes(1, 4, np.random.default_rng(0))


def test_the_news_world_has_no_diagonal_move():
    open_map = np.zeros((1, 5, 5), dtype=bool)
    allowed = NEWS.move_allowed(open_map)
    assert allowed[0, list(STRAIGHT_MOVES), 2, 2].all()
    assert not allowed[0, 4:, 2, 2].any()  # NE NW SE SW: never, even on an open map
    _, violation = NEWS.step(open_map, np.zeros(2, dtype=np.int64),
                             np.array([[2, 2], [2, 2]]), np.array([N, 4]))
    assert violation.tolist() == [False, True]
    assert World().move_set == tuple(range(8))
    with pytest.raises(ValueError, match="data.moves"):
        World(moves="hex")


# a corridor with a side pocket, goal G at (1, 1):
#   # # # # # #
#   # G . . . #     row 1: cells (1, 1) .. (1, 4)
#   # # # . # #     (2, 3)
#   # # # . . #     (3, 3), (3, 4)
#   # # # # # #
CORRIDOR = np.ones((1, 5, 6), dtype=bool)
for cell in ((1, 1), (1, 2), (1, 3), (1, 4), (2, 3), (3, 3), (3, 4)):
    CORRIDOR[(0, *cell)] = False
GOAL = np.array([[1, 1]])


def test_the_fewest_moves_are_counted_by_hand():
    dist = move_counts(CORRIDOR, GOAL, NEWS)[0]
    hand = {(1, 1): 0, (1, 2): 1, (1, 3): 2, (1, 4): 3, (2, 3): 3, (3, 3): 4, (3, 4): 5}
    for cell, moves in hand.items():
        assert dist[cell] == moves, cell
    assert (dist[CORRIDOR[0]] == NEVER).all()


def test_gppn_rates_on_policies_counted_by_hand():
    free = ~CORRIDOR[0]
    best = np.full((1, 5, 6), W)  # head west everywhere: the shortest moves on row 1
    best[0, 2, 3], best[0, 3, 3], best[0, 3, 4] = N, N, W
    assert policy_moves(best, CORRIDOR, GOAL, NEWS)[0][free].tolist() == [0, 1, 2, 3, 3, 4, 5]
    assert gppn_rates(best, CORRIDOR, GOAL, NEWS) == {"gppn_optimal": 1.0, "gppn_success": 1.0}
    # (1, 4) goes south into a wall: stuck, so it fails; (3, 4) reaches (3, 3), then north...
    worse = best.copy()
    worse[0, 1, 4] = S
    # ... and (1, 3) steps east to (1, 4), stuck too: 2 of 7 cells never arrive
    worse[0, 1, 3] = E
    taken = policy_moves(worse, CORRIDOR, GOAL, NEWS)[0]
    assert taken[1, 4] == taken[1, 3] == NEVER
    assert taken[2, 3] == NEVER  # it walks north onto (1, 3), which never arrives
    assert taken[3, 3] == taken[3, 4] == NEVER
    rates = gppn_rates(worse, CORRIDOR, GOAL, NEWS)
    assert rates == {"gppn_optimal": pytest.approx(2 / 7), "gppn_success": pytest.approx(2 / 7)}
    # a loop: neither optimal nor arriving
    looping = best.copy()
    looping[0, 3, 3], looping[0, 3, 4] = E, W  # (3, 3) <-> (3, 4) forever
    rates = gppn_rates(looping, CORRIDOR, GOAL, NEWS)
    assert rates == {"gppn_optimal": pytest.approx(5 / 7), "gppn_success": pytest.approx(5 / 7)}


def test_a_longer_path_that_arrives_is_a_success_but_not_optimal():
    # an open 3x3 room inside walls, goal at its top left (1, 1)
    room = np.ones((1, 5, 5), dtype=bool)
    room[0, 1:4, 1:4] = False
    goal = np.array([[1, 1]])
    policy = np.full((1, 5, 5), N)
    policy[0, 1, 2:4] = W  # row 1 heads west; column 1 and (2, 3) head north
    policy[0, 3, 2:4] = W  # row 3 heads west to (3, 1), then north: as few moves as possible
    policy[0, 2, 2] = E  # (2, 2) goes east to (2, 3), north, west, west: 4 moves where 2 do
    taken = policy_moves(policy, room, goal, NEWS)[0]
    assert taken[2, 2] == 4 and move_counts(room, goal, NEWS)[0, 2, 2] == 2
    rates = gppn_rates(policy, room, goal, NEWS)
    assert rates == {"gppn_optimal": pytest.approx(8 / 9), "gppn_success": 1.0}


def test_a_cell_no_path_reaches_counts_as_optimal_and_failed_as_theirs_does():
    # the corridor with an isolated free cell at (3, 1)
    island = CORRIDOR.copy()
    island[0, 3, 1] = False
    best = np.full((1, 5, 6), W)
    best[0, 2, 3], best[0, 3, 3], best[0, 3, 4] = N, N, W
    rates = gppn_rates(best, island, GOAL, NEWS)
    assert rates == {"gppn_optimal": 1.0, "gppn_success": pytest.approx(7 / 8)}


def test_deltas_put_the_straight_moves_first():
    # the maze kinds' Q channels are the first 4 actions: N S E W
    assert [tuple(DELTAS[a]) for a in STRAIGHT_MOVES] == [(-1, 0), (1, 0), (0, 1), (0, -1)]


def test_records_and_folders_from_before_data_moves_and_h_kernel_read_as_their_defaults():
    """An old record's config gains data.moves=moore and model.h_kernel=3 (and its VIN-family
    nets h_kernel=3, not GPPN's); its data hash is that of moves=moore; a folder locked
    before the keys resumes under a default run."""
    from hydra import compose, initialize_config_dir

    import hjvin.config  # noqa: F401  (resolvers)
    from hjvin.core.compat import locked_before
    from hjvin.reporting import collect
    from hjvin.reporting.provenance import data_hash
    from hjvin.reporting.run_record import training_config
    from tests.test_train import CONF

    old = {"data": {"seed": 0, "grid_size": 16}, "model": {"k": 20},
           "planner": {"vin": {"net": {"_target_": "hjvin.planners.networks.VIN"}},
                       "gppn": {"net": {"_target_": "hjvin.planners.gppn.GPPN"}}}}
    config = collect.migrate({"schema": 2}, old)["config"]
    assert config["data"]["moves"] == "moore" and config["model"]["h_kernel"] == 3
    assert config["planner"]["vin"]["net"]["h_kernel"] == 3
    assert "h_kernel" not in config["planner"]["gppn"]["net"]
    news = {"data": {**old["data"], "moves": "news"}}
    assert data_hash(old) == data_hash({"data": {**old["data"], "moves": "moore"}}) \
        != data_hash(news)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        locked_now = training_config(compose("config"))
    keys = [k for k in locked_before(locked_now) if ("h_kernel" in k or k == "data.moves")]
    assert {"model.h_kernel", "data.moves", "planner.vin.net.h_kernel",
            "planner.hjvin.net.h_kernel"} <= set(keys)
    assert {k: locked_now[k] for k in keys} == {k: locked_before(keys)[k] for k in keys}
