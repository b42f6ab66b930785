"""The user's README and the docs site: the site builds strictly, the README stays short and
undated, its commands are the ones CI runs, and the configuration reference covers the code."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
import typing
from pathlib import Path

import yaml

from tiltd.config import DaemonConfig, MotorSection

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = ROOT / "docs"

MONTHS = "Jan|Feb|Mar|Apr|May|Jun|Jul|Aug|Sep|Oct|Nov|Dec"
DATED = re.compile(
    rf"\b\d{{1,2}} ({MONTHS})[a-z]*\b"          # 21 Dec, 3 March
    rf"|\b({MONTHS})[a-z]* \d{{1,2}}\b"          # Dec 21
    r"|\b\d{4}-\d{2}-\d{2}\b"                    # 2026-12-21
    r"|\b\d{1,2}:\d{2}(:\d{2})? ?(UTC|Z)?\b"     # 17:55, 17:55 UTC
)


def test_mkdocs_build_strict(tmp_path: Path) -> None:
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                          "--site-dir", str(tmp_path / "site")],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
                         check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    assert (tmp_path / "site" / "index.html").is_file()
    cli = (tmp_path / "site" / "cli" / "index.html").read_text(encoding="utf-8")
    assert "usage: tiltd run" in cli and "usage: tiltd sim campaign" in cli


def _nav_pages(nav: object) -> set[str]:
    if isinstance(nav, str):
        return {nav}
    if isinstance(nav, list):
        return set().union(*(_nav_pages(n) for n in nav)) if nav else set()
    if isinstance(nav, dict):
        return set().union(*(_nav_pages(v) for v in nav.values()))
    return set()


def _load_mkdocs_yml() -> dict[str, typing.Any]:
    class Loader(yaml.SafeLoader):
        pass

    # mkdocs.yml may carry !ENV / !!python tags; they are not needed here
    Loader.add_multi_constructor("", lambda loader, suffix, node: None)
    return yaml.load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"), Loader=Loader)


def test_every_page_is_in_the_nav() -> None:
    nav = _nav_pages(_load_mkdocs_yml()["nav"])
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    missing = sorted(pages - nav)
    assert not missing, f"docs pages not reachable from the nav (add them to mkdocs.yml): {missing}"
    assert not sorted(nav - pages), "nav names pages that do not exist"


def test_readme_is_short_and_undated() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines (at most 200; depth goes to docs/)"
    dated = [f"{i}: {line}" for i, line in enumerate(lines, 1) if DATED.search(line)]
    assert not dated, f"README.md carries dates or times (measurements go to docs/results/): {dated}"


def test_readme_commands_are_what_ci_runs() -> None:
    text = README.read_text(encoding="utf-8")
    blocks = re.findall(r"```sh\n(.*?)```", text, re.DOTALL)
    commands = [ln for ln in blocks[0].splitlines() if ln and not ln.startswith("#")]
    assert commands[0] == 'pip install ".[sim]" && tiltd demo --lockstep'
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert commands[1] in ci, f".ci/run must run the README's test command {commands[1]!r}"


def test_readme_links_exist() -> None:
    text = README.read_text(encoding="utf-8")
    targets = [t for t in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text) if "://" not in t]
    assert targets
    missing = [t for t in targets if not (ROOT / t).exists()]
    assert not missing, missing


def _fields(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def test_configuration_reference_covers_every_field() -> None:
    page = (DOCS / "configuration.md").read_text(encoding="utf-8")
    sections = re.split(r"^## ", page, flags=re.MULTILINE)
    by_heading = {s.split("\n", 1)[0].strip(): s for s in sections}
    hints = typing.get_type_hints(DaemonConfig)
    missing = []
    for f in dataclasses.fields(DaemonConfig):
        if f.name == "motors":
            heading, cls = "`[[motors]]`", MotorSection
        else:
            heading, cls = f"`[{f.name.replace('_', '.')}]`", hints[f.name]   # sim_faults: [sim.faults]
        body = by_heading.get(heading)
        if body is None:
            missing.append(f"section {heading}")
            continue
        missing += [f"{heading} {name}" for name in _fields(cls) if f"| `{name}` |" not in body]
    assert not missing, f"docs/configuration.md lacks: {missing}"


def test_results_pages_say_when_and_where() -> None:
    for page in sorted((DOCS / "results").glob("*.md")):
        if page.name == "index.md":
            continue
        text = page.read_text(encoding="utf-8")
        assert re.search(r"\b\d{1,2} (" + MONTHS + r")[a-z]* \d{4}\b", text), \
            f"{page.name}: no date of measurement"
        assert re.search(r"machine", text, re.IGNORECASE), f"{page.name}: no machine"


def _documented_graph() -> dict[str, set[str]]:
    """The import graph written in docs/ARCHITECTURE.md ("tiltd.x -> a, b" lines)."""
    text = (DOCS / "ARCHITECTURE.md").read_text(encoding="utf-8")
    block = text.split("## Which way imports go", 1)[1].split("```text\n", 1)[1].split("```", 1)[0]
    graph: dict[str, set[str]] = {}
    node = ""
    for line in block.splitlines():
        if "->" in line:
            node, rhs = (part.strip() for part in line.split("->", 1))
            graph[node] = set()
        else:
            rhs = line.strip()
        for name in re.sub(r"\([^)]*\)", "", rhs).split(","):
            name = name.strip()
            if name:
                graph[node].add(name if name.startswith("tiltd") else f"tiltd.{name}")
    return graph


def test_architecture_import_graph_matches_the_code() -> None:
    sys.path.insert(0, str(ROOT))
    from tests.house.test_layout import _package_graph

    code = {k: set(v) for k, v in _package_graph().items() if k != "tiltd.__main__"}
    documented = _documented_graph()
    nodes = set(code) | set(documented)
    wrong = {n: {"code": sorted(code.get(n, ())), "docs": sorted(documented.get(n, ()))}
             for n in sorted(nodes) if code.get(n, set()) != documented.get(n, set())}
    assert not wrong, f"docs/ARCHITECTURE.md's import graph differs from the code: {wrong}"


def test_architecture_names_every_module() -> None:
    text = (DOCS / "ARCHITECTURE.md").read_text(encoding="utf-8")
    block = text.split("## Packages", 1)[1].split("```text\n", 1)[1].split("```", 1)[0]
    words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", block))
    modules = sorted(p for d in ("tiltd", "sim") for p in (ROOT / d).rglob("*.py")
                     if p.stem not in ("__init__", "__main__"))
    missing = [str(p.relative_to(ROOT)) for p in modules if p.stem not in words]
    assert not missing, f"docs/ARCHITECTURE.md's package map does not name: {missing}"
