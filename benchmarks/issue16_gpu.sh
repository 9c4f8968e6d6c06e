# The GPU runs of issue 16 (benchmarks/README.md), from the repository root with OUT set:
#   bash benchmarks/issue16_gpu.sh ideal        float32 against float64 on the same 16 384 legs, ideal, 10 s
#   bash benchmarks/issue16_gpu.sh sensitivity  the sensitivity study, 16 384 legs a cell, float32, 5 s
# The study resumes from runs/sensitivity/sensitivity.json (each call copies it to OUT): a call cut short
# by its time limit is continued by the next, with that file carried back.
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
sensitivity)
  timeout "${STUDY_TIMEOUT:-540}" python benchmarks/sensitivity.py --legs 16384 --duration 5 --dtype float32 --kernel xla \
    --tune-loss information --out runs/sensitivity 2>&1 | grep -v "it/s\]" | tee -a $OUT/sensitivity.log
  cp runs/sensitivity/sensitivity.json $OUT/ ;;
*) echo "usage: bash benchmarks/issue16_gpu.sh ideal|sensitivity" >&2; exit 2 ;;
esac
