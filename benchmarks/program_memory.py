"""The Monte Carlo's compiled programs' memory on this CPU, as XLA assigns it, for the command on its defaults.

    python benchmarks/program_memory.py --robot PATH          # 1 024 arms, 2 s, float32 (the laptop.py command)
    python benchmarks/program_memory.py --legs 256 --duration 1
    PYTHONPATH=COPY python benchmarks/program_memory.py ...   # the code of a copy (a before/after pair)

Runs ``python -m jaxleg montecarlo --legs N --duration D --dtype float32 [--robot PATH]`` in this process (one
device per core, as the command splits), then reads each program it compiled (``memory_analysis``): the bytes of
its arguments, outputs and temporaries on each device. A program whose temporaries are large is paying to touch
that memory on every run. Prints them with the device, versions and dtype and the folder jaxleg came from;
writes OUT/program_memory.json.
"""

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--legs", type=int, default=1024)
    parser.add_argument("--duration", type=float, default=2.0, help="simulated s per leg")
    parser.add_argument("--robot", type=Path, default=None, metavar="PATH", help="a robot's MJCF or URDF file")
    parser.add_argument("--out", type=Path, default=Path("runs/program_memory"))
    args = parser.parse_args(argv)
    import jaxleg
    from jaxleg.cli import main as cli
    from jaxleg.montecarlo import _programs
    command = ["montecarlo", "--legs", str(args.legs), "--duration", str(args.duration), "--dtype", "float32"]
    command += ["--robot", str(args.robot)] if args.robot else []
    with tempfile.TemporaryDirectory() as folder:
        cli(command + ["--out", str(Path(folder) / "run")])
    from _common import banner  # after the command: it chose the CPU devices
    programs = []
    for slot, executable in _programs._COMPILED.items():
        memory = executable.memory_analysis()
        name = " ".join(map(str, slot[1])) if isinstance(slot[1], tuple) else str(slot[1])
        programs.append(dict(name=name, argument_bytes=memory.argument_size_in_bytes,
                             output_bytes=memory.output_size_in_bytes, temp_bytes=memory.temp_size_in_bytes))
    result = dict(banner=banner("float32"), command=" ".join(command), jaxleg_path=str(Path(jaxleg.__file__).parent),
                  programs=programs)
    print(result["banner"])
    print(f"python -m jaxleg {result['command']}  (jaxleg from {result['jaxleg_path']})")
    for p in programs:
        print(f"  {p['name']:12s} a device: arguments {p['argument_bytes'] / 2**20:8.2f} MiB, outputs "
              f"{p['output_bytes'] / 2**20:8.2f} MiB, temporaries {p['temp_bytes'] / 2**20:8.2f} MiB")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "program_memory.json").write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
