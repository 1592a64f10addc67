"""A command's options generated from a config dataclass: one option per field, named, documented and bounded
as the field is, so that a field added to a config appears in the CLI with no other edit.

A field's option is ``--`` and the field's name in kebab case; its help is the field's attribute docstring (the
string literal under the field in the class body); its default is the field's; a field whose metadata has a
``range`` ``(min, max)`` is range-checked at parse time (exit 2 naming the flag); a float also refuses nan and inf;
a field whose metadata has ``"path": True`` (a directory or file, or a tuple of them) shows ``<path>`` in ``--help``
(``<list[Path]>`` for a tuple), not ``<str>``.
:class:`Flag` changes one option where a command needs it (another help, names, a callback, its own parsing, older
spellings kept as hidden aliases). The command receives the values as :class:`Fields`, and builds its config from
them, so the config's own ``__post_init__`` checks every value once more.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import itertools
import math
import textwrap
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import typer

F = TypeVar("F", bound=Callable[..., Any])

_UNSET: Any = object()


@dataclasses.dataclass(frozen=True)
class Flag:
    """How one field's option differs from the generated one. Unset attributes keep the generated value."""

    help: str | None = None
    default: Any = _UNSET
    # The option's declarations, e.g. ("--freeze-vision/--train-vision",); default: --field / --no-field for a
    # bool, --field otherwise.
    decls: tuple[str, ...] = ()
    # Older spellings, still accepted and not listed in --help. A name maps to None when it takes a value, or, for
    # a flag that takes none, to the field value it stands for (``{"--fixed-states": False}`` for redraw_states).
    aliases: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    callback: Callable[[Any], Any] | None = None
    # A tuple[str, ...] field: each value given is also split at commas ("a,b" == "a" "b").
    split: bool = False
    # A tuple[str, ...] field: the option may be repeated, its values adding up; False: one value (comma-separated,
    # with split), the last one given wins, as options that were always one string have it.
    repeat: bool = True
    # Turns the option's value into the field's value (after the parse-time checks), e.g. "all" -> every task.
    convert: Callable[[Any], Any] | None = None
    # The option takes text that parse(text) turns into the field's value, in place of the field type's own
    # parsing: for a value typed in a form of its own ("home", or 7 numbers of any sign). No text: the field's
    # default. It runs where convert does, so a bad value is refused as the command refuses one (exit 2).
    parse: Callable[[str], Any] | None = None
    # The field holds a path (its --help metavar is <path>); None: as its metadata's "path" says.
    path: bool | None = None


@dataclasses.dataclass(frozen=True)
class Fields:
    """The config field values a generated command was given: ``values`` (every exposed field, defaults
    included) and ``given``, the names set on the command line (by their flag or a hidden alias)."""

    values: dict[str, Any]
    given: frozenset[str]


def flag_name(field: str) -> str:
    """The option of config field ``field``: ``--`` and the name in kebab case."""
    return "--" + field.replace("_", "-")


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of dataclass ``cls`` and its bases, by field name, each folded to one paragraph."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # no source (a frozen app): options then have no help
            continue
        body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
        for node, after in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = " ".join(inspect.cleandoc(after.value.value).split())
    return docs


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return ...  # typer's "required"


def _unoptional(tp: Any) -> Any:
    """``X`` for ``X | None``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def parse_pair(text: str, flag: str) -> tuple[float, float]:
    """``"a,b"`` -> two floats >= 0, or a ValueError naming ``flag``."""
    try:
        parts = tuple(float(x) for x in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 2 or not all(p >= 0 for p in parts):
        raise ValueError(f"{flag}: expected two comma-separated numbers >= 0, got {text!r}")
    return parts  # type: ignore[return-value]


def finite_check(lo: float | None = None, hi: float | None = None) -> Callable[[Any], Any]:
    """A parse-time check of a float option: finite (click's range check lets nan through, since every comparison
    with nan is false) and in [lo, hi]. A bad value exits 2 naming the flag."""

    def check(value: Any) -> Any:
        if value is None:
            return value
        if not math.isfinite(value):
            raise typer.BadParameter(f"expected a finite number, got {value}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            want = (
                f"in [{lo:g}, {hi:g}]"
                if lo is not None and hi is not None
                else (f">= {lo:g}" if lo is not None else f"<= {hi:g}")
            )
            raise typer.BadParameter(f"expected a number {want}, got {value:g}")
        return value

    return check


def finite_option(
    default: float | None, *flags: str, min: float | None = None, max: float | None = None, **kwargs: Any
) -> Any:
    """A float ``typer.Option`` (for the few options that set no config field) checked by :func:`finite_check`."""
    return typer.Option(default, *flags, callback=finite_check(min, max), **kwargs)


def _metavar(annotation: Any) -> str:
    """The ``--help`` metavar of a path option taking ``annotation``: as typer shows a ``Path`` (or ``list[Path]``)
    option, so a path reads as one whether its option is generated or written by hand."""
    return "<list[Path]>" if typing.get_origin(annotation) is list else "<path>"


def _pair(flag: str) -> Callable[[Any], Any]:
    def parse(value: Any) -> Any:
        try:
            return None if value is None else parse_pair(value, flag)
        except ValueError as e:
            raise typer.BadParameter(str(e)) from None

    return parse


def _int_list(value: Any) -> Any:
    """``"0,1,2"`` -> ``(0, 1, 2)`` at parse time (None stays None)."""
    if value is None:
        return value
    try:
        return tuple(int(v) for v in value.split(","))
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated integers, got {value!r}") from None


def _chain(*checks: Callable[[Any], Any] | None) -> Callable[[Any], Any] | None:
    present = [c for c in checks if c is not None]
    if not present:
        return None

    def run(value: Any) -> Any:
        for check in present:
            value = check(value)
        return value

    return run


@dataclasses.dataclass(frozen=True)
class _Option:
    """One generated parameter: the field it sets, the typer parameter, and how its value becomes the field's."""

    field: str
    param: inspect.Parameter
    to_field: Callable[[Any], Any]
    # The hidden parameters of the older spellings: (parameter, the value a flag that takes none stands for).
    aliases: list[tuple[inspect.Parameter, Any]]


def _field_option(cls: type, f: dataclasses.Field, tp: Any, flag: Flag) -> _Option:
    """The typer parameter of field ``f`` (type ``tp``) of ``cls``."""
    name = f.name
    where = f"{cls.__name__}.{name}"
    decls = flag.decls or ()
    main = flag_name(name)
    default = _field_default(f) if flag.default is _UNSET else flag.default
    lo, hi = f.metadata.get("range", (None, None))
    help_text = flag.help if flag.help is not None else field_docs(cls).get(name, "")
    kwargs: dict[str, Any] = {"help": help_text}
    check: Callable[[Any], Any] | None = None
    base = _unoptional(tp)
    to_field: Callable[[Any], Any] = lambda v: v  # noqa: E731
    if flag.parse is not None:
        decls = decls or (main,)
        annotation = str
        default = None if flag.default is _UNSET else flag.default
        parse = flag.parse

        def to_field(v: Any) -> Any:
            return _field_default(f) if v is None else parse(v)
    elif base is bool:
        decls = decls or (f"{main}/--no-{name.replace('_', '-')}",)
        annotation: Any = bool
    elif base in (int, str):
        decls = decls or (main,)
        annotation = base
        if base is int and (lo is not None or hi is not None):
            kwargs.update(min=lo, max=hi)
    elif base is float:
        decls = decls or (main,)
        annotation = float
        # click's range is listed in --help and checked first; the callback adds what it lets through (nan).
        if lo is not None or hi is not None:
            kwargs.update(min=lo, max=hi)
        check = finite_check(lo, hi)
    elif typing.get_origin(base) is tuple and typing.get_args(base) == (float, float):
        # "a,b": the configs' pairs are all numbers >= 0 (margins in metres and radians, AdamW's betas).
        decls = decls or (main,)
        annotation = str
        if isinstance(default, tuple):
            default = ",".join(f"{v:g}" for v in default)
        check = _pair(main)
    elif typing.get_origin(base) is tuple and typing.get_args(base) == (int, Ellipsis):
        # Indices into a column, typed as one value: "0,1,2".
        decls = decls or (main,)
        annotation = str
        if isinstance(default, tuple):
            default = ",".join(map(str, default)) or None
        check = _int_list

        def to_field(v: Any) -> Any:
            return _field_default(f) if v is None else v
    elif typing.get_origin(base) is tuple and typing.get_args(base)[1:] == (Ellipsis,):
        decls = decls or (main,)
        split, repeat = flag.split, flag.repeat
        annotation = list[str] if repeat else str
        if isinstance(default, tuple):
            default = (list(default) or None) if repeat else ",".join(default)

        def to_field(v: Any) -> Any:
            if v is None:
                return None if f.default is None else ()
            items = [p.strip() for x in (v if repeat else [v]) for p in (x.split(",") if split else [x])]
            return tuple(p for p in items if p)
    else:
        raise TypeError(f"{where}: no CLI option for the type {tp!r}; give it a Flag or exclude it")
    callback = _chain(check, flag.callback)
    if callback is not None:
        kwargs["callback"] = callback
    if flag.path if flag.path is not None else f.metadata.get("path", False):
        if annotation not in (str, list[str]):
            raise TypeError(f"{where}: a path field must be a str or a tuple[str, ...], not {tp!r}")
        kwargs["metavar"] = _metavar(annotation)
    if flag.convert is not None:
        to_field = _chain(to_field, flag.convert)  # type: ignore[assignment]
    option = typer.Option(default, *decls, **kwargs)
    param = inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=annotation)
    return _Option(name, param, to_field, _aliases(name, annotation, kwargs, flag.aliases))


def _aliases(
    field: str, annotation: Any, kwargs: dict[str, Any], aliases: Mapping[str, Any]
) -> list[tuple[inspect.Parameter, Any]]:
    """Hidden parameters for the older spellings of field ``field``'s option, checked as the option is."""
    out = []
    for i, (decl, value) in enumerate(aliases.items()):
        if value is None:
            option = typer.Option(None, decl, **{**kwargs, "hidden": True})
            tp = annotation
        else:
            option = typer.Option(False, decl, hidden=True)
            tp = bool
        pname = f"{field}__alias{i}"
        out.append(
            (inspect.Parameter(pname, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=tp), value)
        )
    return out


def _chosen_options(
    cls: type, exclude: tuple[str, ...], only: tuple[str, ...] | None, flags: dict[str, Flag]
) -> list[_Option]:
    """The generated options of the fields of ``cls`` that ``only`` and ``exclude`` choose (each name checked)."""
    names = [f.name for f in dataclasses.fields(cls)]
    for what, chosen in (("exclude", exclude), ("only", only or ()), ("flags", tuple(flags))):
        bad = sorted(set(chosen) - set(names))
        if bad:
            raise ValueError(f"config_options({cls.__name__}): {what} names no fields {bad}; fields: {names}")
    hints = typing.get_type_hints(cls)
    chosen_fields = [
        f for f in dataclasses.fields(cls) if (only is None or f.name in only) and f.name not in exclude
    ]
    return [_field_option(cls, f, hints[f.name], flags.get(f.name, Flag())) for f in chosen_fields]


def _take_fields(options: list[_Option], kwargs: dict[str, Any], ctx: typer.Context) -> Fields:
    """Pop the generated parameters (and their hidden aliases) out of a call's ``kwargs``, as one :class:`Fields`:
    an alias counts where its field was not itself given."""

    def set_on_command_line(name: str) -> bool:
        # By name: typer vendors its own click, whose ParameterSource is not click's.
        source = ctx.get_parameter_source(name)
        return source is not None and source.name != "DEFAULT"

    values, given = {}, set()
    for o in options:
        value = kwargs.pop(o.field)
        if set_on_command_line(o.field):
            given.add(o.field)
        for alias, const in o.aliases:
            alias_value = kwargs.pop(alias.name)
            if o.field not in given and set_on_command_line(alias.name):
                value = alias_value if const is None else const
                given.add(o.field)
        values[o.field] = o.to_field(value)
    return Fields(values, frozenset(given))


def config_options(
    cls: type,
    *,
    param: str = "fields",
    exclude: tuple[str, ...] = (),
    only: tuple[str, ...] | None = None,
    flags: Mapping[str, Flag] | None = None,
) -> Callable[[F], F]:
    """Give the decorated command one option per field of config dataclass ``cls``, in the fields' order, where
    its parameter ``param`` stands; the command receives them as one :class:`Fields` in ``param``.

    ``only`` or ``exclude`` choose the fields (each name checked against ``cls``); ``flags`` change single options.
    Applied below ``@app.command`` (and :func:`rosa.cli.cleanup.cleans_up`), so Typer reads the signature made
    here."""
    options = _chosen_options(cls, exclude, only, dict(flags or {}))

    def decorate(fn: F) -> F:
        sig = inspect.signature(fn)
        fn_hints = typing.get_type_hints(fn)
        if param not in sig.parameters:
            raise TypeError(
                f"{fn.__name__}: expected a parameter {param!r} to receive the {cls.__name__} options"
            )
        own = [p.replace(annotation=fn_hints.get(p.name, p.annotation)) for p in sig.parameters.values()]
        ctx_param = next((p.name for p in own if p.annotation is typer.Context), None)
        generated = [o.param for o in options] + [p for o in options for p, _ in o.aliases]
        clash = {p.name for p in own} & {p.name for p in generated}
        if clash:
            raise TypeError(f"{fn.__name__}: parameters {sorted(clash)} are also {cls.__name__} fields")
        extra_ctx = []
        if ctx_param is None:
            ctx_param = f"{param}__ctx"
            extra_ctx = [
                inspect.Parameter(ctx_param, inspect.Parameter.KEYWORD_ONLY, annotation=typer.Context)
            ]
        at = [p.name for p in own].index(param)
        params = [
            *[p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own[:at]],
            *extra_ctx,
            *generated,
            *[p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own[at + 1 :]],
        ]
        # Required options (no default) may follow optional ones: all are keyword-only.

        @functools.wraps(fn)
        def command(**kwargs: Any) -> Any:
            ctx = kwargs[ctx_param] if extra_ctx == [] else kwargs.pop(ctx_param)
            kwargs[param] = _take_fields(options, kwargs, ctx)
            return fn(**kwargs)

        command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in params}
        return command  # type: ignore[return-value]

    return decorate
