"""The command line before click reads it: a list option takes its values after one flag."""

from __future__ import annotations

import typer


def spread_lists(argv: list[str], app: typer.Typer) -> list[str]:
    """`--seeds 0 1 2` -> `--seeds 0 --seeds 1 --seeds 2`, and so for every option the invoked
    command takes several times (`rcp eval --method rcp ssm`): click options take one value each.

    Only values are taken: words that do not start with `-`, and negative integers (`--seeds -1`,
    for the range check to refuse it), so the next option (`--shift -0.1`) is not. A command with a
    positional argument is left as written, so nothing it reads as its argument is swallowed; an
    option that takes one value (`rcp train --method rcp ssm`) is not spread, and click refuses
    the extra word.
    """
    def is_value(arg: str) -> bool:
        return not arg.startswith("-") or arg[1:].isdigit()

    commands = typer.main.get_command(app).commands  # (`app`'s command tree says which options repeat)
    name = next((a for a in argv if not a.startswith("-")), None)
    command = commands.get(name) if name else None
    if command is None or any(p.param_type_name == "argument" for p in command.params):
        return argv
    repeatable = {opt for p in command.params if p.multiple for opt in p.opts}
    out: list[str] = []
    i = 0
    while i < len(argv):
        flag, i = argv[i], i + 1
        if flag not in repeatable or i == len(argv) or not is_value(argv[i]):
            out.append(flag)  # (a repeatable option with no value after it goes to click, which says so)
            continue
        while i < len(argv) and is_value(argv[i]):
            out += [flag, argv[i]]
            i += 1
    return out
