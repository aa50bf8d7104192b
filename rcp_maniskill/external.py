"""External policies (`rcp eval --policy MODULE:FACTORY --name NAME`): anyone's policy on the grid.

`MODULE:FACTORY` names a callable that returns a policy: `policy(obs) -> (6,)` end-effector twist
(or a batch of one), with an optional `reset()` before each episode. MODULE is a dotted module
name (importable from the current folder or the environment) or a path to a `.py` file. Its cells
are named and written like a built-in method's, with `method = NAME`, and record `external`:
the module, the factory, the module's file and that file's digest. The digest stands where a
built-in cell has its checkpoint's (`checkpoint_sha256`): a cell is current while the module file
is unchanged, so editing the policy reruns its cells (the old ones go to `cells_stale/`).

Every refusal is a one-line `ValueError` raised before any cell is written (`load_external`,
`check_first_action`).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import importlib.util
import sys
from pathlib import Path
from typing import Any, Callable, NamedTuple

from rcp_maniskill.checkpoints import file_sha
from rcp_maniskill.config.variants import VARIANTS
from rcp_maniskill.config.eval import EvalConfig
from rcp_maniskill.cell_files import cell_is_current, placement_of, ran_with, recorded_sha
from rcp_maniskill.evaluate import Cell, GridRun, as_twist, evaluate_policy, frame_size, make_eval_env, scene_seed

#: Names a `--name` may not take: the built-in rows' (methods and their variants: cells and rows would mix).
RESERVED_NAMES = tuple(VARIANTS)
#: What a `--name` may hold: it becomes part of a file name.
NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-._")


class External(NamedTuple):
    """A loaded external policy and what its cells record about it."""
    policy: Callable[[dict], Any]
    info: dict  # {module, factory, path, file_sha}
    sha: str  # the module file's digest (or the spec's, for a module that is no file)


def check_name(name: str | None) -> str:
    """`--name`: needed with `--policy`, one file-name-safe word, not a built-in method's name."""
    if not name:
        raise ValueError("--policy needs --name NAME: the method name its cells and its table row go under")
    if name.lower() in RESERVED_NAMES:
        raise ValueError(f"--name {name!r} is a built-in row's name ({', '.join(RESERVED_NAMES)}): pick another")
    if not set(name) <= NAME_CHARS or "__" in name or name.startswith("."):
        raise ValueError(f"--name {name!r} must be letters, digits, '-', '.' or single '_' (it names the cell files)")
    return name


def parse_spec(spec: str) -> tuple[str, str]:
    """`MODULE:FACTORY` -> (MODULE, FACTORY), split at the last colon."""
    module, sep, factory = spec.rpartition(":")
    if not sep or not module or not factory.isidentifier():
        raise ValueError(f"--policy {spec!r} must be MODULE:FACTORY (e.g. examples.proprio_reach_policy:make_policy "
                         f"or path/to/policy.py:make_policy)")
    return module, factory


def import_module(module: str, spec: str):
    """A dotted module (the current folder first on the path, as `python -m` has it) or a `.py` file,
    imported without writing `__pycache__/` (a refused `--policy` writes nothing)."""
    keep, sys.dont_write_bytecode = sys.dont_write_bytecode, True
    try:
        return _import(module, spec)
    finally:
        sys.dont_write_bytecode = keep


def _import(module: str, spec: str):
    """`import_module`'s work; every failure as a one-line `ValueError`."""
    try:
        if module.endswith(".py") or "/" in module:
            path = Path(module)
            if not path.is_file():
                raise ValueError(f"--policy {spec!r}: {path} is not a file")
            found = importlib.util.spec_from_file_location(f"rcp_external_{path.stem}", path)
            mod = importlib.util.module_from_spec(found)
            sys.modules[found.name] = mod  # (as an import would: dataclasses and pickling look it up)
            found.loader.exec_module(mod)
            return mod
        if "" not in sys.path and str(Path.cwd()) not in sys.path:
            sys.path.insert(0, str(Path.cwd()))
        return importlib.import_module(module)
    except ValueError:
        raise
    except ModuleNotFoundError as e:
        if not (e.name and (module == e.name or module.startswith(e.name + "."))):  # an import inside the module
            raise ValueError(f"--policy {spec!r}: importing {module} raised {_one_line(e)}") from None
        raise ValueError(f"--policy {spec!r}: no module named {e.name!r} (run from the folder that holds it, "
                         f"or pass the file: path/to/policy.py:FACTORY)") from None
    except Exception as e:  # a module that fails on import: its error, in one line
        raise ValueError(f"--policy {spec!r}: importing {module} raised {_one_line(e)}") from None


def load_external(spec: str) -> External:
    """Import MODULE, call FACTORY(), and describe what was loaded (one-line `ValueError` otherwise)."""
    module, factory = parse_spec(spec)
    mod = import_module(module, spec)
    make = getattr(mod, factory, None)
    if not callable(make):
        raise ValueError(f"--policy {spec!r}: {module} has no callable {factory!r}")
    try:
        policy = make()
    except Exception as e:
        raise ValueError(f"--policy {spec!r}: {factory}() raised {_one_line(e)}") from None
    if not callable(policy):
        raise ValueError(f"--policy {spec!r}: {factory}() returned {type(policy).__name__}, not a callable obs -> twist")
    path = getattr(mod, "__file__", None)
    digest = _file_digest(path) if path else None
    info = dict(module=module, factory=factory, path=path, file_sha=digest)
    return External(policy, info, digest or hashlib.sha256(spec.encode()).hexdigest()[:16])



def check_first_action(ext: External, spec: str, cell: Cell, eval_seed: int = 0) -> None:
    """Run the policy on the first paired observation of `cell` and check its action: a policy of
    the wrong shape is refused before any cell is written."""
    env = make_eval_env(cell.task, cell, frame_size(ext.policy))
    try:
        obs, _ = env.reset(seed=scene_seed(eval_seed, 0))
        if callable(getattr(ext.policy, "reset", None)):
            ext.policy.reset()
        try:
            action = ext.policy(obs)
        except Exception as e:
            raise ValueError(f"--policy {spec!r}: the policy raised {_one_line(e)} on the first observation") from None
        try:
            as_twist(action)
        except ValueError as e:
            raise ValueError(f"--policy {spec!r}: {e}") from None
    finally:
        env.close()


def all_current(cells: list[Cell], ext: External, out: Path) -> bool:
    """Whether `out` holds every cell for this module file already (read only: nothing is moved)."""
    return all(ran_with(recorded_sha(c.path(out)), ext.sha) for c in cells)


def run_external_grid(cells: list[Cell], ext: External, cfg: EvalConfig, out: Path, rerun: bool = False,
                      video: bool = False, on_progress: Callable[[int, int], None] | None = None) -> GridRun:
    """`run_grid` for an external policy, in this process (the policy is an object, not a file a
    worker could load): every cell not current for the module's digest (or all, with `rerun`)."""
    todo = [c for c in cells
            if rerun or not cell_is_current(c.path(out), ext.sha, placement_of(c.task, c.distractor, c.loc))]
    total, done = len(cells) * cfg.episodes, (len(cells) - len(todo)) * cfg.episodes
    if on_progress:
        on_progress(done, total)
    about = dict(label=f"{cells[0].method} (external: {ext.info['module']}:{ext.info['factory']})" if cells else "",
                 external=ext.info, checkpoint=ext.info["path"], checkpoint_sha256=ext.sha)
    for c in todo:
        def tick() -> None:
            nonlocal done
            done += 1
            if on_progress:
                on_progress(done, total)
        evaluate_policy(ext.policy, c.task, c.distractor, c.loc, c.shift, cfg.episodes, c.scenes, c.method,
                        c.seed, out, cfg, record=about, video=video,
                        on_episode=tick)
    return GridRun([json.loads(c.path(out).read_text()) for c in cells if c.path(out).exists()], len(todo))


def _file_digest(path: str) -> str | None:
    """The first 16 hex digits of the module file's sha256 (as `file_sha` names weights), if it is a file."""
    return file_sha(Path(path)) if Path(path).is_file() else None


def _one_line(e: BaseException) -> str:
    """An exception as `Type: first line of its message`."""
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__
