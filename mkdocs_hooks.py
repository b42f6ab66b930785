"""MkDocs hooks of the tiltd docs site (``hooks:`` in mkdocs.yml).

``<!-- cli-reference -->`` in a page is replaced by the ``--help`` text of every ``tiltd``
command and subcommand, taken from the parser itself (``tiltd.cli.build_parser``), so the
command-line reference cannot drift from the code.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator
from typing import Any

MARKER = "<!-- cli-reference -->"
WIDTH = "100"


def _subcommands(parser: argparse.ArgumentParser) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:              # argparse keeps subparsers only here
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def _walk(parser: argparse.ArgumentParser, prefix: str) -> Iterator[tuple[str, str]]:
    yield prefix, parser.format_help()
    for name, sub in _subcommands(parser):
        yield from _walk(sub, f"{prefix} {name}")


def cli_reference() -> str:
    """The help of every command as Markdown: one heading and one text block each."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH               # argparse wraps to the terminal's width
    try:
        from tiltd.cli import build_parser
        parts = []
        for command, text in _walk(build_parser(), "tiltd"):
            level = "##" if command.count(" ") <= 1 else "###"
            parts.append(f"{level} `{command}`\n\n```text\n{text.rstrip()}\n```\n")
        return "\n".join(parts)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if MARKER in markdown:
        return markdown.replace(MARKER, cli_reference())
    return markdown
