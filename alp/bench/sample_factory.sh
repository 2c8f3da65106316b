#!/usr/bin/env bash
# Sample Factory 2.1.1's APPO on ViZDoom (doom_basic, its example defaults) for a fixed time,
# in a venv of its own (it needs numpy < 2 and gymnasium < 1, so it cannot share alp's).
# Prints its agent steps/s: the "Throughput" of its log (samples/s, i.e. env frames/4 with
# its frame skip of 4), the median of the reports after the first minute.
#
#   alp/bench/sample_factory.sh [SECONDS]        (default 150)
#   alp/bench/sample_factory.sh --build-only
#
# Environment: SF_VENV (default ~/.cache/alp/sf-venv-2.1.1), SF_PYTHON (python3.11 or
# python3 for the venv), ALP_PYTHON (alp's interpreter: its torch is linked into the venv
# instead of downloading PyPI's ~3 GB CUDA build; SF_OWN_TORCH=1 installs torch instead),
# SF_WORKERS (2), SF_ENVS_PER_WORKER (8).
# Caveats (issue 10): stop it with SIGINT (`timeout -s INT`), as SIGTERM leaves orphaned
# ViZDoom processes; --train_for_seconds is broken in 2.1.1, so it trains "forever" and is
# interrupted. Everything it starts runs in its own process group, killed at the end.
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
VENV=${SF_VENV:-$HOME/.cache/alp/sf-venv-2.1.1}
ALP_PYTHON=${ALP_PYTHON:-$HERE/../../.venv/bin/python}  # alp bench passes its own
[ -x "$ALP_PYTHON" ] || ALP_PYTHON=$(command -v python3)

build() {
    local py=${SF_PYTHON:-}
    if [ -z "$py" ]; then
        py=$(command -v python3.11 || command -v python3)
    fi
    echo "sample_factory.sh: building $VENV with $py" >&2
    rm -rf "$VENV"
    "$py" -m venv "$VENV"
    mkdir -p "$VENV"
    # Every install is constrained to Sample Factory's numpy and gymnasium (the newest
    # opencv otherwise pulls numpy 2, which Sample Factory 2.1.1 does not support).
    printf 'numpy==1.26.4\ngymnasium==0.29.1\nopencv-python-headless<4.11\n' >"$VENV/constraints.txt"
    local pip="$VENV/bin/python -m pip install -q --disable-pip-version-check -c $VENV/constraints.txt"
    $pip "numpy==1.26.4" "gymnasium==0.29.1" "vizdoom==1.3.2"
    if [ "${SF_OWN_TORCH:-0}" = 1 ]; then
        $pip "sample-factory==2.1.1"
    else
        # torch (and its own pure-Python dependencies) from alp's venv, by symlinks in a
        # folder on the venv's path; sample-factory's other dependencies from PyPI.
        local site link
        site=$("$ALP_PYTHON" -c 'import torch, os; print(os.path.dirname(os.path.dirname(torch.__file__)))')
        link="$VENV/alp-torch"
        mkdir -p "$link"
        for d in "$site"/torch "$site"/torch-*.dist-info "$site"/torchgen "$site"/functorch; do
            [ -e "$d" ] && ln -s "$d" "$link/"
        done
        "$VENV/bin/python" -c 'import site; print(site.getsitepackages()[0])' | \
            xargs -I{} sh -c "echo '$link' > {}/alp-torch.pth"
        $pip typing_extensions sympy networkx jinja2 fsspec filelock setuptools
        $pip --no-deps "sample-factory==2.1.1"
        $pip pyglet "tensorboard" "tensorboardx>=2.0" "psutil>=5.7.0" "threadpoolctl>=2.0.0" colorlog \
            "signal-slot-mp>=1.0.3,<2.0" "faster-fifo>=1.4.2,<2.0" opencv-python-headless "wandb>=0.12.9" \
            "huggingface-hub>=0.10.0,<1.0"
    fi
    "$VENV/bin/python" -c 'import sample_factory, sf_examples.vizdoom.train_vizdoom, vizdoom, torch, numpy; print("sample_factory.sh: venv ok, numpy", numpy.__version__, "torch", torch.__version__)' >&2
}

if ! "$VENV/bin/python" -c 'import sample_factory, sf_examples.vizdoom.train_vizdoom, vizdoom, numpy, sys
sys.exit(0 if numpy.__version__.startswith("1.") else 1)' 2>/dev/null; then
    build
fi
[ "${1:-}" = "--build-only" ] && exit 0

SECONDS_RUN=${1:-150}
TD=$(mktemp -d "${TMPDIR:-/tmp}/sf-bench.XXXXXX")
LOG="$TD/log.txt"
set +e
# setsid: SF and its workers and ViZDoom processes form one process group, ours to kill.
setsid timeout -s INT -k 30 "$SECONDS_RUN" "$VENV/bin/python" -m sf_examples.vizdoom.train_vizdoom \
    --env=doom_basic --experiment=b --train_dir="$TD" --device=cpu \
    --num_workers="${SF_WORKERS:-2}" --num_envs_per_worker="${SF_ENVS_PER_WORKER:-8}" \
    --train_for_env_steps=1000000000 --restart_behavior=overwrite >"$LOG" 2>&1 &
PID=$!
wait $PID
set -e
sleep 2
pkill -KILL -g "$PID" 2>/dev/null || true   # the group started above, by its id
"$ALP_PYTHON" - "$LOG" <<'PY'
import re, statistics, sys
text = open(sys.argv[1], errors="replace").read()
# "Fps is (10 sec: 2457.6, 60 sec: 2400.3, 300 sec: 2400.3). Total num frames: N. Throughput: 0: 614.4. ..."
rows = [(float(t), float(f)) for f, t in re.findall(r"Total num frames: (\d+)\. Throughput: 0: (\d+(?:\.\d+)?)", text)]
if not rows:
    sys.exit("sample_factory.sh: no Throughput line in " + sys.argv[1] + "\n" + text[-2000:])
reports = rows[6:] if len(rows) > 8 else rows[len(rows) // 2:]  # reports come every 5 s: skip the first ~30 s
steps = statistics.median(t for t, _ in reports)
print(f"sample_factory.sh: {len(rows)} reports, last total frames {int(rows[-1][1])}, log {sys.argv[1]}")
print(f"SF_AGENT_STEPS_PER_S {steps:.1f}")
PY
