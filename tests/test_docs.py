"""The documentation: a short README that links its pages, every page on the site, every module in
the API reference, and links that point at files that exist. (The site itself is built with every
warning an error, and opened in Chromium, by ``.ci/run``.)"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README_MAX_LINES = 300
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^```.*?^```", re.M | re.S)


# Modules that need a dependency the docs venv cannot have: fovit_robot.lerobot imports LeRobot
# (Python >= 3.12; the site is built in the README's venv). docs/lerobot.md describes them.
NOT_IN_API = ("fovit_robot.lerobot",)


def _modules() -> list[str]:
    """Every public module of both packages (no ``__main__``, no ``_private`` module, none of
    :data:`NOT_IN_API`)."""
    names = []
    for package in ("fovit", "fovit_robot"):
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__main__" or (parts[-1].startswith("_") and parts[-1] != "__init__"):
                continue
            if ".".join(parts).startswith(NOT_IN_API):
                continue
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def _toctree(page: Path) -> list[str]:
    """The entries of every ``{toctree}`` block of a MyST page."""
    entries = []
    for block in re.findall(r"^```\{toctree\}\n(.*?)^```", page.read_text(), re.M | re.S):
        entries += [line for line in block.splitlines() if line and not line.startswith(":")]
    return entries


def _links(path: Path) -> list[str]:
    """Relative link targets of a Markdown file, outside code blocks."""
    text = _FENCE.sub("", path.read_text())
    return [
        target
        for target in _LINK.findall(text)
        if not re.match(r"^[a-z]+:", target) and not target.startswith("#")
    ]


def test_readme_is_short_and_keeps_the_two_commands_first() -> None:
    readme = (ROOT / "README.md").read_text()
    lines = readme.splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines (at most {README_MAX_LINES}): move reference material "
        "to a page under docs/ and link it"
    )
    first_block = readme.split("```bash\n", 1)[1].split("\n```", 1)[0].splitlines()
    assert len(first_block) == 2 and first_block[0].startswith("pip install -e . && ")


def test_every_module_is_in_the_api_reference_once() -> None:
    documented: list[str] = []
    for page in sorted((DOCS / "api").glob("*.rst")):
        documented += re.findall(r"^\.\. automodule:: (\S+)$", page.read_text(), re.M)
    modules = _modules()
    missing = sorted(set(modules) - set(documented))
    assert not missing, f"modules missing from docs/api/*.rst: {missing}"
    assert not sorted(set(documented) - set(modules)), "docs/api names modules that do not exist"
    assert len(documented) == len(set(documented)), "a module is documented twice"
    api_pages = {page.stem for page in (DOCS / "api").glob("*.rst")}
    assert set(_toctree(DOCS / "api" / "index.md")) == api_pages


def test_every_page_is_on_the_site() -> None:
    pages = {
        str(page.relative_to(DOCS).with_suffix(""))
        for page in DOCS.rglob("*.md")
        if "_build" not in page.parts and page.parent.name != "api"
    }
    assert pages - {"index"} == set(_toctree(DOCS / "index.md")) - {"api/index"}


def test_relative_links_point_at_files_that_exist() -> None:
    broken = []
    for path in [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]:
        for target in _links(path):
            file = target.split("#", 1)[0]
            if file and not (path.parent / file).exists():
                broken.append(f"{path.relative_to(ROOT)}: {target}")
    assert not broken, "links to files that do not exist:\n" + "\n".join(broken)


def test_the_readme_links_a_page_for_every_job() -> None:
    readme = (ROOT / "README.md").read_text()
    linked = {target for target in _links(ROOT / "README.md") if target.startswith("docs/")}
    for page in ("patterns", "foveation", "profiling", "mae", "timm", "lerobot", "table3"):
        assert f"docs/{page}.md" in linked, f"the README does not link docs/{page}.md"
    assert "## Where things live" in readme
