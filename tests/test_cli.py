"""The command line as a whole: every verb answers --help, and the root help is in pipeline order."""

from __future__ import annotations

import re

from typer.testing import CliRunner

from damagemap.cli import VERB_ORDER, app


def test_root_help_lists_verbs_in_pipeline_order():
    run = CliRunner().invoke(app, ["--help"], env={"COLUMNS": "120"})
    assert run.exit_code == 0
    listed = [m.group(1) for m in re.finditer(r"^│ ([a-z][a-z-]+) ", run.output, flags=re.M)]
    known = [v for v in listed if v in VERB_ORDER]
    assert known == [v for v in VERB_ORDER if v in listed] and len(known) == len(VERB_ORDER)


def test_every_verb_answers_help():
    commands = app.registered_commands
    assert {c.name for c in commands} >= set(VERB_ORDER)
    for command in commands:
        run = CliRunner().invoke(app, [command.name, "--help"], env={"COLUMNS": "120"})
        assert run.exit_code == 0, (command.name, run.output)
        assert "Usage:" in run.output
