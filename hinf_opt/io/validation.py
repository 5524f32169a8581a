"""Checks of input: JSON files against the shipped schemas (hinf_opt/io/schema/*.schema.json, with
``jsonschema``) and solver settings.  Every message names the file or argument, the place, what
was expected and what was given."""

from __future__ import annotations

import functools
import json
import math
import numbers
from importlib import resources

from ..errors import ModelError

__all__ = ["SettingError", "schema", "validate_document", "load_json", "check_int",
           "check_real", "check_choice"]


class SettingError(ModelError):
    """A solver or command setting out of range: names the setting, what was expected and what
    was given.  (A `ModelError`, as these settings errors were before.)"""

    def __init__(self, name: str, expected: str, got):
        self.setting, self.expected, self.got = name, expected, got
        self.problem, self.source, self.field = f"expected {expected}, got {got!r}", None, name
        Exception.__init__(self, f"{name}: expected {expected}, got {got!r}")


# ---- settings ---------------------------------------------------------------------------------
def check_int(name: str, value, minimum: int | None = None, *, allow_none: bool = False,
              hi: int | None = None):
    """``value`` as an int (>= ``minimum``, <= ``hi``); bools and non-integral numbers are
    refused."""
    what = "an integer" + (f" >= {minimum}" if minimum is not None else "") + \
        (f" and <= {hi}" if hi is not None else "")
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, numbers.Real) and not isinstance(value, bool) and \
                math.isfinite(value) and float(value).is_integer():
            value = int(value)
        else:
            raise SettingError(name, what + (" or None" if allow_none else ""), value)
    value = int(value)
    if (minimum is not None and value < minimum) or (hi is not None and value > hi):
        raise SettingError(name, what + (" or None" if allow_none else ""), value)
    return value


def check_real(name: str, value, *, lo=None, hi=None, lo_open=False, hi_open=False,
               allow_none: bool = False):
    """``value`` as a finite float in the given interval."""
    if value is None and allow_none:
        return None
    lb = "(" if lo_open else "["
    rb = ")" if hi_open else "]"
    if lo is not None and hi is not None:
        what = f"a number in {lb}{lo:g}, {hi:g}{rb}"
    elif lo is not None:
        what = f"a number {'>' if lo_open else '>='} {lo:g}"
    elif hi is not None:
        what = f"a number {'<' if hi_open else '<='} {hi:g}"
    else:
        what = "a finite number"
    if allow_none:
        what += " or None"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SettingError(name, what, value)
    v = float(value)
    if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) or \
            (hi is not None and (v >= hi if hi_open else v > hi)):
        raise SettingError(name, what, value)
    return v


def check_choice(name: str, value, choices):
    if value not in choices:
        raise SettingError(name, "one of " + ", ".join(repr(c) for c in choices), value)
    return value


# ---- JSON documents -----------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def schema(name: str) -> dict:
    """A shipped schema: ``"model"`` or ``"result"``."""
    text = resources.files("hinf_opt.io").joinpath("schema", f"{name}.schema.json").read_text()
    return json.loads(text)


@functools.lru_cache(maxsize=None)
def _validator(name: str):
    import jsonschema

    s = schema(name)
    cls = jsonschema.validators.validator_for(s)
    cls.check_schema(s)
    return cls(s)


def _path(parts) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _show(v) -> str:
    try:
        s = json.dumps(v)
    except (TypeError, ValueError):
        s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


_TYPES = {"number": "a number", "integer": "an integer", "string": "a string",
          "array": "a list", "object": "an object", "boolean": "true or false", "null": "null"}


def _expected_type(t) -> str:
    ts = [t] if isinstance(t, str) else list(t)
    return " or ".join(_TYPES.get(x, x) for x in ts)


def _describe(err) -> tuple[str, str]:
    """(field, problem) of one jsonschema error."""
    path = list(err.absolute_path)
    v, inst = err.validator, err.instance
    if v == "required":
        missing = [k for k in err.validator_value if not (isinstance(inst, dict) and k in inst)]
        key = missing[0] if missing else "?"
        return _path(path + [key]), "missing (a required field)"
    field = _path(path) or "(top level)"
    desc = err.schema.get("description") if isinstance(err.schema, dict) else None
    if v == "type":
        return field, f"expected {_expected_type(err.validator_value)}, got {_show(inst)}"
    if v in ("enum", "const"):
        vals = err.validator_value if v == "enum" else [err.validator_value]
        return field, f"expected {' or '.join(_show(x) for x in vals)}, got {_show(inst)}"
    if v in ("anyOf", "oneOf"):
        # an alternative that fails only deeper inside (e.g. one bad entry of a list) names
        # that entry; if every alternative fails here, name the alternatives
        deeper = [e for e in err.context if len(e.relative_path) > 0]
        if deeper:
            from jsonschema.exceptions import best_match

            return _describe(best_match(deeper))
        return field, f"expected {desc or 'another form'}, got {_show(inst)}"
    if v == "contains":
        return field, f"expected {desc or 'another list'}, got {_show(inst)}"
    if v == "dependentRequired":
        needs = [(k, d) for k, deps in err.validator_value.items() if k in inst for d in deps
                 if d not in inst]
        key, dep = needs[0] if needs else ("?", "?")
        return _path(path + [key]), f"given without '{dep}', which it needs"
    if v == "minItems":
        return field, f"expected at least {err.validator_value} item(s), got {len(inst)}"
    if v == "maxItems":
        return field, f"expected at most {err.validator_value} item(s), got {len(inst)}"
    if v == "minLength":
        return field, f"expected a non-empty string, got {_show(inst)}"
    if v == "minProperties":
        return field, f"expected at least {err.validator_value} entr(y/ies), got none"
    if v in ("minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum"):
        op = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=",
              "exclusiveMaximum": "<"}[v]
        return field, f"expected a value {op} {err.validator_value}, got {_show(inst)}"
    return field, err.message


def validate_document(doc, name: str, source: str) -> None:
    """Raise `ModelError` (file, field, what was expected, what was given) unless ``doc``
    conforms to the shipped schema ``name``; the first problems in document order are named."""
    errors = sorted(_validator(name).iter_errors(doc),
                    key=lambda e: ([str(p) for p in e.absolute_path], e.validator))
    if not errors:
        return
    # an error inside a list or object also shows up as anyOf failures of its parents: name the
    # most specific ones
    described = list(dict.fromkeys(_describe(e) for e in errors))
    field, problem = described[0]
    more = [f"{f}: {p}" for f, p in described[1:4]]
    if more:
        problem += f" (also: {'; '.join(more)}" + \
            (f"; and {len(described) - 4} more" if len(described) > 4 else "") + ")"
    raise ModelError(problem, source=source, field=field)


def _no_duplicates(pairs):
    d = {}
    for k, v in pairs:
        if k in d:
            raise ValueError(f"duplicate key {k!r} in one object")
        d[k] = v
    return d


#: the largest JSON file (model, result) read: far above any real one, below what would
#: exhaust memory
MAX_JSON_BYTES = 256 << 20


def read_json_bytes(path, what: str = "file") -> bytes:
    """The bytes of a JSON input file: a regular file only (a FIFO or a device is refused
    without blocking), at most `MAX_JSON_BYTES`; errors are `ModelError`s naming the file."""
    from pathlib import Path

    from .safeio import InputFileError, read_regular

    p = Path(path)
    if p.is_dir():
        raise ModelError(f"is a folder, not a {what}", source=str(p))
    try:
        return read_regular(p, limit=MAX_JSON_BYTES, what=what)
    except InputFileError as exc:
        raise ModelError(exc.reason, source=str(p)) from None


def parse_json_bytes(data: bytes, source: str, what: str = "file") -> object:
    """Parse JSON strictly (UTF-8, no duplicate keys); errors are `ModelError`s that name
    the source and, for syntax errors, the line and column."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ModelError(f"not UTF-8 text (byte {exc.start})", source=source) from None
    if not text.strip():
        raise ModelError("empty (no JSON document)", source=source)
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise ModelError(f"not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})",
                         source=source) from None
    except ValueError as exc:  # duplicate key
        raise ModelError(f"not valid JSON ({exc})", source=source) from None
    except RecursionError:
        raise ModelError("not valid JSON (nested too deeply)", source=source) from None


def load_json(path, what: str = "file") -> object:
    """Parse a JSON file strictly (see `read_json_bytes` and `parse_json_bytes`)."""
    return parse_json_bytes(read_json_bytes(path, what), str(path), what)
