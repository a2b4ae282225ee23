#!/usr/bin/env python3
"""Where a short write's time goes in the SQLite writer, from its trace.

Run the server with the writer's trace events on (target `recal_writer`,
see `src/db/sqlite/writer.rs`), e.g. the load bench:

    LOAD_SERVER_LOG=warn,recal_writer=trace RECAL_CRITICAL_NICE=-10 \
      RECAL_CRITICAL_REALTIME=10 RECAL_BIN=target/release/recal \
      target/release/deps/load-<hash> --bench 2> trace.log

then

    scripts/writer_trace.py trace.log              # a timeline, 0.5 s a line
    scripts/writer_trace.py trace.log 48.5 56      # short writes in [48.5, 56) s

Times are seconds from the first event. For each group holding a short
write in the window it prints the percentiles (µs) of: how long the first
short write waited for the group to begin (`waited`; 0 for one that
joined a group of batches while it ran), from then to the commit (`run`), the wait from the commit to the start of the sync that
covers it (`to_sync`, a sync in flight), that sync (`sync`), and their
sum (`total`). Standard library only.
"""
import bisect
import re
import sys

FIELD = re.compile(r"(\w+)=(\S+)")
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def events(path):
    groups, syncs = [], []
    for line in open(path, errors="replace"):
        if "recal_writer" not in line:
            continue
        line = ANSI.sub("", line)
        f = dict(FIELD.findall(line))
        if "group committed" in line:
            groups.append((int(f["at_us"]), int(f["run_us"]), int(f["jobs"]),
                           f["short"] == "true", int(f["short_sent_us"])))
        elif "synced" in line:
            syncs.append((int(f["at_us"]), int(f["sync_us"])))
    return groups, syncs


def pct(values, q):
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))] if v else 0


def timeline(groups, syncs):
    rows = {}
    for at, _run, _jobs, short, _w in groups:
        r = rows.setdefault(at // 500_000, [0, 0, []])
        r[0 if short else 1] += 1
    for at, us in syncs:
        rows.setdefault(at // 500_000, [0, 0, []])[2].append(us)
    print("  from s  short groups  other groups  syncs  sync p50 us  sync max us")
    for k in sorted(rows):
        s, b, d = rows[k]
        print(f"{k / 2:8.1f}  {s:12d}  {b:12d}  {len(d):5d}  {pct(d, .5):11d}  {max(d, default=0):11d}")


def short_writes(groups, syncs, lo, hi):
    starts = [s[0] for s in syncs]
    rows = []
    for at, run, _jobs, short, sent in groups:
        if not short or not lo <= at < hi:
            continue
        end = at + run
        i = bisect.bisect_left(starts, end)
        if i == len(syncs):
            continue
        s_at, s_us = syncs[i]
        # A short write that joined the group while it ran waited for no
        # group to begin, and its run starts when it was sent.
        joined = max(at, sent)
        rows.append((joined - sent, end - joined, s_at - end, s_us, s_at + s_us - sent))
    print(f"{len(rows)} groups with short writes in [{lo / 1e6}, {hi / 1e6}) s")
    for k, name in enumerate(["waited", "run", "to_sync", "sync", "total"]):
        v = [r[k] for r in rows]
        print(f"  {name:8s} p50 {pct(v, .5):7d}  p90 {pct(v, .9):7d}  p99 {pct(v, .99):7d}  max {max(v, default=0):7d}")


def main():
    if len(sys.argv) not in (2, 4):
        sys.exit(__doc__)
    groups, syncs = events(sys.argv[1])
    if not groups:
        sys.exit("no trace events of recal_writer in " + sys.argv[1])
    if len(sys.argv) == 2:
        timeline(groups, syncs)
    else:
        lo, hi = (int(float(a) * 1e6) for a in sys.argv[2:4])
        short_writes(groups, syncs, lo, hi)


if __name__ == "__main__":
    main()
