"""``python -m companion``: the same as ``mpflight companion``."""
from __future__ import annotations

from contract.entry import exit_now
from contract.threads import one_blas_thread

one_blas_thread()   # before numpy loads

import argparse  # noqa: E402

from companion import cli  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m companion", description=cli.__doc__.splitlines()[0])
    cli.add_arguments(parser)
    return cli.run(parser.parse_args(argv))


if __name__ == "__main__":
    exit_now(main())   # no interpreter teardown: everything is closed by now (contract.entry)
