"""MATLAB Fuzzy Logic Toolbox ``.fis`` files: read and write.

Supported: ``Type='mamdani'`` and ``'sugeno'`` (zero order), two inputs and
one output, ``trimf``/``trapmf`` input and output MFs (shoulders are written
as ``trapmf`` with ``-Inf``/``Inf`` feet and read back as shoulders),
``constant`` Sugeno output MFs, ``AndMethod`` min/prod, ``OrMethod``
max/probor, ``ImpMethod`` min/prod, ``AggMethod`` max and ``DefuzzMethod``
centroid/bisector/mom (Mamdani) or wtaver/wtsum (Sugeno). Rules are the
toolbox's index lines ``i j, k (weight) : connective`` (0: don't care,
negative: NOT, connective 1 = AND, 2 = OR).

>>> from twsbr.fuzzy import read_fis, write_fis    # doctest: +SKIP
>>> fis = read_fis("pd7x7.fis"); u = fis.evaluate(e, de)  # doctest: +SKIP
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from twsbr.errors import FileFormatError, ParameterError
from twsbr.files import atomic_write_text
from twsbr.fuzzy.fis import FIS, Rule, SugenoOutput
from twsbr.fuzzy.sets import MembershipFunction, Variable

__all__ = ["read_fis", "write_fis", "parse_fis", "format_fis"]


def _num(v: float) -> str:
    if math.isinf(v):
        return "Inf" if v > 0 else "-Inf"
    r = repr(float(v))
    return r[:-2] if r.endswith(".0") else r


def _mf_line(i: int, mf: MembershipFunction) -> str:
    a, b, c, d = mf.trapezoid
    if mf.kind == "tri":
        kind, params = "trimf", (a, b, d)
    else:
        kind, params = "trapmf", (a, b, c, d)
    return f"MF{i}='{mf.name}':'{kind}',[{' '.join(_num(p) for p in params)}]"


def format_fis(fis: FIS) -> str:
    """The ``.fis`` text of ``fis``."""
    lines = ["[System]", f"Name='{fis.name}'", f"Type='{fis.kind}'", "Version=2.0", "NumInputs=2",
             "NumOutputs=1", f"NumRules={len(fis.rules)}", f"AndMethod='{fis.and_method}'",
             f"OrMethod='{fis.or_method}'"]
    if fis.kind == "mamdani":
        lines += [f"ImpMethod='{fis.implication}'", f"AggMethod='{fis.aggregation}'"]
    else:
        lines += ["ImpMethod='prod'", "AggMethod='sum'"]
    lines += [f"DefuzzMethod='{fis.defuzz}'", ""]
    for k, var in enumerate(fis.inputs, start=1):
        lines += [f"[Input{k}]", f"Name='{var.name}'", f"Range=[{_num(var.lo)} {_num(var.hi)}]",
                  f"NumMFs={len(var.sets)}"]
        lines += [_mf_line(i, s) for i, s in enumerate(var.sets, start=1)]
        lines.append("")
    out = fis.output
    lines += ["[Output1]", f"Name='{out.name}'", f"Range=[{_num(out.lo)} {_num(out.hi)}]"]
    if isinstance(out, Variable):
        lines.append(f"NumMFs={len(out.sets)}")
        lines += [_mf_line(i, s) for i, s in enumerate(out.sets, start=1)]
    else:
        lines.append(f"NumMFs={len(out.values)}")
        lines += [f"MF{i}='{n}':'constant',[{_num(v)}]" for i, (n, v) in enumerate(zip(out.names, out.values), 1)]
    lines += ["", "[Rules]"]
    for r in fis.rules:
        ants = []
        for idx, neg in zip(r.inputs, r.negate):
            ants.append("0" if idx is None else str(-(idx + 1) if neg else idx + 1))
        conn = 1 if r.connective == "and" else 2
        lines.append(f"{' '.join(ants)}, {r.output + 1} ({_num(r.weight)}) : {conn}")
    return "\n".join(lines) + "\n"


def write_fis(path, fis: FIS) -> None:
    """Write ``fis`` as a MATLAB ``.fis`` file (atomically)."""
    atomic_write_text(path, format_fis(fis))


def _sections(text: str, where: str) -> dict[str, list[str]]:
    sections: dict[str, list[str]] = {}
    current = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("%") or line.startswith("#"):
            continue
        m = re.fullmatch(r"\[(\w+)\]", line)
        if m:
            current = m.group(1)
            if current in sections:
                raise FileFormatError(f"{where}: duplicate section [{current}]")
            sections[current] = []
        elif current is None:
            raise FileFormatError(f"{where}: text before the first [section]: {line!r}")
        else:
            sections[current].append(line)
    return sections


def _keyvals(lines: list[str], where: str) -> dict[str, str]:
    out = {}
    for line in lines:
        if "=" not in line:
            raise FileFormatError(f"{where}: expected KEY=VALUE, got {line!r}")
        k, v = line.split("=", 1)
        v = v.strip()
        if len(v) >= 2 and v[0] == v[-1] == "'":
            v = v[1:-1]
        out[k.strip()] = v
    return out


def _vector(text: str, where: str) -> list[float]:
    t = text.strip()
    if not (t.startswith("[") and t.endswith("]")):
        raise FileFormatError(f"{where}: expected a [vector], got {text!r}")
    items = [s for s in re.split(r"[\s,;]+", t[1:-1].strip()) if s]
    vals = []
    for s in items:
        low = s.lower()
        if low in ("inf", "+inf"):
            vals.append(math.inf)
        elif low == "-inf":
            vals.append(-math.inf)
        else:
            try:
                vals.append(float(s))
            except ValueError:
                raise FileFormatError(f"{where}: not a number {s!r}") from None
    return vals


_MF_RE = re.compile(r"MF(\d+)\s*=\s*'([^']*)'\s*:\s*'([^']*)'\s*,\s*(\[.*\])\s*$")


def _parse_mfs(kv_lines: list[str], n: int, where: str, *, sugeno_out: bool = False):
    found = {}
    for line in kv_lines:
        if not line.startswith("MF"):
            continue
        m = _MF_RE.match(line)
        if not m:
            raise FileFormatError(f"{where}: cannot parse membership function line {line!r}")
        idx = int(m.group(1))
        found[idx] = (m.group(2), m.group(3), _vector(m.group(4), f"{where} MF{idx}"))
    if sorted(found) != list(range(1, n + 1)):
        raise FileFormatError(f"{where}: NumMFs={n} but found MF{sorted(found)}")
    out = []
    for i in range(1, n + 1):
        name, kind, p = found[i]
        if sugeno_out:
            if kind != "constant" or len(p) != 1:
                raise FileFormatError(f"{where} MF{i}: only zero-order Sugeno outputs ('constant', [z]) "
                                      f"are supported, got {kind!r}")
            out.append((name, p[0]))
            continue
        if kind == "trimf" and len(p) == 3:
            a, b, c = p
            if math.isinf(a) or math.isinf(c) or math.isinf(b):
                raise FileFormatError(f"{where} MF{i}: trimf with infinite parameters")
            out.append(MembershipFunction(name, "tri", (a, b, c)))
        elif kind == "trapmf" and len(p) == 4:
            a, b, c, d = p
            if math.isinf(a) and math.isinf(b) and not math.isinf(c) and not math.isinf(d):
                out.append(MembershipFunction(name, "lshoulder", (c, d)))
            elif math.isinf(c) and math.isinf(d) and not math.isinf(a) and not math.isinf(b):
                out.append(MembershipFunction(name, "rshoulder", (a, b)))
            elif any(math.isinf(v) for v in p):
                raise FileFormatError(f"{where} MF{i}: unsupported infinite trapmf parameters {p}")
            else:
                out.append(MembershipFunction(name, "trap", (a, b, c, d)))
        else:
            raise FileFormatError(f"{where} MF{i}: unsupported membership function {kind!r} with {len(p)} "
                                  f"parameters (trimf [a b c] and trapmf [a b c d] are supported)")
    return out


def _int(kv: dict, key: str, where: str) -> int:
    try:
        return int(float(kv[key]))
    except KeyError:
        raise FileFormatError(f"{where}: missing {key}") from None
    except ValueError:
        raise FileFormatError(f"{where}: {key} must be an integer, got {kv[key]!r}") from None


def parse_fis(text: str, *, where: str = "<fis>") -> FIS:
    """Parse ``.fis`` text into a validated :class:`FIS`.

    Raises
    ------
    FileFormatError
        Malformed or unsupported file.
    ParameterError
        A well-formed file describing an invalid system (prefixed with ``where``).
    """
    try:
        return _parse(text, where)
    except ParameterError as exc:
        msg = str(exc)
        raise ParameterError(msg if msg.startswith(where) else f"{where}: {msg}") from None


def _parse(text: str, where: str) -> FIS:
    sec = _sections(text, where)
    if "System" not in sec:
        raise FileFormatError(f"{where}: no [System] section; not a .fis file")
    sysd = _keyvals(sec["System"], f"{where} [System]")
    kind = sysd.get("Type", "mamdani").lower()
    if kind not in ("mamdani", "sugeno"):
        raise FileFormatError(f"{where}: Type={kind!r} is not supported (mamdani or sugeno)")
    if _int(sysd, "NumInputs", where) != 2 or _int(sysd, "NumOutputs", where) != 1:
        raise FileFormatError(f"{where}: only 2-input, 1-output systems are supported")
    inputs = []
    for k in (1, 2):
        name = f"Input{k}"
        if name not in sec:
            raise FileFormatError(f"{where}: missing [{name}]")
        kv = _keyvals([s for s in sec[name] if not s.startswith("MF")], f"{where} [{name}]")
        rng = _vector(kv.get("Range", ""), f"{where} [{name}] Range")
        mfs = _parse_mfs(sec[name], _int(kv, "NumMFs", f"{where} [{name}]"), f"{where} [{name}]")
        if len(rng) != 2:
            raise FileFormatError(f"{where} [{name}]: Range must have 2 numbers")
        inputs.append(Variable(kv.get("Name", f"in{k}"), tuple(rng), tuple(mfs)))
    if "Output1" not in sec:
        raise FileFormatError(f"{where}: missing [Output1]")
    kv = _keyvals([s for s in sec["Output1"] if not s.startswith("MF")], f"{where} [Output1]")
    rng = _vector(kv.get("Range", ""), f"{where} [Output1] Range")
    if len(rng) != 2:
        raise FileFormatError(f"{where} [Output1]: Range must have 2 numbers")
    nmf = _int(kv, "NumMFs", f"{where} [Output1]")
    oname = kv.get("Name", "out")
    if kind == "mamdani":
        output = Variable(oname, tuple(rng), tuple(_parse_mfs(sec["Output1"], nmf, f"{where} [Output1]")))
    else:
        consts = _parse_mfs(sec["Output1"], nmf, f"{where} [Output1]", sugeno_out=True)
        output = SugenoOutput(oname, tuple(rng), tuple(c[0] for c in consts), tuple(c[1] for c in consts))
    rules = []
    for line in sec.get("Rules", []):
        m = re.fullmatch(r"(.*?)\(\s*([^)]*)\)\s*:\s*(\d+)", line)
        if not m:
            raise FileFormatError(f"{where} [Rules]: cannot parse rule {line!r}")
        nums = [s for s in re.split(r"[\s,]+", m.group(1).strip()) if s]
        if len(nums) != 3:
            raise FileFormatError(f"{where} [Rules]: rule {line!r} needs 2 antecedents and 1 consequent")
        try:
            ia, ib, ic = (int(float(s)) for s in nums)
            weight = float(m.group(2))
        except ValueError:
            raise FileFormatError(f"{where} [Rules]: rule {line!r} has non-numeric fields") from None
        conn = {"1": "and", "2": "or"}.get(m.group(3))
        if conn is None:
            raise FileFormatError(f"{where} [Rules]: rule {line!r}: connective must be 1 (AND) or 2 (OR)")
        if ic <= 0:
            raise FileFormatError(f"{where} [Rules]: rule {line!r}: consequent must be a positive set index")
        ins = tuple(None if i == 0 else abs(i) - 1 for i in (ia, ib))
        neg = (ia < 0, ib < 0)
        rules.append(Rule(inputs=ins, output=ic - 1, weight=weight, connective=conn, negate=neg))
    n_rules = sysd.get("NumRules")
    if n_rules is not None and int(float(n_rules)) != len(rules):
        raise FileFormatError(f"{where}: NumRules={n_rules} but {len(rules)} rules listed")
    methods = {"and_method": sysd.get("AndMethod", "min"), "or_method": sysd.get("OrMethod", "max"),
               "defuzz": sysd.get("DefuzzMethod", "centroid" if kind == "mamdani" else "wtaver")}
    if kind == "mamdani":
        methods["implication"] = sysd.get("ImpMethod", "min")
        methods["aggregation"] = sysd.get("AggMethod", "max")
    return FIS(name=sysd.get("Name", "fis"), kind=kind, inputs=tuple(inputs), output=output,
               rules=tuple(rules), **methods)


def read_fis(path) -> FIS:
    """Read a MATLAB ``.fis`` file into a validated :class:`FIS`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({exc})") from None
    return parse_fis(text, where=str(path))

