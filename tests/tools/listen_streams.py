"""Listens with pymavlink for what one vehicle-sim publishes, as a ground station tool would.

Usage: listen_streams.py SECONDS

Binds udpin:127.0.0.1:0, prints `PORT <n>` (the vehicle is then started with
--connect udpout:127.0.0.1:<n>), and from the first message on records for SECONDS of
the vehicle's clock (time_boot_ms), at most SECONDS + 10 s of wall time. Prints one JSON
object: per message type the time_boot_ms of every message (time_usec / 1000 for GPS_RAW_INT
and DEBUG_VECT; an empty list for a message without a time, such as HEARTBEAT), how many
of each arrived, and the fields of the last GLOBAL_POSITION_INT, LOCAL_POSITION_NED of the same
and ATTITUDE of the same instant, and the last message of every type.
"""

import json
import sys
import time

from pymavlink import mavutil


def main():
    seconds = float(sys.argv[1])
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    print("PORT %d" % conn.port.getsockname()[1], flush=True)
    times = {}
    counts = {}
    last = {}
    local_at = {}
    attitude_at = {}
    pair = None
    first = None
    deadline = time.monotonic() + seconds + 10.0
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.5)
        if msg is None:
            continue
        kind = msg.get_type()
        if kind == "BAD_DATA":
            times.setdefault("BAD_DATA", []).append(0)
            continue
        if hasattr(msg, "time_boot_ms"):
            t = msg.time_boot_ms
        elif hasattr(msg, "time_usec"):
            t = msg.time_usec // 1000
        else:
            t = None
        if t is not None:
            if first is None:
                first = t
            if t > first + seconds * 1000:
                break
        times.setdefault(kind, [])
        counts[kind] = counts.get(kind, 0) + 1
        if t is not None:
            times[kind].append(t)
        last[kind] = msg.to_dict()
        if kind == "LOCAL_POSITION_NED":
            local_at[msg.time_boot_ms] = msg.to_dict()
        if kind == "ATTITUDE":
            attitude_at[msg.time_boot_ms] = msg.to_dict()
        t_gpi = getattr(msg, "time_boot_ms", None)
        if kind == "GLOBAL_POSITION_INT" and t_gpi in local_at and t_gpi in attitude_at:
            pair = (msg.to_dict(), local_at[t_gpi], attitude_at[t_gpi])
    print(json.dumps({"times": times, "counts": counts, "last": last, "pair": pair}), flush=True)


if __name__ == "__main__":
    main()
