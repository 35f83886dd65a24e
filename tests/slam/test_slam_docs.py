"""docs/slam.md's "Your own data" example runs as written."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "slam.md"


def _section_code(heading: str) -> str:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(f"\n## {heading}\n")
    end = text.find("\n## ", start + 1)
    blocks = re.findall(r"```python\n(.*?)```", text[start:end], flags=re.S)
    assert len(blocks) == 1, f"{heading}: {len(blocks)} python blocks"
    return blocks[0]


def test_your_own_data_runs(capsys) -> None:  # type: ignore[no-untyped-def]
    code = _section_code("Your own data")
    namespace: dict[str, object] = {"__name__": "__doc_example__"}
    exec(compile(code, f"{DOC}:Your own data", "exec"), namespace)
    out = capsys.readouterr().out
    assert out.startswith("5 landmarks, {'tp': ") and "'fp': 0" in out
    score = namespace["score"]
    assert score.ate_aligned.rmse_m < 0.3  # type: ignore[attr-defined]
    assert 0.6 < score.nis_joint.mean_per_dof < 1.4  # type: ignore[attr-defined]
