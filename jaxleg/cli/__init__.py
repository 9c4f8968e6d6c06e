"""Command line: ``python -m jaxleg {simulate,montecarlo,tune} ...``.

Modules: ``_options`` (the parser), ``_runtime`` (JAX, processes, the output folder), ``_build`` (what a
command builds from its options), one module per command.
"""

from __future__ import annotations

import errno
from pathlib import Path

from jaxleg.cli._montecarlo import montecarlo
from jaxleg.cli._options import COMMANDS, fail, parser
from jaxleg.cli._simulate import simulate
from jaxleg.cli._tune import tune

__all__ = ["COMMANDS", "main", "montecarlo", "parser", "simulate", "tune"]

WRITE_FAILURES = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EISDIR, errno.EROFS, errno.EACCES)


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        {"simulate": simulate, "montecarlo": montecarlo, "tune": tune}[args.command](args)
    except OSError as error:  # a full disk, a file-size limit, an output file replaced by a folder
        target = error.filename2 or error.filename  # write_atomic names the file a failed write was for
        inside = target is not None and args.out.resolve() in Path(target).resolve().parents
        if error.errno not in WRITE_FAILURES or not inside:
            raise
        fail(args.command, "--out", f"cannot write {target} ({error.strerror}); every file written before is whole "
              "(each is written to a temporary file, then renamed): free the space or mend the path and run the "
              "same command again")
    return 0

