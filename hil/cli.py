"""The ``hil`` command line.

Each area registers its subcommands from a module in :mod:`hil.commands` exposing
``register(subparsers)``; a subcommand sets ``func(args) -> int``. Only the module of the
command being run is imported (``hil --version`` and ``hil log info`` do not load scipy,
dask, matplotlib or cantools); :data:`COMMANDS` holds the one-line help of the others.

Rules every command follows:

- errors are one line on stderr, exit 2: usage errors, the typed exception roots of every
  package, :class:`hil.outputs.OutputError` and OS errors on files; anything else is an
  internal error (exit 1). A traceback only with ``--debug``. ``--debug`` and ``-v`` are
  accepted anywhere on the command line.
- outputs follow :mod:`hil.outputs` (refuse existing unless ``--force``, temporary file +
  rename); SIGTERM / SIGHUP stop a command like Ctrl-C (:mod:`hil.signals`), exit 143 / 129.
- a closed stdout (``hil ... | head``) ends the command quietly with exit 0.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import select
import sys
from collections.abc import Collection, Sequence
from typing import Any, NoReturn

#: command -> (module that registers it, its one-line help), in ``hil --help`` order
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("hil.commands.demo", "run the main job on built-in data"),
    "simulate": ("hil.commands.simulate",
                 "the field simulator: a world's robot to a sensor-level MCAP log"),
    "replay": ("hil.commands.replay", "EKF-SLAM over the odometry and landmark topics of a log"),
    "log": ("hil.commands.log", "inspect, print and repair MCAP logs"),
    "can": ("hil.commands.can", "decode and convert CAN logs (python-can formats, .mcap)"),
    "record": ("hil.commands.record", "record the drivers live to MCAP (simulators by default)"),
    "eval": ("hil.commands.eval", "evaluate SLAM association methods"),
    "perceive": ("hil.commands.perceive",
                 "replay a field log's raw topics to odometry, PTZ state and landmarks"),
    "export": ("hil.commands.export", "export a trajectory (TUM) from a log"),
    "ptz": ("hil.commands.ptz", "move, drive, stop, home, query or preset a PTZ head"),
    "camera": ("hil.commands.camera", "grab camera frames to MCAP"),
    "mock": ("hil.commands.mock", "run a device simulator on a pty (or UDP) until Ctrl-C"),
    "import": ("hil.commands.import_", "import a dataset recorded by others into an MCAP log"),
    "batch": ("hil.commands.batch", "run one task per log over many logs, on Dask"),
}
COMMAND_MODULES = tuple(module for module, _ in COMMANDS.values())

#: exception classes (by module and name, so that none of them has to be imported to start)
#: that are user errors: one line, exit 2
USER_ERROR_NAMES = frozenset({
    "logs.errors.LogError",
    "drivers.errors.DriverError",
    "slam.errors.SlamError",
    "hil_mocks.errors.MockError",
    "perception.errors.PerceptionError",
    "hil.config.ConfigFileError",
    "hil.outputs.OutputError",
    "hil.argtypes.UsageError",
    "hil.pipeline.tum.TumExportError",
    "hil.pipeline.stages.PipelineError",
    "builtins.OSError",
})
#: options of the top-level parser that are accepted anywhere on the command line
GLOBAL_FLAGS = {"--debug": "debug", "-v": "verbose", "--verbose": "verbose"}

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 1


class HilArgumentParser(argparse.ArgumentParser):
    """Usage errors on one line: ``hil: error: <what> (see: hil <cmd> --help)``, exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER_ERROR, f"hil: error: {message} (see: {self.prog} --help)\n")


class _VersionAction(argparse.Action):
    """``--version``, with the version looked up only when asked (it costs start-up time)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        kwargs.pop("nargs", None)
        super().__init__(option_strings, dest=argparse.SUPPRESS, nargs=0, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        import hil

        sys.stdout.write(f"hil {hil.__version__}\n")
        sys.stdout.flush()
        parser.exit(0)


def is_user_error(exc: BaseException) -> bool:
    return any(f"{c.__module__}.{c.__qualname__}" in USER_ERROR_NAMES for c in type(exc).__mro__)


def split_global_flags(argv: Sequence[str]) -> tuple[list[str], bool, int]:
    """Take ``--debug``, ``-v``/``-vv``/``--verbose`` from anywhere (before ``--``)."""
    rest: list[str] = []
    debug, verbose = False, 0
    for i, arg in enumerate(argv):
        if arg == "--":
            rest += argv[i:]
            break
        if arg == "--debug":
            debug = True
        elif arg == "--verbose":
            verbose += 1
        elif len(arg) >= 2 and arg[0] == "-" and set(arg[1:]) == {"v"}:
            verbose += len(arg) - 1
        else:
            rest.append(arg)
    return rest, debug, verbose


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line (the first non-option word), if known."""
    for arg in argv:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def build_parser(only: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The full parser; with ``only``, the commands not in it are placeholders (their modules
    are not imported: ``hil --help`` lists them from :data:`COMMANDS`)."""
    parser = HilArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop driver stack for a landmark-SLAM robot.",
        epilog="--debug and -v may be given anywhere on the command line. Every command that "
        "writes files refuses to replace one unless given --force, and writes under a "
        "temporary name that is renamed when the command succeeds.",
    )
    parser.add_argument("--version", action=_VersionAction, help="show the version and exit")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        if only is not None and name not in only:
            sub.add_parser(name, help=help_text, add_help=False)
            continue
        module = importlib.import_module(module_name)
        module.register(sub)
    return parser


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    message = text[0].strip() if text else exc.__class__.__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in message:
        message = f"{exc.filename}: {message}"
    # "x.mcap: x.mcap: empty file" (a path added by two layers) -> "x.mcap: empty file"
    head, sep, tail = message.partition(": ")
    while sep and tail.startswith(head + ": "):
        tail = tail[len(head) + 2:]
    return f"{head}{sep}{tail}"


def _stdout_closed() -> bool:
    """True when stdout is a pipe or socket whose reader has gone (``| head`` finished)."""
    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


def _silence_stdout() -> None:
    """No second BrokenPipeError when Python flushes stdout at exit."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    from hil.signals import exit_code, handle_stop_signals

    args_in = list(sys.argv[1:] if argv is None else argv)
    rest, debug, verbose = split_global_flags(args_in)
    command = _command_of(rest)
    parser = build_parser(only=[command] if command else [])
    args = parser.parse_args(rest)
    args.debug, args.verbose = debug, verbose
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USER_ERROR
    try:
        with handle_stop_signals():
            return int(args.func(args) or 0)
    except KeyboardInterrupt as exc:
        why = str(exc) or "interrupted"
        print(f"hil: {why}", file=sys.stderr)
        return exit_code(exc)
    except Exception as exc:
        if isinstance(exc, BrokenPipeError) and _stdout_closed():
            _silence_stdout()
            return 0
        if debug:
            raise
        if is_user_error(exc):
            print(f"hil: error: {_one_line(exc)}", file=sys.stderr)
            return EXIT_USER_ERROR
        print(
            f"hil: internal error: {exc.__class__.__name__}: {_one_line(exc)} "
            "(run with --debug for a traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
