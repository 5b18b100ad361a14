"""The README's two commands stay true: CI runs exactly its set-up and test commands."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)][:2]


def test_readme_starts_with_setup_and_test_commands():
    text = (REPO / "README.md").read_text()
    first_block = text.index("```bash")
    assert text[:first_block].count("\n") < 6, "the commands must come first"
    setup, tests = _readme_commands()
    assert "pip install torch==2.13.0 -e '.[test]'" in setup and "dmap-reconstruct" in setup
    assert "pytest" in tests


def test_ci_runs_the_readme_commands():
    setup, tests = _readme_commands()
    ci = (REPO / ".ci" / "run").read_text()
    install = setup.split("&& dmap-reconstruct")[0]
    for part in [p.strip() for p in install.split("&&")]:
        assert part.replace("pip install ", "pip install -q ") in ci or part in ci, part
    test_cmd = tests.split("&&")[-1].strip()
    assert ci.rstrip().splitlines()[-1] == test_cmd
