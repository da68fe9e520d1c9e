"""One call from a controller (or an excitation spec) to a built, checked sketch: what ``twsbr firmware`` does.

``make_firmware`` is also the step the demo runs; it returns the JSON-able
summary that ``twsbr firmware --json`` prints.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from twsbr.cli.common import progress, to_jsonable
from twsbr.errors import ParameterError
from twsbr.files import atomic_write_text

__all__ = ["make_firmware", "default_name"]


def default_name(text: str) -> str:
    """A sketch name (C identifier) from a controller name."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", str(text)).strip("_") or "flc"
    name = name if name.startswith("twsbr") else "twsbr_" + name
    return name[:40]


def make_firmware(controller=None, out_dir=".", *, excite: str | None = None, robot=None, name: str | None = None,
                  build: bool = True, arduino: bool = False, verify: bool = False, duration: float = 10.0,
                  max_error: float = 0.01, budget: int = 8192, grid: str = "optimized", program=None,
                  trajectory: bool = False, quiet: bool = False) -> dict[str, Any]:
    """Write the sketch, optionally build it and run it in the loop.

    Parameters
    ----------
    controller : path-like, optional
        Controller file (``twsbr.controller``: its table is compiled) or ``lut.json`` (``twsbr.lut``).
    out_dir : path-like
        Parent folder of the sketch folder.
    excite : str, optional
        Write the identification firmware with this excitation spec instead.
    robot : path-like, optional
        Robot file (``[robot]``, ``[sensors]``, ``[pins]``, ``[firmware]``).
    name : str, optional
        Sketch name.
    build, arduino : bool
        Build with avr-gcc (and arduino-mk).
    verify : bool
        Run ``duration`` seconds in simavr against the Python plant and compare with the Python simulation.
    max_error, budget, grid :
        Table compilation options (controller files).
    program : FixedPointProgram, optional
        A compiled program instead of ``controller``.
    trajectory : bool
        With ``verify``: also return the PIL and Python tilt trajectories (for plots).
    quiet : bool
        No progress lines on stderr.

    Returns
    -------
    dict
        ``sketch``, ``ino``, ``name``, ``core``, ``config``, ``source``, ``files``, and
        ``build`` / ``build_arduino`` / ``verify`` when run. With a build, the same document
        is written to ``<sketch>/build.json``; with ``verify``, ``<sketch>/pil.csv`` holds
        ``t, theta_pil, theta_python, pwm_pil, pwm_python`` for plots.
    """
    from twsbr.firmware.core import BaselineCore
    from twsbr.firmware.generate import firmware_config, write_sketch
    from twsbr.plant.params import load_robot

    say = (lambda msg: None) if quiet else progress
    given = sum(x is not None for x in (controller, excite, program))
    if given != 1:
        raise ParameterError("give exactly one of a controller file, an excitation spec (--excite) or a program")
    params, extra = (None, {})
    if robot:
        params, extra = load_robot(robot)
    named_in_file = "name" in dict(extra.get("firmware", {}))
    if excite is not None:
        from twsbr.datasets.excitation import parse_excitation

        spec = parse_excitation(excite)
        core = BaselineCore(rate=200.0)
        source = {"kind": "identification", "excitation": spec.to_string()}
        default = "twsbr_ident"
    else:
        from twsbr.firmware.lutcore import LutCore, load_core

        if program is not None:
            core, source = LutCore(program), {"kind": "program"}
            cname = (program.controller or {}).get("name") or "flc"
        else:
            say(f"firmware: reading {controller}")
            core, source = load_core(controller, max_error=max_error, budget=budget, grid=grid)
            cname = (core.program.controller or {}).get("name") or Path(controller).stem
        default = default_name(cname)
    over = {"name": name} if name else ({} if named_in_file else {"name": default})
    if excite is not None:
        over["excitation"] = source["excitation"]
    cfg = firmware_config(params, extra, **over)
    folder = write_sketch(out_dir, core, cfg, source=source)
    say(f"firmware: wrote {folder}")
    doc: dict[str, Any] = {"sketch": str(folder), "ino": str(folder / f"{cfg.name}.ino"), "name": cfg.name,
                           "core": core.describe(), "config": cfg.to_dict(), "source": source,
                           # What the generator wrote (not whatever an earlier build left in the folder).
                           "files": sorted([*json.loads((folder / "config.json").read_text(encoding="utf-8"))["files"],
                                            "config.json"])}
    if not (build or arduino or verify):
        return doc
    from twsbr.firmware.build import build_sketch

    res = build_sketch(folder, method="make")
    doc["build"] = {**res.to_dict(), "within_limits": res.within_limits}
    say(f"firmware: avr-gcc build, flash {res.flash} B, static RAM {res.ram} B")
    if arduino:
        res2 = build_sketch(folder, method="arduino-mk")
        doc["build_arduino"] = {**res2.to_dict(), "within_limits": res2.within_limits}
    if verify and res.within_limits:
        from twsbr.firmware.pil import compare, python_reference, run_pil
        from twsbr.plant.params import RobotParams
        from twsbr.plant.sensors import SensorConfig

        plant = params or RobotParams()
        sensors = SensorConfig.from_dict(dict(extra.get("sensors", {})))
        say(f"firmware: processor-in-the-loop, {duration:g} s in simavr")
        pil = run_pil(res.elf, cfg, params=plant, sensors=sensors, duration=duration)
        ref = python_reference(core, cfg, params=plant, sensors=sensors, duration=duration, excitation=pil.r)
        doc["verify"] = compare(pil, ref)
        n = min(len(pil.t), ref.states.shape[1])
        rows = ["t,theta_pil,theta_python,pwm_pil,pwm_python"]
        rows += [f"{pil.t[k]:.3f},{pil.theta[k]:.6f},{ref.states[0, k, 1]:.6f},{int(pil.pwm[k])},{int(ref.u[0, k])}"
                 for k in range(n)]
        atomic_write_text(folder / "pil.csv", "\n".join(rows) + "\n")
        doc["verify"]["csv"] = str(folder / "pil.csv")
        if trajectory:
            doc["verify"]["trajectory"] = {"t": pil.t.tolist(), "theta_pil": pil.theta.tolist(),
                                               "theta_sim": ref.states[0, :len(pil.t), 1].tolist()}
    atomic_write_text(folder / "build.json", json.dumps(to_jsonable(doc), indent=1) + "\n")
    return doc
