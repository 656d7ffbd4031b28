"""Trial logs: every completed trial recorded on disk as it finishes, so that a crash,
a Ctrl-C or a power cut loses none, and a run resumes from its last complete trial.

A log is a directory with three files:

- ``run.json``: what run wrote it (written once, atomically). Resuming with a run that
  differs in any of these fields is refused, naming the field; so is a file that is not
  such a description or has a field of the wrong type (damaged), naming the file and
  the field.
- ``trials.log``: append-only records, one per trial, each
  ``b"ILCR" | payload bytes (u32) | trial (u64) | payload (float64) | crc32 (u32)``,
  little-endian; the crc covers the header and the payload. The payload is the trial's
  metrics (a single run: max |e| per output, sup-norm, alpha-norm, and with
  ``keep_history`` its u, x, y, e; a batch: the largest max |e| per output over the
  batch, and with ``per_realization`` every realization's).
- ``checkpoint.bin``: the learning state resuming needs, the number c of complete
  trials and the inputs u_c (``b"ILCC" | c (u64) | values (u64) | float64 | crc32``),
  replaced atomically (temporary file, fsync, rename, fsync of the directory) after the
  records of its trials are on disk.

A run resumed at trial c continues with u_c and draws the disturbances of trials c, c+1,
... (``first_trial``), so its result equals the uninterrupted run's bit for bit. On
resume a record that is truncated or whose crc fails is named: after the checkpoint it
was being written when the run stopped and is dropped (see ``TrialLog.notes``); before
it, the log is damaged and :class:`~ilc.errors.LogError` says where.

A trial takes its payload and 20 bytes: 36 bytes for a 2-output batch of any size (and
the checkpoint, B x n x r values, is rewritten after each group of trials).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import contextlib
import os
import signal
import struct
import threading
import time
import warnings
import zlib
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from . import _validate
from .errors import IlcError, LogError

_RECORD = struct.Struct("<4sIQ")
_CHECKPOINT = struct.Struct("<4sQQ")
_CRC = struct.Struct("<I")
_FORMAT = 2  # 2: a saturated-samples column after the error norm
# A group of trials runs for about this long between checkpoints: long enough that the
# checkpoint's writes cost little, short enough that little work is redone on resume.
_GROUP_SECONDS = 0.5


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def _ctrl_c_after() -> Iterator[None]:
    """Holds a Ctrl-C (SIGINT) that arrives inside the block and raises it after the
    block: the records of a group and their checkpoint are written together or not at
    all. Only in the main thread (where Python delivers signals) and where SIGINT raises
    KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    held = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        raise KeyboardInterrupt


def _write_atomically(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def digest(a: Any) -> str:
    """A short hash of an array's shape and float64 values (for run descriptions)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    return hashlib.sha256(repr(a.shape).encode() + a.tobytes()).hexdigest()[:32]


class _Trials:
    """The rows of the completed trials, kept as the blocks they were appended in and
    joined when read (joining at every append would copy the whole history each time:
    quadratic for a long trial-by-trial session)."""

    width: int
    completed: int
    inputs: np.ndarray | None

    def _start(self, rows: np.ndarray | None, inputs: np.ndarray | None) -> None:
        self._blocks = [] if rows is None else [rows]
        self.completed, self.inputs = (0 if rows is None else len(rows)), inputs

    def _keep(self, rows: np.ndarray, inputs: np.ndarray) -> None:
        self._blocks.append(rows)
        self.completed += len(rows)
        self.inputs = inputs

    @property
    def metrics(self) -> np.ndarray:
        """(completed, width): one row per completed trial."""
        if not self._blocks:
            return np.zeros((0, self.width))
        if len(self._blocks) > 1:
            self._blocks = [np.concatenate(self._blocks)]
        return self._blocks[0]


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:  # not JSON, or not UTF-8
        raise LogError(f"{path}: not a run description (JSON): {exc}") from None


def _kind(value: Any) -> str:
    """The JSON type of a value read from JSON, for messages."""
    for cls, name in ((bool, "a boolean"), (int, "an integer"), (float, "a number"), (str, "a string"),
                      (list, "a list"), (dict, "an object")):
        if isinstance(value, cls):
            return name
    return "null"


def _got(value: Any) -> str:
    return "null" if value is None else f"{_kind(value)} {value!r:.80}"


def _same_kind(value: Any, want: Any) -> bool:
    if isinstance(want, bool) or isinstance(value, bool):
        return isinstance(want, bool) and isinstance(value, bool)
    if isinstance(want, float):  # a float that is whole reads back as written (1.0), but take 1
        return isinstance(value, (int, float))
    return type(value) is type(want)


def _check_field_types(path: Path, found: Any, ours: dict) -> None:
    """That run.json holds the types a run's description has (a damaged file used to
    raise AttributeError or TypeError): an object whose fields have the types of ours
    (a plain value's type; an object or a list, the description of a plant, a law or a
    sequence, for a dict or list) and whose objects and lists hold strings, as
    :func:`describe_value` writes them. A field of the right type but another value is
    another run's, which the caller reports."""
    if not isinstance(found, dict):
        raise LogError(f"{path}: expected an object of the run's fields, got {_got(found)}")
    for key, value in found.items():
        want = ours.get(key)
        if isinstance(value, (dict, list)) or isinstance(want, (dict, list)):
            if not isinstance(value, (dict, list)) or (want is not None and not isinstance(want, (dict, list))):
                expected = "an object or a list" if want is None or isinstance(want, (dict, list)) else _kind(want)
                raise LogError(f"{path}: field '{key}': expected {expected}, got {_got(value)}")
            items = value.items() if isinstance(value, dict) else enumerate(value)
            for sub, item in items:
                if not isinstance(item, str):
                    name = f"{key}.{sub}" if isinstance(value, dict) else f"{key}[{sub}]"
                    raise LogError(f"{path}: field '{name}': expected a string, got {_got(item)}")
        elif want is not None and not _same_kind(value, want):
            raise LogError(f"{path}: field '{key}': expected {_kind(want)}, got {_got(value)}")


class TrialLog(_Trials):
    """The log in ``directory`` of the run described by ``description`` (a JSON-able
    dict), whose records are ``width`` floats and whose checkpoint holds ``inputs``
    floats, the input of the next trial (None: any number). ``resume=False`` refuses a directory that
    already holds a log; ``resume=True`` opens it (or starts one), checks the records
    and truncates what follows the checkpoint."""

    def __init__(self, directory: Any, description: dict, width: int, resume: bool, inputs: int | None = None):
        self.directory = Path(directory)
        self.width = width
        self.notes: list[str] = []
        self._meta = {"format": _FORMAT, "width": width, **description}
        self._records = self.directory / "trials.log"
        self._checkpoint = self.directory / "checkpoint.bin"
        meta_path = self.directory / "run.json"
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            if meta_path.exists():
                if not resume:
                    raise LogError(f"log: {self.directory} already holds a run's log; resume it (--resume) or choose "
                                   "another directory")
                self._check_meta(meta_path, _read_json(meta_path))
                self.completed, self.inputs = self._read_checkpoint()
                if inputs is not None and self.inputs is not None and self.inputs.size != inputs:
                    raise LogError(f"log: {self._checkpoint} holds an input of {self.inputs.size} values, this run's has "
                                   f"{inputs}: the checkpoint is another run's")
                self._start(self._read_records(), self.inputs)
            else:
                if any(self.directory.iterdir()):
                    raise LogError(f"log: {self.directory} is not empty and holds no trial log")
                _write_atomically(meta_path, json.dumps(self._meta, indent=1).encode())
                self._records.touch()
                self._start(None, None)
        except (OSError, ValueError) as exc:
            if isinstance(exc, IlcError):
                raise
            raise LogError(f"log: {self.directory}: {exc}") from None

    def _check_meta(self, path: Path, found: Any) -> None:
        # Our description as it reads back from JSON (tuples as lists).
        _check_field_types(path, found, json.loads(json.dumps(self._meta)))
        for key in sorted(set(found) | set(self._meta)):
            if key in _NOT_IDENTITY:
                continue
            if found.get(key) != self._meta.get(key):
                raise LogError(f"log: {self.directory} was written by a different run: {key} is {found.get(key)!r} "
                               f"there, {self._meta.get(key)!r} here")

    def _read_checkpoint(self) -> tuple[int, np.ndarray | None]:
        if not self._checkpoint.exists():
            return 0, None
        data = self._checkpoint.read_bytes()
        size = _CHECKPOINT.size
        if len(data) < size + _CRC.size:
            raise LogError(f"log: {self._checkpoint} is truncated ({len(data)} bytes)")
        magic, completed, count = _CHECKPOINT.unpack_from(data)
        end = size + 8 * count
        if magic != b"ILCC" or len(data) != end + _CRC.size:
            raise LogError(f"log: {self._checkpoint} is corrupted (bad header or length)")
        if zlib.crc32(data[:end]) != _CRC.unpack_from(data, end)[0]:
            raise LogError(f"log: {self._checkpoint} is corrupted (crc mismatch)")
        return int(completed), np.frombuffer(data[size:end], dtype="<f8").copy()

    def _read_records(self) -> np.ndarray:
        """The records of trials 0..completed-1; drops whatever follows them."""
        data = self._records.read_bytes() if self._records.exists() else b""
        payload = 8 * self.width
        size = _RECORD.size + payload + _CRC.size
        rows = []
        offset = 0
        for trial in range(self.completed):
            problem = self._check_record(data, offset, trial, payload)
            if problem:
                raise LogError(f"log: the record of trial {trial} in {self._records} (byte {offset}) is {problem}; "
                               f"the checkpoint says {self.completed} trials are complete")
            start = offset + _RECORD.size
            rows.append(np.frombuffer(data[start:start + payload], dtype="<f8"))
            offset += size
        if offset < len(data):
            problem = self._check_record(data, offset, self.completed, payload)
            what = problem or "complete"
            self.notes.append(f"dropped {len(data) - offset} bytes after the checkpoint of trial {self.completed} "
                              f"(the next record is {what}; it was written after the last checkpoint)")
            with open(self._records, "r+b") as f:
                f.truncate(offset)
                f.flush()
                os.fsync(f.fileno())
        return np.array(rows).reshape(self.completed, self.width)

    @staticmethod
    def _check_record(data: bytes, offset: int, trial: int, payload: int) -> str:
        end = offset + _RECORD.size + payload + _CRC.size
        if end > len(data):
            return f"truncated ({len(data) - offset} of {end - offset} bytes)"
        magic, length, index = _RECORD.unpack_from(data, offset)
        if magic != b"ILCR" or length != payload:
            return "corrupted (bad header)"
        if index != trial:
            return f"out of order (it is trial {index})"
        if zlib.crc32(data[offset:end - _CRC.size]) != _CRC.unpack_from(data, end - _CRC.size)[0]:
            return "corrupted (crc mismatch)"
        return ""

    def append(self, rows: np.ndarray, inputs: np.ndarray) -> None:
        """Records the trials ``completed .. completed + len(rows) - 1`` and then the
        checkpoint with ``inputs``, the input of the trial after them."""
        rows = np.ascontiguousarray(rows, dtype="<f8").reshape(-1, self.width)
        if len(rows) == 0:
            return
        chunks = []
        for j, row in enumerate(rows):
            head = _RECORD.pack(b"ILCR", 8 * self.width, self.completed + j) + row.tobytes()
            chunks.append(head + _CRC.pack(zlib.crc32(head)))
        values = np.ascontiguousarray(inputs, dtype="<f8").ravel()
        with _ctrl_c_after():
            try:
                with open(self._records, "ab") as f:
                    f.write(b"".join(chunks))
                    f.flush()
                    os.fsync(f.fileno())
                completed = self.completed + len(rows)
                body = _CHECKPOINT.pack(b"ILCC", completed, values.size) + values.tobytes()
                _write_atomically(self._checkpoint, body + _CRC.pack(zlib.crc32(body)))
            except OSError as exc:
                raise LogError(f"log: cannot write to {self.directory}: {exc}") from None
            self._keep(rows.copy(), values.copy())


#: Fields of a run that are not part of its log's identity: a region only watches the
#: run, and the number of trials only says where it stops (a finished log resumed with
#: more trials is extended; ``trials`` in a log written before is ignored).
_NOT_IDENTITY = ("region", "trials")


def _describe(run: Any) -> dict:
    """The fields of a run that determine its numbers (arrays by digest)."""
    out: dict[str, Any] = {"kind": type(run).__name__}
    for f in dataclasses.fields(run):
        if f.name in ("first_trial", "first_realization") and getattr(run, f.name) == 0 or f.name in _NOT_IDENTITY:
            continue
        out[f.name] = describe_value(getattr(run, f.name))
    return out


def describe_value(value: Any) -> Any:
    """A field of a run for its description: arrays by digest, a dataclass (a plant, a
    law) by its class and fields."""
    if isinstance(value, np.ndarray):
        return digest(value)
    if isinstance(value, (tuple, list)):
        return [repr(v) for v in value]
    if dataclasses.is_dataclass(value):
        fields = {g.name: (digest(getattr(value, g.name)) if isinstance(getattr(value, g.name), np.ndarray)
                           else repr(getattr(value, g.name))) for g in dataclasses.fields(value)}
        return {"class": type(value).__name__, **fields}
    return value if isinstance(value, (bool, int, float, str, type(None))) else repr(value)


class LogNote(UserWarning):
    """Something a resumed log dropped (a record written after the last checkpoint)."""


def open_log(directory: Any, run: Any, width: int, resume: Any, inputs: int) -> TrialLog | _MemoryLog:
    """The log of the trials of ``run`` (a dataclass, described by its fields: see
    :func:`describe_value`) in ``directory``, whose records are ``width`` floats and whose
    checkpoint holds ``inputs`` floats (the input of the next trial); None: in memory,
    so that Ctrl-C keeps the trials completed."""
    if not isinstance(resume, bool):
        raise _validate.ArgumentTypeError(f"resume: expected a bool, got {type(resume).__name__}")
    if directory is None:
        return _MemoryLog(width)
    _validate.path("log", directory, "a directory path")
    return TrialLog(directory, _describe(run), width, resume, inputs)


def run_in_groups(log: TrialLog | _MemoryLog, total: int,
                  run_group: Callable[[int, int, np.ndarray | None], tuple[np.ndarray, np.ndarray]],
                  assemble: Callable[[int, np.ndarray], Any], progress: Callable[[int], None] | None = None) -> Any:
    """Runs trials log.completed .. total-1 in groups of about _GROUP_SECONDS
    (``run_group(first, count, inputs)``: the rows of trials first .. first+count-1 from
    ``inputs``, the input after the first trials, None for the run's own u0; and the
    input after them), each appended to the log as it completes (and
    ``progress(completed)`` called after it). Returns ``assemble(total, next input)``,
    the run's result made from the log. A log that already holds more than ``total``
    trials is refused (``LogError``). On Ctrl-C, the KeyboardInterrupt carries the
    number of complete trials as ``log_completed`` and those trials as ``result``
    (``assemble(trials, ...)``; None when there are none); an error that carries the
    completed trials (a :class:`~ilc.DivergenceError`) carries those of the whole run,
    its ``trial`` and ``completed`` counted from the run's first trial."""
    for note in log.notes:
        warnings.warn(f"{log.directory}: {note}", LogNote, stacklevel=4)
    if log.completed > total:
        raise LogError(f"trials: the log {log.directory} holds {log.completed} complete trials, more than trials = {total}; "
                       f"resume it with trials >= {log.completed} (a resumed run extends a log, it does not cut it)")

    def so_far() -> Any:  # the trials the log holds (some or none)
        return None if log.inputs is None else assemble(log.completed, log.inputs)

    try:
        _run_groups(log, total, run_group, progress)
    except KeyboardInterrupt as exc:
        # (attributes of this exception, as a DivergenceError's)
        setattr(exc, "log_completed", log.completed)
        setattr(exc, "result", so_far())
        raise
    except IlcError as exc:
        done = getattr(exc, "result", None)
        # The failing group started after the trials the log held before its own.
        offset = log.completed - (done.trials if done is not None else 0)
        # no trial logged (the first diverged): the error's own empty result is the run's
        whole = None if done is None else done if log.inputs is None else assemble(log.completed, log.inputs)
        raise _whole_run(exc, offset, whole)
    return so_far()


def _whole_run(exc: IlcError, offset: int, result: Any) -> IlcError:
    """``exc``, raised by the group of trials from ``offset`` on, with ``result`` (the
    whole run's completed trials) and its trial numbers counted from the run's first
    trial (in the attributes and in the message)."""
    import re

    if result is not None:
        setattr(exc, "result", result)
    if offset:
        message = str(exc)
        for name in ("trial", "completed"):
            value = getattr(exc, name, -1)
            if isinstance(value, int) and value >= 0:
                setattr(exc, name, value + offset)
        trial, completed = getattr(exc, "trial", None), getattr(exc, "completed", None)
        if isinstance(trial, int):
            message = re.sub(r"^trial \d+", f"trial {trial}", message)
        if isinstance(completed, int):
            message = re.sub(r"\(\d+ trials completed\)", f"({completed} trials completed)", message)
        exc.args = (message,) + exc.args[1:]
    return exc


class _MemoryLog(_Trials):
    """A trial log in memory: the groups of a run without a log directory (a long
    batch, so that Ctrl-C keeps the completed trials; a run with a progress bar)."""

    directory = None

    def __init__(self, width: int):
        self.width = width
        self.notes: list[str] = []
        self._start(None, None)

    def append(self, rows: np.ndarray, inputs: np.ndarray) -> None:
        self._keep(np.asarray(rows, dtype=float).reshape(-1, self.width), np.asarray(inputs, dtype=float).ravel())


def _run_groups(log: TrialLog | _MemoryLog, total: int, run_group: Callable[[int, int, np.ndarray | None], tuple[np.ndarray, np.ndarray]],
                progress: Callable[[int], None] | None = None) -> None:
    count = 1
    while log.completed < total:
        count = min(count, total - log.completed)
        start = time.perf_counter()
        rows, inputs = run_group(log.completed, count, log.inputs)
        log.append(rows, inputs)
        if progress is not None:
            progress(log.completed)
        elapsed = time.perf_counter() - start
        count = max(1, min(4 * count, int(count * _GROUP_SECONDS / max(elapsed, 1e-6))))
