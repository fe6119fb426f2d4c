"""rpb-opt command line: a thin layer over the library (``rpb_opt``).

Every command accepts ``--json`` and prints one JSON object. Errors print one line on stderr
(with ``--json`` also a JSON object ``{"error": ..., "exit_code": ...}`` on stdout). Exit
codes: 0 success, 1 a computed negative result (an infeasible synthesis, an unstable loop
where stability was required), 2 bad input, 3 an interrupted or failed run that can be
resumed (``rpb-opt study resume``).
"""

from __future__ import annotations

import argparse
import json
import sys

from rpb_opt.commands import COMMAND_MODULES, load_command_module
from rpb_opt.errors import NumericError, ResumableError, RpbError

#: Failures of the numerics for a parameter set, reported as one line naming the inputs.
NUMERIC_ERRORS: tuple[type[BaseException], ...] = (
    ArithmeticError,  # OverflowError, ZeroDivisionError, FloatingPointError
    MemoryError,
)


_JSON_REQUESTED = [False]  # whether the command line being parsed asks for --json


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit 2), as JSON too when ``--json`` is given."""

    def error(self, message: str):  # type: ignore[override]
        report(f"{self.prog}: {message}", 2, json_out=_JSON_REQUESTED[0])
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rpb-opt",
        description="Suspension parameter search for DSS-controlled railway hybrid tests.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        load_command_module(name).register(sub)
    return parser


def report(message: str, code: int, json_out: bool = False, result: dict | None = None) -> int:
    """Print an error: one line on stderr; with ``json_out`` also a JSON object on stdout
    (``result``, what the command computed before it failed, with ``error`` and
    ``exit_code`` added)."""
    line = " ".join(str(message).split())
    if not line.startswith("rpb-opt"):
        line = f"rpb-opt: {line}"
    print(line, file=sys.stderr)
    if json_out:
        from rpb_opt.serialise import to_jsonable

        obj = {**to_jsonable(result or {}), "error": line, "exit_code": code}
        print(json.dumps(obj, indent=2 if result else None))
    return code


def _is_numeric(exc: BaseException) -> bool:
    import numpy as np

    if isinstance(exc, (*NUMERIC_ERRORS, np.linalg.LinAlgError)):
        return True
    mod = type(exc).__module__ or ""
    if mod.startswith(("scipy", "cvxpy", "casadi")):
        return True
    msg = str(exc).lower()
    if isinstance(exc, RuntimeError):  # brentq, CasADi evaluation, ODE solvers
        return True
    if isinstance(exc, ValueError):  # non-finite matrices reaching scipy/numpy
        return any(w in msg for w in ("inf", "nan", "finite", "singular", "converge"))
    return False


def _resumable(args: argparse.Namespace) -> str | None:
    if getattr(args, "command", None) != "study":
        return None
    if getattr(args, "study_command", None) not in ("run", "resume"):
        return None
    return getattr(args, "study", None) or getattr(args, "store_path", None) or "STORE"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    _JSON_REQUESTED[0] = "--json" in (sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error, already reported in one line
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    return run(args)


def run(args: argparse.Namespace) -> int:
    """Run a parsed command: errors become one line (and a JSON object with ``--json``) and
    an exit code; numeric failures of the library are reported with the inputs."""
    json_out = bool(getattr(args, "json", False))
    try:
        return int(args.func(args) or 0)
    except RpbError as exc:
        return report(str(exc), getattr(exc, "exit_code", 2), json_out, exc.result)
    except KeyboardInterrupt:
        store = _resumable(args)
        if store is not None:
            return report(
                f"interrupted; the trials finished so far are stored: continue with "
                f"`rpb-opt study resume {store}`",
                ResumableError.exit_code,
                json_out,
            )
        return report("interrupted", 130, json_out)
    except Exception as exc:
        if not _is_numeric(exc):
            raise
        from rpb_opt.commands.common import inputs_of

        err = NumericError(
            f"numeric failure for {inputs_of(args)}: {type(exc).__name__}: "
            f"{str(exc).strip() or 'no detail'} (a parameter far outside its plausible range?)"
        )
        return report(str(err), err.exit_code, json_out)


if __name__ == "__main__":
    sys.exit(main())
