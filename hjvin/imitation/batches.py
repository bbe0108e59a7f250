"""Lightning DataModule serving batches of whole maps with all their labelled states.

A batch holds B maps and every labelled state of those maps, so a model runs value iteration
once per map and gathers Q at many states (docs/method.md#vin).
"""

from __future__ import annotations

from dataclasses import dataclass

import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig
from torch.utils.data import DataLoader, Sampler

from hjvin.config import check_int, data_params, train_labels
from hjvin.data.cache import load_splits
from hjvin.data.every_cell import labelled
from hjvin.data.splits import GridData
from hjvin.worlds.experts import hop_distances
from hjvin.worlds.gridworld import network_input


@dataclass
class MapBatch:
    """Batch layout (B maps, S labelled states in them):

    - ``images``   B x 2 x H x W float32: channel 0 obstacles (1) / free (0), channel 1 goal (10)
    - ``map_index`` S int64: which of the B maps each state belongs to
    - ``rows``, ``cols`` S int64: the state
    - ``actions``  S int64: the expert action (N S E W NE NW SE SW = 0..7)
    - ``optimal``  S x 8 bool: all optimal actions of the state
    - ``maps``     B int64: indices of the maps in their split
    - ``hops``     S int64: the fewest moves from the state to the goal through free cells
      (:func:`hjvin.worlds.experts.hop_distances`), which the curriculum and the highway loss read
    """

    images: torch.Tensor
    map_index: torch.Tensor
    rows: torch.Tensor
    cols: torch.Tensor
    actions: torch.Tensor
    optimal: torch.Tensor
    maps: torch.Tensor
    hops: torch.Tensor | None = None

    def to(self, device) -> MapBatch:
        return MapBatch(*(None if getattr(self, f) is None else getattr(self, f).to(device)
                          for f in self.__dataclass_fields__))

    def __len__(self) -> int:
        return len(self.actions)


class MapCollate:
    """Builds a :class:`MapBatch` from a list of map indices of one split."""

    def __init__(self, data: GridData):
        self.images = torch.from_numpy(network_input(data.obstacles, data.goals))
        order = np.argsort(data.pair_map, kind="stable")
        self.order = order
        # CSR offsets: the pairs of map i are order[start[i]:start[i + 1]]
        self.start = np.searchsorted(data.pair_map[order], np.arange(data.n_maps + 1))
        self.pos = torch.from_numpy(data.pair_pos.astype(np.int64))
        self.action = torch.from_numpy(data.pair_action.astype(np.int64))
        self.optimal = torch.from_numpy(data.optimal_mask)
        self.data = data
        self._hops: torch.Tensor | None = None  # every pair's hop distance, made on first use

    def pair_hops(self) -> torch.Tensor:
        """The hop distance of every labelled pair of the split, computed once for all maps."""
        if self._hops is None:
            d = self.data
            every = hop_distances(d.obstacles, d.goals)
            self._hops = torch.from_numpy(every[d.pair_map, d.pair_pos[:, 0], d.pair_pos[:, 1]])
        return self._hops

    def __call__(self, maps: list[int]) -> MapBatch:
        maps = np.asarray(maps, dtype=np.int64)
        counts = self.start[maps + 1] - self.start[maps]
        pairs = np.concatenate([self.order[self.start[m] : self.start[m + 1]] for m in maps])
        pairs = torch.from_numpy(pairs)
        return MapBatch(
            images=self.images[maps],
            map_index=torch.repeat_interleave(torch.arange(len(maps)), torch.from_numpy(counts)),
            rows=self.pos[pairs, 0],
            cols=self.pos[pairs, 1],
            actions=self.action[pairs],
            optimal=self.optimal[pairs],
            maps=torch.from_numpy(maps),
            hops=self.pair_hops()[pairs],
        )


class EpochShuffle(Sampler[int]):
    """The maps of a split in a random order that is a function of (seed, epoch) alone, so a run
    resumed at any epoch boundary sees the order an uninterrupted run would have seen.

    Lightning calls :meth:`set_epoch` before every epoch. Epoch e's order is the one a
    ``DataLoader(shuffle=True, generator=Generator().manual_seed(seed))`` gives in its e-th epoch
    under Lightning, which draws the loader's base seed and then one permutation per epoch (it
    stops after the last batch, so RandomSampler's trailing empty draw never runs): replayed,
    not stored, so runs from before this sampler keep their numbers."""

    def __init__(self, n: int, seed: int):
        self.n, self.seed, self.epoch = n, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed)
        for _ in range(self.epoch + 1):
            torch.empty((), dtype=torch.int64).random_(generator=g)  # the loader's base seed
            order = torch.randperm(self.n, generator=g)
        return iter(order.tolist())


class GridDataModule(L.LightningDataModule):
    """Serves the ``train``/``val`` splits for fitting and ``test``/``detour`` for evaluation.

    Training maps are shuffled per epoch by :class:`EpochShuffle`: deterministic given ``seed``
    and the epoch, whether or not the run was resumed. ``data.train_labels=all_cells`` labels
    every free cell of the training maps instead of their paths (:mod:`hjvin.data.every_cell`);
    a config from before the key trained on paths.
    """

    def __init__(self, cfg: DictConfig, splits: tuple[str, ...] = ("train", "val")):
        super().__init__()
        self.params = data_params(cfg)
        self.batch_size = check_int(cfg, "data.batch_size", 1)
        self.data_dir = cfg.data.dir
        self.seed = self.params.seed
        self.wanted = splits
        self.train_labels = train_labels(cfg)
        self.data: dict[str, GridData] = {}

    def setup(self, stage: str | None = None) -> None:
        if not self.data:
            self.data = labelled(load_splits(self.params, self.wanted, self.data_dir),
                                 self.train_labels, self.params)

    def loader(self, split: str, shuffle: bool = False) -> DataLoader:
        self.setup()
        n = self.data[split].n_maps
        return DataLoader(
            range(n),
            batch_size=self.batch_size,
            sampler=EpochShuffle(n, self.seed) if shuffle else None,
            # the loader draws its base seed from here, not from torch's global generator
            generator=torch.Generator().manual_seed(self.seed),
            collate_fn=MapCollate(self.data[split]),
        )

    def train_dataloader(self) -> DataLoader:
        return self.loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self.loader("val")
