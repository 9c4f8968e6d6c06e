# The robots of example-robot-data on one GPU (issue 42), from the repository root with OUT set, float32, 2 s,
# the realistic scenario, the Monte Carlo on its defaults (the kernel choice is printed: a robot's control step
# over the kernels' budget runs vmapped), then the Panda on the MJX plant:
#   bash benchmarks/gpu_robots.sh            the URDFs in ROBOTS (default .gpurobots: panda.urdf, ur5_robot.urdf,
#                                            copied from example-robot-data, which the device machine lacks)
#   bash benchmarks/gpu_robots.sh jax        the first two of those (the JAX plant only)
#   bash benchmarks/gpu_robots.sh panda      16 384 Panda arms, 2 s: the Pallas kernels (--kernel pallas, past the
#                                            budget) against the vmapped loop leg by leg (kernel_agreement.py),
#                                            then the MJX plant on the same arms
#   bash benchmarks/gpu_robots.sh ur5        the same agreement on 16 384 UR5 arms
#   bash benchmarks/gpu_robots.sh mjwarp     the same 16 384 Panda arms on native MuJoCo Warp (robot_mjwarp.py)
#   bash benchmarks/gpu_robots.sh peers      (warp-lang installed first) the same 16 384 Panda arms, 2 s, in one call:
#                                            native MuJoCo Warp, the MJX plant and the vmapped loop (~480 s on an H200)
#   bash benchmarks/gpu_robots.sh pallas     the Pallas kernels on those arms (their compile alone took 462 s on an
#                                            H200: it does not fit beside peers), into the compile cache
#   bash benchmarks/gpu_robots.sh cache      the next call: the Pallas row again (90 s: from the cache, or the cache
#                                            does not hold it), then the MJX and vmapped rows into the cache; it and
#                                            the two others carry .gpurobots too (a call's tree replaces the last's)
#   bash benchmarks/gpu_robots.sh all        the call after: the four rows in one call, the programs from the cache
#   bash benchmarks/gpu_robots.sh parts      robot_parts.py on the GPU, 65 536 legs (the leg on its tree) and Panda
#                                            arms: where the vmapped loop spends its time (run it also on the code
#                                            before the leg's tree, b1b6f77, from a copy, for the leg's 0.63x)
# One log, robots.log, and each run's summary.json (agreement.json) come back under OUT.
set -o pipefail
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1 JAXLEG_CACHE_DIR=/tmp/jaxcache
ROBOTS=${ROBOTS:-.gpurobots}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a $OUT/robots.log
python -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())" \
  | tee -a $OUT/robots.log
mc() {  # name, legs, time limit s, montecarlo options
  name=$1 legs=$2 limit=$3; shift 3
  rm -rf /tmp/mc_$name  # a folder of an earlier call on this machine would resume, not run
  timeout $limit python -m jaxleg montecarlo --legs $legs --duration 2 --dtype float32 --out /tmp/mc_$name "$@" 2>&1 \
    | grep -v "it/s\]" | tee -a $OUT/robots.log
  cp /tmp/mc_$name/summary.json $OUT/${name}_summary.json
}
agree() {  # name, time limit s, montecarlo options
  name=$1 limit=$2; shift 2
  timeout $limit python benchmarks/kernel_agreement.py --out /tmp/agree_$name -- --legs 16384 --duration 2 \
    --dtype float32 "$@" 2>&1 | grep -v "it/s\]" | tee -a $OUT/robots.log
  cp /tmp/agree_$name/agreement.json $OUT/agree_${name}.json
}
case "${1:-defaults}" in
defaults)
  mc panda 65536 200 --robot $ROBOTS/panda.urdf
  mc ur5 65536 170 --robot $ROBOTS/ur5_robot.urdf
  mc panda_mjx 16384 200 --robot $ROBOTS/panda.urdf --plant mjx ;;
jax)
  mc panda 65536 240 --robot $ROBOTS/panda.urdf
  mc ur5 65536 200 --robot $ROBOTS/ur5_robot.urdf ;;
parts)
  timeout 200 python benchmarks/robot_parts.py --robot leg --arms 65536 2>&1 | tee -a $OUT/robots.log
  timeout 250 python benchmarks/robot_parts.py --robot $ROBOTS/panda.urdf --arms 65536 2>&1 | tee -a $OUT/robots.log ;;
panda)
  agree panda 420 --robot $ROBOTS/panda.urdf
  mc panda_mjx 16384 170 --robot $ROBOTS/panda.urdf --plant mjx ;;
mjwarp)  # warp-lang 1.20.0 (what mujoco-mjx 4.2.0 pins) installed first: HISTORY.md, "Installing warp-lang"
  timeout 300 python benchmarks/robot_mjwarp.py --robot $ROBOTS/panda.urdf --arms 16384 --duration 2 \
    --out $OUT/panda_mjwarp.json 2>&1 | grep -v "^Module " | tee -a $OUT/robots.log ;;
peers)
  timeout 150 python benchmarks/robot_mjwarp.py --robot $ROBOTS/panda.urdf --arms 16384 --duration 2 \
    --out $OUT/panda_mjwarp.json 2>&1 | grep -v "^Module " | tee -a $OUT/robots.log
  mc panda_mjx 16384 170 --robot $ROBOTS/panda.urdf --plant mjx
  mc panda_xla 16384 250 --robot $ROBOTS/panda.urdf --kernel xla ;;
pallas)
  mc panda_pallas 16384 560 --robot $ROBOTS/panda.urdf --kernel pallas ;;
cache)
  mc panda_pallas 16384 90 --robot $ROBOTS/panda.urdf --kernel pallas || exit 3
  mc panda_mjx 16384 240 --robot $ROBOTS/panda.urdf --plant mjx  # 170 s did not finish it (one H200), 130 s did (one H100)
  mc panda_xla 16384 160 --robot $ROBOTS/panda.urdf --kernel xla ;;
all)
  timeout 150 python benchmarks/robot_mjwarp.py --robot $ROBOTS/panda.urdf --arms 16384 --duration 2 \
    --out $OUT/panda_mjwarp.json 2>&1 | grep -v "^Module " | tee -a $OUT/robots.log
  mc panda_mjx 16384 100 --robot $ROBOTS/panda.urdf --plant mjx
  mc panda_xla 16384 90 --robot $ROBOTS/panda.urdf --kernel xla
  mc panda_pallas 16384 90 --robot $ROBOTS/panda.urdf --kernel pallas ;;
ur5)
  agree ur5 500 --robot $ROBOTS/ur5_robot.urdf ;;
*) echo "usage: bash benchmarks/gpu_robots.sh [defaults|jax|panda|ur5|mjwarp|parts|peers|pallas|cache|all]" >&2
   exit 2 ;;
esac
