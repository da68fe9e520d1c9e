"""Logger benchmarks: frames/s through a pty, CPU at 1 kHz, MCAP write and load_log throughput.

Run: ``.venv/bin/python benchmarks/bench_logger.py [--quick]``. The simulated
device runs in its own process (replaying a plant trajectory, so the device
is not the bottleneck); the logger runs in this process, so its CPU time is
this process's. Targets: >= 5000 frames/s through the pty (5x the fastest
firmware rate), < 20 % of one core at 1 kHz.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _device(rate: int, *extra: str) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "twsbr.datasets.simdevice", "--pty", "--rate", str(rate),
                             "--replay", "2", "--excite", "prbs:amp=40,hold=2", *extra],
                            stdout=subprocess.PIPE, text=True, env=env)
    return proc, proc.stdout.readline().strip()


def bench_throughput(tmp: Path, seconds: float) -> dict:
    from twsbr.datasets.logger import Logger

    rate = 1000
    proc, url = _device(rate)
    try:
        lg = Logger(url, duration=seconds, boot_wait=0.2, status=None)
        c0, w0 = time.process_time(), time.perf_counter()
        s = lg.run(tmp / "fast.mcap")
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    finally:
        proc.terminate()
        proc.wait()
    return {"frames": s.frames, "lost": s.lost, "errors": s.frame_errors, "wall_s": wall,
            "frames_per_s": s.frames / s.elapsed, "cpu_us_per_frame": 1e6 * cpu / s.frames}


def bench_cpu_1khz(tmp: Path, seconds: float) -> dict:
    from twsbr.datasets.logger import Logger

    proc, url = _device(1000, "--speed", "1")
    try:
        lg = Logger(url, duration=seconds, boot_wait=0.2, status=None)
        c0, w0 = time.process_time(), time.perf_counter()
        s = lg.run(tmp / "rt.mcap")
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    finally:
        proc.terminate()
        proc.wait()
    return {"frames": s.frames, "lost": s.lost, "wall_s": wall, "cpu_s": cpu, "cpu_percent": 100 * cpu / wall}


def bench_mcap_write(tmp: Path, n: int) -> dict:
    from twsbr.datasets.mcaplog import McapLogWriter
    from twsbr.datasets.protocol import Telemetry

    rng = np.random.default_rng(0)
    vals = rng.integers(-3000, 3000, size=(n, 10))
    frames = [Telemetry(seq=i & 0xFFFF, t_us=i * 1000, ax=int(v[0]), ay=int(v[1]), az=16000 + int(v[2]), gx=int(v[3]),
                        gy=int(v[4]), gz=int(v[5]), enc_l=int(v[6]), enc_r=int(v[6]), pwm_l=int(v[7]) // 20,
                        pwm_r=int(v[7]) // 20, r=40, theta=int(v[8]), flags=3) for i, v in enumerate(vals)]
    t0 = time.perf_counter()
    w = McapLogWriter(tmp / "w.mcap").open()
    base = time.time_ns()
    for i, f in enumerate(frames):
        w.write_telemetry(f, boot=0, log_time=base + i * 1_000_000, publish_time=base + i * 1_000_000)
    w.finish()
    dt = time.perf_counter() - t0
    size = (tmp / "w.mcap").stat().st_size
    # Peer: the same records as JSON lines (json.dumps of the frame dict), uncompressed, no index.
    t0 = time.perf_counter()
    with open(tmp / "w.jsonl", "w") as fh:
        for f in frames:
            fh.write(json.dumps(f.to_dict()) + "\n")
    dt_peer = time.perf_counter() - t0
    return {"frames": n, "frames_per_s": n / dt, "MB_per_s": size / dt / 1e6, "bytes_per_frame": size / n,
            "peer_jsonl_frames_per_s": n / dt_peer, "ratio_vs_jsonl": dt_peer / dt}


def bench_load(tmp: Path) -> dict:
    import pandas as pd

    from twsbr.datasets.bundled import data_file
    from twsbr.datasets.logs import load_log

    path = tmp / "w.mcap"
    t0 = time.perf_counter()
    df = load_log(path)
    dt = time.perf_counter() - t0
    df.to_csv(tmp / "w.csv", index=False)
    t0 = time.perf_counter()
    pd.read_csv(tmp / "w.csv")
    dt_csv = time.perf_counter() - t0
    t0 = time.perf_counter()
    d2 = load_log(data_file("prbs"))
    dt_pq = time.perf_counter() - t0
    return {"mcap_rows": len(df), "mcap_rows_per_s": len(df) / dt, "peer_pandas_read_csv_rows_per_s": len(df) / dt_csv,
            "ratio_vs_read_csv": dt_csv / dt, "bundled_table_rows_per_s": len(d2) / dt_pq}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="shorter runs")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON document")
    args = p.parse_args(argv)
    q = args.quick
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        res = {
            "throughput": bench_throughput(tmp, 20.0 if q else 120.0),
            "cpu_1khz": bench_cpu_1khz(tmp, 5.0 if q else 20.0),
            "mcap_write": bench_mcap_write(tmp, 20_000 if q else 100_000),
        }
        res["load_log"] = bench_load(tmp)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    t, c, w, ld = res["throughput"], res["cpu_1khz"], res["mcap_write"], res["load_log"]
    print(f"pty throughput    {t['frames_per_s']:9.0f} frames/s  ({t['frames']} frames, lost {t['lost']}, "
          f"errors {t['errors']}; {t['cpu_us_per_frame']:.1f} us CPU/frame)  target >= 5000: "
          f"{t['frames_per_s'] / 5000:.1f}x {'OK' if t['frames_per_s'] >= 5000 else 'MISSED'}")
    print(f"CPU at 1 kHz      {c['cpu_percent']:9.1f} % of one core ({c['frames']} frames in {c['wall_s']:.1f} s, "
          f"lost {c['lost']})  target < 20 %: {'OK' if c['cpu_percent'] < 20 else 'MISSED'}")
    print(f"MCAP write        {w['frames_per_s']:9.0f} frames/s, {w['MB_per_s']:.2f} MB/s, "
          f"{w['bytes_per_frame']:.1f} bytes/frame  (peer: JSON lines {w['peer_jsonl_frames_per_s']:.0f} frames/s, "
          f"ratio {w['ratio_vs_jsonl']:.2f})")
    print(f"load_log MCAP     {ld['mcap_rows_per_s']:9.0f} rows/s ({ld['mcap_rows']} rows)  (peer: pandas.read_csv "
          f"of the same table {ld['peer_pandas_read_csv_rows_per_s']:.0f} rows/s, ratio {ld['ratio_vs_read_csv']:.2f})")
    print(f"load_log csv.gz   {ld['bundled_table_rows_per_s']:9.0f} rows/s (bundled prbs raw telemetry table)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
