#!/usr/bin/env python3
"""How long ``patrol --help`` and ``patrol schedule --help`` take from a warm cache, beside a bare
``python -c pass`` (the interpreter's own start), alternating run by run; with ``--refusals``,
how long ``patrol plan`` takes to refuse a bad site file (a zone of 100 000 points, a 50 MB
file, a one-key typo), the same way.

    python tools/bench_cli.py [--runs 15] [--refusals]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path
import statistics
import subprocess
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--refusals", action="store_true", help="time refusing bad site files instead")
    args = ap.parse_args(argv)
    patrol = shutil.which("patrol") or str(Path(sys.executable).with_name("patrol"))
    with tempfile.TemporaryDirectory() as tmp:
        if args.refusals:
            commands = {"python -c pass": ([sys.executable, "-c", "pass"], 0)}
            for name, site in bad_sites(Path(tmp)).items():
                commands[f"patrol plan ({name})"] = ([patrol, "plan", str(site), "--out", str(Path(tmp) / "out")], 2)
        else:
            commands = {"python -c pass": ([sys.executable, "-c", "pass"], 0), "patrol --help": ([patrol, "--help"], 0),
                        "patrol schedule --help": ([patrol, "schedule", "--help"], 0)}
        times = {name: [] for name in commands}
        for _ in range(args.runs + 1):  # (the first round warms the caches)
            for name, (cmd, code) in commands.items():
                t0 = time.perf_counter()
                done = subprocess.run(cmd, capture_output=True)
                if done.returncode != code:
                    raise SystemExit(f"{name}: exit {done.returncode}, expected {code}: {done.stderr.decode()[-500:]}")
                times[name].append(time.perf_counter() - t0)
        times = {name: ts[1:] for name, ts in times.items()}
    print(f"| command | median s | min s | ratio to python -c pass |  ({args.runs} runs each, {time.strftime('%Y-%m-%d')})")
    print("|---|---|---|---|")
    base = statistics.median(times["python -c pass"])
    for name, ts in times.items():
        print(f"| `{name}` | {statistics.median(ts):.3f} | {min(ts):.3f} | {statistics.median(ts) / base:.1f} |")
    return 0


def bad_sites(tmp: Path) -> dict[str, Path]:
    """Copies of the demo site, each bad in one way."""
    import yaml

    demo = Path(__file__).resolve().parent.parent / "configs" / "sites" / "demo"
    out = {}
    for name in ("zone of 100 000 points", "50 MB file", "one-key typo"):
        d = tmp / name.replace(" ", "-")
        shutil.copytree(demo, d)
        site = d / "site.yaml"
        text = site.read_text()
        if name.startswith("zone"):
            doc = yaml.safe_load(text)
            doc["zones"] = [{"id": "huge", "kind": "keepout", "polygon": [[i * 1e-4, i % 3] for i in range(100_000)]}]
            text = yaml.safe_dump(doc)
        elif name.startswith("50 MB"):
            text += "# " + "x" * 50_000_000 + "\n"
        else:
            text = text.replace("planner:", "planer:")
        site.write_text(text)
        out[name] = site
    return out


if __name__ == "__main__":
    sys.exit(main())
