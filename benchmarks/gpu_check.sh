#!/usr/bin/env bash
# The GPU check: on a machine with a CUDA GPU, the benchmark tables in one file, within 8 minutes.
#
#   bash benchmarks/gpu_check.sh [OUT_FILE]        # default: $OUT/gpu_check.txt if $OUT is set, else gpu_check.txt
#
# 1. refuses (exit 2) unless nvidia-smi lists a GPU and the interpreter's torch sees CUDA;
# 2. installs what is missing without a network: geotok from this checkout (PYTHONPATH, no build), and the
#    wheels in .whl/ if the folder exists (pip --no-index); then checks that every module the benchmarks import is
#    there, and names the missing ones;
# 3. runs, each under its own time limit (7.5 minutes in all), appending its table to OUT_FILE:
#    benchmarks/gta_attention.py (its own CPU threads: it has no device option), benchmarks/raven_speed.py
#    --device cuda --paper-batch 64 --skip-memory, benchmarks/train_speed.py --preset paper --batch-size 64.
#
# GPU_CHECK_DRY_RUN=1 runs steps 2 and 3 on the CPU with tiny settings (to test this script where there is no GPU;
# the file then says so). PYTHON picks the interpreter (default: python3).
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
OUT_FILE=${1:-${OUT:+$OUT/}gpu_check.txt}
DRY=${GPU_CHECK_DRY_RUN:-0}
start=$(date +%s)

if [[ $DRY != 1 ]]; then
  if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L >/dev/null 2>&1; then
    echo "gpu_check: no CUDA GPU on this machine (nvidia-smi lists none); run it where one is lent, or set" \
         "GPU_CHECK_DRY_RUN=1 to test the script on the CPU" >&2
    exit 2
  fi
  if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
    echo "gpu_check: $PY's torch does not see CUDA (torch missing or a CPU build); set PYTHON to an interpreter" \
         "with a CUDA build of torch" >&2
    exit 2
  fi
fi

export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
if [[ -d .whl ]] && compgen -G ".whl/*.whl" >/dev/null; then
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/gpu_check_site \
    .whl/*.whl && export PYTHONPATH="$PYTHONPATH:/tmp/gpu_check_site"
fi
missing=$("$PY" - <<'EOF'
import importlib.util
need = ["torch", "numpy", "h5py", "yaml", "safetensors", "scipy", "e3nn", "tqdm", "diffusers"]
print(" ".join(n for n in need if importlib.util.find_spec(n) is None))
EOF
)
if [[ -n $missing ]]; then
  echo "gpu_check: missing Python packages: $missing (carry their wheels in .whl/: see the device notes)" >&2
  exit 3
fi

mkdir -p "$(dirname "$OUT_FILE")"
{
  echo "# gpu_check $(date -u +%Y-%m-%dT%H:%MZ), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
  if [[ $DRY == 1 ]]; then echo "# DRY RUN on the CPU with tiny settings: these are not GPU figures"; fi
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || true
  "$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda)"
} >"$OUT_FILE"

run() {  # run LIMIT_S TITLE CMD...: one benchmark, its output appended, its exit status and time noted
  local limit=$1 title=$2
  shift 2
  local t0=$(date +%s)
  echo -e "\n## $title\n\$ $*" >>"$OUT_FILE"
  timeout "$limit" "$@" >>"$OUT_FILE" 2>&1
  local rc=$? note=""
  [[ $rc == 124 ]] && note=": stopped at its time limit"
  echo "(exit $rc after $(( $(date +%s) - t0 )) s$note)" >>"$OUT_FILE"
  echo "gpu_check: $title: exit $rc" >&2
}

if [[ $DRY == 1 ]]; then
  run 120 "GTA attention (dry run)" "$PY" benchmarks/gta_attention.py --sizes 16 --batch 2 --repeats 1 --warmup 0 \
    --feature-type 8s+8v+8p --heads 2 --decoder-steps 1 --decoder-layers 1
  run 240 "RAVEN speed (dry run)" "$PY" benchmarks/raven_speed.py --device cpu --presets cpu-small --repeats 3 \
    --skip-memory --threads 1
  run 120 "training speed, paper preset (dry run)" "$PY" benchmarks/train_speed.py --preset cpu-small --batch-size 2 \
    --steps 1 --warmup 0 --device cpu
else
  run 100 "GTA attention" "$PY" benchmarks/gta_attention.py --threads 8
  run 180 "RAVEN speed" "$PY" benchmarks/raven_speed.py --device cuda --paper-batch 64 --skip-memory
  run 150 "training speed, paper preset, batch 64" "$PY" benchmarks/train_speed.py --preset paper --batch-size 64 \
    --device cuda
fi
echo -e "\n# total $(( $(date +%s) - start )) s" >>"$OUT_FILE"
echo "gpu_check: tables in $OUT_FILE" >&2
