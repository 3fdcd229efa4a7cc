"""Command line: `vidrecon <command> ...`. Each command lives in its stage module, which exposes
`register(subparsers)`; add a module to COMMANDS to add a command."""
from __future__ import annotations

import argparse
import importlib
import sys

from vidrecon import __version__
from vidrecon.errors import VidreconError

COMMANDS = [
    "vidrecon.calibrate",
    "vidrecon.track",
    "vidrecon.motion",
    "vidrecon.speed",
    "vidrecon.log",
    "vidrecon.report",
    "vidrecon.diagnose",
    "vidrecon.pipeline",
    "vidrecon.lens",
    "vidrecon.picker.cli",
    "vidrecon.throw.cli",
    "vidrecon.sweep",
    "vidrecon.simulate.cli",
]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vidrecon", description="Video reconstruction of vehicle-pedestrian collisions.")
    p.add_argument("--version", action="version", version=f"vidrecon {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return p


def add_case_args(sp, out_required=True):
    """The arguments every stage command takes: CASE, --out DIR, --config TOML."""
    sp.add_argument("case", help="case.json")
    sp.add_argument("--out", required=out_required, help="output folder")
    sp.add_argument("--config", help="TOML file with per-stage tables ([track], [motion], ...) overriding defaults")


def stage_command(sub, name: str, help: str, main, describe, settings_from_args=None):
    """Add the subcommand of a stage: `vidrecon NAME CASE --out DIR [--config TOML]` loads the
    case, merges the stage config, calls `main(conf, case, out)` and prints `describe(path, args)`.
    `settings_from_args(args) -> dict`: stage settings given as command-line options (win last)."""
    sp = sub.add_parser(name, help=help)
    add_case_args(sp)

    def run(args):
        from vidrecon.case import load_case
        from vidrecon.config import stage_config

        case = load_case(args.case)
        override = load_override(args)
        if settings_from_args:
            override = {**override, name: {**override.get(name, {}), **settings_from_args(args)}}
        path = main(stage_config(name, case.config, override), args.case, args.out)
        print(describe(path, args))
        return 0

    sp.set_defaults(func=run)
    return sp


def load_override(args) -> dict:
    from vidrecon.config import load_toml

    return load_toml(args.config) if getattr(args, "config", None) else {}


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except VidreconError as e:
        print(f"vidrecon: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vidrecon: interrupted; outputs already written are complete, nothing half-written was kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
