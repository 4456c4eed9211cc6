"""Batch capture (and building) over many inputs, on this machine or on a Ray cluster.

``run_batch(["videos/", "more/*.mp4", "list.txt"], "out/", task="capture", options={...},
engine="local" | "ray")`` expands the inputs (files, folders, globs, text files listing them),
runs one per-input task function per input on an engine (``videomocap.engines``), writes the
outputs under ``out/`` mirroring the inputs' tree below their deepest common folder, and appends
one JSON line per input to ``out/manifest.jsonl`` as each finishes:

``{"input", "relative", "input_sha256", "input_size", "input_mtime_ns", "status": "ok" | "failed"
| "skipped", "error", "task", "options", "options_sha256", "frames", "fps", "fitted_fraction",
"timings", "outputs": {NAME: {"path", "sha256"}}, "versions", "engine", "worker", "attempts",
"finished_at"}``

- Each line is written by the driver alone, in one ``write`` to a file opened ``O_APPEND``,
  then fsync'd: an interrupted run leaves whole lines (a torn last line, after a power cut, is
  dropped on the next run).
- Resumable: an input whose last line is ``ok`` (or ``skipped``) for the same ``options_sha256``
  (task, options and versions) and the same input sha256, with its outputs still there, is
  skipped (a ``skipped`` line repeats its outputs). A file whose size and mtime match its line is
  taken to have the sha256 the line records (``rehash=True`` reads it again).
- One failing input (a missing path, a glob matching nothing, a corrupt file, a worker dying
  three times under it) gives a ``failed`` line with the error and never stops the batch.
- Deterministic: the task functions write the same bytes for the same input and options in any
  worker; the engine only decides where they run (largest inputs first, so the longest one does
  not start last and hold the end of the batch).

``sum_statistics`` maps the prior builder's per-clip statistics over an engine
and reduce them in clip order (same bits whichever engine); ``map_items`` maps any per-item
function (e.g. a synthetic data set's per-shard function).
"""

from __future__ import annotations

import contextlib
import datetime
import glob
import hashlib
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from videomocap import __version__
from videomocap.engines import Engine, Outcome, default_workers, make_engine, map_ordered

MANIFEST = "manifest.jsonl"
VIDEO_EXTENSIONS = (".mp4", ".m4v", ".avi", ".mkv", ".mov", ".webm", ".mpg", ".mpeg", ".wmv",
                    ".flv", ".ts", ".mts", ".ogv", ".3gp")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".raw", ".bin",
                    ".u16")
LIST_EXTENSIONS = (".txt", ".list")
_CHUNK = 1 << 20


@dataclass(frozen=True)
class InputTask:
    """A per-input task of ``videomocap batch``: the function (``"module:function"``), the
    outputs it writes (``{NAME: SUFFIX}``, appended to the input's stem), outputs written only
    when an option is true (``{NAME: (SUFFIX, OPTION)}``), what inputs a folder walk picks
    (``"media"``: videos, ``.oni``, image and depth sequence folders; ``"amc"``: AMC files), and
    a function returning the versions that decide its outputs (models, libraries)."""

    name: str
    func: str
    outputs: dict[str, str]
    optional: dict[str, tuple[str, str]] = field(default_factory=dict)
    picks: str = "media"
    versions: str | None = None


TASKS: dict[str, InputTask] = {
    "capture": InputTask(
        "capture", "videomocap.engines.tasks:capture_item",
        {"amc": ".amc", "asf": ".asf", "joints": ".joints.json"},
        {"overlay": (".overlay.mp4", "overlay")},
        versions="videomocap.engines.tasks:capture_versions",
    ),
    "decode": InputTask("decode", "videomocap.engines.tasks:decode_item", {"frames": ".frames.json"},
                        versions="videomocap.engines.tasks:decode_versions"),
    "export-bvh": InputTask("export-bvh", "videomocap.engines.tasks:export_bvh_item", {"bvh": ".bvh"},
                            picks="amc"),
}


@dataclass(frozen=True)
class BatchInput:
    """One input: ``path`` (absolute; None when ``spec`` named nothing), the ``spec`` it came
    from, ``relative`` (its place in the mirrored tree) and ``error`` (why it cannot run)."""

    spec: str
    path: Path | None
    relative: PurePosixPath
    error: str | None = None

    @property
    def key(self) -> str:
        return str(self.path) if self.path is not None else self.spec


# ---- inputs ------------------------------------------------------------------------------


def is_sequence_folder(folder: Path) -> bool:
    """Whether ``folder`` is one input: an image or depth sequence (images in it, a ``depth/``
    subfolder, or an ``intrinsics.json`` sidecar), rather than a folder of inputs."""
    if (folder / "intrinsics.json").is_file() or (folder / "depth").is_dir():
        return True
    try:
        return any(entry.is_file() and entry.suffix.lower() in IMAGE_EXTENSIONS for entry in folder.iterdir())
    except OSError:
        return False


def _accepts(path: Path, picks: str) -> bool:
    name = path.name.lower()
    if picks == "amc":
        return name.endswith(".amc") or name.endswith(".amc.gz")
    return path.suffix.lower() in VIDEO_EXTENSIONS + (".oni",)


def _walk(folder: Path, picks: str, skip: set[Path]) -> list[Path]:
    if picks == "media" and is_sequence_folder(folder):
        return [folder]
    found: list[Path] = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or entry.resolve() in skip:
            continue
        if entry.is_dir():
            found.extend(_walk(entry, picks, skip))
        elif entry.is_file() and _accepts(entry, picks):
            found.append(entry)
    return found


def _has_magic(spec: str) -> bool:
    return any(char in spec for char in "*?[")


def _expand_spec(spec: str, picks: str, skip: set[Path], base: Path, depth: int = 0
                 ) -> list[tuple[str, Path | None, str | None]]:
    """``(spec, path, error)`` for every input ``spec`` names."""
    path = Path(spec) if Path(spec).is_absolute() else base / spec
    if path.is_file() and path.suffix.lower() in LIST_EXTENSIONS and depth == 0:
        found = []
        for number, line in enumerate(path.read_text().splitlines(), 1):
            line = line.strip()
            if line and not line.startswith("#"):
                for entry, resolved, error in _expand_spec(line, picks, skip, path.parent, depth + 1):
                    found.append((f"{path}:{number}: {entry}", resolved, error))
        return found
    if path.is_dir():
        found = _walk(path, picks, skip)
        if not found:
            return [(spec, None, f"NoInput: {path}: no input in this folder")]
        return [(spec, p, None) for p in found]
    if path.is_file():
        return [(spec, path, None)]
    if _has_magic(spec):
        matches = sorted(Path(p) for p in glob.glob(str(path), recursive=True))
        found = []
        for match in matches:
            if match.is_dir():
                found.extend((spec, p, None) for p in _walk(match, picks, skip))
            elif match.is_file():
                found.append((spec, match, None))
        return found or [(str(path), None, f"NoInput: no file matches {spec!r}")]
    return [(str(path), None, f"FileNotFoundError: {path}: no such file or folder")]


def expand_inputs(specs: Iterable[str], *, picks: str = "media", exclude: Iterable[str | Path] = ()
                  ) -> list[BatchInput]:
    """The inputs named by ``specs`` (files, folders, globs, ``.txt``/``.list`` files listing
    them one a line, relative to the list's folder; ``#`` comments), each once, sorted by path;
    a spec naming nothing gives a ``BatchInput`` with ``error`` set. Folders are walked for
    videos, ``.oni`` files and sequence folders (``picks="media"``) or AMC files (``"amc"``),
    skipping hidden entries and ``exclude`` (the output folder). ``relative`` is each path
    below the inputs' deepest common folder, so distinct inputs never share a place."""
    skip = {Path(p).resolve() for p in exclude}
    seen: dict[Path, str] = {}
    failed: list[BatchInput] = []
    for spec in specs:
        for origin, path, error in _expand_spec(str(spec), picks, skip, Path.cwd()):
            if path is None:
                failed.append(BatchInput(origin, None, PurePosixPath(Path(origin).name or "input"), error))
            else:
                seen.setdefault(path.resolve(), origin)
    paths = sorted(seen)
    base = Path(os.path.commonpath([str(p.parent) for p in paths])) if paths else Path("/")
    found = [BatchInput(seen[p], p, PurePosixPath(p.relative_to(base).as_posix())) for p in paths]
    return found + failed


def _stem(relative: PurePosixPath) -> str:
    name = relative.name
    if name.lower().endswith(".gz"):
        name = name[:-3]
    return name.rsplit(".", 1)[0] if "." in name else name


def output_paths(inputs: Sequence[BatchInput], task: InputTask, options: dict) -> dict[str, dict[str, str]]:
    """``{input key: {output name: path relative to OUTDIR}}``: ``PARENT/STEM.SUFFIX``, where two
    inputs of one folder with one stem (``a.mp4``, ``a.avi``) keep their extension (``a_mp4``)."""
    names = dict(task.outputs)
    for name, (suffix, option) in task.optional.items():
        if options.get(option):
            names[name] = suffix
    stems: dict[tuple[PurePosixPath, str], int] = {}
    for item in inputs:
        if item.path is not None:
            slot = (item.relative.parent, _stem(item.relative))
            stems[slot] = stems.get(slot, 0) + 1
    result = {}
    for item in inputs:
        if item.path is None:
            continue
        stem = _stem(item.relative)
        if stems[(item.relative.parent, stem)] > 1:
            stem = item.relative.name.replace(".", "_")
        result[item.key] = {name: str(item.relative.parent / f"{stem}{suffix}") for name, suffix in names.items()}
    return result


# ---- hashing -----------------------------------------------------------------------------


def _files_of(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.rglob("*") if p.is_file() and not p.name.startswith("."))
    return [path]


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def input_sha256(path: str | os.PathLike) -> str:
    """A file's sha256; for a folder (an image or depth sequence) the sha256 of its files'
    relative paths and sha256s, in sorted order."""
    path = Path(path)
    if not path.is_dir():
        return file_sha256(path)
    digest = hashlib.sha256()
    for file in _files_of(path):
        digest.update(f"{file.relative_to(path).as_posix()}\0{file_sha256(file)}\n".encode())
    return digest.hexdigest()


def input_stat(path: str | os.PathLike) -> tuple[int, int]:
    """``(size in bytes, newest mtime in ns)`` of a file or of a folder's files."""
    size = mtime = 0
    for file in _files_of(Path(path)):
        stat = file.stat()
        size += stat.st_size
        mtime = max(mtime, stat.st_mtime_ns)
    return size, mtime


# ---- the worker side ---------------------------------------------------------------------


def run_input(item: dict, options: dict) -> dict:
    """What a worker runs for one input: hash it, run the task function on it, hash what it
    wrote. ``item``: ``input`` (path), ``func`` (the task function), ``outdir``, ``outputs``
    (``{NAME: path relative to outdir}``)."""
    from videomocap.engines import resolve

    start = time.perf_counter()
    sha = input_sha256(item["input"])
    hash_s = time.perf_counter() - start
    outdir = Path(item["outdir"])
    absolute = {name: str(outdir / rel) for name, rel in item["outputs"].items()}
    for path in absolute.values():
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    # The versions this worker runs with (a node may have other files than the driver), read
    # before and after: a model replaced during the run makes the input fail, not lie.
    versions = _worker_versions(item, options)
    result = resolve(item["func"])({"input": item["input"], "outputs": absolute}, options)
    if _worker_versions(item, options) != versions:
        raise RuntimeError(f"{item['input']}: model or package files changed while it ran; run it again")
    written = {}
    for name, path in (result.get("outputs") or {}).items():
        rel = Path(path).resolve().relative_to(outdir.resolve()).as_posix()
        written[name] = {"path": rel, "sha256": file_sha256(path)}
    timings = dict(result.get("timings") or {})
    timings["hash_s"] = hash_s
    return {**result, "input_sha256": sha, "outputs": written, "timings": timings, "task_versions": versions}


def _worker_versions(item: dict, options: dict) -> dict:
    from videomocap.engines import resolve

    return {"videomocap": __version__, "python": platform.python_version(),
            **(resolve(item["versions"])(options) if item.get("versions") else {})}


# ---- the manifest ------------------------------------------------------------------------


def read_manifest(path: str | os.PathLike) -> list[dict]:
    """The records of a manifest, in order; a torn last line (no newline, not JSON) is left out.
    Raises ``FormatError`` for a bad line elsewhere."""
    from videomocap.errors import FormatError

    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    lines = data.split(b"\n")
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if number == len(lines):  # the last line, without its newline: a torn write
                continue
            raise FormatError(path, number, "not a JSON line") from None
    return records


def _repair_manifest(path: Path) -> None:
    """Cut a torn last line (one without its newline) so the next append starts a line."""
    if not path.exists() or path.stat().st_size == 0:
        return
    data = path.read_bytes()
    if not data.endswith(b"\n"):
        with open(path, "r+b") as handle:
            handle.truncate(data.rfind(b"\n") + 1)


def append_manifest(path: str | os.PathLike, record: dict) -> None:
    """Append ``record`` as one JSON line, in one ``write`` to an ``O_APPEND`` file, fsync'd."""
    line = (json.dumps(record, sort_keys=True, default=str) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        written = os.write(fd, line)
        if written != len(line):
            raise OSError(f"{path}: short write to the manifest ({written} of {len(line)} bytes)")
        os.fsync(fd)
    finally:
        os.close(fd)


def latest_records(records: Iterable[dict]) -> dict[str, dict]:
    """The last record of each input path."""
    latest: dict[str, dict] = {}
    for record in records:
        latest[record["input"]] = record
    return latest


# ---- the driver --------------------------------------------------------------------------


def task_versions(task: InputTask, options: dict) -> dict:
    """The versions that decide a task's outputs: the package, Python, and the task's own
    (its models' sha256, libraries)."""
    versions: dict[str, Any] = {"videomocap": __version__, "python": platform.python_version()}
    if task.versions:
        from videomocap.engines import resolve

        versions.update(resolve(task.versions)(options))
    return versions


def options_sha256(task: InputTask, options: dict, versions: dict) -> str:
    text = json.dumps({"task": task.name, "options": options, "versions": versions}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _outputs_exist(outdir: Path, record: dict) -> bool:
    return all((outdir / entry["path"]).is_file() for entry in (record.get("outputs") or {}).values())


@dataclass
class BatchSummary:
    """The end of a batch: counts, frames, wall time, the workers' CPU time on the inputs done,
    and the failed inputs with their errors."""

    inputs: int = 0
    ok: int = 0
    failed: int = 0
    skipped: int = 0
    frames: int = 0
    seconds: float = 0.0
    cpu_s: float = 0.0
    engine: dict = field(default_factory=dict)
    failures: list[tuple[str, str]] = field(default_factory=list)
    manifest: str = ""

    @property
    def clips_per_min(self) -> float:
        return 60.0 * self.ok / self.seconds if self.seconds > 0 else 0.0

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def to_json(self) -> dict:
        return {"inputs": self.inputs, "ok": self.ok, "failed": self.failed, "skipped": self.skipped,
                "frames": self.frames, "seconds": round(self.seconds, 3), "cpu_s": round(self.cpu_s, 3),
                "clips_per_min": round(self.clips_per_min, 2), "frames_per_s": round(self.frames_per_s, 2),
                "engine": self.engine, "manifest": self.manifest,
                "failures": [{"input": i, "error": e} for i, e in self.failures]}

    def text(self) -> str:
        lines = [f"{self.inputs} inputs: {self.ok} ok, {self.failed} failed, {self.skipped} skipped; "
                 f"{self.frames} frames in {self.seconds:.1f} s ({self.clips_per_min:.1f} clips/min, "
                 f"{self.frames_per_s:.1f} frames/s) on {self.engine.get('engine')} x{self.engine.get('workers')}"]
        lines += [f"  failed: {name}: {error}" for name, error in self.failures]
        lines.append(f"  manifest: {self.manifest}")
        return "\n".join(lines)


def run_batch(
    inputs: Sequence[str],
    outdir: str | os.PathLike,
    *,
    task: str = "capture",
    options: dict | None = None,
    engine: str | Engine = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool | None = None,
    rehash: bool = False,
    on_outcome: Callable[[Outcome], None] | None = None,
) -> BatchSummary:
    """Run ``task`` (a name in ``TASKS``) on every input named by ``inputs`` into ``outdir``.

    ``options``: the task's options (JSON-able; they enter ``options_sha256``); ``engine``:
    ``"local"``, ``"ray"`` or an ``Engine``; ``workers``/``address``: see ``make_engine``;
    ``progress``: a tqdm bar on stderr (default: when stderr is a terminal); ``on_outcome``: called
    with each ``Outcome`` after its line is written. Returns the ``BatchSummary``. Ctrl-C stops
    the workers and raises ``KeyboardInterrupt`` with every finished input's line written.
    Raises ``BatchBusy`` when another batch is running on ``outdir``.
    """
    out = Path(outdir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    with _outdir_lock(out):
        return _run_batch(inputs, out, task=task, options=options, engine=engine, workers=workers,
                          address=address, progress=progress, rehash=rehash, on_outcome=on_outcome)


class BatchBusy(RuntimeError):
    """Another batch holds the output folder (one driver per OUTDIR: two would do work twice)."""


@contextlib.contextmanager
def _outdir_lock(out: Path):
    """Hold ``OUTDIR/.batch.lock`` (``flock``, released when the driver exits, even killed)."""
    import fcntl

    path = out / ".batch.lock"
    handle = open(path, "a+")
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            raise BatchBusy(f"{out}: another batch is writing here ({handle.read().strip() or 'pid unknown'})") \
                from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {platform.node()}\n")
        handle.flush()
        yield
    finally:
        handle.close()


def _run_batch(inputs, out: Path, *, task, options, engine, workers, address, progress, rehash,
               on_outcome) -> BatchSummary:
    spec = TASKS[task] if isinstance(task, str) else task
    options = json.loads(json.dumps(dict(options or {}), sort_keys=True))
    manifest = out / MANIFEST
    _repair_manifest(manifest)
    started = time.perf_counter()
    items = expand_inputs(inputs, picks=spec.picks, exclude=[out])
    versions = task_versions(spec, options)
    key = options_sha256(spec, options, versions)
    planned = output_paths(items, spec, options)
    previous = latest_records(read_manifest(manifest))
    summary = BatchSummary(inputs=len(items), manifest=str(manifest))
    base = {"task": spec.name, "options": options, "options_sha256": key, "versions": versions}

    todo: list[BatchInput] = []
    for item in items:
        if item.error:
            record = {**base, "input": item.key, "relative": str(item.relative), "status": "failed",
                      "error": item.error, "finished_at": _now()}
            append_manifest(manifest, record)
            summary.failed += 1
            summary.failures.append((item.key, item.error))
            continue
        before = previous.get(item.key)
        if before and before.get("status") in ("ok", "skipped") and before.get("options_sha256") == key \
                and before.get("outputs", {}) and _outputs_exist(out, before):
            size, mtime = input_stat(item.path)
            same_stat = (before.get("input_size"), before.get("input_mtime_ns")) == (size, mtime)
            if (same_stat and not rehash) or input_sha256(item.path) == before.get("input_sha256"):
                record = {**before, "status": "skipped", "error": None, "finished_at": _now(),
                          "skipped_because": f"ok at {before.get('finished_at')}"}
                append_manifest(manifest, record)
                summary.skipped += 1
                continue
        todo.append(item)

    if not todo:
        summary.seconds = time.perf_counter() - started
        summary.engine = {"engine": engine if isinstance(engine, str) else engine.name, "workers": 0}
        return summary
    own_engine = not isinstance(engine, Engine)
    if own_engine and engine == "local":  # no idle processes: at most one worker per input
        workers = min(workers or default_workers(), len(todo))
    runner = make_engine(engine, workers, address) if own_engine else engine
    summary.engine = runner.describe()
    bar = None
    if progress is None:
        progress = sys.stderr.isatty()
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="clip", file=sys.stderr, dynamic_ncols=True, desc=spec.name)
    stats = {item.key: input_stat(item.path) for item in todo}
    # Largest inputs first: the batch ends when its longest input does, so start that one early.
    todo.sort(key=lambda item: (-stats[item.key][0], item.key))
    work = []
    for item in todo:
        work.append({"input": str(item.path), "func": spec.func, "versions": spec.versions, "outdir": str(out),
                     "outputs": planned[item.key]})
    interrupted = True
    try:
        for outcome in runner.map("videomocap.batch:run_input", work, options):
            item = todo[outcome.index]
            size, mtime = stats[item.key]
            record = {**base, "input": item.key, "relative": str(item.relative), "input_size": size,
                      "input_mtime_ns": mtime, "engine": runner.name, "attempts": outcome.attempts,
                      "worker": {"host": outcome.host, "pid": outcome.pid, "models_loaded": outcome.loads,
                                 "max_rss_mb": round(outcome.max_rss_mb, 1)},
                      "finished_at": _now()}
            if outcome.ok:
                result = outcome.result or {}
                timings = {k: round(float(v), 6) for k, v in (result.get("timings") or {}).items()}
                timings["total_s"] = round(outcome.seconds, 6)
                timings["cpu_s"] = round(outcome.cpu_s, 6)
                record.update(status="ok", error=None, input_sha256=result.get("input_sha256"),
                              frames=result.get("frames"), fps=result.get("fps"),
                              fitted_fraction=result.get("fitted_fraction"), timings=timings,
                              outputs=result.get("outputs") or {})
                for name in ("summary", "warnings"):
                    if name in result:
                        record[name] = result[name]
                ran = result.get("task_versions") or versions
                if ran != versions:  # files changed under the batch: key the line by what ran
                    record.update(versions=ran, options_sha256=options_sha256(spec, options, ran))
                    record.setdefault("warnings", []).append("versions changed since the batch started")
                summary.ok += 1
                summary.frames += int(result.get("frames") or 0)
                summary.cpu_s += outcome.cpu_s
            else:
                record.update(status="failed", error=outcome.error, timings={"total_s": round(outcome.seconds, 6)})
                summary.failed += 1
                summary.failures.append((item.key, outcome.error or ""))
            append_manifest(manifest, record)
            if bar is not None:
                bar.set_postfix(ok=summary.ok, failed=summary.failed, refresh=False)
                bar.update(1)
            if on_outcome is not None:
                on_outcome(outcome)
        interrupted = False
    finally:
        if bar is not None:
            bar.close()
        if own_engine:
            runner.close(cancel=interrupted)
        summary.seconds = time.perf_counter() - started
    return summary


# ---- building: the prior's per-clip statistics and any per-item function ---------------------


def map_items(func_path: str, items: list, options: dict | None = None, *, engine: str | Engine = "local",
              workers: int | None = None, address: str | None = None, progress: bool | None = None,
              ordered: bool = True):
    """Yield an ``Outcome`` per item of ``func_path(item, options)`` on an engine (in the items'
    order when ``ordered``), with a progress bar; e.g. a data set builder's per-shard function."""
    own_engine = not isinstance(engine, Engine)
    runner = make_engine(engine, workers, address) if own_engine else engine
    bar = None
    if progress is None:
        progress = sys.stderr.isatty()
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), unit="item", file=sys.stderr, dynamic_ncols=True)
    interrupted = True
    try:
        stream = map_ordered(runner, func_path, items, options) if ordered else runner.map(func_path, items, options)
        for outcome in stream:
            if bar is not None:
                bar.update(1)
            yield outcome
        interrupted = False
    finally:
        if bar is not None:
            bar.close()
        if own_engine:
            runner.close(cancel=interrupted)


def sum_statistics(clips: Sequence, *, engine: str | Engine = "local", workers: int | None = None,
                   address: str | None = None, progress: bool | None = None, joints: Sequence[str] | None = None):
    """``(per-subject PriorStatistics, failures)`` over ``clips`` (``videomocap.prior.build.Clip``)
    with one task per clip on an engine, summed in clip order per subject, as the prior builder's
    sequential ``sum_statistics`` does: the same bits whichever engine and worker count.
    ``failures`` lists ``(amc path, error)`` of clips that could not be read (left out)."""
    items = [{"amc": str(c.amc), "asf": str(c.asf), "fps": float(c.fps), "subject": c.subject} for c in clips]
    options = {"joints": list(joints)} if joints else {}
    per_subject: dict = {}
    failures: list[tuple[str, str]] = []
    for outcome in map_items("videomocap.engines.tasks:prior_statistics_item", items, options, engine=engine,
                             workers=workers, address=address, progress=progress):
        if not outcome.ok:
            failures.append((items[outcome.index]["amc"], outcome.error or ""))
            continue
        subject, stats = outcome.result["subject"], outcome.result["statistics"]
        per_subject[subject] = per_subject[subject] + stats if subject in per_subject else stats
    return per_subject, failures
