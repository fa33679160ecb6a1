"""Render docs/reference/cli.md, the command-line reference, from the argparse parser of usdhair.cli.

``python -m usdhair.cli_doc`` rewrites it; a test fails when it is stale (after any change to a
command or a flag, run that command again).
"""

import argparse
import sys

from . import cli
from .schema_gen import REPO_ROOT

DOC_PATH = REPO_ROOT / "docs" / "reference" / "cli.md"
REGENERATE = "python -m usdhair.cli_doc"


def _cell(text):
    return " ".join(str(text).split()).replace("|", "\\|")


def _usage(parser):
    fmt = parser.formatter_class(prog=parser.prog, width=10_000)  # one line, whatever the terminal
    fmt.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups, prefix="")
    return fmt.format_help().strip()


def _flag(action):
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    names = ", ".join(f"`{o}`" for o in action.option_strings)
    if action.nargs == 0:
        return names
    value = action.metavar or (("{" + ",".join(map(str, action.choices)) + "}") if action.choices else action.dest.upper())
    return f"{names} `{value}`"


def _help(parser, action):
    text = parser.formatter_class(prog=parser.prog)._expand_help(action) if action.help else ""
    extra = []
    if action.choices and action.metavar:
        extra.append("one of " + ", ".join(f"`{c}`" for c in action.choices))
    if action.nargs == "?" and action.option_strings:
        extra.append("the value is optional")
    if action.required and action.option_strings:
        extra.append("required")
    if action.default not in (None, False, [], argparse.SUPPRESS) and action.option_strings \
            and "default" not in text:
        extra.append(f"default `{action.default}`")
    return _cell("; ".join([text, *extra]) if text else "; ".join(extra))


def _commands(parser):
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    return [(name, helps.get(name, ""), p) for name, p in sub.choices.items()]


def reference_markdown(parser=None):
    """The reference page: the usage line of every command and a table of its arguments."""
    parser = parser or cli._parser()
    lines = ["# Command-line reference", "",
             "Every `usdhair` command and flag, for looking one up. Generated from the argparse parser in "
             f"`usdhair/cli.py` by `{REGENERATE}`; do not edit.", "",
             "`usdhair --version` prints the version. Every command exits 0 on success and 1 with one "
             "`usdhair: error:` line on bad input (`docs/failures.md`).", ""]
    commands = _commands(parser)
    lines += ["| command | what it does |", "|---|---|"]
    lines += [f"| [`{name}`](#usdhair-{name}) | {_cell(text)} |" for name, text, _ in commands]
    for name, text, p in commands:
        said = _cell(text[:1].upper() + text[1:]) + ("." if text and not text.endswith(".") else "")
        lines += ["", f"## usdhair {name}", "", said, "",
                  "```", _usage(p), "```", ""]
        rows = [a for a in p._actions if not isinstance(a, argparse._HelpAction)]
        if rows:
            lines += ["| argument | meaning |", "|---|---|"]
            lines += [f"| {_flag(a)} | {_help(p, a)} |" for a in rows]
    return "\n".join(lines) + "\n"


def main(argv=None):
    DOC_PATH.parent.mkdir(parents=True, exist_ok=True)
    DOC_PATH.write_text(reference_markdown())
    print(DOC_PATH)
    return 0


if __name__ == "__main__":
    sys.exit(main())
