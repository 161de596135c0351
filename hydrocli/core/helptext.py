"""How the CLI's help reads: plain text through click's formatter (typer's rich markup read an
option's ``[default: ...]`` as a style tag and dropped it, and kept the docstrings' line
breaks), wrapped to the terminal up to ``MAX_WIDTH`` columns.

``polish(app)`` (once per typer app, after its commands are registered) makes each command's
help from its docstring with:

* its example blocks (indented paragraphs) kept as written: a command line is never broken
  across two lines, so the first line copied runs what the example says (click's ``\\b``);
* its first paragraph, whole, as the line in its group's command list (click cut it at the
  width with "...").

``HelpGroup``: a group called bare (``hydroservo``, ``hydroservo sweep``) prints its help on
stdout and exits 2 (click's own way prints it on stderr: ``hydroservo | less`` showed nothing).

``one_line_usage_errors()``: what click refuses itself (an unknown option, a value out of an
option's range, a missing argument) is one line on stderr, exit 2, as every other refusal:
``error: Invalid value for '--workers' / '-j': 0 is not in the range x>=1. (see 'hydroservo
sweep run -h')``, not click's usage block.
"""

from __future__ import annotations

import inspect
import re

import typer
from typer.core import TyperGroup

#: help is wrapped to the terminal's width, up to this many columns (click stops at 80)
MAX_WIDTH = 120

#: the context settings of every hydroservo app: -h too, and the width above
CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": MAX_WIDTH}


class HelpGroup(TyperGroup):
    def parse_args(self, ctx, args):
        if not args and self.no_args_is_help and not ctx.resilient_parsing:
            typer.echo(ctx.get_help(), color=ctx.color)
            ctx.exit(2)
        return super().parse_args(ctx, args)


#: a one-line paragraph "Example:  hydroservo ..." (its command shown as a block of its own)
_INLINE = re.compile(r"^(Examples?:|Start with:)\s{2,}(hydroservo\b.*)$", re.S)


def keep_examples(doc: str) -> str:
    """``doc`` (a docstring) with click's no-rewrap mark before each paragraph whose lines are
    all indented (the examples); an example written on the line of its "Example:" gets a block
    of its own."""
    out = []
    for para in inspect.cleandoc(doc).split("\n\n"):
        m = _INLINE.match(para)
        if m:
            out += [m.group(1), "\b\n  " + " ".join(m.group(2).split())]
            continue
        lines = [ln for ln in para.split("\n") if ln.strip()]
        out.append("\b\n" + para if lines and all(ln.startswith(" ") for ln in lines) else para)
    return "\n\n".join(out)


def first_paragraph(doc: str) -> str:
    """The first paragraph of ``doc`` on one line (a command's line in its group's list)."""
    return " ".join(inspect.cleandoc(doc).split("\n\n")[0].split())


def polish(app: typer.Typer) -> None:
    """Help of ``app`` itself and of every command registered on it (not of its sub-apps: each
    polishes its own)."""
    if isinstance(app.info.help, str):
        app.info.help = keep_examples(app.info.help)
    for info in app.registered_commands:
        doc = info.help if info.help is not None else inspect.getdoc(info.callback) if info.callback else None
        if not doc:
            continue
        info.help = keep_examples(doc)
        if info.short_help is None:
            info.short_help = first_paragraph(doc)


def _show_one_line(self, file=None) -> None:
    hint = f" (see '{self.ctx.command_path} -h')" if getattr(self, "ctx", None) is not None else ""
    typer.echo(f"error: {self.format_message()}{hint}", file=file, err=file is None)


def one_line_usage_errors() -> None:
    """Click's usage errors (``UsageError`` and its kinds) shown as one line (module docstring):
    those of the click typer parses with (recent typer has a copy of its own, not the click
    package), found from ``typer.BadParameter``."""
    for kind in typer.BadParameter.__mro__:
        if kind.__name__ == "UsageError":
            kind.show = _show_one_line
