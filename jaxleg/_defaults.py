"""Defaults the command line needs before JAX is imported (this module imports nothing heavy)."""

from __future__ import annotations

CONTROL_DT = 0.01  # s, LoopConfig's default zero-order-hold period (100 Hz)
PALLAS_BLOCK = 128  # legs per Pallas program
CPU_BLOCK, GPU_CHUNK = 512, 65536  # the Monte Carlo's default legs per CPU device per chunk, legs per GPU chunk


def auto_chunk(legs: int, platform: str, devices: int) -> int:
    """The Monte Carlo's default legs per chunk: on a CPU, up to CPU_BLOCK legs for each of its devices (one
    per core, all busy); elsewhere a GPU's fill of whole Pallas blocks, up to GPU_CHUNK."""
    if platform == "cpu":
        return min(legs, CPU_BLOCK * devices)
    return min(GPU_CHUNK, -(-legs // PALLAS_BLOCK) * PALLAS_BLOCK)
