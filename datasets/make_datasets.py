"""Make the bundled example logs in ``datasets/data/`` (byte for byte from their seeds).

Each dataset is a closed-loop run of the simulated robot: the team's plant
(:class:`twsbr.plant.Simulator`, realistic MPU-6050 noise, per-robot gyro
bias and accelerometer offset, encoder quantisation, PWM dead zone and
Coulomb friction) under the stabilising :class:`~twsbr.plant.baselines.PDWheel`
controller (tilt, tilt-rate, wheel-speed and position paths), with the
excitation added to the controller output exactly as the firmware does it.
The ticks are the simulated device's own (:func:`twsbr.datasets.simdevice.plant_tick`),
stored as a raw telemetry table (the TELEMETRY fields as on the wire) in a
gzipped CSV whose first line holds the calibration and the ground truth as
JSON (``<name>.csv.gz``, readable with numpy/pandas only), plus a
``<name>.robot.toml`` robot file with the true parameters.

Run ``python -m twsbr.datasets.make_datasets`` (or ``python datasets/make_datasets.py``)
to rewrite them; ``--check`` regenerates in memory and compares bytes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["TRUE_ROBOT", "DATASETS", "DatasetSpec", "simulate_dataset", "write_dataset", "main"]

DATA_DIR = Path(__file__).resolve().parent / "data"

#: The robot the datasets are made on: every parameter differs from RobotParams() defaults.
TRUE_ROBOT = {
    "m": 0.82, "M": 0.072, "R": 0.0335, "Jw": 4.4e-5, "l": 0.026, "Jc": 9.2e-4, "Ku": 2.2e-3,
    "mu0": 0.13, "mu1": 0.0125, "dead": 11.0, "coulomb": 0.0028, "g": 9.81,
}


@dataclass(frozen=True)
class DatasetSpec:
    """How one bundled dataset is made.

    Attributes
    ----------
    name : str
    description : str
    excitation : str
        Excitation spec string.
    duration : float
        Seconds of telemetry.
    seed : int
        Sensor seed (noise, gyro bias, accelerometer offset).
    added_mass : float
        Mass added to the chassis [kg].
    added_mass_height : float or None
        Its height above the axle [m].
    tilt : float
        Initial tilt [rad].
    push_omega : float
        Push (jump of the tilt rate) [rad/s] at ``push_time``.
    push_time : float
    rate : int
        Loop rate [Hz].
    """

    name: str
    description: str
    excitation: str
    duration: float
    seed: int
    added_mass: float = 0.0
    added_mass_height: float | None = None
    tilt: float = 0.02
    push_omega: float = 0.0
    push_time: float = 1.0
    rate: int = 200


DATASETS = {
    "prbs": DatasetSpec(
        "prbs", "closed-loop PRBS run, 60 s at 200 Hz, +-40 counts on the PD+wheel-speed controller",
        "prbs:amp=40,hold=4,seed=1,order=10", 60.0, seed=101),
    "multisine": DatasetSpec(
        "multisine", "closed-loop Schroeder multisine run, 60 s at 200 Hz, +-40 counts, 0.1-15 Hz",
        "multisine:amp=40,fmin=0.1,fmax=15,period=10", 60.0, seed=102),
    "added_mass": DatasetSpec(
        "added_mass", "closed-loop PRBS run with 0.2 kg added 8 cm above the axle, 40 s at 200 Hz",
        "prbs:amp=40,hold=4,seed=7,order=10", 40.0, seed=103, added_mass=0.2, added_mass_height=0.08),
    "validation": DatasetSpec(
        "validation", "validation run: chirp 0.2-10 Hz, +-35 counts, with a push at 15 s, 30 s at 200 Hz",
        "chirp:amp=35,fmin=0.2,fmax=10,period=12", 30.0, seed=104, push_omega=0.6, push_time=15.0),
}


def _robot(spec: DatasetSpec):
    from twsbr.plant.params import RobotParams

    base = RobotParams(**TRUE_ROBOT)
    if spec.added_mass:
        return base, base.with_added_mass(spec.added_mass, height=spec.added_mass_height)
    return base, base


def simulate_dataset(spec: DatasetSpec):
    """Run one dataset; returns (raw telemetry columns, metadata with the truth)."""
    from twsbr.datasets.excitation import parse_excitation
    from twsbr.datasets.mcaplog import Calibration
    from twsbr.datasets.protocol import Hello
    from twsbr.datasets.simdevice import ExcitationGenerator, plant_tick
    from twsbr.plant.baselines import PDWheel
    from twsbr.plant.scenario import Scenario
    from twsbr.plant.sensors import SensorConfig
    from twsbr.plant.simulate import Simulator

    base, truth = _robot(spec)
    sensors = SensorConfig()
    scenario = Scenario(tilt=spec.tilt, seed=spec.seed, added_mass=spec.added_mass,
                        added_mass_height=spec.added_mass_height, push_omega=spec.push_omega,
                        push_time=spec.push_time)
    controller = PDWheel()
    # The bundled files were made with 2 RK4 substeps per tick; pinned so they
    # regenerate byte for byte whatever the simulator's default.
    sim = Simulator(base, controller, scenario=scenario, sensors=sensors, rate=spec.rate, full_raw=True, substeps=2,
                    running=False)
    sim.reset()
    sim.start()
    exc = parse_excitation(spec.excitation)
    fields = exc.to_fields(spec.rate)
    gen = ExcitationGenerator(fields, spec.rate)
    n = int(round(spec.duration * spec.rate))
    names = ("seq", "t_us", "boot", "ax", "ay", "az", "gx", "gy", "gz", "enc_l", "enc_r", "pwm_l", "pwm_r", "r",
             "theta_e4", "flags")
    col = {k: np.zeros(n, dtype=np.int64) for k in names}
    state = np.zeros((n, 4))
    period_us = 1_000_000 // spec.rate
    fell_at = None
    for k in range(n):
        state[k] = sim.state[0]
        acc, gyr, enc, u, th, sat, fell, r = plant_tick(sim, gen.value(k), gen.active)
        flags = 0x01 | (0x02 if gen.active else 0) | (0x0C if fell else 0) | (0x10 if sat else 0)
        for key, val in zip(names, (k & 0xFFFF, k * period_us, 0, acc[0], acc[1], acc[2], gyr[0], gyr[1], gyr[2],
                                    enc, enc, u, u, r, th, flags)):
            col[key][k] = val
        if fell and fell_at is None:
            fell_at = k / spec.rate
    hello = Hello(name="twsbr-sim", fw_major=0, fw_minor=1, fw_patch=0, config_hash=0x51D00001, loop_hz=spec.rate,
                  enc_cpr_x100=int(round(sensors.counts_per_rev * 100)),
                  wheel_radius_10um=int(round(base.R * 1e5)), excitation=fields)
    cal = Calibration.from_hello(hello)
    meta = {
        "name": spec.name,
        "description": spec.description,
        "calibration": cal.to_dict(),
        "hello": hello.to_dict(),
        "excitation": {"spec": exc.to_string(), "rate": float(spec.rate), **fields.to_dict()},
        "truth": {
            "robot": truth.to_dict(),
            "base_robot": base.to_dict(),
            "sensors": sensors.to_dict(),
            "gyro_bias_dps": float(sim.gyro_bias[0]),
            "gyro_calibration_lsb": float(sim.gyro_cal_lsb[0]),
            "accel_offset_g": float(sim.accel_offset[0]),
            "controller": {"name": "PDWheel", "kp": float(controller.kp), "kd": float(controller.kd),
                           "kv": float(controller.kv), "kx": float(controller.kx),
                           "speed_tau": controller.speed_tau},
            "scenario": scenario.to_dict(),
            "fell_at": fell_at,
        },
        "generator": {"script": "datasets/make_datasets.py", "seed": spec.seed, "duration": spec.duration,
                      "rate": spec.rate},
    }
    return col, meta, state


def _robot_toml(meta) -> str:
    from twsbr.plant.params import RobotParams, save_robot

    buf = DATA_DIR / f".{meta['name']}.tmp.toml"
    truth = meta["truth"]
    sensors = {k: v for k, v in truth["sensors"].items()}
    save_robot(buf, RobotParams.from_dict(truth["robot"]), {"sensors": sensors})
    text = buf.read_text()
    buf.unlink()
    return text


def write_dataset(spec: DatasetSpec, out_dir: Path = DATA_DIR) -> dict:
    """Simulate and write ``<name>.parquet`` and ``<name>.robot.toml``; returns the index entry."""
    from twsbr.datasets.logs import save_raw_telemetry
    from twsbr.files import atomic_write_text

    col, meta, _ = simulate_dataset(spec)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{spec.name}.csv.gz"
    save_raw_telemetry(path, col, meta)
    toml = _robot_toml(meta)
    atomic_write_text(out_dir / f"{spec.name}.robot.toml", toml)
    return _entry(spec, path.read_bytes(), toml, meta)


def _entry(spec: DatasetSpec, data: bytes, toml: str, meta: dict) -> dict:
    return {
        "file": f"{spec.name}.csv.gz", "robot_file": f"{spec.name}.robot.toml",
        "description": spec.description, "excitation": meta["excitation"]["spec"],
        "duration": spec.duration, "rate": spec.rate, "seed": spec.seed,
        "sha256": hashlib.sha256(data).hexdigest(), "robot_sha256": hashlib.sha256(toml.encode()).hexdigest(),
        "bytes": len(data),
    }


def _versions() -> dict:
    """What the bytes depend on besides the seeds: numpy (the simulation) and zlib (gzip)."""
    import zlib

    import numpy

    return {"numpy": numpy.__version__, "zlib": zlib.ZLIB_RUNTIME_VERSION}


def check(names=None) -> list[str]:
    """Regenerate in memory and compare with the files; returns the names that differ."""
    from twsbr.datasets.logs import save_raw_telemetry

    index = json.loads((DATA_DIR / "index.json").read_text())
    bad = []
    for name in names or list(DATASETS):
        spec = DATASETS[name]
        col, meta, _ = simulate_dataset(spec)
        tmp = DATA_DIR / f".{name}.check.csv.gz"
        try:
            save_raw_telemetry(tmp, col, meta)
            data = tmp.read_bytes()
        finally:
            tmp.unlink(missing_ok=True)
        if hashlib.sha256(data).hexdigest() != index["datasets"][name]["sha256"] or \
                data != (DATA_DIR / index["datasets"][name]["file"]).read_bytes():
            bad.append(name)
    return bad


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m twsbr.datasets.make_datasets", description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="datasets to make (default: all)")
    p.add_argument("--check", action="store_true", help="regenerate in memory and compare bytes; exit 1 if different")
    args = p.parse_args(argv)
    unknown = set(args.names) - set(DATASETS)
    if unknown:
        p.error(f"unknown dataset(s): {', '.join(sorted(unknown))}")
    if args.check:
        bad = check(args.names or None)
        print("identical" if not bad else f"differ: {', '.join(bad)}")
        return 1 if bad else 0
    from twsbr.files import atomic_write_text

    index_path = DATA_DIR / "index.json"
    index = json.loads(index_path.read_text()) if index_path.exists() else {"datasets": {}}
    for name in args.names or list(DATASETS):
        entry = write_dataset(DATASETS[name])
        index["datasets"][name] = entry
        print(f"{name}: {entry['bytes']} bytes, sha256 {entry['sha256'][:16]}", file=sys.stderr)
    index["default"] = "prbs"
    index["names"] = [k for k in DATASETS if k in index["datasets"]]
    index["made_with"] = _versions()
    index["datasets"] = {k: index["datasets"][k] for k in DATASETS if k in index["datasets"]}
    atomic_write_text(index_path, json.dumps(index, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
