# The GPU performance runs (benchmarks/README.md), from the repository root with OUT set; float32, one GPU:
#   bash benchmarks/gpu_targets.sh targets      the Monte Carlo's default (Pallas where it applies), 65 536 legs, 10 s:
#                                               ideal, realistic, inertial + rls-physical, slotine-li + composite
#   bash benchmarks/gpu_targets.sh agree        the compiled kernels against the vmapped loop, leg by leg, 4 096 legs
#   bash benchmarks/gpu_targets.sh throughput   throughput.py at 65 536 legs, 10 s (the MuJoCo Warp rows need warp-lang)
#   bash benchmarks/gpu_targets.sh mjx          the MJX plants (JAX and Warp implementations) closed loop at 65 536 legs, 1 s
#   bash benchmarks/gpu_targets.sh profile      lowering_time.py (trace, lower, compile), kernel_times.py (JAX's profiler) on
#                                               four strategies (the ideal loop's at max_ops 250, 500, 1000 and 2000),
#                                               then Nsight Compute (ncu) on the ideal loop's four kernels:
#                                               registers, occupancy, throughputs
#   bash benchmarks/gpu_targets.sh scaling      throughput.py from 1 024 to 1 048 576 legs in chunks of 65 536, 1 s
#   bash benchmarks/gpu_targets.sh first        what a first short call should measure, most wanted first, each step
#                                               time-limited: the ideal and realistic targets, the realistic scenario's
#                                               agreement in float32, the rls-physical and composite targets, ncu
set -o pipefail
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1 JAXLEG_CACHE_DIR=/tmp/jaxcache
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
python -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())"
mc() {  # name, montecarlo options; with ONLY set, only the names it lists (targets: ONLY="realistic rls_physical")
  name=$1; shift
  [ -z "${ONLY:-}" ] || [[ " $ONLY " == *" $name "* ]] || return 0
  python -m jaxleg montecarlo --legs 65536 --duration 10 --dtype float32 --out /tmp/mc_$name "$@" 2>&1 \
    | grep -v "it/s\]" | tee $OUT/mc_$name.log
  cp /tmp/mc_$name/summary.json $OUT/mc_${name}_summary.json
}
agree() {  # name, montecarlo options
  name=$1; shift
  python benchmarks/kernel_agreement.py --out /tmp/agree_$name -- --legs 4096 --duration 2 "$@" 2>&1 \
    | grep -v "it/s\]" | tee $OUT/agree_$name.log
  cp /tmp/agree_$name/agreement.json $OUT/agree_${name}.json
}
case "$1" in
targets)
  mc ideal --scenario ideal
  mc realistic --scenario realistic
  mc composite --scenario realistic --controller slotine-li --estimator composite
  mc rls_physical --scenario realistic --params inertial --estimator rls-physical ;;
agree)
  agree realistic32 --scenario realistic --dtype float32
  agree realistic64 --scenario realistic --dtype float64
  agree paper32 --preset paper --dtype float32
  agree rls_physical32 --scenario realistic --params inertial --estimator rls-physical --dtype float32
  agree composite32 --scenario realistic --controller slotine-li --estimator composite --dtype float32 ;;
throughput)
  python benchmarks/throughput.py --legs 65536 --duration 10 --repeat 1 --peak-flops 6.7e13 \
    --skip jax-default jax-sharded jax-unrolled mjx-open rollout ${SKIP:-} --out $OUT/throughput.json 2>&1 \
    | grep -v "it/s\]" | tee $OUT/throughput.log ;;
mjx)
  python benchmarks/throughput.py --legs 65536 --duration 1 --repeat 1 --peak-flops 6.7e13 \
    --skip jax-default jax-sharded jax-unrolled jax-pallas mjx-open mjwarp-open rollout ${SKIP:-} --out $OUT/mjx.json 2>&1 \
    | grep -v "it/s\]" | tee $OUT/mjx.log ;;
profile)
  python benchmarks/lowering_time.py --only "ideal, com + rls-sqrt" "realistic, inertial + rls-physical" --out $OUT/lowering_time.json 2>&1 | tee $OUT/lowering_time.log
  python benchmarks/kernel_times.py --legs 65536 --steps 50 --only "ideal, com + rls-sqrt" --max-ops 250 500 1000 2000 \
    --out $OUT/kernel_times_ideal.json 2>&1 | grep -v "it/s\]" | tee $OUT/kernel_times_ideal.log
  python benchmarks/kernel_times.py --legs 65536 --steps 50 --only "realistic, com + rls-sqrt" \
    "realistic, slotine-li + composite" "realistic, inertial + rls-physical" --out $OUT/kernel_times.json 2>&1 \
    | grep -v "it/s\]" | tee $OUT/kernel_times.log
  for name in "ideal, com + rls-sqrt"; do
    file=$OUT/ncu_$(echo "$name" | tr -c 'a-z0-9\n' '_').csv
    ncu --csv --clock-control none --kernel-name regex:leg_map --launch-count 4 --section LaunchStats \
      --section Occupancy --section SpeedOfLight --section MemoryWorkloadAnalysis \
      python benchmarks/kernel_times.py --legs 65536 --steps 1 --only "$name" > $file 2> $OUT/ncu.err
    python benchmarks/ncu_summary.py $file | tee -a $OUT/ncu_summary.log
  done ;;
scaling)
  python benchmarks/throughput.py --legs 1024 4096 16384 65536 262144 1048576 --chunk 65536 --duration 1 --repeat 1 \
    --peak-flops 6.7e13 --skip jax-default jax-sharded jax-unrolled mjx-closed mjx-open mjx-warp-closed rollout ${SKIP:-} \
    --out $OUT/scaling.json 2>&1 | grep -v "it/s\]" | tee $OUT/scaling.log ;;
first)
  ONLY=ideal timeout 110 bash "$0" targets
  ONLY=realistic timeout 90 bash "$0" targets
  timeout 60 bash -c "$(declare -f agree); agree realistic32 --scenario realistic --dtype float32"
  ONLY=rls_physical timeout 110 bash "$0" targets
  ONLY=composite timeout 60 bash "$0" targets
  timeout 70 ncu --csv --clock-control none --kernel-name regex:leg_map --launch-count 4 --section LaunchStats \
    --section Occupancy --section SpeedOfLight python benchmarks/kernel_times.py --legs 65536 --steps 1 \
    --only "ideal, com + rls-sqrt" > $OUT/ncu_ideal.csv 2> $OUT/ncu.err
  python benchmarks/ncu_summary.py $OUT/ncu_ideal.csv > $OUT/ncu_summary.log 2>&1 ;;
*) echo "usage: bash benchmarks/gpu_targets.sh targets|agree|throughput|mjx|profile|scaling|first" >&2; exit 2 ;;
esac
