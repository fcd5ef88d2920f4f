"""The formation error of a run, computed from its telemetry.tlog alone with pymavlink, apart
from the ground station's own metrics (station::metrics): every follower's position from its
LOCAL_POSITION_NED (the hand point, x north, y east, as the vehicle sends it), the leader's
from its GLOBAL_POSITION_INT mapped about the scenario's home, the offsets from the scenario
file.

Times: each vehicle's time_boot_ms is put on the tlog's clock (the ground station's arrival
stamps) by the smallest arrival - time_boot_ms over its messages, i.e. the sample that
travelled fastest; this undoes a sender's timing jitter and a clock that started elsewhere
(a link with a constant uplink delay would shift the vehicle by that delay: the runs this is
for have none). The leader's position at a follower's sample time is interpolated linearly
between its samples (never across a gap of more than 0.5 s). The scenario's t = 0 is the
first setpoint the ground station sent to a follower.

Usage: formation_from_tlog.py TLOG SCENARIO.toml [--from S] [--to S] [--gcs-id 255]

Prints one JSON object: per follower the RMS, max and number of samples of
|p_i - p_o - L_i| over from <= t <= to (scenario time), the pooled RMS, and what it used
(the leader's sample count and rate, the ages of its samples at arrival after the clock
mapping, the window), and what the ground station addressed to the leader (`to_leader`: count
by message, COMMAND_LONG by command number).
"""

import argparse
import bisect
import json
import math
import sys
import tomllib

from pymavlink import mavutil

A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
SITL_HOME = [-35.363261, 149.165230, 584.0]
SETPOINT_TYPES = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT")


def to_local(home, lat, lon):
    """Metres north, east of home of a latitude, longitude [deg] (WGS84, local radii of
    curvature at the home)."""
    lat0 = math.radians(home[0])
    s = math.sin(lat0)
    w = math.sqrt(1.0 - E2 * s * s)
    m = A * (1.0 - E2) / (w * w * w) + home[2]
    n = A / w + home[2]
    return math.radians(lat - home[0]) * m, math.radians(lon - home[1]) * n * math.cos(lat0)


def schedule(entries):
    """[(at, (x, y))] sorted, refusing what this script does not model."""
    out = []
    for e in entries:
        if e.get("transition", 0.0) not in (0, 0.0):
            sys.exit("formation entries with a transition are not supported here")
        out.append((float(e["at"]), (float(e["offset"][0]), float(e["offset"][1]))))
    out.sort()
    return out


def offset_at(sched, t):
    cur = sched[0][1]
    for at, off in sched:
        if t >= at:
            cur = off
    return cur


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tlog")
    ap.add_argument("scenario")
    ap.add_argument("--from", dest="t_from", type=float, default=0.0)
    ap.add_argument("--to", dest="t_to", type=float, default=math.inf)
    ap.add_argument("--gcs-id", type=int, default=255)
    a = ap.parse_args()

    with open(a.scenario, "rb") as f:
        sc = tomllib.load(f)
    if "fleet" in sc:
        sys.exit("generated fleets are not supported here")
    home = list(sc.get("home", SITL_HOME))
    if len(home) == 2:
        home.append(0.0)
    leader_id = int(sc.get("leader", {}).get("system_id", 1))
    scheds = {int(fl["system_id"]): schedule(fl["formation"]) for fl in sc["followers"]}

    conn = mavutil.mavlink_connection(a.tlog, robust_parsing=True, dialect="common")
    leader = []  # (arrival, time_boot_s, north, east)
    followers = {i: [] for i in scheds}  # (arrival, time_boot_s, x, y)
    first_setpoint = None
    to_leader = {}  # what the ground station addressed to the leader, by message
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        kind = msg.get_type()
        if kind == "BAD_DATA":
            continue
        arrival = msg._timestamp
        src = msg.get_srcSystem()
        if src == a.gcs_id:
            if getattr(msg, "target_system", None) == leader_id:
                name = kind
                if kind == "COMMAND_LONG":
                    name = "COMMAND_LONG:%d" % msg.command
                to_leader[name] = to_leader.get(name, 0) + 1
            if (
                kind in SETPOINT_TYPES
                and msg.target_system in scheds
                and first_setpoint is None
            ):
                first_setpoint = arrival
            continue
        if src == leader_id and kind == "GLOBAL_POSITION_INT":
            n, e = to_local(home, msg.lat * 1e-7, msg.lon * 1e-7)
            leader.append((arrival, msg.time_boot_ms * 1e-3, n, e))
        elif src in followers and kind == "LOCAL_POSITION_NED":
            followers[src].append((arrival, msg.time_boot_ms * 1e-3, msg.x, msg.y))
    if first_setpoint is None:
        sys.exit("no setpoint to a follower in the tlog")
    if len(leader) < 2:
        sys.exit("fewer than 2 GLOBAL_POSITION_INT of the leader in the tlog")

    def on_tlog_clock(samples):
        if not samples:
            return [], []
        off = min(s[0] - s[1] for s in samples)
        ages = sorted(s[0] - (s[1] + off) for s in samples)
        # One sample per instant (a duplicate would weigh twice), in time order.
        seen, out = set(), []
        for s in samples:
            if s[1] not in seen:
                seen.add(s[1])
                out.append((s[1] + off - first_setpoint, s[2], s[3]))
        out.sort()
        return out, ages

    lead, lead_ages = on_tlog_clock(leader)
    lead_t = [s[0] for s in lead]
    result = {"followers": {}}
    pooled, pooled_n = 0.0, 0
    for fid, samples in followers.items():
        pts, _ = on_tlog_clock(samples)
        sq, n, worst, uncovered = 0.0, 0, 0.0, 0
        for t, x, y in pts:
            if t < a.t_from or t > a.t_to:
                continue
            j = bisect.bisect_right(lead_t, t)
            if j == 0 or j == len(lead_t) or lead_t[j] - lead_t[j - 1] > 0.5:
                uncovered += 1
                continue
            (t0, n0, e0), (t1, n1, e1) = lead[j - 1], lead[j]
            u = (t - t0) / (t1 - t0)
            ln, le = n0 + u * (n1 - n0), e0 + u * (e1 - e0)
            ox, oy = offset_at(scheds[fid], t)
            err = math.hypot(x - ln - ox, y - le - oy)
            sq += err * err
            n += 1
            worst = max(worst, err)
        result["followers"][str(fid)] = {
            "rms": math.sqrt(sq / n) if n else None,
            "max": worst,
            "samples": n,
            "uncovered": uncovered,
        }
        pooled += sq
        pooled_n += n
    in_window = [t for t in lead_t if a.t_from <= t <= a.t_to]
    span = (in_window[-1] - in_window[0]) if len(in_window) > 1 else 0.0
    result["pooled_rms"] = math.sqrt(pooled / pooled_n) if pooled_n else None
    result["leader"] = {
        "samples": len(in_window),
        "rate_hz": (len(in_window) - 1) / span if span > 0 else None,
        "age_at_arrival_ms_p50": 1e3 * lead_ages[len(lead_ages) // 2],
        "age_at_arrival_ms_max": 1e3 * lead_ages[-1],
    }
    end = max(s[0] for s in lead)
    result["window"] = [a.t_from, min(a.t_to, end)]
    result["to_leader"] = to_leader
    print(json.dumps(result))


if __name__ == "__main__":
    main()
