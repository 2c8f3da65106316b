"""The benchmark protocol's constants (``shared/protocol.md``, version 2), in one place.

Scenes, categories, the agent's actions, the label filter and the scales are fixed by the
protocol, not by a config: every default experiment uses exactly these. This module
imports nothing (no simulator, no torch), so Stage 2 (datasets, fine-tuning, metrics)
reads the categories without ViZDoom. The modules that used to define them re-export
them (``alp.envs.categories``, ``alp.envs.scenes``, ``alp.envs.doom_env``,
``alp.envs.labels``), so older imports keep working.
"""
from __future__ import annotations

VERSION = 2

# ----------------------------------------------------------------------------- scenes

DEFAULT_WAD = "freedoom2"
TRAIN_MAPS = ["MAP01", "MAP02", "MAP03", "MAP04", "MAP05", "MAP06", "MAP08", "MAP09", "MAP10", "MAP12", "MAP13",
              "MAP14", "MAP15", "MAP17", "MAP19", "MAP20", "MAP21", "MAP22", "MAP24", "MAP25", "MAP26", "MAP27",
              "MAP28", "MAP29", "MAP32"]
TEST_MAPS = ["MAP07", "MAP11", "MAP16", "MAP18", "MAP23"]
SPLITS = {"train": [f"{DEFAULT_WAD}:{m}" for m in TRAIN_MAPS], "test": [f"{DEFAULT_WAD}:{m}" for m in TEST_MAPS]}

# ----------------------------------------------------------------------------- categories

# (COCO category id, name, Doom thing classes), in the protocol table's order.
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
    # Protocol v2: the monsters, frozen where they spawn (envs/prepare.py, envs/vizdoom_game.py).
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


# ----------------------------------------------------------------------------- agent

# Discrete(3): the paper's section 4.1.
FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2
ACTION_NAMES = ("forward", "left", "right")
NUM_ACTIONS = len(ACTION_NAMES)
FORWARD_UNITS = 16.0   # map units per forward step (about 0.5 m)
TURN_DEGREES = 30.0    # per turn, exact
EPISODE_STEPS = 512

# ----------------------------------------------------------------------------- labels

MAP_UNITS_PER_METRE = 32.0  # Doom's scale
MIN_BOX_SIDE = 0.05  # a kept mask's box side, as a share of the image side
MIN_FILL = 0.30      # a kept mask's pixels over its box's pixels

# ----------------------------------------------------------------------------- scales

# A scale is only a set of config values; every scale runs the same code.
# cpu-long is alp's own (not in shared/protocol.md): the cpu backbone with the budgets that the
# calibration (docs/calibration.md) found the detector needs, to answer the paper's question on 2 cores.
SCALES = ("smoke", "cpu", "cpu-long", "paper")
