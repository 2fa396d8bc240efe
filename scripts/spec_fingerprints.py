#!/usr/bin/env python
"""Fingerprints and constants of src/softpond/data/spec.md, the port specification, against the code.

The spec (src/softpond/data/spec.md) is written by hand, but every formula section names the functions it specifies in
a marker ``<!-- spec-of: MODULE.FUNCTION sha256:HASH -->`` and every number it states is a row
of its constants table (``| name | value | source |``). This script (and tests/test_spec.py,
which uses it) recomputes both from the code:

- the fingerprint of a function is the first 16 hex digits of the sha256 of
  ``inspect.getsource`` with every run of whitespace made one space: a change of a formula, a
  constant or the operation order (not of indentation) changes it;
- a constant whose source is a module attribute (``softpond.shading.materials.TERRAIN_TILE``,
  ``...SKY_DEFAULTS["zenith"]``) must equal the stated value; one whose source is a
  fingerprinted function must appear among that function's number literals, and every number
  literal of a fingerprinted function (beyond ``TRIVIAL``) must be stated in the table;
- the stage table is ``softpond.stages``' and the table of uniform records
  (``<!-- uniforms:begin -->`` ... ``<!-- uniforms:end -->``) is made from the field comments
  of the record classes in ``softpond.shading.uniforms``: a field without one, or a table that
  is not what they say, is a problem (``--tables`` rewrites both tables, ``--update`` them and the
  fingerprints). ``kit_field_problems``
  holds a kit's manifest ``uniforms`` to that table: every field written is defined, and every
  defined field is written.

    python scripts/spec_fingerprints.py            # list the markers: ok / stale, and problems
    python scripts/spec_fingerprints.py --tables   # rewrite the generated tables (scripts/regenerate.py runs this)
    python scripts/spec_fingerprints.py --update   # ... and, after re-reading the sections, new hashes

Exit 0 when the spec matches the code, 1 when it does not (or after ``--update``, when only
constants are still wrong).
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import importlib
import inspect
import io
import re
import sys
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "src" / "softpond" / "data" / "spec.md"  # the checkout's (--update rewrites it)
MARKER = re.compile(r"<!-- spec-of: (?P<name>[\w.]+) sha256:(?P<hash>[0-9a-f]*) -->")
ROW = re.compile(r"^\| `?(?P<name>[^`|]+?)`? \| `(?P<value>[^`]+)` \| `(?P<source>[^`]+)` \|")
# Literals that are structure rather than constants (indices, halves, "1 - x", "2 t"): not
# required in the table (they are still covered by the fingerprint).
TRIVIAL = {0.0, 1.0, 2.0, 3.0, 0.5}


def resolve(qualname: str):
    """``softpond.a.b.name`` -> the object (the longest importable module prefix, then attributes)."""
    parts = qualname.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(qualname)


def fingerprint(qualname: str) -> str:
    src = inspect.getsource(resolve(qualname))
    return hashlib.sha256(" ".join(src.split()).encode()).hexdigest()[:16]


def number_literals(qualname: str) -> set[float]:
    """The numbers written in a function's source (a leading minus is a separate token)."""
    out = set()
    for tok in tokenize.generate_tokens(io.StringIO(inspect.getsource(resolve(qualname))).readline):
        if tok.type == tokenize.NUMBER:
            out.add(float(ast.literal_eval(tok.string)))
    return out


STAGES_BEGIN, STAGES_END = "<!-- stages:begin -->", "<!-- stages:end -->"


def stage_table() -> str:
    """The spec's stage table, from the single table of stages (``softpond.stages``)."""
    from softpond import stages

    rows = ["| stage | source | channels | kind | paper / demo | what it holds |", "| --- | --- | --- | --- | --- | --- |"]
    for st in stages.STAGES:
        chans = ", ".join(st.channels) if st.channels else "1"
        rows.append(f"| `{st.name}` | {st.source} | {chans} | {st.kind} | {st.paper and '`' + st.paper + '`'} | {st.meaning} |")
    return "\n".join(rows)


def _block(text: str, begin: str, end: str) -> str | None:
    if begin not in text or end not in text:
        return None
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n")


def _replace_block(text: str, begin: str, end: str, table: str) -> str:
    head, rest = text.split(begin, 1)
    return head + begin + "\n" + table + "\n" + end + rest.split(end, 1)[1]


def stage_block(text: str) -> str | None:
    return _block(text, STAGES_BEGIN, STAGES_END)


UNIFORMS_BEGIN, UNIFORMS_END = "<!-- uniforms:begin -->", "<!-- uniforms:end -->"
_FIELD_LINE = re.compile(r"^\s+(?P<name>\w+): [^#]*?(?:#\s?(?P<text>.*))?$")
_COMMENT_LINE = re.compile(r"^\s+#\s?(?P<text>.*)$")


def field_definitions(cls) -> dict[str, str]:
    """A record class's fields -> their definitions: the comment after each field, continued by
    the comment-only lines below it (``softpond.shading.uniforms``); '' for a field without one."""
    lines = inspect.getsource(cls).splitlines()
    out: dict[str, list[str]] = {}
    current = None
    for line in lines[1:]:
        m = _FIELD_LINE.match(line)
        if m and m["name"] in cls._fields and m["name"] not in out:
            current = m["name"]
            out[current] = [m["text"].strip()] if m["text"] else []
        elif current is not None and (c := _COMMENT_LINE.match(line)):
            out[current].append(c["text"].strip())
        else:
            current = None
    return {name: " ".join(out.get(name, [])) for name in cls._fields}


def uniform_records() -> list[tuple[list[str], type]]:
    """The kit's uniform records (``FrameUniforms``' fields, in order), grouped by their class:
    [(record names, class)] (terrain, column and textured are all ``Surface``)."""
    import typing

    from softpond.shading import uniforms

    hints = typing.get_type_hints(uniforms.FrameUniforms)
    groups: dict[type, list[str]] = {}
    for name in uniforms.FrameUniforms._fields:
        groups.setdefault(hints[name], []).append(name)
    return [(names, cls) for cls, names in groups.items()]


def uniform_table() -> str:
    """The spec's table of uniform records, from the record classes' field comments."""
    rows = ["| field | definition |", "| --- | --- |"]
    for names, cls in uniform_records():
        for field, text in field_definitions(cls).items():
            rows.append(f"| {', '.join(f'`{r}.{field}`' for r in names)} | {text} |")
    return "\n".join(rows)


def uniform_problems() -> list[str]:
    """Record fields without a definition (a comment) in softpond.shading.uniforms, or with a
    ``|``, which would end the table's cell."""
    out = []
    for _, cls in uniform_records():
        for field, text in field_definitions(cls).items():
            where = f"softpond.shading.uniforms.{cls.__name__}.{field}"
            if not text:
                out.append(f"{where}: no definition (a comment after the field: shape, space or units, formula "
                           "from scene keys)")
            elif "|" in text:
                out.append(f"{where}: its definition has a '|', which would end the spec table's cell")
    return out


def spec_fields(text: str) -> set[str]:
    """``record.field`` of every row of the spec's table of uniform records."""
    block = _block(text, UNIFORMS_BEGIN, UNIFORMS_END) or ""
    return {name for line in block.splitlines()[2:] for name in re.findall(r"`(\w+\.\w+)`", line.split(" | ")[0])}


def kit_field_problems(text: str, uniforms: dict) -> list[str]:
    """A kit manifest's ``uniforms`` ({record: {field: value}}) against the spec's table: a
    field the kit writes that the spec does not define, or one the spec defines that it does not write."""
    written = {f"{r}.{f}" for r, fields in uniforms.items() for f in fields}
    defined = spec_fields(text)
    return ([f"the kit writes uniforms.{n}, which the spec does not define" for n in sorted(written - defined)]
            + [f"the spec defines uniforms.{n}, which the kit does not write" for n in sorted(defined - written)])


def markers(text: str) -> list[tuple[str, str]]:
    return [(m["name"], m["hash"]) for m in MARKER.finditer(text)]


def constants(text: str) -> list[dict]:
    return [m.groupdict() for line in text.splitlines() if (m := ROW.match(line))]


def _values(v) -> list:
    """The numbers of a value or (nested) tuple, as they are (a float32 stays one)."""
    if isinstance(v, (tuple, list)):
        return [x for e in v for x in _values(e)]
    if getattr(v, "ndim", 0):
        return list(v.ravel())
    return [v]


def _same(code_value, stated: float) -> bool:
    """A float32 constant equals the stated number rounded to float32; others exactly."""
    dtype = getattr(code_value, "dtype", None)
    if dtype is not None and dtype.kind == "f":
        return bool(code_value == dtype.type(stated))
    return float(code_value) == float(stated)


def _attribute(source: str):
    """``module.NAME`` or ``module.NAME["key"]`` -> its value."""
    m = re.fullmatch(r"([\w.]+)(?:\[\"(\w+)\"\])?", source)
    if m is None:
        raise ValueError(f"malformed source {source!r}")
    obj = resolve(m[1])
    return obj[m[2]] if m[2] else obj


def problems(text: str) -> list[str]:
    """Everything in which the spec's markers and constants table disagree with the code."""
    out = []
    block = stage_block(text)
    if block is None:
        out.append(f"the stage table markers {STAGES_BEGIN} ... {STAGES_END} are missing")
    elif block != stage_table():
        out.append("the stage table differs from softpond.stages: `python scripts/spec_fingerprints.py --tables`")
    out += uniform_problems()
    block = _block(text, UNIFORMS_BEGIN, UNIFORMS_END)
    if block is None:
        out.append(f"the uniform table markers {UNIFORMS_BEGIN} ... {UNIFORMS_END} are missing")
    elif block != uniform_table():
        out.append("the uniform table differs from the field comments of softpond.shading.uniforms: "
                   "`python scripts/spec_fingerprints.py --tables`")
    fingerprinted = {}
    for name, h in markers(text):
        try:
            now = fingerprint(name)
        except (ImportError, AttributeError, TypeError, OSError) as e:
            out.append(f"spec-of {name}: cannot read its source ({e})")
            continue
        fingerprinted[name] = True
        if h != now:
            out.append(f"spec-of {name}: stale (spec sha256:{h}, code sha256:{now}): re-read the section, "
                       "then `python scripts/spec_fingerprints.py --update`")
    stated: dict[str, set[float]] = {}
    for row in constants(text):
        name, src = row["name"], row["source"]
        try:
            value = ast.literal_eval(row["value"])
        except (ValueError, SyntaxError):
            out.append(f"constant {name}: value {row['value']!r} is not a number or tuple")
            continue
        if src in fingerprinted:
            lits = number_literals(src)
            for v in map(float, _values(value)):
                if abs(v) not in lits:
                    out.append(f"constant {name} = {row['value']}: {abs(v)!r} is not a literal of {src}")
                stated.setdefault(src, set()).add(abs(v))
            continue
        try:
            actual = _attribute(src)
        except (ImportError, AttributeError, KeyError, ValueError) as e:
            out.append(f"constant {name}: source {src} not found ({e})")
            continue
        try:
            a, b = _values(actual), _values(value)
        except (TypeError, ValueError):
            out.append(f"constant {name}: {src} = {actual!r} is not numeric")
            continue
        if len(a) != len(b) or not all(_same(x, y) for x, y in zip(a, b)):
            out.append(f"constant {name}: spec says {row['value']}, {src} is {actual!r}")
    for name in fingerprinted:
        missing = sorted(number_literals(name) - TRIVIAL - stated.get(name, set()))
        if missing:
            out.append(f"spec-of {name}: its literals {missing} are not in the constants table")
    return out


def update_tables(text: str) -> str:
    """The spec with its generated tables (stages, uniform records) made again from the code."""
    if stage_block(text) is not None:
        text = _replace_block(text, STAGES_BEGIN, STAGES_END, stage_table())
    if _block(text, UNIFORMS_BEGIN, UNIFORMS_END) is not None:
        text = _replace_block(text, UNIFORMS_BEGIN, UNIFORMS_END, uniform_table())
    return text


def update(text: str) -> str:
    """``update_tables``, and every marker's fingerprint the code's (after re-reading its section)."""
    return MARKER.sub(lambda m: f"<!-- spec-of: {m['name']} sha256:{fingerprint(m['name'])} -->",
                      update_tables(text))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--update", action="store_true", help="rewrite the fingerprints in the spec")
    ap.add_argument("--tables", action="store_true",
                    help="rewrite the generated tables only (a stale fingerprint stays a problem: its section "
                         "is re-read by hand, then --update)")
    ap.add_argument("--spec", default=str(SPEC), help="the spec file (default: src/softpond/data/spec.md)")
    args = ap.parse_args(argv)
    path = Path(args.spec)
    text = path.read_text()
    if args.update or args.tables:
        from softpond.outputs import write_file

        text = (update if args.update else update_tables)(text)
        write_file(path, text.encode())
    for name, h in markers(text):
        try:
            state = "ok" if fingerprint(name) == h else "stale"
        except Exception as e:  # noqa: BLE001 - reported below
            state = f"unreadable ({e})"
        print(f"{state:5} {name} sha256:{h}")
    found = problems(text)
    for p in found:
        print(f"spec_fingerprints: {p}", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
