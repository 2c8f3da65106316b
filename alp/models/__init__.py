"""Backbones (``build_backbone``), the recurrent policy, heads; ``load_backbone`` reads a
``repr.pt`` into a plain torchvision ResNet with its input transform."""
from alp.models.load import input_transform, load_backbone

__all__ = ["input_transform", "load_backbone"]
