"""Where a run's capture -> ack latency goes, per registration and per stage: the agents'
timelines (`registration_timeline` in agent_<id>.json: seq, capture, put, ack arrival) joined
with the center's (`center_stages.json`, center/stage_clock.py) by robot and seq.

    python3 -m bench.latency_stages OUT_DIR [--worst 10]

Stages [ms]: ``match`` capture -> put (the agent's matching and gate), ``link_in`` put -> the
center's intake, ``queued`` -> the writer takes the batch, ``apply`` RegisterScan, ``tiles``
the batch's tiles published, ``sync`` the WAL fsync waited for, ``ack`` the acks published,
``link_out`` -> the ack's callback in the agent. All on one host's clock. Beside them (not
stages: they overlap queued..ack) the center writer thread's own account of its batch, taken
-> acked: ``w_cpu`` on a CPU, ``w_runq`` runnable waiting for a core, ``w_blocked`` the rest
(the GIL held by another thread, the fsync, a put), when the center's kernel kept them.
A run with a planned stop (bench/fleet_stop.py) counts only what was captured before it.
Each row's ``where``: ``start`` (its first START_S of the run), ``end`` (its last END_S),
``install`` (overlapping the writer's install of a loop-closure re-render, INSTALL in the
list), ``save`` (overlapping a periodic map save) or ``mid``; the summary's ``tail_where`` counts
them among the slowest 1 %, and ``tail_largest`` which stage was the largest in each of
those (how often e.g. the WAL sync is what made a registration one of the slowest);
``after_first_end``: the rows captured after the first robot's last registration (sources
ending apart: another agent was closing meanwhile), how many are in the slowest 1 %.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

STAGES = ("match", "link_in", "queued", "apply", "tiles", "sync", "ack", "link_out")
WRITER_ACCOUNT = ("w_cpu", "w_runq", "w_blocked")  # the writer's taken -> acked, split
START_S = 1.5  # [s] the fleet's start on an empty map (every tile new)
END_S = 0.6  # [s] the run's last registrations: where other processes' closing showed


def joined_stages(out: Path) -> list[dict]:
    """One dict per registration present on both sides: robot, seq, t (capture, s since the
    first capture), total and each stage [ms]."""
    center_file = out / "center" / "center_stages.json"
    if not center_file.exists():
        return []
    from bench.fleet_stop import stop_of

    stop_at = stop_of(out)
    center = json.loads(center_file.read_text())
    at_center = {(r[0], r[1]): r for r in center.get("records", [])}
    sched = {(r[0], r[1]): s for r, s in zip(center.get("records", []),
                                              center.get("writer_sched", []), strict=False)}
    rows = []
    for path in sorted((out / "agents").glob("agent_*.json")):
        summary = json.loads(path.read_text())
        rid = summary["robot_id"]
        for seq, capture, put, ack_at in summary.get("registration_timeline", []):
            c = at_center.get((rid, seq))
            if c is None or (stop_at is not None and capture >= stop_at):
                continue
            _, _, _sent, received, taken, applied, tiles, synced, acked = c
            instants = (capture, put, received, taken, applied, tiles, synced, acked, ack_at)
            steps = [1e3 * (b - a) for a, b in zip(instants[:-1], instants[1:], strict=True)]
            row = {"robot": rid, "seq": seq, "capture": capture,
                   "total": 1e3 * (ack_at - capture), **dict(zip(STAGES, steps, strict=True))}
            on_cpu_runq = sched.get((rid, seq))
            if on_cpu_runq:
                row["w_cpu"], row["w_runq"] = on_cpu_runq
                row["w_blocked"] = 1e3 * (acked - taken) - sum(on_cpu_runq)
            rows.append(row)
    for r in rows:  # overlapped a periodic map save (copy on the writer -> files written)
        r["in_save"] = _overlaps(r, center.get("saves", []))
        r["in_install"] = _overlaps(r, center.get("installs", []))
    if rows:
        t0 = min(r["capture"] for r in rows)
        for r in rows:
            r["t"] = r.pop("capture") - t0
        t_last = max(r["t"] for r in rows)
        for r in rows:
            r["where"] = "start" if r["t"] < START_S else "end" if r["t"] > t_last - END_S \
                else "install" if r["in_install"] else "save" if r["in_save"] else "mid"
    return rows


def _overlaps(row: dict, windows) -> bool:
    """The registration (capture -> ack) overlaps one of the [start, end] windows [s]."""
    return any(a <= row["capture"] + row["total"] / 1e3 and row["capture"] <= b
               for a, b in windows)


def _pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))] if v else 0.0


def stage_summary(rows: list[dict], tail_q: float = 0.99) -> dict:
    """p50 / p99 of each stage and of the total [ms], and the stages' mean share of the
    registrations at or above the total's tail_q quantile (what the tail is made of)."""
    if not rows:
        return {}
    totals = [r["total"] for r in rows]
    cut = _pct(totals, tail_q)
    tail = [r for r in rows if r["total"] >= cut]
    later = [r["total"] for r in rows if r["seq"] > 0]
    out = {"n": len(rows), "total": {"p50": round(_pct(totals, 0.5), 2),
                                     "p99": round(_pct(totals, 0.99), 2)},
           # each robot's first registration is a start transient of the fleet (empty map:
           # every tile new), 45-190 ms in every run; one per robot in a 20 s run's ~240
           "total_after_first": {"p50": round(_pct(later, 0.5), 2),
                                 "p99": round(_pct(later, 0.99), 2)}}
    out["tail_where"] = {w: sum(1 for r in tail if r.get("where") == w)
                         for w in ("start", "mid", "install", "save", "end")}
    # captured after some robot's last registration: where, with sources ending apart, an
    # agent was already closing while this one still ran
    ends: dict[str, float] = {}
    for r in rows:
        ends[r["robot"]] = max(ends.get(r["robot"], r["t"]), r["t"])
    after = [r for r in rows if r["t"] > min(ends.values())] if "t" in rows[0] else []
    out["after_first_end"] = {"n": len(after), "of_tail": sum(1 for r in after if r in tail),
                              "max": round(max((r["total"] for r in after), default=0.0), 2),
                              "ends_s": sorted(round(v, 2) for v in ends.values())}
    largest = [max(STAGES, key=lambda s, r=r: r[s]) for r in tail]  # each tail row's
    out["tail_largest"] = {s: largest.count(s) for s in STAGES if s in largest}
    saving = [r["total"] for r in rows if r.get("in_save")]
    out["in_save"] = {"n": len(saving), "of_tail": sum(1 for r in tail if r.get("in_save")),
                      "tail_n": len(tail)}
    out["in_install"] = {"n": sum(1 for r in rows if r.get("in_install")),
                         "of_tail": sum(1 for r in tail if r.get("in_install")),
                         "tail_n": len(tail)}
    for s in STAGES + WRITER_ACCOUNT:
        vals = [r[s] for r in rows if s in r]
        if not vals:
            continue
        tail_vals = [r[s] for r in tail if s in r] or [0.0]
        out[s] = {"p50": round(_pct(vals, 0.5), 2), "p99": round(_pct(vals, 0.99), 2),
                  "tail_mean": round(sum(tail_vals) / len(tail_vals), 2)}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path, help="a bench.latency / mrmap demo out folder")
    p.add_argument("--worst", type=int, default=10, help="list this many slowest")
    args = p.parse_args(argv)
    rows = joined_stages(args.out)
    if not rows:
        print(f"bench.latency_stages: no joined records in {args.out} (needs agents/ and "
              "center/center_stages.json)", file=sys.stderr)
        return 2
    for r in sorted(rows, key=lambda r: -r["total"])[: args.worst]:
        print(f"{r['robot']} seq {r['seq']:4d} t {r['t']:6.2f} s {r['where']:5s} "
              f"total {r['total']:6.1f} | "
              + " ".join(f"{s} {r[s]:5.1f}" for s in STAGES) + (" SAVE" if r["in_save"] else "")
              + (" INSTALL" if r["in_install"] else "")
              + "".join(f" | {s} {r[s]:5.1f}" if s == "w_cpu" else f" {s} {r[s]:5.1f}"
                        for s in WRITER_ACCOUNT if s in r))
    print(json.dumps({**stage_summary(rows), "installs": install_summary(args.out)}))
    return 0


def install_summary(out: Path) -> dict:
    """The writer's installs of loop-closure re-renders (center/loop_closure.json): how many,
    their mean writer time [ms], and the late registrations the writer redrew into them
    (None where the center did not count them: before the loop thread caught jobs up)."""
    path = out / "center" / "loop_closure.json"
    if not path.exists():
        return {}
    s = json.loads(path.read_text()).get("summary", {})
    n = s.get("installs", s.get("rerenders", 0))
    return {"n": n, "writer_ms_mean": round(1e3 * s.get("install_s", 0.0) / max(1, n), 2),
            "late_on_writer": s.get("late_on_writer"), "caught_up": s.get("caught_up")}


if __name__ == "__main__":
    sys.exit(main())
