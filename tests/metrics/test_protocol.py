"""The training and evaluation protocol, checked against hand-worked numbers: the detour criterion
on hand-made maps (which cells qualify and which do not), HJ-VIN's lam annealing (by formula and
in a real Lightning fit), the optimizer and its cosine schedule, and the TensorBoard hparams."""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import hjvin.config  # noqa: F401  (registers the resolvers the config tree uses)
from hjvin.data.splits import DataParams, detour_cells
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.lit import PlannerModule
from hjvin.planners.networks import HJVIN
from hjvin.worlds.experts import expert_policy, goal_distances, optimal_actions, policy_steps
from hjvin.worlds.gridworld import World

CONF = Path(__file__).resolve().parents[2] / "conf"
# 8x8 maps, tiny nets: a fit of a few steps takes about a second
TINY = ["+experiment=smoke", "data.n_val=4", "data.n_test=4", "data.n_detour=2", "model.k=3",
        "model.l_h=4", "trainer.enable_progress_bar=false", "eval.image_maps=0"]




def make_cfg(tmp_path: Path, *extra: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[*TINY, f"data.dir={tmp_path / 'data'}", *extra])


def module_of(cfg, name: str, optim: dict | None = None) -> PlannerModule:
    c = OmegaConf.to_container(cfg, resolve=True)
    return PlannerModule(name, c["planner"][name]["net"], optim or c["optim"], c["eval"],
                         c["planner"][name]["display"])


def tiny_trainer(callbacks=(), **kw) -> L.Trainer:
    kw = {"max_epochs": 1, "limit_val_batches": 0, **kw}
    return L.Trainer(logger=False, enable_checkpointing=False, accelerator="cpu", devices=1,
                     enable_progress_bar=False, enable_model_summary=False,
                     num_sanity_val_steps=0, callbacks=list(callbacks), **kw)


# ---------------------------------------------------------------- the detour criterion

def walled(size: int = 9) -> np.ndarray:
    o = np.zeros((size, size), dtype=bool)
    o[0, :] = o[-1, :] = o[:, 0] = o[:, -1] = True
    return o


# Map A: a wall down column 4 from row 1 to row 6; the only way across is the gap (7, 4).
#   goal (2, 3) just left of the wall.
# Map B: a wall along row 2 from column 1 to column 5; the way across is (2, 6) or (2, 7).
#   goal (1, 1) in the corner above the wall.
MAP_A, MAP_B = walled(), walled()
MAP_A[1:7, 4] = True
MAP_B[2, 1:6] = True
OBSTACLES = np.stack([MAP_A, MAP_B])
GOALS = np.array([[2, 3], [1, 1]])

# Hand-worked move counts of the free cells across the wall within Chebyshev distance 3 of the
# goal. Map A: from (r, c) down to the gap (7, 4) takes max(7 - r, |c - 4|) moves, then 5 moves
# (7,4) -> (6,3) -> ... -> (2,3). Map B: from (r, c) to (2, 6) takes max(r - 2, 6 - c) moves,
# then 5 moves (2,6) -> (1,5) -> ... -> (1,1) ((2, 7) is one move further from the goal).
ACROSS = {
    0: {(1, 5): 6 + 5, (2, 5): 5 + 5, (3, 5): 4 + 5, (4, 5): 3 + 5,            # d = 2
        (1, 6): 6 + 5, (2, 6): 5 + 5, (3, 6): 4 + 5, (4, 6): 3 + 5,            # d = 3
        (5, 5): 2 + 5, (5, 6): 2 + 5},                                          # d = 3
    1: {(3, 1): 5 + 5, (3, 2): 4 + 5, (3, 3): 3 + 5,                            # d = 2
        (4, 1): 5 + 5, (4, 2): 4 + 5, (4, 3): 3 + 5, (4, 4): 2 + 5, (3, 4): 2 + 5},  # d = 3
}


def chebyshev(cell, goal) -> int:
    return max(abs(cell[0] - goal[0]), abs(cell[1] - goal[1]))


def near_cells(m: int, radius: int = 3) -> list[tuple[int, int]]:
    """The free cells of map m at Chebyshev distance 1 .. radius from its goal."""
    goal = tuple(GOALS[m])
    h, w = OBSTACLES.shape[1:]
    return [(r, c) for r in range(h) for c in range(w)
            if not OBSTACLES[m, r, c] and 1 <= chebyshev((r, c), goal) <= radius]


def hand_moves(m: int, cell) -> int:
    # every other free cell near the goal is on the goal's side, on open floor: d moves
    return ACROSS[m].get(cell, chebyshev(cell, tuple(GOALS[m])))


def bfs_moves(obstacles: np.ndarray, goal) -> dict[tuple[int, int], int]:
    """Fewest moves from every reachable free cell to ``goal``: breadth-first search over the
    8-connected free cells, a diagonal move allowed between two blocked cells (corner cutting)."""
    h, w = obstacles.shape
    seen = {tuple(goal): 0}
    queue = deque([tuple(goal)])
    while queue:
        r, c = queue.popleft()
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nr, nc = r + dr, c + dc
                if (dr or dc) and 0 <= nr < h and 0 <= nc < w and not obstacles[nr, nc] \
                        and (nr, nc) not in seen:
                    seen[(nr, nc)] = seen[(r, c)] + 1
                    queue.append((nr, nc))
    return seen


def expert_steps() -> np.ndarray:
    dist, allowed = goal_distances(OBSTACLES, GOALS, World())
    return policy_steps(expert_policy(optimal_actions(dist, allowed)), GOALS)


def test_hand_made_maps_move_counts_match_bfs_and_the_expert():
    steps = expert_steps()
    for m in (0, 1):
        bfs = bfs_moves(OBSTACLES[m], GOALS[m])
        cells = near_cells(m)
        assert set(ACROSS[m]) <= set(cells)  # the hand table names free cells near the goal
        for cell in cells:
            assert bfs[cell] == hand_moves(m, cell), (m, cell)
            assert steps[m][cell] == hand_moves(m, cell), (m, cell)  # the expert's path is as short
        for r, c in np.argwhere(OBSTACLES[m]):
            assert steps[m, r, c] == -1  # walls have no path


# The criterion: 1 <= d <= max_start_distance, moves >= min_ratio * d, moves >= d + min_extra.
DEFAULT_SET = {0: {(1, 5), (2, 5), (3, 5), (4, 5)},  # d = 2 needs >= max(3 * 2, 2 + 6) = 8 moves
               1: {(3, 1), (3, 2), (3, 3)}}
CASES = [
    pytest.param({}, DEFAULT_SET, id="defaults"),
    # d = 3 also counts and needs >= max(9, 9) = 9 moves: (1..3, 6) in A, (4, 1) and (4, 2) in B;
    # (4, 6) (8 moves), (5, 5), (5, 6), (4, 3), (4, 4), (3, 4) (7 or 8 moves) stay out
    pytest.param({"detour_max_start_distance": 3},
                 {0: DEFAULT_SET[0] | {(1, 6), (2, 6), (3, 6)},
                  1: DEFAULT_SET[1] | {(4, 1), (4, 2)}}, id="distance3"),
    # the ratio alone: d = 2 needs >= 9 moves, so (4, 5) (8) and (3, 3) (8) drop out
    pytest.param({"detour_min_ratio": 4.5, "detour_min_extra_steps": 0},
                 {0: {(1, 5), (2, 5), (3, 5)}, 1: {(3, 1), (3, 2)}}, id="ratio_only"),
    # the extra steps alone: d = 2 needs >= 11 moves: only (1, 5) of A (11); B's best is 10
    pytest.param({"detour_min_ratio": 1.0, "detour_min_extra_steps": 9},
                 {0: {(1, 5)}, 1: set()}, id="extra_only"),
    # d = 1 only: with corner cutting every free neighbour of the goal is one move away
    pytest.param({"detour_max_start_distance": 1}, {0: set(), 1: set()}, id="distance1"),
]


def criterion(moves: int, d: int, p: DataParams) -> bool:
    return (1 <= d <= p.detour_max_start_distance and moves >= p.detour_min_ratio * d
            and moves >= d + p.detour_min_extra_steps)


@pytest.mark.parametrize("changes,expected", CASES)
def test_detour_cells_are_exactly_the_hand_worked_set(changes, expected):
    params = DataParams(**changes)
    got = detour_cells(expert_steps(), GOALS, params)
    assert got.shape == OBSTACLES.shape and got.dtype == bool
    for m in (0, 1):
        cells = {(int(r), int(c)) for r, c in np.argwhere(got[m])}
        assert cells == expected[m], m  # sound and complete
        # brute force over the BFS move counts of every cell of the map gives the same set
        bfs = bfs_moves(OBSTACLES[m], GOALS[m])
        brute = {cell for cell, n in bfs.items() if criterion(n, chebyshev(cell, GOALS[m]), params)}
        assert brute == expected[m], m


def test_detour_criterion_names_the_cells_that_must_and_must_not_qualify():
    got = detour_cells(expert_steps(), GOALS, DataParams())  # 16x16 criterion: 2, 3, 6
    a, b = got
    # across the wall, 2 cells from the goal: 8 to 11 moves
    for cell in [(1, 5), (2, 5), (3, 5), (4, 5)]:
        assert a[cell], cell
    for cell in [(3, 1), (3, 2), (3, 3)]:
        assert b[cell], cell
    # next to the goal or 2 cells from it on its side of the wall: d moves, no detour
    for cell in [(1, 2), (1, 3), (2, 2), (3, 2), (3, 3), (2, 1), (4, 1), (4, 3)]:
        assert not a[cell], cell
    for cell in [(1, 2), (1, 3)]:
        assert not b[cell], cell
    assert not a[2, 3] and not b[1, 1]  # the goals themselves (d = 0)
    # the wall cells between goal and detour starts, and the border: no path at all
    for cell in [(1, 4), (2, 4), (3, 4), (0, 3)]:
        assert not a[cell], cell
    for cell in [(2, 1), (2, 2), (2, 3)]:
        assert not b[cell], cell
    # 3 cells away across the wall: long enough, but outside max_start_distance = 2
    assert not a[1, 6] and not b[4, 1]


# ---------------------------------------------------------------- lam annealing

def test_lam_anneal_formula_and_fixed_schedule():
    net = HJVIN(k=2, l_h=4, lam=0.99, lam_schedule="anneal", lam_start=0.9, lam_halving_steps=10)
    # lam_t = min(1 - 0.1 * 0.5 ** (t / 10), 0.99), worked out by hand at a few steps
    hand = {0: 0.9, 5: 1 - 0.1 * 2 ** -0.5, 10: 0.95, 20: 0.975, 30: 0.9875,
            40: 0.99, 1000: 0.99}  # from t = 40 on (1 - 0.00625 > 0.99) the cap holds
    for step, value in hand.items():
        assert net.lam_at(step) == pytest.approx(value, rel=1e-12, abs=1e-12), step
        assert net.lam_at(step) == pytest.approx(min(1 - 0.1 * 0.5 ** (step / 10), 0.99), abs=1e-12)
    assert float(net.vi.lam) == pytest.approx(0.9)  # starts at lam_start before any step
    net.schedule(20)
    assert float(net.vi.lam) == pytest.approx(0.975)

    fixed = HJVIN(k=2, l_h=4, lam=0.93, lam_schedule="fixed", lam_start=0.5, lam_halving_steps=10)
    assert float(fixed.vi.lam) == pytest.approx(0.93)
    for step in (0, 7, 10_000):
        assert fixed.lam_at(step) == 0.93
        fixed.schedule(step)
        assert float(fixed.vi.lam) == pytest.approx(0.93)


class LamProbe(L.Callback):
    """The step index at each batch start (callbacks run before the module's hook) and the lam
    the training step ran with."""

    def __init__(self):
        self.steps: list[int] = []
        self.lams: list[float] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.steps.append(trainer.global_step)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.lams.append(float(pl_module.net.vi.lam))


def test_lam_is_annealed_during_a_real_fit(tmp_path):
    cfg = make_cfg(tmp_path, "data.n_train=40", "model.margin=thesis", "model.lam_schedule=anneal",
                   "model.lam_halving_steps=2")
    assert cfg.model.lam == 0.99 and cfg.model.lam_start == 0.9  # the defaults used below
    module = module_of(cfg, "hjvin")
    probe = LamProbe()
    trainer = tiny_trainer([probe])
    trainer.fit(module, datamodule=GridDataModule(cfg, ("train", "val")))
    assert trainer.global_step == 5  # 40 maps / 8 per batch
    assert probe.steps == [0, 1, 2, 3, 4]
    # lam_t = min(1 - 0.1 * 0.5 ** (t / 2), 0.99) at t = 0 .. 4, by hand
    hand = [0.9, 1 - 0.1 * 2 ** -0.5, 0.95, 1 - 0.05 * 2 ** -0.5, 0.975]
    assert probe.lams == pytest.approx(hand, rel=1e-6)
    last = trainer.global_step - 1  # the last step index the schedule was called with
    assert float(module.net.vi.lam) == pytest.approx(min(1 - 0.1 * 0.5 ** (last / 2), 0.99), rel=1e-6)


# ---------------------------------------------------------------- optimizer and schedule

def optimized(opt: torch.optim.Optimizer) -> set[int]:
    return {id(p) for g in opt.param_groups for p in g["params"]}


@pytest.mark.parametrize("overrides,cls,lr,eps", [
    (["optim=rmsprop", "optim.lr=0.003", "optim.eps=1e-7"], torch.optim.RMSprop, 0.003, 1e-7),
    (["optim=adam", "optim.scheduler=none", "optim.lr=0.004", "optim.eps=1e-5"],
     torch.optim.Adam, 0.004, 1e-5),
])
def test_optimizer_from_config_without_scheduler(tmp_path, overrides, cls, lr, eps):
    cfg = make_cfg(tmp_path, *overrides)
    assert cfg.optim.scheduler == "none"
    module = module_of(cfg, "vin")
    opt = module.configure_optimizers()
    assert type(opt) is cls  # scheduler none: a bare optimizer, no dict, no scheduler
    assert len(opt.param_groups) == 1
    assert opt.param_groups[0]["lr"] == lr and opt.param_groups[0]["eps"] == eps
    assert optimized(opt) == {id(p) for p in module.parameters()}  # VIN: nothing frozen


def test_frozen_parameters_stay_out_of_the_optimizer(tmp_path):
    cfg = make_cfg(tmp_path, "optim.scheduler=none")
    module = module_of(cfg, "hjvin")
    net = module.net
    net.h.requires_grad_(False)  # as stage 2 freezes h (and r)
    net.r.requires_grad_(False)
    opt = module.configure_optimizers()
    ids = optimized(opt)
    frozen = [net.h.weight, net.h.bias, net.r.weight, net.b, net.kappa]  # b, kappa: off by default
    assert not ids & {id(p) for p in frozen}
    assert ids == {id(p) for p in module.parameters() if p.requires_grad}
    assert {id(net.vi.q.weight), id(net.vi.w), id(net.fc.weight), id(net.theta)} <= ids


class LrProbe(L.Callback):
    def __init__(self):
        self.lrs: list[float] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.lrs.append(trainer.optimizers[0].param_groups[0]["lr"])


def test_cosine_schedule_in_a_real_fit(tmp_path):
    cfg = make_cfg(tmp_path, "data.n_train=32", "optim=adam", "optim.lr=0.01",
                   "optim.scheduler=cosine")
    module = module_of(cfg, "vin")
    probe = LrProbe()
    trainer = tiny_trainer([probe], max_epochs=2)
    trainer.fit(module, datamodule=GridDataModule(cfg, ("train", "val")))
    total = 32 // 8 * 2  # maps / maps per batch x epochs
    assert trainer.estimated_stepping_batches == total == trainer.global_step
    config = trainer.lr_scheduler_configs[0]
    assert config.interval == "step"
    factor = config.scheduler.lr_lambdas[0]
    # 0.5 * (1 + cos(pi s / T)) at s = 0, T/4, T/2, 3T/4, T by hand, and 0 after T
    hand = {0: 1.0, total // 4: (2 + 2 ** 0.5) / 4, total // 2: 0.5, 3 * total // 4: (2 - 2 ** 0.5) / 4,
            total: 0.0, total + 1: 0.0, 2 * total: 0.0}
    for s, value in hand.items():
        assert factor(s) == pytest.approx(value, abs=1e-12), s
        expected = 0.5 * (1 + math.cos(math.pi * min(s, total) / total))
        assert factor(s) == pytest.approx(expected, abs=1e-12), s
    # the lr each training step ran with: lr0 times the factor at that step, stepped per batch
    assert probe.lrs == pytest.approx([0.01 * 0.5 * (1 + math.cos(math.pi * s / total))
                                       for s in range(total)], rel=1e-9)
    assert trainer.optimizers[0].param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)
    opt = trainer.optimizers[0]
    assert type(opt) is torch.optim.Adam and opt.param_groups[0]["eps"] == cfg.optim.eps == 1e-6


# ---------------------------------------------------------------- TensorBoard hparams

def run_in(out: Path, *overrides: str) -> dict:
    """test_train's in-process run, with the detour split and a bigger training set."""
    from test_train import run_in as run_tiny

    return run_tiny(out, "data.n_train=16", "data.n_detour=2", "model.k=3", "eval.splits=[test,detour]",
                    "trainer.max_epochs=1",
                    *overrides)


def test_log_hparams_writes_the_final_metrics(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    record = run_in(tmp_path / "run", "model.calibration.maps=8")
    assert record["status"] == "ok", record["error"]
    folder = tmp_path / "run" / "tb" / "hparams"
    assert list(folder.glob("events.out.tfevents.*"))
    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()

    contents = acc.PluginTagToContent("hparams")
    data = {tag: plugin_data_pb2.HParamsPluginData.FromString(raw) for tag, raw in contents.items()}
    experiment = next(d.experiment for d in data.values() if d.HasField("experiment"))
    start = next(d.session_start_info for d in data.values() if d.HasField("session_start_info"))

    headline = ("accuracy", "success_rate", "violation_rate")  # the thesis' three columns
    rows = record["results"]
    assert {(r["model"], r["split"]) for r in rows} == {
        (m, s) for m in ("vin", "hjvin", "expert") for s in ("test", "detour")}
    wanted = {f"hp/{r['model']}/{r['split']}/{m}": r[m] for r in rows for m in headline}
    assert len(wanted) == 3 * 2 * 3
    assert {mi.name.tag for mi in experiment.metric_infos} == set(wanted)
    for tag, value in wanted.items():
        events = acc.Scalars(tag)
        assert len(events) == 1, tag
        assert events[0].value == pytest.approx(value, rel=1e-6, abs=1e-7), tag  # float32

    # the hyperparameters next to them are the run's config
    hp = start.hparams
    assert hp["name"].string_value == "smoke"
    assert hp["model.k"].number_value == 3 and hp["data.grid_size"].number_value == 8
    assert hp["data.n_train"].number_value == 16 and hp["trainer.max_epochs"].number_value == 1
    assert hp["model.lam"].number_value == pytest.approx(0.99)
    assert hp["model.margin"].string_value == "calibrated"
    assert hp["model.failure_padding"].number_value == 1  # torch writes a bool as a number
