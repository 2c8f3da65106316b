"""The training data of a fine-tune: the held-out validation slice, and batches forever,
reshuffled each epoch by seed, that a resume re-enters in the middle of an epoch."""
from __future__ import annotations

from typing import Iterator

import torch
from torch.utils.data import DataLoader, Dataset, Subset

from alp.errors import UserError


def split_train_val(dataset: Dataset, val_fraction: float, seed: int = 0, val_max: int | None = None
                    ) -> tuple[Subset, Subset | None]:
    """Hold out a fixed random ``val_fraction`` of the *training* data for model selection."""
    n = len(dataset)
    if n == 0:
        raise UserError("the training dataset has no images")
    n_val = int(round(n * val_fraction)) if val_fraction > 0 else 0
    if val_max:
        n_val = min(n_val, val_max)
    if val_fraction > 0 and n_val == 0:
        n_val = 1
    if n_val >= n:
        raise UserError(f"val_fraction={val_fraction} leaves no training images out of {n}")
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
    val = Subset(dataset, sorted(perm[:n_val])) if n_val else None
    return Subset(dataset, sorted(perm[n_val:])), val


class _SkipBatches(torch.utils.data.Sampler):
    """A batch sampler without its first ``skip`` batches: where a resumed epoch goes on.
    The indices are drawn as before (the same permutation); only batches are dropped, so
    no image is read for them."""

    def __init__(self, batch_sampler, skip: int):
        self.batch_sampler, self.skip = batch_sampler, int(skip)

    def __iter__(self):
        for n, batch in enumerate(self.batch_sampler):
            if n >= self.skip:
                yield batch

    def __len__(self) -> int:
        return max(0, len(self.batch_sampler) - self.skip)


def infinite_loader(dataset: Dataset, batch_size: int, collate_fn, workers: int, seed: int, start_epoch: int = 0,
                    skip: int = 0) -> Iterator[tuple[int, object]]:
    """Yield ``(epoch, batch)`` forever, reshuffled each epoch with ``seed + epoch``; the first
    ``skip`` batches of ``start_epoch`` are left out (a resume in the middle of an epoch)."""
    from torch.utils.data import BatchSampler, RandomSampler

    epoch = start_epoch
    bs = min(batch_size, len(dataset))
    while True:
        g = torch.Generator().manual_seed(seed + epoch)
        # What DataLoader(shuffle=True, generator=g, drop_last=...) builds, with the skip added;
        # the loader draws its worker seed from g before the sampler's permutation, as it would.
        batches = BatchSampler(RandomSampler(dataset, generator=g), bs, drop_last=len(dataset) >= batch_size)
        loader = DataLoader(dataset, batch_sampler=_SkipBatches(batches, skip if epoch == start_epoch else 0),
                            generator=g, num_workers=workers, collate_fn=collate_fn, persistent_workers=False)
        for batch in loader:
            yield epoch, batch
        epoch += 1


def base_dataset(ds: Dataset) -> Dataset:
    while isinstance(ds, Subset):
        ds = ds.dataset
    return ds
