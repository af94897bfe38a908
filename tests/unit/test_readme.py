"""The README is the front door: short, its two first commands exactly those that tests/e2e/test_install.py and
.ci/run rely on, and every relative link in it and in docs/ resolving to a file of the checkout."""

import re
from urllib.parse import unquote

import pytest

from conftest import REPO

README = REPO / "README.md"
MAIN = ("python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && pip install -e . && "
        "qdffdt-bench run --suite toy --task stitch --variant qdffdt --preset smoke")
TESTS = ("python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && pip install -e \".[dev]\" && "
         "nox --no-venv -s tests")  # the venv just made holds .[dev]: no second install (issue 43)
FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)
CODE_SPAN = re.compile(r"(`+).+?\1", re.S)
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def documents():
    return [README, *sorted((REPO / "docs").rglob("*.md"))]


def relative_links(text: str) -> list[str]:
    """Targets of the inline markdown links and images in ``text``, outside code, that point into the checkout."""
    text = CODE_SPAN.sub("", FENCE.sub("", text))
    targets = [unquote(m.group(1)) for m in LINK.finditer(text)]
    return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t, re.I) and not t.startswith("#")]


def test_the_readme_is_at_most_250_lines():
    n = len(README.read_text().splitlines())
    assert n <= 250, f"README.md has {n} lines"


def test_the_readmes_first_code_blocks_are_the_two_commands():
    text = README.read_text()
    blocks = re.findall(r"^```(\w*)\n(.*?)^```", text, re.S | re.M)
    assert [b[1] for b in blocks[:2]] == [MAIN + "\n", TESTS + "\n"]
    assert text.splitlines()[2:8] == ["```bash", MAIN, "```", "```bash", TESTS, "```"]


def test_relative_links_are_found_outside_code():
    text = "[a](docs/a.md) ![b](img/b.png \"t\") [c](https://x.org) [d](#e) `[f](g.md)`\n```\n[h](i.md)\n```\n"
    assert relative_links(text) == ["docs/a.md", "img/b.png"]


@pytest.mark.parametrize("doc", documents(), ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(doc):
    missing = []
    for target in relative_links(doc.read_text()):
        path = (doc.parent / target.split("#", 1)[0]).resolve()
        if not path.exists() or not path.is_relative_to(REPO):
            missing.append(target)
    assert not missing, f"{doc.relative_to(REPO)}: links to nothing: {missing}"
