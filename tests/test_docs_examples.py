"""Every Python example of the README and the guides runs (the tutorials are executed
by the documentation build). Each file's ``python`` blocks run in order in one
namespace, in a folder holding the bundled scenario files (as ``NAME.toml`` and
``examples/NAME.toml``), as a reader would run them."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

import flexsync

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def blocks(page: Path) -> list[str]:
    return BLOCK.findall(page.read_text())


@pytest.mark.slow
@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p)], ids=lambda p: p.name)
def test_the_examples_of_a_page_run(page, tmp_path, monkeypatch):
    bundled = Path(flexsync.__file__).parent / "examples"
    shutil.copytree(bundled, tmp_path / "examples")
    for toml in bundled.glob("*.toml"):
        shutil.copy(toml, tmp_path / toml.name)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for k, code in enumerate(blocks(page)):
        assert "..." not in code.replace('"..."', ""), f"{page.name} block {k} is not whole"
        exec(compile(code, f"{page.name}[{k}]", "exec"), namespace)  # noqa: S102
    plt.close("all")
