#!/usr/bin/env bash
# Run the trail benchmark, unchanged, on a GPU machine in one short run.
#
#   bash scripts/gpu_bench.sh                 # bunny, width 6, 2**18 rays per kind
#   RAYS=1048576 MESH=torus bash scripts/gpu_bench.sh
#
# What it does:
#   1. prints the machine (nvidia-smi, python, jax.devices());
#   2. installs jax[cuda12] only when the jax found has no GPU backend (images that already
#      hold a CUDA jax, e.g. jax with jax-cuda13-plugin, are left alone);
#   3. installs trimesh / embreex if missing, from wheels in ./.whl when that folder exists
#      (for machines that cannot reach a package index; see below), else with pip. Without
#      embreex the benchmark still runs and leaves the Embree rows out (it says so in the JSON);
#   4. runs `python -m properties.bench` with a modest ray count and writes JSON + PNG to $OUT_DIR
#      (default: $OUT/gpu-bench when $OUT is set, else out/gpu-bench).
#
# Offline machines: on a machine with pip access, in the repository root,
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 \
#     --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 \
#     -d .whl trimesh embreex
# (match --python-version to the GPU machine's python) and carry .whl along.
#
# Environment: PYTHON (default python3), MESH (default bunny), WIDTH (6), RAYS (262144),
# KS (0,1,2,5,8), KINDS (camera,diffuse,shadow), ACCURACY_RAYS (16384), REPEATS (3),
# EXTRA (more arguments for properties.bench), NO_INSTALL=1 (install nothing: for a dry run on a CPU box).
set -uo pipefail
cd "$(dirname "$0")/.."
export PYTHONUNBUFFERED=1
PY=${PYTHON:-python3}
MESH=${MESH:-bunny}
WIDTH=${WIDTH:-6}
RAYS=${RAYS:-262144}
KS=${KS:-0,1,2,5,8}
KINDS=${KINDS:-camera,diffuse,shadow}
ACCURACY_RAYS=${ACCURACY_RAYS:-16384}
REPEATS=${REPEATS:-3}
if [ -n "${OUT:-}" ]; then OUT_DIR=${OUT_DIR:-$OUT/gpu-bench}; else OUT_DIR=${OUT_DIR:-out/gpu-bench}; fi
SITE=$(mktemp -d)  # the wheels, installed for this run only
export PYTHONPATH="$PWD:$SITE${PYTHONPATH:+:$PYTHONPATH}"

echo "== machine"
date -u
uname -a
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null || echo "nvidia-smi: not found"
"$PY" --version

has_gpu_jax() {
  "$PY" - <<'EOF' 2>/dev/null
import sys
try:
    import jax
    sys.exit(0 if jax.default_backend() == "gpu" else 1)
except Exception:
    sys.exit(1)
EOF
}

pip_install() {  # pip_install PACKAGE...: from ./.whl when present, else from the index
  if [ -d .whl ] && ls .whl/*.whl >/dev/null 2>&1; then
    "$PY" -m pip install -q --no-index --find-links .whl --no-deps --no-compile --target "$SITE" "$@"
  else
    "$PY" -m pip install -q "$@"
  fi
}

echo "== jax"
if has_gpu_jax; then
  echo "GPU jax present: not installing"
elif [ -n "${NO_INSTALL:-}" ]; then
  echo "no GPU backend in the jax found; NO_INSTALL set: running on what jax finds"
else
  echo "no GPU backend in the jax found: installing jax[cuda12]"
  "$PY" -m pip install -q -U "jax[cuda12]" || echo "WARNING: could not install jax[cuda12]; running on what jax finds"
fi
"$PY" -c "import jax, jaxlib; print('jax', jax.__version__, 'jaxlib', jaxlib.__version__); print('backend', jax.default_backend(), jax.devices())" \
  || { echo "ERROR: jax does not import"; exit 1; }

echo "== other packages"
for mod in numpy matplotlib trimesh embreex; do
  if "$PY" -c "import $mod" 2>/dev/null; then
    echo "$mod: present"
  else
    echo "$mod: missing"
    [ -n "${NO_INSTALL:-}" ] || pip_install "$mod" || echo "WARNING: could not install $mod"
  fi
done
"$PY" -c "import trimesh" 2>/dev/null || { echo "ERROR: trimesh is needed to load meshes (carry .whl, see the header)"; exit 1; }

echo "== properties.bench ($MESH, width $WIDTH, $RAYS rays per kind, ks $KS, kinds $KINDS) -> $OUT_DIR"
set -x
"$PY" -m properties.bench "$MESH" --width "$WIDTH" --rays "$RAYS" --ks "$KS" --kinds "$KINDS" \
  --accuracy-rays "$ACCURACY_RAYS" --repeats "$REPEATS" --out-dir "$OUT_DIR" ${EXTRA:-}
set +x
echo "== lanes sweep (R(5) and F; lanes=0 is one lockstep call over all rays)"
"$PY" scripts/lanes_sweep.py "$MESH" --width "$WIDTH" --rays "$RAYS" --batch "$RAYS" \
  --lanes 0,16384,65536,131072,262144 --full | tee "$OUT_DIR/lanes_sweep.txt"
