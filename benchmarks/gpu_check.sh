#!/usr/bin/env bash
# GPU readiness check (issue 10), prepared to run once on a CUDA machine in under 8 minutes:
#   1. `alp bench pretrain --scale paper` (rnd_alp: ResNet-50, 20 envs) for a few updates;
#   2. a small labelled set (`alp collect-eval`), then one paper-scale fine-tune step loop of
#      each task (`alp bench finetune --scale paper`: Mask R-CNN R50-FPN, depth ViT-B/16);
#   3. agent steps/s, images/s, and the estimated time of the whole paper-scale run: 8M
#      pretraining frames plus each task's paper-scale fine-tune.
#
#   benchmarks/gpu_check.sh [--dry-run] [--out DIR]
#
# Environment: ALP (default: python -m alp.cli with .venv/bin/python if present),
# UPDATES (4: the first is a warm-up), FT_STEPS (10), IMAGES_PER_SCENE (2).
set -euo pipefail
DRY=0
OUT=${TMPDIR:-/tmp}/alp-gpu-check
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) DRY=1 ;;
        --out) OUT=$2; shift ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        *) echo "gpu_check.sh: unknown argument '$1'; valid: --dry-run, --out DIR" >&2; exit 2 ;;
    esac
    shift
done
HERE=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$HERE/.venv/bin/python}
[ -x "$PY" ] || PY=$(command -v python3)
ALP=${ALP:-"$PY -m alp.cli"}
UPDATES=${UPDATES:-4}
FT_STEPS=${FT_STEPS:-10}
IPS=${IMAGES_PER_SCENE:-2}

run() {  # a step with its own time limit, so the whole check stays under 8 minutes
    local limit=$1; shift
    echo "+ (limit ${limit}s) $*"
    [ "$DRY" = 1 ] && return 0
    timeout -s INT -k 20 "$limit" "$@"
}

if [ "$DRY" = 0 ]; then
    if ! "$PY" -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)'; then
        echo "gpu_check.sh: no CUDA device visible to torch ($PY); this check needs a GPU (try --dry-run)" >&2
        exit 2
    fi
    "$PY" -c 'import torch; p = torch.cuda.get_device_properties(0); print(f"device: {p.name}, {p.total_memory / 2**30:.0f} GiB, torch {torch.__version__}")'
fi
mkdir -p "$OUT"
START=$(date +%s)
run 180 $ALP bench pretrain --scale paper --configs rnd_alp --updates "$UPDATES" --repeats 1 \
    --out "$OUT/pretrain" device=cuda
run 90 $ALP collect-eval --split train --images-per-scene "$IPS" --scale paper --out "$OUT/data"
run 180 $ALP bench finetune --data "$OUT/data" --scale paper --steps "$FT_STEPS" --repeats 1 \
    device=cuda train.workers=4 2>&1 | tee "$OUT/finetune.txt"
[ "$DRY" = 1 ] && { echo "gpu_check.sh: dry run, nothing executed"; exit 0; }

"$PY" - "$OUT" "$(( $(date +%s) - START ))" <<'PY'
import json, re, sys
from pathlib import Path
from alp.config import load_config
from alp.envs.scenes import resolve_scenes

out, took = Path(sys.argv[1]), int(sys.argv[2])
row = json.loads((out / "pretrain" / "bench_pretrain.json").read_text())[0]
pre = load_config("rnd_alp", "paper")
pre_s = pre["total_frames"] / row["steps_per_s"]
print(f"pretrain rnd_alp (paper scale, {row['num_envs']} envs, {row['arch']}): {row['steps_per_s']:.0f} agent steps/s "
      f"(env {row['share_env']:.0%}, act {row['share_act']:.0%}, update {row['share_update']:.0%}); "
      f"{pre['total_frames'] / 1e6:.0f}M frames: {pre_s / 3600:.1f} h")
rates = {m.group(1): float(m.group(3)) for m in
         re.finditer(r"^(detect|depth)\s+([\d.]+)\s+([\d.]+)", (out / "finetune.txt").read_text(), re.M)}
n_train = len(resolve_scenes("train")) * int(pre["collect"]["images_per_scene"])
total = pre_s
for task, ips in rates.items():
    c = load_config(task, "paper")
    t = c["train"]
    images = (t["max_steps"] or 0) * t["batch_size"] if t.get("max_steps") else int(t.get("epochs", 1)) * n_train
    s = images / ips
    total += s
    print(f"fine-tune {task} (paper scale, batch {t['batch_size']}): {ips:.1f} images/s; {images:,} images: {s / 3600:.1f} h")
print(f"estimated paper-scale run (one pretraining + one fine-tune of each task, no evaluation): {total / 3600:.1f} h")
print(f"gpu_check.sh took {took} s")
PY
