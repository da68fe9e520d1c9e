"""The whole workflow on a bundled dataset, as one command (``twsbr demo``).

Each step runs the very command a user would type (in-process, with
``--json``), so the demo exercises exactly the user's path::

    twsbr identify LOG --validate VAL --robot robot.toml -o model.json
    twsbr tune model.json -o controller.json --seed S --budget B
    twsbr lut controller.json -o lut.json
    twsbr firmware lut.json -o firmware --robot robot.toml --build --verify
    twsbr report OUTDIR --log LOG

Every step prints one line of progress on stderr; the commands' own output
goes to ``OUTDIR/demo.log``. The summary of every step is returned (and
written to ``OUTDIR/demo.json``).
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from pathlib import Path
from typing import Callable

from twsbr.errors import TwsbrError
from twsbr.files import write_json
from twsbr.report import IDENTIFY_REPORT, TUNE_REPORT

__all__ = ["run_demo", "DemoError"]


class DemoError(TwsbrError, RuntimeError):
    """A step of the demo failed; the message names the step and its error."""


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class _Steps:
    """Runs ``twsbr`` commands in-process and keeps a summary of each."""

    def __init__(self, out: Path, progress: Callable[[str], None], total: int):
        self.out = out
        self.total = total
        self.progress = progress
        self.steps: list[dict] = []
        self.log = open(out / "demo.log", "w", encoding="utf-8")

    def close(self) -> None:
        self.log.close()

    def command(self, step: str, argv: list[str]) -> dict:
        from twsbr.cli.main import main

        stdout, stderr = io.StringIO(), io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            code = main([*argv, "--json"])
        seconds = time.perf_counter() - t0
        self.log.write(f"$ twsbr {' '.join(argv)} --json\n{stderr.getvalue()}\n")
        self.log.flush()
        if code != 0:
            last = (stderr.getvalue().strip().splitlines() or ["(no message)"])[-1]
            raise DemoError(f"step '{step}' failed (exit {code}): {last}")
        try:
            doc = json.loads(stdout.getvalue())
        except json.JSONDecodeError as exc:
            raise DemoError(f"step '{step}' printed no JSON document ({exc})") from None
        return self.record(step, seconds, doc, argv=["twsbr", *argv])

    def record(self, step: str, seconds: float, doc: dict, *, argv=None, line: str | None = None) -> dict:
        entry = {"step": step, "seconds": round(seconds, 2), "line": line or _one_line(step, doc), "result": doc}
        if argv:
            entry["command"] = " ".join(argv)
        self.steps.append(entry)
        self.progress(f"[{len(self.steps)}/{self.total}] {step:<9} {seconds:6.1f} s  {entry['line']}")
        return doc


def _fmt_ci(p: dict) -> str:
    return f"{p['value']:.4g} [{p['ci95'][0]:.4g}, {p['ci95'][1]:.4g}]"


def _one_line(step: str, doc: dict) -> str:
    if step == "log":
        q = doc["quality"]
        return (f"{doc['rows']} rows, {doc['duration']:.0f} s at {doc['rate']:.0f} Hz; "
                f"saturated {100 * q['saturation_fraction']:.1f} %, {q['gaps']} gaps, "
                f"{'ok' if q['ok'] else 'problems: ' + '; '.join(q['problems'])}")
    if step == "identify":
        p = doc["params"]
        return (f"l={_fmt_ci(p['l'])} m, Ku={_fmt_ci(p['Ku'])} N m/count; "
                f"theta 10-step fit {doc['fit']['theta_k10']:.1f} %")
    if step == "tune":
        m = doc["comparison"]["metrics"]["tuned_flc"]["nominal"]
        st = m["settling_time"]
        return f"tuned FLC settles in {st:.2f} s from 0.1 rad, cost {doc['cost']:.4g} (best PD {doc['best_pd']['cost']:.4g})" \
            if st is not None else f"tuned FLC cost {doc['cost']:.4g}"
    if step == "lut":
        return f"{doc['shape'][0]}x{doc['shape'][1]} table, {doc['bytes']} bytes, max error {100 * doc['max_error']:.3f} % of full scale"
    if step == "firmware":
        b = doc["build"]
        return (f"{doc['sketch']}: flash {b['flash']} B, static RAM {b['ram']} B "
                f"({'within' if b['within_limits'] else 'OVER'} the 24 KB / 1 KB limits)")
    if step == "simavr":
        return (f"{doc['ticks'] / 200:.0f} s in simavr: {'balances' if doc['pil_balanced'] else 'does NOT balance'}, "
                f"max |theta - python| {doc['theta_max_abs_diff']:.4f} rad, control step <= "
                f"{doc['control_cycles_max']} cycles, tick <= {doc['tick_cycles_max']} cycles "
                f"({doc['tick_cycles_max'] / 16:.0f} us) (timed with the firmware step)")
    if step == "report":
        return doc["index"]
    return ""


def _write_robot_file(out: Path, meta: dict) -> Path:
    """The robot file a user would write: the measured constants only, and the sensors."""
    from twsbr.plant.params import RobotParams, save_robot

    truth: RobotParams = meta["robot"]
    measured = {k: getattr(truth, k) for k in ("m", "M", "R", "Jw")}
    params = RobotParams().replace(**measured)
    sensors = meta.get("sensors")
    extra = {"sensors": sensors.to_dict()} if sensors is not None and hasattr(sensors, "to_dict") else None
    path = out / "robot.toml"
    save_robot(path, params, extra)
    return path


def _log_step(steps: _Steps, name: str | None) -> tuple[Path, Path, dict]:
    """Step 1: load the bundled log (the ``twsbr log`` output a user would have) and report its quality."""
    from twsbr.datasets import DEFAULT_DATASET, LogQuality, load, names
    from twsbr.datasets.bundled import data_file

    name = name or DEFAULT_DATASET
    if name not in names():
        raise DemoError(f"no bundled dataset {name!r}; bundled: {', '.join(names())}")
    t0 = time.perf_counter()
    df, meta = load(name)
    q = LogQuality.from_dict(df.attrs["quality"])
    doc = {
        "dataset": name,
        "file": str(data_file(name)),
        "rows": q.samples,
        "duration": q.duration,
        "rate": q.rate,
        "excitation": meta.get("excitation"),
        "quality": {
            "ok": q.ok,
            "saturation_fraction": q.saturation,
            "gaps": len(q.gaps),
            "missing_samples": q.missing_samples,
            "falls": len(q.falls),
            "problems": list(q.problems),
        },
    }
    steps.record("log", time.perf_counter() - t0, doc)
    validation = "validation" if "validation" in names() and name != "validation" else name
    return data_file(name), data_file(validation), meta


def run_demo(out, *, dataset: str | None = None, budget: str = "60s", seed: int = 1, firmware: bool = True,
             progress: Callable[[str], None] = _stderr) -> dict:
    """Run the whole workflow on a bundled dataset.

    Parameters
    ----------
    out : path-like
        Output folder (created): ``robot.toml``, ``model.json``,
        ``controller.json``, ``lut.json``, ``firmware/``, ``report/index.html``,
        ``demo.json`` and ``demo.log``.
    dataset : str, optional
        Bundled dataset (default: :data:`twsbr.datasets.DEFAULT_DATASET`).
    budget : str
        Tuning wall-time budget, e.g. ``"60s"``.
    seed : int
        Seed of the tuning (its ensemble, noise and search): the same seed gives the same files.
    firmware : bool
        Build the firmware and run the simavr check (needs the AVR toolchain).
    progress : callable
        Receives one line per step.

    Returns
    -------
    dict
        ``{"steps": [{step, seconds, line, command, result}], "report": path, "seconds": total}``.
    """
    out = Path(out)
    (out / "report").mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    steps = _Steps(out, progress, total=7 if firmware else 5)
    try:
        log, validation, meta = _log_step(steps, dataset)
        robot = _write_robot_file(out, meta)
        steps.command("identify", ["identify", str(log), "--validate", str(validation), "--robot", str(robot),
                                   "-o", str(out / "model.json"), "--report", str(out / "report" / IDENTIFY_REPORT)])
        steps.command("tune", ["tune", str(out / "model.json"), "-o", str(out / "controller.json"),
                               "--seed", str(seed), "--budget", str(budget),
                               "--report", str(out / "report" / TUNE_REPORT)])
        steps.command("lut", ["lut", str(out / "controller.json"), "-o", str(out / "lut.json")])
        if firmware:
            fw = steps.command("firmware", ["firmware", str(out / "lut.json"), "-o", str(out / "firmware"),
                                            "--robot", str(robot), "--build", "--verify"])
            # The same command ran the processor-in-the-loop check: its own line.
            steps.record("simavr", 0.0, fw["verify"], line=_one_line("simavr", fw["verify"]))
        report = steps.command("report", ["report", str(out), "--log", str(log)])
    finally:
        steps.close()
    summary = {
        "dataset": steps.steps[0]["result"]["dataset"],
        "seed": seed,
        "steps": steps.steps,
        "report": report["index"],
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    # demo.json is one of the run's files: the same seed gives the same file,
    # so it keeps every step's result but not the wall-clock times.
    write_json(out / "demo.json", "twsbr.demo", {
        "dataset": summary["dataset"], "seed": seed, "report": summary["report"],
        "steps": [{k: v for k, v in step.items() if k != "seconds"} | {"result": _untimed(step["result"])}
                  for step in summary["steps"]],
    })
    return summary


def _untimed(doc):
    """A step's result without its wall-clock fields (``seconds``, ``timing``, ``elapsed``)."""
    if isinstance(doc, dict):
        return {k: _untimed(v) for k, v in doc.items() if k not in ("seconds", "timing", "elapsed")}
    if isinstance(doc, list):
        return [_untimed(v) for v in doc]
    return doc
