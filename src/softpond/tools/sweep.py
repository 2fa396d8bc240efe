"""``softpond sweep SWEEP.toml``: render a set of parameter values into a data set folder.

A sweep file (docs/scale.md, "Sweep files"; examples/sweep/sweep.toml)::

    scene = "pond.toml"         # optional: a scene file (default: the embedded scene)
    output = "dataset"          # optional: the data set folder (-o overrides it)
    stages = false              # optional: also every stage of each item (stages/NAME/)

    [sweep]
    mode = "product"            # every combination (the last key varies fastest), or "list"
    link = [["light.direction", "sky.horizon"]]  # optional: keys that vary together (one axis)
    [sweep.params]
    "water.refract_bias" = [-0.5, 0.0, 0.5]
    time = [0.0, 1.5]
    size = ["256x256"]

``[sweep.params]`` maps each key to its list of values: ``time`` (seconds), ``size`` (``"WxH"``
or ``[W, H]``) or any scene file key as ``table.key`` (docs/scenes.md; a sub-table's key as
``water.material.spec_power``; a ``[[mesh]]`` table's as ``mesh.N.key`` or ``mesh.NAME.key``,
``config.key_check``). ``mode = "list"`` takes the lists side by side (all of one length): item
i has every key's i-th value. In a product, ``link`` groups keys that vary together, side by
side as in a list, one axis of the product (``_axes``): a light's direction with the sky's
colours (a time of day), a boat's and its sail's positions. Relative paths (``scene``, ``output``, path values)
resolve against the sweep file's folder, and stay in it (``files.confined``): ``output`` always
(a downloaded sweep file must not write over a data set elsewhere; ``-o`` is the user's choice),
the files read unless ``--allow-folder`` allows their folder.

Everything is checked before anything renders: the file's keys and each value by the scene
model's own checks (``config.SCHEMA``), then every item's scene as ``softpond render`` would
build it (``batch.check_items``), so a bad value in item 37 fails before item 0 renders. The
items render on this machine's cores or a Dask cluster (``tools.batch``).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path

from ..cliargs import CliError, add_allow_folder, allow_folders, parse_size, progress

MODES = ("product", "list")
SWEEP_KEYS = ("mode", "params", "link")  # the [sweep] table's keys
TOP_KEYS = ("scene", "output", "stages", "sweep")
SPECIAL = ("time", "size")  # parameter keys that are not scene keys
OUTPUT_HINT = "a sweep file's output lies inside its folder; give -o FOLDER to write elsewhere"


def _read(path: Path) -> dict:
    from ..scene import SceneError
    from ..scene.checks import show_value
    from ..scene.config import MAX_SCENE_BYTES
    from ..scene.files import read_regular_file

    data = read_regular_file(path, "sweep", MAX_SCENE_BYTES)
    try:
        return tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError, RecursionError) as e:
        raise SceneError(f"{path}: malformed TOML: {show_value(' '.join(str(e).split()), 200)}") from None


def _shown(key) -> str:
    """A parameter key as a message shows it: itself when plain, else escaped (``config._key``),
    so a key with a newline or an escape byte cannot cut or garble the line."""
    from ..scene.config import _key

    return _key(key)


def _value(src: str, key: str, i: int, v):
    """A parameter's i-th value checked on its own (the scene model's check of the key), in the
    form the item keeps: a float for time, [W, H] for size, the TOML value otherwise."""
    import argparse

    from ..scene import checks
    from ..scene.checks import show_value

    where = f"{src}: [sweep.params] {_shown(key)}: value {i} ({show_value(v, 40)})"
    if key == "size":
        try:
            if isinstance(v, str):
                return list(parse_size(v))
            return list(checks.size(v))
        except (argparse.ArgumentTypeError, checks.Bad):
            raise CliError(f"{where}: expected \"WxH\" or [W, H], each in 1..{checks.MAX_SIDE}") from None
    check = checks.finite if key == "time" else _scene_check(src, key)
    try:
        check(v)
    except checks.Bad as e:
        raise CliError(f"{where}: expected {e.expected}") from None
    return float(v) if key == "time" else v


def _scene_check(src: str, key: str):
    from ..scene.config import accepted_keys
    from .batch import scene_key_check

    check = scene_key_check(key)
    if check is None or "." not in key:
        raise CliError(f"{src}: [sweep.params] {_shown(key)}: unknown key: expected time, size or a scene key "
                       f"{accepted_keys()}")
    if isinstance(check, dict):
        raise CliError(f"{src}: [sweep.params] {_shown(key)}: a table; sweep its keys "
                       f"({', '.join(f'{key}.{k}' for k in check)})")
    return check


def _axes(src: str, link, values: dict) -> list[list[str]]:
    """The axes of a product sweep: each ``[sweep] link`` group (keys of ``[sweep.params]`` whose
    lists, all of one length, vary together: item i of the axis takes every key's i-th value) is
    one axis, every other key one of its own; in the order of their first key in
    ``[sweep.params]``, so the last varies fastest. CliError naming the group or key that is
    wrong: not a list of lists of 2 or more keys, a key that is not a parameter, one in two
    groups, lists of different lengths."""
    from ..scene.checks import show_value

    where = f"{src}: [sweep] link"
    if not isinstance(link, list) or not all(isinstance(g, list) and len(g) >= 2 and all(isinstance(k, str) for k in g)
                                             for g in link):
        raise CliError(f"{where}: expected a list of groups of 2 or more [sweep.params] keys that vary together, "
                       f"e.g. [[\"light.direction\", \"sky.horizon\"]], got {show_value(link)}")
    group_of: dict[str, int] = {}
    for g, group in enumerate(link):
        for k in group:
            if k not in values:
                raise CliError(f"{where}[{g}]: {_shown(k)} is not a key of [sweep.params] (its keys: "
                               f"{', '.join(map(_shown, values))})")
            if k in group_of:
                raise CliError(f"{where}[{g}]: {_shown(k)} is in link[{group_of[k]}] already (a key varies on one axis)")
            group_of[k] = g
            if len(values[k]) != len(values[group[0]]):
                raise CliError(f"{where}[{g}]: linked keys need lists of one length: {_shown(k)} has "
                               f"{len(values[k])} values, {_shown(group[0])} {len(values[group[0]])}")
    axes, seen = [], set()
    for k in values:
        if k in group_of:
            if group_of[k] not in seen:
                seen.add(group_of[k])
                axes.append([x for x in values if group_of.get(x) == group_of[k]])
        else:
            axes.append([k])
    return axes


def load_sweep(path, output=None, allow=()):
    """(items, param keys, data set folder, info) of a sweep file, every item checked. Its
    ``scene`` and path values lie in its folder or an ``allow``-ed one (``files.confined``), its
    ``output`` in its folder (``output``, the command line's ``-o``, replaces it);
    ``example:NAME`` names a shipped example scene."""
    from .. import resources
    from ..scene import checks
    from ..scene.checks import show_value
    from ..scene.files import confined
    from . import batch

    path = Path(path)
    src = str(path)
    doc = _read(path)
    base = path.absolute().parent
    for k in doc:
        if k not in TOP_KEYS:
            raise CliError(f"{src}: unknown top-level key {show_value(k, 40)} (a sweep file has {', '.join(TOP_KEYS)})")
    scene = doc.get("scene")
    if scene is not None and (not isinstance(scene, str) or not scene):
        raise CliError(f"{src}: scene: expected a scene file path, got {show_value(scene)}")
    if scene and scene.startswith(resources.EXAMPLE_PREFIX):  # a shipped example: softpond's own data
        try:
            scene = resources.scene_arg(scene)
        except ValueError as e:
            raise CliError(f"{src}: scene: {e}") from None
    elif scene:
        scene = str(confined(scene, base, f"{src}: scene", allow))
    stages = doc.get("stages", False)
    if not isinstance(stages, bool):
        raise CliError(f"{src}: stages: expected true or false, got {show_value(stages)}")
    if output is None:
        out = doc.get("output")
        if out is None:
            raise CliError(f"{src}: no data set folder: give -o FOLDER or output = \"FOLDER\" in the file")
        if not isinstance(out, str) or not out:
            raise CliError(f"{src}: output: expected a folder path, got {show_value(out)}")
        # written, not read: --allow-folder does not reach it; -o is the user's own choice
        output = str(confined(out, base, f"{src}: output", hint=OUTPUT_HINT))
    sweep = doc.get("sweep")
    if not isinstance(sweep, dict):
        raise CliError(f"{src}: expected a [sweep] table with [sweep.params]")
    for k in sweep:
        if k not in SWEEP_KEYS:
            raise CliError(f"{src}: [sweep] {show_value(k, 40)}: unknown key (known: {', '.join(SWEEP_KEYS)})")
    mode = sweep.get("mode", "product")
    if mode not in MODES:
        raise CliError(f"{src}: [sweep] mode: expected one of {', '.join(map(repr, MODES))}, got {show_value(mode)}")
    params = sweep.get("params")
    if not isinstance(params, dict) or not params:
        raise CliError(f"{src}: [sweep.params]: expected a table of KEY = [values...], got {show_value(params)}")
    values = {}
    for key, vals in params.items():
        if not isinstance(vals, list) or not vals:
            raise CliError(f"{src}: [sweep.params] {show_value(key, 40)}: expected a non-empty list of values, "
                           f"got {show_value(vals)}")
        if len(vals) > batch.MAX_ITEMS:
            raise CliError(f"{src}: [sweep.params] {_shown(key)}: at most {batch.MAX_ITEMS} values, got {len(vals)}")
        if key not in SPECIAL:
            _scene_check(src, key)
        values[key] = [_value(src, key, i, v) for i, v in enumerate(vals)]
        if key not in SPECIAL and batch.scene_key_check(key) is checks.path:
            values[key] = [str(confined(v, base, f"{src}: [sweep.params] {_shown(key)}: value {i}", allow))
                           for i, v in enumerate(values[key])]
    keys = list(values)
    if mode == "list" and "link" in sweep:
        raise CliError(f"{src}: [sweep] link: only with mode = \"product\" (a list sweep takes every key side by side)")
    if mode == "list":
        n = len(values[keys[0]])
        for k in keys[1:]:
            if len(values[k]) != n:
                raise CliError(f"{src}: [sweep.params] {_shown(k)}: mode = \"list\" needs lists of one length: "
                               f"{len(values[k])} values, {_shown(keys[0])} has {n}")
        rows = [dict(zip(keys, vs)) for vs in zip(*(values[k] for k in keys))]
    else:
        axes = _axes(src, sweep.get("link", []), values)
        n = math.prod(len(values[axis[0]]) for axis in axes)
        if n > batch.MAX_ITEMS:
            raise CliError(f"{src}: [sweep.params]: the product has {n} items, more than {batch.MAX_ITEMS}")
        rows = []
        for picks in itertools.product(*(range(len(values[axis[0]])) for axis in axes)):
            at = {k: i for axis, i in zip(axes, picks) for k in axis}
            rows.append({k: values[k][at[k]] for k in keys})

    scene_sha = batch.file_sha256(scene)
    items = []
    for i, row in enumerate(rows):
        sets = [batch.set_text(k, v, base) for k, v in row.items() if k not in SPECIAL]
        items.append(batch.make_item(i, row, scene, scene_sha, sets, row.get("time", 0.0), row.get("size"), stages,
                                     allow))

    def where(item):
        shown = ", ".join(f"{k}={batch.manifest_value(v, k)}" for k, v in item.params.items())
        return f"{src}: item {item.index} ({show_value(shown, 120)[1:-1]}): "

    items = batch.check_items(items, where)
    info = {"made_by": "softpond sweep", "sweep": str(path.absolute()), "mode": mode, "params": values,
            **({"link": sweep["link"]} if "link" in sweep else {}), "scene": scene, "stages": stages}
    return items, keys, output, info


def command_info(args) -> dict:
    """What ``dataset.json`` says of the command that made it: the line as typed and its folder."""
    from ..cliargs import command_line

    return {"command": command_line(getattr(args, "argv", ["sweep", args.sweep])), "cwd": str(Path.cwd())}


def cmd_sweep(args) -> int:
    from . import batch

    batch.check_executor_args(args)
    output = args.output
    dataset_check = None
    if output is not None:  # the command line's folder first: a bad one fails before the file is read
        dataset_check = batch.Dataset.check(output, "-o")
    from ..resources import scene_arg

    items, keys, output, info = load_sweep(scene_arg(args.sweep), output, allow_folders(args))  # or example:sweep
    info = {**info, **command_info(args)}
    dataset = dataset_check or batch.Dataset.check(output, "output")
    say = (lambda msg: None) if args.quiet else (lambda msg: progress(msg, False))
    if args.dry_run:
        print(f"{len(items)} items into {output}")
        for it in items:
            print(f"{it.name}  {it.command(f'{output}/images/{it.name}.png')}")
        return 0
    summary = batch.run_command(items, dataset, batch.executor_for(args.workers, args.scheduler), keys, info=info,
                                quiet=args.quiet, say=say)
    return 1 if summary is None else 0


def register(subparsers) -> None:
    from .batch import add_executor_args

    p = subparsers.add_parser(
        "sweep", help="render every combination of parameter values into a data set folder (docs/scale.md)",
        description="Render the items of SWEEP.toml (scene keys, time, size) into a data set folder: images, "
                    "optional stages, manifest.csv with each item's parameters, pixel SHA-256 and timings. "
                    "Resumable: complete items are kept.",
    )
    p.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (docs/scale.md, 'Sweep files'), or example:sweep")
    p.add_argument("-o", "--output", default=None, metavar="FOLDER",
                   help="the data set folder (default: the file's output)")
    add_executor_args(p)
    add_allow_folder(p)
    p.add_argument("--dry-run", action="store_true",
                   help="check everything and list the items (the softpond render line of each), render nothing")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_sweep)
