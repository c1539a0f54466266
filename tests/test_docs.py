"""Every fenced Python block of the README and docs/ runs verbatim, in order, one namespace per page,
from the repository root (as a user pastes them after the README's install)."""

import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = ["README.md"] + sorted(os.path.join("docs", f) for f in os.listdir(os.path.join(ROOT, "docs")) if f.endswith(".md"))
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
SLOW = {"docs/training.md", "docs/deploy.md"}  # each trains a tiny run: end to end, in .ci/run


def blocks(page: str) -> list:
    with open(os.path.join(ROOT, page)) as f:
        return BLOCK.findall(f.read())


def test_the_pages_have_snippets_where_a_user_needs_them():
    """The filter on its own, the environment, and loading a policy each have a runnable snippet."""
    have = {p: "\n".join(blocks(p)) for p in PAGES}
    assert "env.reset" in have["docs/env.md"] and "env.step" in have["docs/env.md"]
    assert "nmpc_filter(" in have["docs/safety.md"]
    assert "policy.load(" in have["docs/training.md"]
    assert BLOCK.findall("```python\nx = 1\n```\n") == ["x = 1\n"]  # the extraction itself


@pytest.mark.parametrize("page", [pytest.param(p, marks=pytest.mark.slow) if p in SLOW else p for p in PAGES])
def test_snippets_run_verbatim(page, monkeypatch, tmp_path):
    monkeypatch.chdir(ROOT)
    namespace = {"__name__": "__docs__", "TMP": str(tmp_path)}
    for i, code in enumerate(blocks(page)):
        try:
            exec(compile(code, f"{page}[block {i}]", "exec"), namespace)
        except Exception as e:  # name the page and the block
            raise AssertionError(f"{page}, python block {i}: {type(e).__name__}: {e}") from e
