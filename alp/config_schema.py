"""The typed shape of every config: each key's type, range or choices, and the rules between keys.

``alp.config`` reads the YAML files (inheritance, scales, overrides) into a dict; these
pydantic models then check it at load, so a bad value fails before anything starts, in one
line that names the key, the value and what is valid (``ppo.lr='abc'; valid: a number >= 0``).
The validated model is what ``load_config`` returns and what the code reads, by attribute
(``cfg.ppo.lr``); ``Section.to_dict`` gives the plain dict saved as YAML and hashed into keys.

Why pydantic rather than OmegaConf structured configs: both are maintained and both type a
nested config; pydantic also checks ranges (``num_envs >= 1``), choices and rules across
keys (``idm.k < ppo.num_steps``) in the same declaration, where OmegaConf checks types only.

The YAML files stay the one source of the values: a field here has no default unless the
key is optional in the YAML too (``reward.momentum``, ``contrastive``, ``explorer``), so the
schema and the files cannot drift apart (a key missing on either side is an error).

Scalar types are strict, as the old override check was: an integer key takes a whole number
(``1e6`` becomes 1000000; ``1.5`` and ``true`` are refused), a number key any number but a
bool, a bool key only true or false, a choice key one of its listed values.
"""
import functools
import re
import typing
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, PlainValidator, PrivateAttr, model_validator
from pydantic_core import PydanticCustomError

__all__ = ["CONFIG_SCHEMAS", "schema_for", "Pretrain", "SSL", "CollectEval", "Detect", "Depth", "EnvOnly", "Probe"]


# ----------------------------------------------------------------------------- scalar types

def _bad(valid: str) -> PydanticCustomError:
    # The formatter in alp.config prints "key=value; valid: <valid>".
    return PydanticCustomError("alp_value", "{valid}", {"valid": valid})


def _bounds(ge=None, gt=None, le=None, lt=None) -> str:
    parts = [f">= {ge:g}" if ge is not None else "", f"> {gt:g}" if gt is not None else "",
             f"<= {le:g}" if le is not None else "", f"< {lt:g}" if lt is not None else ""]
    return " and ".join(p for p in parts if p)


def _in_bounds(v: float, ge=None, gt=None, le=None, lt=None) -> bool:
    return ((ge is None or v >= ge) and (gt is None or v > gt) and (le is None or v <= le)
            and (lt is None or v < lt))


def _number(kind: type, null: bool, ge=None, gt=None, le=None, lt=None) -> PlainValidator:
    what = "an integer" if kind is int else "a number"
    bound = _bounds(ge, gt, le, lt)
    valid = f"{what} {bound}".strip() + (", or null" if null else "")

    def check(v: Any):
        if v is None and null:
            return None
        is_num = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not is_num or (kind is int and not float(v).is_integer()) or v != v:  # v != v: NaN
            raise _bad(valid)
        v = kind(v)
        if not _in_bounds(v, ge, gt, le, lt):
            raise _bad(valid)
        return v
    return PlainValidator(check)


def Int(ge=None, gt=None, le=None, lt=None, null: bool = False):  # noqa: N802 - a type, named like one
    """A whole number (``3``, ``1e6``), optionally bounded; ``null`` also lets None through."""
    return Annotated[Optional[int] if null else int, _number(int, null, ge, gt, le, lt)]


def Float(ge=None, gt=None, le=None, lt=None, null: bool = False):  # noqa: N802
    """Any number (ints become floats), optionally bounded."""
    return Annotated[Optional[float] if null else float, _number(float, null, ge, gt, le, lt)]


def _check_bool(v: Any) -> bool:
    if not isinstance(v, bool):
        raise _bad("true or false")
    return v


Bool = Annotated[bool, PlainValidator(_check_bool)]


def Choice(*choices, null: bool = False):  # noqa: N802
    """One of ``choices`` (compared with their type: ``false`` is not ``0``)."""
    shown = ", ".join("false" if c is False else "true" if c is True else str(c) for c in choices)
    valid = f"one of {shown}" + (", or null" if null else "")

    def check(v: Any):
        if v is None and null:
            return None
        if not any(type(v) is type(c) and v == c for c in choices):
            raise _bad(valid)
        return v
    kinds = tuple(sorted({type(c) for c in choices}, key=lambda t: t.__name__))
    hint = Union[kinds] if len(kinds) > 1 else kinds[0]  # type: ignore[valid-type]
    return Annotated[Optional[hint] if null else hint, PlainValidator(check)]


def Text(pattern: str | None = None, valid: str = "a string", null: bool = False):  # noqa: N802
    """A string (YAML never turns it into a number here), optionally matching ``pattern``."""
    rx = re.compile(pattern) if pattern else None

    def check(v: Any):
        if v is None and null:
            return None
        if not isinstance(v, str) or (rx is not None and not rx.fullmatch(v)):
            raise _bad(valid + (", or null" if null else ""))
        return v
    return Annotated[Optional[str] if null else str, PlainValidator(check)]


def ListOf(item_check, length: int | None = None, valid: str = "a list", empty: bool = False,  # noqa: N802
           null: bool = False):
    """A list whose items each pass ``item_check`` (a function raising ValueError); ``empty``: [] passes."""
    valid += ", or null" if null else ""

    def check(v: Any):
        if v is None and null:
            return None
        if not isinstance(v, list) or (length is not None and len(v) != length) or (not v and not empty):
            raise _bad(valid)
        try:
            return [item_check(x) for x in v]
        except (ValueError, TypeError):
            raise _bad(valid) from None
    return Annotated[Optional[list] if null else list, PlainValidator(check)]


def _int_item(x):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not float(x).is_integer() or x < 1:
        raise ValueError(x)
    return int(x)


def _unit_float_item(x):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not 0 < x < 1:
        raise ValueError(x)
    return float(x)


def _pos_float_item(x):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not x > 0:
        raise ValueError(x)
    return float(x)


def _check_scenes(v: Any):
    if isinstance(v, str) and v:
        return v
    if isinstance(v, list) and v and all(isinstance(s, str) and s for s in v):
        return v
    raise _bad("a split name (train, test) or a list of wad:MAP")


WxH = r"[0-9]+[xX][0-9]+"
Device = Text(r"auto|cpu|cuda(:[0-9]+)?", "auto, cpu, cuda or cuda:N")
Seed = Int(ge=0)
Count = Int(ge=1)       # a size or a number of things: at least one
Every = Int(ge=0)       # steps between events; 0: never
Share = Float(ge=0, le=1)
Prob = Float(ge=0, le=1)
Path_ = Text(valid="a path", null=True)
BACKBONE_ARCHS = ("resnet18", "resnet34", "resnet50", "vit_b_16", "sf_conv")  # alp.models.backbone
RESNETS = ("resnet18", "resnet34", "resnet50")


def _rule(message: str) -> PydanticCustomError:
    """A broken rule between keys; the message is printed as it is."""
    return PydanticCustomError("alp_rule", "{rule}", {"rule": message})


class Section(BaseModel):
    """A config section, read by attribute (``cfg.ppo.lr``); an unknown key is an error.

    It also reads as a mapping of the keys the config sets (``cfg["ppo"]["lr"]``,
    ``cfg.get("explorer")``, ``"contrastive" in cfg``, ``**cfg.env``), so code written for the
    plain dicts of before still reads it: an optional key the config leaves unset is absent,
    as in :meth:`to_dict`. That dict (``model_dump(exclude_unset=True)``) is what is saved as
    YAML, hashed into cache keys, pickled into checkpoints and sent to other processes.
    """
    model_config = ConfigDict(extra="forbid")

    def to_dict(self) -> dict:
        """The plain nested dict of the keys this config sets: what ``config.yaml`` holds."""
        return self.model_dump(exclude_unset=True)

    @classmethod
    def coerce(cls, cfg):
        """``cfg`` as this section: itself when it is one, else a mapping (a section built in
        code, e.g. by a test) validated into one (pydantic's ValidationError for a bad value)."""
        if isinstance(cfg, cls):
            return cfg
        return cls.model_validate(cfg.to_dict() if isinstance(cfg, Section) else dict(cfg))

    # ---- read as a mapping of the keys set ------------------------------------------
    def keys(self) -> list[str]:
        return [k for k in type(self).model_fields if k in self.model_fields_set]  # model_dump's order

    def __iter__(self):  # the keys, as a dict's (pydantic's own yields (key, value) pairs)
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())

    def __contains__(self, key: object) -> bool:
        return key in self.model_fields_set

    def __getitem__(self, key: str):
        if key not in self.model_fields_set:
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        return getattr(self, key) if key in self.model_fields_set else default

    def items(self) -> list[tuple[str, Any]]:
        return [(k, getattr(self, k)) for k in self.keys()]

    def values(self) -> list[Any]:
        return [getattr(self, k) for k in self.keys()]

    def __eq__(self, other: object) -> bool:
        """Equal to another section or a dict with the same :meth:`to_dict`."""
        if isinstance(other, Section):
            return type(self) is type(other) and self.to_dict() == other.to_dict()
        if isinstance(other, dict):
            return self.to_dict() == other
        return NotImplemented

    __hash__ = None  # mutable, as a dict


# ----------------------------------------------------------------------------- environment

def parse_wxh(text: str) -> tuple[int, int]:
    """``"160x120"`` -> ``(160, 120)``: width and height in pixels, the one parser of the ``WxH``
    form of ``env.resolution`` and ``env.obs_size``; ValueError for anything else."""
    w, h = str(text).lower().split("x")
    return int(w), int(h)


class Env(Section):
    scenes: Annotated[Union[str, list], PlainValidator(_check_scenes)]
    resolution: Text(WxH, "WxH such as 160x120 (ViZDoom's screen sizes)")
    obs_size: Text(WxH, "WxH such as 128x72", null=True)
    labels: Bool
    max_steps: Count
    forward_units: Float(gt=0)
    turn_degrees: Float(gt=0)
    min_box_side: Share
    min_fill: Share
    start_min_instances: Int(ge=0)

    # the render size and the observation size as (width, height), parsed once, at validation;
    # private, so not in to_dict (config.yaml keeps the WxH strings)
    _size: tuple[int, int] = PrivateAttr()
    _obs_wh: Optional[tuple[int, int]] = PrivateAttr()

    @property
    def size(self) -> tuple[int, int]:
        """``resolution`` as (width, height) in pixels."""
        return self._size

    @property
    def obs_wh(self) -> tuple[int, int] | None:
        """``obs_size`` as (width, height) in pixels, or None: the observation is the render."""
        return self._obs_wh

    @model_validator(mode="after")
    def _obs_size_needs_no_labels(self):
        self._size = parse_wxh(self.resolution)
        self._obs_wh = parse_wxh(self.obs_size) if self.obs_size else None
        if self.obs_size and self.labels:
            raise _rule(f"env.obs_size={self.obs_size} needs env.labels=false (labels stay at the render size)")
        if self.start_min_instances and not self.labels:
            raise _rule(f"env.start_min_instances={self.start_min_instances} needs env.labels=true "
                        "(it counts labelled instances in view)")
        return self


class EnvOnly(Section):
    """``_env.yaml`` alone."""
    env: Env
    name: str
    scale: Optional[str] = None


# ----------------------------------------------------------------------------- Stage 1: pretrain

class BackboneCfg(Section):
    arch: Choice(*BACKBONE_ARCHS)
    width: Float(gt=0)
    norm: Choice("bn", "gn")
    input_pool: Bool


class PolicyModel(Section):
    backbone: BackboneCfg
    hidden_size: Count
    core: Choice("lstm", "gru")  # alp.models.policy.ActorCritic.CORES
    action_embed_dim: Count


class Method(Section):
    policy: Choice("learned", "random", "map")
    pg_to_backbone: Bool
    representation: Choice("policy", "reward", "idm", "none")


class PPO(Section):
    num_steps: Count
    epochs: Count
    num_minibatches: Count
    lr: Float(ge=0)
    eps: Float(gt=0)
    lr_anneal: Bool
    clip: Float(ge=0)
    clip_anneal: Bool
    gamma: Float(ge=0, le=1)
    gae_lambda: Float(ge=0, le=1)
    entropy_coef: Float(ge=0)
    value_coef: Float(ge=0)
    max_grad_norm: Float(gt=0)
    clip_value_loss: Bool
    normalize_rewards: Choice("rewards", "returns", "centered", False)
    # Advantages standardised per minibatch, as most PPO implementations do; false: not (DD-PPO,
    # the original CRL). This default, and those marked "= _pretrain.yaml's" below, equal the
    # value the YAML base sets (every shipped config resolves it); they exist only so that a
    # run's config.yaml or checkpoint saved before issue 31 wrote the key out still loads and
    # resumes, with the meaning it ran under.
    normalize_advantages: Bool = False  # = _pretrain.yaml's
    # Overlapped rollouts (alp.rl.overlap): the envs collect the next rollout while the update runs,
    # acted by the weights from before it (a policy lag of one update). false: off, as the paper ran.
    overlap: Bool = False  # = _pretrain.yaml's


class IDM(Section):
    enabled: Bool
    k: Count
    coef: Float(ge=0)
    encoder: Choice("policy", "own")
    proj_hidden: Count
    proj_dim: Count
    pred_hidden: Count
    max_windows: Int(ge=0)


def _crop_share_item(x):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not 0 < x <= 1:
        raise ValueError(x)
    return float(x)


class Views(Section):
    """CRL's two views of a frame (``alp.models.heads.augment``); absent: its defaults."""
    crop_scale: ListOf(_crop_share_item, 2, "[low, high], shares of the frame's area in (0, 1]") = [0.08, 1.0]
    saturation: Float(ge=0, le=1) = 0.8   # the saturation-only jitter, used while jitter is 0
    jitter: Float(ge=0) = 0.0             # SimCLR colour-jitter strength (the original CRL: 1.2)
    jitter_p: Prob = 0.8
    greyscale: Prob = 0.0                 # probability of a grey view (the original CRL: 0.2)

    @model_validator(mode="after")
    def _ordered(self):
        if self.crop_scale[0] > self.crop_scale[1]:
            raise _rule(f"reward.views.crop_scale={self.crop_scale}; valid: low <= high")
        return self


# reward.type: "none" and the names alp.rl.rewards registers (register_reward adds to this list;
# the schema is ground and cannot import alp.rl)
REWARD_TYPES: list[str] = ["rnd", "crl", "none"]


def _check_reward_type(v: Any) -> str:
    if not (isinstance(v, str) and v in REWARD_TYPES):
        raise _bad("one of " + ", ".join(REWARD_TYPES))
    return v


class Reward(Section):
    type: Annotated[str, PlainValidator(_check_reward_type)]
    encoder: Choice("policy", "shared", "own", "momentum")
    lr: Float(ge=0)
    epochs: Count
    num_minibatches: Count
    rnd_hidden: Count
    rnd_out: Count
    crl_hidden: Count
    crl_out: Count
    temperature: Float(gt=0)
    # encoder=momentum only (contrastive ALP): the copy's EMA rate. Optional, not a default in
    # _pretrain.yaml, because no other encoder reads it; unset: alp.rl.rewards.MOMENTUM.
    momentum: Float(ge=0, lt=1, null=True) = None
    # CRL's augmentation, a whole section that a child config adds (crl.yaml, crl_alp.yaml); unset: the
    # Views defaults. Optional because an rnd or none reward has no views to set.
    views: Optional[Views] = None
    # crl with a shared backbone: whether the InfoNCE's augmented views update that backbone's
    # BatchNorm running statistics (update, as before | frozen). Ignored by other encoders.
    view_stats: Choice("update", "frozen") = "update"  # = _pretrain.yaml's (see PPO.normalize_advantages)
    # crl: the reward is the mean over this many pairs of views (1: the original's one pair);
    # encoder=momentum keeps one pair.
    draws: Count = 1  # = _pretrain.yaml's (see PPO.normalize_advantages)

    @model_validator(mode="after")
    def _shared_is_crl_only(self):
        if self.encoder == "shared" and self.type == "rnd":
            # the RND error on a trained backbone can be driven to 0 by making its features constant
            raise _rule("reward.encoder=shared is for crl (RND's loss would collapse a shared backbone); "
                        "valid for rnd: policy, own, momentum")
        if self.draws > 1 and (self.type != "crl" or self.encoder == "momentum"):
            raise _rule(f"reward.draws={self.draws} with reward.type={self.type}, encoder={self.encoder}; "
                        "valid: draws > 1 only for a crl reward on an own, policy or shared encoder")
        return self


class Contrastive(Section):
    """Contrastive ALP's CPC beside IDM (``rnd_alp_cpc``); absent elsewhere."""
    type: Choice("cpc", "none") = "none"
    coef: Float(ge=0)
    proj_hidden: Count
    proj_dim: Count
    pred_hidden: Count
    max_offset: Count
    max_anchors: Count


class Explorer(Section):
    """``map_explorer``'s parameters (alp.explore.map_explorer.DEFAULTS fills those unset)."""
    cell: Float(gt=0) = None
    hfov: Float(gt=0, lt=180) = None
    free_range: Float(gt=0) = None
    obstacle_range: Float(gt=0) = None
    min_obstacle_height: Float() = None
    max_obstacle_height: Float() = None
    unknown_cost: Float(ge=0) = None
    min_goal_distance: Int(ge=0) = None
    goal_patience: Count = None
    lookahead: Count = None
    heading_tolerance: Float(gt=0) = None
    inflation_cost: Float(ge=0) = None
    visit_goals: Bool = None
    visit_radius: Float(gt=0) = None


class Speed(Section):
    # bf16 autocast of the update's backbone and IDM passes where the CPU has AMX or avx512_bf16
    # (alp.models.precision; fp32 elsewhere, with a note). false: fp32.
    bf16: Bool = False  # = _pretrain.yaml's (see PPO.normalize_advantages)

    @model_validator(mode="before")
    @classmethod
    def _removed(cls, data):
        """``speed.legacy_update`` (the update as before issue 10) was removed in issue 31; the
        ``false`` that every run's saved config.yaml holds until then still loads, and is dropped."""
        if isinstance(data, dict) and "legacy_update" in data:
            if _check_bool(data["legacy_update"]):
                raise _rule("speed.legacy_update=true: the update as before issue 10 was removed (issue 31); "
                            "valid: false or unset")
            data = {k: v for k, v in data.items() if k != "legacy_update"}
        return data


class Collect(Section):
    enabled: Bool
    images_per_scene: Count
    events: Count
    min_instances: Int(ge=0)


class RecordFrames(Section):
    enabled: Bool
    chunk_size: Count


class PretrainLog(Section):
    interval: Count
    checkpoint_every: Every
    map_every: Every
    progress: Bool
    replay_on_resume: Bool
    # optional (unset: none): frame counts at which the representation is also exported as
    # snapshots/repr-FRAMES.pt, for a budget study from one run (docs/stage1.md)
    snapshot_frames: ListOf(_int_item, valid="a list of frame counts (positive integers)", empty=True,
                            null=True) = None


class Pretrain(Section):
    """``_pretrain.yaml`` and the method configs built on it (``alp pretrain``)."""
    env: Env
    seed: Seed
    num_envs: Count
    env_groups: Count
    total_frames: Count
    torch_threads: Count
    learner_threads: Int(ge=0)
    # a priority (issue 32): the default lets a run saved before the key existed load and resume
    overlap_worker_nice: Int(ge=0, le=19) = 10  # = _pretrain.yaml's
    device: Device
    model: PolicyModel
    method: Method
    ppo: PPO
    idm: IDM
    reward: Reward
    speed: Speed
    collect: Collect
    record_frames: RecordFrames
    log: PretrainLog
    contrastive: Optional[Contrastive] = None
    explorer: Optional[Explorer] = None
    name: str
    scale: Optional[str] = None

    @model_validator(mode="after")
    def _rules(self):  # each rule names what breaks without it
        n = self.num_envs
        if n % self.env_groups:
            raise _rule(f"env_groups={self.env_groups}; valid: 1, or a divisor of num_envs={n}")
        learned = self.method.policy == "learned"
        if learned and n % self.ppo.num_minibatches:
            # Minibatches split the envs; an uneven split gives fewer minibatches than asked.
            raise _rule(f"ppo.num_minibatches={self.ppo.num_minibatches}; valid: a divisor of num_envs={n} "
                        "(each minibatch takes whole envs)")
        if self.idm.enabled and self.idm.k >= self.ppo.num_steps:
            # A window needs k+1 frames of one rollout; with fewer, the IDM loss is silently 0.
            raise _rule(f"idm.k={self.idm.k}; valid: < ppo.num_steps={self.ppo.num_steps} when idm.enabled "
                        "(each IDM window is k+1 frames of one rollout)")
        if self.collect.enabled and not self.env.labels:
            raise _rule("collect.enabled=true needs env.labels=true (collection saves masks and boxes); "
                        "set collect.enabled=false or env.labels=true")
        if self.method.policy == "map" and not self.env.labels:
            raise _rule("method.policy=map needs env.labels=true (the map explorer reads the depth buffer)")
        self._representation_rules()
        c = self.contrastive
        if learned and c is not None and c.type == "cpc" and n // self.ppo.num_minibatches < 2:
            # CPC's negatives come from the other envs of a minibatch; with one env its loss is 0.
            raise _rule(f"contrastive.type=cpc needs >= 2 envs per minibatch (its negatives are the other envs); "
                        f"num_envs={n} / ppo.num_minibatches={self.ppo.num_minibatches} gives "
                        f"{n // self.ppo.num_minibatches}")
        return self

    def _representation_rules(self) -> None:
        rep = self.method.representation
        if rep == "reward" and (self.reward.type == "none" or self.reward.encoder != "own"):
            raise _rule("method.representation=reward needs a reward model with its own backbone: reward.type=rnd "
                        f"or crl and reward.encoder=own (got reward.type={self.reward.type}, "
                        f"reward.encoder={self.reward.encoder})")
        if rep == "idm" and not (self.idm.enabled and self.idm.encoder == "own"):
            raise _rule("method.representation=idm needs idm.enabled=true and idm.encoder=own")


# ----------------------------------------------------------------------------- Stage 1: contrastive baselines

class SSLData(Section):
    frames: Path_
    holdout: Float(gt=0, lt=1)
    max_frames: Int(ge=0)


class SSLObjective(Section):
    objective: Choice("simclr", "cpc")
    init: Choice("scratch", "imagenet")
    init_file: Path_
    proj_hidden: Count
    proj_dim: Count
    temperature: Float(gt=0)
    pred_hidden: Count
    max_offset: Count
    normalize: Bool
    negatives: Choice("other_envs", "other_episodes")

    @model_validator(mode="after")
    def _imagenet(self):
        if self.init == "imagenet" and self.objective != "simclr":
            raise _rule("ssl.init=imagenet is for simclr (the paper's SimCLR (FrImgNet)); cpc starts from scratch")
        if self.init == "imagenet" and not self.init_file:
            raise _rule("ssl.init=imagenet needs a weights file: pass ssl.init_file=PATH (a torchvision ResNet "
                        "state dict); no weights are downloaded")
        return self


class SSLOptim(Section):
    lr: Float(gt=0)
    batch_size: Int(ge=2)  # InfoNCE needs a negative in the batch
    steps: Count


class SSLEval(Section):
    every: Count
    batches: Count
    batch_size: Int(ge=2)


class SSLLog(Section):
    interval: Count
    checkpoint_every: Every
    progress: Bool


class SSLModel(Section):
    backbone: BackboneCfg


class SSL(Section):
    """``_ssl.yaml``, ``simclr`` and ``cpc`` (``alp pretrain`` on recorded frames)."""
    seed: Seed
    device: Device
    torch_threads: Count
    model: SSLModel
    data: SSLData
    ssl: SSLObjective
    optim: SSLOptim
    eval: SSLEval
    log: SSLLog
    name: str
    scale: Optional[str] = None


# ----------------------------------------------------------------------------- evaluation sets

class ImagesPerScene(Section):
    train: Count
    test: Count


class CollectEval(Section):
    """``collect_eval.yaml`` (``alp collect-eval``)."""
    env: Env
    seed: Seed
    min_instances: Int(ge=0)
    max_draws: Count
    images_per_scene: ImagesPerScene
    name: str
    scale: Optional[str] = None


# ----------------------------------------------------------------------------- Stage 2: fine-tuning

Init = Text(valid="scratch, imagenet or a path to a repr.pt")
Schedule = Choice("step", "cosine", "constant")
Milestones = ListOf(_unit_float_item, valid="a list of fractions of max_steps strictly between 0 and 1",
                    empty=True)


class DownstreamEval(Section):
    batch_size: Count
    workers: Int(ge=0)


class DetectModel(Section):
    arch: Choice(*RESNETS)
    width: Float(gt=0)
    norm: Choice("bn", "gn")
    frozen_bn: Bool
    fpn_channels: Count
    box_head_dim: Count
    mask_head_channels: Count
    anchor_sizes: ListOf(_int_item, 5, "a list of 5 anchor sizes in pixels, one per FPN level P2..P6")
    aspect_ratios: ListOf(_pos_float_item, valid="a list of positive height/width ratios")
    min_size: Count
    max_size: Count
    rpn_batch_size_per_image: Count
    box_batch_size_per_image: Count
    box_detections_per_img: Count
    box_score_thresh: Share
    # How RoIAlign's gradient is computed on the CPU (alp.downstream.roi_align): the same pooled
    # values either way, the gradient equal up to float rounding; torchvision restores the old
    # path (benchmarks). The default equals detect.yaml's, for a model.pt or config.yaml saved
    # before the key was written out (issue 31; see PPO.normalize_advantages).
    roi_backward: Choice("matmul", "torchvision") = "matmul"
    # RPN proposals kept at test time (detect.yaml); null: torchvision's 1000 / 1000.
    rpn_pre_nms_top_n_test: Optional[Count] = None
    rpn_post_nms_top_n_test: Optional[Count] = None
    rpn_pre_nms_top_n_train: Optional[Count] = None
    rpn_post_nms_top_n_train: Optional[Count] = None


class TrainCommon(Section):
    batch_size: Count
    lr: Float(gt=0)
    weight_decay: Float(ge=0)
    warmup_steps: Int(ge=0)
    warmup_factor: Float(gt=0, le=1)
    schedule: Schedule
    milestones: Milestones
    gamma: Float(gt=0)
    hflip: Prob
    clip_grad: Float(ge=0)
    amp: Bool
    bf16: Bool
    val_fraction: Float(ge=0, lt=1)
    val_max_images: Int(ge=1, null=True)
    val_every: Every
    ckpt_every: Every
    log_every: Count
    workers: Int(ge=0)
    seed: Seed


class DetectTrain(TrainCommon):
    momentum: Float(ge=0, lt=1)
    max_steps: Count
    filter_empty: Bool


class DetectEval(DownstreamEval):
    backend: Choice("pycocotools", "faster_coco_eval")  # alp.eval.coco_eval.BACKENDS


class Downstream(Section):
    init: Init
    init_file: Path_
    data: Path_
    device: Device
    torch_threads: Int(ge=0)
    name: str
    scale: Optional[str] = None


class Detect(Downstream):
    """``detect.yaml`` (``alp finetune detect``)."""
    task: Choice("detect")
    model: DetectModel
    train: DetectTrain
    eval: DetectEval


class DepthModel(Section):
    arch: Choice("vit_b_16", *RESNETS)
    width: Float(gt=0)
    norm: Choice("bn", "gn")
    input_pool: Bool
    decoder_channels: Count
    vit_image_size: Count
    vit_decoder_dim: Count
    vit_decoder_heads: Count
    vit_decoder_layers: Count
    init_depth: Float(gt=0)
    # ResNet depth models run channels-last (alp.downstream.depth.ResNetDepth); false: the default
    # layout. The default equals depth.yaml's, for a model.pt or config.yaml saved before the key
    # was written out (issue 31; see PPO.normalize_advantages).
    channels_last: Bool = True


class DepthTrain(TrainCommon):
    loss: Choice("l1", "l2", "silog")  # alp.downstream.depth.LOSSES
    epochs: Count
    max_steps: Int(ge=1, null=True)


class Depth(Downstream):
    """``depth.yaml`` (``alp finetune depth``)."""
    task: Choice("depth")
    image_size: ListOf(_int_item, 2, "[H, W], two sizes in pixels", null=True)  # null: the images' own size
    model: DepthModel
    train: DepthTrain
    eval: DownstreamEval


# ----------------------------------------------------------------------------- frozen probes

PROBE_LAYERS = ("layer1", "layer2", "layer3", "layer4")  # alp.downstream.probe.LAYERS


def _probe_layer_item(x):
    if x not in PROBE_LAYERS:
        raise ValueError(x)
    return x


class ProbeModel(Section):
    arch: Choice(*RESNETS)
    width: Float(gt=0)
    norm: Choice("bn", "gn")
    input_pool: Bool


class ProbeFeatures(Section):
    layers: ListOf(_probe_layer_item, valid=f"a list of ResNet stages among {', '.join(PROBE_LAYERS)}")
    size: ListOf(_int_item, 2, "[h, w], the probe grid in cells")
    batch_size: Count
    workers: Int(ge=0)


class ProbeData(Section):
    holdout: Float(ge=0, lt=1)
    split_seed: Seed
    max_fit_images: Int(ge=2, null=True)


class ProbeDepth(Section):
    enabled: Bool
    ridge: ListOf(_pos_float_item, valid="a list of positive ridge strengths (one or more)")
    folds: Int(ge=2)


class ProbePresence(Section):
    enabled: Bool
    steps: Count
    weight_decay: Float(ge=0)


class ProbeSemantic(ProbePresence):
    balanced: Bool


class Probe(Section):
    """``probe.yaml`` (``alp probe``)."""
    task: Choice("probe")
    seed: Seed
    device: Device
    torch_threads: Int(ge=0)
    model: ProbeModel
    features: ProbeFeatures
    data: ProbeData
    depth: ProbeDepth
    presence: ProbePresence
    semantic: ProbeSemantic
    name: str
    scale: Optional[str] = None


# ----------------------------------------------------------------------------- which schema

CONFIG_SCHEMAS: dict[str, type[Section]] = {
    "pretrain": Pretrain, "ssl": SSL, "collect_eval": CollectEval, "detect": Detect, "depth": Depth, "env": EnvOnly,
    "probe": Probe}


@functools.lru_cache(maxsize=None)
def optional_keys(schema: type[Section], prefix: str = "") -> frozenset:
    """Dotted paths of ``schema``'s fields that default to unset (``None``), sections' included."""
    out = set()
    for name, field in schema.model_fields.items():
        path = f"{prefix}{name}"
        if not field.is_required() and field.default is None:
            out.add(path)
        for sub in typing.get_args(field.annotation) or (field.annotation,):
            if isinstance(sub, type) and issubclass(sub, Section):
                out |= optional_keys(sub, path + ".")
    return frozenset(out)


def schema_for(cfg: dict) -> type[Section] | None:
    """The schema of a resolved config, told by its keys (a saved config.yaml has no ``base:``)."""
    task = cfg.get("task")
    if task in ("detect", "depth", "probe"):
        return CONFIG_SCHEMAS[task]
    if "ppo" in cfg:
        return Pretrain
    if "ssl" in cfg:
        return SSL
    if "images_per_scene" in cfg and "min_instances" in cfg:
        return CollectEval
    if set(cfg) <= {"env", "name", "scale"} and "env" in cfg:
        return EnvOnly
    return None
