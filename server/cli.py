"""The ``cm4rasse`` command line: one entry point, one subcommand per job.

Subcommands are thin: they parse arguments and call the package that owns the work, so a run
started here and one started from the dashboard are the same code.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from workcell.errors import Cm4rasseError
from workcell.task_geometry import TaskKind


def default_home() -> Path:
    return Path(os.environ.get("CM4RASSE_HOME", "./cm4rasse-home"))


def _snapshot(args: argparse.Namespace) -> int:
    from workcell.snapshot import write_snapshots

    tasks = [TaskKind(args.task)] if args.task != "all" else list(TaskKind)
    paths = [str(p) for t in tasks for p in write_snapshots(Path(args.out), t)]
    if args.json:
        print(json.dumps({"written": paths}))
    else:
        print("\n".join(paths))
    return 0


def _serve(args: argparse.Namespace) -> int:
    from server.live_view import serve

    if args.host not in ("127.0.0.1", "localhost", "::1") and not args.token:
        print(f"refusing to bind {args.host} without --token", file=sys.stderr)
        return 2
    serve(host=args.host, port=args.port, task=TaskKind(args.task), speed=args.speed)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cm4rasse", description=__doc__.splitlines()[0])
    p.add_argument("--home", type=Path, default=default_home(), help="workspace directory")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("snapshot", help="PNG images from both cameras at home and bottleneck")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--task", choices=[*map(str, TaskKind), "all"], default="all")
    s.add_argument("--json", action="store_true", help="print the written paths as JSON")
    s.set_defaults(func=_snapshot)

    s = sub.add_parser("serve", help="live 3D view of the simulated workcell (viser)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8080)
    s.add_argument("--token", default=None, help="required to bind a non-loopback address")
    s.add_argument("--task", choices=list(map(str, TaskKind)), default=str(TaskKind.PEG))
    s.add_argument("--speed", type=float, default=1.0, help="simulation speed (× real time)")
    s.set_defaults(func=_serve)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except Cm4rasseError as e:
        print(f"cm4rasse {args.command}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
