#!/usr/bin/env python3
"""The house's size rules (issues 15 and 35): no module over 600 lines, no class over 250, no
function over 80 outside the compiled search kernel. Prints each offender and exits 1 if there
is one (``make test`` runs it).

    python tools/check_sizes.py [--module-max 600] [--class-max 250] [--function-max 80] [PATH ...]
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

KERNEL = {("planner/search.py", "_astar")}  # compiled by numba: one function on purpose


def offenders(paths, class_max: int, function_max: int, module_max: int = 600) -> list[str]:
    out = []
    for path in paths:
        rel = path.as_posix()
        text = path.read_text()
        lines = text.count("\n")
        if lines > module_max:
            out.append(f"{rel}: module has {lines} lines (> {module_max})")
        tree = ast.parse(text, filename=rel)
        for node in ast.walk(tree):
            n = node.end_lineno - node.lineno + 1 if hasattr(node, "end_lineno") else 0
            if isinstance(node, ast.ClassDef) and n > class_max:
                out.append(f"{rel}:{node.lineno}: class {node.name} has {n} lines (> {class_max})")
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and n > function_max and (rel, node.name) not in KERNEL:
                out.append(f"{rel}:{node.lineno}: function {node.name} has {n} lines (> {function_max})")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--module-max", type=int, default=600)
    ap.add_argument("--class-max", type=int, default=250)
    ap.add_argument("--function-max", type=int, default=80)
    ap.add_argument("paths", nargs="*", default=["mission", "planner", "transport", "tools"])
    args = ap.parse_args(argv)
    files = sorted(f for p in args.paths for f in (Path(p).rglob("*.py") if Path(p).is_dir() else [Path(p)]))
    found = offenders(files, args.class_max, args.function_max, args.module_max)
    for line in found:
        print(line)
    print(f"{len(files)} files: {len(found)} over the limits", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
