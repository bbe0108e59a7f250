"""The World's dynamics (hjvin.worlds.gridworld): the stochastic outcomes of an action against an
enumeration written out by hand, their sampling, the one slip model every consumer reads, and
the Q channels a world gives the planners (``model.l_q``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from test_slip import NAMES, SLIP_TABLE

from hjvin.config import q_channels
from hjvin.filters.moves import slip_support
from hjvin.planners.networks import HJValueIteration
from hjvin.worlds.gridworld import World
from hjvin.worlds.kinds import map_kind
from hjvin.worlds.mazes import generate_mazes

CONF = Path(__file__).resolve().parents[2] / "conf"
SLIPS = (0.05, 0.1, 0.3, 0.5, 0.9, 1.0)


def by_hand(action: str, p: float) -> dict[str, float]:
    """docs/method.md#slipping-dynamics: the chosen move with 1 - p, each of the two moves 45
    degrees either side with p / 2; moves of probability 0 are not outcomes."""
    ccw, cw = SLIP_TABLE[action]
    out: dict[str, float] = {}
    for move, w in ((action, 1 - p), (ccw, p / 2), (cw, p / 2)):
        if w > 0:
            out[move] = out.get(move, 0.0) + w
    return out


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("p", SLIPS)
def test_outcomes_match_the_enumeration_by_hand(p, corner_cutting):
    world = World(corner_cutting)
    for a, name in enumerate(NAMES):
        got = world.outcomes(a, p)
        assert len({m for m, _ in got}) == len(got)  # each move once
        assert {NAMES[m]: w for m, w in got} == pytest.approx(by_hand(name, p))
        assert sum(w for _, w in got) == pytest.approx(1.0)
        table = world.outcome_table(p)
        assert [(int(m), float(w)) for m, w in zip(table.moves[a], table.probs, strict=True)] == got


def test_a_world_without_slip_has_one_outcome():
    for world in (World(), World(False)):
        for a in range(world.n_actions):
            assert world.outcomes(a) == world.outcomes(a, 0.0) == [(a, 1.0)]
        assert world.outcome_table(0).moves.shape == (8, 1)


def test_outcomes_refuse_a_bad_probability():
    for bad in (-0.1, 1.1, True, "0.2", float("nan")):
        with pytest.raises(ValueError, match="slip p="):
            World().outcomes(0, bad)


@pytest.mark.parametrize("p", SLIPS)
def test_sampled_moves_follow_the_table(p):
    """A fine grid of draws u in [0, 1) picks each outcome in proportion to its probability, by
    the rule the rollouts have always used: the counter-clockwise slip below p / 2, the clockwise
    one below p, the chosen move from p on."""
    table = World().outcome_table(p)
    u = (np.arange(20000) + 0.5) / 20000
    for a, name in enumerate(NAMES):
        moves = table.sample(np.full(len(u), a), u)
        ccw, cw = (NAMES.index(m) for m in SLIP_TABLE[name])
        rule = np.where(u < p / 2, ccw, np.where(u < p, cw, a))
        np.testing.assert_array_equal(moves, rule)
        freq = {NAMES[m]: float(np.mean(moves == m)) for m in np.unique(moves)}
        assert freq == pytest.approx(by_hand(name, p), abs=1e-4)


def test_expectation_groups_the_two_slips():
    assert World().outcome_table(0.1).groups() == [(0.9, [0]), (0.05, [1, 2])]
    assert World().outcome_table(1.0).groups() == [(0.5, [0, 1])]


def test_backups_and_filter_read_the_worlds_outcomes():
    """The robust and expected HJ backups and the robust filter play against the outcomes of the
    slip the planner assumes, as the world's model gives them."""
    for p in (0.0, 0.1, 1.0):
        support = World().outcome_table(p).support()
        vi = HJValueIteration(l_q=10, backup="robust", slip=p)
        np.testing.assert_array_equal(vi.outcomes.numpy(), support)
        np.testing.assert_array_equal(slip_support(p, torch.device("cpu")).numpy(), support)
    vi = HJValueIteration(l_q=8, backup="expected", slip=0.3).double()
    q = torch.randn(2, 8, 5, dtype=torch.float64)
    hand = torch.stack([sum(w * q[:, m] for m, w in World().outcomes(a, 0.3))
                        for a in range(8)], 1)
    torch.testing.assert_close(vi.combine(q), hand)


# ---------------------------------------------------------------- the Q channels of a world


def test_q_channels_follow_the_usable_moves():
    assert q_channels("obstacles", True) == q_channels("obstacles", False) == 10
    assert q_channels("rooms", False) == 10
    assert q_channels("maze", False) == 4  # the straight moves N S E W, channels 0-3
    assert q_channels("maze", True) == 10  # with corner cutting a diagonal squeezes past walls
    assert map_kind("maze").moves(World(False)) == (0, 1, 2, 3) == World().straight_moves


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_a_maze_allows_a_diagonal_only_with_corner_cutting(corner_cutting):
    """The maze kind's usable moves, checked on drawn mazes: which moves are ever allowed."""
    obstacles, _ = generate_mazes(200, 15, np.random.default_rng(0))
    allowed = World(corner_cutting).move_allowed(obstacles) & ~obstacles[:, None]
    ever = tuple(int(a) for a in np.flatnonzero(allowed.any(axis=(0, 2, 3))))
    assert ever == map_kind("maze").moves(World(corner_cutting))


@pytest.mark.parametrize("overrides, l_q", [
    ([], 10), (["+experiment=paper"], 10), (["world=rooms"], 10), (["world=maze"], 4),
    (["+experiment=maze"], 4), (["+experiment=maze", "data.grid_size=28"], 4),
])
def test_presets_get_l_q_from_the_world(overrides, l_q):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    assert cfg.model.l_q == l_q
    assert all(node.net.l_q == l_q for node in cfg.planner.values() if "l_q" in node.net)
    assert "l_q:" not in (CONF / "experiment" / "maze.yaml").read_text()  # not set by hand
