#!/usr/bin/env python3
"""The web view under load at fleet size: `gcs up configs/wedge-100.toml` (100 followers,
30 s) with and without the view, the view's run taking two waves, 10 s apart from 12 s on,
of 200 clients that each ask for /api/history, read none of it and hang up after 3 s.
Prints each run's loop figures (vehicles.json `loop`), coasting events and formation error.

    cargo build --release -p gcs -p vehicle-sim -p link-emu
    python3 scripts/view_load.py [RUNS]    # RUNS of each, in turn (default 2)
"""

import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GCS = os.path.join(ROOT, "target", "release", "gcs")
CONFIG = os.path.join(ROOT, "configs", "wedge-100.toml")


def wave(port, clients):
    """Opens `clients` connections that each ask for the history and read nothing."""
    socks = []
    for _ in range(clients):
        try:
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.settimeout(5)
            s.connect(("127.0.0.1", port))
            s.sendall(b"GET /api/history HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            socks.append(s)
        except OSError:
            pass
    return socks


def run(out, with_view):
    args = [GCS, "up", CONFIG, "--quiet", "--json", "--out", out]
    if with_view:
        args += ["--http", "127.0.0.1:0"]
    log_path = out + ".log"
    with open(log_path, "w") as log:
        p = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT)
        note = ""
        if with_view:
            port, t0 = None, time.time()
            while port is None and time.time() - t0 < 60:
                time.sleep(0.2)
                m = re.search(r"VIEW url=http://127\.0\.0\.1:(\d+)", open(log_path).read())
                port = int(m.group(1)) if m else None
            if port is None:
                p.kill()
                sys.exit("no VIEW line from gcs up")
            time.sleep(12)
            url = f"http://127.0.0.1:{port}/api/history"
            size = len(urllib.request.urlopen(url, timeout=10).read())
            opened = []
            for _ in range(2):
                socks = wave(port, 200)
                opened.append(len(socks))
                time.sleep(3)
                for s in socks:
                    s.close()
                time.sleep(7)
            note = f"history {size} B, waves of {opened}"
        p.wait(timeout=180)
    v = json.load(open(os.path.join(out, "vehicles.json")))
    s = json.load(open(os.path.join(out, "summary.json")))
    events = open(os.path.join(out, "events.log")).read().lower()
    after = list(s["predictors"].values())[0]["formation_rms_after_switch"]
    loop = v["loop"]
    print(
        f"{'view, waves' if with_view else 'no view':12} exit {p.returncode}: "
        f"late {loop['late_ticks']}/{loop['ticks']}, p99 {loop['lateness_p99'] * 1e3:.1f} ms, "
        f"max {loop['max_lateness'] * 1e3:.1f} ms, coasting {events.count('coast')}, "
        f"degraded {v.get('degraded')}, form after {after:.5f} m {note}",
        flush=True,
    )


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            run(os.path.join(tmp, f"quiet{i}"), False)
            run(os.path.join(tmp, f"view{i}"), True)


if __name__ == "__main__":
    main()
