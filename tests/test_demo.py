"""``twsbr demo`` runs the whole workflow, and its report renders in a real browser."""

from __future__ import annotations

import contextlib
import io
import json
import os

import pytest

from twsbr.cli.main import main

from browser import chromium_path, image_status


def _need_chromium():
    if chromium_path() is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is missing in CI (make test installs it: apt-get install chromium)")
        pytest.skip("chromium not installed (apt-get install chromium)")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["demo", "--out", str(out), "--budget", "25s", "--seed", "3", "--json"])
    assert code == 0, stderr.getvalue()[-2000:]
    return out, json.loads(stdout.getvalue()), stderr.getvalue()


@pytest.mark.slow
def test_demo_runs_every_step_and_writes_every_artifact(demo):
    out, summary, stderr = demo
    steps = [s["step"] for s in summary["steps"]]
    assert steps == ["log", "identify", "tune", "lut", "firmware", "simavr", "report"]
    # One progress line per step on stderr.
    lines = [ln for ln in stderr.splitlines() if ln.startswith("[")]
    assert len(lines) == len(steps)
    for name in ("robot.toml", "model.json", "controller.json", "lut.json", "demo.json", "report/index.html"):
        assert (out / name).exists(), name
    sketches = list((out / "firmware").glob("*/*.ino"))
    assert len(sketches) == 1
    assert list((out / "firmware").glob("*/build/*.hex"))
    by_step = {s["step"]: s["result"] for s in summary["steps"]}
    assert by_step["identify"]["fit"]["theta_k10"] >= 90.0
    assert by_step["lut"]["met"] is True
    assert by_step["firmware"]["build"]["within_limits"] is True
    assert by_step["simavr"]["pil_balanced"] is True
    assert by_step["simavr"]["within_tolerance"] is True


@pytest.mark.slow
def test_demo_report_images_all_load_offline_in_chromium(demo):
    _need_chromium()
    out, summary, _ = demo
    status = image_status(out / "report" / "index.html")
    assert status["images"], "the report has no images"
    broken = [i["src"][:60] for i in status["images"] if not i["ok"]]
    assert not broken, f"images that did not load: {broken}"
    assert status["external"] == [], "the report must not reference remote assets"
    # Plots for every part the issue lists.
    html = (out / "report" / "index.html").read_text(encoding="utf-8")
    for section in ("log", "identification", "controller", "comparison", "firmware"):
        assert f"id='{section}'" in html
    assert "pil_" in html, "the processor-in-the-loop plot is missing"


def _digests(folder):
    import hashlib

    skip = {".o", ".d", ".a", ".elf", ".map", ".lst", ".log"}
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix not in skip and p.name != "demo.log":
            out[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.mark.slow
def test_rerunning_the_demo_with_the_same_seed_gives_the_same_files(demo):
    out, _, _ = demo
    before = _digests(out)
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["demo", "--out", str(out), "--budget", "25s", "--seed", "3", "--json"])
    assert code == 0, stderr.getvalue()[-2000:]
    after = _digests(out)
    assert after.keys() == before.keys()
    changed = [name for name in before if before[name] != after[name]]
    assert not changed, f"files that differ between two runs with the same seed: {changed}"
