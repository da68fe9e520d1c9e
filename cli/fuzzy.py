"""``twsbr fuzzy``: create, inspect, plot, export and import fuzzy controller descriptions."""

from __future__ import annotations

import argparse
import sys

from twsbr.cli.common import emit_json, parse_assignments
from twsbr.errors import ParameterError

__all__ = ["HELP", "add_arguments", "run"]

HELP = "create, show, plot, export (.fis) and import fuzzy controller descriptions"

_GAIN_KEYS = ("Kp", "Kd", "Ki", "Ku", "full_scale", "de_tau", "integral_limit", "rate")
_SPEED_KEYS = ("Kv", "Kx", "tau", "limit")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    p = sub.add_parser("new", help="a controller file from a preset")
    p.add_argument("--preset", required=True, choices=("paper", "pd7x7", "sugeno7x7"))
    p.add_argument("--set", dest="assign", action="append", metavar="K=V",
                   help="override gains, e.g. Kp=900,Kd=45,Kv=400 (Kv, Kx, tau, limit: speed path)")
    p.add_argument("-o", "--output", required=True, help="controller file to write (JSON)")
    p.add_argument("--json", action="store_true", help="print the description as JSON")
    p = sub.add_parser("show", help="gains, sets and rule table of a controller file")
    p.add_argument("controller")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("plot", help="membership functions, control surface, rule table, LUT error map")
    p.add_argument("controller")
    p.add_argument("--lut", help="lookup-table file for the error map (default: compile one)")
    p.add_argument("--no-lut", action="store_true", help="skip the LUT error map")
    p.add_argument("-o", "--output", required=True, help="PNG file")
    p = sub.add_parser("export", help="export the FIS (MATLAB .fis) or the description (JSON)")
    p.add_argument("controller")
    p.add_argument("--format", choices=("fis", "json"), default="fis")
    p.add_argument("-o", "--output", required=True)
    p = sub.add_parser("import", help="a controller file from a MATLAB .fis FIS")
    p.add_argument("fis")
    p.add_argument("--gains", choices=("paper", "pd7x7", "sugeno7x7"), default="pd7x7",
                   help="preset whose gains and paths go around the imported FIS (default pd7x7)")
    p.add_argument("--set", dest="assign", action="append", metavar="K=V", help="override gains")
    p.add_argument("-o", "--output", required=True, help="controller file to write (JSON)")
    p.add_argument("--json", action="store_true")


def _apply(desc, assign):
    kv = parse_assignments(assign, what="--set")
    top, speed = {}, {}
    for k, v in kv.items():
        try:
            val = float(v)
        except ValueError:
            raise ParameterError(f"--set {k}: not a number {v!r}") from None
        if k in _GAIN_KEYS:
            top[k] = val
        elif k in _SPEED_KEYS:
            speed[k] = val
        else:
            raise ParameterError(f"--set: unknown key {k!r} (choose from {', '.join(_GAIN_KEYS + _SPEED_KEYS)})")
    if speed:
        top["speed"] = speed
    return desc.replace(**top) if top else desc


def _summary(desc) -> dict:
    fis = desc.fis
    out = {"name": desc.name, "type": fis.kind, "Kp": desc.Kp, "Kd": desc.Kd, "Ki": desc.Ki, "Ku": desc.Ku,
           "full_scale": desc.full_scale, "de_source": desc.de_source, "speed": desc.speed.to_dict(),
           "integral_limit": desc.integral_limit, "anti_windup": desc.anti_windup, "rate": desc.rate,
           "methods": {"and": fis.and_method, "or": fis.or_method, "implication": fis.implication,
                       "aggregation": fis.aggregation, "defuzz": fis.defuzz},
           "inputs": [v.to_dict() for v in fis.inputs], "output": fis.output.to_dict(),
           "rules": len(fis.rules)}
    table = fis.rule_table()
    if table is not None:
        out["rule_table"] = table.tolist()
    return out


def _print_show(desc) -> None:
    fis = desc.fis
    w = sys.stdout.write
    w(f"controller {desc.name!r}: {fis.kind} {len(fis.inputs[0].sets)}x{len(fis.inputs[1].sets)}, "
      f"{len(fis.rules)} rules\n")
    w(f"  u = clip(Ku S FIS(sat(Kp e/S), sat(Kd de/S)) + Ki int(e) + speed path, +-255), S = {desc.full_scale:g}\n")
    w(f"  Kp = {desc.Kp:g} counts/rad   Kd = {desc.Kd:g} counts/(rad/s)   Ki = {desc.Ki:g} counts/(rad s)   "
      f"Ku = {desc.Ku:g}\n")
    sp = desc.speed
    w(f"  de source: {desc.de_source}; integral limit {desc.integral_limit:g} counts ({desc.anti_windup}); "
      f"speed path: " + (f"Kv = {sp.Kv:g} counts/(m/s), Kx = {sp.Kx:g} counts/m, tau = {sp.tau:g} s, "
                         f"limit {sp.limit:g}\n" if sp.enabled else "off\n"))
    w(f"  methods: AND {fis.and_method}, OR {fis.or_method}"
      + (f", implication {fis.implication}, aggregation {fis.aggregation}" if fis.kind == "mamdani" else "")
      + f", defuzzification {fis.defuzz}\n")
    if desc.notes:
        w(f"  notes: {desc.notes}\n")
    for var in fis.inputs + ((fis.output,) if fis.kind == "mamdani" else ()):
        w(f"  {var.name} on [{var.lo:g}, {var.hi:g}]:\n")
        for s in var.sets:
            w(f"    {s.name:>4} {s.kind:<9} {' '.join(f'{p:.4g}' for p in s.params)}\n")
    if fis.kind == "sugeno":
        w(f"  {fis.output.name} constants: " + ", ".join(f"{n}={v:.4g}" for n, v in
                                                           zip(fis.output.names, fis.output.values)) + "\n")
    table = fis.rule_table()
    if table is not None:
        names = [s.name for s in fis.output.sets] if fis.kind == "mamdani" else list(fis.output.names)
        w("  rule table (rows: e, columns: de):\n")
        w("        " + " ".join(f"{s.name:>4}" for s in fis.inputs[1].sets) + "\n")
        for i, s in enumerate(fis.inputs[0].sets):
            w(f"    {s.name:>3} " + " ".join(f"{names[k]:>4}" for k in table[i]) + "\n")
    else:
        w(f"  {len(fis.rules)} rules (not a full table)\n")


def run(args: argparse.Namespace) -> int:
    from twsbr.files import atomic_write_text
    from twsbr.fuzzy.description import ControllerDescription, load_controller, save_controller
    from twsbr.fuzzy.fis_format import format_fis, read_fis
    from twsbr.fuzzy.presets import preset

    if args.action == "new":
        desc = _apply(preset(args.preset), args.assign)
        save_controller(args.output, desc)
        if args.json:
            emit_json({"output": args.output, "controller": desc.to_dict()})
        else:
            print(f"wrote {args.output}: preset {args.preset}, Kp={desc.Kp:g} Kd={desc.Kd:g} Ki={desc.Ki:g} "
                  f"Ku={desc.Ku:g}")
        return 0
    if args.action == "show":
        desc = load_controller(args.controller)
        if args.json:
            emit_json(_summary(desc))
        else:
            _print_show(desc)
        return 0
    if args.action == "plot":
        from twsbr.fuzzy.plot import plot_controller

        desc = load_controller(args.controller)
        lut = None
        if args.lut:
            from twsbr.fuzzy.fixed_point import load_program

            lut = load_program(args.lut).lut
        elif not args.no_lut:
            from twsbr.fuzzy.lut import compile_lut

            lut, _ = compile_lut(desc)
        plot_controller(desc, args.output, lut=lut)
        print(f"wrote {args.output}")
        return 0
    if args.action == "export":
        desc = load_controller(args.controller)
        if args.format == "fis":
            atomic_write_text(args.output, format_fis(desc.fis))
        else:
            import json

            atomic_write_text(args.output, json.dumps(desc.to_dict(), indent=1) + "\n")
        print(f"wrote {args.output} ({args.format})")
        return 0
    if args.action == "import":
        fis = read_fis(args.fis)
        base = preset(args.gains)
        desc = _apply(ControllerDescription(**{**{k: getattr(base, k) for k in base.__dataclass_fields__},
                                               "fis": fis, "name": fis.name,
                                               "notes": f"imported from {args.fis}"}), args.assign)
        save_controller(args.output, desc)
        if args.json:
            emit_json({"output": args.output, "controller": desc.to_dict()})
        else:
            print(f"wrote {args.output}: {fis.kind} FIS {fis.name!r} with the {args.gains} gains")
        return 0
    raise ParameterError(f"unknown action {args.action!r}")
