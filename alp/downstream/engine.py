"""Stage 2's shared machinery, under its old name: a re-export for code written against it.

The parts live beside it: :mod:`~alp.downstream.weights` (backbone init), :mod:`~alp.downstream.loader`
(train/val split, batches), :mod:`~alp.downstream.schedule` (lr schedules), :mod:`~alp.downstream.device`
and :mod:`~alp.downstream.loop` (the training loop ``fit``). Import from those; monkeypatch them
there too (``loop.atomic_torch_save``, not this module's).
"""
from alp.downstream.device import resolve_device, set_threads  # noqa: F401
from alp.downstream.loader import _SkipBatches, base_dataset, infinite_loader, split_train_val  # noqa: F401
from alp.downstream.loop import TrainingDiverged, fit, fit_options  # noqa: F401
from alp.downstream.schedule import build_scheduler, lr_lambda  # noqa: F401
from alp.downstream.weights import (BACKBONE_META_KEYS, adopt_init_backbone, imagenet_state_dict,  # noqa: F401
                                    init_state_dict)
from alp.fileio import atomic_torch_save  # noqa: F401
from alp.models.load import load_body_state_dict, torch_load, unwrap_state_dict  # noqa: F401
from alp.provenance import code_version  # noqa: F401
