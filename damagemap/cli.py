"""Command-line interface: a thin shell over the library (parse, load, call, write).

Every verb is a plain function of the library with the same name. Bad input raises
:class:`~damagemap.errors.InputError`; :func:`main` prints it as one line and exits with status 2.
Heavy imports happen inside the verbs so ``damagemap --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from damagemap.errors import InputError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Photos of a concrete structure -> a 3D map of its cracks, measured in millimetres.")


@app.callback()
def _root() -> None:
    """damagemap: synth, extract, demo and the other stages (see each verb's --help)."""


# ---- verbs ------------------------------------------------------------------------------------
# Each verb: parse options, call one library function, print a short summary. Add new verbs above
# the "end of verbs" line.

# ---- end of verbs -----------------------------------------------------------------------------


def main(argv: Optional[list[str]] = None) -> None:
    """Entry point of the ``damagemap`` console script."""
    try:
        app(args=argv, standalone_mode=False)
    except InputError as err:
        print(f"damagemap: error: {err}", file=sys.stderr)
        sys.exit(2)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except typer.Abort:
        print("damagemap: aborted", file=sys.stderr)
        sys.exit(130)
    except Exception as err:  # click usage errors come here in non-standalone mode
        import click

        if isinstance(err, click.ClickException):
            err.show()
            sys.exit(2)
        raise
    sys.exit(0)


if __name__ == "__main__":
    main()
