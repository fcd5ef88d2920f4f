#!/usr/bin/env python3
"""A ground-control script of the kind users write with pymavlink: it listens on a UDP port for
a rover's firmware, logs everything it receives to a .tlog (the layout of pymavlink's and
MAVProxy's writers), asks for positions at 5 Hz and the home, puts the rover in GUIDED and arms it
as soon as the firmware allows, drives it north at 1 m/s for DRIVE seconds with velocity
setpoints, then puts it in HOLD and disarms it. Prints one line per step; exits 0 once the
rover was driven, 1 if it never armed within LIMIT seconds.

usage: drive_rover.py PORT TLOG LIMIT DRIVE
"""
import struct
import sys
import time

from pymavlink import mavutil


def main(port, path, limit, drive):
    m = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    # The tlog layout pymavlink's and MAVProxy's writers use: for each message received, its
    # UNIX time in microseconds (big-endian u64), then its bytes.
    log = open(path, "wb")

    def record(_conn, msg):
        if msg.get_type() != "BAD_DATA":
            log.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())

    m.message_hooks.append(record)
    start = time.time()
    m.wait_heartbeat(timeout=30)
    target = m.target_system
    print(f"HEARTBEAT sysid={target}", flush=True)

    def command(cmd, *params):
        p = list(params) + [0] * (7 - len(params))
        m.mav.command_long_send(target, 1, cmd, 0, *p)

    # MAV_CMD_SET_MESSAGE_INTERVAL: GLOBAL_POSITION_INT at 5 Hz, HOME_POSITION at 1 Hz.
    for msgid, hz in ((33, 5.0), (242, 1.0)):
        command(511, msgid, 1e6 / hz)
    armed_at = None
    last_beat = last_try = last_setpoint = 0.0
    while time.time() - start < limit:
        now = time.time()
        if now - last_beat >= 1.0:
            m.mav.heartbeat_send(6, 8, 0, 0, 0)  # a ground station's heartbeat
            last_beat = now
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is not None and msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == target:
            armed = bool(msg.base_mode & 128)
            if armed and msg.custom_mode == 15 and armed_at is None:
                armed_at = now
                print(f"ARMED after {now - start:.1f} s", flush=True)
        if armed_at is None:
            if now - last_try >= 2.0:
                command(176, 1, 15)  # MAV_CMD_DO_SET_MODE GUIDED
                command(400, 1)  # MAV_CMD_COMPONENT_ARM_DISARM arm
                last_try = now
            continue
        if now - armed_at < drive:
            if now - last_setpoint >= 0.2:
                # Velocity only (type_mask 0x0DC7), local NED: 1 m/s north.
                m.mav.set_position_target_local_ned_send(
                    0, target, 1, 1, 0x0DC7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
                )
                last_setpoint = now
            continue
        command(176, 1, 4)  # HOLD
        command(400, 0)  # disarm
        end = time.time() + 2.0
        while time.time() < end:
            m.recv_match(blocking=True, timeout=0.1)
        log.close()
        print("DRIVEN", flush=True)
        m.close()
        return 0
    print("never armed", flush=True)
    return 1


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])))
