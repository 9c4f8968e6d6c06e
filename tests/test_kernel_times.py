"""benchmarks/kernel_times.py's reading of a profiler trace, on traces whose answers are known by hand."""

import importlib.util
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).parents[1] / "benchmarks"


def _load():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec = importlib.util.spec_from_file_location("kernel_times", BENCHMARKS / "kernel_times.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCHMARKS))


def _trace():
    gpu = {"ph": "M", "name": "process_name", "pid": 7, "args": {"name": "/device:GPU:0"}}
    host = {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}}
    x = lambda name, ts, dur, pid=7: {"ph": "X", "name": name, "ts": ts, "dur": dur, "pid": pid, "tid": 1}
    # GPU: [0, 10) leg_map_0, [5, 20) loop_fusion (overlapping), [30, 35) leg_map_1; the host event is not the GPU's
    return {"traceEvents": [gpu, host, x("leg_map_0", 0, 10), x("loop_fusion", 5, 15), x("leg_map_1", 30, 5),
                            x("leg_map_0", 0, 100, pid=1)]}


def test_busy_time_is_the_union_of_the_gpu_events():
    times = _load()
    events = times.device_events(_trace())
    assert len(events) == 3
    assert times.busy_us(events) == 25.0  # [0, 20) and [30, 35)
    assert times.busy_us([]) == 0.0


def test_summary_splits_pallas_from_other_kernels_per_control_step():
    times = _load()
    row = times.summarise(times.device_events(_trace()), {"leg_map"}, steps=5, wall_s=100e-6)
    assert row["wall_us"] == 20.0 and row["busy_us"] == 5.0
    assert row["pallas_us"] == 3.0 and row["other_us"] == 3.0 and row["launches"] == 0.6
    assert [name for name, _, _ in row["top"]] == ["loop_fusion", "leg_map_0", "leg_map_1"]


def test_ncu_summary_reads_each_kernels_metrics_from_the_csv():
    spec = importlib.util.spec_from_file_location("ncu_summary", BENCHMARKS / "ncu_summary.py")
    ncu = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ncu)
    head = ('"ID","Process ID","Process Name","Host Name","Kernel Name","Context","Stream","Block Size","Grid Size",'
            '"Device","CC","Section Name","Metric Name","Metric Unit","Metric Value"')
    row = lambda kid, name, section, metric, unit, value: (
        f'"{kid}","1","python","h","{name}","1","7","(128, 1, 1)","(512, 1, 1)","0","9.0","{section}","{metric}",'
        f'"{unit}","{value}"')
    sol = "GPU Speed Of Light Throughput"
    lines = ["==PROF== Connected to process 1", "program output", head,
             row(0, "leg_map_0", sol, "Duration", "us", "1,234.5"),
             row(0, "leg_map_0", sol, "Memory Throughput", "%", "12.5"),
             row(0, "leg_map_0", "Memory Workload Analysis", "Memory Throughput", "Gbyte/s", "400"),
             row(0, "leg_map_0", "Launch Statistics", "Registers Per Thread", "register/thread", "255"),
             row(1, "leg_map_1", "Occupancy", "Achieved Occupancy", "%", "11.9"),
             row(1, "leg_map_1", "Occupancy", "Waves Per SM", "", "1.9")]
    kernels = ncu.read(lines)
    assert kernels == {(0, "leg_map_0"): {"duration": ("1234.5", "us"), "mem_pct": ("12.5", "%"),
                                          "regs": ("255", "register/thread")},
                       (1, "leg_map_1"): {"occ": ("11.9", "%")}}
