"""The figures of ``tools/bench_replan.py``: each event's line while it runs, the summary over
the runs (medians and maxima, who got new orders, the others untouched or not, the service's
parts of each re-plan), printed."""

from __future__ import annotations

import statistics
from collections import Counter

EVENTS = ("blockage", "lost", "refused")


def brief(res: dict) -> str:
    firsts = ", ".join(f"{r} {v['s']:.2f} s" if v else f"{r} none" for r, v in res.get("first_order", {}).items())
    others = "; ".join(f"{r}: {ks or 'none'}" for r, ks in res.get("others", {}).items())
    return res.get("skipped") or res.get("failed") or f"first new orders: {firsts or 'no robot affected'}; the others' new orders: {others or 'no other robot'}"


def figures(values) -> str:
    return f"median {statistics.median(values):.2f} s, max {max(values):.2f} s (n {len(values)})" if values else "none"


def summary(results: list) -> dict:
    """Per event, over the runs: the seconds to the affected robots' first new orders, who got
    new orders, whether the others were untouched, the service's re-plan parts."""
    out = {}
    for name in EVENTS:
        done = [r for r in results if r["event"] == name and "skipped" not in r and "failed" not in r]
        if not done and not any(r["event"] == name for r in results):
            continue
        firsts = [v["s"] for r in done for v in r["first_order"].values() if v]
        missing = sum(1 for r in done for v in r["first_order"].values() if not v)
        last = [max(v["s"] for v in r["first_order"].values() if v) for r in done if any(r["first_order"].values())]
        counts = sum((Counter(ks) for r in done for ks in r["others"].values()), Counter())
        replans = [rp for r in done for rp in r["replans"]]
        stages: dict = {}
        for rp in (rp for rp in replans if "error" not in rp):  # (those that planned and sent)
            for key, v in rp["stages"].items():
                stages.setdefault(key, []).append(v)
            for key in ("turn_wait_s", "begin_s", "plan_s", "dispatch_s", "record_s", "publish_s", "total_s"):
                if key in rp:
                    stages.setdefault(key, []).append(rp[key])
        out[name] = {"runs": len(done), "skipped": [r.get("skipped") or r["failed"] for r in results if r["event"] == name and r not in done],
                     "first_order_s": firsts, "all_affected_s": last, "no_new_order": missing,
                     "got_new_orders": [r["got_new_orders"] for r in done], "affected": [r["affected"] for r in done],
                     "others_untouched": all(r["others_untouched"] for r in done) if done else None,
                     "others_not_replanned": all(r["others_not_replanned"] for r in done) if done else None,
                     "others_new_orders": dict(counts), "others_counted": sum(len(r["others"]) for r in done),
                     "replans": len(replans), "service_s": {k: statistics.median(v) for k, v in stages.items()},
                     "service_max_s": {k: max(v) for k, v in stages.items()}}
        out[name]["others_first_order_s"] = [v["s"] for r in done for v in r["others_first_order"].values() if v]
        out[name]["out_of_mission"] = [r["out_of_mission"] for r in done]
        out[name]["service_behind_states"] = [r["service_behind_states"] for r in done]
        out[name]["asks_refused"] = [a["why"] for r in done for a in r.get("asks_refused", ())]
        out[name]["dropped_s"] = [r["dropped_s"] for r in done if r.get("dropped_s") is not None]
        out[name]["replan_errors"] = [rp["error"] for rp in replans if "error" in rp]
        if name == "lost":
            out[name]["from_liveliness_loss_s"] = [v for r in done for v in r["from_liveliness_loss"].values() if v is not None]
    return out


def print_summary(site, args, runs: list, summ: dict) -> None:
    grid = site.grid
    print(f"site {site.config.site}: {grid.cols} x {grid.rows} cells at {grid.resolution:g} m, {len(site.config.inspection)} points, "
          f"{len(site.config.robots)} robots at {args.speed:g}x, lost grace {args.grace:g} s; {args.runs} runs, each a fresh patrol")
    for r in runs:
        print(f"run {r['run']}: the patrol planned and answered in {r['plan_s']:.1f} s, every robot at its first stop "
              f"{r['first_stops_s']:.1f} s later; the robots took {r.get('orders_taken', 0)} orders, did not take "
              f"{len(r.get('orders_not_taken', ()))}; refusals in their states: {len(r.get('refusals', ()))}; the service handled "
              f"{r.get('states_handled_per_s', 0):g} states/s of the {r.get('states_sent_per_s', 0):g} sent")
    for name, s in summ.items():
        print(f"\n{name}: {s['runs']} events" + (f" ({len(s['skipped'])} skipped or failed: {'; '.join(s['skipped'])})" if s["skipped"] else ""))
        print(f"  event -> first new order of each affected robot: {figures(s['first_order_s'])}"
              + (f"; {s['no_new_order']} affected robots got none" if s["no_new_order"] else ""))
        print(f"  event -> the last affected robot's new order: {figures(s['all_affected_s'])}")
        if name == "lost":
            print(f"  liveliness loss seen -> first new orders: {figures(s['from_liveliness_loss_s'])}")
        print(f"  affected (by run): {s['affected']}; got new orders: {s['got_new_orders']}; "
              f"out of the mission after it: {s['out_of_mission']}")
        if s["others_first_order_s"]:
            print(f"  event -> the first re-plan order of a robot it does not touch: {figures(s['others_first_order_s'])}")
        counts = ", ".join(f"{n} {k}" for k, n in sorted(s["others_new_orders"].items())) or "none"
        print(f"  others untouched (no new orderUpdateId): {'yes' if s['others_untouched'] else 'no'} "
              f"({s['others_counted']} other robots over the runs; their new orders: {counts}); "
              f"not re-planned: {'yes' if s['others_not_replanned'] else 'no'}")
        if s["dropped_s"]:
            print(f"  event -> the robot dropped (its order cleared; its points to the others): {figures(s['dropped_s'])}")
        if s["replan_errors"]:
            print(f"  re-plans that failed: {len(s['replan_errors'])}, the first: {s['replan_errors'][0]}")
        if s["asks_refused"]:
            print(f"  the operator's update refused by the service {len(s['asks_refused'])} times first: {s['asks_refused'][0]}")
        print(f"  states the service had not handled yet, per robot, at each event: {s['service_behind_states']}")
        parts = ", ".join(f"{k.removesuffix('_s')} {v:.2f}" for k, v in s["service_s"].items())
        print(f"  the service's re-plans ({s['replans']}, {len(s['replan_errors'])} failed), median s of those that sent: {parts or 'none'}")
