"""``rpb-opt export verify FILE``: re-check a rig test package."""

from __future__ import annotations

import argparse

from rpb_opt.commands.common import add_json_arg, print_json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="rig test packages")
    es = p.add_subparsers(dest="export_command", required=True, metavar="ACTION")
    v = es.add_parser("verify", help="re-check a package: checksum, controller, C code")
    v.add_argument("file", help="package (.json or .yaml)")
    v.add_argument("--no-compile", action="store_true",
                   help="do not compile and run the stored C source (otherwise a missing C "
                   "compiler fails the check)")  # fmt: skip
    v.add_argument("--c-dir", default=None,
                   help="folder with the C files the rig builds (from `study export --c-dir`): "
                   "compiled and compared with the numpy step too")  # fmt: skip
    v.add_argument("--bogie", default=None,
                   help="the bogie config on the rig: refused unless the RPB package was built "
                   "for it")  # fmt: skip
    add_json_arg(v)
    v.set_defaults(func=cmd_verify)


def cmd_verify(args: argparse.Namespace) -> int:
    from rpb_opt.export.package import ExportError, UncertifiedError
    from rpb_opt.export.verify import verify_package

    rep = verify_package(args.file, compile_c=not args.no_compile, c_dir=args.c_dir,
                         bogie=args.bogie)  # fmt: skip
    if args.json and rep["ok"]:
        print_json(rep)
    elif rep["ok"]:
        print(f"{args.file}: ok (" + ", ".join(c["name"] for c in rep["checks"]) + ")")
        print(f"  {rep['family']} package, certified over: {rep['certified_over']}")
    if not rep["ok"]:
        failed = [c for c in rep["checks"] if not c["ok"]]
        bad = [f"{c['name']} ({c['detail']})" for c in failed]
        # an honest package whose loop is not certified stable (recomputed as stored): a
        # computed negative result (exit 1); anything else is a package that was changed
        unstable = (
            [c["name"] for c in failed] == ["certificate"]
            and failed[0]["detail"].startswith("FAILS")
            and "differs from the stored" not in failed[0]["detail"]
        )
        err = (UncertifiedError if unstable else ExportError)(
            f"{args.file} failed verification: " + "; ".join(bad)
        )
        err.result = rep  # with --json: the report and the error in one object
        raise err
    return 0
