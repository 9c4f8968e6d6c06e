# float32 against float64 on one GPU (benchmarks/README.md), from the repository root with OUT set:
#   bash benchmarks/gpu_precision.sh ideal      the same 16 384 legs in each dtype, ideal scenario, 10 s
# (the sensitivity study on a GPU: bash benchmarks/gpu_sensitivity.sh)
set -o pipefail
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1 JAXLEG_CACHE_DIR=/tmp/jaxcache
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
python -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())"
case "$1" in
ideal)
  for dt in float32 float64; do
    python -m jaxleg montecarlo --scenario ideal --legs 16384 --duration 10 --dtype $dt --kernel xla --out /tmp/ideal_$dt 2>&1 \
      | grep -v "it/s\]" | tee $OUT/ideal_$dt.log
    cp /tmp/ideal_$dt/summary.json $OUT/ideal_${dt}_summary.json; cp /tmp/ideal_$dt/legs.npz $OUT/ideal_${dt}_legs.npz
  done ;;
*) echo "usage: bash benchmarks/gpu_precision.sh ideal" >&2; exit 2 ;;
esac
