"""The command line: argparse subcommands, each a thin call into the library.

``main(argv) -> int``: 0 on success, 1 on a typed error (one line on stderr), 2 on a usage
error. Each subcommand is registered by an ``_add_<name>(subparsers)`` function below that sets
``func``; heavy modules are imported inside the command, so ``videomocap --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from videomocap import __version__
from videomocap.errors import FormatError, SourceError


class UsageError(Exception):
    """A command was called with arguments that make no sense together (exit 2)."""


Command = Callable[[argparse.Namespace], int]
_REGISTRY: list[Callable[[argparse._SubParsersAction], None]] = []


def subcommand(add: Callable[[argparse._SubParsersAction], None]):
    """Register ``add(subparsers)``, which adds one subcommand and sets its ``func``."""
    _REGISTRY.append(add)
    return add


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="videomocap",
        description="Motion capture from video or depth to CMU-convention ASF/AMC and BVH.",
    )
    parser.add_argument("--version", action="version", version=f"videomocap {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in _REGISTRY:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse exits 2 on usage errors, 0 on --help
        return int(exit_.code or 0)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as error:
        print(f"videomocap {args.command}: {error}", file=sys.stderr)
        return 2
    except (FormatError, SourceError, FileNotFoundError, IsADirectoryError) as error:
        print(f"videomocap {args.command}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"videomocap {args.command}: interrupted", file=sys.stderr)
        return 130


# Subcommands are registered below, one function each (keep them thin).


def _person_box(text: str) -> tuple[float, float, float, float]:
    """``--person X0,Y0,X1,Y1`` -> four floats, checked by ``detection.check_box``."""
    from videomocap.detection import check_box

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"expected X0,Y0,X1,Y1 in pixels, got {text!r}")
    try:
        return check_box(values)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


# AMC has no rate field: videomocap's AMC files state theirs in a comment (skeleton.rate_comment)
_AMC_RATE_HELP = "(default: the rate the AMC's comment states, as videomocap writes it; else CMU's: 120, or 60)"


def _motion_from_args(amc: str, asf: str | None, fps: float | None):
    """Load ``amc`` on ``asf`` (or the ASF beside it)."""
    from videomocap.skeleton import find_asf, load_amc, load_asf

    skeleton = load_asf(asf or find_asf(amc))
    return load_amc(amc, skeleton, fps)


@subcommand
def _add_info(subparsers) -> None:
    parser = subparsers.add_parser(
        "info", help="summarise ASF/AMC/BVH files", description="Skeleton and motion summary of each FILE."
    )
    parser.add_argument("files", nargs="+", metavar="FILE", help=".asf, .amc or .bvh (.gz too)")
    parser.add_argument("--asf", help="skeleton for AMC files (default: the ASF beside each AMC)")
    parser.add_argument("--fps", type=float, help="frame rate of AMC files " + _AMC_RATE_HELP)
    parser.add_argument("--json", action="store_true", help="one JSON object per file instead of text")
    parser.set_defaults(func=_run_info)


def _run_info(args) -> int:
    import json

    from videomocap.summary import describe_file

    for path in args.files:
        info = describe_file(path, asf=args.asf, fps=args.fps)
        if args.json:
            print(json.dumps(info, sort_keys=False))
        else:
            print(f"{path}")
            for key, value in info.items():
                if key != "file":
                    print(f"  {key:<14} {value}")
    return 0


@subcommand
def _add_render(subparsers) -> None:
    from videomocap.render import VIEWS

    parser = subparsers.add_parser(
        "render",
        help="draw a motion as mp4, gif or png contact sheet",
        description="Skeleton animation with a ground grid: OUT ending in .mp4 (H.264), .gif or .png (contact sheet).",
    )
    parser.add_argument("--amc", required=True, help="motion (AMC; .gz too)")
    parser.add_argument("--asf", help="skeleton (default: the ASF beside the AMC)")
    parser.add_argument("-o", "--output", required=True, help="OUT.mp4, OUT.gif or OUT.png")
    parser.add_argument("--view", choices=sorted(VIEWS), default="perspective")
    parser.add_argument("--fixed", action="store_true", help="fixed camera framing the whole path (default: follow)")
    parser.add_argument("--size", default=None, help="WIDTHxHEIGHT (default 640x480; 320x240 per png tile)")
    parser.add_argument("--fps", type=float, help="frame rate of the AMC " + _AMC_RATE_HELP)
    parser.add_argument("--out-fps", type=float, default=30.0, help="animation frame rate (default 30)")
    parser.add_argument("--frames", type=int, default=12, help="contact sheet: number of frames")
    parser.set_defaults(func=_run_render)


def _parse_size(text: str | None, default: tuple[int, int]) -> tuple[int, int]:
    if text is None:
        return default
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WIDTHxHEIGHT, got {text!r}") from None
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise UsageError(f"--size out of range: {text}")
    return width, height


def _run_render(args) -> int:
    from pathlib import Path

    from videomocap.render import render_motion

    out = Path(args.output)
    if out.suffix.lower() not in (".mp4", ".gif", ".png"):
        raise UsageError(f"-o must end in .mp4, .gif or .png, got {out.name!r}")
    size = _parse_size(args.size, (320, 240) if out.suffix.lower() == ".png" else (640, 480))
    motion = _motion_from_args(args.amc, args.asf, args.fps)
    render_motion(
        motion, out, view=args.view, size=size, out_fps=args.out_fps, follow=not args.fixed,
        sheet_frames=args.frames, progress=sys.stderr.isatty(),
    )
    print(f"wrote {out} ({motion.n_frames} frames, {motion.duration:.2f} s)")
    return 0


@subcommand
def _add_export(subparsers) -> None:
    parser = subparsers.add_parser(
        "export", help="convert ASF/AMC to BVH", description="Write the motion as BVH (Blender, game engines)."
    )
    parser.add_argument("--amc", required=True, help="motion (AMC; .gz too)")
    parser.add_argument("--asf", help="skeleton (default: the ASF beside the AMC)")
    parser.add_argument("-o", "--output", required=True, help="OUT.bvh")
    parser.add_argument("--fps", type=float, help="frame rate of the AMC " + _AMC_RATE_HELP)
    parser.add_argument(
        "--scale", type=float, default=100.0, help="BVH units per metre (default 100: centimetres; 1: metres)"
    )
    parser.set_defaults(func=_run_export)


def _run_export(args) -> int:
    from pathlib import Path

    from videomocap.bvh import write_bvh

    out = Path(args.output)
    if out.suffix.lower() != ".bvh":
        raise UsageError(f"-o must end in .bvh, got {out.name!r}")
    if not args.scale > 0:
        raise UsageError("--scale must be positive")
    motion = _motion_from_args(args.amc, args.asf, args.fps)
    write_bvh(out, motion, scale=args.scale)
    print(f"wrote {out} ({motion.n_frames} frames at {motion.fps:g} fps, {motion.skeleton.n_joints} joints)")
    return 0


@subcommand
def _add_view(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "view",
        help="show a motion in a local web viewer (or export it as one HTML file)",
        description="Serve a 3D viewer of MOTION (AMC, BVH or joints JSON) on 127.0.0.1 and print "
        "its URL; Ctrl-C stops it. With --export, write one self-contained HTML file instead.",
    )
    p.add_argument("motion", metavar="MOTION", help="an .amc (ASF beside it or --asf), .bvh or joints .json")
    p.add_argument("--asf", help="the ASF skeleton of an AMC MOTION (default: the one beside it)")
    p.add_argument("--fps", type=float, help="frame rate of an AMC " + _AMC_RATE_HELP)
    p.add_argument("--video", help="a video to play in sync with the motion (mp4/webm)")
    p.add_argument("--compare", metavar="OTHER", help="a second motion, drawn in another colour, with MPJPE")
    p.add_argument("--compare-asf", help="the ASF of an AMC given to --compare")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: a free one)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.add_argument("--export", metavar="HTML", help="write one self-contained HTML file and exit")

    def run(args: argparse.Namespace) -> int:
        from pathlib import Path

        from videomocap.viewer import export_html, load_source, serve

        if not 0 <= args.port <= 65535:
            raise UsageError(f"--port must be 0..65535, got {args.port}")
        if args.fps is not None and not args.fps > 0:
            raise UsageError(f"--fps must be > 0, got {args.fps}")
        main_source = load_source(args.motion, asf=args.asf, fps=args.fps)
        compare = None
        if args.compare:
            compare = load_source(args.compare, asf=args.compare_asf, fps=args.fps)
        if args.video and not Path(args.video).is_file():
            raise FileNotFoundError(f"no such file: {args.video}")
        if args.export:
            path = export_html(args.export, main_source, compare, args.video)
            print(path)
            return 0
        serve(
            main_source,
            compare,
            args.video,
            port=args.port,
            open_browser=args.open,
            announce=lambda url: print(f"videomocap view: {url} (Ctrl-C stops)", flush=True),
        )
        print("videomocap view: stopped", file=sys.stderr)
        return 0

    p.set_defaults(func=run)


@subcommand
def _add_devices(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "devices",
        help="list cameras: V4L2 webcams and OpenNI2 depth cameras",
        description="List V4L2 devices (with formats and sizes) and OpenNI2 devices; "
        "says so when there are none. Always exits 0.",
    )
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")

    def run(args: argparse.Namespace) -> int:
        import json

        from videomocap.sources import list_devices

        found = list_devices()
        if args.json:
            print(json.dumps(found))
            return 0
        print("V4L2:" if found["v4l2"] else "V4L2: no devices (no /dev/video*)")
        for dev in found["v4l2"]:
            print(f"  {dev['path']}  {dev['name']}" + (f"  ({dev['error']})" if "error" in dev else ""))
            for fourcc, sizes in dev["formats"].items():
                print(f"    {fourcc}: {' '.join(sizes) or '(sizes not listed)'}")
        if found["openni2_error"]:
            print(f"OpenNI2: unavailable: {found['openni2_error']}")
        elif not found["openni2"]:
            print("OpenNI2: no devices")
        else:
            print("OpenNI2:")
            for dev in found["openni2"]:
                print(f"  openni2:{dev['uri']}  {dev['vendor']} {dev['name']}")
        return 0

    p.set_defaults(func=run)


@subcommand
def _add_record(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "record",
        help="save what a camera gives: colour video, depth PNGs + intrinsics, or .oni",
        description="Record SOURCE (a camera, or any source) to OUT: .mp4/.avi/.mkv/.webm for "
        "colour, .oni for depth (and colour), else a folder of 16-bit depth PNGs (mm), colour "
        "PNGs and intrinsics.json. Ctrl-C stops and keeps every frame written.",
    )
    p.add_argument("source", metavar="SOURCE", help="/dev/video0, v4l2:0, openni2:, openni2:URI, a file...")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="OUT.mp4, OUT.oni or a folder")
    p.add_argument("--frames", type=int, help="stop after this many frames")
    p.add_argument("--seconds", type=float, help="stop after this many seconds")
    p.add_argument("--width", type=int, help="camera: requested width")
    p.add_argument("--height", type=int, help="camera: requested height")
    p.add_argument("--fps", type=float, help="camera: requested frame rate")
    p.add_argument("--pixel-format", choices=("MJPG", "YUYV"), help="V4L2: pixel format")

    def run(args: argparse.Namespace) -> int:
        from videomocap.sources import open_source
        from videomocap.sources.record import record
        from videomocap.sources.v4l2 import parse_v4l2_spec

        if args.frames is not None and args.frames < 1:
            raise UsageError(f"--frames must be >= 1, got {args.frames}")
        if args.seconds is not None and not args.seconds > 0:
            raise UsageError(f"--seconds must be > 0, got {args.seconds}")
        options = {}
        camera = args.source.startswith("openni2:") or parse_v4l2_spec(args.source) is not None
        for key in ("width", "height", "fps"):
            value = getattr(args, key)
            if value is not None:
                if not camera:
                    raise UsageError(f"--{key} applies to cameras only")
                options[key] = int(value) if args.source.startswith("openni2:") else value
        if args.pixel_format:
            if args.source.startswith("openni2:") or not camera:
                raise UsageError("--pixel-format applies to V4L2 cameras only")
            options["pixel_format"] = args.pixel_format
        with open_source(args.source, **options) as source:
            result = record(source, args.output, max_frames=args.frames, seconds=args.seconds)
        how = " (stopped by Ctrl-C)" if result.interrupted else ""
        print(f"recorded {result.frames} frames to {result.path}{how}; {result.dropped} dropped")
        return 0

    p.set_defaults(func=run)


@subcommand
def _add_synth(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render a CMU clip on a synthetic body (colour, depth, part labels + annotations)",
        description="Render one ASF/AMC clip on a skinned MakeHuman body seen by a static webcam "
        "(or a Kinect with --modality depth): image files, annotations.json (COCO keypoints + 3D, "
        "camera and frame fields), optional H.264 mp4, depth as 16-bit PNGs + intrinsics.json.",
    )
    p.add_argument("--asf", required=True, help="skeleton (.asf or .asf.gz)")
    p.add_argument("--amc", required=True, help="motion (.amc or .amc.gz)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--modality", default="rgb", help="comma-separated: rgb, depth, parts (default rgb)")
    p.add_argument("--every", type=int, default=1, help="render every N-th frame (default 1)")
    p.add_argument("--seed", type=int, default=0, help="body, outfit, camera and noise seed")
    p.add_argument("--video", action="store_true", help="also write rgb.mp4 (H.264)")
    p.add_argument("--width", type=int, default=640, help="colour width (default 640)")
    p.add_argument("--height", type=int, default=480, help="colour height (default 480)")
    p.add_argument("--fps", type=float, help="clip frame rate (default: CMU's, from the subject)")
    p.add_argument("--max-frames", type=int, help="stop after this many rendered frames")
    p.add_argument("--occluder", action="store_true", help="depth: a box or a pillar between the camera and the person")

    def run(args: argparse.Namespace) -> int:
        from videomocap.synth.clip import MODALITIES, synthesize_clip

        modalities = tuple(m.strip() for m in args.modality.split(",") if m.strip())
        if not modalities or set(modalities) - set(MODALITIES):
            raise UsageError(f"--modality takes a comma-separated subset of {','.join(MODALITIES)}")
        if args.every < 1 or args.width < 16 or args.height < 16:
            raise UsageError("--every must be >= 1 and the image at least 16 x 16")
        if args.video and "rgb" not in modalities:
            raise UsageError("--video needs the rgb modality")
        path = synthesize_clip(args.asf, args.amc, args.output, modalities=modalities, every=args.every,
                               seed=args.seed, video=args.video, width=args.width, height=args.height,
                               fps=args.fps, max_frames=args.max_frames, occluder=args.occluder)
        print(f"wrote {path}")
        return 0

    p.set_defaults(func=run)


@subcommand
def _add_prior(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "prior",
        help="build the motion prior, denoise a motion with it, or sample from it",
        description="The motion prior from CMU clips (videomocap.prior).",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    build = actions.add_parser("build", help="build a prior from a folder of ASF/AMC clips")
    build.add_argument("clips", metavar="CLIPS_DIR", help="folder of clips (manifest.tsv's split column if present)")
    build.add_argument("-o", "--output", required=True, metavar="FILE", help="prior file to write (.npz)")
    build.add_argument("--split", default="train", help="manifest split to use (default train; 'all' for every clip)")
    build.add_argument(
        "--engine", choices=("serial", "local", "ray"), default="serial",
        help="where the per-clip statistics run: in this process (default), a local process pool, or Ray",
    )
    build.add_argument("--workers", type=int, help="local/ray: number of workers (default: one per core)")
    build.add_argument("--address", help="ray: cluster to join ('auto', HOST:PORT); none starts a local one")
    denoise = actions.add_parser("denoise", help="denoise a noisy AMC into a clean one")
    denoise.add_argument("--asf", help="skeleton (default: the ASF beside the AMC)")
    denoise.add_argument("--amc", required=True, help="noisy motion (.amc, .amc.gz)")
    denoise.add_argument("-o", "--output", required=True, metavar="CLEAN.amc", help="AMC to write")
    denoise.add_argument("--fps", type=float, help="frame rate " + _AMC_RATE_HELP)
    denoise.add_argument("--online", action="store_true", help="causal fixed-lag mode (as live capture)")
    denoise.add_argument("--lag", type=int, default=8, help="online lag in frames (default 8)")
    denoise.add_argument("--prior", help="prior file (default: the shipped models/prior_cmu.npz)")
    sample = actions.add_parser("sample", help="write a random plausible motion (AMC and its ASF)")
    sample.add_argument("-o", "--output", required=True, metavar="clip.amc", help="AMC to write (ASF beside it)")
    sample.add_argument("--asf", help="skeleton (default: the bundled CMU subject 07)")
    sample.add_argument("--frames", type=int, default=240, help="number of frames (default 240)")
    sample.add_argument("--fps", type=float, default=120.0, help="frame rate (default 120)")
    sample.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sample.add_argument("--prior", help="prior file (default: the shipped models/prior_cmu.npz)")
    parser.set_defaults(func=_run_prior, parser=parser)


def _run_prior(args: argparse.Namespace) -> int:
    import shlex
    from pathlib import Path

    if args.action is None:
        args.parser.print_help(sys.stderr)
        return 2
    from videomocap.prior.model import MotionPrior, load_default

    def prior():
        return MotionPrior.load(args.prior) if args.prior else load_default()

    if args.action == "build":
        from videomocap.prior.build import build_and_save

        command = f"videomocap prior build {shlex.quote(str(args.clips))} -o {shlex.quote(str(args.output))}"
        command += f" --split {shlex.quote(args.split)}"
        split = None if args.split == "all" else args.split
        per_subject = None
        if args.engine != "serial":
            from videomocap.batch import sum_statistics
            from videomocap.errors import FormatError
            from videomocap.prior.build import list_clips

            per_subject, failures = sum_statistics(
                list_clips(args.clips, split), engine=args.engine, workers=args.workers, address=args.address
            )
            if failures:
                raise FormatError(failures[0][0], None, f"{failures[0][1]} ({len(failures)} clips failed)")
        _, stats, selection = build_and_save(
            args.clips, args.output, split=split, command=command, per_subject=per_subject
        )
        print(f"wrote {args.output} ({len(stats.clips)} clips, {stats.n} frames, var floor {selection['var_floor']:g})")
        return 0
    from videomocap.skeleton import save_amc, save_asf

    if args.action == "denoise":
        from videomocap.prior.denoiser import denoise, denoise_online

        if args.lag < 0:
            raise UsageError("--lag must be >= 0")
        motion = _motion_from_args(args.amc, args.asf, args.fps)
        clean = denoise_online(motion, prior(), lag=args.lag) if args.online else denoise(motion, prior())
        save_amc(args.output, clean)
        print(f"wrote {args.output} ({clean.n_frames} frames, {'online' if args.online else 'offline'})")
        return 0
    from videomocap.prior.sample import sample_motion
    from videomocap.skeleton import load_asf

    if args.frames < 1:
        raise UsageError("--frames must be >= 1")
    asf = args.asf or Path(__file__).resolve().parent / "data" / "07.asf.gz"
    skeleton = load_asf(asf)
    motion = sample_motion(prior(), skeleton, args.frames, args.fps, seed=args.seed)
    output = Path(args.output)
    asf_out = output.with_name(output.name.split(".amc")[0] + ".asf")
    save_asf(asf_out, skeleton)
    save_amc(output, motion)
    print(f"wrote {output} and {asf_out} ({motion.n_frames} frames)")
    return 0


@subcommand
def _add_batch(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "batch",
        help="capture (or convert) many inputs, on this machine or a Ray cluster, resumably",
        description="Run a per-input task (default: capture) on every input named by INPUTS (files, folders, "
        "globs, or .txt files listing them) into OUTDIR, mirroring the inputs' tree, with one line per input "
        "in OUTDIR/manifest.jsonl. A rerun skips inputs already done with the same options; one failing "
        "input never stops the batch. Exit 1 if any input failed.",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUTS", help="videos, image/depth sequence folders, .oni, "
                   "folders of them, globs, or a .txt list")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (created)")
    p.add_argument("--task", default="capture", help="capture (default), decode (frames digest only) or "
                   "export-bvh (AMC inputs)")
    p.add_argument("--engine", choices=("local", "ray"), default="local", help="local process pool (default) or Ray")
    p.add_argument("--address", help="ray: 'auto' or HOST:PORT of a running cluster (default: start a local one)")
    p.add_argument("--workers", type=int, help="parallel workers (default: one per core / the cluster's CPUs)")
    p.add_argument("--rehash", action="store_true", help="hash every input again when resuming")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    # The capture options (issue 7's names); each given one enters the task options and the resume key.
    p.add_argument("--overlay", action="store_true", help="capture: also write STEM.overlay.mp4")
    p.add_argument("--height-m", type=float, help="capture: performer height in metres")
    p.add_argument("--fov-deg", type=float, help="capture: horizontal field of view guess")
    p.add_argument("--intrinsics", help="capture: camera intrinsics JSON for every input")
    p.add_argument("--no-prior", action="store_true", help="capture: switch the motion prior off")
    p.add_argument("--fps", type=float, help="capture: input frame rate override; export-bvh: AMC frame rate")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="any other task option (JSON value, else a string); repeatable")

    def run(args: argparse.Namespace) -> int:
        import json
        from pathlib import Path

        from videomocap.batch import TASKS, BatchBusy, run_batch

        if args.task not in TASKS:
            raise UsageError(f"--task must be one of {', '.join(TASKS)}, got {args.task!r}")
        if args.workers is not None and args.workers < 1:
            raise UsageError(f"--workers must be >= 1, got {args.workers}")
        if args.address and args.engine != "ray":
            raise UsageError("--address applies to --engine ray only")
        options: dict = {}
        for key in ("height_m", "fov_deg", "intrinsics", "fps"):
            if getattr(args, key) is not None:
                options[key] = getattr(args, key)
        if args.intrinsics:
            options["intrinsics"] = str(Path(args.intrinsics).resolve())
        for key in ("overlay", "no_prior"):
            if getattr(args, key):
                options[key] = True
        for text in args.option:
            key, sep, value = text.partition("=")
            if not sep or not key:
                raise UsageError(f"--option takes KEY=VALUE, got {text!r}")
            try:
                options[key.replace("-", "_")] = json.loads(value)
            except json.JSONDecodeError:
                options[key.replace("-", "_")] = value
        try:
            summary = run_batch(args.inputs, args.output, task=args.task, options=options, engine=args.engine,
                                workers=args.workers, address=args.address,
                                progress=False if args.no_progress else None, rehash=args.rehash)
        except ImportError as error:
            raise UsageError(str(error)) from None
        except BatchBusy as error:
            print(f"videomocap batch: error: {error}", file=sys.stderr)
            return 1
        print(json.dumps(summary.to_json()) if args.json else summary.text())
        return 1 if summary.failed else 0

    p.set_defaults(func=run)


@subcommand
def _add_capture(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "capture",
        help="motion capture: video, image folder, webcam or depth camera in, ASF/AMC out",
        description="Fit a CMU-convention skeleton to the person in INPUT (a video, an image folder, a "
        "webcam such as /dev/video0; depth inputs: .oni, openni2:, depth sequences) and write OUT.amc "
        "with its ASF. With no INPUT, the default webcam. Ctrl-C keeps what was captured.",
    )
    p.add_argument("input", nargs="?", metavar="INPUT", help="video file, image folder, device (default: webcam)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.amc", help="the motion (AMC)")
    p.add_argument("--asf", help="where to write the skeleton (default: OUT.asf)")
    p.add_argument("--joints", metavar="OUT.json", help="3D joints per frame (metres, camera frame)")
    p.add_argument("--keypoints", metavar="OUT.json", help="the 2D keypoints per frame")
    p.add_argument("--keypoints-in", metavar="FILE", help="use these 2D keypoints (a --keypoints file or a "
                   "'videomocap synth' annotations.json) instead of the keypoint model")
    p.add_argument("--overlay", metavar="OUT.mp4", help="the input with keypoints and the fitted skeleton")
    p.add_argument("--bvh", metavar="OUT.bvh", help="also the motion as BVH (centimetres, the input's frame rate), "
                   "as 'videomocap export' writes it")
    p.add_argument("--no-prior", action="store_true", help="switch the CMU motion prior off (for comparison)")
    p.add_argument("--no-lift", action="store_true",
                   help="colour inputs: fit without the 2D-to-3D lifting network (offline and live; for comparison)")
    p.add_argument("--no-depth-model", action="store_true",
                   help="depth inputs: fit the body surface alone, without the learned depth joint detector")
    p.add_argument("--live", action="store_true", help="causal real-time mode (fixed small lag)")
    p.add_argument("--height-m", type=float, default=1.70, help="performer height in metres (default 1.70)")
    p.add_argument("--fov-deg", type=float, help="horizontal field of view guess (default 60)")
    p.add_argument("--intrinsics", metavar="FILE", help="camera intrinsics JSON (fx, fy, cx, cy, width, height)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("--person", metavar="X0,Y0,X1,Y1", type=_person_box,
                   help="a box around the person to capture in the first frame, in pixels (default: the most "
                   "confident person)")

    def run(args: argparse.Namespace) -> int:
        from pathlib import Path

        from videomocap.capture import capture

        if not str(args.output).lower().endswith(".amc"):
            raise UsageError(f"-o must end in .amc, got {args.output!r}")
        if not 0.5 < args.height_m < 2.6:
            raise UsageError(f"--height-m must be between 0.5 and 2.6, got {args.height_m}")
        if args.fov_deg is not None and not 1.0 < args.fov_deg < 179.0:
            raise UsageError(f"--fov-deg must be between 1 and 179, got {args.fov_deg}")
        if args.intrinsics and args.fov_deg is not None:
            raise UsageError("give --intrinsics or --fov-deg, not both")
        if args.max_frames is not None and args.max_frames < 1:
            raise UsageError(f"--max-frames must be >= 1, got {args.max_frames}")
        if args.overlay and not str(args.overlay).lower().endswith(".mp4"):
            raise UsageError(f"--overlay must end in .mp4, got {args.overlay!r}")
        if args.bvh and not str(args.bvh).lower().endswith(".bvh"):
            raise UsageError(f"--bvh must end in .bvh, got {args.bvh!r}")
        if args.intrinsics and not Path(args.intrinsics).is_file():
            raise FileNotFoundError(f"no such file: {args.intrinsics}")
        options = {}
        if args.keypoints_in:
            options["keypoints_in"] = args.keypoints_in
        if args.max_frames:
            options["max_frames"] = args.max_frames
        if args.no_depth_model:
            options["depth_model"] = False
        if args.no_lift:
            options["lift"] = False
        if args.person is not None:
            from videomocap.capture import is_depth_input

            if args.keypoints_in:
                raise UsageError("--person picks whom the keypoint model follows; it does nothing with --keypoints-in")
            if args.input is not None and is_depth_input(args.input):
                raise UsageError("--person applies to colour inputs; the depth fitter segments the nearest person")
            options["person"] = args.person
        if args.input is None:
            print("videomocap capture: no INPUT, using the default webcam", file=sys.stderr)
        summary = capture(
            args.input, args.output, asf=args.asf, joints=args.joints, keypoints=args.keypoints,
            overlay=args.overlay, use_prior=not args.no_prior, live=args.live, height_m=args.height_m,
            fov_deg=args.fov_deg, intrinsics=args.intrinsics, progress=sys.stderr.isatty(), **options,
        )
        line = summary.line() if hasattr(summary, "line") else str(summary)
        print(f"videomocap capture: {line}")
        for name, path in getattr(summary, "outputs", {}).items():
            print(f"  {name:<9} {path}")
        if args.bvh:  # from the AMC as written (what an interrupted capture kept), at the rate it states
            from videomocap.bvh import write_bvh

            motion = _motion_from_args(summary.outputs["amc"], summary.outputs["asf"], None)
            if motion.n_frames == 0:
                print("videomocap capture: no frames fitted, so no BVH", file=sys.stderr)
                return 0
            write_bvh(args.bvh, motion)
            print(f"  {'bvh':<9} {args.bvh}")
        return 0

    p.set_defaults(func=run)


@subcommand
def _add_detect(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "detect",
        help="2D keypoints of one person per frame (the project's keypoint model)",
        description="Run the keypoint model (models/keypoints.onnx) on INPUT: a folder of images (one person "
        "each) or anything a source opens (video, image sequence, webcam), tracking the person from frame "
        "to frame. Writes KP.json: joint_names and, per frame, index, image and keypoints [x, y, "
        "confidence] in input pixels.",
    )
    p.add_argument("input", metavar="INPUT", help="image folder, video file, image sequence or device")
    p.add_argument("-o", "--output", required=True, metavar="KP.json", help="the keypoints")
    p.add_argument("--overlay", metavar="OUT.mp4", help="the frames with the keypoints drawn (H.264)")
    p.add_argument("--model", metavar="MODEL.onnx", help="another keypoint model (with its .json sidecar)")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime threads (default 2)")
    p.add_argument("--person", metavar="X0,Y0,X1,Y1", type=_person_box,
                   help="video: a box around the person to follow in the first frame, in pixels (default: the "
                   "most confident person)")

    def run(args: argparse.Namespace) -> int:
        from pathlib import Path

        from videomocap.detection import run_detect

        if args.overlay and not str(args.overlay).lower().endswith(".mp4"):
            raise UsageError(f"--overlay must end in .mp4, got {args.overlay!r}")
        if args.threads < 1:
            raise UsageError(f"--threads must be >= 1, got {args.threads}")
        if args.person is not None and Path(args.input).is_dir():
            raise UsageError("--person picks the person to follow in a video, not in a folder of photos")
        result = run_detect(args.input, args.output, overlay=args.overlay, model_path=args.model,
                            threads=args.threads, person=args.person)
        print(f"videomocap detect: {result['frames']} frames in {result['seconds']:.2f} s "
              f"({result['fps']:.1f} fps) -> {args.output}")
        return 0

    p.set_defaults(func=run)
