#!/usr/bin/env python3
"""Scale benchmark: writes the measured tables into docs/scale.md (between the
`<!-- bench:begin -->` and `<!-- bench:end -->` markers) and prints them.

    cargo build --release -p gcs -p vehicle-sim -p link-emu
    python3 scripts/scale_bench.py            # virtual and real time (about 4 minutes)
    python3 scripts/scale_bench.py --virtual  # virtual time only

Virtual time: `gcs simulate` of a generated ring of N followers (robust predictor, 30 s
simulated, the paper's robots and delay) under /usr/bin/time -v: wall time per simulated
second and peak RSS (controller `sta`). Real time: `gcs up` of a generated wedge of N followers switching to a
line at 15 s (as configs/wedge-100.toml), 30 s: the ground station's own CPU (it reads
/proc/self/stat and prints it), messages received per second, its tick lateness, the round
trip beyond the emulated 0.4 s, and the formation error after the switch next to the same
scenario's `gcs simulate --network` on virtual time. All rows of a table come from one run
of this script, so their ratios are comparable.
"""

import json
import math
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GCS = os.path.join(ROOT, "target", "release", "gcs")
PAPER = open(os.path.join(ROOT, "configs", "paper.toml")).read().split("[[followers]]")[0]


def scenario(name, fleet):
    return PAPER.replace('name = "paper"', f'name = "{name}"') + fleet


def ring(n):
    # As configs/ring-1000.toml: neighbours 0.3 m apart (at least 1 m from the leader), the
    # ring widening by 0.67 % at 15 s over 2 s.
    r0 = max(1.0, 0.3 / (2 * math.sin(math.pi / n)))
    return scenario(
        f"ring-{n}",
        f"""[fleet]
count = {n}
shapes = [{{ at = 0.0, shape = "ring", radius = {r0!r} }}, {{ at = 15.0, shape = "ring", radius = {r0 * 0.302 / 0.3!r}, transition = 2.0 }}]
""",
    )


def wedge(n):
    return scenario(
        f"wedge-{n}",
        f"""[fleet]
count = {n}
spacing = 0.3
start_offset = [-0.3, 0.0]
shapes = [{{ at = 0.0, shape = "wedge" }}, {{ at = 15.0, shape = "line", spacing = 0.4, transition = 10.0 }}]
""",
    )


def timed(args, ok=(0,)):
    """Runs args under /usr/bin/time -v: (stdout, stderr, wall s, max RSS KiB)."""
    p = subprocess.run(["/usr/bin/time", "-v"] + args, capture_output=True, text=True)
    if p.returncode not in ok:
        sys.exit(f"{' '.join(args)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", p.stderr).group(1)
    parts = [float(x) for x in wall.split(":")]
    secs = parts[-1] + 60 * parts[-2] + (3600 * parts[-3] if len(parts) > 2 else 0)
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1))
    return p.stdout, p.stderr, secs, rss


def summary_json(stdout):
    return json.loads(stdout)["predictors"]


def virtual(tmp):
    rows = ["| N followers | wall [s] for 30 s | wall per simulated s [ms] | faster than real time | peak RSS [MiB] | form rms after switch [m] |",
            "|---:|---:|---:|---:|---:|---:|"]
    for n in [2, 10, 100, 1000]:
        cfg = os.path.join(tmp, f"ring-{n}.toml")
        open(cfg, "w").write(ring(n))
        out, _, wall, rss = timed([GCS, "simulate", cfg, "--predictor", "robust", "--controller", "sta", "--json",
                                   "--out", os.path.join(tmp, f"sim-{n}")])
        after = summary_json(out)["robust"]["formation_rms_after_switch"]
        rows.append(f"| {n} | {wall:.2f} | {wall / 30 * 1000:.1f} | {30 / wall:.1f}x | {rss / 1024:.0f} | {after:.5f} |")
        print(rows[-1], flush=True)
    return rows


def real(tmp):
    rows = ["| N followers | vehicle processes | gcs CPU [% of a core] | gcs CPU per vehicle [%] | msgs/s in | setpoints/s out | late ticks (> 2 periods) | tick lateness p50 / p99 / max [ms] | round trip beyond 0.4 s p50 / p99 [ms] | lost | degraded | form after, real [m] | form after, virtual --network [m] | ratio |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in [2, 10, 50, 100]:
        cfg = os.path.join(tmp, f"wedge-{n}.toml")
        open(cfg, "w").write(wedge(n))
        out_dir = os.path.join(tmp, f"up-{n}")
        # Exit code 3: the run finished but the ground station reports overload (README).
        out, err, wall, _ = timed([GCS, "up", cfg, "--quiet", "--json", "--out", out_dir], ok=(0, 3))
        degraded = "degraded by overload" in err
        cpu = re.search(r"ground-station CPU ([\d.]+) s over ([\d.]+) s", err)
        cpu_s, cpu_wall = float(cpu.group(1)), float(cpu.group(2))
        real_after = summary_json(out)["robust"]["formation_rms_after_switch"]
        v = json.load(open(os.path.join(out_dir, "vehicles.json")))
        received = v["frames_received"]
        rtts = sorted(x["rtt_mean"] - 0.4 for x in v["vehicles"].values()
                      if x.get("rtt_mean") is not None and x["role"] != "leader")
        p = lambda q: rtts[min(len(rtts) - 1, round(q * (len(rtts) - 1)))] * 1000 if rtts else float("nan")
        lost = open(os.path.join(out_dir, "events.log")).read().count(" lost ")
        net_out, _, _, _ = timed([GCS, "simulate", cfg, "--network", "--json",
                                  "--out", os.path.join(tmp, f"net-{n}")])
        virt_after = summary_json(net_out)["robust"]["formation_rms_after_switch"]
        procs = n + 1 if n <= 10 else 1 + (n + 127) // 128
        loop = v["loop"]
        rows.append(
            f"| {n} | {procs} | {100 * cpu_s / cpu_wall:.1f} | {100 * cpu_s / cpu_wall / (n + 1):.3f} | "
            f"{received / cpu_wall:.0f} | {50 * n} | {loop['late_ticks']} of {loop['ticks']} | {loop['lateness_p50'] * 1000:.1f} / {loop['lateness_p99'] * 1000:.1f} / {loop['max_lateness'] * 1000:.1f} | "
            f"{p(0.5):.1f} / {p(0.99):.1f} | {lost} | {'yes' if degraded else 'no'} | {real_after:.5f} | {virt_after:.5f} | {real_after / virt_after:.2f} |")
        print(rows[-1], flush=True)
    return rows


def main():
    if not os.path.exists(GCS):
        sys.exit("build first: cargo build --release -p gcs -p vehicle-sim -p link-emu")
    with tempfile.TemporaryDirectory(prefix="scale-bench-") as tmp:
        text = ["Virtual time (`gcs simulate CONFIG --predictor robust --controller sta`, ring of N, 30 s simulated):", ""]
        text += virtual(tmp)
        if "--virtual" not in sys.argv:
            text += ["", "Real time (`gcs up CONFIG`, wedge of N switching to a line at 15 s, 30 s):", ""]
            text += real(tmp)
    uname = os.uname()
    text += ["", f"Machine: {os.cpu_count()} cores, {uname.sysname} {uname.release}; load average at the end "
             f"{os.getloadavg()[0]:.1f} (other work shares the machine)."]
    doc = os.path.join(ROOT, "docs", "scale.md")
    body = open(doc).read()
    begin, end = "<!-- bench:begin -->", "<!-- bench:end -->"
    if begin in body and end in body:
        head, rest = body.split(begin, 1)
        _, tail = rest.split(end, 1)
        open(doc, "w").write(head + begin + "\n" + "\n".join(text) + "\n" + end + tail)
        print(f"wrote the tables into {doc}")


if __name__ == "__main__":
    main()
