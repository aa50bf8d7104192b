"""`docs/cli.md`, rendered from the Typer app itself: every command's synopsis, arguments and options.

It reads the click parameter objects Typer builds (names, types, help, defaults), not `--help`
output, so the text does not depend on the terminal's width or colours. (Typer carries its own copy
of click: parameters are told apart by `param_type_name`, not by class.) `python -m rcp_maniskill.cli.docs FILE`
writes it; a test fails when the committed file differs.
"""

from __future__ import annotations

import sys
import typing
from pathlib import Path

import typer

from rcp_maniskill.cli.main import app

_PREAMBLE = """\
# Command-line reference

Generated from the CLI by `python -m rcp_maniskill.cli.docs docs/cli.md` (a test fails when it
differs); every command also prints its options with `--help`. The options of `rcp train` and
`rcp collect` are the fields of `TrainConfig` and `CollectConfig` (`rcp_maniskill/config/`): an
option not given takes the profile's value (`--profile`, `rcp_maniskill/profiles/*.toml`), else
the field's default.

A list option takes several values after one flag (`--seeds 0 1 2`) or the flag repeated
(`--method rcp --method ssm`). Defaults, resuming and bad input: [README](../README.md#cli).
`python -m rcp_maniskill.cli` is the same app.
"""


#: How a value's type is named.
_TYPE_NAMES = {"STR": "TEXT"}


def _is_flag(param) -> bool:
    return param.param_type_name == "option" and param.is_flag


def _value(param) -> str:
    """The value an option takes, as the synopsis writes it (nothing for a flag)."""
    if _is_flag(param):
        return ""
    if param.metavar:
        return f" {param.metavar}"
    hint = param.type_descriptor.annotation
    inner = typing.get_args(hint)[0] if typing.get_origin(hint) in (list, tuple) else hint
    name = getattr(inner, "__name__", str(inner)).upper()
    return f" {_TYPE_NAMES.get(name, name)}" + (" ..." if param.multiple else "")


def _default(param) -> str:
    """The default where click holds one (the generated options hold None: their help says it)."""
    default = param.default
    if default is None or getattr(param, "show_default", None) is False or callable(default):
        return ""
    if _is_flag(param):
        if param.secondary_opts:
            return f" (default: {(param.opts if default else param.secondary_opts)[0]})"
        return "" if default is False else " (default: on)"
    if isinstance(default, (list, tuple)):
        return f" (default: {' '.join(map(str, default))})" if default else ""
    return f" (default: {default})"


def _option_line(param) -> str:
    flags = " / ".join(param.opts + param.secondary_opts)
    required = " (required)" if param.required else ""
    return f"- `{flags}{_value(param)}`: {param.help or ''}{_default(param)}{required}".rstrip()


def command_markdown(name: str, cmd) -> str:
    """One command's section: its help, synopsis, arguments and options (hidden ones left out)."""
    args = [p for p in cmd.params if p.param_type_name == "argument"]
    opts = [p for p in cmd.params if p.param_type_name == "option" and not p.hidden]
    synopsis = " ".join(["rcp", name, "[OPTIONS]"] + [p.name.upper() for p in args])
    lines = [f"## rcp {name}", "", (cmd.help or "").strip(), "", "```", synopsis, "```", ""]
    for p in args:
        lines.append(f"- `{p.name.upper()}`: {p.help or ''}".rstrip())
    lines += [_option_line(p) for p in opts]
    return "\n".join(lines).rstrip() + "\n"


def cli_markdown(typer_app: typer.Typer = app) -> str:
    """The whole reference: the preamble, then every command in the order the app declares them."""
    group = typer.main.get_command(typer_app)
    sections = [command_markdown(name, cmd) for name, cmd in group.commands.items() if not cmd.hidden]
    return _PREAMBLE + "\n" + "\n".join(sections)


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/cli.md")
    out.write_text(cli_markdown())
    print(f"wrote {out}")
