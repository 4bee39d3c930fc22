#!/usr/bin/env python3
"""The IMU fault table of docs/experiments.md ("An IMU the images
contradict", "A frozen IMU stream"): a 30 s generic simulation (seed 1)
whose IMU csv is edited from 10 s on, run by `isfm run` with its defaults
(NEW) and with the three defences off (OLD: `imu_contradicted_share = 1`,
`frozen_imu_repeats = 0`, `bias_drift_window_s = 0`). Prints the final
position error and the ATE of each, and the contradiction episodes, bias
drifts found and frozen samples refused of NEW.

Usage: tests/scripts/imu_faults.py [ISFM_BINARY] [WORK_DIR]
(defaults target/release/isfm and a fresh temporary folder).
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile

FROM_NS = 10_000_000_000

# name, samples from 10 s (None: to the end), what is done to one row
# [gx, gy, gz, ax, ay, az] given the first row of the stretch.
FAULTS = [
    ("0.1 s: gyro z +1 rad/s, accel x +5 m/s²", 20,
     lambda x, first: [x[0], x[1], x[2] + 1.0, x[3] + 5.0, x[4], x[5]]),
    ("1 s: gyro z +0.3 rad/s, accel x +2 m/s²", 200,
     lambda x, first: [x[0], x[1], x[2] + 0.3, x[3] + 2.0, x[4], x[5]]),
    ("2 s at rest (0, 0, 0, 0, 0, 9.81)", 400,
     lambda x, first: [0.0, 0.0, 0.0, 0.0, 0.0, 9.81]),
    ("2 s frozen at the reading of 10 s", 400,
     lambda x, first: list(first)),
    ("gyro x bias +0.1 rad/s for good", None,
     lambda x, first: [x[0] + 0.1] + x[1:]),
    ("gyro x bias +0.02 rad/s for good", None,
     lambda x, first: [x[0] + 0.02] + x[1:]),
    ("gyro x bias +0.01 rad/s for good", None,
     lambda x, first: [x[0] + 0.01] + x[1:]),
    ("gyro x bias +0.005 rad/s for good", None,
     lambda x, first: [x[0] + 0.005] + x[1:]),
    ("accel y bias +1 m/s² for good", None,
     lambda x, first: x[:4] + [x[4] + 1.0, x[5]]),
    ("accel y bias +0.3 m/s² for good", None,
     lambda x, first: x[:4] + [x[4] + 0.3, x[5]]),
    ("accel y bias +0.1 m/s² for good", None,
     lambda x, first: x[:4] + [x[4] + 0.1, x[5]]),
]

OFF = ("[filter.health]\nimu_contradicted_share = 1.0\nfrozen_imu_repeats = 0\n"
       "[filter.adapt]\nbias_drift_window_s = 0.0\n")


def inject(clean, out, count, alter):
    shutil.copytree(clean, out)
    path = os.path.join(out, "mav0", "imu0", "data.csv")
    with open(path) as f:
        lines = f.read().splitlines()
    rows = [lines[0]]
    done, first = 0, None
    for line in lines[1:]:
        cols = line.split(",")
        t = int(cols[0])
        x = [float(v) for v in cols[1:7]]
        if t - int(lines[1].split(",")[0]) >= FROM_NS and (count is None or done < count):
            first = first or x
            x = alter(x, first)
            done += 1
        rows.append(",".join([cols[0]] + ["%.9e" % v for v in x]))
    with open(path, "w") as f:
        f.write("\n".join(rows) + "\n")


def run(isfm, data, out, config=None):
    cmd = [isfm, "run", "--dataset", data, "--out", out]
    if config:
        cmd += ["--config", config]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with open(os.path.join(out, "summary.json")) as f:
        return json.load(f)


def main():
    isfm = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else "target/release/isfm")
    work = sys.argv[2] if len(sys.argv) > 2 else tempfile.mkdtemp(prefix="isfm-imu-faults-")
    os.makedirs(work, exist_ok=True)
    clean = os.path.join(work, "clean")
    if not os.path.isdir(clean):
        subprocess.run([isfm, "sim", "--duration", "30", "--seed", "1", "--out", clean],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    off = os.path.join(work, "off.toml")
    with open(off, "w") as f:
        f.write(OFF)
    print("| readings from 10 s | OLD final (ATE), m | NEW final (ATE), m "
          "| episodes / frames | bias drifts | frozen refused |")
    print("| --- | --- | --- | --- | --- | --- |")
    cases = [("none", clean)]
    for i, (name, count, alter) in enumerate(FAULTS):
        d = os.path.join(work, "fault%d" % i)
        if not os.path.isdir(d):
            inject(clean, d, count, alter)
        cases.append((name, d))
    for i, (name, d) in enumerate(cases):
        old = run(isfm, d, os.path.join(work, "old%d" % i), off)
        new = run(isfm, d, os.path.join(work, "new%d" % i))
        print("| %s | %.3f (%.3f) | %.3f (%.3f) | %d / %d | %d | %d |" % (
            name, old["final_position_error_m"], old["ate_rmse_m"],
            new["final_position_error_m"], new["ate_rmse_m"],
            new["imu_contradictions"], new["contradicted_frames"],
            new["bias_drifts"], new["inputs_refused"]))


if __name__ == "__main__":
    main()
