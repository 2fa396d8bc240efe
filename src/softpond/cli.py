"""The ``softpond`` command line.

``softpond render [SCENE.toml] [--set TABLE.KEY=VALUE ...] [--time T] [--size WxH] [-o OUT.png]
[--stages DIR [--format npy|exr|both]] [--no-skip] [--physical [--ior N] [--physical-components LIST]
[--flat | --normal-scale S]]`` renders a frame (the embedded default scene
without a file) to ``-o`` (default ``pond.png``; with ``--stages`` and no ``-o``, only the stages; with
``--physical``, the physical frame: ``render_physical``'s ``ior``, ``components`` and ``normal_scale``);
``softpond render [SCENE.toml] --frames START:STOP:STEP [-o FOLDER] [--animation OUT.png] [--workers N |
--scheduler ADDRESS]`` renders an animation into a data set folder (``tools.batch``: one item per
frame, resumable, on local processes or a Dask cluster; docs/scale.md). Bad input ends with a
one-line error and exit code 2, never a traceback. Output paths are validated before any work, the PNG is written
atomically and the stage folder is switched as a whole, before the PNG (so a new PNG has its new
stages; ``outputs``; docs/reproducibility.md, "Outputs"); PNGs at a fast zlib level
(``image.FAST_PNG``: same pixels, a somewhat larger file).

The render command imports the pipeline inside ``cmd_render``: building the parser (``softpond
--help``, an argument error) must stay free of numba's start-up.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

from .cliargs import (CliError, Parser, UsageError, add_allow_folder, allow_folders, command_line, error_text,
                      parse_frames, parse_size, parse_time, progress)


STAGE_FORMATS = ("npy", "exr", "both")  # --format: the float stages' files (PNG previews always)


def _frame_output(args) -> str | None:
    """The PNG ``render`` writes the frame to: ``-o``; without it ``pond.png``, unless ``--stages``
    is given (the stages are then the output, the frame among them as ``final.png``)."""
    if args.output is not None:
        return args.output
    return None if args.stages is not None else "pond.png"


# render_physical's keyword -> the option that sets it (each only with --physical)
PHYSICAL_FLAGS = {"ior": "--ior", "components": "--physical-components", "normal_scale": "--normal-scale"}


def _physical_options(args) -> dict:
    """``render_physical``'s keywords from ``--ior``, ``--physical-components`` and ``--flat`` or
    ``--normal-scale``, checked before any work (``physical.physical_options``): a bad value is a
    one-line error naming its option; each option without ``--physical`` too. {} without them."""
    given = {"ior": args.ior, "components": args.physical_components,
             "normal_scale": 0.0 if args.flat else args.normal_scale}
    if args.flat and args.normal_scale is not None:
        raise CliError("--flat: not with --normal-scale (--flat is --normal-scale 0, the flat water plane)")
    if not args.physical:
        for key, value in given.items():
            if value is not None:
                flag = "--flat" if key == "normal_scale" and args.flat else PHYSICAL_FLAGS[key]
                raise CliError(f"{flag}: only with --physical (it sets the ray-traced water)")
        return {}
    from .physical import physical_options

    out = {}
    for key, value in given.items():
        if value is None:
            continue
        if key == "components":  # a comma list; "none": the technique's frame (the stages still traced)
            value = () if value.strip().lower() == "none" else tuple(c.strip() for c in value.split(","))
        try:
            out[key] = physical_options(**{key: value})[key]
        except ValueError as e:
            raise CliError(f"{'--flat' if key == 'normal_scale' and args.flat else PHYSICAL_FLAGS[key]}: {e}") from None
    return out


def cmd_render(args) -> int:
    from .resources import scene_arg

    args.scene = scene_arg(args.scene)  # example:NAME, a shipped example (softpond examples)
    physical = _physical_options(args)  # checked before any work ({} without --physical)
    if args.frames is not None:
        return cmd_frames(args)
    for flag, given in (("--animation", args.animation), ("--workers", args.workers is not None),
                        ("--scheduler", args.scheduler)):
        if given:
            raise CliError(f"{flag}: only with --frames (an animation; softpond sweep has it too)")
    if args.probe is not None and args.physical:
        raise CliError("--probe: not with --physical (it follows the rasterized water shader of spec.md)")
    if args.time is None:
        args.time = 0.0
    shown = output = _frame_output(args)
    from .frametools import is_stage_folder, stage_files
    from .image import FAST_PNG, write_png
    from .outputs import AtomicSet, file_target, inside, set_target
    from .pipeline import frame_setup, render
    from .scene import default_scene, load_scene

    # Every output path first, before any work (docs/reproducibility.md, "Outputs").
    if output is not None:
        output = file_target(output, "-o")
        if output.suffix.lower() != ".png":  # a name that promises another format gets none
            raise CliError(f"-o: {shown!r} must name a .png file (softpond render writes PNG; "
                           "float stages are the .npy files of --stages)")
    fmt = args.format or "npy"
    if args.format is not None and args.stages is None:
        raise CliError(f"--format {args.format}: only with --stages (it says how the float stages are written)")
    if fmt in ("exr", "both"):
        try:
            import OpenEXR  # noqa: F401 - the optional extra, checked before any work
        except ImportError:
            raise CliError(f"--format {fmt}: needs the openexr package (pip install 'softpond[exr]')") from None
    stages = None
    if args.stages is not None:
        stages = set_target(args.stages, "--stages", recognise=is_stage_folder, what="stage")
        if output is not None and (output == stages or inside(output, stages)):
            raise CliError(f"-o: {shown} is inside --stages {args.stages}, which is replaced as a whole")
    if args.scene and output is not None and output == Path(args.scene).resolve():
        raise CliError(f"-o: {shown} is the scene file being read")
    allow = allow_folders(args)
    scene = load_scene(args.scene, args.set, allow) if args.scene or args.set else default_scene()
    overrides = {}
    if args.size:
        overrides["size"] = args.size
    if args.no_skip:
        overrides["skip"] = False
    t0 = time.perf_counter()
    keep = "all" if stages is not None or args.probe or args.physical else None
    # the frame's setup, once: the camera on its path, then the overrides, then the checks
    setup = frame_setup(scene, args.time, stages=keep is not None, **overrides)
    if args.probe is not None:  # inside the main pass, before any work
        from .probe import check_inside

        check_inside(args.probe, setup.sizes.main)
    progress(f"softpond: rendering {'default scene' if not args.scene else args.scene} at t={args.time:g} s ...", args.quiet)
    if args.physical:  # the water ray traced (softpond.physical, docs/physics.md)
        from .physical import render_physical

        frame = render_physical(setup, **physical)
    else:
        frame = render(setup, stages=keep)
    progress(f"softpond: rendered {frame.final.shape[1]}x{frame.final.shape[0]} in {time.perf_counter() - t0:.2f} s", args.quiet)
    if args.probe is not None:  # the pixel's whole computation (softpond.probe), on stdout
        from .probe import format_probe, probe

        print(format_probe(probe(setup, args.probe, frame=frame, case=args.scene or "default scene")))
    if stages is not None and "water_shader" in frame.stats["skipped"]:
        progress("softpond: note: no water pixel is visible, so the maps and the water shader were skipped (their "
                 "stages hold the cleared targets and zeros); --no-skip renders them", args.quiet)
    if stages is not None and frame.stats["map_scissor"] is not None:
        progress(f"softpond: note: the maps were rendered only inside {list(frame.stats['map_scissor'])}, "
                  "the texels the water samples (white outside); --no-skip renders them whole", args.quiet)
    if stages is not None:
        names = {f"{name}.png": k for k, name in enumerate(frame.stages, 1)}
        with AtomicSet(stages) as out:  # built beside the folder, switched with it in one step
            for rel, data in stage_files(frame, fmt):
                out.write(rel, data)
                if rel in names:
                    progress(f"softpond: stage {names[rel]}/{len(frame.stages)} {rel[:-4]}", args.quiet)
        progress(f"softpond: wrote {len(frame.stages)} stages and contact_sheet.png to {args.stages}", args.quiet)
    # -o last: a new PNG means its stage set is complete (a failed or killed --stages leaves -o old)
    if output is not None:
        write_png(output, frame.final, FAST_PNG)
        progress(f"softpond: wrote {shown}" + (" (the physical frame)" if args.physical else ""), args.quiet)
    return 0


def cmd_frames(args) -> int:
    """``render --frames``: one item per frame into the data set folder ``-o`` (tools.batch)."""
    from .tools import batch

    for flag, given in (("--time", args.time is not None), ("--stages", args.stages is not None),
                        ("--format", args.format is not None), ("--physical", args.physical),
                        ("--no-skip", args.no_skip), ("--probe", args.probe is not None)):
        if given:
            raise CliError(f"{flag}: not with --frames (the frames' times are --frames'; "
                           "softpond sweep writes every stage of each item with stages = true)")
    out = "frames" if args.output is None else args.output
    if out.lower().endswith(".png"):
        raise CliError(f"-o: {out!r}: with --frames, -o names a folder (the frames are FOLDER/images/00000.png, ...)")
    batch.check_executor_args(args)
    dataset = batch.Dataset.check(out, "-o")
    animation = None
    if args.animation is not None:
        from .outputs import file_target

        inside_new = Path(args.animation).absolute().parent == dataset.root and not dataset.root.exists()
        # in the data set folder that this run creates: checked again once it exists
        animation = Path(args.animation).absolute() if inside_new else file_target(args.animation, "--animation")
        if animation.suffix.lower() not in (".png", ".apng"):
            raise CliError(f"--animation: {args.animation!r} must name a .png or .apng file (an animated PNG)")
    scene = str(Path(args.scene).absolute()) if args.scene else None
    scene_sha = batch.file_sha256(scene)
    sets = [batch.absolute_set(text) for text in args.set]
    items = [batch.make_item(i, {"time": t}, scene, scene_sha, sets, t, args.size, False, allow_folders(args))
             for i, t in enumerate(args.frames)]
    items = batch.check_items(items, lambda it: "" if it.index == 0 else
                              f"--frames: frame {it.index} at t={it.spec['time']!r}: ")
    say = (lambda msg: None) if args.quiet else (lambda msg: progress(msg, False))
    info = {"made_by": "softpond render --frames", "command": command_line(args.argv), "cwd": str(Path.cwd()),
            "frames": args.frames.as_given(), "scene": scene, "sets": sets,
            "size": list(args.size) if args.size else None}
    summary = batch.run_command(items, dataset, batch.executor_for(args.workers, args.scheduler), ["time"],
                                info=info, quiet=args.quiet, say=say)
    if summary is None:
        return 1
    if animation is not None:
        from .outputs import file_target, write_file

        step = args.frames[1] - args.frames[0] if len(args.frames) > 1 else 1.0
        write_file(file_target(animation, "--animation"), batch.animated_png([dataset.image(it) for it in items], step))
        say(f"softpond: wrote the animation {args.animation} ({len(items)} frames, {step:g} s each)")
    return 0


# Subcommands defined in their own modules: each has ``register(subparsers)`` that adds its
# parsers and sets ``func`` (returning the exit code). One entry here per command module, with
# the commands it adds, so that a command's run imports its own module only (build_parser).
COMMAND_MODULES: dict[str, tuple[str, ...]] = {
    "softpond.tools.export": ("export",), "softpond.tools.compare": ("compare",),
    "softpond.tools.golden": ("golden",), "softpond.tools.bench": ("bench",), "softpond.tools.sweep": ("sweep",),
    "softpond.tools.shipped": ("examples", "port", "docs"), "softpond.tools.warmup": ("warmup",),
    "softpond.tools.portcheck": ("port-check",), "softpond.tools.portlint": ("port-lint",),
}


def _probe_xy(text: str) -> tuple[int, int]:
    """``--probe X,Y`` (argparse type: a bad value is a usage error, exit 2, before any work)."""
    from .probe import parse_xy

    try:
        return parse_xy(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).split(": ", 1)[1]) from None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole parser; with ``command`` (the first word of a command line) that is one of
    softpond's commands, the parser of that command alone: the other commands' modules (the
    tools, each with its imports) are not imported for a run that does not use them."""
    import importlib

    p = Parser(prog="softpond", description="Reference renderer of the Pond Water technique.")
    sub = p.add_subparsers(dest="command", required=True)
    p.commands = sub.choices  # name -> subparser (main: a command's usage_json)
    known = {c for names in COMMAND_MODULES.values() for c in names} | {"render"}
    for module, names in COMMAND_MODULES.items():
        if command not in known or command in names:
            importlib.import_module(module).register(sub)
    r = sub.add_parser("render", help="render a frame to PNG")
    r.add_argument("scene", nargs="?", help="scene TOML file, or example:NAME (softpond examples; default: the embedded scene)")
    r.add_argument("--time", type=parse_time, default=None, help="time in seconds (wave map offsets; default 0)")
    r.add_argument("--size", type=parse_size, help="output size WxH (default from the scene: 512x512)")
    r.add_argument("-o", "--output", default=None,
                   help="output PNG (must end in .png; default pond.png, none with --stages: its final.png is "
                        "the frame); with --physical the physical frame; with --frames the data set folder "
                        "(default frames)")
    r.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="set a scene key as a scene file would (TOML value; repeatable), e.g. "
                        "--set water.ripple_scale=0.1,0.05 --set render.clip_method=oblique (docs/scenes.md)")
    add_allow_folder(r)
    r.add_argument("--no-skip", action="store_true",
                   help="render everything, skipping nothing: whole maps in --stages (the frame is the same)")
    r.add_argument("--physical", action="store_true",
                   help="ray trace the water: Snell refraction, exact Fresnel (docs/physics.md); -o then writes "
                        "the physical frame, and the physical and error stages join --stages")
    r.add_argument("--ior", type=float, default=None, metavar="N",
                   help="with --physical: the water's index of refraction, 1 to 4 (default 1.333; air is 1)")
    r.add_argument("--physical-components", default=None, metavar="LIST",
                   help="with --physical: which approximations the physical frame replaces, a comma list of "
                        "reflect, refract, fresnel (default all three), or none (the technique's frame, the "
                        "physical stages still traced)")
    r.add_argument("--flat", action="store_true",
                   help="with --physical: trace from a flat water surface (--normal-scale 0); the technique's "
                        "own ripple is --set water.ripple_scale=0,0")
    r.add_argument("--normal-scale", type=float, default=None, metavar="S",
                   help="with --physical: scale the traced normal's horizontal part by S, 0 to 100 (0: flat)")
    r.add_argument("--stages", help="write every stage (PNG + float32 .npy) and a contact sheet here, and only "
                                     "those unless -o is given; the set is switched in first, -o after it: the "
                                     "pair is not one atomic step, but a new -o always has its new stages")
    r.add_argument("--format", choices=STAGE_FORMATS, default=None,
                   help="the float stages of --stages as .npy (default), OpenEXR .exr (softpond[exr]) or both")
    r.add_argument("--frames", type=parse_frames, default=None, metavar="START:STOP:STEP",
                   help="an animation: the frames at START, START+STEP, ... below STOP (seconds), as "
                        "-o FOLDER/images/00000.png ... with a manifest; resumable (docs/scale.md)")
    r.add_argument("--animation", default=None, metavar="OUT.png",
                   help="with --frames: also an animated PNG of the frames, STEP seconds each")
    from .tools.batch import add_executor_args

    add_executor_args(r)
    r.add_argument("--probe", type=_probe_xy, default=None, metavar="X,Y",
                   help="also print pixel X,Y's whole computation, every value spec.md names in its order "
                        "(main-pass pixels: with supersample k, X and Y run to k times the size)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    r.set_defaults(func=cmd_render)
    return p


def _run_announced(args) -> int:
    """The command, saying on stderr when numba compiles kernels (a first run: one line with the
    time it expects, and on a terminal a progress bar; ``firstrun``)."""
    # warmup says it its own way; examples, port and port-lint run no kernel (and need not import numba)
    if getattr(args, "quiet", False) or args.command in ("warmup", "examples", "port", "port-lint"):
        return args.func(args)
    from . import firstrun

    with firstrun.announce(sys.stderr) as compiles:
        rc = args.func(args)
    if compiles.summary():
        print(compiles.summary(), file=sys.stderr)
    return rc


def _show_warning(message, category, filename, lineno, file=None, line=None, _plain=warnings.showwarning):
    """A ``SceneWarning`` as one line on stderr (``softpond: warning: ...``); others as Python shows them."""
    from .scene import SceneWarning

    if issubclass(category, SceneWarning):
        print(f"softpond: warning: {' '.join(str(message).split())}", file=sys.stderr)
    else:
        _plain(message, category, filename, lineno, file, line)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv[0] if argv else None)
    try:
        args = parser.parse_args(argv)
    except UsageError as e:  # exit 2; a command that promises JSON (compare --json) prints it too
        usage_json = getattr(parser.commands.get(argv[0]) if argv else None, "usage_json", None)
        text = usage_json(argv[1:], e.message) if usage_json else None
        if text:
            print(text)
        raise
    args.argv = argv  # as typed: a data set records its command
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        return _run(args)


def _run(args) -> int:
    try:
        return _run_announced(args)
    except (CliError, ValueError, OSError) as e:
        print(f"softpond: error: {error_text(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("softpond: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
