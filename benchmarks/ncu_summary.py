"""One line a kernel from Nsight Compute's CSV (``ncu --csv ...``): what bounds each Pallas kernel.

    ncu --csv --clock-control none --kernel-name regex:leg_map --section LaunchStats --section Occupancy \\
        --section SpeedOfLight python benchmarks/kernel_times.py --steps 1 ... > ncu.csv
    python benchmarks/ncu_summary.py ncu.csv

Prints, for each profiled kernel, its duration, registers a thread, theoretical and achieved
occupancy, and the compute (SM) and memory throughputs as % of the GPU's peak. A kernel whose two
throughputs are both far below 100 % at low occupancy is bound by latency (too few warps to hide
it), not by arithmetic or bandwidth.
"""

import csv
import sys

METRICS = {"Duration": "duration", "Registers Per Thread": "regs", "Theoretical Occupancy": "occ_theory",
           "Achieved Occupancy": "occ", "Compute (SM) Throughput": "sm_pct", "Memory Throughput": "mem_pct",
           "DRAM Throughput": "dram_pct", "Block Limit Registers": "blocks_by_regs"}


def read(lines) -> dict:
    """{(kernel id, kernel name): {short metric name: (value, unit)}} from ncu's CSV output lines."""
    rows = [line for line in lines if line.startswith('"')]
    kernels = {}
    for row in csv.DictReader(rows):
        name = METRICS.get(row.get("Metric Name", ""))
        if name is None or (name == "mem_pct" and row.get("Section Name") != "GPU Speed Of Light Throughput"):
            continue
        key = (int(row["ID"]), row["Kernel Name"])
        kernels.setdefault(key, {})[name] = (row["Metric Value"].replace(",", ""), row.get("Metric Unit", ""))
    return kernels


def main(path: str) -> None:
    with open(path) as f:
        kernels = read(f.read().splitlines())
    if not kernels:
        print(f"{path}: no kernel metrics (did ncu run? see its stderr)")
        return
    print(f"{path}: {len(kernels)} kernels")
    print(f"{'id':>4s} {'kernel':24s} {'duration':>14s} {'regs':>5s} {'occ. theory/achieved %':>23s} "
          f"{'SM %':>6s} {'memory %':>9s} {'DRAM %':>7s}")
    for (kid, name), m in sorted(kernels.items()):
        get = lambda k: m.get(k, ("-", ""))[0]
        duration = " ".join(m.get("duration", ("-", "")))
        print(f"{kid:4d} {name[:24]:24s} {duration:>14s} {get('regs'):>5s} "
              f"{get('occ_theory') + ' / ' + get('occ'):>23s} {get('sm_pct'):>6s} {get('mem_pct'):>9s} "
              f"{get('dram_pct'):>7s}")


if __name__ == "__main__":
    main(sys.argv[1])
