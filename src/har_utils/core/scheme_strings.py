"""One scheme-string grammar for everything chosen by name: ``scheme[:arg][?key=value&...]``.

Sources ("synthetic:ech?seed=2", "playback:rec/run01?realtime=1", "rtsp://cam/stream"), pose
backends ("openpose_dnn:models/pose/coco", "mediapipe?static_image_mode=1") and object backends
("yolo:best.onnx?names=data.yaml&conf=0.5", "markers", "none") are all parsed by `parse_spec`
and opened through a `Registry`, so they share one syntax, one set of typed option kinds and one
style of error message, and their help texts are generated from what is registered.
In this module "spec" means such a string (a `Spec` once parsed, `SpecError` when wrong); a model's
registered description is `models.spec.ModelSpec` and a saved model's JSON its manifest
(`models.model_file.read_model_manifest`).

Documented choices:

- The scheme is everything before the first ':' (or '?'), lower-cased; the argument runs up to
  the first '?', so a Windows path ("video:C:/take.mp4") keeps its drive letter. An empty
  argument is "no argument".
- Values are percent-decoded (``%26`` is '&') but '+' stays '+', since file names contain it.
  A key given twice keeps its last value (as the earlier per-module parsers did).
- Registry entries marked ``url=True`` take the whole spec as their argument when it is
  ``scheme://...``: a stream URL's own '?query' belongs to the URL, not to us.
- Errors (`SpecError`, a ValueError) quote the whole spec and name the bad key or value and what
  is allowed, e.g. ``source 'synthetic:ech?sede=3': unknown option 'sede'; allowed: fps, ...``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote

from .errors import HarError


class SpecError(HarError, ValueError):
    """A spec string is malformed or does not fit its registry; the message quotes the spec."""


# ----------------------------------------------------------------------------- option kinds


@dataclass(frozen=True)
class Kind:
    """A typed option value: `name` is shown in help (INT, WxH, ...), `parse` turns text into a value
    or raises ValueError; `expected` completes "is not ..." in errors."""

    name: str
    parse: Callable[[str], Any]
    expected: str


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _bool(text: str) -> bool:
    t = text.strip().lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise ValueError(text)


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    size = (int(w), int(h))
    if min(size) < 1:
        raise ValueError(text)
    return size


def _path(text: str) -> str:
    if not text:
        raise ValueError(text)
    return str(Path(text).expanduser())


def _str(text: str) -> str:
    if not text:
        raise ValueError(text)
    return text


INT = Kind("INT", int, "a whole number")
FLOAT = Kind("FLOAT", float, "a number")
BOOL = Kind("0|1", _bool, "a yes/no value (1, 0, true, false, yes, no)")
SIZE = Kind("WxH", _size, "a size WxH in pixels (e.g. 640x480)")
PATH = Kind("PATH", _path, "a file or folder path")
STR = Kind("TEXT", _str, "a non-empty text")


def choice(*values: str) -> Kind:
    """One of fixed words (case-insensitive)."""
    allowed = tuple(values)

    def parse(text: str) -> str:
        t = text.strip().lower()
        if t not in allowed:
            raise ValueError(text)
        return t

    return Kind("|".join(allowed), parse, f"one of {', '.join(allowed)}")


def or_none(kind: Kind, *words: str) -> Kind:
    """`kind`, or None for any of `words` (e.g. runs=endless)."""
    words = tuple(w.lower() for w in words) or ("none",)

    def parse(text: str) -> Any:
        return None if text.strip().lower() in words else kind.parse(text)

    return Kind(f"{kind.name}|{words[0]}", parse, f"{kind.expected} or {' / '.join(words)}")


@dataclass(frozen=True)
class Option:
    """One ``key=value`` a scheme accepts."""

    kind: Kind
    help: str = ""
    required: bool = False
    default: Any = None  # shown in help only; the factory's own default applies when absent
    metavar: str | None = None  # shown in help instead of the kind's name (e.g. FILE)

    @property
    def shown(self) -> str:
        return self.metavar or self.kind.name


# ----------------------------------------------------------------------------- parsing


@dataclass(frozen=True)
class Spec:
    """A parsed spec: `text` as given, lower-case `scheme`, `arg` (None when empty) and `options`
    (str values from `parse_spec`, typed values once a Registry has checked them)."""

    text: str
    scheme: str
    arg: Any = None
    options: Mapping[str, Any] = field(default_factory=dict)


def parse_spec(text: str, what: str = "", url_schemes: Iterable[str] = ()) -> Spec:
    """Split ``scheme[:arg][?key=value&...]`` (module docstring); values stay text. `what` names
    the kind of thing in errors ("source", "pose backend")."""
    if not isinstance(text, str) or not text.strip():
        raise SpecError(f"expected a {what + ' ' if what else ''}spec string, got {text!r}")
    what = what or "spec"
    text = text.strip()
    head, sep, rest = text.partition("://")
    if sep and head.lower() in {u.lower() for u in url_schemes}:
        return Spec(text, head.lower(), text, {})
    body, _, query = text.partition("?")
    scheme, _, arg = body.partition(":")
    scheme = scheme.strip().lower()
    if not scheme:
        raise SpecError(f"{what} {text!r}: no scheme before ':' (expected scheme[:arg][?key=value&...])")
    options: dict[str, str] = {}
    for part in query.split("&") if query else ():
        if not part:
            continue
        key, eq, value = part.partition("=")
        key = unquote(key).strip()
        if not key or not eq:
            raise SpecError(f"{what} {text!r}: {part!r} is not key=value")
        options[key] = unquote(value)
    return Spec(text, scheme, arg or None, options)


# ----------------------------------------------------------------------------- registry


@dataclass(frozen=True)
class Entry:
    """One registered scheme: `factory(spec, **context)` builds the object from the typed Spec."""

    name: str
    factory: Callable[..., Any]
    help: str
    options: Mapping[str, Option] = field(default_factory=dict)
    arg: str | None = None  # metavar of the argument (None: the scheme takes none)
    arg_help: str = ""  # what the argument means, for help and "give the ..." errors
    arg_kind: Kind = STR
    arg_required: bool = False
    url: bool = False  # scheme://... : the whole spec is the argument
    tags: frozenset[str] = frozenset()  # free-form facts callers ask about (e.g. "camera")

    def _head(self) -> str:
        """scheme[:ARG] (or scheme://... for a URL scheme): what usage() and short() both start with."""
        if self.url:
            return f"{self.name}://..."
        return self.name + ((f":{self.arg}" if self.arg_required else f"[:{self.arg}]") if self.arg else "")

    def usage(self) -> str:
        if self.url:
            return self._head()
        out = self._head()
        required = [k for k, o in self.options.items() if o.required]
        optional = [k for k, o in self.options.items() if not o.required]

        def kv(k: str) -> str:
            o = self.options[k]
            return f"{k}={o.default if o.default is not None else o.shown}"

        if required:
            out += "?" + "&".join(kv(k) for k in required)
        if optional:
            out += ("[&" if required else "[?") + "&".join(kv(k) for k in optional) + "]"
        return out

    def short(self) -> str:
        if self.url:
            return self._head()
        out = self._head()
        required = [k for k, o in self.options.items() if o.required]
        if required:
            out += "?" + "&".join(f"{k}={self.options[k].shown}" for k in required)
        return out


class Registry:
    """Several things of one kind by name (sources, pose backends, object backends).

    ``register(name, factory, help, options=..., arg=...)`` adds a scheme; ``parse(text)`` checks a
    spec against it (typed options, required argument and options) and ``open(text, **context)``
    builds the object. ``choices()``, ``usage()`` and ``describe()`` are the help texts.
    """

    def __init__(self, what: str, entries: Iterable[Entry] = ()):
        self.what = what
        self._entries: dict[str, Entry] = {e.name: e for e in entries}

    def register(
        self,
        name: str,
        factory: Callable[..., Any],
        help: str,
        *,
        options: Mapping[str, Option] | None = None,
        **fields: Any,
    ) -> Entry:
        name = name.lower()
        if name in self._entries:
            raise ValueError(f"{self.what} {name!r} is registered twice")
        entry = Entry(name, factory, help, dict(options or {}), **fields)
        self._entries[name] = entry
        return entry

    def extended(self, what: str | None = None) -> Registry:
        """A copy to add entries to (e.g. the live command's sources = these + replay:)."""
        return Registry(what or self.what, self._entries.values())

    @property
    def names(self) -> list[str]:
        return list(self._entries)

    def __contains__(self, name: str) -> bool:
        return name.lower() in self._entries

    def entry(self, name: str) -> Entry:
        return self._entries[name.lower()]

    # -- help texts

    def _groups(self) -> list[tuple[str, list[Entry]]]:
        """(shown name, entries): URL schemes with the same help are shown once, as rtsp|http://..."""
        groups: list[tuple[str, list[Entry]]] = []
        for e in self._entries.values():
            if e.url and groups and groups[-1][1][0].url and groups[-1][1][0].help == e.help:
                groups[-1][1].append(e)
                groups[-1] = ("|".join(x.name for x in groups[-1][1]) + "://...", groups[-1][1])
            else:
                groups.append((e.short(), [e]))
        return groups

    def choices(self, sep: str = " | ") -> str:
        """The schemes with their argument and required options, for one-line help and errors."""
        return sep.join(name for name, _ in self._groups())

    def usage(self, name: str) -> str:
        return self.entry(name).usage()

    def describe(self, indent: str = "  ") -> str:
        """Multi-line help: every scheme's full usage, what it is, its argument and options."""
        lines = [f"{self.what} specs: scheme[:arg][?key=value&...]"]
        for shown, group in self._groups():
            e = group[0]
            lines.append(f"{indent}{shown if e.url else e.usage()}")
            lines.append(f"{indent}    {e.help}")
            if e.arg and e.arg_help:
                lines.append(f"{indent}    {e.arg}: {e.arg_help}")
            for k, o in e.options.items():
                if o.help:
                    lines.append(f"{indent}    {k}: {o.help}")
        return "\n".join(lines)

    # -- parsing and opening

    def parse(self, text: str) -> tuple[Entry, Spec]:
        """The entry and the typed Spec for `text`; SpecError names what is wrong."""
        urls = [e.name for e in self._entries.values() if e.url]
        if not isinstance(text, str) or not text.strip():
            raise SpecError(f"expected a {self.what} spec string, one of: {self.choices()}; got {text!r}")
        spec = parse_spec(text, self.what, urls)
        entry = self._entries.get(spec.scheme)
        if entry is None:
            raise SpecError(f"unknown {self.what} {spec.text!r}; expected one of: {self.choices()}")
        if entry.url:
            if "://" not in spec.text:
                raise SpecError(f"{self.what} {spec.text!r}: give the whole URL, {entry.name}://HOST/PATH")
            return entry, spec
        where = f"{self.what} {spec.text!r}"
        arg = spec.arg
        if arg is not None and not entry.arg:
            raise SpecError(f"{where}: {entry.name} takes no ':' argument; use {entry.usage()}")
        if arg is None and entry.arg_required:
            what = entry.arg_help or entry.arg
            raise SpecError(f"{where}: give the {what}, {entry.name}:{entry.arg}")
        if arg is not None:
            try:
                arg = entry.arg_kind.parse(arg)
            except ValueError:  # a Kind raises ValueError(text): the message below says all of it
                raise SpecError(
                    f"{where}: {entry.arg} {spec.arg!r} is not {entry.arg_kind.expected}; usage {entry.usage()}"
                ) from None
        typed = {}
        for key, value in spec.options.items():
            option = entry.options.get(key)
            if option is None:
                allowed = ", ".join(entry.options) if entry.options else f"none ({entry.name} takes no options)"
                raise SpecError(f"{where}: unknown option {key!r}; allowed: {allowed}")
            try:
                typed[key] = option.kind.parse(value)
            except ValueError:
                raise SpecError(f"{where}: option {key}={value!r} is not {option.kind.expected}") from None
        missing = [k for k, o in entry.options.items() if o.required and k not in typed]
        if missing:
            need = "&".join(f"{k}={entry.options[k].shown}" for k in missing)
            helps = "; ".join(f"{k}: {entry.options[k].help}" for k in missing if entry.options[k].help)
            raise SpecError(f"{where}: give ?{need}" + (f" ({helps})" if helps else "") + f"; usage {entry.usage()}")
        return entry, Spec(spec.text, spec.scheme, arg, typed)

    def open(self, text: str, **context: Any) -> Any:
        """Build the object a spec names: ``entry.factory(typed_spec, **context)``."""
        entry, spec = self.parse(text)
        return entry.factory(spec, **context)


__all__ = [
    "BOOL",
    "FLOAT",
    "INT",
    "PATH",
    "SIZE",
    "STR",
    "Entry",
    "Kind",
    "Option",
    "Registry",
    "Spec",
    "SpecError",
    "choice",
    "or_none",
    "parse_spec",
]
