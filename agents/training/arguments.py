"""Command-line parsing and argument checks shared by ``pbc-train`` and ``python -m agents.protocol.compare``.

:func:`parse` reads a dataclass of arguments with tyro, under the command's own name (not the script path), with
the field docstrings as help in plain text (the RST markup of the source dropped), and turns tyro's parse errors
into one line. :func:`check` tests the parsed values against :class:`Rule` s before anything is created. Bad input
raises :class:`pbc_eval.cli.UsageError` (the ``pbc-eval`` one); :func:`exit_usage` reports it as
``<prog>: error: <reason>`` on stderr with exit status 2, like ``pbc-eval``.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import inspect
import io
import math
import re
import sys
import textwrap
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, NoReturn, TypeVar

from pbc_eval.cli import UsageError

__all__ = ["UsageError", "Rule", "parse", "check", "exit_usage", "plain", "flag"]

T = TypeVar("T")


def plain(text: str) -> str:
    """RST markup to plain text on one line: ``x`` → x, :class:`a.B` → a.B, :class:`~a.B` → B."""
    text = re.sub(r":[a-z:]+:`(~?)([^`]+)`", lambda m: m[2].rsplit(".", 1)[-1] if m[1] else m[2], text)
    return " ".join(re.sub(r"``([^`]+)``", r"\1", text).split())


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (what tyro shows as help), by field name; none without the
    source."""
    try:
        body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    except (OSError, TypeError):
        return {}
    return {
        node.target.id: following.value.value
        for node, following in zip(body, body[1:], strict=False)
        if isinstance(node, ast.AnnAssign)
        and isinstance(node.target, ast.Name)
        and isinstance(following, ast.Expr)
        and isinstance(following.value, ast.Constant)
        and isinstance(following.value.value, str)
    }


def _one_line(report: str) -> str:
    """The reason in tyro's error box: its first section, the frame and wrapping removed."""
    lines = []
    for line in report.splitlines():
        line = line.strip().strip("│").strip()
        if line.startswith("╰") or (line and set(line) <= {"─"}):
            break
        if line and not line.startswith("╭"):
            lines.append(line)
    return " ".join(lines) or "invalid arguments"


def parse(cls: type[T], argv: Sequence[str] | None, prog: str, description: str) -> T:
    """Parse ``argv`` (default ``sys.argv[1:]``) into ``cls`` with tyro, as ``prog``; help text in plain text.

    tyro reads a copy of ``cls`` whose fields carry their docstrings through :func:`plain` (the docstrings in the
    source keep their markup for the API docs). A parse error raises :class:`UsageError` with tyro's reason on one
    line; ``--help`` prints and exits 0 as usual.
    """
    import tyro

    docs, hints = field_docs(cls), typing.get_type_hints(cls, include_extras=True)
    fields = []
    for field in dataclasses.fields(cls):
        if field.default is not dataclasses.MISSING:
            default = dataclasses.field(default=field.default)
        else:
            default = dataclasses.field(default_factory=field.default_factory)
        help_text = plain(docs[field.name]) if field.name in docs else None
        fields.append((field.name, Annotated[hints[field.name], tyro.conf.arg(help=help_text)], default))
    proxy = dataclasses.make_dataclass(cls.__name__, fields)
    errors = io.StringIO()
    try:
        with contextlib.redirect_stderr(errors):
            parsed = tyro.cli(proxy, args=argv, prog=prog, description=description)
    except SystemExit as exit:
        if exit.code == 2:
            raise UsageError(_one_line(errors.getvalue())) from None
        sys.stderr.write(errors.getvalue())
        raise
    sys.stderr.write(errors.getvalue())  # warnings
    return cls(**{field.name: getattr(parsed, field.name) for field in dataclasses.fields(cls)})


def exit_usage(prog: str, error: Exception | str) -> NoReturn:
    """Report bad command-line input: ``<prog>: error: <reason>`` on stderr, exit status 2."""
    print(f"{prog}: error: {error}", file=sys.stderr)
    raise SystemExit(2)


def flag(name: str) -> str:
    """The command-line flag of a field: ``n_envs`` → ``--n-envs``."""
    return "--" + name.replace("_", "-")


@dataclass(frozen=True)
class Rule:
    """What an argument must be: ``test(value)`` holds, else ``--<flag> must be <text> (got <value>)``.

    On a tuple or list argument the test applies to each element; an empty one is an error unless ``empty_ok``.
    """

    test: Callable[[Any], bool]
    text: str
    empty_ok: bool = False

    @staticmethod
    def above(low: float) -> Rule:
        """A finite number > ``low``."""
        return Rule(lambda v: math.isfinite(v) and v > low, f"> {low:g}")

    @staticmethod
    def at_least(low: float) -> Rule:
        """A finite number ≥ ``low``."""
        return Rule(lambda v: math.isfinite(v) and v >= low, f">= {low:g}")

    @staticmethod
    def between(low: float, high: float, include_low: bool = False, include_high: bool = True) -> Rule:
        """A number in the interval from ``low`` to ``high`` (by default ``(low, high]``)."""

        def test(v: float) -> bool:
            return (low <= v if include_low else low < v) and (v <= high if include_high else v < high)

        return Rule(test, f"in {'[' if include_low else '('}{low:g}, {high:g}{']' if include_high else ')'}")

    @staticmethod
    def seed() -> Rule:
        """A seed numpy, torch and ``random`` all accept, with room for the per-env offsets."""
        return Rule(lambda v: 0 <= v < 2**31, "in [0, 2**31)")

    @staticmethod
    def finite() -> Rule:
        """Any finite number."""
        return Rule(math.isfinite, "a finite number")

    @staticmethod
    def one_of(choices: Sequence[str]) -> Rule:
        """One of ``choices``."""
        return Rule(lambda v: v in choices, "one of " + ", ".join(choices))

    @staticmethod
    def folder() -> Rule:
        """A folder that exists or can be created (not an existing file)."""
        return Rule(lambda v: v is None or not Path(v).exists() or Path(v).is_dir(), "a folder, not a file")


def check(args: Any, rules: dict[str, Rule]) -> None:
    """Raise :class:`UsageError` naming the first argument of ``args`` that breaks its rule."""
    for name, rule in rules.items():
        value = getattr(args, name)
        values = value if isinstance(value, (tuple, list)) else (value,)
        if not values and not rule.empty_ok:
            raise UsageError(f"{flag(name)} needs at least one value ({rule.text})")
        for item in values:
            if not rule.test(item):
                shown = repr(str(item)) if isinstance(item, (str, Path)) else item
                raise UsageError(f"{flag(name)} must be {rule.text} (got {shown})")
