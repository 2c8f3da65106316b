"""alp keeps large freed CPU blocks mapped (alp/allocator.py): no mmap per large tensor."""
import os
import platform
import subprocess
import sys

import pytest

PROBE = r"""
import ctypes, alp, alp.allocator as a, torch
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()]
libc = ctypes.CDLL("libc.so.6"); libc.mallinfo2.restype = MallInfo2
before = libc.mallinfo2().hblkhd
x = torch.ones(25_000_000)            # 100 MB, above glibc's largest mmap threshold (32 MiB)
during = libc.mallinfo2().hblkhd
print(a._state, during - before)
"""


def probe(value: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "ALP_MALLOC"}
    if value is not None:
        env["ALP_MALLOC"] = value
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    return out.stdout.split() + [out.stderr.strip()]


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_large_tensors_come_from_the_heap_unless_alp_malloc_is_default():
    state, mapped, err = probe(None)  # alp's: the 100 MB block comes from the heap, no mapping of its own
    assert state == "reuse" and int(mapped) == 0 and err == ""
    state, mapped, err = probe("default")  # glibc's own: the 100 MB block is its own mapping
    assert state == "default" and int(mapped) >= 100_000_000 and err == ""
    state, mapped, err = probe("Bogus")
    assert state == "default" and int(mapped) >= 100_000_000
    assert err == "alp: ALP_MALLOC='Bogus' ignored (glibc's settings kept); valid: reuse (alp's default) or default"


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_cpu_scale_mask_rcnn_trains_and_evaluates_to_the_same_bits_either_way(real_frames, tmp_path):
    """Where memory comes from must not change what is computed: the same seeded cpu-scale fine-tune
    (batch 4) and evaluation (one batch of 8 images at torchvision's 1,000 test-time proposals, not the
    scale's 300: a 100 MB RoIAlign output, served from the heap
    with alp's setting and by a fresh mapping with glibc's) give identical weights and metrics. This
    would catch code that reads memory it never wrote, which fresh (zeroed) pages hide."""
    import json

    import torch

    out = {}
    for mode in ("reuse", "default"):
        run = tmp_path / mode
        env = {**os.environ, "ALP_MALLOC": mode}
        for cmd in (["finetune", "detect", "--data", str(real_frames), "--init", "scratch", "--scale", "cpu",
                     "--out", str(run), "--no-progress", "train.max_steps=3", "train.val_fraction=0",
                     "train.workers=0", "model.rpn_pre_nms_top_n_test=1000", "model.rpn_post_nms_top_n_test=1000"],
                    ["evaluate", str(run), "--split", "test", "--data", str(real_frames), "--no-progress"]):
            subprocess.run([sys.executable, "-m", "alp.cli", *cmd], env=env, check=True, capture_output=True)
        out[mode] = (torch.load(run / "model.pt", weights_only=False), json.loads((run / "eval_test.json").read_text()))
    (w1, e1), (w2, e2) = out["reuse"], out["default"]
    sd1, sd2 = w1["state_dict"], w2["state_dict"]
    assert sd1.keys() == sd2.keys() and all(torch.equal(sd1[k], sd2[k]) for k in sd1)
    scores = [{k: v for k, v in e["metrics"].items() if "seconds" not in k} for e in (e1, e2)]
    assert scores[0] == scores[1] and "box_ap50" in scores[0] and e1["n_images"] == 8
