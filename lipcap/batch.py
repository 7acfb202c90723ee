"""``lipcap batch MANIFEST.yaml``: many sessions and takes in one resumable run.

A corpus is sessions (each with its board images and its takes) listed in a
YAML manifest (:func:`read_manifest`, format in docs/scale-out.md,
"Batches"). Like COLMAP's or Meshroom's batch runs over a workspace, the
batch is nothing but lipcap's own verbs run one after another, each reading
its predecessors' artefacts by their documented names:

1. ``lipcap calibrate`` per session -> ``OUT/sessions/<session>/rig.yaml``;
2. per take: ``lipcap reconstruct --rig``, ``lipcap template`` (one per
   session, from its template take) into ``OUT/sessions/<session>/template``,
   the take's labels copied into ``TAKE/phones/`` where it has none, and
   ``lipcap register``;
3. ``lipcap manifold build`` over every registered take -> ``OUT/model``;
4. ``OUT/summary.json``: per take its frames, failures, seconds and the
   quality figures of each stage's artefacts.

Takes run one after another and each stage runs its frames through the
default executor (``--executor``), so no pool is nested in another. Every
stage already resumes frame by frame; the batch records in
``OUT/batch-state.json`` each stage's key (its command line and the
size and time of every input file) and its output's stamp, and skips a
stage whose key and output are as recorded. A take that fails is reported
(one line on stderr, and in the summary) and the others go on; the exit
status is 1 when any failed.

The stages are reached through the command table (:mod:`lipcap.cli`), never
imported here: ``lipcap`` depends on no stage package.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import os
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from lipcap.atomic import atomic_path, load_json, save_json
from lipcap.errors import LipcapError, UsageError
from lipcap.resume import digest
from lipcap.take import Take

__all__ = ["Manifest", "SessionSpec", "TakeSpec", "read_manifest", "run_batch", "STATE", "SUMMARY"]

#: what the batch writes in OUT, beside sessions/ and model/
STATE = "batch-state.json"
SUMMARY = "summary.json"
STATE_FORMAT = "lipcap-batch-state"
SUMMARY_FORMAT = "lipcap-batch-summary"
VERSION = 1

#: Largest manifest read, in bytes, and most YAML values in it: a take is a few values, so
#: both allow some thousands of takes while bounding the time PyYAML's pure-Python parser
#: spends on a huge or generated file to a few seconds.
MAX_MANIFEST_BYTES = 1024 * 1024
MAX_MANIFEST_VALUES = 100_000
_MAX_DEPTH = 16  # a manifest nests five levels (sessions, a session, takes, a take, labels)
#: a session's or take's name: a folder name in OUT and a key of the summary
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
#: flags of ``lipcap manifold build`` that are not model options
_NOT_MANIFOLD_OPTIONS = {"sequences", "out", "overwrite", "json", "quiet", "verbose", "help", "executor_spec"}

_TOP_KEYS = ("sessions", "reconstruct", "manifold")
_SESSION_KEYS = ("name", "boards", "board", "takes", "template", "reconstruct")
_TAKE_KEYS = ("path", "name", "labels")


# -- the manifest ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class TakeSpec:
    """One take of a session: its folder, its name in the batch, and label files to give it."""

    name: str
    path: Path
    labels: tuple[Path, ...] = ()
    labels_key: str = ""  # where the labels were given, for messages


@dataclass(frozen=True)
class SessionSpec:
    """One capture session: board images, the board, its takes, the template take and frame."""

    name: str
    boards: Path
    board: str | None
    takes: tuple[TakeSpec, ...]
    template_take: str
    template_frame: int = 0
    reconstruct: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Manifest:
    """A validated batch manifest (:func:`read_manifest`)."""

    path: Path
    sessions: tuple[SessionSpec, ...]
    manifold: dict = field(default_factory=dict)

    def takes(self):
        """``(session, take)`` for every take, in the manifest's order."""
        return [(s, t) for s in self.sessions for t in s.takes]


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader (pure Python) without aliases, with bounded nesting and size.

    The pure-Python parser, not libyaml's: its composer recurses in C, where
    deep nesting would overflow the stack instead of raising. A duplicate key
    is an error, not last-one-wins.
    """

    def __init__(self, text: str):
        super().__init__(text)
        self._depth = 0
        self._values = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):  # aliases are how YAML bombs multiply
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not accepted in a manifest",
                                              event.start_mark)
        if self._depth >= _MAX_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested more than {_MAX_DEPTH} levels deep",
                                              event.start_mark)
        self._values += 1
        if self._values > MAX_MANIFEST_VALUES:
            raise yaml.composer.ComposerError(None, None, f"more than {MAX_MANIFEST_VALUES} values",
                                              event.start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, (str, int, float, bool)) or key is None:
                    raise yaml.constructor.ConstructorError(None, None, "a key must be a plain name",
                                                            key_node.start_mark)
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _yaml_message(e: yaml.YAMLError) -> str:
    if isinstance(e, yaml.reader.ReaderError):
        return f"character U+{e.character:04X} is not allowed in YAML" if isinstance(e.character, int) else str(e)
    if isinstance(e, yaml.MarkedYAMLError):
        mark = e.problem_mark or e.context_mark
        what = e.problem or e.context or "malformed YAML"
        if e.problem and e.context:
            what += f" ({e.context})"
        return f"line {mark.line + 1}, column {mark.column + 1}: {what}" if mark else what
    return str(e)


def _load_yaml(path: Path):
    """The document of a manifest file, parsed safely (size, aliases and nesting bounded)."""
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_MANIFEST_BYTES + 1)
    except FileNotFoundError:
        raise LipcapError(f"{path}: manifest not found") from None
    except OSError as e:
        raise LipcapError(f"{path}: cannot be read ({e.strerror or e})") from None
    if len(raw) > MAX_MANIFEST_BYTES:
        raise LipcapError(f"{path}: larger than {MAX_MANIFEST_BYTES // 1024} KiB, too large for a batch manifest")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise LipcapError(f"{path}: not UTF-8 text (byte {e.start})") from None
    loader = None
    try:
        loader = _Loader(text)  # checks for characters YAML does not allow
        return loader.get_single_data()
    except yaml.YAMLError as e:
        raise LipcapError(f"{path}: not a valid manifest: {_yaml_message(e)}") from None
    except RecursionError:  # a merge key (<<) chain deeper than Python's stack
        raise LipcapError(f"{path}: not a valid manifest: nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()


class _Checker:
    """Checks of a manifest's values; each error is one line naming the manifest and the key path."""

    def __init__(self, path: Path):
        self.path = path
        self.base = path.parent

    def fail(self, key: str, what: str):
        raise LipcapError(f"{self.path}: {key}: {what}" if key else f"{self.path}: {what}")

    def mapping(self, value, key: str, known: tuple, required: tuple = ()) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"expected a mapping of {', '.join(known)}, found {_kind(value)}")
        for k in value:
            if not isinstance(k, str) or k not in known:
                self.fail(f"{key}.{k}" if key else str(k), f"unknown key (known here: {', '.join(known)})")
        for k in required:
            if k not in value:
                self.fail(f"{key}.{k}" if key else k, "missing (required)")
        return value

    def text(self, value, key: str) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"expected text, found {_kind(value)}")
        return value

    def name(self, value, key: str) -> str:
        v = self.text(value, key)
        if not _NAME.fullmatch(v):
            self.fail(key, f"{v!r} is not a plain name (letters, digits, '.', '_', '-'; at most 100)")
        return v

    def existing(self, value, key: str, *, folder: bool) -> Path:
        p = Path(self.text(value, key)).expanduser()
        p = p if p.is_absolute() else self.base / p
        if folder and not p.is_dir():
            self.fail(key, f"{p}: no such folder" if not p.exists() else f"{p}: not a folder")
        if not folder and not p.exists():
            self.fail(key, f"{p}: does not exist")
        return p.resolve()

    def whole(self, value, key: str, lo: int = 0) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            self.fail(key, f"expected a whole number >= {lo}, found {_kind(value)}")
        return value


def _kind(value) -> str:
    """A value as named in messages: ``the number 3``, ``a list``, ``nothing``."""
    if value is None:
        return "nothing"
    if isinstance(value, bool):
        return f"{str(value).lower()}"
    if isinstance(value, (int, float)):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the text {value[:40]!r}"
    return {dict: "a mapping", list: "a list"}.get(type(value), f"a {type(value).__name__}")


def read_manifest(path) -> Manifest:
    """Read and check a batch manifest (YAML; format in docs/scale-out.md, "Batches").

    Relative paths are taken from the manifest's folder. Every path must
    exist, names must be unique plain names, and stage options are checked
    by the stage's own option parser (``lipcap reconstruct --set``, the flags
    of ``lipcap manifold build``).

    Parameters
    ----------
    path : path-like
        The manifest file.

    Returns
    -------
    Manifest

    Raises
    ------
    LipcapError
        One line naming the manifest, the key path (``sessions[1].takes[0].path``)
        and what is wrong.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a path, not {type(path).__name__}")
    path = Path(path)
    doc = _load_yaml(path)
    c = _Checker(path)
    if doc is None:
        raise LipcapError(f"{path}: empty; a manifest lists sessions: (see docs/scale-out.md, 'Batches')")
    top = c.mapping(doc, "", _TOP_KEYS, required=("sessions",))
    sessions = top["sessions"]
    if not isinstance(sessions, list) or not sessions:
        c.fail("sessions", f"expected a list of sessions, found {_kind(sessions) if sessions != [] else 'an empty list'}")
    default_set = _stage_set(c, top.get("reconstruct"), "reconstruct")
    out = []
    sets = [("reconstruct.set", default_set)] if default_set else []  # (key, options) to check
    for i, s in enumerate(sessions):
        out.append(_session(c, s, f"sessions[{i}]", default_set, sets))
    names = [s.name for s in out]
    for i, n in enumerate(names):
        if n in names[:i]:
            c.fail(f"sessions[{i}].name", f"{n!r} names two sessions; give each its own name")
    seen = {}
    for i, s in enumerate(out):
        for j, t in enumerate(s.takes):
            if t.path in seen:
                c.fail(f"sessions[{i}].takes[{j}]", f"{t.path} is also {seen[t.path]}; list each take folder once")
            seen[t.path] = f"sessions[{i}].takes[{j}]"
    manifold = _stage_set(c, top.get("manifold"), "manifold")
    m = Manifest(path.resolve(), tuple(out), manifold)
    _check_stage_options(c, manifold, sets)
    return m


def _stage_set(c: _Checker, value, key: str) -> dict:
    """The ``set:`` mapping of a stage's options (``reconstruct: {set: {...}}``)."""
    if value is None:
        return {}
    v = c.mapping(value, key, ("set",))
    s = v.get("set", {})
    if s is None:
        return {}
    if not isinstance(s, dict):
        c.fail(f"{key}.set", f"expected a mapping of option: value, found {_kind(s)}")
    for k, x in s.items():
        if not isinstance(k, str):
            c.fail(f"{key}.set.{k}", "an option is named by text")
        if isinstance(x, (dict, set)) or x is None and key == "manifold":
            c.fail(f"{key}.set.{k}", f"expected a value, found {_kind(x)}")
        if isinstance(x, list) and not all(isinstance(e, (int, float, str)) and not isinstance(e, bool) for e in x):
            c.fail(f"{key}.set.{k}", "a list value holds numbers or text only")
        if not isinstance(x, (str, int, float, bool, list)) and x is not None:
            c.fail(f"{key}.set.{k}", f"expected a value, found {_kind(x)}")
    return dict(s)


def _session(c: _Checker, s, key: str, default_set: dict, sets: list) -> SessionSpec:
    """One ``sessions[i]`` entry, checked."""
    s = c.mapping(s, key, _SESSION_KEYS, required=("name", "boards", "takes"))
    name = c.name(s["name"], f"{key}.name")
    boards = c.existing(s["boards"], f"{key}.boards", folder=True)
    board = None
    if s.get("board") is not None:
        board = c.text(s["board"], f"{key}.board").strip()
        if board.startswith("@"):
            board = "@" + str(c.existing(board[1:], f"{key}.board", folder=False))
        from lipcap.board import board_argument  # lazy: NumPy

        try:
            board_argument(board)
        except LipcapError as e:
            c.fail(f"{key}.board", str(e))
    takes_v = s["takes"]
    if not isinstance(takes_v, list) or not takes_v:
        c.fail(f"{key}.takes", f"expected a list of take folders, found {_kind(takes_v) if takes_v != [] else 'an empty list'}")
    takes = [_take(c, t, f"{key}.takes[{j}]") for j, t in enumerate(takes_v)]
    names = [t.name for t in takes]
    for j, n in enumerate(names):
        if n in names[:j]:
            c.fail(f"{key}.takes[{j}]", f"a second take named {n!r} in session {name!r}; give it a name: key")
    tpl_take, tpl_frame = takes[0].name, 0
    if s.get("template") is not None:
        t = c.mapping(s["template"], f"{key}.template", ("take", "frame"))
        if "take" in t:
            tpl_take = c.text(t["take"], f"{key}.template.take")
            if tpl_take not in names:
                c.fail(f"{key}.template.take", f"{tpl_take!r} is none of the session's takes ({', '.join(names)})")
        if "frame" in t:
            tpl_frame = c.whole(t["frame"], f"{key}.template.frame")
    own = _stage_set(c, s.get("reconstruct"), f"{key}.reconstruct")
    if own:
        sets.append((f"{key}.reconstruct.set", own))
    return SessionSpec(name, boards, board, tuple(takes), tpl_take, tpl_frame, {**default_set, **own})


def _take(c: _Checker, t, key: str) -> TakeSpec:
    """One ``takes[j]`` entry: a folder, or ``{path:, name:, labels:}``."""
    if isinstance(t, str):
        t = {"path": t}
    t = c.mapping(t, key, _TAKE_KEYS, required=("path",))
    path = c.existing(t["path"], f"{key}.path", folder=True)
    name = c.name(t["name"], f"{key}.name") if "name" in t else path.name
    if "name" not in t and not _NAME.fullmatch(name):
        c.fail(f"{key}.path", f"the folder name {name!r} is not a plain name; give the take a name: key")
    labels = ()
    lv = t.get("labels")
    if lv is not None:
        lk = f"{key}.labels"
        items = lv if isinstance(lv, list) else [lv]
        if not items:
            c.fail(lk, "an empty list; give a folder of label files or the files")
        paths = []
        for k, item in enumerate(items):
            p = c.existing(item, f"{lk}[{k}]" if isinstance(lv, list) else lk, folder=False)
            paths += sorted(_label_files(p)) if p.is_dir() else [p]
            if not p.is_dir() and p.suffix.lower() not in (".phn", ".textgrid"):
                c.fail(lk, f"{p}: not a label file (.phn or .TextGrid)")
        if not paths:
            c.fail(lk, f"{lv}: holds no label file (.phn or .TextGrid)")
        stems = [p.stem for p in paths]
        for p in paths:
            if stems.count(p.stem) > 1:
                c.fail(lk, f"two label files for sentence {p.stem!r}; give one per sentence")
        labels = tuple(paths)
        return TakeSpec(name, path, labels, lk)
    return TakeSpec(name, path)


def _label_files(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in (".phn", ".textgrid")]


# -- stage options, checked by the stages' own parsers --------------------------------------------
def _option_text(v) -> str:
    """A manifest value as the command line writes it (``--set key=TEXT``)."""
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return ",".join(str(x) for x in v)
    return str(v)


def _reconstruct_sets(values: dict) -> list[str]:
    return [a for k, v in values.items() for a in ("--set", f"{k}={_option_text(v)}")]


def _manifold_flags(parser, values: dict) -> list[str]:
    """``lipcap manifold build`` flags for ``manifold: {set: {...}}`` (option names as the flags' dests)."""
    flags = _verb_flags(parser, ("manifold", "build"))
    argv = []
    for k, v in values.items():
        flag = flags.get(k.replace("-", "_"))
        if flag is None:
            raise KeyError(k)
        argv += [flag, _option_text(v)]
    return argv


def _verb_parser(parser, words):
    """The sub-parser of ``lipcap WORD WORD...``."""
    p = parser
    for w in words:
        p = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices[w]
    return p


def _verb_flags(parser, words) -> dict:
    """Dest -> long flag of the options a verb takes (``states`` -> ``--states``)."""
    p = _verb_parser(parser, words)
    return {a.dest: max(a.option_strings, key=len) for a in p._actions
            if a.option_strings and a.dest not in _NOT_MANIFOLD_OPTIONS}


def _check_stage_options(c: _Checker, manifold: dict, sets: list) -> None:
    """Each stage's options, checked by its own parser before any work.

    ``sets`` is ``(key, {option: value})`` of every ``reconstruct: {set:}``.
    """
    if not manifold and not sets:
        return
    parser = _validation_parser()
    if manifold:
        try:
            argv = ["manifold", "build", "SEQ", "-o", "MODEL", *_manifold_flags(parser, manifold)]
        except KeyError as e:
            known = ", ".join(sorted(_verb_flags(parser, ("manifold", "build"))))
            c.fail(f"manifold.set.{e.args[0]}", f"unknown option of lipcap manifold build (options: {known})")
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            try:
                parser.parse_args(argv)
            except SystemExit:
                lines = err.getvalue().strip().splitlines() or ["not accepted by lipcap manifold build"]
                c.fail("manifold.set", lines[-1].partition("error: ")[2] or lines[-1])
    for key, values in sets:
        for k, v in values.items():  # one at a time: the message names the option
            # the stage's own --set parser: --show-options checks the value, prints and exits
            a = parser.parse_args(["reconstruct", "--show-options", "--json", *_reconstruct_sets({k: v})])
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    a.func(a)
            except UsageError as e:
                msg = str(e)
                c.fail(f"{key}.{k}", msg.split(": ", 1)[1] if msg.startswith("--set ") and ": " in msg else msg)
            except SystemExit:
                pass


@functools.lru_cache(maxsize=1)
def _validation_parser():
    """The command line's parser, for checking options only (``--show-options`` relaxes its verbs)."""
    from lipcap.cli import build_parser  # lazy: builds every verb's parser (imports the stages' CLI modules)

    return build_parser()


# -- the run ------------------------------------------------------------------------------------
def _stamps(paths) -> list:
    """``[name, size, mtime_ns]`` of every file under each path (a file: itself; missing: nothing).

    Sizes and times, not contents: cheap on a take's thousands of images,
    and a file rewritten by a stage (or by the user) gets a new time.
    """
    out = []
    for p in paths:
        p = Path(p)
        if p.is_file():
            st = p.stat()
            out.append([str(p), st.st_size, st.st_mtime_ns])
            continue
        if not p.is_dir():
            out.append([str(p), None, None])
            continue
        for root, dirs, files in os.walk(p):
            dirs.sort()
            for f in sorted(files):
                q = Path(root) / f
                with contextlib.suppress(OSError):
                    st = q.stat()
                    out.append([str(q), st.st_size, st.st_mtime_ns])
    return out


def _last_json(text: str):
    """The last line of a verb's stdout that is a JSON object (its ``--json`` summary), or None."""
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            with contextlib.suppress(ValueError):
                return json.loads(line)
    return None


class _State:
    """``OUT/batch-state.json``: each stage's status, key and output stamp, rewritten after each change."""

    def __init__(self, out: Path, manifest: Manifest):
        self.path = out / STATE
        self.stages = {}
        if self.path.is_file():
            old = load_json(self.path)
            if not (isinstance(old, dict) and old.get("format") == STATE_FORMAT and isinstance(old.get("stages"), dict)):
                raise LipcapError(f"{self.path}: not a lipcap batch state; choose another -o folder for the batch")
            self.stages = old["stages"]
        elif out.is_dir() and any(out.iterdir()):
            raise LipcapError(f"{out}: exists and holds no {STATE} (not a batch's folder); choose an empty or new -o folder")
        self.manifest = str(manifest.path)

    def get(self, unit: str) -> dict | None:
        return self.stages.get(unit)

    def set(self, unit: str, record: dict) -> None:
        self.stages[unit] = record
        save_json(self.path, {"format": STATE_FORMAT, "version": VERSION, "manifest": self.manifest,
                              "stages": self.stages})


class _Runner:
    """Runs the stages of a batch through the command table, recording each in the state."""

    def __init__(self, out: Path, state: _State, log):
        from lipcap.cli import build_parser  # lazy: every verb's parser (the stages' CLI modules)

        self.out, self.state, self.log = out, state, log
        self.parser = build_parser()

    def verb(self, argv: list[str]) -> tuple[int, dict | None]:
        """Run ``lipcap ARGV`` in this process: (exit status, its JSON summary).

        The verb's own handler is called, not :func:`lipcap.cli.main`: the
        executor the batch opened stays the default of every stage's tasks.
        """
        args = self.parser.parse_args(argv)
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = args.func(args)
        return int(rc or 0), _last_json(buf.getvalue())

    def has_option(self, words, flag: str) -> bool:
        """Whether ``lipcap WORDS`` takes ``flag``."""
        p = _verb_parser(self.parser, words)
        return any(flag in a.option_strings for a in p._actions)

    def stage(self, unit: str, argv: list[str], inputs: list, outputs: list, figures=None) -> dict:
        """Run one stage unless it finished with the same key and its outputs are as it left them.

        Returns the stage's record: ``status`` (``done`` or ``failed``),
        ``skipped`` (reused from an earlier run), ``seconds``, ``error``,
        ``report`` (its JSON summary's figures, :func:`_compact`).
        """
        key = digest({"argv": argv, "inputs": _stamps(inputs)})
        rec = self.state.get(unit)
        if rec and rec.get("status") == "done" and rec.get("key") == key and rec.get("output") == digest(_stamps(outputs)):
            return {**rec, "skipped": True}
        self.state.set(unit, {"status": "running", "key": key, "command": ["lipcap", *argv]})
        t0 = time.perf_counter()
        error, report, figs = None, None, None
        try:
            rc, report = self.verb(argv)
            if rc:
                error = _failure_line(report, rc)
            elif figures is not None:
                figs = figures(report)  # a stage's artefact that cannot be read fails the stage
        except LipcapError as e:
            error = str(e)
        except Exception as e:  # noqa: BLE001 - a stage's bug on one take must not stop the corpus
            import traceback

            self.log.debug("".join(traceback.format_exception(e)))
            error = f"{type(e).__name__}: {e}".splitlines()[0]
        rec = {"status": "failed" if error else "done", "key": key, "command": ["lipcap", *argv],
               "seconds": round(time.perf_counter() - t0, 3), "error": error, "report": _compact(report)}
        if not error:
            rec["output"] = digest(_stamps(outputs))
            if figs is not None:
                rec["figures"] = figs
        self.state.set(unit, rec)
        return {**rec, "skipped": False}


def _failure_line(report, rc: int) -> str:
    """One line for a stage that ended with status ``rc``: its failed frames where it lists them."""
    fails = (report or {}).get("failures") or []
    if fails:
        first = fails[0]
        return (f"{len(fails)} frame(s) failed (frame {first.get('frame')}: {first.get('error')}); "
                f"rerun the batch to retry them")
    return f"the stage ended with exit status {rc}"


def _compact(report):
    """A stage's JSON summary without its per-frame lists (frame lists become counts)."""
    if not isinstance(report, dict):
        return None
    out = {}
    for k, v in report.items():
        if k in ("per_frame", "fields"):
            continue
        if isinstance(v, list) and len(v) > 8:
            out[f"{k}_count"] = len(v)
        else:
            out[k] = v
    return out


def _calibration_figures(report) -> dict:
    """The calibration's figures kept in the summary: RMS, corners, and per pair RMS, baseline, epipolar RMS."""
    r = report or {}
    pairs = {p: {k: q.get(k) for k in ("rms_px", "baseline_mm", "epipolar_rms_px")}
             for p, q in (r.get("pairs") or {}).items()}
    return {"rms_px": r.get("rms_px"), "observations": r.get("observations"), "cameras": len(r.get("cameras") or {}),
            "pairs": pairs, "rejected_views": len(r.get("rejected") or []), "warnings": r.get("warnings") or []}


def _median(values):
    import statistics

    values = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and v == v]
    return statistics.median(values) if values else None


def _surface_figures(take: Take) -> dict:
    """Figures of ``surfaces/quality.json``: frames, failures and medians over frames."""
    q = load_json(take.quality())
    frames = q.get("frames") or []
    pairs = [p for f in frames for p in (f.get("pairs") or {}).values()]
    fusion = [f.get("fusion") or {} for f in frames]
    return {"frames": len(frames), "failures": len(q.get("failures") or []),
            "matched_fraction_of_lit_median": _median(p.get("matched_fraction_of_lit") for p in pairs),
            "overlap_rms_separation_mm_median": _median(f.get("overlap_rms_separation_mm") for f in fusion),
            "vertices_median": _median(f.get("vertices") for f in fusion),
            "seconds_per_frame_median": _median(f.get("seconds") for f in frames)}


def _registration_figures(take: Take, report) -> dict:
    """Figures of the registration: frames and sentences of ``registered/``, medians of its per-frame fit."""
    from lipcap.meshseq import MeshSequence  # lazy: NumPy

    seq = MeshSequence(take.registered())
    meta = load_json(take.registered() / "meta.json")
    per_frame = [f for f in (report or {}).get("per_frame") or [] if isinstance(f, dict)]
    return {"frames": int(seq.n_frames), "sentences": len(seq.sentences),
            "labelled_sentences": sum(1 for s in seq.sentences if seq.phones(s.id)),
            **{f"{k}_median": _median(f.get(k) for f in per_frame)
               for k in ("rms_data_mm", "landmark_rms_mm", "matched_fraction", "markers_tracked")},
            "resume": meta.get("resume")}


def _copy_labels(t: TakeSpec) -> dict:
    """Give the take its label files in ``phones/`` where it has none; the user's files are never changed.

    Returns what was done (``copied``: the files copied; ``kept``: the take's own).

    Raises
    ------
    LipcapError
        A take whose ``phones/`` already holds other labels than the manifest's.
    """
    ws = Take(t.path)
    have = _label_files(ws.phones_dir) if ws.phones_dir.is_dir() else []
    if have:
        theirs = {p.name: p.read_bytes() for p in have}
        ours = {p.name: p.read_bytes() for p in t.labels}
        if any(theirs.get(k) != v for k, v in ours.items()):
            raise LipcapError(f"{ws.phones_dir}: already holds labels other than those of {t.labels_key} "
                              f"({', '.join(sorted(theirs))}); the take's own are never replaced: give the "
                              f"manifest no labels for this take, or move its phones/ aside")
        return {"kept": sorted(theirs)}
    from lipcap.phones import read_labels  # lazy: label readers

    for p in t.labels:
        read_labels(p)  # a bad file is named before anything is copied
    ws.phones_dir.mkdir(parents=True, exist_ok=True)
    for p in t.labels:
        with atomic_path(ws.phones_dir / p.name) as tmp:
            shutil.copyfile(p, tmp)
    return {"copied": [p.name for p in t.labels]}


def _run_session(r: _Runner, s: SessionSpec, takes: dict) -> dict:
    """Calibrate a session, then reconstruct, template and register its takes; one take's failure stops only it."""
    sdir = (r.out / "sessions" / s.name).resolve()
    sdir.mkdir(parents=True, exist_ok=True)
    rig = sdir / "rig.yaml"
    argv = ["calibrate", str(s.boards), "-o", str(rig), "--json"] + (["--board", s.board] if s.board else [])
    board_files = [s.board[1:]] if s.board and s.board.startswith("@") else \
        [s.boards / "board.txt", s.boards.parent / "board.txt"]  # calibrate's own default
    cal = r.stage(f"{s.name}/calibrate", argv, [s.boards, *board_files], [rig],
                  figures=_calibration_figures)
    session = {"rig": str(rig), "calibrate": _public(cal)}
    for t in s.takes:
        takes[f"{s.name}/{t.name}"] = {"session": s.name, "take": t.name, "path": str(t.path), "stages": {}}
    if cal["status"] != "done":
        for t in s.takes:
            _fail(r, takes[f"{s.name}/{t.name}"], "calibrate", f"session {s.name} not calibrated: {cal['error']}")
        return session
    for t in s.takes:
        _reconstruct(r, s, t, rig, takes[f"{s.name}/{t.name}"])
    template = sdir / "template"
    tpl = _template(r, s, rig, template, takes)
    session["template"] = {"path": str(template), "take": s.template_take, "frame": s.template_frame, **_public(tpl)}
    for t in s.takes:
        rec = takes[f"{s.name}/{t.name}"]
        if rec.get("status") == "failed":
            continue
        if tpl["status"] != "done":
            _fail(r, rec, "template", f"no template for session {s.name}: {tpl['error']}")
            continue
        _register(r, t, rig, template, rec)
    return session


def _public(rec: dict) -> dict:
    """A stage's record as the summary shows it."""
    out = {k: rec.get(k) for k in ("status", "skipped", "seconds", "error")}
    if rec.get("figures") is not None:
        out["figures"] = rec["figures"]
    return out


def _fail(r: _Runner, rec: dict, stage: str, error: str) -> None:
    """Mark a take failed at ``stage`` and say so on one line of stderr."""
    rec["status"], rec["failed_stage"], rec["error"] = "failed", stage, error
    r.log.error(f"take {rec['session']}/{rec['take']} failed at {stage}: {error}")


def _reconstruct(r: _Runner, s: SessionSpec, t: TakeSpec, rig: Path, rec: dict) -> None:
    ws = Take(t.path)
    argv = ["reconstruct", str(t.path), "--rig", str(rig), "--json", *_reconstruct_sets(s.reconstruct)]
    st = r.stage(f"{s.name}/{t.name}/reconstruct", argv, [ws.images, rig], [ws.surfaces()],
                 figures=lambda _: _surface_figures(ws))
    rec["stages"]["reconstruct"] = _public(st)
    if st["status"] != "done":
        _fail(r, rec, "reconstruct", st["error"])


def _template(r: _Runner, s: SessionSpec, rig: Path, out: Path, takes: dict) -> dict:
    """The session's template from its template take (``lipcap template TAKE --frame N``)."""
    t = next(x for x in s.takes if x.name == s.template_take)
    src = takes[f"{s.name}/{t.name}"]
    if src.get("status") == "failed":
        return {"status": "failed", "skipped": False, "seconds": 0.0,
                "error": f"its template take {t.name} failed at {src['failed_stage']}"}
    ws = Take(t.path)
    argv = ["template", str(t.path), "--frame", str(s.template_frame), "--rig", str(rig), "-o", str(out), "--json"]
    return r.stage(f"{s.name}/template", argv, [ws.surfaces(), ws.images, rig], [out])


def _register(r: _Runner, t: TakeSpec, rig: Path, template: Path, rec: dict) -> None:
    ws = Take(t.path)
    unit = f"{rec['session']}/{t.name}"
    try:
        if t.labels:
            rec["labels"] = _copy_labels(t)
        elif not (ws.phones_dir.is_dir() and _label_files(ws.phones_dir)):
            raise LipcapError(f"{ws.phones_dir}: no label files (.phn or .TextGrid), which the manifold needs; "
                              f"give the take labels: in the manifest")
    except LipcapError as e:
        _fail(r, rec, "labels", str(e))
        return
    argv = ["register", str(t.path), "--template", str(template), "--rig", str(rig), "--json"]
    st = r.stage(f"{unit}/register", argv, [ws.surfaces(), ws.images, ws.phones_dir, template, rig],
                 [ws.registered()], figures=lambda rep: _registration_figures(ws, rep))
    rec["stages"]["register"] = _public(st)
    if st["status"] != "done":
        _fail(r, rec, "register", st["error"])
        return
    rec["status"] = "done"
    rec["registered"] = str(ws.registered())
    rec["frames"] = (st.get("figures") or {}).get("frames")


def _run_manifold(r: _Runner, m: Manifest, takes: dict) -> dict | None:
    """One manifold over every registered take (``lipcap manifold build ... -o OUT/model``)."""
    seqs = [rec["registered"] for rec in takes.values() if rec.get("status") == "done"]
    if not seqs:
        return {"status": "failed", "skipped": False, "seconds": 0.0, "error": "no take was registered"}
    model = (r.out / "model").resolve()
    argv = ["manifold", "build", *seqs, "-o", str(model), "--json", *_manifold_flags(r.parser, m.manifold)]
    st = r.stage("manifold", argv, seqs, [model])
    if st["status"] != "done":
        r.log.error(f"manifold build failed: {st['error']}")
    return {"path": str(model), **_public(st), "report": st.get("report")}


def run_batch(manifest, out=None) -> dict:
    """Run every stage of a batch manifest over its sessions and takes, resuming an earlier run.

    Parameters
    ----------
    manifest : path-like or Manifest
        The manifest file (:func:`read_manifest`) or a manifest already read.
    out : path-like, optional
        The batch's folder (default: ``<manifest stem>-batch`` beside the
        manifest): ``sessions/<session>/rig.yaml`` and ``template/``,
        ``model/``, ``summary.json`` and ``batch-state.json``. The stages'
        per-take artefacts go into the takes (``surfaces/``, ``registered/``).

    Returns
    -------
    dict
        The summary written to ``OUT/summary.json``: ``failed`` lists the
        takes that failed (``session/take``), ``takes`` each take's status,
        frames, failures, seconds and per-stage figures, ``sessions`` each
        session's calibration and template, ``model`` the manifold build.

    Raises
    ------
    LipcapError
        A bad manifest, or an ``out`` that is not a batch's folder. A take
        that fails does not raise: it is in the summary and logged.
    """
    from lipcap.console import log
    from lipcap.outdir import check_output_folder

    m = manifest if isinstance(manifest, Manifest) else read_manifest(manifest)
    out = Path(out) if out is not None else m.path.parent / f"{m.path.stem}-batch"
    check_output_folder(out, "the batch")
    state = _State(out, m)  # refuses a folder of the user's before anything is written
    out.mkdir(parents=True, exist_ok=True)
    r = _Runner(out, state, log.getChild("batch"))
    t0 = time.perf_counter()
    takes, sessions = {}, {}
    for s in m.sessions:
        sessions[s.name] = _run_session(r, s, takes)
    model = _run_manifold(r, m, takes)
    for rec in takes.values():
        stages = rec["stages"].values()
        rec["seconds"] = round(sum(st.get("seconds") or 0.0 for st in stages), 3)
        rec["failures"] = sum(((st.get("figures") or {}).get("failures") or 0) for st in stages)
        rec.setdefault("status", "failed")
    failed = [k for k, rec in takes.items() if rec["status"] != "done"]
    summary = {"format": SUMMARY_FORMAT, "version": VERSION, "manifest": str(m.path), "out": str(out.resolve()),
               "takes_done": len(takes) - len(failed), "failed": failed, "model": model,
               "seconds_this_run": round(time.perf_counter() - t0, 3), "sessions": sessions, "takes": takes}
    save_json(out / SUMMARY, summary)
    return summary


def register(sub) -> None:
    """Add ``lipcap batch``."""
    p = sub.add_parser(
        "batch", help="run calibrate, reconstruct, template, register and manifold build over a corpus",
        description="Run the whole chain over the sessions and takes a manifest lists: calibrate each session from "
                    "its board images (OUT/sessions/<session>/rig.yaml), reconstruct, template and register every "
                    "take, and build one manifold over all registered takes (OUT/model); write OUT/summary.json. "
                    "Rerun to resume: a stage finished with the same inputs and options is skipped, the others "
                    "resume frame by frame. A take that fails is reported and the others go on; the exit status "
                    "is 1 when any failed. The manifest format is in docs/scale-out.md ('Batches').")
    p.add_argument("manifest", metavar="MANIFEST.yaml", help="the batch manifest (sessions, their boards and takes)")
    p.add_argument("-o", "--output", "--out", dest="out", metavar="OUT",
                   help="the batch's folder (default: <manifest stem>-batch beside the manifest)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=_batch)


def _batch(args) -> int:
    summary = run_batch(args.manifest, args.out)
    if args.json:
        print(json.dumps(summary))
    else:
        for name, rec in summary["takes"].items():
            what = f"{rec.get('frames')} frames" if rec["status"] == "done" else f"FAILED at {rec['failed_stage']}"
            print(f"{name:32s} {what}  {rec['seconds']:8.1f} s")
        model = summary["model"] or {}
        print(f"model: {model.get('path') if model.get('status') == 'done' else 'not built'}; summary in "
              f"{Path(summary['out']) / SUMMARY}")
    if summary["failed"]:
        print(f"lipcap: {len(summary['failed'])} take(s) failed: {', '.join(summary['failed'])}", file=sys.stderr)
        return 1
    return 0 if (summary["model"] or {}).get("status") == "done" else 1
