"""A typed command line (typer) built from a documented dataclass of arguments, cleanrl style.

Every field of the dataclass becomes ``--field-name`` (booleans ``--flag/--no-flag``) with the
field's docstring as its help and its default shown; fields with ``metadata={"cli": False}`` are
internal and not on the command line. Values are converted and checked by their annotated types,
then the dataclass validates itself: a bad value is a one-line error and exit status 2, before any
work starts.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import sys
import textwrap
import typing
from collections.abc import Sequence
from typing import Any, TypeVar

T = TypeVar("T")


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string literal under each field), by field name."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, nxt in zip(body, body[1:] + [None], strict=True):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def cli_fields(cls: type) -> list[dataclasses.Field]:
    """The fields of `cls` that are command-line options (not marked ``metadata={"cli": False}``)."""
    return [f for f in dataclasses.fields(cls) if f.metadata.get("cli", True)]


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"field {f.name} needs a default to be a command-line option")


def build_command(cls: type[T], *, name: str, help_text: str | None = None):
    """A click command (through typer) whose invocation returns the parsed `cls` instance."""
    import typer

    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    params, annotations = [], {}
    for f in cli_fields(cls):
        flag = "--" + f.name.replace("_", "-")
        typ = hints[f.name]
        decl = f"{flag}/--no-{flag[2:]}" if typ is bool else flag
        option = typer.Option(_default(f), decl, help=docs.get(f.name, ""), show_default=True)
        params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=typ))
        annotations[f.name] = typ

    def callback(**kwargs: Any) -> T:
        try:
            return cls(**kwargs)
        except (ValueError, TypeError) as err:
            raise typer.BadParameter(str(err)) from None

    callback.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    callback.__annotations__ = annotations
    doc = cls.__doc__ or ""
    if doc.startswith(cls.__name__ + "("):  # the signature dataclasses write when a class has no docstring
        doc = ""
    callback.__doc__ = help_text if help_text is not None else doc
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command(name=name)(callback)
    return typer.main.get_command(app)


def parse(cls: type[T], argv: Sequence[str] | None = None, *, prog: str, help_text: str | None = None) -> T:
    """Parse `argv` (default ``sys.argv[1:]``) into a `cls` instance.

    ``--help`` prints the options and exits 0; an unknown option, a value of the wrong type or one
    that the dataclass rejects prints one error line and exits with status 2.
    """
    import typer

    command = build_command(cls, name=prog, help_text=help_text)
    # typer vendors click: its exception classes are reached through the public ones' bases.
    click_exception = typer.BadParameter.__mro__[2]
    try:
        out = command.main(args=list(sys.argv[1:] if argv is None else argv), prog_name=prog,
                           standalone_mode=False)
    except click_exception as err:
        own = isinstance(err, typer.BadParameter) and getattr(err, "param", None) is None  # the dataclass's words
        message = err.message if own else err.format_message()
        print(f"{prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2) from None
    if not isinstance(out, cls):  # --help printed the options and returned its exit code
        raise SystemExit(out if isinstance(out, int) else 0)
    return out
