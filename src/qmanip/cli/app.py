"""``main``: parse, run the command, and turn every refusal into one line on stderr with exit
status 2.
"""

from __future__ import annotations

import sys

from qmanip.cli.common import EXIT_USAGE, UsageError
from qmanip.cli.parser import _COMMANDS, _command_of, build_parser
from qmanip.errors import ProblemError, StoreError


def _os_error(exc: OSError) -> str:
    """An OS error as one line that names its file (:func:`~qmanip._atomic.atomic_write` fills in the
    path being written when the error has none, as a full disk's has not)."""
    name = exc.filename
    what = exc.strerror or str(exc)
    return f"{name}: {what}" if name else what


#: The commands that load plugins (their methods and specs must be known before parsing).
PLUGIN_COMMANDS = ("learn", "methods", "reproduce", "report")


def plugin_names(argv) -> list[str]:
    """The modules named by every ``--plugins`` of ``argv`` (comma-separated lists flattened;
    nothing after ``--``)."""
    out = []
    for i, a in enumerate(argv):
        if a == "--":
            break
        value = argv[i + 1] if a == "--plugins" and i + 1 < len(argv) else \
            a.split("=", 1)[1] if a.startswith("--plugins=") else None
        if value is not None:
            out += [v for v in value.split(",") if v.strip()]
    return out


def main(argv: list[str] | None = None) -> int:
    from qmanip._defaults import own_process

    own_process()   # the command line owns its process
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _command_of(argv)
    if command in PLUGIN_COMMANDS:
        from qmanip.experiments.plugins import load

        try:
            load(plugin_names(argv))
        except ValueError as exc:
            print(f"qmanip: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
    parser = build_parser(command if command in _COMMANDS else None)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ProblemError, UsageError, StoreError) as exc:
        print(f"qmanip: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as exc:
        print(f"qmanip: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # `qmanip ... | head`: the reader left; stop quietly, as a filter does
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        print(f"qmanip: error: {_os_error(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError as exc:
        print(f"qmanip: error: out of memory: {exc or 'an allocation failed'}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("qmanip: interrupted; every finished result is kept (a 'reproduce' rerun resumes where it stopped)",
              file=sys.stderr)
        return 130
