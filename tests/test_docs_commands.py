"""The docs' commands are the CLI's: every ``damagemap VERB`` that README.md and docs/ show exists and
takes the options shown (docs/benchmarks.md is collected from docs/benchmarks/, which is read)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer

from damagemap.cli import app

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "benchmarks").glob("*.md"))]
# a command runs to the end of its code span: a backtick, a table cell's bar, a comment or "&&"
COMMAND = re.compile(r"damagemap ((?:[a-z][a-z-]*)(?: [a-z][a-z-]*)?)([^`|#&\n]*)")


def _commands(path: Path) -> list[tuple[str, str, str]]:
    """(where, "VERB [SUB]", the rest) of each ``damagemap`` command in a code block or span of ``path``."""
    found = []
    in_code = False
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.startswith("```"):
            in_code = not in_code
            continue
        spans = [line] if in_code else re.findall(r"`([^`]*)`", line.replace("\\|", "|"))
        for span in spans:
            for match in COMMAND.finditer(span):
                if not match.group(1).startswith("VERB"):  # "damagemap VERB --help", the placeholder
                    found.append((f"{path.relative_to(ROOT)}:{number}", match.group(1), match.group(2)))
    return found


def _command(words: str):
    """The click command a README's ``damagemap VERB [SUB]`` names, and the part of ``words`` it used."""
    group = typer.main.get_command(app)
    verb, _, rest = words.partition(" ")
    cmd = group.commands.get(verb)
    if rest in getattr(cmd, "commands", {}):  # a group (typer vendors its own click)
        return cmd.commands[rest], words
    return cmd, verb


def _options(cmd) -> set[str]:
    return {o for p in cmd.params for o in (*p.opts, *p.secondary_opts) if o.startswith("--")} | {"--help"}


COMMANDS = [c for path in DOCS if path.name != "benchmarks.md" for c in _commands(path)]


def test_the_readme_shows_the_main_verbs():
    verbs = {_command(words)[1].split()[0] for _, words, _ in _commands(ROOT / "README.md")}
    assert {"demo", "extract", "sfm", "segment", "train", "import-cameras"} <= verbs, verbs


@pytest.mark.parametrize("where, words, args", COMMANDS, ids=[w for w, _, _ in COMMANDS])
def test_a_documented_command_takes_the_options_it_shows(where, words, args):
    cmd, used = _command(words)
    assert cmd is not None, f"{where}: no verb {words.split()[0]!r}"
    args = words[len(used):] + args
    unknown = sorted(set(re.findall(r"(?<![\w-])--[a-z0-9][a-z0-9-]*", args)) - _options(cmd))
    assert not unknown, f"{where}: `damagemap {used}` takes no {', '.join(unknown)}"


def _all_commands(cmd, name="damagemap"):
    yield name, cmd
    for sub_name, sub in getattr(cmd, "commands", {}).items():
        yield from _all_commands(sub, f"{name} {sub_name}")


def test_help_texts_hold_no_rich_markup():
    """typer renders help through rich, which swallows "[default: x]" as a markup tag."""
    texts = [(name, cmd.help) for name, cmd in _all_commands(typer.main.get_command(app))]
    texts += [(f"{name} {p.opts[0] if getattr(p, 'opts', None) else p.name}", getattr(p, "help", None))
              for name, cmd in _all_commands(typer.main.get_command(app)) for p in cmd.params]
    bad = [f"{where}: {text!r}" for where, text in texts if text and re.search(r"\[/?[a-zA-Z#]", text)]
    assert not bad, bad
