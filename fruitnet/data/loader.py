"""DataLoader: deterministic shuffling and seeding, distributed sharding, rect batches, collate.

Determinism: the shuffle order of epoch e is a permutation drawn from ``seed + e`` (the
``DistributedSampler`` rule), and every sample's augmentation is seeded from
``(seed, epoch, index)`` inside the dataset, so the same seed gives identical batches with any
number of workers. Worker processes additionally seed ``random``/``numpy``/``torch`` from their
torch seed for any third-party randomness.
"""

from __future__ import annotations

import random
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, DistributedSampler, Sampler

from fruitnet.data.dataset import YoloDataset


class EpochSampler(DistributedSampler):
    """``DistributedSampler`` that takes its epoch from the dataset's ``set_epoch``.

    Works without an initialised process group (``num_replicas``/``rank`` are given); with
    ``world_size=1`` it is a seeded random (or sequential) sampler.
    """

    def __init__(
        self, dataset: YoloDataset, shuffle: bool, seed: int, rank: int, world_size: int
    ) -> None:
        super().__init__(dataset, num_replicas=world_size, rank=rank, shuffle=shuffle, seed=seed)

    def __iter__(self) -> Iterator[int]:
        self.epoch = self.dataset.epoch
        return super().__iter__()


class RectBatchSampler(Sampler[list[int]]):
    """Fixed aspect-ratio batches (Ultralytics rect validation); batch i goes to rank i % W."""

    def __init__(self, batches: list[list[int]], rank: int = 0, world_size: int = 1) -> None:
        self.batches = batches[rank::world_size] if world_size > 1 else batches

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self.batches)

    def __len__(self) -> int:
        return len(self.batches)


def _cat_masks(masks: list[torch.Tensor], stack: bool) -> torch.Tensor:
    """Concatenate per-instance masks (or stack index maps) in the widest dtype among them."""
    dtype = max((m.dtype for m in masks), key=lambda d: torch.iinfo(d).bits)
    masks = [m.to(dtype) for m in masks]
    return torch.stack(masks, 0) if stack else torch.cat(masks, 0)


def collate(items: list[dict]) -> dict:
    """Stack samples into a batch.

    Returns:
        ``img`` uint8 ``[B, 3, H, W]``, ``targets`` float32 ``[N, 6]`` = ``(batch_index, class,
        cx, cy, w, h)`` normalised to the network input, ``im_files``, ``indices`` (dataset
        indices of the images), ``ori_shapes``, ``ratio_pad``, ``masks`` and ``amodal_masks``.
        ``masks`` is uint8 ``[N, h, w]`` aligned row by row with ``targets``, or with
        ``overlap_mask`` ``[B, h, w]`` index maps (value ``j + 1`` = the image's j-th target;
        int32 when an image has more than 255); ``amodal_masks`` is ``[N, h, w]``. Either is
        ``None`` when the dataset does not yield it.
    """
    targets = [
        torch.cat([torch.full((len(it["cls"]), 1), float(i)), it["cls"][:, None], it["bboxes"]], 1)
        for i, it in enumerate(items)
    ]
    masks = amodal = None
    if items and items[0]["masks"] is not None:
        masks = _cat_masks([it["masks"] for it in items], stack=items[0]["masks"].ndim == 2)
    if items and items[0].get("amodal_masks") is not None:
        amodal = _cat_masks([it["amodal_masks"] for it in items], stack=False)
    return {
        "img": torch.stack([it["img"] for it in items], 0),
        "targets": torch.cat(targets, 0) if targets else torch.zeros((0, 6)),
        "im_files": [it["im_file"] for it in items],
        "indices": [it.get("index") for it in items],
        "ori_shapes": [it["ori_shape"] for it in items],
        "ratio_pad": [it["ratio_pad"] for it in items],
        "masks": masks,
        "amodal_masks": amodal,
    }


def seed_worker(worker_id: int) -> None:
    """Seed ``random``, ``numpy`` and ``torch`` of a worker from its (loader-derived) torch seed."""
    seed = torch.initial_seed() % 2**32
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def build_dataloader(
    dataset: YoloDataset,
    batch_size: int,
    workers: int = 2,
    shuffle: bool = True,
    seed: int = 0,
    rank: int = -1,
    world_size: int = 1,
    drop_last: bool = False,
) -> DataLoader:
    """A ``DataLoader`` over a :class:`YoloDataset` yielding :func:`collate` batches.

    Args:
        dataset: From :func:`fruitnet.data.build_dataset`.
        batch_size: Images per batch (per process under DDP).
        workers: Worker processes (0 = load in the main process).
        shuffle: Shuffle each epoch (ignored for ``rect`` datasets, whose order is fixed).
        seed: Base seed of shuffling and augmentation.
        rank: Process rank under DDP (-1 = not distributed).
        world_size: Number of processes.
        drop_last: Drop the last incomplete batch (not for rect datasets).

    Returns:
        The loader; call ``dataset.set_epoch(epoch, total_epochs)`` before each epoch.
    """
    if world_size < 1 or (world_size > 1 and not 0 <= rank < world_size):
        raise ValueError(f"build_dataloader: bad rank={rank} for world_size={world_size}")
    rank = max(rank, 0)
    dataset.set_seed(seed)
    common = {
        "num_workers": workers,
        "collate_fn": collate,
        "worker_init_fn": seed_worker,
        "generator": torch.Generator().manual_seed(seed),
        "persistent_workers": workers > 0,
        "pin_memory": torch.cuda.is_available(),
    }
    if dataset.rect:
        batches = dataset.set_rect_batches(batch_size)
        return DataLoader(
            dataset, batch_sampler=RectBatchSampler(batches, rank, world_size), **common
        )
    sampler = EpochSampler(dataset, shuffle, seed, rank, world_size)
    return DataLoader(
        dataset, batch_size=batch_size, sampler=sampler, drop_last=drop_last, **common
    )


def to_model_input(
    img: torch.Tensor, device: torch.device, channels_last: bool = False
) -> torch.Tensor:
    """uint8 ``[B, 3, H, W]`` → float ``[0, 1]`` on ``device`` (optionally channels-last)."""
    x = img.to(device, non_blocking=True).float().div_(255)
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x
