#!/usr/bin/env python3
"""Reads a .tlog with pymavlink, the way MAVProxy and log tools do, and prints one JSON object:
the number of messages, the count per type, whether timestamps never decrease, and how many
frames pymavlink could not parse."""
import json
import sys

from pymavlink import mavutil


def main(path):
    conn = mavutil.mavlink_connection(path, robust_parsing=True)
    counts, bad, last, monotonic, first, n = {}, 0, None, True, None, 0
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        kind = msg.get_type()
        if kind == "BAD_DATA":
            bad += 1
            continue
        counts[kind] = counts.get(kind, 0) + 1
        ts = getattr(msg, "_timestamp", None)
        if ts is not None:
            if last is not None and ts < last:
                monotonic = False
            if first is None:
                first = ts
            last = ts
        n += 1
    print(json.dumps({"messages": n, "types": counts, "monotonic": monotonic, "bad": bad,
                      "first": first, "last": last}))


if __name__ == "__main__":
    main(sys.argv[1])
