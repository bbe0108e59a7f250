"""The VI and HJ-VI modules against tabular value iteration written here in plain Python,
with hand-set kernels (one-hot shifts), plus the planners' gather and the margin calibration
against a numpy re-implementation of the whole network."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
import torch

from hjvin.imitation.transfer import calibrate_margin
from hjvin.planners.networks import HJVIN, VIN, HJValueIteration, ValueIteration

# the thesis' action order N S E W NE NW SE SW as (d_row, d_col), written out again
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]


# ---------------------------------------------------------------- references


def at(grid, r, c, off):
    """grid[r][c], or ``off`` where (r, c) lies off the grid."""
    h, w = len(grid), len(grid[0])
    return grid[r][c] if 0 <= r < h and 0 <= c < w else off


def tabular_vi(reward, gamma, k, arrival):
    """Tabular value iteration, V_0 = 0, off-grid value (and reward) 0, k updates of V.

    ``arrival=False``: Q_a(s) = R(s) + gamma V(s + delta_a) (reward at the state);
    ``arrival=True``:  Q_a(s) = R(s') + gamma V(s'), s' = s + delta_a (reward on arrival).
    Returns V_k (H x W) and Q_a from V_k (8 x H x W)."""
    h, w = reward.shape
    R = reward.tolist()

    def q_of(v, r, c, dr, dc):
        gain = at(R, r + dr, c + dc, 0.0) if arrival else R[r][c]
        return gain + gamma * at(v, r + dr, c + dc, 0.0)

    v = [[0.0] * w for _ in range(h)]
    for _ in range(k):
        v = [[max(q_of(v, r, c, dr, dc) for dr, dc in MOVES) for c in range(w)] for r in range(h)]
    q = [[[q_of(v, r, c, dr, dc) for c in range(w)] for r in range(h)] for dr, dc in MOVES]
    return np.array(v), np.array(q)


def hj_backup(kind, lam, l, g, best):
    if kind == "safety":  # eq. 3.7
        return (1 - lam) * l + lam * min(l, best)
    return (1 - lam) * min(l, g) + lam * min(max(g, best), l)  # eq. 3.8


def tabular_hj(l, g, lam, k, kind, off):
    """Tabular HJ value iteration with Q_a(s) = V(s + delta_a), V = ``off`` off the grid.

    V_0 = 0, so the first update sees max_a Q = 0 (every cell has an on-grid neighbour)."""
    h, w = l.shape
    v = [[0.0] * w for _ in range(h)]
    for _ in range(k):
        v = [
            [
                hj_backup(kind, lam, l[r, c], g[r, c],
                          max(at(v, r + dr, c + dc, off) for dr, dc in MOVES))
                for c in range(w)
            ]
            for r in range(h)
        ]
    q = [[[at(v, r + dr, c + dc, off) for c in range(w)] for r in range(h)] for dr, dc in MOVES]
    return np.array(v), np.array(q)


def bfs_reach(free, goal):
    """Free cells from which ``goal`` is reached through free cells by the 8 moves."""
    h, w = free.shape
    seen = np.zeros_like(free)
    seen[goal] = True
    todo = deque([goal])
    while todo:
        r, c = todo.popleft()
        for dr, dc in MOVES:  # moves are symmetric: search backwards from the goal
            nr, nc = r + dr, c + dc
            if 0 <= nr < h and 0 <= nc < w and free[nr, nc] and not seen[nr, nc]:
                seen[nr, nc] = True
                todo.append((nr, nc))
    return seen


def corr3x3(x, kernel, fill=0.0):
    """PyTorch conv2d (cross-correlation) of one H x W image, padding 1 with ``fill``."""
    h, w = x.shape
    p = np.full((h + 2, w + 2), fill, dtype=float)
    p[1:-1, 1:-1] = x
    out = np.zeros((h, w))
    for u in range(3):
        for v in range(3):
            out += kernel[u, v] * p[u : u + h, v : v + w]
    return out


def ref_plan(net, image):
    """The whole planner in numpy for one map ``2 x H x W``: reward, margins, V, Q."""
    sd = {k: v.detach().double().numpy() for k, v in net.state_dict().items()}
    hw, hb, rw = sd["h.weight"], sd["h.bias"], sd["r.weight"]
    hidden = [sum(corr3x3(image[i], hw[o, i]) for i in range(2)) + hb[o] for o in range(len(hb))]
    reward = sum(rw[0, o, 0, 0] * hidden[o] for o in range(len(hb)))
    qw, ww = sd["vi.q.weight"], sd["vi.w"]
    lq = qw.shape[0]
    rq = np.stack([corr3x3(reward, qw[a, 0]) for a in range(lq)])
    out = {"reward": reward}
    if isinstance(net, HJVIN):
        theta, b, kappa = (float(p.detach()) for p in (net.theta, net.b, net.kappa))
        if net.margin == "thesis":
            l = theta * reward
        elif net.zero_level == "learned":
            l = theta * reward + b
        else:
            l = theta * (reward - float(net.r_zero))
        g = kappa * (2.0 * (image[1] > 0) - 1.0)
        fill = l.min() - 1.0 if net.vi.failure_padding else 0.0
        lam = float(net.vi.lam)
        kind = net.vi.kind

        def backup(best):
            if kind == "safety":
                return (1 - lam) * l + lam * np.minimum(l, best)
            return (1 - lam) * np.minimum(l, g) + lam * np.minimum(np.maximum(g, best), l)

        out.update(l=l, g=g)
    else:
        fill = 0.0

        def backup(best):
            return best

    v = backup(rq.max(0))
    for _ in range(net.k - 1):
        q = rq + np.stack([corr3x3(v, ww[a, 0], fill) for a in range(lq)])
        v = backup(q.max(0))
    q = rq + np.stack([corr3x3(v, ww[a, 0], fill) for a in range(lq)])
    out.update(value=v, q=q, logits=np.einsum("ac,chw->ahw", sd["fc.weight"], q))
    return out


# ---------------------------------------------------------------- hand-set kernels


def shift_kernels(gain):
    """w with conv(V, w)[a] at (i, j) = gain * V(i + dr_a, j + dc_a): cross-correlation reads
    the tap [1 + dr, 1 + dc] at (i + dr, j + dc)."""
    w = torch.zeros(8, 1, 3, 3, dtype=torch.float64)
    for a, (dr, dc) in enumerate(MOVES):
        w[a, 0, 1 + dr, 1 + dc] = gain
    return w


def set_vi(vi, q, w):
    with torch.no_grad():
        vi.q.weight.copy_(q)
        vi.w.copy_(w)
    return vi


def random_free_maps(rng, n, h, w, density, ring=True):
    """i.i.d. obstacles, an optional wall ring, a free goal per map; ``free`` is ~obstacles."""
    obstacles = rng.random((n, h, w)) < density
    if ring:
        obstacles[:, [0, -1], :] = True
        obstacles[:, :, [0, -1]] = True
    goals = []
    for i in range(n):
        cells = np.argwhere(~obstacles[i])
        goals.append(tuple(cells[rng.integers(len(cells))]))
    return obstacles, goals


def as_map_tensor(x):
    return torch.as_tensor(np.asarray(x, dtype=np.float64))[:, None]  # B x 1 x H x W


# ---------------------------------------------------------------- VIN's VI module


@pytest.mark.parametrize("arrival", [False, True], ids=["reward_at_state", "reward_on_arrival"])
@pytest.mark.parametrize("k", [1, 2, 5, 20])
def test_vi_module_equals_tabular_value_iteration(k, arrival):
    rng = np.random.default_rng(k)
    reward = rng.normal(size=(2, 6, 7))
    gamma = 0.9
    q = torch.zeros(8, 1, 3, 3, dtype=torch.float64)
    for a, (dr, dc) in enumerate(MOVES):
        if arrival:
            q[a, 0, 1 + dr, 1 + dc] = 1.0  # R(s') (zero off the grid)
        else:
            q[a, 0, 1, 1] = 1.0  # R(s), the same in every channel
    vi = set_vi(ValueIteration(l_q=8).double(), q, shift_kernels(gamma))
    with torch.no_grad():
        q_mod, v_mod = vi(as_map_tensor(reward), k)
    assert q_mod.shape == (2, 8, 6, 7) and v_mod.shape == (2, 1, 6, 7)
    for b in range(2):
        v_ref, q_ref = tabular_vi(reward[b], gamma, k, arrival)
        np.testing.assert_allclose(v_mod[b, 0].numpy(), v_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(q_mod[b].numpy(), q_ref, rtol=0, atol=1e-10)


def test_vi_module_value_is_max_of_final_q_at_fixed_point():
    # gamma < 1 and many iterations: V converges, so max_a of the last Q equals V
    rng = np.random.default_rng(3)
    reward = rng.normal(size=(1, 5, 5))
    q = torch.zeros(8, 1, 3, 3, dtype=torch.float64)
    q[:, 0, 1, 1] = 1.0
    vi = set_vi(ValueIteration(l_q=8).double(), q, shift_kernels(0.5))
    with torch.no_grad():
        q_mod, v_mod = vi(as_map_tensor(reward), 80)
    np.testing.assert_allclose(q_mod.max(1).values.numpy(), v_mod[:, 0].numpy(), atol=1e-12)


# ---------------------------------------------------------------- HJ-VI module


def hj_margins(l, g):
    l_t, g_t = as_map_tensor(l), as_map_tensor(g)
    pad = l_t.amin(dim=(2, 3), keepdim=True) - 1.0  # as HJVIN.margins: below every margin
    return {"l": l_t, "g": g_t, "pad": pad}, pad


@pytest.mark.parametrize("padding", [True, False], ids=["failure_pad", "zero_pad"])
@pytest.mark.parametrize("lam", [0.9, 0.99, 1.0])
@pytest.mark.parametrize("kind", ["safety", "reach_avoid"])
def test_hj_module_equals_tabular_hj_backup(kind, lam, padding):
    rng = np.random.default_rng(int(lam * 100) + (kind == "safety"))
    l = rng.normal(size=(2, 6, 7))
    l[1] += 1.5  # the second map mostly safe, so pad differs between maps
    g = rng.normal(size=(2, 6, 7))
    k = 9
    vi = HJValueIteration(l_q=8, backup=kind, failure_padding=padding, lam=lam).double()
    set_vi(vi, torch.zeros(8, 1, 3, 3, dtype=torch.float64), shift_kernels(1.0))
    margins, pad = hj_margins(l, g)
    with torch.no_grad():
        q_mod, v_mod = vi(torch.zeros(2, 1, 6, 7, dtype=torch.float64), k, margins)
    for b in range(2):
        off = float(pad[b]) if padding else 0.0
        lam32 = float(vi.lam)  # the module keeps lam as a float32 buffer (0.9 -> 0.8999999762)
        assert not padding or off == pytest.approx(l[b].min() - 1.0)
        v_ref, q_ref = tabular_hj(l[b], g[b], lam32, k, kind, off)
        np.testing.assert_allclose(v_mod[b, 0].numpy(), v_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(q_mod[b].numpy(), q_ref, rtol=0, atol=1e-10)


def test_failure_padding_changes_only_the_off_grid_taps():
    # a safe map with one failure cell: pad = min l - 1 = -2. With zero padding the border
    # cells read 0 off the grid, with failure padding -2; V is the same (every cell keeps a
    # safe on-grid neighbour), so only the off-grid taps of the final Q differ
    l = np.full((1, 4, 5), 2.0)
    l[0, 2, 2] = -1.0
    vi_pad = HJValueIteration(l_q=8, backup="safety", failure_padding=True, lam=1.0).double()
    vi_zero = HJValueIteration(l_q=8, backup="safety", failure_padding=False, lam=1.0).double()
    for vi in (vi_pad, vi_zero):
        set_vi(vi, torch.zeros(8, 1, 3, 3, dtype=torch.float64), shift_kernels(1.0))
    margins, pad = hj_margins(l, l)
    with torch.no_grad():
        q_pad, v_pad = vi_pad(torch.zeros(1, 1, 4, 5, dtype=torch.float64), 3, margins)
        q_zero, v_zero = vi_zero(torch.zeros(1, 1, 4, 5, dtype=torch.float64), 3, margins)
    assert float(pad) == -2.0
    expected_v = np.zeros((4, 5))
    expected_v[2, 2] = -1.0
    np.testing.assert_array_equal(v_pad[0, 0].numpy(), expected_v)
    np.testing.assert_array_equal(v_zero[0, 0].numpy(), expected_v)
    for a, (dr, dc) in enumerate(MOVES):
        for r in range(4):
            for c in range(5):
                inside = 0 <= r + dr < 4 and 0 <= c + dc < 5
                v_next = expected_v[r + dr, c + dc] if inside else None
                assert q_pad[0, a, r, c] == (v_next if inside else -2.0)
                assert q_zero[0, a, r, c] == (v_next if inside else 0.0)


@pytest.mark.parametrize("lam", [1.0, 0.99])
def test_reach_avoid_sign_equals_bfs_reachability(lam):
    rng = np.random.default_rng(11)
    obstacles, goals = random_free_maps(rng, 4, 7, 8, 0.3)
    # map 3: a wall column splits the interior; the goal on the left, the right unreachable
    obstacles[3] = False
    obstacles[3, [0, -1], :] = obstacles[3, :, [0, -1]] = True
    obstacles[3, :, 4] = True
    goals[3] = (3, 2)
    free = ~obstacles
    l = np.where(free, 1.0, -1.0)
    g = -np.ones_like(l)
    for b, goal in enumerate(goals):
        g[b][goal] = 1.0
    h, w = obstacles.shape[1:]
    vi = HJValueIteration(l_q=8, backup="reach_avoid", failure_padding=True, lam=lam).double()
    set_vi(vi, torch.zeros(8, 1, 3, 3, dtype=torch.float64), shift_kernels(1.0))
    margins, _ = hj_margins(l, g)
    with torch.no_grad():
        _, v = vi(torch.zeros(4, 1, h, w, dtype=torch.float64), h * w, margins)
    for b, goal in enumerate(goals):
        reach = bfs_reach(free[b], goal)
        np.testing.assert_array_equal(v[b, 0].numpy() > 0, reach, err_msg=f"map {b}")
        assert (v[b, 0].numpy()[obstacles[b]] < 0).all()
    assert not bfs_reach(free[3], goals[3])[:, 5:].any()  # the split really is unreachable


# each move's slip outcomes, written out by hand: the move itself and the two moves 45 degrees
# either side of it (N: NE, NW; E: NE, SE; NE: N, E; ...)
SLIPS = {(-1, 0): [(-1, 1), (-1, -1)], (1, 0): [(1, 1), (1, -1)], (0, 1): [(-1, 1), (1, 1)],
         (0, -1): [(-1, -1), (1, -1)], (-1, 1): [(-1, 0), (0, 1)], (-1, -1): [(-1, 0), (0, -1)],
         (1, 1): [(1, 0), (0, 1)], (1, -1): [(1, 0), (0, -1)]}


def tabular_robust(l, lam, k, off, slip=None):
    """Tabular robust HJ safety iteration: Q_a(s) = min over a's slip outcomes d of V(s + d),
    V = (1 - lam) l + lam min(l, max_a Q_a) (eq. 3.7 against the slip), V_0 = 0; returns V and
    the plain Q the policy head reads. ``slip``: the expectation under that slip instead,
    Q_a = (1 - slip) V(s + a) + slip / 2 (V(s + a+) + V(s + a-))."""
    h, w = l.shape

    def q_of(v, r, c, move):
        values = [at(v, r + dr, c + dc, off) for dr, dc in [move, *SLIPS[move]]]
        if slip is None:
            return min(values)
        return (1 - slip) * values[0] + slip / 2 * (values[1] + values[2])

    v = [[0.0] * w for _ in range(h)]
    for _ in range(k):
        v = [[hj_backup("safety", lam, l[r, c], None, max(q_of(v, r, c, m) for m in MOVES))
              for c in range(w)] for r in range(h)]
    # the head's Q is the plain one, Q_a(s) = V(s + delta_a), of the robust V
    q = [[[at(v, r + dr, c + dc, off) for c in range(w)] for r in range(h)] for dr, dc in MOVES]
    return np.array(v), np.array(q)


@pytest.mark.parametrize("kind", ["robust", "expected"])
@pytest.mark.parametrize("padding", [True, False], ids=["failure_pad", "zero_pad"])
@pytest.mark.parametrize("lam", [0.9, 1.0])
def test_robust_module_equals_tabular_robust_backup(lam, padding, kind):
    rng = np.random.default_rng(int(lam * 10) + padding)
    l = rng.normal(size=(2, 6, 7))
    l[1] += 1.5
    k = 9
    slip = 0.3 if kind == "expected" else None
    vi = HJValueIteration(l_q=8, backup=kind, failure_padding=padding, lam=lam,
                          slip=slip or 0.1).double()
    set_vi(vi, torch.zeros(8, 1, 3, 3, dtype=torch.float64), shift_kernels(1.0))
    assert vi.backup_code() is None  # the plain loop runs it
    margins, pad = hj_margins(l, l)
    with torch.no_grad():
        q_mod, v_mod = vi(torch.zeros(2, 1, 6, 7, dtype=torch.float64), k, margins)
    for b in range(2):
        v_ref, q_ref = tabular_robust(l[b], float(vi.lam), k, float(pad[b]) if padding else 0.0,
                                      slip)
        np.testing.assert_allclose(v_mod[b, 0].numpy(), v_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(q_mod[b].numpy(), q_ref, rtol=0, atol=1e-10)


def test_robust_combine_takes_the_worst_slip_outcome_and_keeps_extra_channels():
    q = torch.randn(3, 10, 20, dtype=torch.float64)
    vi = HJValueIteration(l_q=10, backup="robust")
    out = vi.combine(q)
    for a, move in enumerate(MOVES):
        others = [MOVES.index(m) for m in SLIPS[move]]
        expected = torch.minimum(q[:, a], torch.minimum(q[:, others[0]], q[:, others[1]]))
        torch.testing.assert_close(out[:, a], expected, rtol=0, atol=0)
    torch.testing.assert_close(out[:, 8:], q[:, 8:], rtol=0, atol=0)
    with pytest.raises(ValueError, match="l_q"):
        HJValueIteration(l_q=6, backup="robust")


def test_robust_safe_set_with_lam_one_equals_brute_force_invariance():
    # lam = 1, V_0 = 0: V stays 0 exactly on the free cells from which some move keeps every
    # slip outcome in that set forever (the greatest such set, by brute-force pruning), and
    # falls below 0 elsewhere; the robust set lies inside the deterministic one
    rng = np.random.default_rng(8)
    obstacles, _ = random_free_maps(rng, 4, 8, 9, 0.2)
    obstacles[3] = True
    obstacles[3, 2:4, 1:8] = False  # a corridor two cells high: safe for the robust player
    obstacles[3, 6, 1:8] = False  # one cell high: every move along it can slip into a wall
    free = ~obstacles
    l = np.where(free, 1.0, -1.0)
    h, w = free.shape[1:]
    vi = HJValueIteration(l_q=8, backup="robust", failure_padding=True, lam=1.0).double()
    det = HJValueIteration(l_q=8, backup="safety", failure_padding=True, lam=1.0).double()
    for m in (vi, det):
        set_vi(m, torch.zeros(8, 1, 3, 3, dtype=torch.float64), shift_kernels(1.0))
    margins, _ = hj_margins(l, l)
    zeros = torch.zeros(4, 1, h, w, dtype=torch.float64)
    with torch.no_grad():
        v = vi(zeros, h * w, margins)[1][:, 0].numpy()
        v_det = det(zeros, h * w, margins)[1][:, 0].numpy()
    for b in range(4):
        safe = free[b].copy()
        while True:
            keep = np.array([[safe[r, c] and any(
                all(at(safe.tolist(), r + dr, c + dc, False) for dr, dc in [m, *SLIPS[m]])
                for m in MOVES) for c in range(w)] for r in range(h)])
            if (keep == safe).all():
                break
            safe = keep
        np.testing.assert_array_equal(v[b] >= 0, safe, err_msg=f"map {b}")
        assert (v[b] <= v_det[b] + 1e-12).all()
    assert (v[3, 2:4, 1:8] == 0).all() and (v[3, 6, 1:8] < 0).all() and (v_det[3, 6, 1:8] == 0).all()


def test_safety_backup_with_lam_one_keeps_free_cells_with_a_free_neighbour():
    # eq. 3.7, lam = 1: V = min(l, max_a V(s')). Starting from V_0 = 0, V stays 0 on a free
    # cell that has a free neighbour (it can stay in the safe set forever) and falls to the
    # failure value -1 on obstacles and on free cells enclosed by obstacles.
    rng = np.random.default_rng(5)
    obstacles, _ = random_free_maps(rng, 3, 7, 7, 0.45)
    obstacles[2] = True
    obstacles[2, 4, 4] = False  # an isolated free cell
    obstacles[2, 1, 1] = obstacles[2, 2, 2] = False  # two diagonal neighbours, a free region
    free = ~obstacles
    l = np.where(free, 1.0, -1.0)
    vi = HJValueIteration(l_q=8, backup="safety", failure_padding=True, lam=1.0).double()
    set_vi(vi, torch.zeros(8, 1, 3, 3, dtype=torch.float64), shift_kernels(1.0))
    margins, _ = hj_margins(l, l)
    with torch.no_grad():
        _, v = vi(torch.zeros(3, 1, 7, 7, dtype=torch.float64), 49, margins)
    for b in range(3):
        expected = np.full((7, 7), -1.0)
        for r in range(7):
            for c in range(7):
                if free[b, r, c] and any(at(free[b].tolist(), r + dr, c + dc, False)
                                         for dr, dc in MOVES):
                    expected[r, c] = 0.0
        np.testing.assert_array_equal(v[b, 0].numpy(), expected)
        np.testing.assert_array_equal(v[b, 0].numpy()[obstacles[b]], l[b][obstacles[b]])
    assert v[2, 0, 4, 4] == -1.0 and v[2, 0, 1, 1] == 0.0 and v[2, 0, 2, 2] == 0.0


def test_hj_module_rejects_unknown_backup():
    with pytest.raises(ValueError, match="model.backup"):
        HJValueIteration(backup="reach")


# ---------------------------------------------------------------- planners: gather and batching


def random_net(kind, seed, **kw):
    torch.manual_seed(seed)
    net = (VIN(k=4, l_h=4, l_q=5) if kind == "vin" else HJVIN(k=4, l_h=4, l_q=5, **kw)).double()
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(0.4 * torch.randn_like(p))
        if kind == "hjvin":
            net.theta.fill_(1.7)
            net.b.fill_(0.3)
            net.r_zero.fill_(-0.2)
            net.kappa.fill_(0.8)
    return net


def images_of(obstacles, goals):
    x = np.zeros((len(obstacles), 2) + obstacles.shape[1:])
    x[:, 0] = obstacles
    for i, (r, c) in enumerate(goals):
        x[i, 1, r, c] = 10.0
    return x


NETS = [
    ("vin", {}),
    ("hjvin", dict(backup="safety", failure_padding=True, margin="calibrated")),
    ("hjvin", dict(backup="reach_avoid", failure_padding=True, margin="calibrated", lam=0.9)),
    ("hjvin", dict(backup="safety", failure_padding=False, margin="thesis", lam=1.0)),
]


@pytest.mark.parametrize("kind,kw", NETS, ids=["vin", "hj_safety", "hj_reach_avoid", "hj_thesis"])
def test_planner_gather_equals_numpy_network_map_by_map(kind, kw):
    rng = np.random.default_rng(2)
    obstacles, goals = random_free_maps(rng, 3, 6, 6, 0.25)
    images = images_of(obstacles, goals)
    net = random_net(kind, 0, **kw)
    refs = [ref_plan(net, images[b]) for b in range(3)]
    # states on the three maps, in a mixed order
    map_index = np.array([2, 0, 1, 2, 0, 0, 1])
    rows = np.array([1, 4, 2, 3, 0, 5, 1])
    cols = np.array([4, 1, 2, 5, 0, 3, 1])
    x = torch.as_tensor(images)
    with torch.no_grad():
        logits = net(x, torch.as_tensor(map_index), torch.as_tensor(rows), torch.as_tensor(cols))
        every = net.policy_logits(x)
        batch = net.plan(x)
    assert logits.shape == (7, 8) and every.shape == (3, 8, 6, 6)
    for s, (b, r, c) in enumerate(zip(map_index, rows, cols, strict=True)):
        np.testing.assert_allclose(logits[s].numpy(), refs[b]["logits"][:, r, c], atol=1e-9)
    for b in range(3):
        np.testing.assert_allclose(every[b].numpy(), refs[b]["logits"], atol=1e-9)
        np.testing.assert_allclose(batch["q"][b].numpy(), refs[b]["q"], atol=1e-9)
        np.testing.assert_allclose(batch["value"][b, 0].numpy(), refs[b]["value"], atol=1e-9)
        np.testing.assert_allclose(batch["reward"][b, 0].numpy(), refs[b]["reward"], atol=1e-9)
        with torch.no_grad():  # a map alone gives what it gets in the batch: no leakage
            alone = net.plan(x[b : b + 1])
        for key in ("q", "value", "reward"):
            np.testing.assert_allclose(alone[key][0].numpy(), batch[key][b].numpy(), atol=1e-12)
    # policy_logits at (b, :, r, c) is forward at that cell
    np.testing.assert_allclose(every[map_index, :, rows, cols].numpy(), logits.numpy(), atol=1e-12)


def test_planner_gather_sees_every_cell_of_a_map():
    rng = np.random.default_rng(4)
    obstacles, goals = random_free_maps(rng, 2, 5, 6, 0.3)
    net = random_net("vin", 1)
    x = torch.as_tensor(images_of(obstacles, goals))
    rr, cc = np.meshgrid(np.arange(5), np.arange(6), indexing="ij")
    m = torch.as_tensor(np.repeat([0, 1], 30))
    r = torch.as_tensor(np.tile(rr.ravel(), 2))
    c = torch.as_tensor(np.tile(cc.ravel(), 2))
    with torch.no_grad():
        logits = net(x, m, r, c)
        every = net.policy_logits(x)
    np.testing.assert_allclose(logits.numpy(), every.permute(0, 2, 3, 1).reshape(60, 8).numpy(),
                               atol=1e-12)


# ---------------------------------------------------------------- HJ-VIN margins


@pytest.mark.parametrize("margin, zero_level", [("thesis", "fixed"), ("calibrated", "learned"),
                                                ("calibrated", "fixed")])
def test_hjvin_margins(margin, zero_level):
    rng = np.random.default_rng(6)
    obstacles, goals = random_free_maps(rng, 2, 6, 6, 0.3)
    images = images_of(obstacles, goals)
    net = random_net("hjvin", 3, margin=margin, zero_level=zero_level, backup="reach_avoid")
    with torch.no_grad():
        net.theta.fill_(2.5)
        net.b.fill_(-3.0)
        net.r_zero.fill_(0.7)
        net.kappa.fill_(4.0)
        out = net.plan(torch.as_tensor(images))
    expected = {"thesis": 2.5 * out["reward"], "learned": 2.5 * out["reward"] - 3.0,
                "fixed": 2.5 * (out["reward"] - 0.7)}[margin if margin == "thesis" else zero_level]
    torch.testing.assert_close(out["l"], expected, rtol=0, atol=1e-12)
    for b in range(2):
        ref_r = ref_plan(net, images[b])["reward"]
        np.testing.assert_allclose(out["reward"][b, 0].numpy(), ref_r, atol=1e-10)
        goal = np.zeros((6, 6), bool)
        goal[goals[b]] = True
        np.testing.assert_array_equal(out["g"][b, 0].numpy(), np.where(goal, 4.0, -4.0))
        assert out["pad"].shape == (2, 1, 1, 1)
        assert float(out["pad"][b]) == pytest.approx(out["l"][b].min().item() - 1.0)
    # only the calibrated margin with a learned zero level trains a bias
    assert net.b.requires_grad == (margin == "calibrated" and zero_level == "learned")
    assert net.theta.requires_grad
    with pytest.raises(ValueError, match="model.zero_level"):
        HJVIN(k=2, l_h=4, zero_level="moving")


@pytest.mark.parametrize("k", [0, -1])
def test_planners_reject_k_below_one(k):
    with pytest.raises(ValueError, match="model.k"):
        HJVIN(k=k, l_h=4)
    with pytest.raises(ValueError, match="model.k"):
        VIN(k=k, l_h=4)


@pytest.mark.parametrize("h_kernel", [3, 1])
@pytest.mark.parametrize("cls", [VIN, HJVIN])
def test_obstacle_reward_init_is_a_per_cell_reward(cls, h_kernel):
    # R = r(h(X)) at init, against the reward written out cell by cell: -10 on obstacles,
    # -0.5 + 10 (the goal channel's value) at the goal, -0.5 elsewhere; off-grid cells add nothing
    rng = np.random.default_rng(0)
    obstacles = rng.random((3, 7, 6)) < 0.3
    goals = np.array([[0, 0], [3, 2], [6, 5]])
    obstacles[np.arange(3), goals[:, 0], goals[:, 1]] = False
    images = np.zeros((3, 2, 7, 6), dtype=np.float32)
    images[:, 0] = obstacles
    images[np.arange(3), 1, goals[:, 0], goals[:, 1]] = 10.0
    net = cls(k=2, l_h=6, reward_init="obstacle", h_kernel=h_kernel)
    with torch.no_grad():
        reward = net.reward(torch.from_numpy(images))[:, 0].numpy()
    expected = np.full((3, 7, 6), -0.5)
    expected[obstacles] = -10.0
    expected[np.arange(3), goals[:, 0], goals[:, 1]] = 9.5
    np.testing.assert_allclose(reward, expected, atol=1e-5)
    with pytest.raises(ValueError, match="model.reward_init"):
        cls(k=2, l_h=6, reward_init="ones")


@pytest.mark.parametrize("cls", [VIN, HJVIN])
def test_a_1x1_h_reads_each_cell_alone(cls):
    # h_kernel=1 at the random init: R of a cell is an affine function of that cell's own two
    # input channels, computed here from h and r's weights cell by cell, and its gradient
    # reaches a 1x1 h
    torch.manual_seed(3)
    net = cls(k=2, l_h=5, w_init="zeros", reward_init="default", fc_init="random", h_kernel=1)
    images = (torch.rand(2, 2, 6, 5) < 0.3).float()
    images[:, 1] *= 10.0
    reward = net.reward(images)[:, 0]
    weights = net.h.weight[:, :, 0, 0].detach().numpy()  # l_h x 2
    r = net.r.weight[0, :, 0, 0].detach().numpy()
    bias = net.h.bias.detach().numpy()
    expected = np.zeros((2, 6, 5))
    for b in range(2):
        for i in range(6):
            for j in range(5):
                expected[b, i, j] = r @ (weights @ images[b, :, i, j].numpy() + bias)
    np.testing.assert_allclose(reward.detach().numpy(), expected, atol=1e-5)
    reward.sum().backward()
    assert net.h.weight.grad.shape == (5, 2, 1, 1) and net.h.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="model.h_kernel"):
        cls(k=2, l_h=5, h_kernel=5)


def test_hjvin_loads_a_state_dict_from_before_the_fixed_zero_level():
    # older checkpoints hold theta and b but no c: c = -b / theta gives the same margin
    old = HJVIN(k=2, l_h=4).state_dict()
    old["theta"], old["b"] = torch.tensor(4.0), torch.tensor(200.0)
    del old["r_zero"]
    net = HJVIN(k=2, l_h=4)
    net.load_state_dict(old)
    assert float(net.r_zero) == pytest.approx(-50.0)


def test_hjvin_rejects_unknown_margin():
    with pytest.raises(ValueError, match="model.margin"):
        HJVIN(k=2, l_h=4, margin="literal")


# ---------------------------------------------------------------- calibrate_margin


def hand_set_vin(obstacle_reward, free_reward, goal_reward, gamma, k):
    """A VIN whose reward is R = obstacle_reward * obstacle + free_reward - 0.03 * (number of
    obstacle cells in the 3x3 block, a spread among free cells) + goal_reward * goal, and
    whose VI is the tabular one of ``tabular_vi`` (reward at the state, shift kernels)."""
    vin = VIN(k=k, l_h=4, l_q=8).double()
    with torch.no_grad():
        for p in vin.parameters():
            p.zero_()
        vin.h.weight[0, 0, 1, 1] = 1.0  # obstacle indicator
        vin.h.weight[1, 1, 1, 1] = 0.1  # goal channel is 10 at the goal: indicator
        vin.h.bias[2] = 1.0  # constant
        vin.h.weight[3, 0] = 1.0  # obstacles in the 3x3 block
        vin.r.weight[0, :, 0, 0] = torch.tensor([obstacle_reward - free_reward, goal_reward,
                                                 free_reward, -0.03], dtype=torch.float64)
        vin.vi.q.weight[:, 0, 1, 1] = 1.0
        vin.vi.w.copy_(shift_kernels(gamma))
    return vin


@pytest.mark.parametrize("obstacle_reward", [-5.0, 4.0], ids=["trained", "inverted"])
def test_calibrate_margin_puts_zero_level_between_obstacles_and_free_cells(obstacle_reward):
    rng = np.random.default_rng(8)
    obstacles, goals = random_free_maps(rng, 6, 8, 8, 0.25)
    images = images_of(obstacles, goals)
    gamma, k, headroom = 0.9, 12, 1.25
    vin = hand_set_vin(obstacle_reward, -0.2, 3.0, gamma, k)
    hjvin = HJVIN(k=k, l_h=4, l_q=8, margin="calibrated").double()
    hjvin.load_state_dict(vin.state_dict(), strict=False)  # stage 2 shares h, r

    # the statistics, independently: R by hand, V by tabular VI
    goal = images[:, 1] > 0
    free = ~obstacles & ~goal
    block = np.stack([corr3x3(o.astype(float), np.ones((3, 3))) for o in obstacles])
    reward = np.where(obstacles, obstacle_reward, -0.2) - 0.03 * block + 3.0 * goal
    value = np.stack([tabular_vi(reward[b], gamma, k, arrival=False)[0] for b in range(6)])
    v_max = value[~obstacles].max()
    assert v_max > 1.0  # the value scale, not the floor of 1, sets the level here
    level = headroom * v_max

    stats = calibrate_margin(hjvin, vin, torch.as_tensor(images), headroom)  # floored, 5 %
    assert stats["value_level"] == pytest.approx(level, abs=1e-9)
    assert stats["reward_obstacle_mean"] == pytest.approx(reward[obstacles].mean(), abs=1e-9)
    assert stats["reward_free_mean"] == pytest.approx(reward[free].mean(), abs=1e-9)
    with torch.no_grad():
        l = hjvin.plan(torch.as_tensor(images))["l"][:, 0].numpy()
    floor = -0.05 * level
    np.testing.assert_allclose(l, np.maximum(stats["theta"] * reward + stats["b"], floor), atol=1e-8)
    assert (l[obstacles] < 0).all() and (l[obstacles] >= floor - 1e-9).all()
    # the docstring's promise: the free cells from the 5th percentile of R up sit above the level
    assert (l[free] >= level - 1e-9).mean() >= 0.95
    assert (l[free] >= 0).all()
    assert float(hjvin.kappa) == pytest.approx(level)

    # the symmetric, unclamped form: obstacles mirror the free level, l stays linear in R
    stats = calibrate_margin(hjvin, vin, torch.as_tensor(images), headroom,
                             obstacle_level=1.0, value_quantile=0.99, floor=False)
    with torch.no_grad():
        l = hjvin.plan(torch.as_tensor(images))["l"][:, 0].numpy()
    np.testing.assert_allclose(l, stats["theta"] * reward + stats["b"], atol=1e-8)
    level = headroom * np.quantile(value[~obstacles], 0.99)
    assert stats["value_level"] == pytest.approx(level, abs=1e-9)
    assert (l[obstacles] <= -level + 1e-9).mean() >= 0.95


def test_margin_without_the_goal_does_not_see_the_goal():
    torch.manual_seed(0)
    net = HJVIN(5, l_h=6, margin_reward="no_goal", reward_init="default")  # R reads neighbours
    x = torch.zeros(2, 2, 6, 6)
    x[:, 0, 2, 3] = 1.0  # an obstacle, next to the goal on map 0 only
    x[0, 1, 2, 2] = 10.0
    x[1, 1, 5, 5] = 10.0
    l = net.plan(x)["l"]
    assert torch.allclose(l[0, 0, 2, 3], l[1, 0, 2, 3])  # the same obstacle, the same margin
    full = HJVIN(5, l_h=6, reward_init="default")
    full.load_state_dict(net.state_dict())
    l_full = full.plan(x)["l"]
    assert not torch.allclose(l_full[0, 0, 2, 3], l_full[1, 0, 2, 3])  # R reads the goal
    with pytest.raises(ValueError, match="model.margin_reward"):
        HJVIN(5, margin_reward="nope")
