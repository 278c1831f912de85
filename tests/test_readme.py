"""The README's examples run as printed."""

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def _blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_example_runs(capsys):
    blocks = _blocks()
    assert len(blocks) >= 2
    for code in blocks:
        exec(compile(code, str(README), "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    assert "diverged - diverged: maneuver '3211'" in out
    assert "final coupling: q decoupled" in out
    assert re.search(r"Ma = 24\.\d+ \+- 0\.0\d+ \(converged\)", out)
