# The GPU runs of issue 16 (benchmarks/README.md): float32 against float64 on the same 16 384 legs, ideal
# scenario, 10 s; then the sensitivity study, 16 384 legs a cell, float32. Run from the repository root with OUT set.
set -o pipefail
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 JAXLEG_CACHE_DIR=/tmp/jaxcache
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python -c "import jax; print(jax.__version__, jax.devices())"
for dt in float32 float64; do
  python -m jaxleg montecarlo --scenario ideal --legs 16384 --duration 10 --dtype $dt --out $OUT/ideal_$dt 2>&1 | grep -v "it/s\]" | tee $OUT/ideal_$dt.log
done
python benchmarks/sensitivity.py --legs 16384 --duration 5 --dtype float32 --tune-loss information --out /tmp/sens 2>&1 | grep -v "it/s\]" | tee $OUT/sensitivity.log
cp /tmp/sens/sensitivity.json $OUT/ 2>/dev/null
for dt in float32 float64; do cp $OUT/ideal_$dt/summary.json $OUT/ideal_${dt}_summary.json; cp $OUT/ideal_$dt/legs.npz $OUT/ideal_${dt}_legs.npz; rm -rf $OUT/ideal_$dt; done
