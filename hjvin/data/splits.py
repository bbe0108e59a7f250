"""Datasets of expert demonstrations: the general splits and the detour set (thesis 4.1, 4.2).

Each map is stored once (obstacles + goal); labelled (state, action) pairs and trajectories
are index tables into the maps, never per-sample image copies.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from hjvin.core.compat import SPLIT_KEY_ADDED, at_old_value
from hjvin.core.errors import ConfigError
from hjvin.worlds.experts import (
    bits_to_mask,
    expert_policy,
    goal_distances,
    mask_to_bits,
    optimal_actions,
    policy_steps,
    random_tie_policy,
    rollout_expert,
    sample_starts,
)
from hjvin.worlds.gridworld import World
from hjvin.worlds.kinds import MapKind, kind_names, map_kind
from hjvin.worlds.slip_paths import action_bits, max_reach_paths, robust_paths

SPLITS = ("train", "val", "test", "detour")
GENERATOR_VERSION = 1  # bump when generation changes: it is part of every cache key
# Maps drawn per round: the maps still wanted x the draws one kept map takes on average (most
# general maps qualify; on 16x16 about 1 in 13 has a detour start), within these bounds.
DRAWS_PER_KEPT = {"train": 1.3, "val": 1.3, "test": 1.3, "detour": 16.0}
DRAW_BATCH = (64, 20000)
# map cells whose expert tables (distances, moves, optimal sets, policy: ~100 bytes a cell) are
# held at once; maps are judged and labelled this many at a time
CHUNK_CELLS = 1 << 20
TIE_BREAKS = ("first", "random")  # data.tie_break: which optimal action the expert takes
# data.expert: who labels the paths (docs/method.md#experts-that-know-the-dynamics)
EXPERTS = ("dijkstra", "robust", "max_reach")
# the slip-aware experts' horizon H0 = ceil(factor x the Dijkstra path length): the rollout
# horizon the evaluation gives each start at its default eval.horizon_factor (conf/config.yaml)
EXPERT_HORIZON_FACTOR = 2.0
# DataParams fields that only the test and detour splits read: an evaluation may change them
# and still draw its maps apart from the run's own train and val maps
EVALUATION_ONLY = ("n_test", "n_detour", "detour_max_start_distance", "detour_min_ratio",
                   "detour_min_extra_steps")


@dataclass(frozen=True)
class DataParams:
    """Everything that determines a split's contents (and so its cache key)."""

    seed: int = 0
    grid_size: int = 16
    n_train: int = 5000
    n_val: int = 500
    n_test: int = 1000
    n_detour: int = 1000
    paths_per_domain: int = 7
    world_kind: str = "obstacles"  # data.world: a map kind of hjvin.worlds.kinds (maze, ...)
    max_obstacles: int = 50
    max_obstacle_size: int = 2
    corner_cutting: bool = True
    moves: str = "moore"  # data.moves: the world's move set (World.moves)
    tie_break: str = "first"  # or "random": docs/method.md#the-tie-rule
    # who labels the paths: the Dijkstra expert, or one that knows slip expert_slip (robust:
    # the robust oracle's policy; max_reach: the time-varying max-reach policy, with the
    # horizon H0 - t). At expert_slip 0 both label the Dijkstra expert's paths: max_reach its
    # very moves (its ties go to the Dijkstra move), robust the first-tie expert's (its ties go
    # to the first action), though their optimal sets differ (every move that still reaches the
    # goal within H0 - t moves, for max_reach). Ignored (and not keyed) with dijkstra.
    expert: str = "dijkstra"
    expert_slip: float = 0.0
    detour_max_start_distance: int = 2
    detour_min_ratio: float = 3.0
    detour_min_extra_steps: int = 6
    max_draws_factor: int = 200  # give up after this many draws per wanted map

    def __post_init__(self):
        if self.tie_break not in TIE_BREAKS:
            raise ConfigError(f"data.tie_break={self.tie_break!r}: must be one of {', '.join(TIE_BREAKS)}")
        if self.expert not in EXPERTS:
            raise ConfigError(f"data.expert={self.expert!r}: must be one of {', '.join(EXPERTS)}")
        slip = self.expert_slip
        if isinstance(slip, bool) or not isinstance(slip, int | float) or not 0 <= slip < 1:
            raise ConfigError(f"data.expert_slip={slip!r}: must be a number in [0, 1)")
        if self.world_kind not in kind_names():
            raise ConfigError(f"data.world={self.world_kind!r}: must be one of "
                              f"{', '.join(kind_names())}")

    def world(self) -> World:
        """The rules the split is generated, labelled and judged under."""
        return World(corner_cutting=self.corner_cutting, moves=self.moves)

    def map_kind(self) -> MapKind:
        """The kind of map the split draws (``data.world``)."""
        return map_kind(self.world_kind)

    def split_size(self, split: str) -> int:
        if split not in SPLITS:
            raise ConfigError(f"split={split!r}: must be one of {', '.join(SPLITS)}")
        return getattr(self, f"n_{split}")

    def same_training_maps(self, other: DataParams) -> bool:
        """True when ``other`` draws the same train and val maps: it differs at most in the
        evaluation splits' sizes and the detour criterion (EVALUATION_ONLY), which the earlier
        splits' draws never read. Their cache keys still differ (every key holds every size)."""
        return replace(self, **{f: getattr(other, f) for f in EVALUATION_ONLY}) == other

    def cache_key(self, split: str) -> str:
        # a key added after splits were cached, at the value the splits from before it were
        # drawn at, is left out: their keys stay (the expert's slip goes with the expert)
        keyed = at_old_value({k: v for k, v in asdict(self).items() if k != "max_draws_factor"},
                             SPLIT_KEY_ADDED)
        if "expert" in keyed:
            keyed["expert_slip"] = float(self.expert_slip)  # 0 and 0.0: one key
        kind = self.map_kind()
        if not kind.keyed_by_name:  # the obstacles world: likewise
            del keyed["world_kind"]
        if not kind.obstacle_counts:  # e.g. a maze has no squares to draw
            del keyed["max_obstacles"], keyed["max_obstacle_size"]
        keyed.update(kind.key_entries())  # its generator's version, if it has one
        if split != "detour":  # the detour criterion does not change the general splits
            keyed = {k: v for k, v in keyed.items() if not k.startswith("detour_")}
        keyed.update(split=split, n=self.split_size(split), version=GENERATOR_VERSION)
        text = repr(sorted(keyed.items()))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class GridData:
    """One split. ``N`` maps, ``T`` trajectories (map, start), ``M`` labelled pairs."""

    obstacles: np.ndarray  # N x H x W bool       obstacle or wall
    goals: np.ndarray  # N x 2 int16              goal (row, col)
    traj_map: np.ndarray  # T int32               map of each trajectory
    traj_start: np.ndarray  # T x 2 int16         start (row, col)
    traj_steps: np.ndarray  # T int16             Dijkstra expert path length in moves (any data.expert)
    traj_cost: np.ndarray  # T float32            its path cost (1 / sqrt 2 per move)
    pair_map: np.ndarray  # M int32               map of each labelled state
    pair_pos: np.ndarray  # M x 2 int16           labelled state (row, col)
    pair_action: np.ndarray  # M int8             expert action
    pair_opt: np.ndarray  # M uint8               optimal-action bitmask (bit a: action a)
    pair_traj: np.ndarray  # M int32              trajectory of the pair (-1: unknown, imported)
    world: World  # the rules: every expert, rollout and metric of this split reads them here
    draws: int = 0  # maps drawn to obtain the N kept ones

    @property
    def n_maps(self) -> int:
        return len(self.obstacles)

    @property
    def labelled_steps(self) -> np.ndarray:
        """``T``: the moves of each labelled path (its pairs): ``traj_steps`` for the Dijkstra
        expert, the slip-aware expert's own path length otherwise (data.expert)."""
        known = self.pair_traj >= 0
        return np.bincount(self.pair_traj[known], minlength=len(self.traj_map))

    @property
    def optimal_mask(self) -> np.ndarray:
        """``M x 8`` bool: the optimal-action sets of the labelled pairs."""
        return bits_to_mask(self.pair_opt)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("draws", "world")}
        out["draws"] = np.array(self.draws)
        return out

    def map_hashes(self) -> list[bytes]:
        return _digests(self.obstacles, self.goals)

    def stats(self) -> dict[str, float]:
        h, w = self.obstacles.shape[1:]
        cheb = np.abs(self.traj_start.astype(int) - self.goals[self.traj_map].astype(int)).max(1)
        return {
            "domains": self.n_maps,
            "trajectories": len(self.traj_map),
            "labelled_pairs": len(self.pair_map),
            "mean_path_length": float(self.traj_steps.mean()) if len(self.traj_steps) else 0.0,
            "max_path_length": int(self.traj_steps.max()) if len(self.traj_steps) else 0,
            "obstacle_density": float(self.obstacles[:, 1:-1, 1:-1].mean()),
            "mean_detour_ratio": float((self.traj_steps / np.maximum(cheb, 1)).mean()),
            "mean_optimal_actions": float(self.optimal_mask.sum(1).mean()),
            "grid": f"{h}x{w}",
            "draws": self.draws,
        }


def _digests(obstacles: np.ndarray, goals: np.ndarray) -> list[bytes]:
    """A digest per map of (obstacles, goal): equal maps of two splits have equal digests."""
    packed = np.packbits(obstacles.reshape(len(obstacles), -1), axis=1)
    goals = goals.astype(np.int16)
    return [
        hashlib.blake2b(p.tobytes() + g.tobytes(), digest_size=16).digest()
        for p, g in zip(packed, goals, strict=True)
    ]


def detour_cells(
    steps: np.ndarray, goals: np.ndarray, params: DataParams
) -> np.ndarray:
    """``N x H x W`` bool: starts whose expert path is a detour (docs/method.md#the-detour-set):
    Chebyshev distance to the goal d in [1, max_start_distance], and expert path length in
    moves >= min_ratio * d and >= d + min_extra_steps."""
    h, w = steps.shape[1:]
    rows, cols = np.arange(h)[None, :, None], np.arange(w)[None, None, :]
    d = np.maximum(np.abs(rows - goals[:, 0, None, None]), np.abs(cols - goals[:, 1, None, None]))
    return (
        (d >= 1)
        & (d <= params.detour_max_start_distance)
        & (steps >= 0)
        & (steps >= params.detour_min_ratio * d)
        & (steps >= d + params.detour_min_extra_steps)
    )


def draw_batch(params: DataParams, split: str, still_wanted: int) -> int:
    """Maps drawn in the next round: the maps still wanted x the draws one kept map takes on
    average, within DRAW_BATCH (the kinds' generators bound their own temporaries)."""
    lo, hi = DRAW_BATCH
    return int(min(max(lo, still_wanted * DRAWS_PER_KEPT[split]), hi))


def generate_split(
    params: DataParams,
    split: str,
    exclude: set[bytes] = frozenset(),
) -> GridData:
    """Draw maps until ``n_<split>`` new ones qualify: enough reachable starts (general) or at
    least one detour start (detour), and not in ``exclude`` (maps of earlier splits).

    Memory stays bounded by the chunk sizes, not the split's: a drawn round is judged
    CHUNK_CELLS at a time, and only the kept maps (obstacles, goal, packed start candidates)
    are held until every map is drawn; then the starts are drawn (from the same stream, after
    the maps, as always) and the kept maps labelled chunk by chunk, their expert recomputed."""
    n_wanted = params.split_size(split)
    # each split has its own seed stream: SeedSequence(seed, split index)
    rng = np.random.default_rng([params.seed, SPLITS.index(split)])
    detour = split == "detour"
    k = params.paths_per_domain
    per = max(1, CHUNK_CELLS // params.grid_size**2)
    seen = set(exclude)
    parts: list[tuple] = []
    kept = draws = 0
    max_draws = params.max_draws_factor * n_wanted
    kind = params.map_kind()
    while kept < n_wanted:
        if draws >= max_draws:
            raise ConfigError(
                f"split {split!r}: only {kept} of {n_wanted} maps qualified in {draws} draws "
                f"(data.grid_size={params.grid_size}, "
                + (f"data.max_obstacles={params.max_obstacles}, " if kind.obstacle_counts
                   else f"data.world={kind.name}, ")
                + (
                    "data.detour.*" if detour
                    else f"data.paths_per_domain={params.paths_per_domain}"
                )
                + "): relax the criterion or raise data.max_draws_factor"
            )
        batch = draw_batch(params, split, n_wanted - kept)
        obstacles, goals = kind.draw(batch, params.grid_size, params, rng)
        draws += batch
        digests = _digests(obstacles, goals)
        for lo in range(0, batch, per):  # maps are taken in order: judge them a chunk at a time
            if kept == n_wanted:
                break
            chunk = slice(lo, lo + per)
            candidates = start_candidates(obstacles[chunk], goals[chunk], params, detour)
            counts = candidates.reshape(len(candidates), -1).sum(1)
            ok = counts >= (1 if detour else k)
            take = []
            for i in np.flatnonzero(ok):
                if kept == n_wanted:
                    break
                if digests[lo + i] not in seen:  # disjoint from earlier splits and from itself
                    seen.add(digests[lo + i])
                    take.append(i)
                    kept += 1
            idx = np.array(take, dtype=np.int64)
            packed = np.packbits(candidates[idx].reshape(len(idx), params.grid_size**2), axis=1)
            parts.append((obstacles[chunk][idx], goals[chunk][idx], packed, counts[idx]))
    tie_rng = None
    if params.tie_break == "random":  # a stream of its own: the starts stay those of "first"
        tie_rng = np.random.default_rng(np.random.SeedSequence([params.seed, SPLITS.index(split)])
                                        .spawn(1)[0])
    return _label(params, parts, draws, rng, tie_rng, detour)


def start_candidates(
    obstacles: np.ndarray, goals: np.ndarray, params: DataParams, detour: bool
) -> np.ndarray:
    """``N x H x W`` bool: the cells a path may start from, every reachable cell but the goal
    (general splits) or the detour starts (docs/method.md#the-detour-set). The detour
    criterion reads the first-tie expert's path length whatever ``data.tie_break`` says: the
    split's maps do not depend on it. Its moves are those of any other shortest path (exact cost
    ties are paths of the same numbers of straight and diagonal moves), so the random-tie path
    that labels the start is as long."""
    dist, allowed = goal_distances(obstacles, goals, params.world())
    opt = optimal_actions(dist, allowed)
    if detour:
        return detour_cells(policy_steps(expert_policy(opt), goals), goals, params)
    return opt.any(1)  # where the expert has an action


def slip_labels(params: DataParams, obstacles, goals, world: World, paths, dist, policy, opt):
    """The pairs of a slip-aware expert (``data.expert``, docs/method.md#experts-that-know-the-
    dynamics) from the Dijkstra paths' starts, each with the horizon H0 = ceil(
    EXPERT_HORIZON_FACTOR x its Dijkstra path length), the Dijkstra expert (``policy``, ``opt``)
    its fallback: :mod:`hjvin.worlds.slip_paths`. Reads no rng."""
    horizon = np.ceil(EXPERT_HORIZON_FACTOR * paths.traj_steps.astype(float)).astype(np.int64)
    fallback_bits = action_bits(opt)
    common = (paths.traj_map, paths.traj_start, horizon)
    p = float(params.expert_slip)
    if params.expert == "robust":
        return robust_paths(obstacles, goals, world, p, *common, policy, fallback_bits)
    return max_reach_paths(obstacles, goals, world, p, *common, dist, policy, fallback_bits)


def _label(params, parts, draws, rng, tie_rng, detour: bool) -> GridData:
    """Draw the starts and roll the expert out from them, CHUNK_CELLS of map at a time (the
    rng draws of the chunks, in order, are those of the whole at once)."""
    obstacles, goals, packed, counts = (np.concatenate(p) for p in zip(*parts, strict=True))
    del parts
    n, h, w = obstacles.shape
    k = params.paths_per_domain
    n_starts = min(k, int(counts.max())) if detour else k  # up to k distinct detour starts a map
    world = params.world()
    per = max(1, CHUNK_CELLS // (h * w))
    out: dict[str, list] = {name: [] for name in (
        "traj_map", "traj_start", "traj_steps", "traj_cost",
        "pair_map", "pair_pos", "pair_action", "pair_opt", "pair_traj")}
    n_traj = 0
    for lo in range(0, n, per):
        obs, gl = obstacles[lo : lo + per], goals[lo : lo + per]
        m = len(obs)
        candidates = np.unpackbits(packed[lo : lo + per], axis=1, count=h * w).view(bool)
        starts = sample_starts(candidates.reshape(m, h, w), n_starts, rng)
        if detour:
            use = np.arange(n_starts)[None, :] < np.minimum(counts[lo : lo + per], k)[:, None]
            traj_map, traj_start = np.nonzero(use)[0], starts[use]
        else:
            traj_map, traj_start = np.repeat(np.arange(m), k), starts.reshape(-1, 2)
        dist, allowed = goal_distances(obs, gl, world)
        opt = optimal_actions(dist, allowed)
        # data.tie_break=random: the paths follow the drawn actions, so every label is the move
        # its path makes next (docs/method.md#the-tie-rule)
        policy = expert_policy(opt) if tie_rng is None else random_tie_policy(opt, tie_rng)
        paths = rollout_expert(policy, dist, traj_map, traj_start, gl)
        pair_map = paths.traj_map[paths.pair_traj]
        r, c = paths.pair_pos[:, 0], paths.pair_pos[:, 1]
        pair_opt = mask_to_bits(opt[pair_map, :, r, c])
        if params.expert != "dijkstra":  # same starts and path lengths, the expert's pairs
            labelled = slip_labels(params, obs, gl, world, paths, dist, policy, opt)
            pair_opt, paths = labelled.pair_opt, replace(paths, **{
                f: getattr(labelled.paths, f) for f in ("pair_traj", "pair_pos", "pair_action")})
            pair_map = paths.traj_map[paths.pair_traj]
        for name, value in (
            ("traj_map", (traj_map + lo).astype(np.int32)),
            ("traj_start", traj_start.astype(np.int16)),
            ("traj_steps", paths.traj_steps.astype(np.int16)),
            ("traj_cost", paths.traj_cost.astype(np.float32)),
            ("pair_map", (pair_map + lo).astype(np.int32)),
            ("pair_pos", paths.pair_pos.astype(np.int16)),
            ("pair_action", paths.pair_action.astype(np.int8)),
            ("pair_opt", pair_opt),
            ("pair_traj", (paths.pair_traj + n_traj).astype(np.int32)),
        ):
            out[name].append(value)
        n_traj += len(traj_map)
    return GridData(
        obstacles=obstacles,
        goals=goals.astype(np.int16),
        **{name: np.concatenate(values) for name, values in out.items()},
        world=world,
        draws=draws,
    )
