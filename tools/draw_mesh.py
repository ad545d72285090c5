#!/usr/bin/env python3
"""The picture of docs/deployment.md: sites meshed with a control room (docs/img/mesh.png).

    python tools/draw_mesh.py [--out docs/img/mesh.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "mesh.png"))
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyBboxPatch

    fig, ax = plt.subplots(figsize=(11, 6.2), dpi=110)
    ax.set_xlim(0, 11)
    ax.set_ylim(0, 6.2)
    ax.axis("off")

    def box(x, y, w, h, text, colour, size=9, weight="normal"):
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.05", fc=colour, ec="#333", lw=1))
        ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=size, weight=weight)

    # the control room
    box(3.6, 4.6, 3.8, 1.3, "", "#eef3fb")
    ax.text(5.5, 5.72, "control room", ha="center", fontsize=11, weight="bold")
    box(3.8, 4.75, 1.6, 0.75, "router\ncontrol-room", "#cfe0f7")
    box(5.6, 4.75, 1.6, 0.75, "patrol fleet\n(viewer / controller)", "#ffffff", 8)
    for k, (x0, name) in enumerate(((0.3, "site-a"), (5.8, "site-b"))):
        box(x0, 0.3, 4.9, 3.0, "", "#f3f8ee")
        ax.text(x0 + 2.45, 3.05, f"{name} (namespace {name})", ha="center", fontsize=11, weight="bold")
        box(x0 + 1.65, 1.95, 1.6, 0.75, f"router\nrouter@{name}", "#d8ecc8")
        box(x0 + 0.15, 0.5, 1.5, 0.75, f"patrol serve\nmission-service@{name}", "#ffffff", 7)
        box(x0 + 1.75, 0.5, 1.4, 0.75, f"dog-1\ndog-1@{name}", "#ffffff", 8)
        box(x0 + 3.25, 0.5, 1.5, 0.75, f"dog-2 (MQTT)\nvia mqtt-bridge@{name}", "#ffffff", 7)
        for bx in (x0 + 0.9, x0 + 2.45, x0 + 4.0):
            ax.annotate("", xy=(x0 + 2.45, 1.95), xytext=(bx, 1.25), arrowprops=dict(arrowstyle="-", color="#555"))
        ax.annotate("", xy=(4.6, 4.75), xytext=(x0 + 2.45, 2.7),
                    arrowprops=dict(arrowstyle="<->", color="#1f5fa8", lw=2, linestyle="--" if k else "-"))
        ax.text((4.6 + x0 + 2.45) / 2 + (0.15 if k else -0.15), 3.75, f"WAN: TLS, mutual\nonly {name}/patrol/{name}/**" + ("\n(dashed: cut, the site goes on alone)" if k else ""),
                ha="right" if not k else "left", fontsize=8, color="#1f5fa8")
    ax.text(5.5, 0.05, "robot traffic (site/patrol/uagv/...) stays at its site; the control room asks each site's service: "
            "fleet, history, alarms, control", ha="center", fontsize=8, color="#444")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, bbox_inches="tight")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
