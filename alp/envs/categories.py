"""The protocol's eight categories (version 2) and the Doom thing classes that make each one.

Defined in :mod:`alp.protocol`; re-exported here, where they lived first."""
from __future__ import annotations

from alp.protocol import (  # noqa: F401
    CATEGORY_NAMES, CATEGORY_TABLE, COCO_CATEGORIES, NUM_CLASSES, THING_TO_CATEGORY, category_of,
)
