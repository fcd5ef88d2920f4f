"""A leader that is not ours: a pymavlink process posing as a rover on its own autopilot.

It drives a circle and publishes only what a stock ArduPilot Rover publishes for its position:
HEARTBEAT (1 Hz: MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA, armed, custom mode
AUTO), GLOBAL_POSITION_INT (lat/lon about --home, vx/vy, hdg) and ATTITUDE, both at
--rate Hz with one time_boot_ms from its own clock. No LOCAL_POSITION_NED, no DEBUG_VECT,
nothing of ours.

Timing: sample k is taken at its nominal tick k / rate of the leader's clock (its state and
its time_boot_ms are that instant's) and leaves a uniformly random 0..--jitter seconds later
(seeded), as a busy autopilot's scheduler or a radio's queue would send it, never ahead of
the sample before it. The clock counts
from a boot --boot-age seconds before the process started, so it never matches the ground
station's.

The circle is the ground station's `kind = "circle"` reference: p(t) = c + (R sin(w t),
-R cos(w t)) in metres north, east of the home, w = speed / R, default centre (0, R), so
it starts at the home heading north (t = 0 is the process's start plus --start-after).
Before that it stands at the start.

Stream requests (COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM) are
counted; with --streams honour the interval ones are answered with COMMAND_ACK ACCEPTED and
applied to GLOBAL_POSITION_INT / ATTITUDE, otherwise (ignore, the default) they get no answer
and the rate stays --rate, as on a vehicle whose stream rates are set by its own parameters.

Usage: foreign_leader.py --connect udpout:127.0.0.1:PORT [--system-id 1] [--home LAT,LON,ALT]
       [--radius 1.5] [--speed 0.3] [--centre X,Y] [--rate 10] [--jitter 0.05] [--seed 1]
       [--duration 120] [--start-after 0] [--boot-age 57.3] [--streams ignore|honour]

Prints `READY endpoint=...` once its socket is open (with udpin:HOST:0 the port it bound), and
on SIGTERM, SIGINT or after --duration one line `STATS {json}` (messages sent, requests
received, the largest send lateness and sample age at sending), then exits 0.
"""

import argparse
import json
import math
import os
import random
import select
import signal
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

# WGS84.
A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)

# ArduPilot Rover's mode number of AUTO (Rover/mode.h, enum Number).
ROVER_AUTO = 10
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_GLOBAL_POSITION_INT = 33
MSG_ATTITUDE = 30


def to_geodetic(home, north, east):
    """Latitude, longitude [deg] of a point north, east [m] of home on its altitude (WGS84,
    local radii of curvature: exact to well under a millimetre within kilometres)."""
    lat0 = math.radians(home[0])
    s = math.sin(lat0)
    w = math.sqrt(1.0 - E2 * s * s)
    m = A * (1.0 - E2) / (w * w * w) + home[2]
    n = A / w + home[2]
    lat = home[0] + math.degrees(north / m)
    lon = home[1] + math.degrees(east / (n * math.cos(lat0)))
    return lat, lon


class Circle:
    def __init__(self, radius, speed, centre):
        self.r = radius
        self.w = speed / radius
        self.c = centre if centre is not None else (0.0, radius)

    def at(self, t):
        """(north, east, v_north, v_east, heading, yaw rate) at time t >= 0 of the drive."""
        if t <= 0.0:
            heading = 0.0 if self.w >= 0 else math.pi
            return self.c[0], self.c[1] - self.r, 0.0, 0.0, heading, 0.0
        s, c = math.sin(self.w * t), math.cos(self.w * t)
        vn, ve = self.r * self.w * c, self.r * self.w * s
        return (
            self.c[0] + self.r * s,
            self.c[1] - self.r * c,
            vn,
            ve,
            math.atan2(ve, vn),
            self.w,
        )


def parse_pair(text, n):
    v = [float(p) for p in text.split(",")]
    if len(v) not in n:
        raise argparse.ArgumentTypeError("expected %s comma-separated numbers" % n)
    return v


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True, help="pymavlink address, e.g. udpout:127.0.0.1:14550")
    ap.add_argument("--system-id", type=int, default=1)
    ap.add_argument("--home", default="-35.363261,149.165230,584.0", help="LAT,LON[,ALT]")
    ap.add_argument("--radius", type=float, default=1.5)
    ap.add_argument("--speed", type=float, default=0.3, help="m/s, negative: clockwise")
    ap.add_argument("--centre", default=None, help="X,Y [m north, east] (default 0,R)")
    ap.add_argument("--rate", type=float, default=10.0, help="GLOBAL_POSITION_INT and ATTITUDE [Hz]")
    ap.add_argument("--jitter", type=float, default=0.05, help="largest send delay after a sample [s]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=120.0, help="exit after this many seconds")
    ap.add_argument("--start-after", type=float, default=0.0, help="stand still this long first [s]")
    ap.add_argument("--boot-age", type=float, default=57.3, help="its clock at the process's start [s]")
    ap.add_argument("--streams", choices=["ignore", "honour"], default="ignore")
    a = ap.parse_args()
    home = parse_pair(a.home, (2, 3))
    if len(home) == 2:
        home.append(0.0)
    centre = parse_pair(a.centre, (2,)) if a.centre else None
    if not (a.radius > 0 and a.rate > 0 and 0 <= a.jitter and a.duration > 0):
        ap.error("--radius, --rate, --duration must be > 0 and --jitter >= 0")
    circle = Circle(a.radius, a.speed, centre)

    conn = mavutil.mavlink_connection(
        a.connect, source_system=a.system_id, source_component=1, dialect="common"
    )
    endpoint = a.connect
    if a.connect.startswith("udpin:"):
        host, port = conn.port.getsockname()[:2]
        endpoint = "udpin:%s:%d" % (host, port)
    print("READY endpoint=%s system_id=%d" % (endpoint, a.system_id), flush=True)

    stop = {"now": False}

    def on_signal(_sig, _frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    start = time.monotonic()
    clock = lambda: time.monotonic() - start  # noqa: E731

    def boot_ms(t):
        return int(round((t + a.boot_age) * 1000.0)) & 0xFFFFFFFF

    stats = {
        "heartbeats": 0,
        "global_position_int": 0,
        "attitude": 0,
        "set_message_interval": 0,
        "request_data_stream": 0,
        "other_commands": 0,
        "frames_received": 0,
        "max_send_late_s": 0.0,
        "max_age_at_send_s": 0.0,
    }
    period = {MSG_GLOBAL_POSITION_INT: 1.0 / a.rate, MSG_ATTITUDE: 1.0 / a.rate}
    next_sample = {MSG_GLOBAL_POSITION_INT: 0.0, MSG_ATTITUDE: 0.0}
    pending = []  # (send at, sample time, message id)
    last_at = {MSG_GLOBAL_POSITION_INT: 0.0, MSG_ATTITUDE: 0.0}

    def send_delay(ts):
        # The same draw for every message of one instant: they leave together.
        return random.Random(a.seed * 1000003 + int(round(ts * 1e6))).uniform(0.0, a.jitter)

    fd = conn.port.fileno()
    next_heartbeat = 0.0
    alt_mm = int(round(home[2] * 1000.0))

    def send_sample(msgid, ts):
        n, e, vn, ve, heading, yaw_rate = circle.at(ts - a.start_after)
        tb = boot_ms(ts)
        if msgid == MSG_GLOBAL_POSITION_INT:
            lat, lon = to_geodetic(home, n, e)
            hdg = int(round(math.degrees(heading) % 360.0 * 100.0)) % 36000
            conn.mav.global_position_int_send(
                tb,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                alt_mm,
                0,
                int(round(vn * 100.0)),
                int(round(ve * 100.0)),
                0,
                hdg,
            )
            stats["global_position_int"] += 1
        else:
            yaw = math.atan2(math.sin(heading), math.cos(heading))
            conn.mav.attitude_send(tb, 0.0, 0.0, yaw, 0.0, 0.0, yaw_rate)
            stats["attitude"] += 1

    def handle(msg):
        stats["frames_received"] += 1
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and msg.target_system in (0, a.system_id):
            if msg.command == MAV_CMD_SET_MESSAGE_INTERVAL:
                stats["set_message_interval"] += 1
                if a.streams == "honour":
                    msgid, us = int(msg.param1), msg.param2
                    if msgid in period:
                        if us < 0:
                            period[msgid] = math.inf
                        elif us == 0:
                            period[msgid] = 1.0 / a.rate
                        else:
                            period[msgid] = min(max(us * 1e-6, 0.02), 10.0)
                    conn.mav.command_ack_send(
                        MAV_CMD_SET_MESSAGE_INTERVAL,
                        mavutil.mavlink.MAV_RESULT_ACCEPTED,
                    )
            else:
                stats["other_commands"] += 1
        elif kind == "REQUEST_DATA_STREAM":
            stats["request_data_stream"] += 1

    while not stop["now"]:
        now = clock()
        if now >= a.duration:
            break
        if now >= next_heartbeat:
            conn.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_GROUND_ROVER,
                mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                ROVER_AUTO,
                mavutil.mavlink.MAV_STATE_ACTIVE,
            )
            stats["heartbeats"] += 1
            next_heartbeat += 1.0
        for msgid in next_sample:
            while next_sample[msgid] <= now:
                ts = next_sample[msgid]
                # A queue does not reorder: never before the previous sample of its kind.
                at = max(ts + send_delay(ts), last_at[msgid])
                last_at[msgid] = at
                pending.append((at, ts, msgid))
                next_sample[msgid] = ts + period[msgid]
        # In order of their send times; a position and the attitude of one instant leave
        # together, the position first.
        pending.sort(key=lambda p: (p[0], p[1], p[2] != MSG_GLOBAL_POSITION_INT))
        while pending and pending[0][0] <= now:
            at, ts, msgid = pending.pop(0)
            stats["max_send_late_s"] = max(stats["max_send_late_s"], now - at)
            stats["max_age_at_send_s"] = max(stats["max_age_at_send_s"], now - ts)
            send_sample(msgid, ts)
        # Sleep until the next thing is due, reading whatever arrives meanwhile.
        due = [next_heartbeat, a.duration] + list(next_sample.values()) + [p[0] for p in pending]
        wait = max(0.0, min(due) - clock())
        try:
            readable = select.select([fd], [], [], wait)[0]
        except InterruptedError:
            readable = []
        if readable:
            while True:
                msg = conn.recv_match(blocking=False)
                if msg is None:
                    break
                if msg.get_type() != "BAD_DATA":
                    handle(msg)
    stats["seconds"] = clock()
    print("STATS " + json.dumps(stats), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
