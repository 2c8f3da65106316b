"""The protocol's eight categories (version 2) and the Doom thing classes that make each one."""
from __future__ import annotations

# (COCO category id, name, thing classes), as fixed by shared/protocol.md.
CATEGORY_TABLE: list[tuple[int, str, tuple[str, ...]]] = [
    (1, "barrel", ("ExplosiveBarrel",)),
    (2, "column", ("Column", "TechPillar", "ShortRedColumn", "TallRedColumn", "ShortGreenColumn",
                   "TallGreenColumn", "HeartColumn", "SkullColumn")),
    (3, "tree", ("TorchTree", "BigTree", "ShortShrub")),
    (4, "lamp", ("Candlestick", "Candelabra", "TechLamp", "TechLamp2", "RedTorch", "ShortRedTorch",
                 "GreenTorch", "ShortGreenTorch", "BlueTorch", "ShortBlueTorch")),
    (5, "corpse", ("DeadMarine", "GibbedMarine", "GibbedMarineExtra", "DeadZombieMan", "DeadShotgunGuy",
                   "DeadDoomImp", "DeadDemon", "Gibs")),
    (6, "medkit", ("Medikit", "Stimpack")),
    # Protocol v2: the monsters, frozen where they spawn (prepare.py, vizdoom_game.py).
    (7, "zombie", ("Zombieman", "ShotgunGuy", "ChaingunGuy")),
    (8, "imp", ("DoomImp",)),
]

CATEGORY_NAMES: dict[int, str] = {cid: name for cid, name, _ in CATEGORY_TABLE}
THING_TO_CATEGORY: dict[str, int] = {t: cid for cid, _, things in CATEGORY_TABLE for t in things}
# COCO "categories" list, the same in every dataset alp writes.
COCO_CATEGORIES: list[dict] = [{"id": cid, "name": name, "supercategory": "thing"} for cid, name, _ in CATEGORY_TABLE]
NUM_CLASSES = len(CATEGORY_TABLE)


def category_of(thing_class: str) -> int | None:
    """COCO category id of a Doom thing class, or None for background things."""
    return THING_TO_CATEGORY.get(thing_class)
