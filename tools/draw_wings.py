#!/usr/bin/env python3
"""Draw the wings of ``mission`` and the imports between them, from the code itself (the import
graph import-linter checks, built by grimp): one box per wing, in the layers of
``pyproject.toml``'s contract (top to bottom), ``planner`` and ``transport`` beneath, and one
arrow per pair of wings one imports from the other, its width by the number of imports.

    python tools/draw_wings.py [--out docs/img/wings.png]

An arrow that points up would be a broken layer: the picture says so in red (the contracts fail
the build before it could be drawn so).
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def layers() -> list[str]:
    """The wings, top to bottom, as the layers contract of pyproject.toml names them."""
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    contract = next(c for c in doc["tool"]["importlinter"]["contracts"] if c["type"] == "layers")
    return [name.split(".")[-1] for name in contract["layers"]]


def wing_imports(wings: list[str]) -> Counter:
    """(importer wing, imported wing) -> how many module imports go that way."""
    import grimp

    graph = grimp.build_graph("mission", "planner", "transport", exclude_type_checking_imports=True)
    out: Counter = Counter()

    def wing(module: str) -> str | None:
        parts = module.split(".")
        if parts[0] in ("planner", "transport"):
            return parts[0]
        return parts[1] if len(parts) > 1 and parts[1] in wings else None

    for importer in graph.modules:
        a = wing(importer)
        if a is None:
            continue
        for imported in graph.find_modules_directly_imported_by(importer):
            b = wing(imported)
            if b is not None and b != a:
                out[(a, b)] += 1
    return out


def draw(wings: list[str], edges: Counter, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    rank = {w: k for k, w in enumerate(wings)}
    rank.update({"planner": len(wings), "transport": len(wings)})
    pos = {w: (0.0, -k) for w, k in rank.items() if w in wings}
    pos["planner"], pos["transport"] = (-1.6, -len(wings)), (1.6, -len(wings))
    fig, ax = plt.subplots(figsize=(9, 12))
    for (a, b), n in sorted(edges.items()):
        (x0, y0), (x1, y1) = pos[a], pos[b]
        up = rank[b] < rank[a]
        bend = 0.25 + 0.08 * ((rank[b] - rank[a]) % 5) if x0 == x1 else 0.1
        side = 1 if (rank[a] + rank[b]) % 2 else -1
        ax.add_patch(FancyArrowPatch((x0, y0 - 0.18), (x1, y1 + 0.18), connectionstyle=f"arc3,rad={side * bend}",
                                     arrowstyle="-|>", mutation_scale=10, lw=0.4 + min(n, 40) / 12,
                                     color="#c0392b" if up else "#7f8c8d", alpha=0.7))
    for w, (x, y) in pos.items():
        ax.add_patch(FancyBboxPatch((x - 0.55, y - 0.18), 1.1, 0.36, boxstyle="round,pad=0.02",
                                    fc="#dfe8f1" if w in wings else "#eeeeee", ec="#34495e"))
        ax.text(x, y, w, ha="center", va="center", fontsize=11, family="monospace")
    ax.set_xlim(-2.6, 2.6)
    ax.set_ylim(-len(wings) - 0.7, 0.7)
    ax.axis("off")
    ups = sum(1 for (a, b) in edges if rank[b] < rank[a])
    ax.set_title(f"mission's wings, top to bottom: {sum(edges.values())} imports between them, "
                 f"{ups} upward" + (" (red)" if ups else ""), fontsize=11)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "wings.png"))
    args = ap.parse_args(argv)
    wings = layers()
    edges = wing_imports(wings)
    draw(wings, edges, Path(args.out))
    for (a, b), n in sorted(edges.items(), key=lambda e: (wings.index(e[0][0]) if e[0][0] in wings else 99, e[0][1])):
        print(f"{a:>9} -> {b:<9} {n}", file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
