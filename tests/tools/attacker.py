#!/usr/bin/env python3
"""An attacker on the same machine, built on pymavlink (an independent MAVLink
implementation): sends SET_POSITION_TARGET_LOCAL_NED frames that would drag a
vehicle to (50, 50) if it obeyed them.

usage: attacker.py HOST PORT TARGET_SYSID MODE COUNT [TLOG]
MODE is one of
  unsigned   MAVLink 2 frames claiming the ground station's id 255, unsigned
  wrongkey   MAVLink 2 frames claiming id 255, signed with another key
  mavlink1   MAVLink 1 frames claiming id 255
  replay     signed setpoints for TARGET_SYSID captured from TLOG, sent again
  wrongid    MAVLink 2 frames from system id 254, unsigned
Prints one JSON line: {"mode": ..., "sent": N}."""
import hashlib
import json
import socket
import struct
import sys
import time

from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav2


class Sink:
    def __init__(self):
        self.data = b""

    def write(self, b):
        self.data += b


def setpoint(mod, link, target):
    msg = mod.MAVLink_set_position_target_local_ned_message(
        4_000_000_000, target, 1, mod.MAV_FRAME_LOCAL_NED, 0x0DC0,
        50.0, 50.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    link.file.data = b""
    return msg.pack(link)


def captured_setpoints(path, target):
    """Signed SET_POSITION_TARGET_LOCAL_NED frames for `target` from a tlog."""
    data = open(path, "rb").read()
    frames, i = [], 0
    while i + 8 < len(data):
        i += 8  # timestamp
        if data[i] == 0xFD:
            if i + 10 > len(data):
                break
            plen, flags = data[i + 1], data[i + 2]
            total = 12 + plen + (13 if flags & 1 else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            frame = data[i:i + total]
            if len(frame) < total:
                break
            payload = frame[10:10 + plen]
            if msgid == 84 and flags & 1 and len(payload) > 50 and payload[50] == target:
                frames.append(frame)
            i += total
        elif data[i] == 0xFE:
            i += 8 + data[i + 1]
        else:
            break
    return frames


def main():
    host, port, target, mode, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], int(sys.argv[5])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames = []
    if mode == "replay":
        captured = captured_setpoints(sys.argv[6], target)
        if not captured:
            sys.exit("no signed setpoints for the target in the tlog")
        frames = [captured[k % len(captured)] for k in range(count)]
    else:
        mod = mav1 if mode == "mavlink1" else mav2
        src = 254 if mode == "wrongid" else 255
        link = mod.MAVLink(Sink(), srcSystem=src, srcComponent=190)
        if mode == "wrongkey":
            link.signing.secret_key = hashlib.sha256(b"not the key").digest()
            link.signing.link_id = 0
            link.signing.sign_outgoing = True
            epoch = 1420070400
            link.signing.timestamp = int((time.time() - epoch) * 100000)
        frames = [setpoint(mod, link, target) for _ in range(count)]
    for f in frames:
        sock.sendto(f, (host, port))
        time.sleep(0.001)
    print(json.dumps({"mode": mode, "sent": len(frames)}))


if __name__ == "__main__":
    main()
