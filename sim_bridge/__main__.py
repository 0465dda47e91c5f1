"""``python -m sim_bridge``: the same as ``mpflight sim`` (see :mod:`sim_bridge.cli`)."""
from __future__ import annotations

from contract.entry import exit_now
from contract.threads import one_blas_thread

one_blas_thread()   # before numpy loads

import argparse  # noqa: E402

from sim_bridge import cli  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge", description=cli.__doc__.splitlines()[0])
    cli.add_arguments(parser)
    return cli.run(parser.parse_args(argv))


if __name__ == "__main__":
    exit_now(main())   # no interpreter teardown: everything is closed by now (contract.entry)
