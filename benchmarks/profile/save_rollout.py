import sys, torch, tempfile
from pathlib import Path
from alp.config import load_config
from alp.rl.trainer import Pretrainer
def main():
    cfg = load_config("rnd_alp", "cpu", ["log.progress=false", "collect.enabled=false", "log.checkpoint_every=0", "log.map_every=0", "learner_threads=1"])
    tr = Pretrainer(cfg, Path(tempfile.mkdtemp()) / "run", log=False)
    try:
        tr.train_update(); tr.train_update()
        s = tr.storage
        torch.save({"storage": {k: getattr(s, k) for k in ("obs", "masks", "prev_actions", "values", "features", "actions", "log_probs", "rewards", "dones", "state")},
                    "models": {k: m.state_dict() for k, m in tr.nets.modules().items()},
                    "opt": tr.learner.ppo.optimizer.state_dict(), "cfg": cfg}, sys.argv[1])
        print("dones", s.dones.sum().item())
    finally:
        tr.close()
if __name__ == "__main__":
    main()
