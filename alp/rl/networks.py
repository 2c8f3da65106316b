"""The trainable pieces of a Stage 1 method, built from its config alone (no environment).

``build_networks`` makes the policy (``ActorCritic`` on a backbone), the auxiliary losses
that train the backbone (IDM, optionally CPC), the intrinsic reward model, and names
the backbone exported as ``repr.pt``; ``export_representation`` writes that file.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch.nn as nn

from alp.config_schema import Pretrain
from alp.models.backbone import Backbone, build_backbone
from alp.models.policy import ActorCritic
from alp.rl.aux_losses import build_aux_losses
from alp.rl.checkpoint import atomic_save
from alp.protocol import NUM_ACTIONS  # forward, turn left, turn right
from alp.rl.rewards import build_reward_model


@dataclass
class Networks:
    actor_critic: ActorCritic
    aux_losses: dict[str, nn.Module]
    reward_model: nn.Module | None
    representation: nn.Module | None  # the backbone exported as repr.pt (None: no repr.pt)

    def modules(self) -> dict[str, nn.Module]:
        out = {"actor_critic": self.actor_critic}
        out.update({f"aux_{k}": v for k, v in self.aux_losses.items()})
        if self.reward_model is not None:
            out["reward_model"] = self.reward_model
        return out


def build_networks(cfg: Pretrain) -> Networks:
    """All trainable pieces of a method, from its typed config alone (no environment needed)."""
    bcfg = cfg.model.backbone
    make_backbone = lambda: build_backbone(bcfg.arch, bcfg.width, bcfg.norm, bcfg.input_pool)  # noqa: E731
    method = cfg.method  # method.policy, model.core and the rules between keys: the schema's checks
    policy_backbone = make_backbone()
    ac = ActorCritic(policy_backbone, NUM_ACTIONS, cfg.model.hidden_size, cfg.model.action_embed_dim,
                     detach_backbone=not method.pg_to_backbone, core=cfg.model.core)
    # the auxiliary losses (IDM, CPC: alp.rl.aux_losses.AUX_LOSSES) and the reward model
    # (alp.rl.rewards.REWARDS), each built by its class from the config; the backbones they own
    # are made in this order (policy, IDM's own, the reward's), so the seeded weights stay the same
    aux = build_aux_losses(cfg, policy_backbone.features_dim, make_backbone)
    reward_model = build_reward_model(cfg.reward, policy_backbone.features_dim, make_backbone, policy_backbone)
    # the backbone repr.pt holds; the schema's rules make sure it exists (reward: reward.encoder=own,
    # idm: idm.enabled with idm.encoder=own). none (map_explorer): no representation is learned
    representation = {"none": None, "policy": policy_backbone, "reward": getattr(reward_model, "encoder", None),
                      "idm": getattr(aux.get("idm"), "encoder", None)}[method.representation]
    return Networks(ac, aux, reward_model, representation)


def export_representation(net: nn.Module, cfg, path: Path, extra: dict | None = None) -> None:
    """``repr.pt``: torchvision-compatible ``state_dict`` plus arch/width metadata.

    ``cfg``: a typed config or a mapping with ``model.backbone`` (arch, width, norm, input_pool)
    and optionally ``name`` and ``scale`` (read as a mapping: other writers pass just those).
    A ResNet backbone also records its stage ``widths`` and the input normalisation
    (``mean``, ``std``), so that code outside alp can build the model
    (``alp.models.load_backbone``)."""
    b = cfg["model"]["backbone"]
    blob = {"state_dict": net.export_state_dict(), "arch": b["arch"], "width": b["width"], "norm": b["norm"],
            "input_pool": b["input_pool"], "method": cfg.get("name"), "scale": cfg.get("scale")}
    if isinstance(net, Backbone):
        blob.update(widths=list(net.body.widths), mean=list(net.MEAN), std=list(net.STD))
    blob.update(extra or {})
    atomic_save(blob, path)
