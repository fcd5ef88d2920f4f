#!/usr/bin/env python3
"""A MAVSDK client (PyPI `mavsdk`, MAVSDK's own C++ MAVLink implementation behind ctypes)
against one vehicle-sim: discovers it as an autopilot, checks its global position against the
local one mapped about the home, its heading, arms and disarms it, reads every parameter, sets
STA_K1_1 and reads it back, and checks that a disarmed vehicle does not move.

Usage: mavsdk_client.py --port PORT --home LAT,LON --names N1,N2,...

Prints one JSON report on stdout; exits 1 with the reason on stderr when a check fails. Every
wait is bounded.
"""

import argparse
import json
import math
import sys
import time

try:
    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry
except ImportError as e:  # the Rust test turns this into a clear failure
    print(f"mavsdk is not installed ({e}); pip install mavsdk", file=sys.stderr)
    sys.exit(2)

# WGS84
A = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


def ned_to_lat_lon(lat0, lon0, north, east):
    """Small offsets on the ellipsoid: the meridian and prime-vertical radii of curvature at the
    home (first order; for metres of offset its error is far below a millimetre). Written
    independently of the vehicle's geodesy crate on purpose."""
    phi = math.radians(lat0)
    w = math.sqrt(1 - E2 * math.sin(phi) ** 2)
    m = A * (1 - E2) / w**3
    n = A / w
    return lat0 + math.degrees(north / m), lon0 + math.degrees(east / (n * math.cos(phi)))


def metres_between(lat0, lon0, lat1, lon1):
    phi = math.radians(lat0)
    w = math.sqrt(1 - E2 * math.sin(phi) ** 2)
    m = A * (1 - E2) / w**3
    n = A / w
    dn = math.radians(lat1 - lat0) * m
    de = math.radians(lon1 - lon0) * n * math.cos(phi)
    return math.hypot(dn, de)


def fail(msg):
    print(f"mavsdk_client: {msg}", file=sys.stderr)
    sys.exit(1)


def wait_for(what, predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    fail(f"timed out after {timeout} s waiting for {what}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--home", required=True)
    ap.add_argument("--names", required=True)
    args = ap.parse_args()
    home_lat, home_lon = (float(v) for v in args.home.split(",")[:2])
    names = args.names.split(",")
    report = {"mavsdk_version": mavsdk.__version__}

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    report["own_system_id"] = config.system_id
    drone = Mavsdk(config)
    result = drone.add_any_connection(f"udpout://127.0.0.1:{args.port}")
    report["connection"] = str(result)
    system = drone.first_autopilot(timeout_s=15.0)
    if system is None:
        fail("no autopilot discovered within 15 s")
    report["autopilot"] = system.has_autopilot()
    report["system_id"] = system.get_system_id()
    report["autopilot_type"] = str(system.autopilot_type())
    if not report["autopilot"]:
        fail("the system is not seen as an autopilot")

    telemetry = Telemetry(system)
    action = Action(system)
    param = Param(system)

    def local():
        pv = telemetry.position_velocity_ned()
        return pv.position.north_m, pv.position.east_m

    def finite_position():
        p = telemetry.position()
        return p if math.isfinite(p.latitude_deg) and p.latitude_deg != 0.0 else None

    pos = wait_for("a global position", finite_position, 15.0)
    north, east = wait_for(
        "a local position", lambda: local() if local() != (0.0, 0.0) else None, 15.0
    )
    exp_lat, exp_lon = ned_to_lat_lon(home_lat, home_lon, north, east)
    error = metres_between(exp_lat, exp_lon, pos.latitude_deg, pos.longitude_deg)
    heading = telemetry.heading().heading_deg
    report["position"] = {
        "lat": pos.latitude_deg,
        "lon": pos.longitude_deg,
        "north": north,
        "east": east,
        "expected_lat": exp_lat,
        "expected_lon": exp_lon,
        "error_m": error,
        "relative_alt_m": pos.relative_altitude_m,
        "heading_deg": heading,
    }
    if error > 0.1:
        fail(f"global position {error:.3f} m from the local one mapped about the home")

    # Disarmed as booted: it must stand still.
    if telemetry.armed():
        fail("the vehicle booted armed")

    def still(seconds):
        # Telemetry already on its way when the heartbeat said disarmed may predate it.
        time.sleep(0.2)
        a = local()
        p0 = telemetry.position()
        time.sleep(seconds)
        b = local()
        p1 = telemetry.position()
        return math.hypot(b[0] - a[0], b[1] - a[1]), metres_between(
            p0.latitude_deg, p0.longitude_deg, p1.latitude_deg, p1.longitude_deg
        )

    report["moved_disarmed_at_boot_m"] = still(1.5)

    action.arm()
    wait_for("the heartbeat to say armed", telemetry.armed, 5.0)
    report["armed"] = True
    action.disarm()
    wait_for("the heartbeat to say disarmed", lambda: not telemetry.armed(), 5.0)
    report["disarmed"] = True
    report["moved_disarmed_m"] = still(1.5)
    for key in ("moved_disarmed_at_boot_m", "moved_disarmed_m"):
        local_m, global_m = report[key]
        if local_m != 0.0 or global_m > 0.011:
            fail(f"a disarmed vehicle moved: {key} = {report[key]}")

    all_params = param.get_all_params()
    floats = {p.name: p.value for p in all_params.float_params}
    report["params"] = floats
    report["int_params"] = len(all_params.int_params)
    missing = [n for n in names if n not in floats]
    if missing or len(floats) != len(names):
        fail(f"parameters: expected {names}, got {sorted(floats)}")

    before = param.get_param_float("STA_K1_1")
    target = 150.0 if before != 150.0 else 160.0
    param.set_param_float("STA_K1_1", target)
    back = param.get_param_float("STA_K1_1")
    report["sta_k1_1"] = {"before": before, "set": target, "read_back": back}
    if back != target:
        fail(f"STA_K1_1 read back {back}, set {target}")
    # Out of range: refused, the value stays.
    try:
        param.set_param_float("STA_K1_1", -1.0)
        refused = False
    except Exception as e:  # MAVSDK raises ParamError
        refused = str(e)
    after = param.get_param_float("STA_K1_1")
    report["refused_set"] = {"error": refused, "value_after": after}
    if after != target:
        fail(f"an out-of-range set changed STA_K1_1 to {after}")

    print(json.dumps(report))
    drone.destroy()


if __name__ == "__main__":
    main()
