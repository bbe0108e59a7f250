"""Learning from the papers' random init: the highway loss, the simplex value kernel and the
untrained row, each against an independent computation."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from hjvin.imitation.highway import highway_loss, hop_distances
from hjvin.planners.networks import VIN
from hjvin.worlds import experts
from hjvin.worlds.gridworld import network_input
from tests.reference import ref_graph
from tests.test_train import run_in


def random_maps(n=6, size=9, seed=0):
    rng = np.random.default_rng(seed)
    obstacles = rng.random((n, size, size)) < 0.3
    goals = np.stack([rng.integers(0, size, n), rng.integers(0, size, n)], 1)
    obstacles[np.arange(n), goals[:, 0], goals[:, 1]] = False
    return obstacles, goals


def bfs_hops(obstacles, goal):
    """Fewest moves to the goal, by a textbook BFS over the 8-connected free graph."""
    graph = ref_graph(obstacles, corner_cutting=True)
    reverse = {cell: [] for cell in graph}
    for u, edges in graph.items():
        for v, _, _ in edges:
            reverse[v].append(u)
    dist = np.full(obstacles.shape, -1)
    dist[goal] = 0
    todo = deque([goal])
    while todo:
        v = todo.popleft()
        for u in reverse[v]:
            if dist[u] < 0:
                dist[u] = dist[v] + 1
                todo.append(u)
    return dist


def test_hop_distances_are_a_breadth_first_search():
    obstacles, goals = random_maps()
    images = torch.from_numpy(network_input(obstacles, goals))
    by_pooling = hop_distances(images).numpy()
    by_shifts = experts.hop_distances(obstacles, goals)
    for i in range(len(obstacles)):
        expected = bfs_hops(obstacles[i], tuple(goals[i]))
        np.testing.assert_array_equal(by_pooling[i], expected)
        np.testing.assert_array_equal(by_shifts[i], expected)


def unrolled_q(net: VIN, images: torch.Tensor, k: int) -> list[torch.Tensor]:
    """Q_1 .. Q_K of a free-kernel VIN by F.conv2d, written out (zero padding off the grid)."""
    reward = net.reward(images)
    rq = F.conv2d(reward, net.vi.q.weight, padding=1)
    v = rq.amax(1, keepdim=True)
    out = []
    for _ in range(k):
        q = rq + F.conv2d(v, net.vi.w, padding=1)
        out.append(q)
        v = q.amax(1, keepdim=True)
    return out


def test_highway_loss_is_the_mean_cross_entropy_over_reached_depths():
    torch.manual_seed(0)
    obstacles, goals = random_maps(n=3, size=8, seed=1)
    images = torch.from_numpy(network_input(obstacles, goals))
    net = VIN(k=6, l_h=5, w_init="default", reward_init="default", fc_init="random")
    plan = net.plan(images, iterates=True)
    assert plan["q_iterates"].shape == (6, 3, 10, 8, 8)
    qs = unrolled_q(net, images, 6)
    for n in range(6):
        torch.testing.assert_close(plan["q_iterates"][n], qs[n], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(plan["q"], qs[-1], rtol=1e-4, atol=1e-4)
    free = np.argwhere(~obstacles)
    m, r, c = (torch.from_numpy(free[:, i]) for i in range(3))
    actions = torch.randint(0, 8, (len(m),))
    hops = torch.from_numpy(experts.hop_distances(obstacles, goals))[m, r, c]
    got = highway_loss(net.fc, plan["q_iterates"], m, r, c, actions, hops)
    terms = []
    for s in range(len(m)):  # state by state, depth by depth
        for n in range(6):
            if n + 1 >= int(hops[s]):
                logp = torch.log_softmax(net.fc(qs[n][m[s], :, r[s], c[s]]), 0)
                terms.append(-logp[actions[s]])
    torch.testing.assert_close(got, torch.stack(terms).mean(), rtol=1e-4, atol=1e-5)
    got.backward()  # it trains the VI module and the head
    assert net.vi.w.grad.abs().sum() > 0 and net.fc.weight.grad.abs().sum() > 0


def test_the_simplex_kernel_is_a_distribution_and_starts_uniform():
    torch.manual_seed(0)
    obstacles, goals = random_maps(n=2, size=7, seed=2)
    images = torch.from_numpy(network_input(obstacles, goals))
    net = VIN(k=5, l_h=4, w_init="zeros", reward_init="default", fc_init="random",
              w_form="simplex")
    kernel = net.vi.kernel()
    torch.testing.assert_close(kernel.flatten(1).sum(1), torch.ones(10))
    assert (kernel >= 0).all()
    # uniform at the start: one value-iteration step averages V over the 3x3 neighbourhood
    reward = net.reward(images)
    rq = F.conv2d(reward, net.vi.q.weight, padding=1)
    v = rq.amax(1, keepdim=True)
    for _ in range(5):
        q = rq + F.conv2d(v, torch.full((10, 1, 3, 3), 1 / 9), padding=1)
        v = q.amax(1, keepdim=True)
    torch.testing.assert_close(net.plan(images)["q"], q, rtol=1e-4, atol=1e-4)
    with torch.no_grad():
        net.vi.w_logits.normal_()
    torch.testing.assert_close(net.vi.kernel().flatten(1).sum(1), torch.ones(10))
    assert not hasattr(net.vi, "w")  # the logits are the only value-kernel parameter


def test_the_untrained_rows_are_what_a_run_without_learning_scores(tmp_path):
    """A run whose every step moves the weights by 1e-12 scores what its untrained rows say."""
    record = run_in(tmp_path / "run", "trainer.max_epochs=1", "trainer.limit_train_batches=1",
                    "optim.lr=1e-12", "stage2.lr=1e-12", "optim.scheduler=none",
                    "eval.untrained=true", "model.w_init=zeros", "model.reward_init=default",
                    "model.fc_init=random")
    rows = {r["model"]: r for r in record["results"] if r["split"] == "test"}
    assert {"vin@init", "hjvin@init"} <= set(rows)
    assert record["planners"]["vin@init"] == "VIN (untrained)"
    for name in ("vin", "hjvin"):
        for metric in ("accuracy", "success_rate", "violation_rate"):
            assert rows[name][metric] == rows[name + "@init"][metric], (name, metric)


def test_otsu_threshold_minimises_the_within_group_variance():
    from hjvin.imitation.transfer import otsu_threshold

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(-8, 1.0, 300), rng.normal(2, 0.7, 900)])
    t = otsu_threshold(torch.from_numpy(x))

    def within(c):  # brute force over the sorted values
        a, b = x[x < c], x[x >= c]
        return len(a) * a.var() + len(b) * b.var() if len(a) and len(b) else np.inf

    best = min(np.sort(x)[1:], key=within)
    assert within(t) <= within(best) * 1.01
    assert -6 < t < 0  # between the two groups


def test_the_learned_failure_set_is_the_low_value_side_of_the_reward():
    from hjvin.imitation.transfer import learned_failure_set

    reward = torch.tensor([[[[5.0, 5.1, -1.0, -1.1], [5.2, -0.9, -1.0, 9.0]]]])
    goal = torch.zeros_like(reward, dtype=torch.bool)
    goal[..., 1, 3] = True  # the goal's own reward is left out of the split
    high_is_bad = torch.tensor([[[[0.0, 0.1, 3.0, 3.1], [0.2, 2.9, 3.0, 9.0]]]])
    marked = learned_failure_set(reward, high_is_bad, goal)
    assert marked[0, 0].tolist() == [[True, True, False, False], [True, False, False, True]]
    marked = learned_failure_set(reward, -high_is_bad, goal)  # the other sign: the other side
    assert marked[0, 0, 0].tolist() == [False, False, True, True]


def test_the_curriculum_counts_near_states_first_then_every_state():
    from types import SimpleNamespace

    from hjvin.data.splits import GridData  # noqa: F401  (the collate's input type)
    from hjvin.imitation.batches import MapCollate
    from hjvin.imitation.lit import PlannerModule

    obstacles, goals = random_maps(n=4, size=8, seed=4)
    free = [np.argwhere(~o) for o in obstacles]
    data = SimpleNamespace(
        obstacles=obstacles, goals=goals, n_maps=4,
        pair_map=np.concatenate([np.full(len(f), i) for i, f in enumerate(free)]),
        pair_pos=np.concatenate(free).astype(np.int16),
        pair_action=np.zeros(sum(map(len, free)), dtype=np.int64),
        optimal_mask=np.ones((sum(map(len, free)), 8), dtype=bool))
    batch = MapCollate(data)(list(range(4)))
    expected = torch.from_numpy(experts.hop_distances(obstacles, goals))
    np.testing.assert_array_equal(batch.hops, expected[batch.map_index, batch.rows, batch.cols])

    node = {"_target_": "hjvin.planners.networks.VIN", "k": 4, "l_h": 4, "w_init": "zeros",
            "reward_init": "default", "fc_init": "random"}
    optim = {"name": "adam", "lr": 0.01, "eps": 1e-6, "scheduler": "none", "curriculum": 2}
    module = PlannerModule("vin", node, optim, {"horizon_factor": 2.0})
    module.log = lambda *a, **k: None
    steps = {"now": 0}
    module._trainer = SimpleNamespace(num_training_batches=10)
    type(module).global_step = property(lambda self: steps["now"])  # noqa: B010
    try:
        assert module.curriculum_reach(batch.images) == 2.0  # the start: 2 moves
        assert module.curriculum_reach(batch.images) < 16
        near = batch.hops <= 2
        logits = module.net(batch.images, batch.map_index, batch.rows, batch.cols)
        want = F.cross_entropy(logits[near], batch.actions[near])
        torch.testing.assert_close(module.step(batch, "train"), want)
        steps["now"] = 10  # one epoch of two: half way to width + height
        assert module.curriculum_reach(batch.images) == 2 + 0.5 * 16
        steps["now"] = 20  # done: every state counts
        assert module.curriculum_reach(batch.images) is None
        torch.testing.assert_close(module.step(batch, "train"),
                                   F.cross_entropy(logits, batch.actions))
    finally:
        del type(module).global_step


def test_recipe_thesis_sets_no_weight_by_hand():
    """Under recipe=thesis every parameter of VIN and HJ-VIN is PyTorch's own init (drawn in the
    constructor's order) or zero (w, the public VIN's), and the prior's inits are not applied."""
    from hydra import compose, initialize_config_dir
    from torch import nn

    import hjvin.config  # noqa: F401  (resolvers)
    from hjvin.planners.registry import planner_specs
    from tests.test_train import CONF

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=["recipe=thesis"])
    assert cfg.recipe == "thesis" and cfg.optim.curriculum > 0
    for spec in planner_specs(cfg):
        torch.manual_seed(0)
        net = spec.build()
        torch.manual_seed(0)  # the same layers, PyTorch's init, in the order VIN makes them
        l_q, l_h = net.vi.q.out_channels, net.h.out_channels
        q = nn.Conv2d(1, l_q, 3, padding=1, bias=False)
        h = nn.Conv2d(2, l_h, 1)  # the recipe's 1x1 h (model.h_kernel)
        r = nn.Conv2d(l_h, 1, 1, bias=False)
        fc = nn.Linear(l_q, 8, bias=False)
        for mine, plain in ((net.vi.q, q), (net.h, h), (net.r, r), (net.fc, fc)):
            for (name, a), (_, b) in zip(mine.named_parameters(), plain.named_parameters(),
                                         strict=True):
                assert torch.equal(a, b), (spec.name, name)
        assert torch.count_nonzero(net.vi.w) == 0, spec.name
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        prior = compose("config")
    assert prior.recipe == "prior" and prior.model.w_init == "shift"


@pytest.mark.parametrize("recipe", ["prior", "thesis", "random_head"])
def test_every_recipe_runs_with_every_margin(recipe, tmp_path):
    record = run_in(tmp_path / "run", f"recipe={recipe}", "trainer.max_epochs=1",
                    "stage2.max_epochs=1", "planner=[vin,hjvin,hjvin_obs,hjvin_lit]",
                    "trainer.limit_train_batches=2", "eval.untrained=true")
    assert record["status"] == "ok", record["error"]
    assert record["config"]["recipe"] == recipe
    names = {r["model"] for r in record["results"]}
    for planner in ("vin", "hjvin", "hjvin_obs", "hjvin_lit"):
        assert {planner, planner + "@init"} <= names
    assert record["planners"]["hjvin_obs"] == "HJ-VIN (privileged: margin fitted to the obstacle map)"


def test_the_fitted_margin_undoes_a_reward_that_marks_obstacles_a_cell_off():
    """A VIN's R may mark each obstacle on its neighbour (R is a 3x3 convolution, and q can read
    it back); the fitted kernel reads R one cell over and so recovers the obstacles."""
    from hjvin.imitation.transfer import fit_kernel
    from hjvin.planners.networks import FIT, HJVIN

    obstacles, goals = random_maps(n=40, size=10, seed=5)
    obs = torch.from_numpy(obstacles)[:, None]
    shifted = torch.zeros_like(obs)
    shifted[..., :, 1:] = obs[..., :, :-1]  # R at (r, c) marks the obstacle at (r, c - 1)
    reward = torch.where(shifted, -35.0, 0.3) + 0.01 * torch.randn(obs.shape)
    interior = torch.zeros_like(obs)
    interior[..., 1:-1, 1:-2] = True  # where R holds the cell's information at all
    kernel = fit_kernel(reward, obs, interior)
    centre = FIT // 2
    peak = divmod(int(kernel.abs().flatten().argmax()), FIT)
    assert peak == (centre, centre + 1)  # it reads R one cell east: where that cell is marked
    net = HJVIN(k=3, w_init="zeros", reward_init="default", fc_init="random")
    net.l_kernel.copy_(kernel)
    net.l_fitted.fill_(True)
    aligned = net.aligned(reward)
    assert (aligned[obs & interior] < 0).all() and (aligned[~obs & interior] > 0).all()


def test_the_end_of_run_summary_says_what_training_gained():
    from hjvin.metrics.protocol import training_gains

    def row(model, split, success, display=None):
        return {"model": model, "split": split, "grid_size": 16, "k": 20, "slip": 0.0,
                "success_rate": success, "display": display or model}

    rows = [row("vin", "test", 0.99, "VIN"), row("vin", "detour", 0.80, "VIN"),
            row("vin@init", "test", 0.10), row("vin@init", "detour", 0.0),
            row("hjvin", "test", 0.95, "HJ-VIN"), row("vin@init+shield", "test", 0.5)]
    assert training_gains(rows) == ("gained by training (success, points): VIN +89.00 test / "
                                    "+80.00 detour")
    assert training_gains([r for r in rows if "@init" not in r["model"]]) == ""
