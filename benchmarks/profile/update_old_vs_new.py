# Usage: ROLLOUT=rollout.pt [LT=threads] python update_old_vs_new.py numbers|time|profile
# (make rollout.pt with save_rollout.py rollout.pt: one real rnd_alp cpu-scale rollout and its networks)
"""Old vs new PPO+IDM update on one saved real rollout: numbers and time (interleaved)."""
import sys, time, torch, statistics as st, os  # noqa: E401
from alp.rl.trainer import build_networks
from alp.rl.ppo import PPO
from alp.rl.storage import RolloutStorage
from alp.rl.returns import gae
blob = torch.load(os.environ.get("ROLLOUT", "rollout.pt"), weights_only=False)
cfg = blob["cfg"]; S = blob["storage"]
threads = int(os.environ.get("LT", "1"))
torch.set_num_threads(threads)
def make(legacy):
    nets = build_networks(cfg)
    for k, m in nets.modules().items(): m.load_state_dict(blob["models"][k])
    nets.aux_losses["idm"].project_frames = not legacy
    ppo = PPO.from_config(cfg["ppo"], nets.actor_critic, nets.aux_losses, {"idm": 1.0}, legacy_update=legacy)
    import copy; ppo.optimizer.load_state_dict(copy.deepcopy(blob["opt"]))  # load_state_dict shares tensors
    for g in ppo.optimizer.param_groups:
        g["lr"] = 2.5e-4
        g["fused"] = None if legacy else True
        g["foreach"] = None
    return nets, ppo
T1, N = S["obs"].shape[:2]
s = RolloutStorage(T1 - 1, N, tuple(S["obs"].shape[2:]), cfg["model"]["hidden_size"], S["features"].shape[-1])
for k, v in S.items(): getattr(s, k).copy_(v)
adv, ret = gae(s.rewards, s.values, s.dones, 0.99, 0.95)
def run(ppo):
    g = torch.Generator().manual_seed(0)
    return ppo.update(s, adv, ret, 0.1, generator=g)
mode = sys.argv[1] if len(sys.argv) > 1 else "both"
if mode in ("numbers", "both"):
    res = {}
    for name, legacy in (("old", True), ("new", False)):
        nets, ppo = make(legacy)
        m = run(ppo)
        res[name] = (m, [p.detach().clone() for p in ppo.params])
    mo, po = res["old"]; mn, pn = res["new"]
    for k in sorted(mo):
        print(f"{k:24s} old {mo[k]: .7g} new {mn[k]: .7g} rel {abs(mo[k]-mn[k])/(abs(mo[k])+1e-12):.1e}")
    p0 = [p.detach() for p in make(True)[1].params]
    num = sum(((a - b) ** 2).sum() for a, b in zip(po, pn)).sqrt().item()
    mov = sum(((a - b) ** 2).sum() for a, b in zip(po, p0)).sqrt().item()
    print(f"||params old - new|| = {num:.3e}; the update moved them by ||old - before|| = {mov:.3e} (ratio {num/mov:.2e})")
    torch.set_num_threads(3 - threads)
    pr = [p.detach().clone() for p in (lambda n_p: (run(n_p[1]), n_p[1].params)[1])(make(True))]
    torch.set_num_threads(threads)
    num2 = sum(((a - b) ** 2).sum() for a, b in zip(po, pr)).sqrt().item()
    print(f"reference: old path with {3 - threads} threads instead of {threads}: ||diff|| = {num2:.3e} (ratio {num2/mov:.2e})")
if mode in ("time", "both"):
    rounds = int(os.environ.get("ROUNDS", "3"))
    pair = {"old": make(True)[1], "new": make(False)[1]}
    for p in pair.values(): run(p)  # warm-up
    tw = {k: [] for k in pair}; tc = {k: [] for k in pair}
    for r in range(rounds):
        for k, p in pair.items():
            c0, w0 = time.process_time(), time.perf_counter(); run(p)
            tc[k].append(time.process_time() - c0); tw[k].append(time.perf_counter() - w0)
    for k in pair:
        print(f"{k}: wall {st.median(tw[k]):.2f}s ({', '.join(f'{x:.2f}' for x in tw[k])}), cpu {st.median(tc[k]):.2f}s  threads {threads}")
    print(f"speed-up new/old: wall {st.median(tw['old'])/st.median(tw['new']):.2f}x  cpu {st.median(tc['old'])/st.median(tc['new']):.2f}x")
if mode == "profile":
    from torch.profiler import profile, ProfilerActivity
    p = make(os.environ.get("LEGACY") == "1")[1]; run(p)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        run(p)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
