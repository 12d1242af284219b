#!/usr/bin/env bash
# GPU checks of the triton backend, on a machine with one CUDA GPU: the CUDA tests (the kernels
# against numba and torch, no host synchronisation) and the device benchmark. Well under 10
# minutes on one H100. Run from anywhere:  bash scripts/gpu-check.sh
#
# Environment: PYTHON (default: python), ONTRACK_SAMPLE_DATA (default: ../shared/data),
# GPU_CHECK_SIZES (default: "32 128 512"), GPU_CHECK_OUT (where the JSON rows go; default: a new
# timestamped file under gpu-check-results/, never an earlier one).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python}"
export MPLBACKEND=Agg
export ONTRACK_SAMPLE_DATA="${ONTRACK_SAMPLE_DATA:-../shared/data}"
if [ ! -d "$ONTRACK_SAMPLE_DATA/nuscenes-prediction-samples" ]; then
  echo "ONTRACK_SAMPLE_DATA=$ONTRACK_SAMPLE_DATA does not hold the shared sample data" >&2
  exit 1
fi
unset TRITON_INTERPRET ONTRACK_SEARCH_BACKEND  # the compiled kernels, the default backend

# Install with the gpu extra, unless the environment already has what the checks import: the
# machine may reach no package index, so an installed environment is used as it is. The
# package itself is always taken from this checkout (PYTHONPATH), never from an older install.
needed="import torch, triton, numba, shapely, torchmetrics, rich, pytest, hypothesis"
if ! missing="$("$PY" -c "$needed" 2>&1)"; then
  echo "${missing##*$'\n'}: installing ontrack[gpu,dev] (keeps the installed torch)"
  "$PY" -m pip install --quiet --timeout 20 --retries 1 -e ".[gpu,dev]" \
    || echo "pip install failed (no index?); continuing with the installed environment" >&2
fi
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
"$PY" - <<'PYEOF'
import torch, triton, ontrack
assert torch.cuda.is_available(), "no CUDA device: this script checks the GPU path"
print("torch", torch.__version__, "triton", triton.__version__, "ontrack", ontrack.__file__)
print("device:", torch.cuda.get_device_name(0))
PYEOF

echo "== CUDA tests (compiled triton kernels against numba and torch; no host sync)"
timeout 200 "$PY" -m pytest -q -p no:cacheprovider tests/geometry/test_triton.py \
  tests/losses/test_mixed_precision.py -rs

echo "== benchmark: python -m ontrack.bench losses --device cuda"
out="${GPU_CHECK_OUT:-gpu-check-results/losses-$(date -u +%Y%m%dT%H%M%SZ)-$$.json}"
mkdir -p "$(dirname "$out")"
if [ -e "$out" ]; then
  echo "$out exists: not overwriting an earlier result" >&2
  exit 1
fi
# shellcheck disable=SC2086
timeout 330 "$PY" -m ontrack.bench losses --device cuda --sizes ${GPU_CHECK_SIZES:-32 128 512} \
  --repeats 5 --out "$out"
echo "rows written to $out"
