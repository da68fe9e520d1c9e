"""The documentation that is generated from the code is up to date."""

from pathlib import Path

from twsbr.cli.reference import render_reference

ROOT = Path(__file__).resolve().parents[1]


def test_cli_reference_is_generated_from_the_parsers():
    committed = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert committed == render_reference(), "docs/cli.md is stale: run python -m twsbr.cli.reference -o docs/cli.md"


def test_readme_shows_the_two_commands():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "make demo" in readme and "make test" in readme
